"""Fitting the ToF depth correction (``calibration.depth_model``) to board views.

The samples (``calibration.depth_samples``) give, per view, measured depths and the reference z where
each pixel's ray meets the board's real surface, from PnP with the board's MEASURED size and shape.

The fit: pixel outliers out (against a flexible fit); the registration tilt from within-view slopes
(each view's own intercept, so that a view's own mean error cannot pose as tilt), kept when it is a few
standard errors across views from zero; then the range spline, whose stiffness is chosen by
cross-validation over whole views (a view's errors are correlated, so its samples are held out
together), on the mean residual of each held-out view's patches, where the per-pixel noise averages out.

Units: mm; (x, y) are undistorted normalised image coordinates of the OpenCV camera frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.interpolate import BSpline

from calibration.depth_model import DEGREE, DepthCalibrationError, DepthModel
from calibration.depth_samples import BoardSurface, DepthSamples, board_plane_samples


# -- fitting -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CandidateScore:
    """One model tried: its name, the penalty λ (1e6: the straight line), whether the tilt was applied,
    and its held-out RMS (mm)."""

    name: str
    smoothing: float
    tilt: bool
    cv_rms_mm: float


@dataclass(frozen=True)
class DepthFit:
    """The fitted ``model`` and how well it fits.

    ``view_bias_mm``: each view's mean residual (corrected − reference, mm) under the final model, the
    figure that shows a depth-dependent error left over; ``rms_mm`` all samples' RMS residual (includes
    the sensor's per-pixel noise); ``cv_rms_mm`` the chosen model's held-out RMS; ``candidates`` every
    model tried with its held-out RMS; ``view_depth_mm`` each view's median measured depth; ``samples``
    the total used after outlier rejection.
    """

    model: DepthModel
    view_bias_mm: NDArray[np.float64]
    view_depth_mm: NDArray[np.float64]
    rms_mm: float
    cv_rms_mm: float
    candidates: tuple[CandidateScore, ...]
    chosen: str
    samples: int
    line_only_view_bias_mm: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    tilt_t: tuple[float, float] = (0.0, 0.0)

    @property
    def view_bias_max_mm(self) -> float:
        return float(np.max(np.abs(self.view_bias_mm))) if self.view_bias_mm.size else float("nan")

    def as_dict(self) -> dict[str, Any]:
        return {"model": self.model.to_json(), "chosen": self.chosen, "views": int(self.view_bias_mm.size),
                "samples": self.samples, "rms_mm": self.rms_mm, "cv_rms_mm": self.cv_rms_mm,
                "view_bias_max_mm": self.view_bias_max_mm, "view_bias_mm": self.view_bias_mm.tolist(),
                "view_depth_mm": self.view_depth_mm.tolist(), "tilt_t": list(self.tilt_t),
                "line_only_view_bias_max_mm": float(np.max(np.abs(self.line_only_view_bias_mm)))
                if self.line_only_view_bias_mm.size else None,
                "candidates": [{"name": c.name, "smoothing": c.smoothing, "tilt": c.tilt, "cv_rms_mm": c.cv_rms_mm}
                               for c in self.candidates]}


@dataclass(frozen=True)
class _Design:
    knots: NDArray[np.float64]
    lo: float
    hi: float


def _design(knot_spacing_mm: float, lo: float, hi: float) -> _Design:
    """Equally spaced knots over [lo, hi], continued by ``DEGREE`` more on each side (not repeated at the
    ends): then a straight line has equally spaced coefficients, so the second-difference penalty leaves
    it alone, as a P-spline needs (Eilers & Marx 1996)."""
    n_inner = max(int(np.ceil((hi - lo) / knot_spacing_mm)), 1)
    inner = np.linspace(lo, hi, n_inner + 1)
    h = inner[1] - inner[0]
    knots = np.concatenate([lo - h * np.arange(DEGREE, 0, -1), inner, hi + h * np.arange(1, DEGREE + 1)])
    return _Design(knots, lo, hi)


def _columns(design: _Design, d: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64],
             tilt: bool) -> sparse.csr_array:
    """Design matrix of z = Σ c_k B_k(d·L) / L (+ g_x·d·x + g_y·d·y), sparse (4 B-splines a row)."""
    L = np.sqrt(1.0 + x * x + y * y)
    B = sparse.csr_array(BSpline.design_matrix(np.clip(d * L, design.lo, design.hi), design.knots, DEGREE))
    B = sparse.csr_array(sparse.diags_array(1.0 / L) @ B)
    if not tilt:
        return B
    return sparse.csr_array(sparse.hstack([B, sparse.csr_array(np.column_stack([d * x, d * y]))]))


def _penalty(n_coef: int, n_extra: int, smoothing: float) -> NDArray[np.float64]:
    D = np.diff(np.eye(n_coef), n=2, axis=0)
    P = np.zeros((n_coef + n_extra, n_coef + n_extra))
    P[:n_coef, :n_coef] = smoothing * (D.T @ D)
    return P


def _normal(A: sparse.csr_array, z: NDArray[np.float64], w: NDArray[np.float64] | None = None
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """AᵀWA (dense, small) and AᵀWz."""
    Aw = A if w is None else sparse.csr_array(sparse.diags_array(w) @ A)
    return np.asarray((A.T @ Aw).toarray()), np.asarray(Aw.T @ z)


def _solve(A: sparse.csr_array, z: NDArray[np.float64], w: NDArray[np.float64], P: NDArray[np.float64]
           ) -> NDArray[np.float64]:
    N, b = _normal(A, z, w)
    return np.asarray(np.linalg.solve(N + P + 1e-9 * np.eye(A.shape[1]), b), dtype=float)


def _robust_fit(A: sparse.csr_array, z: NDArray[np.float64], P: NDArray[np.float64],
                k: float = 3.0, iterations: int = 4) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Weighted least squares with samples beyond k·(1.4826·MAD) of the residuals dropped (mixed pixels
    at edges, multipath), refitted a few times."""
    keep = np.ones(len(z), bool)
    theta = _solve(A, z, keep.astype(float), P)
    for _ in range(iterations):
        r = z - A @ theta
        med = np.median(r[keep])
        scale = 1.4826 * np.median(np.abs(r[keep] - med)) + 1e-6
        new = np.abs(r - med) <= k * max(scale, 0.5)
        if np.array_equal(new, keep):
            break
        keep = new
        theta = _solve(A, z, keep.astype(float), P)
    return theta, keep


