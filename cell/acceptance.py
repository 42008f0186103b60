"""Which crossings a station takes, and which station ties each: a pure policy, tested by table.

A station's detection sees more than it should tie. A sighting counts when it is confident and clear of
the image's rim (where a bar is clipped). Each crossing is tied from the station that has it well inside
its view (its owner), where its estimate is best: the first station whose view holds it well, looking
from this one on. A crossing first seen by an earlier station is recorded at once for its owner, so that
a miss of the owner's own detection can't lose it; the owner's sighting, when it comes, refines its
position. A crossing no station has well inside is taken where it is first seen clear of a wider rim.
A sighting within the merge radius of a crossing the job knows is that crossing seen again. Room for the
gun's nose is checked on the depth image by ``vision.clearance``; this module only turns that result
into a reason.

Frames: image pixels; base frame, mm, rad.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from motion.stations import Station
from vision.clearance import Clearance, ClearanceParams
from vision.types import Detection


@dataclass(frozen=True)
class AcceptanceRules:
    """``edge_margin_px``: image rim not trusted (px); a crossing no later station sees well may be taken
    within ``fallback_rim_factor`` times that rim. ``min_confidence`` in [0, 1]. ``merge_radius_mm``: two
    sightings closer than this are one crossing."""

    edge_margin_px: float = 20.0
    min_confidence: float = 0.3
    merge_radius_mm: float = 25.0
    fallback_rim_factor: float = 3.0


@dataclass(frozen=True)
class SeenCrossings:
    """One detection in the base frame: (N, 2) px, (N, 3) tie points mm, (N,) confidence, (N,) yaw rad
    of the upper bar in the base XY plane, and the image size (width, height) px."""

    uv: NDArray[np.float64]
    points_base_mm: NDArray[np.float64]
    confidence: NDArray[np.float64]
    yaw_base_rad: NDArray[np.float64]
    image_size: tuple[int, int]

    @classmethod
    def from_detection(cls, detection: Detection, T_base_camera: NDArray[np.float64],
                       image_size: tuple[int, int]) -> SeenCrossings:
        crossings = detection.crossings
        R, t = T_base_camera[:3, :3], T_base_camera[:3, 3]
        points = detection.xyz_camera_mm @ R.T + t
        upper = np.array([c.upper_dir_camera for c in crossings]).reshape(-1, 3) @ R.T
        return cls(uv=detection.uv, points_base_mm=points.reshape(-1, 3),
                   confidence=np.array([c.confidence for c in crossings], dtype=float),
                   yaw_base_rad=np.arctan2(upper[:, 1], upper[:, 0]), image_size=image_size)

    def __len__(self) -> int:
        return len(self.uv)


@dataclass(frozen=True)
class KnownCrossing:
    """A crossing the job already knows: its journal id, tie point (base, mm), owner station, and
    whether it can still be refined (planned, not yet tied or skipped)."""

    id: int
    position_mm: NDArray[np.float64]
    owner: int
    open: bool


@dataclass(frozen=True)
class Acceptance:
    """``accepted`` (N,): sightings that count; ``new``: (sighting, owner station index) for crossings the
    job did not know, in detection order, one per crossing; ``refined``: (sighting, crossing id) where
    this station is the owner of a known, still open crossing and its sighting replaces the estimate."""

    accepted: NDArray[np.bool_]
    new: tuple[tuple[int, int], ...]
    refined: tuple[tuple[int, int], ...] = ()


def accept_crossings(seen: SeenCrossings, station: Station, later: Sequence[Station],
                     known: Sequence[KnownCrossing], rules: AcceptanceRules) -> Acceptance:
    """Which of a station's sightings count, which are new crossings (and who ties them), and which refine
    a crossing this station owns."""
    if len(seen) == 0:
        return Acceptance(np.zeros(0, dtype=bool), ())
    width, height = seen.image_size
    points = seen.points_base_mm
    owner = np.where(station.well_inside(points), station.index, -1)
    for other in later:
        owner = np.where((owner < 0) & other.well_inside(points), other.index, owner)
    wide_rim = _inside_image(seen.uv, width, height, rules.fallback_rim_factor * rules.edge_margin_px)
    owner = np.where((owner < 0) & wide_rim, station.index, owner)
    accepted = (_inside_image(seen.uv, width, height, rules.edge_margin_px) & (owner >= 0)
                & (seen.confidence >= rules.min_confidence))
    known_points = np.array([k.position_mm for k in known]).reshape(-1, 3)
    taken = [known_points]
    new: list[tuple[int, int]] = []
    refined: list[tuple[int, int]] = []
    for i in np.flatnonzero(accepted):
        if len(known_points):
            gaps = np.linalg.norm(known_points - points[i], axis=1)
            k = int(np.argmin(gaps))
            if gaps[k] <= rules.merge_radius_mm:
                mine = known[k].owner == station.index and station.well_inside(points[i][None, :])[0]
                if mine and known[k].open and all(j != known[k].id for _, j in refined):
                    refined.append((int(i), known[k].id))
                continue
        if _near_any(points[i], np.vstack(taken), rules.merge_radius_mm):
            continue
        new.append((int(i), int(owner[i])))
        taken.append(points[i][None, :])
    return Acceptance(accepted, tuple(new), tuple(refined))


def obstruction_reason(room: Clearance, params: ClearanceParams) -> str | None:
    """Why a crossing must not be tied for lack of room (None: the nose fits)."""
    if room.clear:
        return None
    return (f"obstructed: something stands {room.highest_mm:.0f} mm above the tie point within "
            f"{params.radius_mm:.0f} mm")


def _inside_image(uv: NDArray[np.float64], width: int, height: int, margin: float) -> NDArray[np.bool_]:
    return ((uv[:, 0] >= margin) & (uv[:, 0] <= width - 1 - margin)
            & (uv[:, 1] >= margin) & (uv[:, 1] <= height - 1 - margin))


def _near_any(point: NDArray[np.float64], others: NDArray[np.float64], radius_mm: float) -> bool:
    return bool(len(others)) and bool(np.min(np.linalg.norm(others - point, axis=1)) <= radius_mm)
