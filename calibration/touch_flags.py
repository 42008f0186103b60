"""Which touches of a series look wrong: a residual beyond k robust sigmas of the fit, with a floor.

A hand-guided touch can slip (the tip on the wrong corner, the probe not seated, a bump on Enter); one
such touch drags a least-squares fit by a fraction of its error and hides in the RMS. Each touch is
judged by its leave-one-out residual (the distance to the prediction of a fit made without it, so the
bad touch cannot pull the fit towards itself), against ``k`` times the series' robust RMS (from the
median, so the bad touch cannot inflate it either), but never below ``floor_mm`` (with a few very good
touches, a fraction of a millimetre is not a reason to redo one).

Units: mm (3D distances).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

# Median of a chi-square variable with 3 degrees of freedom: the squared 3D norm of isotropic unit noise.
_CHI2_3_MEDIAN = 2.365974


@dataclass(frozen=True)
class TouchFlags:
    """``limit_mm``: the residual a touch may have; ``flagged``: indices (0-based) of touches beyond it,
    worst first; ``robust_rms_mm``: the series' 3D RMS estimated from the median residual."""

    limit_mm: float
    flagged: tuple[int, ...]
    robust_rms_mm: float

    @property
    def any(self) -> bool:
        return bool(self.flagged)

    def describe(self, residuals_mm: ArrayLike, what: str = "touch") -> str:
        """One sentence naming the flagged touches (1-based, as the operator counts them)."""
        r = np.asarray(residuals_mm, dtype=float)
        if not self.flagged:
            return f"no {what} beyond the limit of {self.limit_mm:.2f} mm"
        listed = ", ".join(f"{what} {i + 1} ({r[i]:.2f} mm)" for i in self.flagged)
        return f"{listed} beyond the limit of {self.limit_mm:.2f} mm"


def flag_touches(residuals_mm: ArrayLike, *, k: float = 3.0, floor_mm: float = 1.0) -> TouchFlags:
    """Flag the touches whose (leave-one-out) residual exceeds max(k · robust RMS, floor_mm).

    The robust RMS is √3 · σ with σ² = median(r²) / 2.366 (the median of a 3-dof chi-square), i.e. the
    3D RMS that isotropic Gaussian touch noise with the series' median residual would have.
    """
    r = np.asarray(residuals_mm, dtype=float).reshape(-1)
    if r.size == 0:
        return TouchFlags(floor_mm, (), 0.0)
    finite = np.isfinite(r)
    sigma = float(np.sqrt(np.median(r[finite] ** 2) / _CHI2_3_MEDIAN)) if finite.any() else 0.0
    rms = float(np.sqrt(3.0) * sigma)
    limit = max(k * rms, floor_mm)
    bad = np.flatnonzero(~finite | (r > limit))
    order = sorted(bad.tolist(), key=lambda i: -r[i] if np.isfinite(r[i]) else -np.inf)
    return TouchFlags(float(limit), tuple(int(i) for i in order), rms)


__all__ = ["TouchFlags", "flag_touches"]
