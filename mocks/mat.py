"""The simulated reinforcement mat: the ground truth that the sim camera renders and the sim gun scores.

Frames: the mat frame has its origin at a corner of the top mat, x along the mat's length, y across it,
z up, with z = 0 on the formwork surface. Everything here is in millimetres. The mat sits in the arm's
base frame at ``T_base_mat``.

Layers, bottom to top: the bottom mat's lower and upper bars, then 150-260 mm higher the top mat's
lower bars, and on those the top mat's upper bars. A crossing of the top mat is where an upper bar lies
on a lower bar; its tie point is the top of the upper bar straight above the intersection of the two
bars' axes (in plan). Clutter (boxes, tools) lies on the top mat; crossings under it, or so close to it
that the gun's nose can't get there (``GUN_CLEARANCE_MM``), can't be tied and are flagged ``occluded``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import apply

GUN_CLEARANCE_MM = 60.0
"""Clear space a tying gun's nose needs around a tie point; a crossing nearer to clutter can't be tied."""


class Layer(str, Enum):
    BOTTOM_LOWER = "bottom_lower"
    BOTTOM_UPPER = "bottom_upper"
    TOP_LOWER = "top_lower"
    TOP_UPPER = "top_upper"


@dataclass(frozen=True)
class Bar:
    """A straight bar: its axis from ``start_mm`` to ``end_mm`` (mat frame), and its diameter."""

    layer: Layer
    start_mm: NDArray[np.float64]
    end_mm: NDArray[np.float64]
    diameter_mm: float

    @property
    def direction(self) -> NDArray[np.float64]:
        d = self.end_mm - self.start_mm
        return d / np.linalg.norm(d)


@dataclass(frozen=True)
class ClutterBox:
    """A box lying on the top mat: centre of its base (mat frame, mm), size (x, y, z) mm, yaw, BGR colour."""

    centre_mm: NDArray[np.float64]
    size_mm: tuple[float, float, float]
    yaw_rad: float
    color_bgr: tuple[int, int, int]

    def plan_distance_mm(self, xy_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance (mm) in plan from each (N, 2) point to the box's footprint; 0 inside it.

        The gun's nose is round: the points it can't reach are the footprint grown by a disc (rounded
        corners), not by a square."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        d = np.atleast_2d(xy_mm) - self.centre_mm[:2]
        out_x = np.maximum(np.abs(d[:, 0] * c + d[:, 1] * s) - self.size_mm[0] / 2, 0.0)
        out_y = np.maximum(np.abs(-d[:, 0] * s + d[:, 1] * c) - self.size_mm[1] / 2, 0.0)
        return np.asarray(np.hypot(out_x, out_y), dtype=np.float64)


@dataclass(frozen=True)
class MatCrossing:
    """One top-mat crossing. ``tie_point_mm`` is in the mat frame; ``yaw_rad`` is the upper bar's
    direction in the mat's plan, in (-pi/2, pi/2]."""

    index: int
    upper_bar: int
    lower_bar: int
    tie_point_mm: NDArray[np.float64]
    yaw_rad: float
    occluded: bool


@dataclass(frozen=True)
class MatSpec:
    """Parameters of a generated mat. Spacings are centre to centre; jitters are standard deviations.

    The upper bars of the top mat run along x (they are spaced in y); the lower bars run along y.
    """

    length_x_mm: float = 1200.0
    width_y_mm: float = 800.0
    upper_diameter_mm: float = 16.0
    lower_diameter_mm: float = 12.0
    upper_spacing_mm: float = 130.0
    lower_spacing_mm: float = 160.0
    bottom_diameter_mm: float = 12.0
    bottom_spacing_mm: float = 250.0
    bottom_drop_mm: float = 200.0
    cover_mm: float = 40.0
    overhang_mm: float = 40.0
    position_jitter_mm: float = 2.0
    angle_jitter_deg: float = 0.4
    missing_bar_fraction: float = 0.0
    clutter_count: int = 2
    seed: int = 7
    skew_deg: float = 0.0
    """The lower bars' turn from square to the upper bars (deg): the bars cross at 90 - skew degrees.
    Skewed bars are cut to the mat's outline (plus the overhang), as on a skewed slab."""
    clutter_height_mm: tuple[float, float] | None = None
    """When set, each clutter item's height (mm) is drawn log-uniformly in this range and its plan
    size follows what lies about on a site (a glove, a coil of tie wire, an offcut, a bucket, a case);
    when None, the planks and boxes of the standard and hard suites."""

    def __post_init__(self) -> None:
        if not 150.0 <= self.bottom_drop_mm <= 400.0:
            raise ValueError(f"bottom_drop_mm must lie in [150, 400], got {self.bottom_drop_mm}")
        for name in ("length_x_mm", "width_y_mm", "upper_spacing_mm", "lower_spacing_mm", "bottom_spacing_mm"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        if not abs(self.skew_deg) <= 45.0:
            raise ValueError(f"skew_deg must lie in [-45, 45], got {self.skew_deg}")
        if self.clutter_height_mm is not None and not 0 < self.clutter_height_mm[0] <= self.clutter_height_mm[1]:
            raise ValueError("clutter_height_mm must be (low, high) with 0 < low <= high, "
                             f"got {self.clutter_height_mm}")


@dataclass(frozen=True)
class Mat:
    """A generated mat: its bars, clutter and crossings, and where it lies in the base frame."""

    spec: MatSpec
    bars: tuple[Bar, ...]
    clutter: tuple[ClutterBox, ...]
    crossings: tuple[MatCrossing, ...]
    T_base_mat: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))

    @property
    def top_lower_axis_z_mm(self) -> float:
        s = self.spec
        return s.cover_mm + s.bottom_diameter_mm / 2 + s.bottom_drop_mm

    @property
    def tie_height_mm(self) -> float:
        """Nominal height of the tie points above the formwork (mat frame z)."""
        s = self.spec
        return self.top_lower_axis_z_mm + s.lower_diameter_mm / 2 + s.upper_diameter_mm

    def tie_points_base(self, include_occluded: bool = False) -> NDArray[np.float64]:
        """(N, 3) tie points of the crossings in the base frame, in crossing-index order."""
        pts = [c.tie_point_mm for c in self.crossings if include_occluded or not c.occluded]
        if not pts:
            return np.zeros((0, 3))
        return apply(self.T_base_mat, np.array(pts))

    def tieable(self) -> tuple[MatCrossing, ...]:
        return tuple(c for c in self.crossings if not c.occluded)


