"""Camera stations: the look-down poses from which the cell photographs the mat, patch by patch.

The camera looks straight down (optical axis = base -Z) from ``camera_height_mm`` above the mat's top
(``mat_top_z_mm``, base frame). Its footprint on the mat is the image's field of view at that height,
less ``border_margin_mm`` all round (the distorted, vignetted rim). A crossing counts as seen by a
station only when it is "well inside": at least ``crossing_margin_mm`` inside that usable footprint,
so the whole crossing (both bars either side of it) is in view; a good value is half the largest bar
spacing plus a bar diameter. Stations are therefore laid on a grid whose pitch is the *well-inside*
size, which makes neighbouring usable footprints overlap by twice the crossing margin and guarantees
that every point of the mat region is well inside at least one station.

The grid is aligned with the region's minimum-area bounding rectangle, the image's long side along
whichever axis needs fewer stations, and the stations are ordered in a serpentine, starting at the
corner nearest ``start_xy_mm``.

Frames: base frame, mm. Camera frame is OpenCV's (x right, y down, z forward), so a look-down camera
pose is ``tool_down_pose``: z along base -Z, x along the image's width.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, QhullError

from motion.poses import inverse, tool_down_pose, transform_points


class StationUnreachableError(ValueError):
    """A planned station's flange pose is outside the arm's reach; the message names the station."""


@dataclass(frozen=True)
class FieldOfView:
    """The camera's full field of view (rad) across the image width and height.

    Raises:
        ValueError: an angle is not in (0, pi).
    """

    horizontal_rad: float
    vertical_rad: float

    def __post_init__(self) -> None:
        for name in ("horizontal_rad", "vertical_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 < value < np.pi):
                raise ValueError(f"{name} must be in (0, pi), got {value!r}")

    @classmethod
    def from_intrinsics(cls, width_px: int, height_px: int, fx: float, fy: float, cx: float,
                        cy: float) -> FieldOfView:
        """The symmetric field of view a pinhole camera covers on both sides of its optical axis (the
        narrower side of an off-centre principal point decides, so the footprint is conservative)."""
        half_w = min(cx, width_px - cx) / fx
        half_h = min(cy, height_px - cy) / fy
        return cls(2 * float(np.arctan(half_w)), 2 * float(np.arctan(half_h)))

    def half_extent_mm(self, distance_mm: float) -> tuple[float, float]:
        """Half the footprint's width and height (mm) on a plane ``distance_mm`` in front of the camera."""
        return (distance_mm * float(np.tan(self.horizontal_rad / 2)),
                distance_mm * float(np.tan(self.vertical_rad / 2)))


@dataclass(frozen=True, eq=False)
class Station:
    """One camera station.

    ``index`` is its place in the serpentine order. ``T_base_camera`` (4x4, mm) is the look-down camera
    pose and ``T_base_flange`` the flange pose that gives it. ``centre_mm`` (2,) is the footprint's
    centre on the mat and ``yaw_rad`` the image x axis's direction in base XY. ``half_extent_mm`` is
    the usable footprint's half width and height (mm) and ``footprint_base_mm`` (4, 2) its corners;
    ``crossing_margin_mm`` how far inside it a point must be to be well inside. ``reachable`` is False
    only for stations reported (not raised) as out of reach.
    """

    index: int
    T_base_camera: NDArray[np.float64]
    T_base_flange: NDArray[np.float64]
    centre_mm: NDArray[np.float64]
    yaw_rad: float
    half_extent_mm: tuple[float, float]
    crossing_margin_mm: float
    footprint_base_mm: NDArray[np.float64]
    reachable: bool = True

    def _local(self, points_base_mm: ArrayLike) -> NDArray[np.float64]:
        p = np.atleast_2d(np.asarray(points_base_mm, dtype=float))[:, :2] - self.centre_mm
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return np.column_stack([p[:, 0] * c + p[:, 1] * s, -p[:, 0] * s + p[:, 1] * c])

    def well_inside(self, points_base_mm: ArrayLike) -> NDArray[np.bool_]:
        """Whether each base point (N, 2|3; z ignored) is at least the crossing margin inside the usable
        footprint, i.e. a crossing there is wholly in view."""
        local = np.abs(self._local(points_base_mm))
        a, b = self.half_extent_mm
        m = self.crossing_margin_mm + 1e-9
        return (local[:, 0] <= a - m) & (local[:, 1] <= b - m)

    def in_footprint(self, points_base_mm: ArrayLike) -> NDArray[np.bool_]:
        """Whether each base point lies in the usable footprint at all (it may be cut by the edge)."""
        local = np.abs(self._local(points_base_mm))
        a, b = self.half_extent_mm
        return (local[:, 0] <= a + 1e-9) & (local[:, 1] <= b + 1e-9)


