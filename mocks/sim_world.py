"""The simulated mat's physical state: which crossings carry wire, and where every wire landed.

This state lives in a JSON file in the run folder and is rewritten atomically after every tie, before the
sim gun reports the tie done, just as wire stays on a real mat whatever happens to the process that
tied it. A killed run therefore can't forget a tie it made, and a resumed run is scored on the whole job.

Every tie fired is scored against the nearest true tie point, however far (no cut-off): the wire
catches a crossing only when the gun's tip is within its nose's capture distance of it, the arm was
still, and no clutter blocked the nose (``mocks.gun_nose``).

The arm's base can be moved (a cart, a crane-set base, a rail carriage). The world's own frame, the
site frame, is the base frame of the arm where the world was made; the mat never moves in it. The
base's true pose in it, ``T_site_base``, persists with the wire state, and ties are kept in the site
frame, so a mat tied from several placements is scored as one.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from calibration.atomic_file import write_json_atomically
from calibration.transforms import apply, invert
from mocks.gun_nose import GunNose
from mocks.mat import Mat
from mocks.rig import SimRig

STATE_VERSION = 3
INSPECTION_RADIUS_MM = 15.0
"""How far from a point an inspection looks for the crossing it is asked about (mm)."""
SKIP_MATCH_RADIUS_MM = 25.0
"""A crossing the cell reported skipped within this distance of a true one accounts for it (mm)."""


@dataclass(frozen=True)
class TieRecord:
    """One tie the gun made: where its tip was (site frame, mm), the nearest crossing the nose can tie and
    the distance to its tie point (mm), whether the wire caught it, and when (sim time)."""

    position_mm: tuple[float, float, float]
    nearest_crossing: int | None
    error_mm: float | None
    caught: bool
    sim_time_s: float
    arm_moving: bool
    blocked: bool

    @property
    def crossing_index(self) -> int | None:
        """The crossing this tie put wire on, or None if the wire caught nothing."""
        return self.nearest_crossing if self.caught else None


@dataclass(frozen=True)
class WorldScore:
    """How the mat stands, counting the crossings the gun's nose can tie. ``ties_lost`` are those neither
    tied nor at a position the cell reported as skipped; the errors cover every tie fired (mm)."""

    crossings_true: int
    ties_done: int
    ties_missed: int
    ties_lost: int
    double_ties: int
    ties_off_crossing: int
    tie_error_mm_mean: float | None
    tie_error_mm_p95: float | None
    tie_error_mm_max: float | None
    off_crossing: tuple[tuple[tuple[float, float, float], float | None], ...] = ()
    """Each tie whose wire caught nothing: where the gun's tip was (base, mm) and how far from the nearest
    crossing it could tie (mm)."""


class SimWorld:
    """The mat plus its persisted wire state and the base's pose. ``state_path`` is created if absent,
    loaded if present."""

    def __init__(self, rig: SimRig, state_path: Path, nose: GunNose | None = None) -> None:
        self.rig = rig
        self.nose = nose or GunNose()
        self._site_mat: Mat = rig.build_mat()  # the mat in the site frame
        self.T_site_base = np.eye(4)
        self.state_path = Path(state_path)
        self._tieable = self.nose.reachable(self._site_mat)
        points = np.array([c.tie_point_mm for c in self._tieable]).reshape(-1, 3)
        self._tie_points_site = apply(self._site_mat.T_base_mat, points) if len(points) else points
        self._tree = cKDTree(self._tie_points_site) if len(points) else None
        self.ties: list[TieRecord] = []
        self.cycles_without_wire = 0
        """Gun cycles that put no wire round the bars (misfires): the gun's fire counter counts them too."""
        self.sim_time_s = 0.0
        self.mat = self._site_mat
        if self.state_path.exists():
            self._load()
        else:
            self._save()

    def place_base(self, T_site_base: NDArray[np.float64]) -> None:
        """The base now stands at ``T_site_base`` (4x4, mm): the mat as the arm sees it moves; persisted."""
        self.T_site_base = np.array(T_site_base, dtype=float)
        self.mat = replace(self._site_mat, T_base_mat=invert(self.T_site_base) @ self._site_mat.T_base_mat)
        self._save()

    @property
    def tie_points_site(self) -> NDArray[np.float64]:
        """(N, 3) true tie points of the crossings the nose can tie, site frame (the cell's mat frame), mm."""
        return self._tie_points_site.copy()

    @property
    def tie_points_base(self) -> NDArray[np.float64]:
        """(N, 3) true tie points of the crossings the nose can tie, in the base frame where it stands, mm."""
        return apply(invert(self.T_site_base), self._tie_points_site)

    def nearest_crossing(self, position_mm: NDArray[np.float64]) -> tuple[int | None, float]:
        """The tieable crossing nearest to a base-frame point, and the distance (mm)."""
        return self._nearest_site(apply(self.T_site_base, np.asarray(position_mm, dtype=float)))

    def _nearest_site(self, site_mm: NDArray[np.float64]) -> tuple[int | None, float]:
        if self._tree is None:
            return None, float("inf")
        dist, idx = self._tree.query(site_mm)
        return int(self._tieable[int(idx)].index), float(dist)

    def tied_crossings(self) -> frozenset[int]:
        """Indices (``Mat.crossings``) of the crossings that carry wire."""
        return frozenset(t.crossing_index for t in self.ties if t.crossing_index is not None)

    def record_tie(self, position_mm: NDArray[np.float64], sim_time_s: float, arm_moving: bool) -> TieRecord:
        """Put wire where the gun's tip is (base frame, mm), and persist it before returning."""
        site = apply(self.T_site_base, np.asarray(position_mm, float))
        index, dist = self._nearest_site(site)
        blocked = self.nose.blocked(self._site_mat, apply(invert(self._site_mat.T_base_mat), site))
        caught = index is not None and dist <= self.nose.capture_mm and not arm_moving and not blocked
        record = TieRecord(
            position_mm=tuple(float(x) for x in site),  # type: ignore[arg-type]
            nearest_crossing=index, error_mm=dist if index is not None else None, caught=caught,
            sim_time_s=float(sim_time_s), arm_moving=arm_moving, blocked=blocked,
        )
        self.ties.append(record)
        self.sim_time_s = max(self.sim_time_s, float(sim_time_s))
        self._save()
        return record

    def record_cycle_without_wire(self) -> None:
        """A gun cycle that put no wire round the bars (a misfire), persisted: the gun's counter counts it."""
        self.cycles_without_wire += 1
        self._save()

    def has_wire_near(self, position_mm: NDArray[np.float64], radius_mm: float = INSPECTION_RADIUS_MM) -> bool:
        """Whether the crossing within ``radius_mm`` of a site-frame point (the cell's mat frame) carries a
        tie (what an inspection sees)."""
        index, dist = self._nearest_site(np.asarray(position_mm, dtype=float))
        return index is not None and dist <= radius_mm and index in self.tied_crossings()

    def note_time(self, sim_time_s: float) -> None:
        self.sim_time_s = max(self.sim_time_s, float(sim_time_s))
        self._save()

    def score(self, skipped_positions_mm: NDArray[np.float64] | None = None) -> WorldScore:
        """The mat's score. ``skipped_positions_mm`` (N, 3, site frame: the cell's mat frame, which is the first
        placement's base frame) are crossings the cell reported as not tied, with a reason: an untied
        crossing near one of them is missed but not lost."""
        counts: dict[int, int] = {}
        for tie in self.ties:
            if tie.crossing_index is not None:
                counts[tie.crossing_index] = counts.get(tie.crossing_index, 0) + 1
        errors = np.array([t.error_mm for t in self.ties if t.error_mm is not None], dtype=float)
        untied = [c for c in self._tieable if c.index not in counts]
        skipped = np.zeros((0, 3)) if skipped_positions_mm is None else np.asarray(skipped_positions_mm, float)
        reported = cKDTree(skipped.reshape(-1, 3)) if len(skipped) else None
        lost = 0
        for crossing in untied:
            point = apply(self._site_mat.T_base_mat, crossing.tie_point_mm)
            lost += reported is None or reported.query(point)[0] > SKIP_MATCH_RADIUS_MM
        return WorldScore(
            crossings_true=len(self._tieable),
            ties_done=len(counts),
            ties_missed=len(untied),
            ties_lost=lost,
            double_ties=sum(1 for n in counts.values() if n > 1),
            ties_off_crossing=sum(1 for t in self.ties if not t.caught),
            tie_error_mm_mean=float(np.mean(errors)) if errors.size else None,
            tie_error_mm_p95=float(np.percentile(errors, 95)) if errors.size else None,
            tie_error_mm_max=float(np.max(errors)) if errors.size else None,
            off_crossing=tuple((t.position_mm, t.error_mm) for t in self.ties if not t.caught),
        )

    def _load(self) -> None:
        try:
            data: dict[str, Any] = json.loads(self.state_path.read_text())
            if data.get("version") != STATE_VERSION:
                raise ValueError(f"unsupported version {data.get('version')!r}")
            if data.get("mat_seed") != self.rig.mat_spec.seed:
                raise ValueError(f"it belongs to mat seed {data.get('mat_seed')}, not {self.rig.mat_spec.seed}")
            self.ties = [TieRecord(tuple(t["position_mm"]), t["nearest_crossing"], t["error_mm"], bool(t["caught"]),
                                   float(t["sim_time_s"]), bool(t["arm_moving"]), bool(t["blocked"]))
                         for t in data["ties"]]
            self.sim_time_s = float(data.get("sim_time_s", 0.0))
            self.cycles_without_wire = int(data.get("cycles_without_wire", 0))
            T = np.asarray(data["T_site_base"], dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError("T_site_base is not a finite 4x4 matrix")
            self.T_site_base = T
            self.mat = replace(self._site_mat, T_base_mat=invert(T) @ self._site_mat.T_base_mat)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.state_path}: corrupt sim world state: {exc}") from None

    def _save(self) -> None:
        data = {"version": STATE_VERSION, "mat_seed": self.rig.mat_spec.seed, "sim_time_s": self.sim_time_s,
                "cycles_without_wire": self.cycles_without_wire, "T_site_base": self.T_site_base.tolist(),
                "ties": [asdict(t) for t in self.ties]}
        write_json_atomically(self.state_path, data)