def build_mat(spec: MatSpec, T_base_mat: NDArray[np.float64] | None = None) -> Mat:
    """Generate a mat from ``spec`` deterministically (its ``seed``)."""
    rng = np.random.default_rng(spec.seed)
    bottom_lower_z = spec.cover_mm + spec.bottom_diameter_mm / 2
    bottom_upper_z = bottom_lower_z + spec.bottom_diameter_mm
    top_lower_z = bottom_lower_z + spec.bottom_drop_mm
    top_upper_z = top_lower_z + (spec.lower_diameter_mm + spec.upper_diameter_mm) / 2

    bars: list[Bar] = []
    bars += _bar_family(rng, spec, Layer.BOTTOM_LOWER, along_x=False, spacing=spec.bottom_spacing_mm,
                        diameter=spec.bottom_diameter_mm, z=bottom_lower_z, offset=spec.bottom_spacing_mm / 3,
                        missing=0.0)
    bars += _bar_family(rng, spec, Layer.BOTTOM_UPPER, along_x=True, spacing=spec.bottom_spacing_mm,
                        diameter=spec.bottom_diameter_mm, z=bottom_upper_z, offset=spec.bottom_spacing_mm / 3,
                        missing=0.0)
    lower_start = len(bars)
    bars += _bar_family(rng, spec, Layer.TOP_LOWER, along_x=False, spacing=spec.lower_spacing_mm,
                        diameter=spec.lower_diameter_mm, z=top_lower_z, offset=spec.lower_spacing_mm / 2,
                        missing=spec.missing_bar_fraction, skew_deg=spec.skew_deg)
    upper_start = len(bars)
    bars += _bar_family(rng, spec, Layer.TOP_UPPER, along_x=True, spacing=spec.upper_spacing_mm,
                        diameter=spec.upper_diameter_mm, z=top_upper_z, offset=spec.upper_spacing_mm / 2,
                        missing=spec.missing_bar_fraction)

    tie_z = top_lower_z + spec.lower_diameter_mm / 2 + spec.upper_diameter_mm
    clutter = _clutter(rng, spec, base_z=tie_z)
    crossings: list[MatCrossing] = []
    for ui in range(upper_start, len(bars)):
        for li in range(lower_start, upper_start):
            xy = _plan_intersection(bars[ui], bars[li])
            if xy is None:
                continue
            point = np.array([xy[0], xy[1], tie_z])
            occluded = any(float(box.plan_distance_mm(xy[None, :])[0]) <= GUN_CLEARANCE_MM for box in clutter)
            d = bars[ui].direction
            yaw = float(np.arctan2(d[1], d[0]))
            yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
            crossings.append(MatCrossing(len(crossings), ui, li, point, yaw, occluded))
    return Mat(spec, tuple(bars), tuple(clutter), tuple(crossings),
               np.eye(4) if T_base_mat is None else np.asarray(T_base_mat, dtype=float))


