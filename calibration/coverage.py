"""Which parts of the image the calibration views have covered with corners.

Distortion is only constrained where corners were seen; the image corners matter most. The wizard
shows this grid as views come in and asks for more until ``fraction`` and the four image corners are
covered.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Coverage:
    """Corner counts on a ``grid`` of (cols, rows) cells over the image.

    ``counts[r][c]`` is the number of corners seen in cell (c, r); ``fraction`` the share of cells with
    at least one; ``image_corners_covered`` whether each of the four corner cells (top-left, top-right,
    bottom-left, bottom-right) has one.
    """

    grid: tuple[int, int]
    counts: tuple[tuple[int, ...], ...]
    fraction: float
    image_corners_covered: tuple[bool, bool, bool, bool]

    @property
    def complete(self) -> bool:
        return all(self.image_corners_covered)

    def as_text(self) -> str:
        """One line per grid row, '#' for a covered cell and '.' for an empty one."""
        return "\n".join("".join("#" if n else "." for n in row) for row in self.counts)


def image_coverage(
    image_points: Sequence[NDArray[np.float64]], image_size: tuple[int, int], grid: tuple[int, int] = (8, 6)
) -> Coverage:
    """Count corners per cell; ``image_points`` holds one (N, 2) pixel array per view, size is (W, H)."""
    width, height = image_size
    gc, gr = grid
    if gc < 2 or gr < 2:
        raise ValueError(f"coverage grid needs at least 2x2 cells, got {gc}x{gr}")
    counts = np.zeros((gr, gc), dtype=int)
    for pts in image_points:
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        inside = (p[:, 0] >= 0) & (p[:, 0] < width) & (p[:, 1] >= 0) & (p[:, 1] < height)
        p = p[inside]
        c = np.minimum((p[:, 0] * gc / width).astype(int), gc - 1)
        r = np.minimum((p[:, 1] * gr / height).astype(int), gr - 1)
        np.add.at(counts, (r, c), 1)
    corners = (counts[0, 0] > 0, counts[0, -1] > 0, counts[-1, 0] > 0, counts[-1, -1] > 0)
    return Coverage(
        grid=(gc, gr),
        counts=tuple(tuple(int(n) for n in row) for row in counts),
        fraction=float((counts > 0).mean()),
        image_corners_covered=tuple(bool(x) for x in corners),  # type: ignore[arg-type]
    )
