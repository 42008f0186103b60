"""Benchmark the crossing detectors: the seed (paper, OpenCV HoughLinesP build, hand-set D0) against the
default detector, on the generated suites, in one process, single-threaded.

    python -m bench.vision [--suite standard|hard|wide|both|all] [--data DIR] [--count N] [--with-dict]
                           [--repeat R]

``both`` is standard and hard; ``all`` adds wide. Datasets come from mocks.scenes and are cached under
``--data`` (default runs/vision-bench), one folder per suite, count and generator version; a suite is
generated only when its folder is absent. The seed gets its D0 from each capture's truth
(``top_depth_mm_median``: the "hand-set" depth); the default detector gets nothing but the frame.
Times are the median per frame of the detection call alone (files already loaded, the lens's
undistortion tables built beforehand as the cell does once per camera), with OpenCV, OpenMP and BLAS
limited to one thread; the ratio against the seed is the figure to trust on a shared machine.

Besides detection, the bench scores the tied/untied classification over the matched crossings (the
seed doesn't classify ties): its accuracy, and its two errors apart. A *false tied* (an untied crossing
reported tied) is the dangerous one: the cell would take a missed tie for done. A *missed tie* (a tied
crossing reported untied) costs a second tie. For the wide suite the scores are also given per band of
camera height above the top mat, for choosing how high a station may be.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402

from mocks.scenes import GENERATOR_VERSION  # noqa: E402
from vision import SeedParams, detect_crossings, prepare_camera  # noqa: E402
from vision.capture import Capture, read_capture  # noqa: E402
from vision.scoring import FrameScore, combine, read_truth, score_frame, truth_arrays  # noqa: E402
from vision.types import Detection  # noqa: E402

DEFAULT_DATA = Path("runs/vision-bench")
DEFAULT_COUNT = 80
MIN_CROSSINGS = 1000
HEIGHT_BINS_MM = ((400.0, 700.0), (700.0, 1000.0), (1000.0, 1500.0))
"""Bands of camera height above the top mat (mm) for the wide suite's breakdown."""


def ensure_suite(suite: str, data: Path, count: int) -> list[Path]:
    """The capture folders of ``suite`` under ``data``, generating them (mocks.scenes) if absent."""
    folder = data / f"{suite}-n{count}-g{GENERATOR_VERSION}"
    if not folder.is_dir() or not any(folder.glob(f"{suite}_*")):
        from mocks.scenes import generate_suite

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


@dataclass(frozen=True)
class TiedScore:
    """Tied/untied classification over the matched crossings of some frames: counts of each kind."""

    tied_right: int      # tied, reported tied
    untied_right: int    # untied, reported untied
    false_tied: int      # untied, reported tied (the dangerous error)
    missed_tie: int      # tied, reported untied

    @property
    def total(self) -> int:
        return self.tied_right + self.untied_right + self.false_tied + self.missed_tie

    @property
    def accuracy(self) -> float:
        return (self.tied_right + self.untied_right) / self.total if self.total else float("nan")

    @property
    def false_tied_rate(self) -> float:
        """Share of the untied crossings reported tied."""
        untied = self.untied_right + self.false_tied
        return self.false_tied / untied if untied else float("nan")

    @property
    def missed_tie_rate(self) -> float:
        """Share of the tied crossings reported untied."""
        tied = self.tied_right + self.missed_tie
        return self.missed_tie / tied if tied else float("nan")

    def __add__(self, other: TiedScore) -> TiedScore:
        return TiedScore(self.tied_right + other.tied_right, self.untied_right + other.untied_right,
                         self.false_tied + other.false_tied, self.missed_tie + other.missed_tie)


NO_TIES = TiedScore(0, 0, 0, 0)


def score_tied(det: Detection, truth: dict[str, Any]) -> TiedScore:
    """Tied/untied counts over the detections matched to truth crossings, with the one-to-one matching
    of ``vision.scoring.score_frame`` (within max(5 px, half the upper bar's width))."""
    t_uv, _, radius = truth_arrays(truth)
    d_uv = det.uv
    if len(t_uv) == 0 or len(d_uv) == 0:
        return NO_TIES
    dist = np.linalg.norm(t_uv[:, None, :] - d_uv[None, :, :], axis=2)
    allowed = dist <= radius[:, None]
    rows, cols = linear_sum_assignment(np.where(allowed, dist, 1e9))
    ok = allowed[rows, cols]
    counts = [0, 0, 0, 0]
    for r, c in zip(rows[ok], cols[ok], strict=True):
        truly, said = bool(truth["crossings"][r].get("tied", False)), det.crossings[c].tied
        counts[(0 if said else 3) if truly else (2 if said else 1)] += 1
    return TiedScore(*counts)