def _region(region_base_mm: ArrayLike) -> NDArray[np.float64]:
    poly = np.asarray(region_base_mm, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise ValueError(f"the mat region must be an (M >= 3, 2) polygon in base XY, got shape {poly.shape}")
    if not np.all(np.isfinite(poly)):
        raise ValueError("the mat region has non-finite corners")
    try:
        hull = ConvexHull(poly)
    except QhullError as exc:
        raise ValueError(f"the mat region is degenerate (zero area): {exc.args[0].splitlines()[0]}") from exc
    if hull.volume < 1.0:
        raise ValueError(f"the mat region has almost no area ({hull.volume:.3g} mm^2)")
    return poly


def _min_area_frame(poly: NDArray[np.float64]) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """The direction (rad) and (u, v) bounds of the polygon's minimum-area bounding rectangle."""
    hull = poly[ConvexHull(poly).vertices]
    best: tuple[float, float, NDArray[np.float64], NDArray[np.float64]] | None = None
    for i in range(len(hull)):
        edge = hull[(i + 1) % len(hull)] - hull[i]
        angle = float(np.arctan2(edge[1], edge[0]))
        c, s = np.cos(angle), np.sin(angle)
        local = np.column_stack([hull[:, 0] * c + hull[:, 1] * s, -hull[:, 0] * s + hull[:, 1] * c])
        lo, hi = local.min(axis=0), local.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0] - 1e-6:
            best = (area, angle, lo, hi)
    assert best is not None
    return best[1], best[2], best[3]


