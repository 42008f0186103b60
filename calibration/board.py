"""Calibration boards: their geometry in the board frame, and a view of one as seen by a camera.

Board frame (all boards): origin at the first inner corner OpenCV reports, x along a row of inner
corners (``cols`` of them), y along a column (``rows`` of them), z = the board normal such that the
frame is right-handed; the printed face is the z = 0 plane. Units are millimetres.

The chessboard colouring is fixed so that a detected corner order can be made unambiguous: the square
diagonally outside inner corner (0, 0), spanning x in [-s, 0] and y in [-s, 0], is BLACK. With one of
``cols``/``rows`` odd and the other even, a 180° turn of the board swaps that square's colour, so a
detection can be put into this canonical order (see ``calibration.intrinsics.canonical_corner_order``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


class BoardError(ValueError):
    """A board description is unusable (too few corners, non-positive size, ambiguous orientation)."""


@dataclass(frozen=True)
class BoardSpec:
    """A chessboard: ``cols`` x ``rows`` INNER corners, ``square_mm`` squares, ``margin_mm`` white border.

    ``margin_mm`` is the white quiet zone printed around the outer squares (detectors need it).
    """

    cols: int = 9
    rows: int = 6
    square_mm: float = 40.0
    margin_mm: float = 25.0

    def __post_init__(self) -> None:
        if self.cols < 3 or self.rows < 3:
            raise BoardError(f"a chessboard needs at least 3x3 inner corners, got {self.cols}x{self.rows}")
        if not (self.square_mm > 0 and np.isfinite(self.square_mm)):
            raise BoardError(f"square size must be positive, got {self.square_mm} mm")
        if self.margin_mm < 0:
            raise BoardError(f"margin must be >= 0, got {self.margin_mm} mm")

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) as OpenCV's chessboard functions take it."""
        return (self.cols, self.rows)

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    @property
    def orientation_unambiguous(self) -> bool:
        """True if a 180° turn changes the colouring (one dimension odd, the other even)."""
        return (self.cols + self.rows) % 2 == 1

    def corner_points(self) -> NDArray[np.float64]:
        """(cols*rows, 3) inner-corner coordinates in the board frame (mm), in OpenCV's row-major order."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        pts = np.zeros((self.n_corners, 3))
        pts[:, 0] = i.ravel() * self.square_mm
        pts[:, 1] = j.ravel() * self.square_mm
        return pts

    def corner_index(self, col: int, row: int) -> int:
        """Index into ``corner_points()`` of inner corner (col, row)."""
        if not (0 <= col < self.cols and 0 <= row < self.rows):
            raise BoardError(f"corner ({col}, {row}) is outside a {self.cols}x{self.rows} board")
        return row * self.cols + col

    def extent_mm(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the printed sheet including the margin, board frame (mm)."""
        s, m = self.square_mm, self.margin_mm
        return (-s - m, self.cols * s + m, -s - m, self.rows * s + m)

    def is_black(self, x_mm: NDArray[np.float64], y_mm: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether board-frame points fall on a black square (False on white squares and the margin)."""
        s = self.square_mm
        ix = np.floor(np.asarray(x_mm) / s)
        iy = np.floor(np.asarray(y_mm) / s)
        on_squares = (ix >= -1) & (ix <= self.cols - 1) & (iy >= -1) & (iy <= self.rows - 1)
        # Square (-1, -1) is black: black where ix + iy is even.
        return on_squares & (((ix + iy) % 2) == 0)


@dataclass(frozen=True)
class BoardObservation:
    """One view of a board: matched board-frame points and their measured pixels.

    ``object_points`` is (N, 3) board frame, mm; ``image_points`` is (N, 2) pixels in the distorted
    image. ``canonical`` says the correspondence is the board's true one (orientation resolved), which
    extrinsic uses (hand-eye, board pose) need; intrinsic calibration does not.
    """

    object_points: NDArray[np.float64]
    image_points: NDArray[np.float64]
    canonical: bool = True

    def __post_init__(self) -> None:
        obj = np.asarray(self.object_points, dtype=float)
        img = np.asarray(self.image_points, dtype=float)
        if obj.ndim != 2 or obj.shape[1] != 3 or img.ndim != 2 or img.shape[1] != 2:
            raise BoardError(f"expected (N,3) object and (N,2) image points, got {obj.shape} and {img.shape}")
        if obj.shape[0] != img.shape[0]:
            raise BoardError(f"{obj.shape[0]} object points but {img.shape[0]} image points")
        if obj.shape[0] < 4:
            raise BoardError(f"a board view needs at least 4 points, got {obj.shape[0]}")
        object.__setattr__(self, "object_points", obj)
        object.__setattr__(self, "image_points", img)

    @property
    def n_points(self) -> int:
        return int(self.object_points.shape[0])
