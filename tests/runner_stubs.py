"""Stub ports and a tiny world for testing the job runner in milliseconds, without the simulator.

The world: a flat mat whose top is base z = 0, a camera looking straight down from 700 mm (the camera
sits on the flange, the gun 200 mm down the tool axis), and crossings given in the mat frame, which is
the base frame until a ``StubBase`` moves the base (to where it was asked, off by ``error``). The
stub detector projects the true crossings into each capture with the pinhole model, so the runner's
own geometry (camera pose, acceptance, merging) is exercised for real. ``Faults`` raises a chosen
exception at the n-th call of a named port method.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import numpy as np
from numpy.typing import NDArray

from calibration.calibration_file import CellCalibration, calibration_from_known
from calibration.transforms import invert, make_transform
from cell.guarded_arm import GuardedArm
from cell.job_plan import JobPlan
from cell.journal import Journal
from cell.run_context import RunContext
from cell.runner import JobRunner, RunnerSettings
from cell.runner_ports import NullProgress, NullRecorder
from drivers.ports import ArmStatus, Contact, GunHealth, TieResult, Tool
from motion.envelope import SafetyEnvelope
from motion.height_map import HeightMap
from motion.poses import tool_down_pose
from motion.stations import Station
from motion.tie_motion import TieMotionParams
from motion.tie_planner import TiePathPlanner
from motion.waypoint import Waypoint
from vision.capture import CameraIntrinsics, Capture
from vision.types import Crossing, Detection

INTRINSICS = CameraIntrinsics(160, 120, 100.0, 100.0, 80.0, 60.0)
CAMERA_HEIGHT_MM = 700.0
T_FLANGE_GUN = make_transform(np.eye(3), [0.0, 0.0, 200.0])


class Faults:
    """``raise_at("arm.move_path", 3, exc)`` raises ``exc`` on the third call of that method (1-based);
    ``raise_when("arm.move_path", predicate, exc)`` on its first call for which ``predicate()`` holds.
    ``calls`` counts every call by name."""

    def __init__(self) -> None:
        self.calls: dict[str, int] = {}
        self._plan: dict[tuple[str, int], BaseException] = {}
        self._conditions: list[tuple[str, Callable[[], bool], BaseException]] = []

    def raise_at(self, name: str, n: int, exc: BaseException) -> None:
        self._plan[(name, n)] = exc

    def raise_when(self, name: str, predicate: Callable[[], bool], exc: BaseException) -> None:
        self._conditions.append((name, predicate, exc))

    def check(self, name: str) -> None:
        self.calls[name] = self.calls.get(name, 0) + 1
        planned = self._plan.pop((name, self.calls[name]), None)
        if planned is not None:
            raise planned
        for i, (which, predicate, exc) in enumerate(self._conditions):
            if which == name and predicate():
                del self._conditions[i]
                raise exc


class StubArm:
    """An ArmPort that arrives exactly where commanded (unless told to stop short) and is always still."""

    def __init__(self, faults: Faults, T_base_flange: NDArray[np.float64]) -> None:
        self.faults = faults
        self.T_base_flange = np.array(T_base_flange, dtype=float)
        self.T_flange_tcp = np.eye(4)
        self.protective_stop = False
        self.stop_short_mm = 0.0
        self.moves: list[list[Waypoint]] = []
        self.stops = 0
        self.unlocks = 0

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def status(self) -> ArmStatus:
        self.faults.check("arm.status")
        safety = "PROTECTIVE_STOP" if self.protective_stop else "NORMAL"
        return ArmStatus("RUNNING", safety, self.protective_stop, False, True, 0.0)

    def tcp_pose(self) -> NDArray[np.float64]:
        self.faults.check("arm.tcp_pose")
        return self.T_base_flange @ self.T_flange_tcp

    def flange_pose(self) -> NDArray[np.float64]:
        self.faults.check("arm.flange_pose")
        return self.T_base_flange.copy()

    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        self.faults.check("arm.select_tool")
        self.T_flange_tcp = np.asarray(T_flange_tool, dtype=float)

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        self.move_path([Waypoint(T_base_tcp, speed_mm_s, accel_mm_s2)])

    def move_path(self, waypoints: Sequence[Waypoint]) -> None:
        self.faults.check("arm.move_path")
        self.moves.append(list(waypoints))
        target = np.array(waypoints[-1].T_base_tcp, dtype=float)
        target[2, 3] += self.stop_short_mm
        self.T_base_flange = target @ invert(self.T_flange_tcp)

    def stop(self) -> None:
        self.stops += 1
        self.faults.check("arm.stop")

    def set_teach_mode(self, enabled: bool) -> None:
        return None

    def unlock_protective_stop(self) -> None:
        self.faults.check("arm.unlock_protective_stop")
        self.unlocks += 1
        self.protective_stop = False


class ContactStubArm(StubArm):
    """A StubArm that can end a move on contact: the bars' tops lie ``surface_z_mm`` high (base z)."""

    def __init__(self, faults: Faults, T_base_flange: NDArray[np.float64], surface_z_mm: float = 0.0) -> None:
        super().__init__(faults, T_base_flange)
        self.surface_z_mm = surface_z_mm
        self.contacts = 0

    def move_until_contact(self, T_base_tcp_end: NDArray[np.float64], speed_mm_s: float,
                           accel_mm_s2: float) -> Contact:
        self.faults.check("arm.move_until_contact")
        start = self.T_base_flange @ self.T_flange_tcp
        end = np.array(T_base_tcp_end, dtype=float)
        touched = end[2, 3] <= self.surface_z_mm <= start[2, 3]
        if touched:
            end[2, 3] = self.surface_z_mm
            self.contacts += 1
        self.T_base_flange = end @ invert(self.T_flange_tcp)
        return Contact(touched, end)


