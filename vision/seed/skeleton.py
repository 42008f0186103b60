"""Stage 3 of the seed: binarise, skeletonise (scikit-image) and prune short spurs."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from skimage.morphology import skeletonize

_NEIGHBOURS = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], np.float32)


def binarize(depth_filtered: NDArray[np.uint16], close_px: int = 3) -> NDArray[np.bool_]:
    """Valid pixels of D', with holes smaller than ``close_px`` closed."""
    mask = (depth_filtered > 0).astype(np.uint8)
    if close_px > 1:
        mask = np.asarray(cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((close_px, close_px), np.uint8)),
                          dtype=np.uint8)
    return mask.astype(bool)


def _neighbour_count(skel: NDArray[np.bool_]) -> NDArray[np.float32]:
    return np.asarray(cv2.filter2D(skel.astype(np.float32), -1, _NEIGHBOURS, borderType=cv2.BORDER_CONSTANT),
                      dtype=np.float32)


def prune_spurs(skel: NDArray[np.bool_], length_px: int) -> NDArray[np.bool_]:
    """Remove branches shorter than ``length_px`` that end in a free end.

    Classic pruning: strip end points ``length_px`` times, then grow the surviving ends back along
    the original skeleton by as many steps, so long branches regain their tips and spurs don't.
    """
    if length_px <= 0:
        return skel.copy()
    cur = skel.copy()
    for _ in range(length_px):
        ends = cur & (_neighbour_count(cur) <= 1)
        if not ends.any():
            break
        cur &= ~ends
    # End points of the pruned skeleton, grown back inside the original one.
    grown = cur.copy()
    front = cur & (_neighbour_count(cur) <= 1)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(length_px):
        if not front.any():
            break
        nxt = cv2.dilate(front.astype(np.uint8), kernel).astype(bool) & skel & ~grown
        grown |= nxt
        front = nxt
    return grown


def skeleton(mask: NDArray[np.bool_], spur_px: int) -> NDArray[np.bool_]:
    """One-pixel skeleton of ``mask`` with spurs shorter than ``spur_px`` pruned."""
    return prune_spurs(skeletonize(mask), spur_px)
