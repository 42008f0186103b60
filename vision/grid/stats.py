"""Order statistics from a partition rather than a sort: the default detector takes medians and
quantiles of a few thousand values many times a frame, where np.median's sort is several times slower;
and medians of many groups at once, from one sort."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


def order_statistic(values: NDArray[Any], q: float) -> float:
    """The order statistic at fraction ``q`` of a non-empty array (a quantile, up to one step)."""
    k = min(int(q * values.size), values.size - 1)
    return float(np.partition(values, k)[k])


def spread(values: NDArray[Any], lo: float = 0.05, hi: float = 0.95) -> float:
    """The ``lo`` to ``hi`` quantile range of a non-empty array, from one partition."""
    k_lo, k_hi = int(lo * (values.size - 1)), int(hi * (values.size - 1))
    part = np.partition(values, (k_lo, k_hi))
    return float(part[k_hi] - part[k_lo])


def grouped_median(groups: NDArray[np.int64], values: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Median of ``values`` per group 0..n-1 (NaN for empty groups).

    One float sort of group + value scaled into [0, 0.5): several times cheaper than a two-key
    lexsort."""
    g = np.sort(groups)
    if values.size == 0:
        return np.full(n, np.nan)
    lo_v, span = float(values.min()), float(np.ptp(values)) + 1e-9
    v = (np.sort(groups + 0.5 * (values - lo_v) / span) - g) * (2.0 * span) + lo_v
    starts = np.searchsorted(g, np.arange(n))
    ends = np.searchsorted(g, np.arange(n), side="right")
    out = np.full(n, np.nan)
    has = ends > starts
    lo = (starts + ends - 1) // 2
    hi = (starts + ends) // 2
    out[has] = 0.5 * (v[lo[has]] + v[hi[has]])
    return out
