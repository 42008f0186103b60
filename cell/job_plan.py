"""The job's plan: where the base stands (its placements), and the camera stations of each.

The mat frame is the first placement's base frame: the site's outline and height are given in it, and the
journal keeps every crossing in it. A fixed base has one placement. A base that moves (a cart, a crane,
a rail) has as few placements as cover the whole mat with the overlap re-localisation needs
(``motion.placements``), the first where the base stands now. Each placement's stations cover the part
of the mat it reaches, in its own (planned) base frame; station indices run on across placements.

Planning asks the arm's real kinematics (``motion.tie_reach``) what a placement reaches. It does so once,
along a ray from the base at the tie height, and treats the reach as round: a placement's final say on
each crossing is the exact check made before the crossing's tie is planned.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from cell.config import BaseConfig, StationConfig
from motion.placements import (
    Placement,
    around_candidates,
    base_pose,
    mat_samples,
    over_candidates,
    plan_placements,
    rail_candidates,
)
from motion.poses import inverse, transform_points
from motion.stations import FieldOfView, Station, plan_stations
from motion.tie_reach import TieReach


@dataclass(frozen=True)
class PlacementPlan:
    """One placement: where the base is to stand (``T_mat_base``, 4x4, mm), its stations (in its own base
    frame), and ``localize_on``: the station whose view holds most of what earlier placements mapped (None
    for the first)."""

    index: int
    T_mat_base: NDArray[np.float64]
    stations: tuple[Station, ...]
    localize_on: int | None


@dataclass(frozen=True)
class JobPlan:
    placements: tuple[PlacementPlan, ...]

    @classmethod
    def fixed(cls, stations: Sequence[Station]) -> JobPlan:
        """One placement where the base stands: the plan of a fixed base."""
        return cls((PlacementPlan(0, np.eye(4), tuple(stations), None),))

    @property
    def stations(self) -> tuple[Station, ...]:
        return tuple(s for p in self.placements for s in p.stations)

    def stations_in_mat(self) -> tuple[Station, ...]:
        """Every station with its poses and footprint in the mat frame, where the plan puts its base (for
        the record; the runner works in each placement's own base frame)."""
        out = []
        for p in self.placements:
            for s in p.stations:
                corners = np.column_stack([s.footprint_base_mm, np.zeros(len(s.footprint_base_mm))])
                centre = transform_points(p.T_mat_base, np.append(s.centre_mm, 0.0)[None, :])[0, :2]
                out.append(replace(s, T_base_camera=p.T_mat_base @ s.T_base_camera,
                                   T_base_flange=p.T_mat_base @ s.T_base_flange, centre_mm=centre,
                                   footprint_base_mm=transform_points(p.T_mat_base, corners)[:, :2]))
        return tuple(out)

    def placement_of(self, station_index: int) -> PlacementPlan:
        return next(p for p in self.placements if any(s.index == station_index for s in p.stations))


def radial_reach(tie_reach: TieReach, tie_z_mm: float, step_mm: float = 10.0, max_mm: float = 1600.0,
                 margin_mm: float = 0.0) -> Callable[[NDArray[np.float64]], NDArray[np.bool_]]:
    """A placement's reach at the tie height as a function of the distance from its base, from the exact
    check along one ray at a few yaws (a round approximation, for planning only), kept ``margin_mm``
    inside the arm's limit (a base that lands off where it was asked still reaches what was planned).
    The envelope's box is not part of it (it is not round)."""
    radii = np.arange(0.0, max_mm + step_mm, step_mm)
    unboxed = replace(tie_reach, box_xy_mm=None)
    ok = np.array([all(unboxed.reaches([r + margin_mm, 0.0, tie_z_mm], yaw) and unboxed.reaches([r, 0.0, tie_z_mm], yaw)
                       for yaw in (0.0, np.pi / 4, np.pi / 2)) for r in radii])

    def reach(points_base_mm: NDArray[np.float64]) -> NDArray[np.bool_]:
        r = np.hypot(points_base_mm[:, 0], points_base_mm[:, 1])
        i = np.clip(np.round(r / step_mm).astype(int), 0, len(radii) - 1)
        return np.asarray(ok[i] & (r <= max_mm))

    return reach


def plan_job(outline_mat_mm: NDArray[np.float64], top_z_mm: float, base: BaseConfig, stations: StationConfig,
             fov: FieldOfView, T_flange_camera: NDArray[np.float64], tie_reach: TieReach,
             flange_reachable: Callable[[NDArray[np.float64]], bool],
             start_xy_mm: NDArray[np.float64]) -> JobPlan:
    """Placements and their stations for the mat ``outline_mat_mm`` (N, 2) at ``top_z_mm``, both in the
    mat frame. A placement's reach is what the arm reaches there (``tie_reach``) inside the safety
    envelope's box, both kept a move's uncertainty inside their limits for a base a person moves.

    Raises:
        motion.placements.PlacementError: the candidate placements can't reach the whole mat (or not with
            the overlap).
        StationUnreachableError: a station of a placement is out of the arm's reach.
    """
    outline = np.asarray(outline_mat_mm, dtype=float).reshape(-1, 2)

    def stations_over(region_base: NDArray[np.float64], T_mat_base: NDArray[np.float64],
                      first_index: int, start: NDArray[np.float64]) -> tuple[Station, ...]:
        planned = plan_stations(region_base, fov, stations.camera_height_mm, top_z_mm - T_mat_base[2, 3],
                                T_flange_camera, border_margin_mm=stations.border_margin_mm,
                                crossing_margin_mm=stations.crossing_margin_mm, reachable=flange_reachable,
                                start_xy_mm=start, pull_towards_xy_mm=np.zeros(2))
        return tuple(replace(s, index=first_index + i) for i, s in enumerate(planned))

    if base.kind == "fixed":
        only = PlacementPlan(0, np.eye(4), stations_over(outline, np.eye(4), 0, start_xy_mm), None)
        return JobPlan((only,))
    samples = mat_samples(outline, top_z_mm)
    margin = base.move_uncertainty_mm if base.kind == "manual" else 0.0
    round_reach = radial_reach(tie_reach, top_z_mm, margin_mm=margin)
    boxed = replace(tie_reach, carried_reach_mm=tie_reach.carried_reach_mm + margin)

    def reach(points_base_mm: NDArray[np.float64]) -> NDArray[np.bool_]:
        return round_reach(points_base_mm) & boxed.inside_box(points_base_mm)
    candidates = _candidates(outline, base)
    placements = _from_here(samples, candidates, reach, base.min_overlap_fraction)
    plans: list[PlacementPlan] = []
    mapped = np.zeros(len(samples), dtype=bool)
    next_index = 0
    for placement in placements:
        T = placement.T_mat_base
        mine = reach(transform_points(inverse(T), samples))
        region_mat = samples[mine, :2]
        hull = region_mat[ConvexHull(region_mat).vertices] if len(region_mat) >= 3 else outline
        region_base = transform_points(inverse(T), np.column_stack([hull, np.full(len(hull), top_z_mm)]))[:, :2]
        start = start_xy_mm if placement.index == 0 else region_base.mean(axis=0)
        own = stations_over(region_base, T, next_index, start)
        localize_on = None if placement.index == 0 else _best_overlap(own, samples[mapped], T)
        plans.append(PlacementPlan(placement.index, T, own, localize_on))
        mapped |= mine
        next_index += len(own)
    return JobPlan(tuple(plans))


def _candidates(outline: NDArray[np.float64], base: BaseConfig) -> list[NDArray[np.float64]]:
    if base.kind == "rail":
        assert base.rail_start_mm is not None and base.rail_end_mm is not None
        return rail_candidates(base.rail_start_mm, base.rail_end_mm, float(np.radians(base.rail_yaw_deg)))
    out = around_candidates(outline, standoff_mm=base.standoff_mm, base_z_mm=0.0)
    return out + (over_candidates(outline, base_z_mm=0.0) if base.over_mat else [])


def _from_here(samples: NDArray[np.float64], candidates: Sequence[NDArray[np.float64]],
               reach: Callable[[NDArray[np.float64]], NDArray[np.bool_]], min_overlap: float) -> tuple[Placement, ...]:
    """The fewest placements reaching the whole mat, the first where the base stands now (the mat frame's
    origin), each overlapping those before it."""
    if reach(samples).all():
        return (Placement(0, np.eye(4), 1.0),)
    return plan_placements(samples, [np.eye(4), *candidates], reach, min_overlap, first=0)


def _best_overlap(stations: tuple[Station, ...], mapped_mat: NDArray[np.float64],
                  T_mat_base: NDArray[np.float64]) -> int:
    """The station of a new placement whose view holds the most points earlier placements mapped."""
    mapped_base = transform_points(inverse(T_mat_base), mapped_mat) if len(mapped_mat) else np.zeros((0, 3))
    counts = [int(s.in_footprint(mapped_base).sum()) if len(mapped_base) else 0 for s in stations]
    return stations[int(np.argmax(counts))].index


__all__ = ["JobPlan", "PlacementPlan", "base_pose", "plan_job", "radial_reach"]
