"""Row gathers, scatters and per-row dot products on (N, 3) buffers, done the fast way.

numpy's fancy indexing of (N, 3) rows (``a[idx]``, ``a[idx] = b``) and ``einsum`` row dots walk 12-byte
rows element by element and cost several times a plain pass over the data; on a 1280x720 G-buffer
that is milliseconds per call. ``np.take(..., axis=0)`` gathers rows in one copy, a scatter through a
``void`` view of the row moves each row as one item, and OpenCV's ``transform`` contracts rows in C.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

_ROW = np.dtype((np.void, 12))


def take_rows(a: NDArray[np.float32], idx: NDArray[np.intp]) -> NDArray[np.float32]:
    """``a[idx]`` for an (N, 3) array."""
    return np.take(a, idx, axis=0)


def put_rows(a: NDArray[Any], idx: NDArray[np.intp], values: NDArray[np.floating] | tuple[float, ...]) -> None:
    """``a[idx] = values`` for a C-contiguous (N, 3) array; ``values`` (len(idx), 3) or one row."""
    row = np.dtype((np.void, 3 * a.dtype.itemsize))
    rows = np.ascontiguousarray(np.broadcast_to(np.asarray(values, dtype=a.dtype), (len(idx), 3)))
    a.view(row).reshape(-1)[idx] = rows.view(row).reshape(-1)


def fill_rows(a: NDArray[np.float32], row: tuple[float, float, float]) -> None:
    """``a[:] = row`` for a C-contiguous (N, 3) float32 array."""
    a.view(_ROW).reshape(-1)[:] = np.asarray([row], dtype=np.float32).view(_ROW).reshape(-1)[0]


def dot_rows(a: NDArray[np.float32], b: NDArray[np.float32]) -> NDArray[np.float32]:
    """Per-row dot products (N,) of two (N, 3) float32 arrays."""
    if len(a) == 0:
        return np.zeros(0, np.float32)
    prod = cv2.multiply(np.ascontiguousarray(a).reshape(-1, 1, 3), np.ascontiguousarray(b).reshape(-1, 1, 3))
    return np.asarray(cv2.transform(prod, np.ones((1, 3))), dtype=np.float32).reshape(-1)


def dot_vector(a: NDArray[np.float32], v: NDArray[np.floating]) -> NDArray[np.float32]:
    """``a @ v`` (N,) for an (N, 3) float32 array and one 3-vector."""
    if len(a) == 0:
        return np.zeros(0, np.float32)
    m = np.asarray(v, dtype=np.float64).reshape(1, 3)
    return np.asarray(cv2.transform(np.ascontiguousarray(a).reshape(-1, 1, 3), m), dtype=np.float32).reshape(-1)