class StubCamera:
    """A CameraPort returning a flat mat 700 mm below (depth uint16 mm, ±1 mm noise); ``depth_override``
    edits it."""

    serial = "STUB-CAM"

    def __init__(self, faults: Faults, intrinsics: CameraIntrinsics = INTRINSICS) -> None:
        self.faults = faults
        self.intrinsics = intrinsics
        self.depth_override: Callable[[NDArray[np.uint16]], None] | None = None
        self.frames = 0

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def capture(self) -> Capture:
        self.faults.check("camera.capture")
        self.frames += 1
        h, w = self.intrinsics.height, self.intrinsics.width
        noise = np.random.default_rng(self.frames).integers(-1, 2, (h, w))  # a real sensor never repeats a frame
        depth = (CAMERA_HEIGHT_MM + noise).astype(np.uint16)
        if self.depth_override is not None:
            self.depth_override(depth)
        return Capture(np.zeros((h, w, 3), np.uint8), depth, self.intrinsics, serial=self.serial,
                       timestamp_s=float(self.frames))


@dataclass
class StubSite:
    """Where the arm's base truly stands on the mat (4x4, mm)."""

    T_mat_base: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))


class StubBase:
    """A BasePort that lands ``error`` (a 4x4 in the base frame) off where it was asked."""

    kind = "manual"

    def __init__(self, faults: Faults, site: StubSite, error: NDArray[np.float64]) -> None:
        self.faults, self.site, self.error = faults, site, error
        self.moves: list[str] = []

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def move_to(self, T_mat_base: NDArray[np.float64], label: str) -> None:
        self.faults.check("base.move_to")
        self.moves.append(label)
        self.site.T_mat_base = np.asarray(T_mat_base, dtype=float) @ self.error


class StubGun:
    """A GunPort that records where (mat frame) the TCP was when it fired; ``results`` (if given) are
    returned in turn."""

    def __init__(self, faults: Faults, arm: StubArm, site: StubSite | None = None) -> None:
        self.faults = faults
        self.arm = arm
        self.site = site or StubSite()
        self.fired_at: list[NDArray[np.float64]] = []
        self.results: list[TieResult] = []
        self.switched_off = 0
        self.during_tie: Callable[[], None] | None = None
        self.misfires: set[int] = set()  # the n-th ties (1-based) that report ok but put no wire down
        self.ties = 0

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def tie(self) -> TieResult:
        self.faults.check("gun.tie")
        self.ties += 1
        if self.ties in self.misfires:
            return TieResult(ok=True, duration_s=0.8)
        self.fired_at.append((self.site.T_mat_base @ self.arm.T_base_flange @ T_FLANGE_GUN)[:3, 3].copy())
        if self.during_tie is not None:
            self.during_tie()
        return self.results.pop(0) if self.results else TieResult(ok=True, duration_s=0.8)

    def emergency_off(self) -> None:
        self.switched_off += 1

    def health(self) -> GunHealth:
        return GunHealth(ready=True, detail="stub gun", fires=self.ties)


