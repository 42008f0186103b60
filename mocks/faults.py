"""Faults injected into the simulated cell by configuration (``[sim.faults]``), seeded and reproducible.

Each fault kind has a place where it can happen (an "opportunity"): camera faults at a capture, arm
faults at a commanded move, gun faults at a tie, process signals at any device call. A kind fires with
its configured rate at each opportunity, and at the opportunities its schedule names (1-based, counted
in this process). The faults act as the real device would surface them to the cell: the same exceptions
the real drivers raise, the same physical outcome (a misfire leaves no wire; a lost DONE leaves wire the
cell never heard of).

The wrappers sit around the simulated devices' ports (``cell.compose`` wraps them when a plan is set), so
the cell runs unchanged. Journal damage is done between a job's parts, by ``damage_journal``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from drivers.errors import (
    DeviceNotConnectedError,
    DeviceTimeoutError,
    EmergencyStopError,
    GunJamError,
    GunLinkLostDuringTieError,
    GunTieUnconfirmedError,
    ProtectiveStopError,
)
from drivers.ports import ArmStatus, CameraPort, GunHealth, GunPort, TieResult, Tool
from drivers.settings import Settings
from motion.waypoint import Waypoint
from vision.capture import Capture

CAMERA_KINDS = ("camera_timeout", "camera_disconnect", "camera_stale", "camera_half_frame", "depth_bias")
ARM_KINDS = ("protective_stop", "estop", "rtde_drop", "controller_restart", "arm_stop_short", "stream_stall")
GUN_KINDS = ("gun_no_ack", "gun_lost_done", "gun_jam", "gun_misfire", "gun_mcu_reset", "serial_unplug")
PROCESS_KINDS = ("sigkill", "sigterm")
JOURNAL_KINDS = ("journal_damage",)
ALL_KINDS = CAMERA_KINDS + ARM_KINDS + GUN_KINDS + PROCESS_KINDS + JOURNAL_KINDS
FaultKind = Literal["camera_timeout", "camera_disconnect", "camera_stale", "camera_half_frame", "depth_bias",
                    "protective_stop", "estop", "rtde_drop", "controller_restart", "arm_stop_short",
                    "stream_stall", "gun_no_ack", "gun_lost_done", "gun_jam", "gun_misfire", "gun_mcu_reset",
                    "serial_unplug", "sigkill", "sigterm", "journal_damage"]
Rate = Annotated[float, Field(ge=0.0, le=1.0)]


class FaultPlan(Settings):
    """``[sim.faults]``: ``rates`` (kind → probability per opportunity), ``schedule`` (kind → the
    opportunities, 1-based, at which it fires for sure), ``seed``. Also: the depth bias of a burst (mm)
    and how short a stopped-short move ends (mm)."""

    seed: int = 0
    rates: dict[FaultKind, Rate] = Field(default_factory=dict)
    schedule: dict[FaultKind, list[Annotated[int, Field(ge=1)]]] = Field(default_factory=dict)
    depth_bias_mm: float = 30.0
    stop_short_mm: Annotated[float, Field(gt=0)] = 3.0

    @property
    def empty(self) -> bool:
        return not any(self.rates.values()) and not any(self.schedule.values())


FAULT_LOG = "faults.jsonl"
"""Each fault that fired, one JSON line, written (and synced) before the fault acts: a SIGKILL can't lose it."""


