"""Finding a calibration board in an image: chessboard (classic or SB detector) or ChArUco.

Every detection returns a ``BoardObservation`` whose correspondence is the board's true one when it can
be (``canonical=True``): the chessboard's corner order is put into the board frame's order by its
handedness (the camera sees the printed face, board z toward the camera) and by the colour of the outer
square at corner (0, 0) (see ``calibration.board``). Classic detections are always refined with
``cornerSubPix``; unrefined corners would cost several tenths of a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardObservation, BoardSpec


class BoardNotFound(ValueError):
    """The board was not found (completely) in the image."""


def to_gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A BGR (H, W, 3) or grey (H, W) uint8 image as grey."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
    if img.ndim == 2:
        return img
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")


def _patch_mean(gray: NDArray[np.uint8], point: NDArray[np.float64], size: int = 5) -> float:
    h, w = gray.shape
    x, y = float(np.clip(point[0], 0, w - 1)), float(np.clip(point[1], 0, h - 1))
    patch = cv2.getRectSubPix(gray, (size, size), (x, y))
    return float(patch.mean())


def canonical_corner_order(
    gray: NDArray[np.uint8], corners: NDArray[np.float64], board: BoardSpec
) -> tuple[NDArray[np.float64], bool]:
    """Reorder detected (cols*rows, 2) corners into the board frame's order.

    Returns (corners, canonical). ``canonical`` is False when the board's colouring cannot tell a 180°
    turn apart (cols + rows even); the handedness is still fixed.
    """
    grid = np.asarray(corners, dtype=float).reshape(board.rows, board.cols, 2)
    a = grid[0, 1] - grid[0, 0]
    b = grid[1, 0] - grid[0, 0]
    if a[0] * b[1] - a[1] * b[0] > 0:  # board z would point away from the camera: mirrored order
        grid = grid[::-1]
    if not board.orientation_unambiguous:
        return grid.reshape(-1, 2), False

    def outer_square_centre(g: NDArray[np.float64]) -> NDArray[np.float64]:
        return g[0, 0] - 0.5 * (g[0, 1] - g[0, 0]) - 0.5 * (g[1, 0] - g[0, 0])

    first = _patch_mean(gray, outer_square_centre(grid))  # should be black
    last = _patch_mean(gray, outer_square_centre(grid[::-1, ::-1]))  # white on an unambiguous board
    if first > last:
        grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2), True


@dataclass(frozen=True)
class ChessboardDetector:
    """Chessboard finder. ``use_sb`` selects ``findChessboardCornersSB`` (already sub-pixel accurate);
    otherwise the classic detector is refined with ``cornerSubPix`` over ``subpix_window`` (half-size, px).
    The classic search runs on the image reduced to at most ``search_width_px`` wide; refinement always
    runs on the full image.
    """

    board: BoardSpec
    use_sb: bool = False
    subpix_window: int = 5
    search_width_px: int = 800

    def detect(self, image: NDArray[np.uint8]) -> BoardObservation:
        """Find every inner corner of the board.

        Raises:
            BoardNotFound: the board is not (completely) visible or not recognised.
        """
        gray = to_gray(image)
        if self.use_sb:
            ok, corners = cv2.findChessboardCornersSB(
                gray, self.board.pattern_size, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
            )
        else:
            # Search a reduced image (a failed search on a full 1280x720 frame can take seconds), then
            # refine on the full one. Pixel centres map as full = (small + 0.5) / scale - 0.5.
            scale = min(1.0, self.search_width_px / gray.shape[1])
            small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            ok, corners = cv2.findChessboardCorners(
                small, self.board.pattern_size,
                flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK,
            )
            if ok and corners is not None and scale != 1.0:
                corners = (corners + 0.5) / scale - 0.5
        if not ok or corners is None or len(corners) != self.board.n_corners:
            raise BoardNotFound(
                f"no complete {self.board.cols}x{self.board.rows} chessboard in the image "
                f"({'SB' if self.use_sb else 'classic'} detector)"
            )
        corners = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)
        if not self.use_sb:
            criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-4)
            win = self.subpix_window
            corners = cv2.cornerSubPix(gray, corners, (win, win), (-1, -1), criteria)
        ordered, canonical = canonical_corner_order(gray, corners.reshape(-1, 2).astype(float), self.board)
        return BoardObservation(self.board.corner_points(), ordered, canonical=canonical)


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares of ``square_mm``, markers of ``marker_mm``.

    ``dictionary`` is an OpenCV predefined ArUco dictionary id (``cv2.aruco.DICT_*``).
    """

    squares_x: int = 10
    squares_y: int = 7
    square_mm: float = 40.0
    marker_mm: float = 30.0
    dictionary: int = cv2.aruco.DICT_5X5_100

    def make_board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(self.dictionary)
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm, self.marker_mm, dictionary)


@dataclass(frozen=True)
class CharucoBoardDetector:
    """ChArUco finder (``CharucoDetector.detectBoard`` → ``matchImagePoints``); partial views are fine.

    Its correspondences come from the marker ids, so they are always canonical (board frame as OpenCV's
    ChArUco board defines it: origin at the board's corner, mm).
    """

    spec: CharucoSpec
    min_corners: int = 6

    def detect(self, image: NDArray[np.uint8]) -> BoardObservation:
        """Raises: BoardNotFound: fewer than ``min_corners`` ChArUco corners were found."""
        gray = to_gray(image)
        board = self.spec.make_board()
        detector = cv2.aruco.CharucoDetector(board)
        charuco_corners, charuco_ids, _, _ = detector.detectBoard(gray)
        n = 0 if charuco_ids is None else len(charuco_ids)
        if n < self.min_corners:
            raise BoardNotFound(f"only {n} ChArUco corners found, need at least {self.min_corners}")
        obj, img = board.matchImagePoints(charuco_corners, charuco_ids)  # type: ignore[call-overload]
        return BoardObservation(np.asarray(obj, float).reshape(-1, 3), np.asarray(img, float).reshape(-1, 2))
