"""Where the arm's base stands on the mat after it was moved: register the crossings it now sees to the
crossings already mapped.

A moved cart or a crane-set base lands a few centimetres and a degree or two from where it was asked
to go. The crossings seen from the new placement (in its base frame) and those mapped from earlier
placements (in the mat's frame) are the same physical points. A rebar grid is periodic, so a
registration is ambiguous by one bar spacing. The prior (where the base was asked to go, and how far
off such a move can land) limits the shifts tried. Among them, where the crossings' tie state is known
on both sides (the earlier placement tied what it reached; vision sees the wire), the shift whose
matches agree on it wins: shifted by a spacing, untied crossings seen land on tied ones mapped. Without
tie states, several shifts a spacing apart may match about as many crossings: each is refined by an
iterated rigid fit (Kabsch, as ICP), and the one that fits clearly best wins, because no mat's bars lie
at exactly their spacing: a fit a spacing off leaves the bars' scatter (millimetres), the right one only
the detection's noise. Fits about as good are refused as ambiguous, as is a result with too few
crossings matched, matches bunched along a line (the rotation is then unconstrained), or too large a
residual.

Frames: mat frame (the first placement's base frame), base frame of the new placement; mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from calibration.transforms import apply, invert, make_transform

MAX_CONTENDERS = 5
"""At most this many registrations, each a period of the grid from the others, are fitted and compared."""
RESIDUAL_CLEARLY_BETTER = 0.6
"""The best fit's residual must be under this fraction of the next one's to be believed."""
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_MM = 1.5
MAX_OUTLIER_SHARE = 0.25
"""A matched pair whose residual is over ``OUTLIER_FACTOR`` times the median (and ``OUTLIER_FLOOR_MM``) is
left out of the fit, up to this share of the pairs (``_without_outliers``)."""
PRIOR_SLACK = 1.5
"""A fit whose pose lies beyond this many times the move's stated uncertainty from the prior is set aside
when a nearer one exists."""


class RelocalizationError(RuntimeError):
    """The new placement's pose on the mat can't be established; the message says why."""


@dataclass(frozen=True)
class RelocalizationLimits:
    """``min_matches``: crossings that must match; ``min_spread_mm``: their spread across the smaller
    principal direction; ``max_rms_mm``: the fit's residual; ``match_fraction``: pairs closer than this
    fraction of the smallest spacing match; ``iterations`` of the fit; ``prior_uncertainty_mm`` and
    ``_deg``: how far from the prior the placement may have landed (a manual move: about 50 mm, 2°)."""

    min_matches: int = 6
    min_spread_mm: float = 80.0
    max_rms_mm: float = 2.0
    match_fraction: float = 0.35
    iterations: int = 8
    prior_uncertainty_mm: float = 50.0
    prior_uncertainty_deg: float = 2.5


@dataclass(frozen=True)
class Relocalization:
    """``T_mat_base`` (4x4, mm): the new placement's base in the mat frame. ``matches``: crossings used;
    ``rms_mm`` / ``max_mm``: the fit's residuals (3D); ``shift_from_prior_mm`` / ``turn_from_prior_deg``:
    how far the placement landed from where it was asked to go."""

    T_mat_base: NDArray[np.float64]
    matches: int
    rms_mm: float
    max_mm: float
    shift_from_prior_mm: float
    turn_from_prior_deg: float


def relocalize(mapped_mat_mm: ArrayLike, seen_base_mm: ArrayLike, T_mat_base_prior: ArrayLike,
               spacing_mm: float, limits: RelocalizationLimits | None = None,
               mapped_tied: ArrayLike | None = None, seen_tied: ArrayLike | None = None) -> Relocalization:
    """The base's pose in the mat frame from crossings seen (N, 3, base) and mapped (M, 3, mat), with the
    crossings' tie states where known (``mapped_tied`` (M,), ``seen_tied`` (N,)).

    ``spacing_mm`` is the grid's smallest bar spacing (from the mapped crossings, ``smallest_spacing``).

    Raises:
        RelocalizationError: ambiguous, too few or too bunched matches, or too large a residual.
    """
    limits = limits or RelocalizationLimits()
    mapped = np.asarray(mapped_mat_mm, dtype=float).reshape(-1, 3)
    seen = np.asarray(seen_base_mm, dtype=float).reshape(-1, 3)
    prior = np.asarray(T_mat_base_prior, dtype=float)
    if len(mapped) < limits.min_matches or len(seen) < limits.min_matches:
        raise RelocalizationError(f"too few crossings to register: {len(seen)} seen, {len(mapped)} mapped "
                                  f"(need {limits.min_matches} of each)")
    tree = cKDTree(mapped)
    radius = limits.match_fraction * spacing_mm
    contenders = _contenders(tree, mapped_tied, seen, seen_tied, prior, spacing_mm, radius, limits)
    fits = [_refine(tree, mapped, seen, T, radius, limits) for T in contenders]
    # A fit can slide a spacing away from where it started; one farther from the prior than the move can
    # land is not where the base stands (when some fit is nearer).
    plausible = [f for f in fits if _shift_mm(prior, f.T) <= PRIOR_SLACK * limits.prior_uncertainty_mm]
    fit = _best_fit(plausible or fits, limits, spacing_mm)
    if fit.matched < limits.min_matches:
        raise RelocalizationError(f"only {fit.matched} of {len(seen)} crossings seen match the mapped ones (need "
                                  f"{limits.min_matches}); the placement may be more than half a bar spacing "
                                  f"({spacing_mm / 2:.0f} mm) from where it was asked to go")
    if fit.spread_mm < limits.min_spread_mm:
        raise RelocalizationError(f"the {fit.matched} matching crossings lie along a line ({fit.spread_mm:.0f} mm "
                                  f"across, need {limits.min_spread_mm:.0f} mm): the placement's turn can't be "
                                  "measured")
    if fit.rms_mm > limits.max_rms_mm:
        raise RelocalizationError(f"the registration's residual is {fit.rms_mm:.2f} mm RMS over {fit.matched} "
                                  f"crossings (max {fit.max_mm:.1f} mm; limit {limits.max_rms_mm:.1f} mm RMS): the "
                                  "crossings seen don't fit the map")
    delta = invert(prior) @ fit.T
    return Relocalization(fit.T, fit.matched, fit.rms_mm, fit.max_mm, float(np.linalg.norm(delta[:3, 3])),
                          float(np.degrees(Rotation.from_matrix(delta[:3, :3]).magnitude())))


@dataclass(frozen=True)
class _Fit:
    T: NDArray[np.float64]
    matched: int
    spread_mm: float
    rms_mm: float
    max_mm: float

    def usable(self, limits: RelocalizationLimits) -> bool:
        return self.matched >= limits.min_matches and self.spread_mm >= limits.min_spread_mm


def _refine(tree: cKDTree, mapped: NDArray[np.float64], seen: NDArray[np.float64], T_start: NDArray[np.float64],
            radius_mm: float, limits: RelocalizationLimits) -> _Fit:
    """The iterated rigid fit (ICP) from one starting pose."""
    T, radius = T_start, radius_mm
    pairs: tuple[NDArray[np.intp], NDArray[np.intp]] = (np.zeros(0, np.intp), np.zeros(0, np.intp))
    for _ in range(limits.iterations):
        dist, idx = tree.query(apply(T, seen), distance_upper_bound=radius)
        ok = np.isfinite(dist)
        pairs = (np.flatnonzero(ok), idx[ok])
        if len(pairs[0]) < limits.min_matches or _minor_spread(mapped[pairs[1]]) < limits.min_spread_mm:
            break
        T = _rigid_fit(seen[pairs[0]], mapped[pairs[1]])
        radius = max(3.0 * limits.max_rms_mm, 0.5 * radius)  # tighten once the first fit has pulled it in
    if not len(pairs[0]):
        return _Fit(T, 0, 0.0, float("inf"), float("inf"))
    T, pairs = _without_outliers(T, seen, mapped, pairs, limits)
    residual = np.linalg.norm(apply(T, seen[pairs[0]]) - mapped[pairs[1]], axis=1)
    return _Fit(T, len(pairs[0]), _minor_spread(mapped[pairs[1]]), float(np.sqrt(np.mean(residual**2))),
                float(residual.max()))


def _without_outliers(T: NDArray[np.float64], seen: NDArray[np.float64], mapped: NDArray[np.float64],
                      pairs: tuple[NDArray[np.intp], NDArray[np.intp]], limits: RelocalizationLimits
                      ) -> tuple[NDArray[np.float64], tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """The fit again without the pairs far off the rest (over ``OUTLIER_FACTOR`` times the median residual,
    and over ``OUTLIER_FLOOR_MM``), judged anew after each refit (outliers pull the first fit towards
    them): a crossing the map holds a few millimetres off, or one vision placed badly in this frame, must
    not spoil the placement. At most ``MAX_OUTLIER_SHARE`` of the pairs go; a fit that would lose more keeps
    them all (and its residual says what it is)."""
    fitted, keep = T, np.ones(len(pairs[0]), dtype=bool)
    for _ in range(4):
        residual = np.linalg.norm(apply(fitted, seen[pairs[0]]) - mapped[pairs[1]], axis=1)
        inliers = residual <= max(OUTLIER_FACTOR * float(np.median(residual[keep])), OUTLIER_FLOOR_MM)
        if np.array_equal(inliers, keep) or inliers.sum() < max(limits.min_matches,
                                                                 (1.0 - MAX_OUTLIER_SHARE) * len(inliers)):
            break
        keep, fitted = inliers, _rigid_fit(seen[pairs[0][inliers]], mapped[pairs[1][inliers]])
    return fitted, (pairs[0][keep], pairs[1][keep])


def _shift_mm(prior: NDArray[np.float64], T: NDArray[np.float64]) -> float:
    return float(np.linalg.norm((invert(prior) @ T)[:2, 3]))


def _best_fit(fits: list[_Fit], limits: RelocalizationLimits, spacing_mm: float) -> _Fit:
    """Of the contenders' fits, the one whose residual is clearly the smallest. Real bars are never laid
    at exactly their spacing, so a registration a spacing off leaves residuals of the bars' scatter (mm)
    while the right one leaves the detection's noise.

    Raises:
        RelocalizationError: two usable fits a spacing apart are about as good.
    """
    usable: list[_Fit] = []
    for fit in sorted((f for f in fits if f.usable(limits)), key=lambda f: f.rms_mm):
        if all(_apart(fit.T, other.T, spacing_mm) for other in usable):  # contenders may converge to one fit
            usable.append(fit)
    if not usable or usable[0].rms_mm > limits.max_rms_mm:
        return usable[0] if usable else fits[0]  # no fit holds: the caller says why
    if len(usable) > 1 and usable[0].rms_mm > RESIDUAL_CLEARLY_BETTER * usable[1].rms_mm:
        raise RelocalizationError(f"the placement is ambiguous: registrations a bar spacing apart fit about as "
                                  f"well ({usable[0].rms_mm:.2f} and {usable[1].rms_mm:.2f} mm RMS); mark the "
                                  "formwork or probe a crossing to tell them apart")
    return usable[0]


def _contenders(tree: cKDTree, mapped_tied: ArrayLike | None, seen: NDArray[np.float64],
                seen_tied: ArrayLike | None, prior: NDArray[np.float64], spacing_mm: float, radius_mm: float,
                limits: RelocalizationLimits) -> list[NDArray[np.float64]]:
    """Starting poses for the fit: the prior turned (steps of 1°) and moved (steps of a sixth of a
    spacing) within its uncertainty, scored by how the crossings seen land (tie-state agreements less
    twice the disagreements where states are known, else the number of matches); the best of each
    period that scores about as well as the best of all. Without tie states, a shift a period off can
    match more crossings than the right one (it slides the view over the mapped area): then every period
    that matches enough is a contender, and the fits decide."""
    use_tied = mapped_tied is not None and seen_tied is not None
    m_tied = np.asarray(mapped_tied, dtype=bool) if use_tied else None
    s_tied = np.asarray(seen_tied, dtype=bool) if use_tied else None
    step = spacing_mm / 6.0
    reach = limits.prior_uncertainty_mm + step
    steps = np.arange(-np.ceil(reach / step), np.ceil(reach / step) + 1) * step
    turns = np.radians(np.arange(-np.ceil(limits.prior_uncertainty_deg), np.ceil(limits.prior_uncertainty_deg) + 1))
    scored = []
    for turn in turns:
        turned = prior @ make_transform(Rotation.from_euler("z", turn).as_matrix(), np.zeros(3))
        for dx in steps:
            for dy in steps:
                if np.hypot(dx, dy) > reach:
                    continue
                candidate = turned.copy()
                candidate[:2, 3] += (dx, dy)
                scored.append((_score(tree, candidate, seen, m_tied, s_tied, radius_mm, step),
                               float(np.hypot(dx, dy)), candidate))
    scored.sort(key=lambda item: (-item[0], item[1]))
    best = scored[0][0]
    if best <= 0.0:
        return [prior]  # nothing matches anywhere near: the fit says so
    kept: list[NDArray[np.float64]] = []
    enough = max(1.0, 0.2 * best) if use_tied else best - 0.5 * limits.min_matches
    for score, _, candidate in scored:
        if best - score >= enough or len(kept) == MAX_CONTENDERS:
            break
        if all(_apart(candidate, other, spacing_mm) for other in kept):
            kept.append(candidate)
    return kept


def _score(tree: cKDTree, candidate: NDArray[np.float64], seen: NDArray[np.float64],
           mapped_tied: NDArray[np.bool_] | None, seen_tied: NDArray[np.bool_] | None, radius_mm: float,
           scale_mm: float) -> float:
    """How well the seen crossings land on the mapped ones from ``candidate``: each match weighs more the
    nearer it lands; with tie states, an agreeing match adds its weight and a disagreeing one takes
    twice that away."""
    dist, idx = tree.query(apply(candidate, seen), distance_upper_bound=radius_mm)
    ok = np.isfinite(dist)
    weight = np.exp(-((dist[ok] / scale_mm) ** 2))
    if mapped_tied is None or seen_tied is None:
        return float(weight.sum())
    agree = mapped_tied[idx[ok]] == seen_tied[ok]
    return float(np.sum(np.where(agree, weight, -2.0 * weight)))


def _apart(a: NDArray[np.float64], b: NDArray[np.float64], spacing_mm: float) -> bool:
    return float(np.linalg.norm(a[:2, 3] - b[:2, 3])) > 0.5 * spacing_mm


def smallest_spacing(points_mm: ArrayLike) -> float:
    """The typical distance between neighbouring crossings (the smaller bar spacing), mm."""
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    if len(pts) < 2:
        raise RelocalizationError("a spacing needs at least two crossings")
    dist, _ = cKDTree(pts).query(pts, k=2)
    return float(np.median(dist[:, 1]))


def _rigid_fit(source: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation and translation taking ``source`` onto ``target`` in the least-squares sense (Kabsch)."""
    rotation, _ = Rotation.align_vectors(target - target.mean(axis=0), source - source.mean(axis=0))
    R = rotation.as_matrix()
    return make_transform(R, target.mean(axis=0) - R @ source.mean(axis=0))


def _minor_spread(points: NDArray[np.float64]) -> float:
    centred = points[:, :2] - points[:, :2].mean(axis=0)
    return float(2.0 * np.sqrt(np.linalg.eigvalsh(np.cov(centred.T))[0])) if len(points) > 2 else 0.0
