"""Sun shadows of the bars and clutter, as plan-view shadow masks.

Every caster's shadow is its projection along the sun direction onto a horizontal plane: a horizontal
bar of radius r casts a strip of constant width (its axis swept along the sun, widened by
r / |e . n|, with n the unit normal of the plane through the axis and the sun, e the in-plane direction
across the bar); a box casts the convex hull of its swept corners. A receiver point P is in shadow
exactly when its own projection along the sun onto that plane lies in a caster's shadow, so each
receiver class (formwork, bottom bars, top lower bars) gets one mask of the casters above it, drawn
with ``cv2.fillConvexPoly`` at ``MASK_MM_PER_PX``, blurred for the penumbra, and sampled per pixel. This costs
a few milliseconds instead of a ray test per pixel per caster.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from mocks.mat import Layer, Mat
from mocks.render_arrays import dot_vector
from mocks.tof_artefacts import MATERIAL_BOTTOM_BAR, MATERIAL_FORMWORK, MATERIAL_TOP_BAR

MASK_MM_PER_PX = 1.5
"""Plan resolution of the shadow masks; grown automatically if the visible footprint is very large."""
MAX_MASK_PX = 2800
PENUMBRA_PX = 0.8


def shadow_factor(material: NDArray[np.uint8], object_index: NDArray[np.int32], depth: NDArray[np.float64],
                  directions: NDArray[np.floating], origin: NDArray[np.float64], mat: Mat,
                  sun: NDArray[np.float64]) -> NDArray[np.float32]:
    """Direct-sun visibility per flat pixel: 1 = sunlit, 0 = in full shadow.

    Hit points are ``origin + depth * directions`` (flat, mat frame; depth inf where nothing was hit);
    ``sun`` is the unit direction towards the sun in the mat frame.
    """
    hit = np.isfinite(depth)
    factor = np.ones(len(material), np.float32)
    if sun[2] <= 0.05:
        return factor
    top_lower = {i for i, b in enumerate(mat.bars) if b.layer == Layer.TOP_LOWER}
    upper = [i for i, b in enumerate(mat.bars) if b.layer == Layer.TOP_UPPER]
    top = [i for i, b in enumerate(mat.bars) if b.layer in (Layer.TOP_LOWER, Layer.TOP_UPPER)]
    everything = list(range(len(mat.bars)))
    boxes = list(range(len(mat.clutter)))
    is_top_lower = np.isin(object_index, list(top_lower)) if top_lower else np.zeros(len(material), bool)
    classes = [
        (hit & (material == MATERIAL_FORMWORK), everything, boxes),
        (hit & (material == MATERIAL_BOTTOM_BAR), top, boxes),
        (hit & (material == MATERIAL_TOP_BAR) & is_top_lower, upper, boxes),
    ]
    shift = sun[:2] / sun[2]
    strips = [_bar_strip(mat, i, sun, shift, 0.0) for i in everything]  # shared by the receiver classes
    hulls = [_box_hull(mat, j, shift, 0.0) for j in boxes]
    for receivers, bar_ids, box_ids in classes:
        idx = np.flatnonzero(receivers)
        if len(idx) and (bar_ids or box_ids):
            px, py = _swept(idx, depth, directions, origin, shift)
            casters = [strips[i] for i in bar_ids] + [hulls[j] for j in box_ids]
            factor[idx] = _sample_mask(px, py, [p for p in casters if p is not None])
    return factor


def _swept(idx: NDArray[np.intp], depth: NDArray[np.float64], directions: NDArray[np.floating],
           origin: NDArray[np.float64], shift: NDArray[np.float64]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Plan coordinates (x, y) of hit points ``idx`` swept along the sun onto z = 0 (float32, mm).

    A hit is o + t d, so its sweep is (o_xy - o_z shift) + t (d_xy - d_z shift): no per-pixel 3D point.
    float32 is ample: the masks have 1.5 mm pixels.
    """
    d = np.ascontiguousarray(np.take(directions, idx, axis=0), dtype=np.float32)
    t = depth[idx].astype(np.float32)
    plan = []
    for k in (0, 1):
        step = dot_vector(d, np.eye(3)[k] - np.array([0.0, 0.0, shift[k]]))  # d_k - d_z shift_k
        step *= t
        step += np.float32(origin[k] - origin[2] * shift[k])
        plan.append(step)
    return plan[0], plan[1]


def _sample_mask(px: NDArray[np.float32], py: NDArray[np.float32],
                 polys: list[NDArray[np.float64]]) -> NDArray[np.float32]:
    """Sunlit fraction at receivers swept to (px, py) on z = 0, under the caster shadows ``polys``."""
    x0, x1 = float(px.min()) - 5.0, float(px.max()) + 5.0
    y0, y1 = float(py.min()) - 5.0, float(py.max()) + 5.0
    scale = max(MASK_MM_PER_PX, (x1 - x0) / MAX_MASK_PX, (y1 - y0) / MAX_MASK_PX)
    w, h = int(np.ceil((x1 - x0) / scale)) + 2, int(np.ceil((y1 - y0) / scale)) + 2
    mask = np.zeros((h, w), np.uint8)
    for poly in polys:  # one call each: fillPoly on many polygons fills their overlaps even-odd
        cv2.fillConvexPoly(mask, np.round(((poly - [x0, y0]) / scale) * 16).astype(np.int32), (255,), cv2.LINE_AA, 4)
    soft = cv2.GaussianBlur(mask, (0, 0), sigmaX=PENUMBRA_PX) if PENUMBRA_PX > 0 else mask
    n = len(px)
    cols = 1024
    rows = max(1, -(-n // cols))
    mu = np.zeros(rows * cols, np.float32)
    mv = np.zeros(rows * cols, np.float32)
    mu[:n] = (px - x0) / scale
    mv[:n] = (py - y0) / scale
    shade = cv2.remap(soft, mu.reshape(rows, cols), mv.reshape(rows, cols), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return (1.0 - shade.ravel()[:n].astype(np.float32) / np.float32(255.0)).astype(np.float32)


def _bar_strip(mat: Mat, i: int, sun: NDArray[np.float64], shift: NDArray[np.float64],
               z0: float) -> NDArray[np.float64] | None:
    bar = mat.bars[i]
    a = bar.direction
    nvec = np.cross(sun, a)
    norm = float(np.linalg.norm(nvec))
    if norm < 1e-9:
        return None
    nhat = nvec / norm
    e = np.array([-a[1], a[0]])
    e /= max(float(np.linalg.norm(e)), 1e-9)
    across = abs(float(e @ nhat[:2]))
    half = bar.diameter_mm / 2 / max(across, 0.2)
    s = bar.start_mm[:2] - (bar.start_mm[2] - z0) * shift
    t = bar.end_mm[:2] - (bar.end_mm[2] - z0) * shift
    return np.array([s + half * e, t + half * e, t - half * e, s - half * e])


def _box_hull(mat: Mat, j: int, shift: NDArray[np.float64], z0: float) -> NDArray[np.float64]:
    box = mat.clutter[j]
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    sx, sy, sz = box.size_mm
    pts = []
    for fx in (-0.5, 0.5):
        for fy in (-0.5, 0.5):
            for fz in (0.0, 1.0):
                x = box.centre_mm[0] + c * fx * sx - s * fy * sy
                y = box.centre_mm[1] + s * fx * sx + c * fy * sy
                z = box.centre_mm[2] + fz * sz
                pts.append([x - (z - z0) * shift[0], y - (z - z0) * shift[1]])
    hull = cv2.convexHull(np.array(pts, np.float32)).reshape(-1, 2)
    return hull.astype(np.float64)
