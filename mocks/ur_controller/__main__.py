"""``python -m mocks.ur_controller --host 127.0.0.N``: run a fake UR controller until told to stop.

Prints one line ``READY <host> control_port=<P> control_host=<H>`` on stdout once every port listens,
so a parent process can wait for it instead of sleeping. Exits 98 if a port on that address is taken,
2 if the address is not loopback and ``--allow-remote`` was not given, or a contact-surface file is bad.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import threading

import numpy as np

from drivers.ur_codes import RobotMode
from drivers.ur_units import pose_from_ur
from mocks.trajectory import ToolLimits
from mocks.ur_controller.contact_surface import ContactSurface
from mocks.ur_controller.controller import DEFAULT_CONTROL_PORT, FakeController
from mocks.ur_controller.kinematics import ReachLimit
from mocks.ur_controller.model import ModelConfig, RobotModel, default_flange_pose
from mocks.ur_controller.rtde_view import NoiseModel


def _floats(text: str, n: int) -> list[float]:
    values = [float(v) for v in text.replace(",", " ").split()]
    if len(values) != n:
        raise argparse.ArgumentTypeError(f"expected {n} numbers, got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mocks.ur_controller", description=__doc__.splitlines()[0])
    p.add_argument("--host", required=True, help="loopback address to serve on, e.g. 127.0.0.2")
    p.add_argument("--allow-remote", action="store_true",
                   help="serve the robot ports on a non-loopback address (unauthenticated: anyone who reaches it "
                        "can drive the fake); the fault port stays on 127.0.0.1")
    p.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--control-port", type=int, default=DEFAULT_CONTROL_PORT, help="fault-injection port")
    p.add_argument("--initial-pose", type=lambda s: _floats(s, 6), default=None,
                   metavar="X,Y,Z,RX,RY,RZ",
                   help="start flange (= TCP, no offset yet) pose: mm and rotation vector in radians "
                        "(default: tool down at 600,-100,400)")
    p.add_argument("--reach-mm", type=float, default=1300.0, help="reach sphere radius about the shoulder")
    p.add_argument("--shoulder-mm", type=lambda s: _floats(s, 3), default=[0.0, 0.0, 181.0],
                   metavar="X,Y,Z", help="centre of the reach sphere in the base frame")
    p.add_argument("--start-mode", choices=["running", "power_off", "idle"], default="running",
                   help="robot mode at start (power_off needs 'power on' and 'brake release')")
    p.add_argument("--unlock-delay-s", type=float, default=5.0,
                   help="simulated seconds after a protective stop before an unlock is accepted")
    p.add_argument("--polyscope-version", default="5.15.2.112")
    p.add_argument("--no-remote-control", action="store_true",
                   help="start in Local control: 'is in remote control' answers false, the dashboard refuses "
                        "play/stop/power/brake/unlock commands and no program is taken from the network")
    p.add_argument("--fieldbus-registers", action="store_true",
                   help="input registers 0..23 are held by a fieldbus adapter (clients must use the upper range)")
    p.add_argument("--reduced-speed-mm-s", type=float, default=750.0,
                   help="TCP speed limit of moves started in REDUCED safety mode")
    p.add_argument("--repeatability-mm", type=float, default=0.03,
                   help="each move settles within +-this of its target per axis (0: exact poses)")
    p.add_argument("--noise-seed", type=int, default=None, help="seed of the pose and speed noise")
    p.add_argument("--angular-speed-rad-s", type=float, default=1.0,
                   help="the tool's angular speed limit in linear moves (rad/s)")
    p.add_argument("--angular-accel-rad-s2", type=float, default=2.0,
                   help="the tool's angular acceleration limit in linear moves (rad/s^2)")
    p.add_argument("--contact-surface", default=None, metavar="FILE",
                   help="JSON file of what the tool can touch (base frame, mm; see docs/ur-fake-controller.md); "
                        "contact detection stops the TCP on it")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="shut down when stdin reaches end of file (the parent process died or closed it)")
    return p


def _exit_on_stdin_eof(controller: FakeController) -> None:
    """Block until stdin closes (a parent that dies closes it), then shut the fake down."""
    with contextlib.suppress(OSError):
        while os.read(0, 4096):  # the raw fd: a buffered stdin would stall interpreter shutdown
            pass
    controller.shutdown()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.initial_pose is None:
        T = default_flange_pose()
    else:
        x, y, z, rx, ry, rz = args.initial_pose
        T = pose_from_ur([x / 1000.0, y / 1000.0, z / 1000.0, rx, ry, rz])
    try:
        surface = None if args.contact_surface is None else ContactSurface.read(args.contact_surface)
        limits = ToolLimits(args.angular_speed_rad_s, args.angular_accel_rad_s2)
    except (OSError, ValueError) as exc:
        print(f"cannot start: {exc}", file=sys.stderr)
        return 2
    config = ModelConfig(
        T_base_flange=np.asarray(T),
        reach=ReachLimit((args.shoulder_mm[0], args.shoulder_mm[1], args.shoulder_mm[2]), args.reach_mm),
        time_scale=args.time_scale,
        start_mode={"running": RobotMode.RUNNING, "power_off": RobotMode.POWER_OFF,
                    "idle": RobotMode.IDLE}[args.start_mode],
        unlock_delay_s=args.unlock_delay_s,
        polyscope_version=args.polyscope_version,
        remote_control=not args.no_remote_control,
        reduced_tcp_speed_mm_s=args.reduced_speed_mm_s,
        noise=NoiseModel(repeatability_mm=args.repeatability_mm),
        noise_seed=args.noise_seed,
        tool_limits=limits,
        contact_surface=surface,
    )
    try:
        controller = FakeController(args.host, RobotModel(config), args.control_port,
                                    allow_remote=args.allow_remote, fieldbus_registers=args.fieldbus_registers)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        controller.start()
    except OSError as exc:
        print(f"cannot serve on {args.host}: {exc}", file=sys.stderr)
        return 98 if exc.errno == errno.EADDRINUSE else 1
    signal.signal(signal.SIGTERM, lambda *_: controller.shutdown())
    signal.signal(signal.SIGINT, lambda *_: controller.shutdown())
    if args.exit_with_parent:
        threading.Thread(target=_exit_on_stdin_eof, args=(controller,), daemon=True).start()
    print(f"READY {args.host} control_port={args.control_port} control_host={controller.control_host}", flush=True)
    while not controller.stopped.wait(0.05):
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
