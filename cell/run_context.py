"""What the runner's steps share: the ports, the plan, the policy settings, and where the job stands.

The journal keeps every crossing in the mat frame (the first placement's base frame). The arm works in
the base frame of the placement it stands at, whose pose in the mat frame is ``T_mat_base``: the plan's
for the first placement (the identity), the measured one (re-localisation) for every later one. The
conversions live here, in one place.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibration.calibration_file import CellCalibration
from cell.acceptance import AcceptanceRules
from cell.background import Background
from cell.devices import JobClock, TieInspector
from cell.evaluation import EvaluationPort
from cell.frame_checks import FrameLimits
from cell.guarded_arm import GuardedArm
from cell.job_plan import JobPlan, PlacementPlan
from cell.journal import Journal
from cell.journal_records import JournalCrossing
from cell.runner_ports import Operator, ProgressSink, Recorder, TiePlanner
from drivers.errors import DeviceError
from drivers.ports import BasePort, CameraPort, GunPort, JointReadingArm
from motion.height_map import HeightMap
from motion.move_cost import MoveProfile, waypoints_time_s
from motion.poses import tool_down_pose
from motion.stations import Station
from motion.tie_motion import yaw_of
from motion.tie_planner import TouchOff
from motion.tie_reach import TieReach
from motion.waypoint import Waypoint
from vision import Detection
from vision.capture import Capture
from vision.clearance import ClearanceParams

MAX_TIE_ATTEMPTS = 2
"""How many times the gun may be fired at one crossing before it is reported failed."""


PathCheck = Callable[[NDArray[np.float64], Sequence[Waypoint], NDArray[np.float64], NDArray[np.float64] | None],
                    bool]
"""(start TCP pose, waypoints, T_flange_tcp, the arm's joints if it reports them) -> whether the arm can
follow the path's straight moves."""
HUB_XY_MM = (650.0, 0.0)
"""A point in front of the arm's base (base frame, mm) that every working pose can be reached from."""


class PathUnreachableError(RuntimeError):
    """No path the arm can follow (within reach, clear of singularities) leads where the job needs it."""


class FrameMismatchError(DeviceError):
    """The camera delivers frames of another size than its calibration was made for."""


class FrameRejectedError(DeviceError):
    """The camera kept delivering frames unfit to tie from (stale, torn, biased) at one station."""


class ContactDriftError(Exception):
    """The gun's nose met the bar (or nothing) too far from where the depth said it would: the
    calibration no longer holds. The job pauses; the operator recalibrates, or skips this crossing."""

    def __init__(self, crossing_id: int, message: str) -> None:
        super().__init__(message)
        self.crossing_id = crossing_id


class TiesWithoutWireError(Exception):
    """Many of a tour's ties show no wire when looked at again: not the odd misfire but wire landing off
    the crossings (a calibration gone wrong) or a failing gun. Tying them again would only repeat it, so
    the job stops for the operator."""


@dataclass(frozen=True)
class RunnerSettings:
    """The interlock's tolerance (mm), what a station accepts, what frames are fit, the gun's room, the
    travel profile that ranks tie orders, the touch-off, the settling wait before a frame (s), and whether
    the ties of a tour are looked at again before it is done."""

    at_pose_tolerance_mm: float = 0.5
    acceptance: AcceptanceRules = field(default_factory=AcceptanceRules)
    frames: FrameLimits = field(default_factory=FrameLimits)
    clearance: ClearanceParams = field(default_factory=ClearanceParams)
    travel: MoveProfile = field(default_factory=MoveProfile)
    touch_off: TouchOff | None = None
    settle_s: float = 0.25
    verify_ties: bool = True


@dataclass
class RunStats:
    """Wall time the software itself spent (detection, planning, the runner), excluding device calls; and
    what the touch-offs and the base's moves measured."""

    detect_s: float = 0.0
    plan_s: float = 0.0
    device_s: float = 0.0
    wall_s: float = 0.0
    charged_s: float = 0.0
    """The software's time on the job's critical path (the steps' own computing), booked on its clock."""
    relocation_s: float = 0.0
    touch_off_s: float = 0.0
    ties_fired: int = 0
    contact_drifts_mm: list[float] = field(default_factory=list)
    job_time_by_state_s: dict[str, float] = field(default_factory=dict)
    """The job clock's time by the state it passed in."""
    motion_planned_s: float = 0.0
    """The planner's own estimate of the arm's moves (rest to rest, blends ignored)."""
    motion_measured_s: float = 0.0
    """The same moves as the job clock timed them."""

    @property
    def software_s(self) -> float:
        return max(0.0, self.wall_s - self.device_s)


@dataclass
class RunContext:
    """The runner's ports and policy (fixed for a part of a job) and where the job stands (changing)."""

    camera: CameraPort
    arm: GuardedArm
    gun: GunPort
    base: BasePort | None
    calibration: CellCalibration
    plan: JobPlan
    planner: TiePlanner
    detect: Callable[[Capture], Detection]
    journal: Journal
    recorder: Recorder
    progress: ProgressSink
    operator: Operator
    inspector: TieInspector
    run_dir: Path
    settings: RunnerSettings
    clock: JobClock
    evaluation: EvaluationPort | None
    mat_top_z_mm: float | None
    tie_reach: TieReach | None
    height_map: HeightMap | None
    path_feasible: PathCheck | None = None
    """Whether the arm can follow a path's straight moves (``motion.path_reach``); None: not checked."""
    background: Background | None = None
    """Where the record's writing goes so as not to hold the cell up (None: done in line)."""
    stats: RunStats = field(default_factory=RunStats)
    placement: PlacementPlan | None = None
    T_mat_base: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    station_pos: int = 0
    capture: Capture | None = None
    at_tie: NDArray[np.float64] | None = None
    queue: list[JournalCrossing] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)
    contact_drift: dict[int, float] = field(default_factory=dict)
    _device_depth: int = 0

    # -- where the job stands ----------------------------------------------------------------------
    @property
    def here(self) -> PlacementPlan:
        assert self.placement is not None, "no placement chosen yet"
        return self.placement

    @property
    def station(self) -> Station:
        return self.here.stations[self.station_pos]

    def later_stations(self) -> list[Station]:
        """The stations after the current one, of this placement (later placements' stations stand in
        other base frames; their crossings are owned once they are there)."""
        return list(self.here.stations[self.station_pos + 1:])

    # -- frames ----------------------------------------------------------------------------------
    def to_base(self, points_mat_mm: ArrayLike) -> NDArray[np.float64]:
        """Mat-frame points (N, 3) in the base frame of the placement the arm stands at."""
        T = np.linalg.inv(self.T_mat_base)
        return np.asarray(points_mat_mm, dtype=float).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]

    def to_mat(self, points_base_mm: ArrayLike) -> NDArray[np.float64]:
        T = self.T_mat_base
        return np.asarray(points_base_mm, dtype=float).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]

    @property
    def base_yaw_in_mat_rad(self) -> float:
        """How far the base is turned in the mat frame (rad): a yaw in the base frame plus this is in mat's."""
        return float(np.arctan2(self.T_mat_base[1, 0], self.T_mat_base[0, 0]))

    # -- accounting ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def device(self) -> Iterator[None]:
        """Device calls inside are counted apart from the software's own time (once, when nested)."""
        self._device_depth += 1
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._device_depth -= 1
            if self._device_depth == 0:
                self.stats.device_s += time.perf_counter() - t0

    def feasible_or_via_hub(self, T_now: NDArray[np.float64], plan: Callable[[NDArray[np.float64]], list[Waypoint]]
                            ) -> list[Waypoint]:
        """The path ``plan(T_now)`` if the arm can follow its straight moves; else the way through the hub
        (in front of the base, at the height the arm is at, turned as it is or as it ends; or at the end's
        height): ``plan`` from there; else, for an arm that reports its joints, ``plan`` after a full turn
        of the tool in place (either way), which unwinds a last wrist joint wound near its limit.

        Raises:
            PathUnreachableError: neither way is open.
        """
        T_flange_tcp = self.calibration.T_flange_gun
        direct = plan(T_now)
        if self.path_feasible is None:
            return direct
        joints = self._arm_joints()
        if self.path_feasible(T_now, direct, T_flange_tcp, joints):
            return direct
        end = np.asarray(direct[-1].T_base_tcp, dtype=float)
        # In at the height it is at, then on; else turned to where it ends first; else at the end's height.
        for z, yaw in ((T_now[2, 3], yaw_of(T_now)), (T_now[2, 3], yaw_of(end)), (end[2, 3], yaw_of(end))):
            hub = tool_down_pose([*HUB_XY_MM, z], yaw)
            via = [*self.planner.station_move(T_now, hub), *plan(hub)]
            if self.path_feasible(T_now, via, T_flange_tcp, joints):
                return via
        for turn in ((-2.0 * np.pi, 2.0 * np.pi) if joints is not None else ()):
            via = [*self.planner.turn_in_place(T_now, turn), *direct]
            if self.path_feasible(T_now, via, T_flange_tcp, joints):
                return via
        at = "" if joints is None else f" (joints {np.round(np.degrees(joints), 1).tolist()} deg)"
        raise PathUnreachableError(f"the arm can't go straight from {np.round(T_now[:3, 3]).tolist()}{at} to "
                                   f"{np.round(end[:3, 3]).tolist()} mm, nor through the hub at "
                                   f"{list(HUB_XY_MM)} mm: out of reach or through a singularity")

    def path_is_feasible(self, T_now: NDArray[np.float64], waypoints: Sequence[Waypoint]) -> bool:
        """Whether the arm can follow ``waypoints``' straight moves from ``T_now`` (True without a check)."""
        if self.path_feasible is None:
            return True
        return self.path_feasible(T_now, waypoints, self.calibration.T_flange_gun, self._arm_joints())

    def _arm_joints(self) -> NDArray[np.float64] | None:
        """The arm's measured joints, where its driver reports them (``JointReadingArm``)."""
        arm = self.arm.raw
        if not isinstance(arm, JointReadingArm):
            return None
        with self.device():
            q = np.asarray(arm.joints, dtype=float)
        return q if q.shape == (6,) and np.all(np.isfinite(q)) else None

    def move_arm(self, waypoints: list[Waypoint]) -> None:
        """Send one path (checked by the GuardedArm), recorded, timed against the planner's estimate."""
        self.recorder.arm_path(waypoints)
        with self.device():
            started = self.clock.now()
            estimate = waypoints_time_s(self.arm.tcp_pose()[:3, 3], waypoints)
            self.arm.move_path(waypoints)
            self.stats.motion_planned_s += estimate
            self.stats.motion_measured_s += self.clock.now() - started

    def warn(self, text: str) -> None:
        self.recorder.event(text, level="WARN")
        self.progress.warn(text)
