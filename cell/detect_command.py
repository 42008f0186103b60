"""``rebar-cell detect``: run a crossing detector over capture folders and write the results as JSON.

    rebar-cell detect CAPTURE_DIR... --json OUT [--method seed|default] [--overlay DIR]

The JSON is {"captures": [{"capture": <path as given>, "time_ms": <detection only>, "crossings":
[{"u", "v", "confidence", "xyz_camera_mm": [x, y, z], "yaw_deg", "tied", "tied_confidence"}]}]}.
``tied`` says whether the crossing already carries a tie's wire (``tied_confidence`` >= 0.5); the
seed method doesn't classify ties (false, 0). It is written atomically (a temporary file renamed into
place) and only when every capture was read and detected: a bad capture is reported by name and
nothing is written.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vision import METHODS, detect_capture, prepare_camera
from vision.capture import Capture, CaptureError, read_capture
from vision.types import Detection


def add_detect_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``detect`` sub-command on an argparse subparsers object."""
    p = subparsers.add_parser("detect",
                              description="Detect the top layer's crossings in RGB-D capture folders.")
    p.add_argument("captures", nargs="+", metavar="CAPTURE_DIR", help="capture folder(s)")
    p.add_argument("--json", required=True, type=Path, metavar="OUT", help="where to write the results")
    p.add_argument("--method", choices=("seed", "default"), default="default", help="detector (default: default)")
    p.add_argument("--overlay", type=Path, metavar="DIR", help="also write PNGs with the detections drawn")
    p.set_defaults(func=run_detect)
    return p


def _crossings_json(det: Detection) -> list[dict[str, Any]]:
    return [{"u": round(c.u, 3), "v": round(c.v, 3), "confidence": round(c.confidence, 4),
             "xyz_camera_mm": [round(float(x), 3) for x in c.xyz_camera_mm],
             "yaw_deg": round(math.degrees(c.yaw_rad), 3), "tied": bool(c.tied),
             "tied_confidence": round(float(c.tied_confidence), 4)} for c in det.crossings]


def draw_overlay(capture: Capture, det: Detection) -> np.ndarray:
    """The capture's colour image with each crossing marked (cross + confidence; a circle round the
    crossings reported tied)."""
    img = capture.rgb.copy()
    for c in det.crossings:
        centre = (round(c.u), round(c.v))
        colour = (0, int(255 * c.confidence), int(255 * (1 - c.confidence)))
        cv2.drawMarker(img, centre, colour, cv2.MARKER_CROSS, 14, 2)
        if c.tied:
            cv2.circle(img, centre, 10, (255, 200, 0), 2)
        cv2.putText(img, f"{c.confidence:.2f}", (centre[0] + 6, centre[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    colour, 1, cv2.LINE_AA)
    return img


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_detect(args: argparse.Namespace) -> int:
    """Run the sub-command. Returns 0 on success, 2 when a capture is bad (nothing written)."""
    if args.method not in METHODS:
        print(f"rebar-cell detect: unknown method {args.method!r}", file=sys.stderr)
        return 2
    results: list[dict[str, Any]] = []
    overlays: list[tuple[str, Capture, Detection]] = []
    for given in args.captures:
        try:
            capture = read_capture(given)
            prepare_camera(capture.intrinsics)  # per-lens tables: built once per camera, not detection time
            t0 = time.perf_counter()
            det = detect_capture(capture, args.method)
            ms = (time.perf_counter() - t0) * 1000.0
        except CaptureError as exc:
            print(f"rebar-cell detect: bad capture {given}: {exc}", file=sys.stderr)
            return 2
        results.append({"capture": str(given), "time_ms": round(ms, 3), "crossings": _crossings_json(det)})
        if args.overlay is not None:
            overlays.append((str(given), capture, det))
    _write_atomic(Path(args.json), json.dumps({"captures": results}, indent=1))
    if args.overlay is not None:
        args.overlay.mkdir(parents=True, exist_ok=True)
        for i, (given, capture, det) in enumerate(overlays):
            name = f"{i:03d}_{Path(given).name or 'capture'}.png"
            if not cv2.imwrite(str(args.overlay / name), draw_overlay(capture, det)):
                print(f"rebar-cell detect: could not write overlay {args.overlay / name}", file=sys.stderr)
                return 1
    total = sum(len(r["crossings"]) for r in results)
    print(f"{total} crossings in {len(results)} capture(s) -> {args.json}")
    return 0
