"""The simulated mat's physical state: which crossings carry wire.

This state lives in a JSON file in the run folder and is rewritten atomically after every tie, before the
sim gun reports the tie done, just as wire stays on a real mat whatever happens to the process that
tied it. A killed run therefore can't forget a tie it made, and a resumed run is scored on the whole job.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from calibration.atomic_file import write_json_atomically
from calibration.transforms import apply
from mocks.mat import Mat
from mocks.rig import SimRig

SCORING_RADIUS_MM = 5.0
STATE_VERSION = 1


@dataclass(frozen=True)
class TieRecord:
    """One tie the gun made: where its tip was (base, mm), what it hit, and when (sim time)."""

    position_mm: tuple[float, float, float]
    crossing_index: int | None
    error_mm: float | None
    sim_time_s: float
    arm_moving: bool


@dataclass(frozen=True)
class WorldScore:
    """How the mat stands: every figure counts tieable crossings (not those under clutter)."""

    crossings_true: int
    ties_done: int
    ties_missed: int
    double_ties: int
    ties_off_crossing: int
    tie_error_mm_mean: float | None
    tie_error_mm_max: float | None


class SimWorld:
    """The mat plus its persisted wire state. ``state_path`` is created if absent, loaded if present."""

    def __init__(self, rig: SimRig, state_path: Path) -> None:
        self.rig = rig
        self.mat: Mat = rig.build_mat()
        self.state_path = Path(state_path)
        self._tieable = self.mat.tieable()
        points = np.array([c.tie_point_mm for c in self._tieable]).reshape(-1, 3)
        self._tie_points_base = apply(self.mat.T_base_mat, points) if len(points) else points
        self._tree = cKDTree(self._tie_points_base) if len(points) else None
        self.ties: list[TieRecord] = []
        self.sim_time_s = 0.0
        if self.state_path.exists():
            self._load()
        else:
            self._save()

    @property
    def tie_points_base(self) -> NDArray[np.float64]:
        """(N, 3) true tie points of the tieable crossings, base frame, mm."""
        return self._tie_points_base

    def nearest_crossing(self, position_mm: NDArray[np.float64]) -> tuple[int | None, float]:
        """The tieable crossing nearest to a base-frame point, and the distance (mm)."""
        if self._tree is None:
            return None, float("inf")
        dist, idx = self._tree.query(np.asarray(position_mm, dtype=float))
        return int(self._tieable[int(idx)].index), float(dist)

    def record_tie(self, position_mm: NDArray[np.float64], sim_time_s: float, arm_moving: bool) -> TieRecord:
        """Put wire where the gun's tip is, and persist it before returning."""
        index, dist = self.nearest_crossing(position_mm)
        hit = index is not None and dist <= SCORING_RADIUS_MM and not arm_moving
        record = TieRecord(
            position_mm=tuple(float(x) for x in position_mm),  # type: ignore[arg-type]
            crossing_index=index if hit else None,
            error_mm=dist if hit else None,
            sim_time_s=float(sim_time_s),
            arm_moving=arm_moving,
        )
        self.ties.append(record)
        self.sim_time_s = max(self.sim_time_s, float(sim_time_s))
        self._save()
        return record

    def has_wire_near(self, position_mm: NDArray[np.float64], radius_mm: float = 15.0) -> bool:
        """Whether the crossing within ``radius_mm`` of a point carries a tie (what an inspection sees)."""
        index, dist = self.nearest_crossing(position_mm)
        if index is None or dist > radius_mm:
            return False
        return any(t.crossing_index == index for t in self.ties)

    def note_time(self, sim_time_s: float) -> None:
        self.sim_time_s = max(self.sim_time_s, float(sim_time_s))
        self._save()

    def score(self) -> WorldScore:
        counts: dict[int, int] = {}
        errors = []
        for tie in self.ties:
            if tie.crossing_index is not None:
                counts[tie.crossing_index] = counts.get(tie.crossing_index, 0) + 1
                errors.append(float(tie.error_mm or 0.0))
        true_indices = {c.index for c in self._tieable}
        return WorldScore(
            crossings_true=len(true_indices),
            ties_done=len(counts),
            ties_missed=len(true_indices - set(counts)),
            double_ties=sum(1 for n in counts.values() if n > 1),
            ties_off_crossing=sum(1 for t in self.ties if t.crossing_index is None),
            tie_error_mm_mean=float(np.mean(errors)) if errors else None,
            tie_error_mm_max=float(np.max(errors)) if errors else None,
        )

    def _load(self) -> None:
        try:
            data: dict[str, Any] = json.loads(self.state_path.read_text())
            if data.get("version") != STATE_VERSION:
                raise ValueError(f"unsupported version {data.get('version')!r}")
            if data.get("mat_seed") != self.rig.mat_spec.seed:
                raise ValueError(
                    f"it belongs to mat seed {data.get('mat_seed')}, not {self.rig.mat_spec.seed}"
                )
            self.ties = [
                TieRecord(tuple(t["position_mm"]), t["crossing_index"], t["error_mm"], t["sim_time_s"],
                          t["arm_moving"])
                for t in data["ties"]
            ]
            self.sim_time_s = float(data.get("sim_time_s", 0.0))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.state_path}: corrupt sim world state: {exc}") from None

    def _save(self) -> None:
        data = {
            "version": STATE_VERSION,
            "mat_seed": self.rig.mat_spec.seed,
            "sim_time_s": self.sim_time_s,
            "ties": [asdict(t) for t in self.ties],
        }
        write_json_atomically(self.state_path, data)