def _supported_range(d: NDArray[np.float64], spacing_mm: float, min_fraction: float = 0.3) -> tuple[float, float]:
    """The depth range over which the end knot intervals hold enough samples for the spline's end
    coefficients to be determined (mm): from the 1st to the 99th percentile, trimmed while an end
    interval holds fewer than ``min_fraction`` of the average interval's samples (and at least 100)."""
    lo, hi = (float(q) for q in np.percentile(d, [1.0, 99.0]))
    min_per_interval = max(100.0, min_fraction * len(d) * spacing_mm / max(hi - lo, spacing_mm))
    while hi - lo > 2 * spacing_mm and np.count_nonzero((d >= lo) & (d < lo + spacing_mm)) < min_per_interval:
        lo += spacing_mm / 4
    while hi - lo > 2 * spacing_mm and np.count_nonzero((d > hi - spacing_mm) & (d <= hi)) < min_per_interval:
        hi -= spacing_mm / 4
    return lo, hi


def _patch_means(r: NDArray[np.float64], d: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64],
                 group: NDArray[np.int_], min_count: int = 20) -> list[float]:
    """Mean residual over patches of each view: quadrant (x, y about the view's median) × near/far half."""
    out: list[float] = []
    for g in np.unique(group):
        m = group == g
        rv, dv, xv, yv = r[m], d[m], x[m], y[m]
        med = np.median(rv)
        rv = np.clip(rv - med, -5.0, 5.0) + med  # a pixel outlier must not decide the model
        key = ((xv > np.median(xv)).astype(int) * 4 + (yv > np.median(yv)).astype(int) * 2
               + (dv > np.median(dv)).astype(int))
        out += [float(rv[key == k].mean()) for k in range(8) if np.count_nonzero(key == k) >= min_count]
    return out


def _scaled_penalty(smoothing: float, n_samples: int, n_coef: int) -> float:
    """λ relative to the data: the penalty weighs like ``smoothing`` samples per coefficient."""
    return smoothing * n_samples / n_coef


