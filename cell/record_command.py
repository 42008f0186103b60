"""``rebar-cell record OUT_DIR``: save frames from a camera as numbered capture folders.

Each frame is written with ``write_capture`` (atomically: a folder appears whole or not at all) as
``OUT_DIR/0000``, ``0001``, ... Recording into a folder that already holds captures continues the
numbering after the highest one, so nothing is ever overwritten. The folders replay with
``ReplayCamera(OUT_DIR)`` and feed the benchmarks.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from drivers.errors import DeviceError
from drivers.ports import CameraPort
from vision.capture import CaptureError, write_capture

EXIT_OK = 0
EXIT_DEVICE = 1
EXIT_USAGE = 2
NAME_DIGITS = 4


def add_record_parser(subparsers: Any) -> None:
    """Register ``record`` on the CLI's subparsers; it runs ``run_record``."""
    parser = subparsers.add_parser(
        "record",
        description="Save frames from a camera as numbered capture folders (rgb.png, depth.png, "
                    "camera.json, pose.json) that the replay camera and the benchmarks read.")
    parser.add_argument("out_dir", metavar="OUT_DIR", type=Path, help="folder to write capture folders into")
    parser.add_argument("--count", type=_positive_int, default=1, help="frames to save (default 1)")
    parser.add_argument("--interval", type=_non_negative_float, default=0.0, metavar="S",
                        help="seconds between frames (default 0: as fast as the camera delivers)")
    parser.add_argument("--camera", choices=("oak", "replay"), default="oak",
                        help="where frames come from (default oak)")
    parser.add_argument("--source", type=Path, metavar="DIR",
                        help="with --camera replay: the folder of capture folders to replay")
    parser.add_argument("--device-id", metavar="ID", help="with --camera oak: the camera's device id or IP")
    parser.add_argument("--size", choices=("1280x720", "640x480"), default="1280x720",
                        help="with --camera oak: colour (and aligned depth) size")
    parser.add_argument("--fps", type=float, default=10.0, help="with --camera oak: sensor frame rate")
    parser.set_defaults(handler=run_record)


def run_record(args: argparse.Namespace) -> int:
    """Record ``args.count`` frames into ``args.out_dir``; returns the process exit code.

    0 when every frame was saved; 1 when the camera failed (frames saved before the failure are
    kept and counted); 2 for unusable arguments.
    """
    if args.camera == "replay" and args.source is None:
        print("rebar-cell record: --camera replay needs --source DIR", file=sys.stderr)
        return EXIT_USAGE
    out_dir: Path = args.out_dir
    if out_dir.exists() and not out_dir.is_dir():
        print(f"rebar-cell record: {out_dir} exists and is not a folder", file=sys.stderr)
        return EXIT_USAGE
    saved = 0
    try:
        with _make_camera(args) as camera:
            index = next_index(out_dir)
            for i in range(args.count):
                if i and args.interval:
                    time.sleep(args.interval)
                folder = write_capture(out_dir / f"{index:0{NAME_DIGITS}d}", camera.capture())
                index += 1
                saved += 1
                print(f"saved {folder}")
    except (DeviceError, CaptureError) as exc:
        print(f"rebar-cell record: {type(exc).__name__}: {exc} ({saved} of {args.count} frames saved)",
              file=sys.stderr)
        return EXIT_DEVICE
    print(f"recorded {saved} frame(s) into {out_dir}")
    return EXIT_OK


def next_index(out_dir: Path) -> int:
    """One past the highest numbered capture folder in ``out_dir`` (0 if none)."""
    if not out_dir.is_dir():
        return 0
    numbers = [int(p.name) for p in out_dir.iterdir() if p.is_dir() and p.name.isdigit()]
    return max(numbers, default=-1) + 1


def _make_camera(args: argparse.Namespace) -> CameraPort:
    if args.camera == "replay":
        from drivers.replay_camera import ReplayCamera

        return ReplayCamera(args.source)
    from drivers.oak_camera import OakCamera

    width, height = (int(v) for v in args.size.split("x"))
    return OakCamera(device_id=args.device_id, fps=args.fps, size=(width, height))


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value
