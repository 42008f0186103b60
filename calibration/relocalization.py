"""Where the arm's base stands on the mat after it was moved: register the crossings it now sees to the
crossings already mapped.

A moved cart or a crane-set base lands a few centimetres and a degree or two from where it was asked
to go. The crossings seen from the new placement (in its base frame) and those mapped from earlier
placements (in the mat's frame) are the same physical points. A rebar grid is periodic, so a
registration is ambiguous by one bar spacing. The prior (where the base was asked to go, and how far
off such a move can land) limits the shifts tried. Among them, where the crossings' tie state is known
on both sides (the earlier placement tied what it reached; vision sees the wire), the shift whose
matches agree on it wins: shifted by a spacing, untied crossings seen land on tied ones mapped. Without
tie states the shift matching the most crossings wins, which a periodic grid can fool when the prior's
uncertainty exceeds half a spacing: then a winner that does not clearly beat a shift a spacing away is
refused as ambiguous. Then an iterated rigid fit (Kabsch, as ICP) refines it, and the
result is refused when too few crossings match, when they are bunched (the rotation is then
unconstrained), or when the fit's residual is too large.

Frames: mat frame (the first placement's base frame), base frame of the new placement; mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from calibration.transforms import apply, invert, make_transform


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
    T = _best_shift(tree, mapped_tied, seen, seen_tied, prior, spacing_mm, radius, limits.prior_uncertainty_mm,
                    limits.prior_uncertainty_deg)
    pairs: tuple[NDArray[np.intp], NDArray[np.intp]] = (np.zeros(0, np.intp), np.zeros(0, np.intp))
    for _ in range(limits.iterations):
        dist, idx = tree.query(apply(T, seen), distance_upper_bound=radius)
        ok = np.isfinite(dist)
        pairs = (np.flatnonzero(ok), idx[ok])
        if len(pairs[0]) < limits.min_matches or _minor_spread(mapped[pairs[1]]) < limits.min_spread_mm:
            break
        T = _rigid_fit(seen[pairs[0]], mapped[pairs[1]])
        radius = max(3.0 * limits.max_rms_mm, 0.5 * radius)  # tighten once the first fit has pulled it in
    matched = len(pairs[0])
    if matched < limits.min_matches:
        raise RelocalizationError(f"only {matched} of {len(seen)} crossings seen match the mapped ones (need "
                                  f"{limits.min_matches}); the placement may be more than half a bar spacing "
                                  f"({spacing_mm / 2:.0f} mm) from where it was asked to go")
    residual = np.linalg.norm(apply(T, seen[pairs[0]]) - mapped[pairs[1]], axis=1)
    spread = _minor_spread(mapped[pairs[1]])
    if spread < limits.min_spread_mm:
        raise RelocalizationError(f"the {matched} matching crossings lie along a line ({spread:.0f} mm across, "
                                  f"need {limits.min_spread_mm:.0f} mm): the placement's turn can't be measured")
    rms = float(np.sqrt(np.mean(residual**2)))
    if rms > limits.max_rms_mm:
        raise RelocalizationError(f"the registration's residual is {rms:.2f} mm RMS (limit "
                                  f"{limits.max_rms_mm:.1f} mm): the crossings seen don't fit the map")
    delta = invert(prior) @ T
    return Relocalization(T, matched, rms, float(residual.max()), float(np.linalg.norm(delta[:3, 3])),
                          float(np.degrees(Rotation.from_matrix(delta[:3, :3]).magnitude())))


def _best_shift(tree: cKDTree, mapped_tied: ArrayLike | None, seen: NDArray[np.float64],
                seen_tied: ArrayLike | None, prior: NDArray[np.float64], spacing_mm: float,
                radius_mm: float, uncertainty_mm: float, uncertainty_deg: float) -> NDArray[np.float64]:
    """The prior turned (steps of 1°) and moved (steps of a sixth of a spacing), within its uncertainty,
    to where the crossings seen score best: tie-state agreements less twice the disagreements where states are known,
    else the number of matches.

    Raises:
        RelocalizationError: the best shift does not beat one a spacing away by a clear margin.
    """
    use_tied = mapped_tied is not None and seen_tied is not None
    if not use_tied and uncertainty_mm > 0.45 * spacing_mm:
        raise RelocalizationError(f"the placement may be off by {uncertainty_mm:.0f} mm, more than half the bar "
                                  f"spacing ({spacing_mm:.0f} mm), and no tie states are known to tell the grid's "
                                  "periods apart: mark the formwork or probe a crossing")
    m_tied = np.asarray(mapped_tied, dtype=bool) if use_tied else None
    s_tied = np.asarray(seen_tied, dtype=bool) if use_tied else None
    step = spacing_mm / 6.0
    reach = uncertainty_mm + step
    steps = np.arange(-np.ceil(reach / step), np.ceil(reach / step) + 1) * step
    turns = np.radians(np.arange(-np.ceil(uncertainty_deg), np.ceil(uncertainty_deg) + 1))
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
    best, runner_up = scored[0], next((s for s in scored[1:] if _apart(s[2], scored[0][2], spacing_mm)), None)
    if best[0] <= 0.0:
        return prior  # nothing matches anywhere near: the fit below says so
    if runner_up is not None and best[0] - runner_up[0] < max(1.0, 0.2 * best[0]):
        raise RelocalizationError(f"the placement is ambiguous: shifts a bar spacing apart match about as well "
                                  f"(scores {best[0]:.1f} and {runner_up[0]:.1f}); mark the formwork or probe a "
                                  "crossing to tell them apart")
    return best[2]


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