def run_suite(suite: str, paths: list[Path], with_dict: bool, repeat: int) -> str:
    captures = [read_capture(p) for p in paths]
    truths = [_truth(p) for p in paths]
    total = sum(len(t["crossings"]) for t in truths)
    tied_total = sum(bool(c.get("tied")) for t in truths for c in t["crossings"])
    sizes = sorted({f"{c.intrinsics.width}x{c.intrinsics.height}" for c in captures})
    ms_by: dict[str, list[float]] = {}
    ms_by_size: dict[str, dict[str, list[float]]] = {}
    scores_by: dict[str, list[FrameScore]] = {}
    tied_by: dict[str, list[TiedScore]] = {}
    for name, fn in methods(with_dict).items():
        ms_by[name], scores_by[name], ms_by_size[name], tied_by[name] = [], [], {}, []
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
            tied_by[name].append(score_tied(det, truth))
    lines = [f"suite {suite}: {len(captures)} frames ({', '.join(sizes)}), {total} true crossings"
             f" ({tied_total} tied)"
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
    lines += ["", _tied_table(tied_by, seed_name)]
    if suite == "wide":
        lines += ["", _height_table(truths, scores_by, tied_by, seed_name)]
    return "\n".join(lines)


def _tied_table(tied_by: dict[str, list[TiedScore]], seed_name: str) -> str:
    header = (f"{'tied or untied (matched crossings)':38s} {'n':>6s} {'accuracy':>8s} {'false tied':>14s}"
              f" {'missed tie':>14s}")
    lines = [header, "-" * len(header)]
    for name, scores in tied_by.items():
        if name == seed_name:
            continue  # the seed doesn't classify ties
        s = sum(scores, NO_TIES)
        untied, tied = s.untied_right + s.false_tied, s.tied_right + s.missed_tie
        false_tied, missed = f"{s.false_tied}/{untied}", f"{s.missed_tie}/{tied}"
        lines.append(f"{name:38s} {s.total:6d} {s.accuracy:8.4f} {false_tied:>8s} {100 * s.false_tied_rate:4.1f}%"
                     f" {missed:>8s} {100 * s.missed_tie_rate:4.1f}%")
    lines.append("(false tied: untied crossings reported tied -- a missed tie taken for done; missed tie: tied"
                 " crossings reported untied)")
    return "\n".join(lines)


def _height_table(truths: list[dict[str, Any]], scores_by: dict[str, list[FrameScore]],
                  tied_by: dict[str, list[TiedScore]], seed_name: str) -> str:
    heights = np.array([float(t.get("camera_height_mm", np.nan)) for t in truths])
    header = (f"{'by camera height above the top mat':38s} {'frames':>6s} {'true':>6s} {'prec':>6s} {'recall':>6s}"
              f" {'F1':>6s} {'tie med':>7s} {'p95':>6s} {'tied acc':>8s}")
    lines = [header, "-" * len(header)]
    for name in scores_by:
        for lo, hi in HEIGHT_BINS_MM:
            sel = [i for i, h in enumerate(heights) if lo <= h < hi or (hi == HEIGHT_BINS_MM[-1][1] and h == hi)]
            if not sel:
                continue
            s = combine([scores_by[name][i] for i in sel])
            t = sum((tied_by[name][i] for i in sel), NO_TIES)
            acc = "-" if name == seed_name or not t.total else f"{t.accuracy:.4f}"
            label = f"{name[:22]} {lo:.0f}-{hi:.0f} mm"
            lines.append(f"{label:38s} {len(sel):6d} {s.truths:6d} {s.precision:6.3f} {s.recall:6.3f} {s.f1:6.3f}"
                         f" {s.tie_median_mm:7.2f} {s.tie_p95_mm:6.2f} {acc:>8s}")
    return "\n".join(lines)


def _truth(capture_dir: Path) -> dict[str, Any]:
    truth = read_truth(capture_dir)
    if truth is None:
        raise SystemExit(f"error: {capture_dir} has no truth.json; the bench scores only simulator captures")
    return truth


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.vision", description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", choices=("standard", "hard", "wide", "both", "all"), default="all")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="dataset cache folder")
    parser.add_argument("--count", type=int, default=DEFAULT_COUNT, help="scenes per suite")
    parser.add_argument("--with-dict", action="store_true", help="also run the seed with the hash-map Hough")
    parser.add_argument("--repeat", type=int, default=1, help="time each frame this many times, keep the best")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    suites = {"both": ("standard", "hard"), "all": ("standard", "hard", "wide")}.get(args.suite, (args.suite,))
    for suite in suites:
        paths = ensure_suite(suite, args.data, args.count)
        print(run_suite(suite, paths, args.with_dict, max(1, args.repeat)))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