def _inside_polygon(points: NDArray[np.float64], poly: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Even-odd rule point-in-polygon test, vectorised over points."""
    x, y = points[:, 0][:, None], points[:, 1][:, None]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (x < x_at)).sum(axis=1) % 2 == 1


def region_samples(region_base_mm: ArrayLike, spacing_mm: float) -> NDArray[np.float64]:
    """Points covering the region: a grid at ``spacing_mm`` inside it plus its boundary at the same
    spacing (vertices included). Used to keep only stations that see part of the region, and by
    tests to check coverage."""
    poly = _region(region_base_mm)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    gx = np.arange(lo[0], hi[0] + spacing_mm, spacing_mm)
    gy = np.arange(lo[1], hi[1] + spacing_mm, spacing_mm)
    grid = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    inner = grid[_inside_polygon(grid, poly)]
    edges = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing_mm)))
        edges.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    return np.vstack([inner, *edges])


def plan_stations(region_base_mm: ArrayLike, fov: FieldOfView, camera_height_mm: float, mat_top_z_mm: float,
                  T_flange_camera: ArrayLike, *, border_margin_mm: float = 20.0, crossing_margin_mm: float = 100.0,
                  reachable: Callable[[NDArray[np.float64]], bool] | None = None,
                  start_xy_mm: ArrayLike | None = None,
                  on_unreachable: Literal["raise", "report"] = "raise",
                  pull_towards_xy_mm: ArrayLike | None = None) -> tuple[Station, ...]:
    """Plan look-down camera stations whose well-inside areas cover the mat region, in serpentine order.

    ``region_base_mm`` is the mat's outline in base XY ((4, 2) corners or any simple polygon).
    ``T_flange_camera`` is the camera's pose on the flange (calibrated). ``reachable``, if given, is
    asked about each station's T_base_flange; an unreachable station is first moved towards
    ``pull_towards_xy_mm`` (if given; the arm's base, say), by up to half its well-inside width, and if
    still out of reach raises, or with ``on_unreachable="report"`` is returned with ``reachable=False``.
    (A region that is itself what the arm reaches has its grid's outer corners just beyond it: pulled in
    a little, their views still hold the region's part they were for.)

    Raises:
        ValueError: bad region, non-positive height, or margins that leave no usable view.
        StationUnreachableError: a station is out of reach (names its index, centre and pose).
    """
    poly = _region(region_base_mm)
    if not (np.isfinite(camera_height_mm) and camera_height_mm > 0):
        raise ValueError(f"camera_height_mm must be positive, got {camera_height_mm}")
    if border_margin_mm < 0 or crossing_margin_mm < 0:
        raise ValueError("margins must not be negative")
    T_fc = np.asarray(T_flange_camera, dtype=float)
    if T_fc.shape != (4, 4):
        raise ValueError(f"T_flange_camera must be 4x4, got {T_fc.shape}")
    raw_a, raw_b = fov.half_extent_mm(camera_height_mm)
    a, b = raw_a - border_margin_mm, raw_b - border_margin_mm
    wa, wb = a - crossing_margin_mm, b - crossing_margin_mm
    if wa <= 0 or wb <= 0:
        raise ValueError(f"at {camera_height_mm} mm the view is {2 * raw_a:.0f} x {2 * raw_b:.0f} mm; the border "
                         f"({border_margin_mm} mm) and crossing ({crossing_margin_mm} mm) margins leave nothing "
                         "well inside: raise the camera or reduce the margins")

    angle, lo, hi = _min_area_frame(poly)
    size = hi - lo
    layouts = []
    for yaw_offset, (pu, pv) in ((0.0, (wa, wb)), (np.pi / 2, (wb, wa))):
        nu, nv = (max(1, int(np.ceil(size[0] / (2 * pu) - 1e-9))), max(1, int(np.ceil(size[1] / (2 * pv) - 1e-9))))
        layouts.append((nu * nv, yaw_offset, nu, nv))
    _, yaw_offset, nu, nv = min(layouts, key=lambda t: t[0])
    cu = lo[0] + (np.arange(nu) + 0.5) * size[0] / nu
    cv = lo[1] + (np.arange(nv) + 0.5) * size[1] / nv
    c, s = np.cos(angle), np.sin(angle)

    def to_base(u: float, v: float) -> NDArray[np.float64]:
        return np.array([u * c - v * s, u * s + v * c])

    # Serpentine: rows along the rectangle's longer side, starting at the corner nearest the start.
    rows_along_u = size[0] >= size[1]
    outer, inner = (cv, cu) if rows_along_u else (cu, cv)
    start = np.asarray(start_xy_mm, dtype=float)[:2] if start_xy_mm is not None else poly[0]
    corners = [(o, i) for o in (outer, outer[::-1]) for i in (inner, inner[::-1])]

    def corner_distance(pair: tuple[NDArray[np.float64], NDArray[np.float64]]) -> float:
        o, i = pair
        uv = (i[0], o[0]) if rows_along_u else (o[0], i[0])
        return float(np.linalg.norm(to_base(*uv) - start))

    outer, inner = min(corners, key=corner_distance)
    centres = []
    for k, o in enumerate(outer):
        for i in inner if k % 2 == 0 else inner[::-1]:
            centres.append(to_base(i, o) if rows_along_u else to_base(o, i))

    samples = region_samples(poly, max(5.0, min(wa, wb) / 10))
    yaw = float(angle + yaw_offset)
    T_camera_flange = inverse(T_fc)
    stations: list[Station] = []

    def station_at(index: int, centre: NDArray[np.float64]) -> Station:
        T_bc = tool_down_pose([centre[0], centre[1], mat_top_z_mm + camera_height_mm], yaw)
        local_corners = np.array([[-a, -b, 0.0], [a, -b, 0.0], [a, b, 0.0], [-a, b, 0.0]])
        footprint = transform_points(T_bc, local_corners)[:, :2]
        return Station(index, T_bc, T_bc @ T_camera_flange, centre, yaw, (a, b), crossing_margin_mm, footprint)

    for centre in centres:
        station = station_at(len(stations), centre)
        if not np.any(station.well_inside(samples)):
            continue  # the grid's bounding rectangle overhangs a non-rectangular region here
        if reachable is not None and pull_towards_xy_mm is not None and not reachable(station.T_base_flange):
            towards = np.asarray(pull_towards_xy_mm, dtype=float)[:2] - centre
            unit = towards / max(float(np.linalg.norm(towards)), 1e-9)
            for pull in np.arange(10.0, 0.5 * min(wa, wb) + 1e-9, 10.0):
                moved = station_at(station.index, centre + pull * unit)
                if reachable(moved.T_base_flange):
                    station = moved
                    break
        centre = station.centre_mm
        if reachable is not None and not reachable(station.T_base_flange):
            if on_unreachable == "raise":
                p = station.T_base_flange[:3, 3]
                raise StationUnreachableError(
                    f"station {station.index} (view centre ({centre[0]:.0f}, {centre[1]:.0f}) mm, flange at "
                    f"({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) mm) is out of the arm's reach")
            station = replace(station, reachable=False)
        stations.append(station)
    return tuple(stations)


def assign_to_stations(stations: Iterable[Station], points_base_mm: ArrayLike) -> NDArray[np.intp]:
    """For each base point (N, 2|3), the index of the first reachable station (in order) that has it
    well inside, or -1 if none: the runner ties each crossing from that station."""
    pts = np.atleast_2d(np.asarray(points_base_mm, dtype=float))
    owner = np.full(len(pts), -1, dtype=np.intp)
    for station in stations:
        if not station.reachable:
            continue
        free = (owner < 0) & station.well_inside(pts)
        owner[free] = station.index
    return owner


def next_station(stations: Iterable[Station], done_indices: Iterable[int]) -> Station | None:
    """The first reachable station, in serpentine order, whose index is not in ``done_indices``."""
    done = set(done_indices)
    for station in stations:
        if station.reachable and station.index not in done:
            return station
    return None
