"""Which crossings a station takes: a pure policy, kept out of the runner so it can be tested by table.

A station's detection sees more than it should tie. A crossing is taken when it is confident, clear of
the image's rim (where a bar is clipped), and well inside this station's view, or, if no later station
will see it well (its own station missed it), clear of a wider rim here. A crossing within the merge
radius of one the job already knows is the same crossing seen again. Room for the gun's nose is
checked on the depth image by ``vision.clearance``; this module only turns that result into a reason.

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
class Acceptance:
    """``accepted`` (N,): taken by this station; ``new``: the accepted ones the job did not know yet, in
    detection order, with later sightings of one crossing dropped."""

    accepted: NDArray[np.bool_]
    new: tuple[int, ...]


def accept_crossings(seen: SeenCrossings, station: Station, later: Sequence[Station],
                     known_base_mm: NDArray[np.float64], rules: AcceptanceRules) -> Acceptance:
    """Which of a station's detections it takes, and which of those are new to the job."""
    if len(seen) == 0:
        return Acceptance(np.zeros(0, dtype=bool), ())
    width, height = seen.image_size
    points = seen.points_base_mm
    seen_later = np.zeros(len(seen), dtype=bool)
    for other in later:
        seen_later |= other.well_inside(points)
    fallback = ~seen_later & _inside_image(seen.uv, width, height, rules.fallback_rim_factor * rules.edge_margin_px)
    inside = _inside_image(seen.uv, width, height, rules.edge_margin_px) & (station.well_inside(points) | fallback)
    accepted = inside & (seen.confidence >= rules.min_confidence)
    taken = [np.asarray(known_base_mm, dtype=float).reshape(-1, 3)]
    new: list[int] = []
    for i in np.flatnonzero(accepted):
        if _near_any(points[i], np.vstack(taken), rules.merge_radius_mm):
            continue
        new.append(int(i))
        taken.append(points[i][None, :])
    return Acceptance(accepted, tuple(new))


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
