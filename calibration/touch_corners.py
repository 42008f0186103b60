"""Which board corners the probe touches: a spread grid for the frame alignment, and hold-outs for the
probe check that avoid the corners the alignment used. Board corners are (col, row) inner-corner indices
(``calibration.board``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calibration.board import BoardSpec


def default_touch_corners(board: BoardSpec, n_cols: int = 5, n_rows: int = 5) -> list[tuple[int, int]]:
    """A grid of corners spread over the whole board (outermost included), for the frame alignment."""
    cols = sorted({round(float(c)) for c in np.linspace(0, board.cols - 1, n_cols)})
    rows = sorted({round(float(r)) for r in np.linspace(0, board.rows - 1, n_rows)})
    return [(c, r) for r in rows for c in cols]


def holdout_corners(board: BoardSpec, used: Sequence[tuple[int, int]], n: int = 9) -> list[tuple[int, int]]:
    """``n`` corners spread over the board, avoiding ``used`` ones where possible."""
    taken = set(used)
    free = [(c, r) for r in range(board.rows) for c in range(board.cols) if (c, r) not in taken]
    pool = free if len(free) >= n else [(c, r) for r in range(board.rows) for c in range(board.cols)]
    pts = np.array(pool, dtype=float)
    chosen = [int(np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))]
    while len(chosen) < n:  # farthest-point sampling: spread over the board
        d = np.min(np.linalg.norm(pts[:, None, :] - pts[chosen][None, :, :], axis=2), axis=1)
        chosen.append(int(np.argmax(d)))
    return [pool[i] for i in chosen]


__all__ = ["default_touch_corners", "holdout_corners"]
