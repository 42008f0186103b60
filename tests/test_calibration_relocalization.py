"""Re-localising a moved base by the crossings it sees: right despite the grid's period, refused when unsure."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.relocalization import RelocalizationError, relocalize, smallest_spacing
from calibration.transforms import apply, invert, make_transform, rot_z


def _grid(xs: np.ndarray, ys: np.ndarray, z: float = -330.0) -> np.ndarray:
    return np.array([[x, y, z] for x in xs for y in ys])


_LAID = np.random.default_rng(3)
MAT = _grid(np.arange(0.0, 3000.0, 130.0) + _LAID.normal(0.0, 2.0, 24),
            np.arange(0.0, 2000.0, 160.0) + _LAID.normal(0.0, 2.0, 13))
"""A mat as laid: each bar a few mm off its spacing (as on any real mat)."""
PERFECT = _grid(np.arange(0.0, 3000.0, 130.0), np.arange(0.0, 2000.0, 160.0))
"""A mat no one can lay: every bar exactly at its spacing."""
T_MAT_BASE_TRUE = make_transform(rot_z(np.radians(91.5)), [1700.0, -300.0, 0.0])


def _seen_from(T_mat_base: np.ndarray, region: tuple[float, float], noise: float = 0.4, seed: int = 0) -> np.ndarray:
    """The crossings a placement sees (its base frame), those with mat x in ``region``, with noise."""
    rng = np.random.default_rng(seed)
    pts = MAT[(MAT[:, 0] >= region[0]) & (MAT[:, 0] < region[1])]
    return apply(invert(T_mat_base), pts) + rng.normal(0.0, noise, pts.shape)


def _error_at_crossings(T_mat_base: np.ndarray, region: tuple[float, float]) -> float:
    """The largest error (mm) the fitted pose makes at the crossings of a region (mat x)."""
    pts = MAT[(MAT[:, 0] >= region[0]) & (MAT[:, 0] < region[1])]
    return float(np.max(np.linalg.norm(apply(T_mat_base @ invert(T_MAT_BASE_TRUE), pts) - pts, axis=1)))


def _prior(dx: float, dy: float, deg: float) -> np.ndarray:
    return T_MAT_BASE_TRUE @ make_transform(rot_z(np.radians(deg)), [dx, dy, 0.0])


def test_a_manual_move_within_its_tolerance_is_found_to_a_fraction_of_a_mm() -> None:
    mapped = MAT[MAT[:, 0] < 1500.0]  # what the earlier placements tied
    seen = _seen_from(T_MAT_BASE_TRUE, (1100.0, 2400.0))
    result = relocalize(mapped, seen, _prior(40.0, -35.0, 1.8), smallest_spacing(mapped))
    assert _error_at_crossings(result.T_mat_base, (1100.0, 1500.0)) < 0.5  # where the views overlap
    assert _error_at_crossings(result.T_mat_base, (1100.0, 2400.0)) < 1.5  # extrapolated 0.9 m beyond
    assert result.rms_mm < 1.0 and result.matches >= 9
    assert result.shift_from_prior_mm == pytest.approx(np.hypot(40.0, 35.0), abs=3.0)


def test_the_grids_period_is_resolved_by_the_tie_state_of_the_overlap() -> None:
    """Off by nearly a spacing: matches alone would slide the view one row into the tied region; the tie
    state (tied where the earlier placement worked, untied beyond) tells which shift is right."""
    mapped = MAT[MAT[:, 0] < 1500.0]
    mapped_tied = np.ones(len(mapped), dtype=bool)
    inside = (MAT[:, 0] >= 1100.0) & (MAT[:, 0] < 2400.0)
    seen = _seen_from(T_MAT_BASE_TRUE, (1100.0, 2400.0))
    seen_tied = MAT[inside][:, 0] < 1500.0
    prior = T_MAT_BASE_TRUE.copy()
    prior[0, 3] -= 60.0  # 60 mm off along the mat's x (spacing 130 mm), towards the tied region
    wide = {"prior_uncertainty_mm": 120.0}
    from calibration.relocalization import RelocalizationLimits

    result = relocalize(mapped, seen, prior, 130.0, RelocalizationLimits(**wide), mapped_tied, seen_tied)
    assert _error_at_crossings(result.T_mat_base, (1100.0, 1500.0)) < 0.5
    perfect_seen = apply(invert(T_MAT_BASE_TRUE), PERFECT[(PERFECT[:, 0] >= 1100.0) & (PERFECT[:, 0] < 2400.0)])
    with pytest.raises(RelocalizationError, match="ambiguous"):  # a perfect grid without them: it can't tell
        relocalize(PERFECT[PERFECT[:, 0] < 1500.0], perfect_seen, prior, 130.0, RelocalizationLimits(**wide))


def test_without_tie_states_the_grids_period_is_resolved_by_the_bars_scatter() -> None:
    """Real bars lie a few mm off their spacing: registered a spacing off, the fit keeps that scatter."""
    from calibration.relocalization import RelocalizationLimits

    mapped = MAT[MAT[:, 0] < 1500.0]
    seen = _seen_from(T_MAT_BASE_TRUE, (1100.0, 2400.0))
    prior = T_MAT_BASE_TRUE.copy()
    prior[0, 3] -= 60.0
    result = relocalize(mapped, seen, prior, 130.0, RelocalizationLimits(prior_uncertainty_mm=120.0))
    error = np.linalg.norm(apply(result.T_mat_base @ invert(T_MAT_BASE_TRUE), mapped) - mapped, axis=1)
    assert float(np.max(error[mapped[:, 0] > 1100.0])) < 0.5 and result.rms_mm < 1.0


@pytest.mark.parametrize(("region", "message"), [((1400.0, 1500.0), "along a line"),
                                                 ((2500.0, 2900.0), "only 0 of")])
def test_too_little_overlap_is_refused_with_the_reason(region: tuple[float, float], message: str) -> None:
    mapped = MAT[MAT[:, 0] < 1500.0]
    seen = _seen_from(T_MAT_BASE_TRUE, region)
    with pytest.raises(RelocalizationError, match=message):
        relocalize(mapped, seen, _prior(20.0, 20.0, 0.5), 130.0)


def test_crossings_that_do_not_fit_the_map_are_refused() -> None:
    mapped = MAT[MAT[:, 0] < 1500.0]
    seen = _seen_from(T_MAT_BASE_TRUE, (1100.0, 2400.0), noise=4.0)
    with pytest.raises(RelocalizationError, match="residual"):
        relocalize(mapped, seen, _prior(10.0, 10.0, 0.2), 130.0)


def test_a_fit_a_spacing_beyond_where_the_move_can_land_is_set_aside() -> None:
    """A perfect grid seen from a base that landed 20 mm off along the bars (the move's stated uncertainty
    is 70 mm): fits a whole spacing over (110 or 150 mm from where it was asked to go) fit as well, but no
    move of this base lands there."""
    from calibration.relocalization import RelocalizationLimits

    prior = _prior(-20.0, 0.0, 0.0)
    seen = apply(invert(T_MAT_BASE_TRUE), PERFECT[(PERFECT[:, 0] >= 1100.0) & (PERFECT[:, 0] < 2400.0)])
    result = relocalize(PERFECT[PERFECT[:, 0] < 1500.0], seen, prior, 130.0,
                        RelocalizationLimits(prior_uncertainty_mm=70.0))
    assert np.linalg.norm(result.T_mat_base[:3, 3] - T_MAT_BASE_TRUE[:3, 3]) < 0.5


def test_a_few_crossings_the_map_holds_millimetres_off_do_not_spoil_the_fit() -> None:
    mapped = MAT[MAT[:, 0] < 1500.0].copy()
    seen = _seen_from(T_MAT_BASE_TRUE, (1100.0, 2400.0))
    overlap = np.flatnonzero(mapped[:, 0] >= 1100.0)
    mapped[overlap[::5], :2] += [4.0, -3.0]  # a fifth of the overlap mapped 5 mm off (a frame's edge, say)
    result = relocalize(mapped, seen, _prior(40.0, -35.0, 1.8), smallest_spacing(mapped))
    assert result.rms_mm < 1.0
    assert _error_at_crossings(result.T_mat_base, (1100.0, 1500.0)) < 0.6
    assert result.matches < len(overlap)  # the ones off were left out


def test_a_view_that_disagrees_with_the_map_everywhere_is_still_refused() -> None:
    mapped = MAT[MAT[:, 0] < 1500.0]
    seen = _seen_from(T_MAT_BASE_TRUE, (1100.0, 2400.0), noise=2.5)  # millimetres off at every crossing
    with pytest.raises(RelocalizationError, match="residual"):
        relocalize(mapped, seen, _prior(40.0, -35.0, 1.8), smallest_spacing(mapped))
