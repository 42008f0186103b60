"""What the fake controller runs instead of ur_rtde's uploaded control script.

The client uploads ``def rtde_control(): ... end`` (about 42 KB of URScript). We do not interpret
URScript; we run a loop that behaves as that script's main loop does, talking to the client through
the same RTDE registers:

* ``output_int_register_0``: 1 = ready for a command, 2 = done with it;
* ``input_int_register_0``: the command id written by the client (0 = clear);
* ``input_double_register_0..7``, ``input_int_register_1``: arguments (pose, speed, accel, async);
* ``output_int_register_1``, ``output_double_register_0..5``: results;
* ``output_int_register_2``: async progress (op id bits 24-30, counter 16-22, running bit 15).

Contact detection (commands 62 start, 63 stop, 64 read; PolyScope 5.4+) is the script's contact
thread: see ``mocks.ur_controller.contact``. ``moveUntilContact`` (51) is not simulated.

From the script text we take only two things: the register offset (0, or 24 with
``FLAG_UPPER_RANGE_REGISTERS``) and the path that ``moveL(path)`` injects after ``# inject move path``
(tab-indented lines, up to the first line that is not). Anything the fake cannot read there, or a
program that is not ur_rtde's control script, is a ``ScriptError``: the program does not start, as a
real controller refuses a script that does not compile, instead of running with part of a path dropped.

A real controller also refuses overlapping blends at run time: a blend radius larger than half of
either segment it joins stops the program ("overlapping blends") before the arm enters it. The fake
checks that when a path starts (``check_blends``).
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass

import numpy as np

from calibration.transforms import invert
from drivers.ur_codes import RuntimeState
from drivers.ur_units import m_to_mm, pose_from_ur, pose_to_ur
from mocks.trajectory import OverlappingBlendsError, fitted_blends
from mocks.ur_controller.kinematics import flange_from_joints, joints_from_flange
from mocks.ur_controller.model import RobotModel
from mocks.ur_controller.motion import JointCurve, Leg, Motion, Trapezoid, linear_motion
from motion.waypoint import Waypoint

CYCLE_S = 0.002  # one controller cycle (URScript sync()), wall-clock

MOVEJ, MOVEJ_IK, MOVEL, MOVEL_FK = 1, 2, 3, 4
TEACH_MODE, END_TEACH_MODE = 18, 19
SET_TCP, PROTECTIVE_STOP, STOPL, STOPJ, GET_TCP_OFFSET = 29, 31, 33, 34, 40
MOVE_PATH, IS_STEADY, FREEDRIVE_MODE, END_FREEDRIVE_MODE = 45, 47, 52, 53
GET_ACTUAL_TOOL_FLANGE_POSE, WATCHDOG, STOP_SCRIPT = 58, 99, 255
START_CONTACT_DETECTION, STOP_CONTACT_DETECTION, READ_CONTACT_DETECTION = 62, 63, 64
# The script answers these at once and stays ready (real-time commands: servo, speed, force, ...).
REALTIME_COMMANDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, GET_ACTUAL_TOOL_FLANGE_POSE, 66, 67, 68, 69, 70, 71,
                               WATCHDOG})

_NUM = r"[-+0-9.eE]+"
_PATH_LINE = re.compile(
    rf"^\s*(movel|movej|movep)\((p?)\[({_NUM}(?:,{_NUM}){{5}})\],a=({_NUM}),v=({_NUM}),r=({_NUM})\)\s*$")


@dataclass(frozen=True)
class PathEntry:
    """One ``movel``/``movej`` line of an injected path, in UR units as the client wrote them."""

    move: str
    is_pose: bool
    target: tuple[float, ...]
    accel: float
    speed: float
    blend: float


class ScriptError(ValueError):
    """An uploaded script the fake cannot run (it would not compile, or it is not ur_rtde's)."""


CONTROL_SCRIPT_HEADER = "def rtde_control():"
_SIGNAL_LINE = re.compile(r"^\tsignal_async_progress\(\d+\)\s*$")
#: Rounding slack for the blend check: ur_rtde writes path values with 6 significant digits (<= 1 µm
#: at the arm's reach), so a radius of exactly half a segment may come out a hair above it.
BLEND_TOLERANCE_MM = 0.01


def parse_script(text: str) -> tuple[int, list[PathEntry]]:
    """The register offset and the injected path of an uploaded control script.

    Raises:
        ScriptError: not ur_rtde's control script, or an injected path line the fake cannot read.
    """
    if not text.lstrip().startswith(CONTROL_SCRIPT_HEADER):
        first = text.lstrip().split("\n", 1)[0][:60]
        raise ScriptError(f"program {first!r} is not ur_rtde's control script; the fake runs no other URScript")
    offset = 24 if re.search(r"# int register offset\n\s*24", text) else 0
    path: list[PathEntry] = []
    marker = text.find("# inject move path\n")
    if marker >= 0:
        for k, line in enumerate(text[marker:].splitlines()[1:], start=1):
            if not line.startswith("\t"):
                break  # the end of what the client injected
            if _SIGNAL_LINE.match(line):
                continue
            m = _PATH_LINE.match(line)
            if m is None:
                raise ScriptError(f"syntax error in the injected path, line {k}: {line.strip()[:80]!r}")
            try:
                entry = PathEntry(m.group(1), m.group(2) == "p", tuple(float(v) for v in m.group(3).split(",")),
                                  float(m.group(4)), float(m.group(5)), float(m.group(6)))
            except ValueError as exc:
                raise ScriptError(f"bad number in the injected path, line {k}: {line.strip()[:80]!r}") from exc
            path.append(entry)
    return offset, path


def check_blends(start_tcp: np.ndarray, targets: list[tuple[np.ndarray, float, float, float]]) -> str | None:
    """Why a linear path with blends would stop the program (None if it would not).

    ``targets`` are (T_base_tcp 4x4 mm, speed, accel, blend mm); the blend of the last waypoint is
    ignored (the path ends at rest). A blend may use at most half of each segment it joins (the rule of
    ``mocks.trajectory.fitted_blends``, with ``BLEND_TOLERANCE_MM`` for the client's rounding).
    """
    waypoints = [Waypoint(np.asarray(T, dtype=float), float(v), float(a), float(r)) for T, v, a, r in targets]
    try:
        fitted_blends(np.asarray(start_tcp, dtype=float), waypoints, BLEND_TOLERANCE_MM)
    except OverlappingBlendsError as exc:
        return str(exc)
    return None


class ControlProgram(threading.Thread):
    """One run of the control script; ends when stopped (command 255), halted by safety, or replaced."""

    def __init__(self, model: RobotModel, script: str) -> None:
        """Raises ScriptError (before anything changes) if the script cannot run."""
        super().__init__(name="ur-fake-program", daemon=True)
        self.model = model
        self.offset, self.path = parse_script(script)
        with model.lock:
            model.program_generation += 1
            self.generation = model.program_generation
            model.runtime_state = RuntimeState.PLAYING
        self._async_op_id = 0
        self._async_counter = 0
        self._async_motion = False  # an asynchronous move is under way; signal "finished" when it ends

    # ----- registers -------------------------------------------------------------------------------------
    def _alive(self) -> bool:
        m = self.model
        with m.lock:
            return m.program_generation == self.generation and m.runtime_state in (RuntimeState.PLAYING,
                                                                                    RuntimeState.PAUSED)

    def _paused(self) -> bool:
        with self.model.lock:
            return self.model.runtime_state == RuntimeState.PAUSED

    def _in_int(self, i: int) -> int:
        with self.model.lock:
            return self.model.in_int[i + self.offset]

    def _in_double(self, i: int) -> float:
        with self.model.lock:
            return self.model.in_double[i + self.offset]

    def _set_int(self, i: int, value: int) -> None:
        with self.model.lock:
            self.model.out_int[i + self.offset] = value

    def _set_doubles(self, values: list[float]) -> None:
        with self.model.lock:
            for k, v in enumerate(values):
                self.model.out_double[k + self.offset] = float(v)

    def _async_progress(self, value: int) -> None:
        """Write the async progress register as the script does (value < 0: finished)."""
        self._async_counter = (self._async_counter + 1) % 128
        if value == 0:
            self._async_op_id = (self._async_op_id + 1) % 128
        reg = self._async_counter * 65536 + self._async_op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self._set_int(2, reg)

    # ----- main loop -------------------------------------------------------------------------------------
    def run(self) -> None:
        self._async_progress(-1)
        self._set_int(0, 1)
        executing = False
        while self._alive():
            if self._paused():  # a safeguard stop: the program holds until it is reset
                time.sleep(CYCLE_S)
                continue
            if self._async_motion and not self.model.moving():
                self._async_motion = False
                self._async_progress(-1)
            cmd = self._in_int(0)
            if cmd in REALTIME_COMMANDS:
                self._count(cmd)
                self._process(cmd)
                self._set_int(0, 1)
            elif cmd == 0:
                executing = False
                self._set_int(0, 1)
            elif not executing:
                self._count(cmd)
                executing = True
                if not self._process(cmd):
                    break
                if self._alive():
                    self._set_int(0, 2)
            time.sleep(CYCLE_S)
        with self.model.lock:
            if self.model.program_generation == self.generation:
                self.model.runtime_state = RuntimeState.STOPPED

    def _count(self, cmd: int) -> None:
        with self.model.lock:
            self.model.command_counts[cmd] = self.model.command_counts.get(cmd, 0) + 1

    def _wait_for_motion(self) -> None:
        while self._alive() and self.model.moving():
            time.sleep(CYCLE_S)

    def _limited(self, speed_mm_s: float) -> float:
        """``speed_mm_s`` within the TCP speed limit of the safety mode in force (REDUCED lowers it)."""
        limit = self.model.tcp_speed_limit_mm_s()
        return speed_mm_s if limit is None else min(speed_mm_s, limit)

    def _pose_args(self) -> tuple[np.ndarray, float, float, bool]:
        """Registers 0..5 as a pose (mm), 6 speed and 7 accel (mm/s, mm/s²), int 1 async."""
        pose = pose_from_ur([self._in_double(i) for i in range(6)])
        return pose, m_to_mm(self._in_double(6)), m_to_mm(self._in_double(7)), self._in_int(1) == 1

    def _joint_args(self) -> tuple[np.ndarray, float, float, bool]:
        q = np.array([self._in_double(i) for i in range(6)])
        return q, self._in_double(6), self._in_double(7), self._in_int(1) == 1

    def _start_linear(self, T_tcp_target: np.ndarray, speed: float, accel: float, blend: float = 0.0) -> bool:
        offset = self.model.T_flange_tcp
        speed = self._limited(speed)
        limits = self.model.config.tool_limits
        return self.model.start_motion(
            lambda start, t0, off: linear_motion(start, [(T_tcp_target, speed, accel, blend)], t0, off, limits),
            [T_tcp_target @ invert(offset)])

    def _start_joint(self, q_target: np.ndarray, speed: float, accel: float) -> bool:
        q_start = joints_from_flange(self.model.flange_pose())

        def build(start: np.ndarray, t0: float, off: np.ndarray) -> Motion:
            curve = JointCurve(q_start, q_target, lambda q: flange_from_joints(q) @ off)
            return Motion([Leg(curve, Trapezoid(curve.length, speed, accel))], t0, off, "joint")

        return self.model.start_motion(build, [flange_from_joints(q_target)])

    def _start_path(self) -> bool:
        offset = self.model.T_flange_tcp
        linear = [e for e in self.path if e.move in ("movel", "movep")]
        if not self.path or len(linear) != len(self.path):
            # Joint-space paths run one waypoint at a time through the joint model.
            for e in self.path:
                q = np.array(e.target) if not e.is_pose else joints_from_flange(
                    pose_from_ur(list(e.target)) @ invert(offset))
                if not self._start_joint(q, e.speed, e.accel):
                    return False
                self._wait_for_motion()
            return True
        targets = []
        for e in linear:
            T = pose_from_ur(list(e.target)) if e.is_pose else flange_from_joints(np.array(e.target)) @ offset
            targets.append((T, self._limited(m_to_mm(e.speed)), m_to_mm(e.accel), m_to_mm(e.blend)))
        overlap = check_blends(self.model.tcp_pose(), targets)
        if overlap is not None:
            self.model.fail_program(overlap)
            return False
        limits = self.model.config.tool_limits
        return self.model.start_motion(
            lambda start, t0, off: linear_motion(start, targets, t0, off, limits, BLEND_TOLERANCE_MM),
            [T @ invert(offset) for T, *_ in targets])

    def _begin_move(self, run_async: bool) -> None:
        """A new move or stop cancels a running asynchronous move, as the script's stop_async_move does."""
        if self._async_motion:
            self._async_motion = False
            self._async_progress(-1)
        if run_async:
            self._async_progress(0)

    def _end_move(self, started: bool, run_async: bool) -> None:
        if started and run_async:
            self._async_motion = True
        elif run_async:
            self._async_progress(-1)
        elif started:
            self._wait_for_motion()

    def _process(self, cmd: int) -> bool:
        """Execute one command; False ends the program (stop script)."""
        model = self.model
        run_async = False
        if cmd in (MOVEL, MOVEJ_IK):
            pose, speed, accel, run_async = self._pose_args()
            self._begin_move(run_async)
            if cmd == MOVEL:
                started = self._start_linear(pose, speed, accel)
            else:
                q = joints_from_flange(pose @ invert(model.T_flange_tcp))
                started = self._start_joint(q, self._in_double(6), self._in_double(7))
            self._end_move(started, run_async)
        elif cmd in (MOVEJ, MOVEL_FK):
            q, speed, accel, run_async = self._joint_args()
            self._begin_move(run_async)
            if cmd == MOVEJ:
                started = self._start_joint(q, speed, accel)
            else:
                started = self._start_linear(flange_from_joints(q) @ model.T_flange_tcp,
                                             m_to_mm(speed), m_to_mm(accel))
            self._end_move(started, run_async)
        elif cmd == MOVE_PATH:
            run_async = self._in_int(1) == 1
            self._begin_move(run_async)
            started = self._start_path()
            self._end_move(started, run_async)
        elif cmd in (STOPL, STOPJ):
            decel = self._in_double(0)
            self._begin_move(False)
            model.stop_motion(m_to_mm(decel) if cmd == STOPL else max(decel, 1e-3))
            if self._in_int(1) != 1:
                self._wait_for_motion()
        elif cmd in (TEACH_MODE, FREEDRIVE_MODE):
            model.set_teach_mode(True)
        elif cmd in (END_TEACH_MODE, END_FREEDRIVE_MODE):
            model.set_teach_mode(False)
        elif cmd == SET_TCP:
            model.set_tcp(pose_from_ur([self._in_double(i) for i in range(6)]))
        elif cmd == GET_TCP_OFFSET:
            self._set_doubles(pose_to_ur(model.T_flange_tcp))
        elif cmd == GET_ACTUAL_TOOL_FLANGE_POSE:
            self._set_doubles(pose_to_ur(model.flange_pose()))
        elif cmd == IS_STEADY:
            self._set_int(1, 0 if model.moving() else 1)
        elif cmd == START_CONTACT_DETECTION:
            model.start_contact_detection()  # registers 0..5: the direction (the fake watches all of them)
        elif cmd in (STOP_CONTACT_DETECTION, READ_CONTACT_DETECTION):
            if model.config.supports_contact:  # before 5.4 the script has these lines stripped: no answer
                step_back = (model.stop_contact_detection() if cmd == STOP_CONTACT_DETECTION
                             else model.read_contact_detection())
                self._set_int(1, step_back)
        elif cmd == PROTECTIVE_STOP:
            model.protective_stop("triggered by the client")
        elif cmd == STOP_SCRIPT:
            with model.lock:
                model.log.append("stop script received")
            return False
        else:
            with model.lock:
                model.log.append(f"command {cmd} not simulated; acknowledged without effect")
        return True
