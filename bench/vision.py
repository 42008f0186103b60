"""Benchmark the crossing detectors: the seed (paper, OpenCV HoughLinesP build, hand-set D0) against the
default detector, on the generated standard and hard suites, in one process, single-threaded.

    python -m bench.vision [--suite standard|hard|both] [--data DIR] [--count N] [--with-dict]

Datasets come from mocks.scenes and are cached under ``--data`` (default runs/vision-bench); a suite is
generated only when its folder is absent. The seed gets its D0 from each capture's truth
(``top_depth_mm_median``: the "hand-set" depth); the default detector gets nothing but the frame.
Times are the median per frame of the detection call alone (files already loaded, the lens's
undistortion tables built beforehand as the cell does once per camera), with OpenCV, OpenMP and BLAS
limited to one thread; the ratio against the seed is the figure to trust on a shared
machine.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from vision import SeedParams, detect_crossings, prepare_camera  # noqa: E402
from vision.capture import Capture, read_capture  # noqa: E402
from vision.scoring import FrameScore, combine, read_truth, score_frame  # noqa: E402
from vision.types import Detection  # noqa: E402

DEFAULT_DATA = Path("runs/vision-bench")
DEFAULT_COUNT = 80
MIN_CROSSINGS = 1000


def ensure_suite(suite: str, data: Path, count: int) -> list[Path]:
    """The capture folders of ``suite`` under ``data``, generating them (mocks.scenes) if absent."""
    folder = data / f"{suite}-n{count}"
    if not folder.is_dir() or not any(folder.glob(f"{suite}_*")):
        from mocks.scenes import generate_suite  # bench may use the simulator; vision never does

        print(f"generating {count} {suite} scenes into {folder} ...", file=sys.stderr, flush=True)
        started = time.perf_counter()
        generate_suite(suite, folder, count=count, seed=0)
        print(f"  done in {time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
    return sorted(p for p in folder.iterdir() if p.is_dir() and p.name.startswith(f"{suite}_"))


Method = Callable[[Capture, dict[str, Any]], Detection]


def warm_lens(c: Capture) -> None:
    """Build (and cache) the undistortion tables of this capture's lens."""
    prepare_camera(c.intrinsics)


def methods(with_dict: bool) -> dict[str, Method]:
    """Each method takes a capture and its truth sidecar (the seed's hand-set D0 comes from it)."""

    def seed_cv2(c: Capture, truth: dict[str, Any]) -> Detection:
        d0 = float(truth["top_depth_mm_median"])
        return detect_crossings(c.rgb, c.depth, c.intrinsics, "seed", SeedParams(d0_mm=d0, hough="cv2"))

    def seed_dict(c: Capture, truth: dict[str, Any]) -> Detection:
        d0 = float(truth["top_depth_mm_median"])
        return detect_crossings(c.rgb, c.depth, c.intrinsics, "seed", SeedParams(d0_mm=d0, hough="dict"))

    def default(c: Capture, truth: dict[str, Any]) -> Detection:
        return detect_crossings(c.rgb, c.depth, c.intrinsics, "default")

    out: dict[str, Method] = {"seed (cv2 HoughLinesP, hand-set D0)": seed_cv2}
    if with_dict:
        out["seed (hash-map Hough, hand-set D0)"] = seed_dict
    out["default"] = default
    return out


def run_suite(suite: str, paths: list[Path], with_dict: bool, repeat: int) -> str:
    captures = [read_capture(p) for p in paths]
    truths = [_truth(p) for p in paths]
    total = sum(len(t["crossings"]) for t in truths)
    sizes = sorted({f"{c.intrinsics.width}x{c.intrinsics.height}" for c in captures})
    ms_by: dict[str, list[float]] = {}
    ms_by_size: dict[str, dict[str, list[float]]] = {}
    scores_by: dict[str, list[FrameScore]] = {}
    for name, fn in methods(with_dict).items():
        ms_by[name], scores_by[name], ms_by_size[name] = [], [], {}
        for c, truth in zip(captures, truths, strict=True):
            # Each generated scene has its own lens; a real camera has one. Build the per-lens
            # undistortion tables outside the timed call, as the cell does once at start-up.
            warm_lens(c)
            best = float("inf")
            det = None
            for _ in range(repeat):
                t0 = time.perf_counter()
                det = fn(c, truth)
                best = min(best, (time.perf_counter() - t0) * 1000.0)
            assert det is not None
            ms_by[name].append(best)
            ms_by_size[name].setdefault(f"{c.intrinsics.width}x{c.intrinsics.height}", []).append(best)
            scores_by[name].append(score_frame(det, truth))
    lines = [f"suite {suite}: {len(captures)} frames ({', '.join(sizes)}), {total} true crossings"
             + ("" if total >= MIN_CROSSINGS else f"  [fewer than {MIN_CROSSINGS}: raise --count]")]
    header = (f"{'method':38s} {'prec':>6s} {'recall':>6s} {'F1':>6s} {'tie med':>7s} {'p95':>6s} {'max':>7s}"
              f" {'ms/frame':>8s} {'ms 1280x720':>11s} {'vs seed':>7s} {'found':>6s}")
    lines += [header, "-" * len(header)]
    seed_name = next(iter(ms_by))
    seed_ms = np.array(ms_by[seed_name])
    for name in ms_by:
        s = combine(scores_by[name])
        med = float(np.median(ms_by[name]))
        hd = ms_by_size[name].get("1280x720")
        hd_ms = f"{np.median(hd):11.1f}" if hd else f"{'-':>11s}"
        ratio = float(np.median(np.array(ms_by[name]) / seed_ms))  # frame by frame, same process
        lines.append(f"{name:38s} {s.precision:6.3f} {s.recall:6.3f} {s.f1:6.3f} {s.tie_median_mm:7.2f}"
                     f" {s.tie_p95_mm:6.2f} {s.tie_max_mm:7.2f} {med:8.1f} {hd_ms} {ratio:7.2f}"
                     f" {s.detections:6d}")
    lines.append("(tie errors in mm over matched crossings; ms = median per frame, one thread;"
                 " vs seed = median of per-frame time ratios)")
    return "\n".join(lines)


def _truth(capture_dir: Path) -> dict[str, Any]:
    truth = read_truth(capture_dir)
    if truth is None:
        raise SystemExit(f"error: {capture_dir} has no truth.json; the bench scores only simulator captures")
    return truth


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.vision", description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", choices=("standard", "hard", "both"), default="both")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="dataset cache folder")
    parser.add_argument("--count", type=int, default=DEFAULT_COUNT, help="scenes per suite")
    parser.add_argument("--with-dict", action="store_true", help="also run the seed with the hash-map Hough")
    parser.add_argument("--repeat", type=int, default=1, help="time each frame this many times, keep the best")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    suites = ("standard", "hard") if args.suite == "both" else (args.suite,)
    for suite in suites:
        paths = ensure_suite(suite, args.data, args.count)
        print(run_suite(suite, paths, args.with_dict, max(1, args.repeat)))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
