"""Score detections against a capture's truth: one-to-one matching of image positions, 3D tie errors.

A detection matches a truth crossing when they are within max(5 px, half the upper bar's apparent
width) in the image; the assignment is the optimal one-to-one matching (scipy linear_sum_assignment).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from vision.capture import CaptureError, read_sidecar
from vision.types import Detection

TRUTH_FILE = "truth.json"
"""A simulator's ground truth, written beside a capture as a sidecar (never part of ``Capture``)."""


def read_truth(capture_dir: str | Path) -> dict[str, Any] | None:
    """The ``truth.json`` sidecar of a capture folder, or None for a capture without one (a real one).

    Raises:
        CaptureError: the file exists but is not a JSON object.
    """
    truth = read_sidecar(capture_dir, TRUTH_FILE)
    if truth is not None and not isinstance(truth, dict):
        raise CaptureError(f"{Path(capture_dir) / TRUTH_FILE}: expected a JSON object")
    return truth


@dataclass(frozen=True)
class FrameScore:
    """Counts for one frame, and the 3D tie errors (mm) of the matched pairs."""

    true_positives: int
    detections: int
    truths: int
    tie_errors_mm: NDArray[np.float64]
    uv_errors_px: NDArray[np.float64]


def truth_arrays(truth: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(N, 2) u, v; (N, 3) tie points; (N,) match radius px, from a truth.json mapping.

    Raises:
        ValueError: the truth has no ``crossings`` list.
    """
    crossings = truth.get("crossings")
    if not isinstance(crossings, list):
        raise ValueError("truth has no 'crossings' list")
    uv = np.array([[c["u"], c["v"]] for c in crossings], dtype=float).reshape(-1, 2)
    xyz = np.array([c["xyz_camera_mm"] for c in crossings], dtype=float).reshape(-1, 3)
    radius = np.array([max(5.0, 0.5 * float(c.get("bar_width_px", 0.0))) for c in crossings], dtype=float)
    return uv, xyz, radius


def score_frame(detection: Detection, truth: dict[str, Any]) -> FrameScore:
    """Match one frame's detections to its truth."""
    t_uv, t_xyz, radius = truth_arrays(truth)
    d_uv = detection.uv
    d_xyz = detection.xyz_camera_mm
    if len(t_uv) == 0 or len(d_uv) == 0:
        return FrameScore(0, len(d_uv), len(t_uv), np.zeros(0), np.zeros(0))
    dist = np.linalg.norm(t_uv[:, None, :] - d_uv[None, :, :], axis=2)
    allowed = dist <= radius[:, None]
    rows, cols = linear_sum_assignment(np.where(allowed, dist, 1e9))
    ok = allowed[rows, cols]
    rows, cols = rows[ok], cols[ok]
    errs = np.linalg.norm(t_xyz[rows] - d_xyz[cols], axis=1)
    return FrameScore(int(ok.sum()), len(d_uv), len(t_uv), errs, dist[rows, cols])


@dataclass(frozen=True)
class SuiteScore:
    precision: float
    recall: float
    f1: float
    tie_median_mm: float
    tie_p95_mm: float
    tie_max_mm: float
    truths: int
    detections: int


def combine(scores: list[FrameScore]) -> SuiteScore:
    """Pool frame scores into precision, recall, F1 and tie-error statistics."""
    tp = sum(s.true_positives for s in scores)
    nd = sum(s.detections for s in scores)
    nt = sum(s.truths for s in scores)
    precision = tp / nd if nd else 0.0
    recall = tp / nt if nt else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    errs = np.concatenate([s.tie_errors_mm for s in scores]) if scores else np.zeros(0)
    if errs.size == 0:
        errs = np.array([np.nan])
    return SuiteScore(precision, recall, f1, float(np.median(errs)), float(np.percentile(errs, 95)),
                      float(np.max(errs)), nt, nd)