class StubClock:
    """A JobClock on simulated time: waits and charged software time advance it."""

    name = "sim"

    def __init__(self) -> None:
        self.t = 0.0
        self.waited = 0.0
        self.charged = 0.0

    def now(self) -> float:
        return self.t

    def wait(self, seconds: float) -> None:
        self.waited += seconds
        self.t += seconds

    def charge(self, seconds: float) -> None:
        self.charged += seconds
        self.t += seconds


class RecordingRecorder(NullRecorder):
    """A Recorder that keeps the transitions and events it was given."""

    def __init__(self) -> None:
        self.transitions: list[str] = []
        self.events: list[str] = []

    def transition(self, text: str) -> None:
        self.transitions.append(text)

    def event(self, text: str, level: str = "INFO") -> None:
        self.events.append(text)


@dataclass
class ScriptedOperator:
    """Answers pauses and unlocks from lists (True = go on); records what it was asked."""

    continue_answers: list[bool] = field(default_factory=list)
    unlock_answers: list[bool] = field(default_factory=list)
    asked: list[str] = field(default_factory=list)

    def continue_after_pause(self) -> bool:
        self.asked.append("pause")
        return self.continue_answers.pop(0) if self.continue_answers else False

    def confirm_unlock(self, reason: str) -> bool:
        self.asked.append("unlock")
        return self.unlock_answers.pop(0) if self.unlock_answers else False

    def move_base(self, instruction: str) -> bool:
        self.asked.append("move base")
        return True


@dataclass
class StubInspector:
    """Looks at the mat: wire is where the gun fired (within 15 mm), or where ``wire_at`` says (ties from
    before this run); counts the questions."""

    gun: StubGun | None = None
    wire_at: list[NDArray[np.float64]] = field(default_factory=list)
    asked: int = 0

    def has_wire(self, position_mm: NDArray[np.float64], why: str) -> bool:
        self.asked += 1
        fired = [*self.wire_at, *(self.gun.fired_at if self.gun is not None else [])]
        return any(float(np.linalg.norm(np.asarray(p) - position_mm)) <= 15.0 for p in fired)


def station(index: int, centre_x_mm: float, half_extent_mm: tuple[float, float] = (400.0, 300.0),
            margin_mm: float = 50.0) -> Station:
    """A look-down station 700 mm above the mat at (centre_x, 0)."""
    T_base_camera = tool_down_pose([centre_x_mm, 0.0, CAMERA_HEIGHT_MM])
    a, b = half_extent_mm
    corners = np.array([[-a, -b], [a, -b], [a, b], [-a, b]]) + [centre_x_mm, 0.0]
    return Station(index, T_base_camera, T_base_camera, np.array([centre_x_mm, 0.0]), 0.0, half_extent_mm,
                   margin_mm, corners)


def grid(xs: Sequence[float], ys: Sequence[float]) -> NDArray[np.float64]:
    return np.array([[x, y, 0.0] for x in xs for y in ys])


class ProjectingDetector:
    """Detects the world's crossings that the capture's camera sees, by projecting their true points."""

    def __init__(self, crossings_mat_mm: NDArray[np.float64], faults: Faults, site: StubSite | None = None) -> None:
        self.crossings = np.asarray(crossings_mat_mm, dtype=float)
        self.faults = faults
        self.site = site or StubSite()
        self.tied: dict[tuple[float, float], float] = {}  # (x, y) of crossings seen tied -> confidence
        self.wire_at: list[NDArray[np.float64]] = []  # where ties were made (mat frame): seen tied, for sure
        self.close_look_tied: float | None = None  # what a close look sees of ``tied`` (None: the same)

    def __call__(self, capture: Capture) -> Detection:
        self.faults.check("detect")
        assert capture.T_base_camera is not None
        T_camera_mat = invert(self.site.T_mat_base @ capture.T_base_camera)
        found = []
        K = capture.intrinsics
        for p in self.crossings:
            x, y, z = T_camera_mat[:3, :3] @ p + T_camera_mat[:3, 3]
            u, v = K.fx * x / z + K.cx, K.fy * y / z + K.cy
            if 0 <= u < K.width and 0 <= v < K.height:
                tied = self.tied.get((float(p[0]), float(p[1])))
                if tied is not None and self.close_look_tied is not None and z < CAMERA_HEIGHT_MM - 100.0:
                    tied = self.close_look_tied
                if any(float(np.linalg.norm(p - w)) < 5.0 for w in self.wire_at):
                    tied = 0.95
                found.append(Crossing(float(u), float(v), 0.9, np.array([x, y, z]), 0.0,
                                      np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                                      tied is not None and tied >= 0.5, tied or 0.0))
        return Detection(tuple(found), CAMERA_HEIGHT_MM, "stub")