def _bar_family(rng: np.random.Generator, spec: MatSpec, layer: Layer, *, along_x: bool, spacing: float,
                diameter: float, z: float, offset: float, missing: float, skew_deg: float = 0.0) -> list[Bar]:
    """One layer's bars. Bars along y may be skewed: they are then laid across a wider span (spacing
    measured square to them) and cut to the mat's outline plus the overhang."""
    span = spec.width_y_mm if along_x else spec.length_x_mm
    length = spec.length_x_mm if along_x else spec.width_y_mm
    skew = np.radians(skew_deg)
    pitch = spacing / np.cos(skew)  # along x, for bars at ``skew`` from y
    reach = 0.5 * length * abs(np.tan(skew))  # how far a skewed bar's ends lie off its middle, in x
    first = offset - np.ceil(reach / pitch) * pitch if skew else offset
    half = (length / 2 + spec.overhang_mm) / np.cos(skew)
    lo = np.array([-spec.overhang_mm, -spec.overhang_mm])
    hi = np.array([spec.length_x_mm + spec.overhang_mm, spec.width_y_mm + spec.overhang_mm])
    bars = []
    for pos in np.arange(first, span + reach, pitch):
        if rng.random() < missing:
            continue
        pos = pos + rng.normal(0.0, spec.position_jitter_mm)
        # Neighbouring bars of one layer never cross on a real mat: each end may wander at most a quarter
        # of the spacing, so two neighbours stay at least half a spacing apart minus the position jitter.
        max_angle = float(np.arctan(0.25 * spacing / half))
        angle = float(np.clip(np.radians(rng.normal(0.0, spec.angle_jitter_deg)), -max_angle, max_angle))
        centre_along = length / 2
        if along_x:
            c = np.array([centre_along, pos, z])
            d = np.array([np.cos(angle), np.sin(angle), 0.0])
        else:
            c = np.array([pos, centre_along, z])
            d = np.array([-np.sin(angle + skew), np.cos(angle + skew), 0.0])
        ends = _clip_segment(c - half * d, c + half * d, lo, hi) if skew else (c - half * d, c + half * d)
        if ends is not None and np.linalg.norm(ends[1] - ends[0]) > 2 * diameter:
            bars.append(Bar(layer, ends[0], ends[1], diameter))
    return bars


def _clip_segment(a: NDArray[np.float64], b: NDArray[np.float64], lo: NDArray[np.float64],
                  hi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The part of segment a-b whose plan position lies in the rectangle [lo, hi] (Liang-Barsky)."""
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in (0, 1):
        if abs(d[k]) < 1e-12:
            if not lo[k] <= a[k] <= hi[k]:
                return None
            continue
        ta, tb = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    if t1 <= t0:
        return None
    return a + t0 * d, a + t1 * d


def _plan_intersection(a: Bar, b: Bar) -> NDArray[np.float64] | None:
    """Where the plan projections of two bar axes cross, if within both bars."""
    p, r = a.start_mm[:2], a.end_mm[:2] - a.start_mm[:2]
    q, s = b.start_mm[:2], b.end_mm[:2] - b.start_mm[:2]
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-9:
        return None
    qp = q - p
    t = (qp[0] * s[1] - qp[1] * s[0]) / denom
    u = (qp[0] * r[1] - qp[1] * r[0]) / denom
    if not (0.0 <= t <= 1.0 and 0.0 <= u <= 1.0):
        return None
    return p + t * r


def _clutter(rng: np.random.Generator, spec: MatSpec, base_z: float) -> list[ClutterBox]:
    palette = [(40, 110, 200), (60, 60, 60), (30, 160, 220), (160, 160, 150), (20, 40, 170)]
    boxes = []
    for _ in range(spec.clutter_count):
        if spec.clutter_height_mm is not None:
            size = _site_item_size(rng, spec.clutter_height_mm)
        elif rng.random() < 0.5:
            size = (float(rng.uniform(250, 400)), float(rng.uniform(25, 45)), float(rng.uniform(25, 40)))
        else:
            size = (float(rng.uniform(150, 260)), float(rng.uniform(100, 180)), float(rng.uniform(60, 150)))
        centre = np.array([rng.uniform(0.15, 0.85) * spec.length_x_mm,
                           rng.uniform(0.15, 0.85) * spec.width_y_mm, base_z])
        color = palette[int(rng.integers(len(palette)))]
        boxes.append(ClutterBox(centre, size, float(rng.uniform(0, np.pi)), color))
    return boxes


def _site_item_size(rng: np.random.Generator, heights_mm: tuple[float, float]) -> tuple[float, float, float]:
    """(x, y, z) mm of something lying on a mat: the height log-uniform in ``heights_mm``, the plan
    size that of things of that height (a glove or a coil of tie wire is low and hand-sized; an offcut
    or a spirit level is long; a bucket or a tool case is tall and squat)."""
    height = float(np.exp(rng.uniform(np.log(heights_mm[0]), np.log(heights_mm[1]))))
    if height < 30.0:
        kind = rng.integers(3)
        if kind == 0:  # a glove, a rag, a coil of tie wire
            return float(rng.uniform(90, 250)), float(rng.uniform(60, 160)), height
        if kind == 1:  # an offcut of plywood or a plank
            return float(rng.uniform(200, 450)), float(rng.uniform(40, 200)), height
        return float(rng.uniform(40, 90)), float(rng.uniform(30, 70)), height  # a pair of pliers, a chair
    if height < 120.0:  # a spirit level, a bag of spacers, a drill
        return float(rng.uniform(120, 600)), float(rng.uniform(40, 180)), height
    return float(rng.uniform(150, 380)), float(rng.uniform(150, 320)), height  # a bucket, a case