def read_fault_log(run_dir: Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / FAULT_LOG
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class FaultDice:
    """Decides, per opportunity, which fault (if any) of a group fires. One per process and plan;
    ``stream`` separates the parts of one job (each part draws its own faults)."""

    def __init__(self, plan: FaultPlan, stream: Sequence[int] = (), log_dir: Path | None = None) -> None:
        self.plan = plan
        self._rng = np.random.default_rng([plan.seed, *stream])
        self._seen: dict[str, int] = {}
        self._log_dir = log_dir
        self.fired: list[tuple[str, int]] = []

    def roll(self, kinds: Sequence[str]) -> str | None:
        """One opportunity for each of ``kinds``: the first that fires (its schedule, else its rate)."""
        chosen = None
        for kind in kinds:
            n = self._seen[kind] = self._seen.get(kind, 0) + 1
            scheduled = n in self.plan.schedule.get(kind, [])  # type: ignore[call-overload]
            rate = float(self.plan.rates.get(kind, 0.0))  # type: ignore[call-overload]
            if chosen is None and (scheduled or (rate > 0 and self._rng.random() < rate)):
                chosen = kind
                self._record(kind, n)
        return chosen

    def _record(self, kind: str, n: int) -> None:
        self.fired.append((kind, n))
        if self._log_dir is None:
            return
        with (self._log_dir / FAULT_LOG).open("a") as fh:
            fh.write(json.dumps({"kind": kind, "opportunity": n}) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def process_signal(self) -> None:
        """An opportunity for the process to be killed or terminated, at any device call."""
        kind = self.roll(PROCESS_KINDS)
        if kind == "sigkill":
            os.kill(os.getpid(), signal.SIGKILL)
        elif kind == "sigterm":
            os.kill(os.getpid(), signal.SIGTERM)


class FaultyCamera:
    """A CameraPort whose captures time out, disconnect, repeat, tear or jump in depth."""

    def __init__(self, inner: CameraPort, dice: FaultDice) -> None:
        self._inner, self._dice = inner, dice
        self._last: Capture | None = None
        self._gone = False

    @property
    def serial(self) -> str:
        return self._inner.serial

    def __enter__(self) -> Self:
        self._inner.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._inner.__exit__(*exc)

    def capture(self) -> Capture:
        self._dice.process_signal()
        if self._gone:
            raise DeviceNotConnectedError("camera", "the camera disconnected (USB link lost)")
        kind = self._dice.roll(CAMERA_KINDS)
        if kind == "camera_timeout":
            raise DeviceTimeoutError("camera", "no frame within the camera's deadline")
        if kind == "camera_disconnect":
            self._gone = True
            raise DeviceNotConnectedError("camera", "the camera disconnected (USB link lost)")
        if kind == "camera_stale" and self._last is not None:
            return self._last
        frame = self._inner.capture()
        if kind == "camera_half_frame":
            depth = frame.depth.copy()
            depth[depth.shape[0] // 2:, :] = 0
            frame = replace(frame, depth=depth)
        elif kind == "depth_bias":
            depth = frame.depth.astype(np.int32)
            depth[depth > 0] += round(self._dice.plan.depth_bias_mm)
            frame = replace(frame, depth=np.clip(depth, 0, 65535).astype(np.uint16))
        self._last = frame
        return frame


class FaultyArm:
    """An ArmPort (on the sim arm) that stops protectively, is e-stopped, loses its link, or stops short."""

    def __init__(self, inner: Any, dice: FaultDice) -> None:
        self._inner, self._dice = inner, dice
        self._link_lost = False

    def __enter__(self) -> Self:
        self._inner.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._inner.__exit__(*exc)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def _check_link(self) -> None:
        self._dice.process_signal()
        if self._link_lost:
            raise DeviceNotConnectedError("arm", "the RTDE link to the controller is lost")

    def status(self) -> ArmStatus:
        self._check_link()
        return self._inner.status()

    def tcp_pose(self) -> NDArray[np.float64]:
        self._check_link()
        return self._inner.tcp_pose()

    def flange_pose(self) -> NDArray[np.float64]:
        self._check_link()
        return self._inner.flange_pose()

    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        self._check_link()
        self._inner.select_tool(tool, T_flange_tool)

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        self.move_path([Waypoint(T_base_tcp, speed_mm_s, accel_mm_s2)])

    def move_path(self, waypoints: Sequence[Waypoint]) -> None:
        self._check_link()
        kind = self._dice.roll(ARM_KINDS)
        if kind == "protective_stop":
            self._inner.inject_protective_stop()
            raise ProtectiveStopError("arm", "protective stop: the arm met an unexpected force", code="C153A0")
        if kind == "estop":
            self._inner.inject_emergency_stop()
            raise EmergencyStopError("arm", "the emergency stop was pressed")
        if kind in ("rtde_drop", "controller_restart"):
            self._link_lost = True
            raise DeviceNotConnectedError("arm", f"the RTDE link to the controller is lost ({kind})")
        if kind == "stream_stall":
            raise DeviceTimeoutError("arm", "the RTDE stream stalled beyond its deadline")
        if kind == "arm_stop_short":  # the move ends a few mm before its target, on the way there
            last = waypoints[-1]
            before = waypoints[-2].T_base_tcp if len(waypoints) > 1 else self._inner.tcp_pose()
            way = last.T_base_tcp[:3, 3] - before[:3, 3]
            short = last.T_base_tcp.copy()
            short[:3, 3] -= self._dice.plan.stop_short_mm * way / max(float(np.linalg.norm(way)), 1e-9)
            waypoints = [*waypoints[:-1], replace(last, T_base_tcp=short)]
            if len(waypoints) > 1:  # the arm ends early; the blend before the end is not what goes wrong
                room = 0.45 * float(np.linalg.norm(short[:3, 3] - before[:3, 3]))
                waypoints[-2] = replace(waypoints[-2], blend_mm=min(waypoints[-2].blend_mm, room))
        self._inner.move_path(waypoints)

    def stop(self) -> None:
        if not self._link_lost:
            self._inner.stop()

    def unlock_protective_stop(self) -> None:
        self._check_link()
        self._inner.unlock_protective_stop()


class FaultyGun:
    """A GunPort (on the sim gun) that loses its ACK or DONE, jams, misfires, resets or is unplugged."""

    def __init__(self, inner: GunPort, dice: FaultDice, land_tie: Callable[[], None],
                 cycle_without_wire: Callable[[], None]) -> None:
        self._inner, self._dice, self._land, self._misfire = inner, dice, land_tie, cycle_without_wire
        self._seq = 0
        self._unplugged = False

    def __enter__(self) -> Self:
        self._inner.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._inner.__exit__(*exc)

    def health(self) -> GunHealth:
        return self._inner.health()

    def tie(self) -> TieResult:
        self._dice.process_signal()
        if self._unplugged:
            raise DeviceNotConnectedError("gun", "the gun's serial port is gone (USB unplugged)")
        self._seq += 1
        kind = self._dice.roll(GUN_KINDS)
        if kind == "gun_no_ack":
            raise DeviceTimeoutError("gun", f"no ACK for tie {self._seq} after every retry; nothing was fired")
        if kind == "gun_jam":
            raise GunJamError("gun", "the wire jammed before the tie", code="JAM")
        if kind == "gun_misfire":
            self._misfire()
            return TieResult(ok=True, duration_s=0.8)  # the gun says done, but no wire went round the bars
        if kind == "serial_unplug":
            self._unplugged = True
            raise GunLinkLostDuringTieError("gun", self._seq, "the serial port vanished after the ACK")
        if kind == "gun_lost_done":
            self._land()  # the wire is on the mat; the host never hears how the tie ended
            raise GunTieUnconfirmedError("gun", self._seq, f"tie {self._seq}: no DONE")
        if kind == "gun_mcu_reset":
            # The MCU fired, then reset; its persistent fire counter tells the driver the tie was made.
            self._land()
            return TieResult(ok=True, duration_s=0.8, fault_code="MCU reset after the fire; fire counter confirms it")
        return self._inner.tie()


def damage_journal(run_dir: Path, how: Literal["truncate_wal", "garbage", "foreign"], rng: np.random.Generator,
                   foreign_run: Path | None = None) -> None:
    """Damage a stopped job's journal as a disk or a person would: cut its write-ahead log, write garbage
    into it, or replace it with another job's journal."""
    journal = run_dir / "journal.sqlite"
    wal = journal.with_name("journal.sqlite-wal")
    if how == "foreign":
        assert foreign_run is not None
        shutil.copy2(foreign_run / "journal.sqlite", journal)
        wal.unlink(missing_ok=True)
        return
    # A killed job leaves its last changes in the write-ahead log; a job that stopped cleanly, in the file.
    target = wal if wal.exists() and wal.stat().st_size >= 8192 else journal
    size = target.stat().st_size
    with target.open("r+b") as fh:
        if how == "truncate_wal":
            fh.truncate(int(rng.integers(size // 4, 3 * size // 4)))
        else:
            fh.seek(int(rng.integers(min(4096, size // 2), max(4097, size - 8192))))
            fh.write(rng.integers(0, 256, 8192, dtype=np.uint8).tobytes())
