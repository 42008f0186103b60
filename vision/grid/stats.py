"""Order statistics from a partition rather than a sort: the default detector takes medians and
quantiles of a few thousand values many times a frame, where np.median's sort is several times slower."""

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