@dataclass
class RunnerRig:
    """Everything a JobRunner is built from, each part reachable by the tests."""

    tmp: Path
    crossings_mat_mm: NDArray[np.float64]
    stations: list[Station]
    plan: JobPlan | None = None
    """Placements for a base that moves (None: one placement of ``stations``, a fixed base)."""
    base_error: NDArray[np.float64] = field(default_factory=lambda: make_transform(
        np.array([[np.cos(0.02), -np.sin(0.02), 0.0], [np.sin(0.02), np.cos(0.02), 0.0], [0.0, 0.0, 1.0]]),
        [23.0, -17.0, 0.0]))
    faults: Faults = field(default_factory=Faults)
    operator: ScriptedOperator = field(default_factory=ScriptedOperator)
    inspector: StubInspector = field(default_factory=StubInspector)
    settings: RunnerSettings = field(default_factory=lambda: RunnerSettings(verify_ties=False))
    """The runner's policy; the look back at each tour's ties is off unless a test turns it on (it takes
    frames of its own)."""
    envelope_box: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (-1000.0, -1000.0, -50.0), (2000.0, 1000.0, 1200.0))
    height_map: HeightMap | None = None

    def __post_init__(self) -> None:
        self.site = StubSite()
        self.base = StubBase(self.faults, self.site, self.base_error)
        self.arm = StubArm(self.faults, tool_down_pose([0.0, 0.0, CAMERA_HEIGHT_MM]))
        self.camera = StubCamera(self.faults)
        self.gun = StubGun(self.faults, self.arm, self.site)
        self.inspector.gun = self.gun
        self.current: JobRunner | None = None
        self.recorder = RecordingRecorder()
        self.detector = ProjectingDetector(self.crossings_mat_mm, self.faults, self.site)
        self.detector.wire_at = self.gun.fired_at
        self.calibration: CellCalibration = calibration_from_known(
            StubCamera.serial, INTRINSICS, np.eye(4), make_transform(np.eye(3), [0.0, 30.0, 150.0]), T_FLANGE_GUN)
        self.journal = Journal(self.tmp, create=not (self.tmp / "journal.sqlite").exists())
        self.clock = StubClock()

    def in_state(self, state: object) -> Callable[[], bool]:
        """A predicate for ``Faults.raise_when``: the runner is in ``state``."""
        return lambda: self.current is not None and self.current.machine.state is state

    def runner(self) -> JobRunner:
        lo, hi = self.envelope_box
        guarded = GuardedArm(self.arm, SafetyEnvelope(lo, hi, 0.0, -10.0), np.zeros((1, 3)))
        planner = TiePathPlanner(TieMotionParams(), 300.0, 1000.0)
        plan = self.plan or JobPlan.fixed(self.stations)
        context = RunContext(camera=self.camera, arm=guarded, gun=self.gun,
                             base=self.base if len(plan.placements) > 1 else None,
                             calibration=self.calibration, plan=plan, planner=planner,
                             detect=self.detector, journal=self.journal, recorder=self.recorder,
                             progress=NullProgress(), operator=self.operator, inspector=self.inspector,
                             run_dir=self.tmp, settings=self.settings, clock=self.clock, evaluation=None,
                             mat_top_z_mm=0.0, tie_reach=None, height_map=self.height_map)
        self.current = JobRunner(context)
        return self.current