def fit_depth_model(views: Sequence[DepthSamples], *, knot_spacing_mm: float = 20.0,
                    smoothings: Sequence[float] = (1e6, 1.0, 1e-2, 1e-4), folds: int = 5,
                    prefer_simpler_within: float = 0.05, min_gain_mm: float = 0.01, min_views: int = 6,
                    min_range_mm: float = 150.0, tilt_min_t: float = 3.0) -> DepthFit:
    """Fit the correction to the views' samples, choosing the model by cross-validation over views.

    The tilt is estimated from each view's own depth slope (with the view's own intercept), averaged
    over views, and kept when it is ``tilt_min_t`` standard errors (across views) from zero; the range
    spline is then fitted with it fixed. ``smoothings``: the spline penalties tried (relative to the data;
    1e6 is, in effect, the straight line). The held-out figure is the RMS of the mean residual over patches of
    each held-out view (its quadrants, near and far half: ~8 patches a view), so the sensor's per-pixel
    noise averages out and what is left is the model's systematic error. A more flexible model must beat
    the simpler one's figure by ``prefer_simpler_within`` (a fraction) and by ``min_gain_mm`` to be chosen.

    Raises:
        DepthCalibrationError: fewer than ``min_views`` views with samples, or their measured depths span
            less than ``min_range_mm`` (the scale would not be determined).
    """
    used = [v for v in views if len(v) > 0]
    if len(used) < min_views:
        raise DepthCalibrationError(f"depth calibration needs at least {min_views} board views with depth, got "
                                    f"{len(used)}")
    d = np.concatenate([v.depth_mm for v in used])
    x = np.concatenate([v.x for v in used])
    y = np.concatenate([v.y for v in used])
    z = np.concatenate([v.z_ref_mm for v in used])
    group = np.concatenate([np.full(len(v), i) for i, v in enumerate(used)])
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(z)) and np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise DepthCalibrationError("depth samples contain NaN or infinite values")
    r = d * np.sqrt(1.0 + x * x + y * y)  # measured range
    lo, hi = _supported_range(r, knot_spacing_mm)
    if hi - lo < min_range_mm:
        raise DepthCalibrationError(f"the board views' ranges span only {hi - lo:.0f} mm ({lo:.0f}-{hi:.0f}); "
                                    f"depth calibration needs {min_range_mm:.0f} mm: view the board from "
                                    "several heights")
    inside = (r >= lo) & (r <= hi)  # the model is fitted where it is defined; beyond, it extrapolates
    d, x, y, z, group = d[inside], x[inside], y[inside], z[inside], group[inside]
    design = _design(knot_spacing_mm, lo, hi)
    n_coef = len(design.knots) - DEGREE - 1
    A = _columns(design, d, x, y, tilt=False)
    # Outliers (mixed pixels at edges, multipath) are found once, against a flexible fit of all views,
    # so that what follows can use plain least squares on precomputed normal equations.
    P_flex = _penalty(n_coef, 0, _scaled_penalty(min(smoothings), len(z), n_coef))
    _, keep = _robust_fit(A, z, P_flex)
    A, z, d, x, y, group = A[keep], z[keep], d[keep], x[keep], y[keep], group[keep]
    tilt_cols = np.column_stack([d * x, d * y])

    # The tilt, from within views only: a registration rotation shows as the same depth slope across
    # every view, while a view's mean also carries errors of its own (its plane's distance, and the
    # rotation's effect on a tilted plane), which a joint fit would confuse with the tilt.
    gains = np.zeros(2)
    N_flex, _ = _normal(A, z)
    for _ in range(3):
        theta = np.linalg.solve(N_flex + P_flex + 1e-9 * np.eye(n_coef), A.T @ (z - tilt_cols @ gains))
        resid = A @ theta + tilt_cols @ gains - z
        slopes = _within_view_slopes(resid, tilt_cols, group)
        gains = gains - slopes.mean(axis=0)
    slopes = _within_view_slopes(A @ theta + tilt_cols @ gains - z, tilt_cols, group)
    spread = slopes.std(axis=0, ddof=1) / np.sqrt(len(slopes)) if len(slopes) > 2 else np.full(2, np.inf)
    tilt_t = np.abs(gains) / np.maximum(spread, 1e-12)
    use_tilt = bool(np.max(tilt_t) > tilt_min_t)
    if not use_tilt:
        gains = np.zeros(2)
    z_fit = z - tilt_cols @ gains

    fold = (np.arange(len(used)) % min(folds, len(used)))[group]
    n_folds = int(fold.max()) + 1
    normal = [_normal(A[fold == k], z_fit[fold == k]) for k in range(n_folds)]
    N_all = sum(n for n, _ in normal)
    b_all = sum(b for _, b in normal)
    scores: list[CandidateScore] = []
    for smoothing in smoothings:
        P = _penalty(n_coef, 0, _scaled_penalty(smoothing, len(z), n_coef))
        held: list[float] = []
        for k in range(n_folds):
            theta = np.linalg.solve(N_all - normal[k][0] + P + 1e-9 * np.eye(n_coef), b_all - normal[k][1])
            test = fold == k
            held += _patch_means(z_fit[test] - A[test] @ theta, d[test], x[test], y[test], group[test])
        name = ("line" if smoothing >= 1e5 else f"spline λ={smoothing:g}") + (" + tilt" if use_tilt else "")
        scores.append(CandidateScore(name, float(smoothing), use_tilt, float(np.sqrt(np.mean(np.square(held))))))
    # Simplest first (the straight line, then more flexible): a candidate must beat the choice clearly.
    order = sorted(range(len(scores)), key=lambda i: -scores[i].smoothing)
    best = order[0]
    for i in order[1:]:
        gain = scores[best].cv_rms_mm - scores[i].cv_rms_mm
        if gain > prefer_simpler_within * scores[best].cv_rms_mm and gain > min_gain_mm:
            best = i
    chosen = scores[best]
    P = _penalty(n_coef, 0, _scaled_penalty(chosen.smoothing, len(z), n_coef))
    coef = np.linalg.solve(N_all + P + 1e-9 * np.eye(n_coef), b_all)
    tilt_gains = (float(gains[0]), float(gains[1]))
    # The straight line through the spline over the range (for extrapolation and the summary figures).
    grid = np.linspace(lo, hi, 200)
    spline_vals = BSpline(design.knots, coef, DEGREE)(grid)
    a1, a0 = np.polyfit(grid, spline_vals, 1)
    line_only = chosen.smoothing >= 1e5
    model = DepthModel(line=(float(a0), float(a1)), tilt=tilt_gains, range_mm=(lo, hi),
                       knots_mm=() if line_only else tuple(float(t) for t in design.knots),
                       coefficients_mm=() if line_only else tuple(float(c) for c in coef))
    resid = model.correct_mm(d, x, y) - z
    bias = np.array([np.mean(resid[group == i]) for i in range(len(used))])
    line_model = DepthModel(line=(float(a0), float(a1)), tilt=tilt_gains, range_mm=(lo, hi))
    resid_line = line_model.correct_mm(d, x, y) - z
    bias_line = np.array([np.mean(resid_line[group == i]) for i in range(len(used))])
    depth_med = np.array([np.median(v.depth_mm) for v in used])
    return DepthFit(model, bias, depth_med, float(np.sqrt(np.mean(resid**2))), chosen.cv_rms_mm,
                    tuple(scores), chosen.name, len(z), bias_line, (float(tilt_t[0]), float(tilt_t[1])))


def _within_view_slopes(resid: NDArray[np.float64], tilt_cols: NDArray[np.float64],
                        group: NDArray[np.int_], min_count: int = 50) -> NDArray[np.float64]:
    """(V, 2) each view's least-squares slope of ``resid`` on the tilt columns (d·x, d·y), with the view's
    own intercept; views with too few samples or no spread in x or y are left out."""
    out = []
    for g in np.unique(group):
        m = group == g
        if np.count_nonzero(m) < min_count:
            continue
        cols = tilt_cols[m] - tilt_cols[m].mean(axis=0)
        if np.min(np.linalg.svd(cols, compute_uv=False)) < 1e-6:
            continue
        out.append(np.linalg.lstsq(cols, resid[m] - resid[m].mean(), rcond=None)[0])
    return np.asarray(out, dtype=float).reshape(-1, 2)


__all__ = ["BoardSurface", "CandidateScore", "DepthFit", "DepthSamples", "board_plane_samples", "fit_depth_model"]
