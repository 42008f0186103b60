"""Ground truth of one rendered view: where each visible top-mat crossing appears, and its tie point.

For every crossing of the top mat, the two bars' axes are projected through the real lens model and
their image-space intersection (u, v) is found by Newton iteration on the two projected curves (the
continuous limit of intersecting the projected polylines). The tie point (top of the upper bar above
the axes' plan intersection) is given in the camera frame and projected to (u_tie, v_tie).

A crossing is listed when (u, v) falls inside the image and the renderer really shows the upper bar at
the tie pixel at the tie point's depth (so nothing between the camera and the tie point hides it; the
wire of the crossing's own tie doesn't hide it either). Each listed crossing says whether it is
``"tied"`` (its wire was drawn).
Crossings inside the image that fail that test are counted in ``occluded_crossings``. A listed crossing
too close to clutter for the gun's nose (the mat's ``occluded`` flag) is still a crossing the picture
shows; it carries ``"tieable": false``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import apply, invert
from mocks.mat import Layer, Mat
from mocks.render_rays import max_field_radius, project_camera_points
from mocks.tof_artefacts import MATERIAL_TIE_WIRE, MATERIAL_TOP_BAR
from vision.capture import CameraIntrinsics

if TYPE_CHECKING:
    from mocks.render_shading import GBuffer

NEWTON_STEPS = 12
NEWTON_TOL_PX = 1e-6


def project_mat_points(points_mat: NDArray[np.float64], T_camera_mat: NDArray[np.float64],
                       intrinsics: CameraIntrinsics) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Distorted pixels (N, 2) of mat-frame points (N, 3, mm), and whether each is in front."""
    return project_camera_points(apply(T_camera_mat, points_mat), intrinsics)


def axes_crossing_pixels(mat: Mat, crossing_ids: list[int], T_camera_mat: NDArray[np.float64],
                         intrinsics: CameraIntrinsics) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(N, 2) image points where the projected axes of each crossing's bars cross, and convergence flags."""
    if not crossing_ids:
        return np.zeros((0, 2)), np.zeros(0, bool)
    cr = [mat.crossings[i] for i in crossing_ids]
    ua = np.array([mat.bars[c.upper_bar].start_mm for c in cr])
    ud = np.array([mat.bars[c.upper_bar].direction for c in cr])
    la = np.array([mat.bars[c.lower_bar].start_mm for c in cr])
    ld = np.array([mat.bars[c.lower_bar].direction for c in cr])
    tie = np.array([c.tie_point_mm for c in cr])
    s = np.einsum("ij,ij->i", tie - ua, ud)
    q = np.einsum("ij,ij->i", tie - la, ld)
    eps = 0.05
    n = len(cr)
    ok = np.zeros(n, bool)
    for _ in range(NEWTON_STEPS):
        pts = np.concatenate([ua + s[:, None] * ud, ua + (s + eps)[:, None] * ud,
                              la + q[:, None] * ld, la + (q + eps)[:, None] * ld])
        pix, valid = project_mat_points(pts, T_camera_mat, intrinsics)
        pa, pa2, pb, pb2 = pix[:n], pix[n:2 * n], pix[2 * n:3 * n], pix[3 * n:]
        f = pa - pb
        ja = (pa2 - pa) / eps
        jb = -(pb2 - pb) / eps
        det = ja[:, 0] * jb[:, 1] - jb[:, 0] * ja[:, 1]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        ds = (jb[:, 1] * f[:, 0] - jb[:, 0] * f[:, 1]) / det
        dq = (-ja[:, 1] * f[:, 0] + ja[:, 0] * f[:, 1]) / det
        s, q = s - ds, q - dq
        ok = np.all(valid.reshape(4, n), axis=0) & (np.hypot(f[:, 0], f[:, 1]) < NEWTON_TOL_PX)
        if np.all(ok):
            break
    final, _ = project_mat_points(ua + s[:, None] * ud, T_camera_mat, intrinsics)
    return final, ok


def view_truth(mat: Mat, T_base_camera: NDArray[np.float64], T_mat_camera: NDArray[np.float64],
               intrinsics: CameraIntrinsics, gbuf: GBuffer, hard: bool,
               tied: frozenset[int] = frozenset()) -> dict[str, Any]:
    """The ``truth.json`` content of one view (field names as the shared example capture's).

    ``tied``: indices of the crossings drawn with a tie's wire. ``camera_height_mm`` is the camera
    centre's height above the plane of the tie points, along the mat's normal."""
    T_camera_mat = invert(T_mat_camera)
    w, h = intrinsics.width, intrinsics.height
    ties = np.array([c.tie_point_mm for c in mat.crossings]).reshape(-1, 3)
    tie_cam = apply(T_camera_mat, ties)
    # Points far outside the field would fold back into the image through the distortion polynomial.
    tie_pix, tie_front = project_camera_points(tie_cam, intrinsics, max_field_radius(intrinsics))
    near = tie_front & (tie_pix[:, 0] > -50) & (tie_pix[:, 0] < w + 50) & (tie_pix[:, 1] > -50) & \
        (tie_pix[:, 1] < h + 50)
    candidates = [int(i) for i in np.flatnonzero(near)]
    uv, converged = axes_crossing_pixels(mat, candidates, T_camera_mat, intrinsics)
    depth = gbuf.depth_mm
    material = gbuf.material
    objects = gbuf.object_index
    shown: list[tuple[int, int]] = []  # (candidate k, crossing index)
    occluded: list[int] = []
    for k, i in enumerate(candidates):
        c = mat.crossings[i]
        u, v = float(uv[k, 0]), float(uv[k, 1])
        if not (converged[k] and 0.0 <= u <= w - 1 and 0.0 <= v <= h - 1):
            continue
        ut, vt = float(tie_pix[i, 0]), float(tie_pix[i, 1])
        if not _tie_visible(c.upper_bar, c.index, tie_cam[i, 2], ut, vt, depth, material, objects,
                            mat.bars[c.upper_bar].diameter_mm):
            occluded.append(c.index)
            continue
        shown.append((k, i))
    widths = _apparent_widths(mat, [mat.crossings[i].upper_bar for _, i in shown],
                              tie_cam[[i for _, i in shown]].reshape(-1, 3), T_camera_mat, intrinsics)
    crossings: list[dict[str, Any]] = []
    for (k, i), width in zip(shown, widths, strict=True):
        c = mat.crossings[i]
        crossings.append({
            "u": float(uv[k, 0]), "v": float(uv[k, 1]),
            "xyz_camera_mm": [round(float(x), 3) for x in tie_cam[i]],
            "u_tie": float(tie_pix[i, 0]), "v_tie": float(tie_pix[i, 1]),
            "bar_width_px": float(width),
            "crossing_index": c.index,
            "upper_bar": c.upper_bar,
            "lower_bar": c.lower_bar,
            "yaw_mat_rad": c.yaw_rad,
            "upper_diameter_mm": mat.bars[c.upper_bar].diameter_mm,
            "lower_diameter_mm": mat.bars[c.lower_bar].diameter_mm,
            "tieable": not c.occluded,
            "tied": c.index in tied,
        })
    top = (material == MATERIAL_TOP_BAR) & (depth > 0)
    top_diams = sorted({float(b.diameter_mm) for b in mat.bars if b.layer in (Layer.TOP_LOWER, Layer.TOP_UPPER)})
    return {
        "crossings": crossings,
        "T_mat_camera": np.asarray(T_mat_camera).tolist(),
        "T_base_camera": np.asarray(T_base_camera).tolist(),
        "T_base_mat": np.asarray(mat.T_base_mat).tolist(),
        "top_depth_mm_median": float(np.median(depth[top])) if np.any(top) else None,
        "rebar_diameters_mm": [int(d) if d.is_integer() else d for d in top_diams],
        "bottom_diameter_mm": mat.spec.bottom_diameter_mm,
        "hard": bool(hard),
        "occluded_crossings": len(occluded),
        "occluded_crossing_indices": occluded,
        "mat_seed": mat.spec.seed,
        "camera_height_mm": float(T_mat_camera[2, 3] - mat.tie_height_mm),
        "tied_crossing_indices": sorted(tied),
        "skew_deg": mat.spec.skew_deg,
    }


def _tie_visible(bar_index: int, crossing_index: int, z_mm: float, u: float, v: float,
                 depth: NDArray[np.float64], material: NDArray[np.uint8], objects: NDArray[np.int32],
                 diameter_mm: float) -> bool:
    """Whether the rendered image shows the upper bar at the tie pixel, at the tie point's depth, or
    the wire of this crossing's own tie (which lies on it)."""
    col, row = round(u), round(v)
    if not (0 <= row < depth.shape[0] and 0 <= col < depth.shape[1]):
        return False
    if material[row, col] == MATERIAL_TIE_WIRE and objects[row, col] == crossing_index:
        return True
    return bool(material[row, col] == MATERIAL_TOP_BAR and objects[row, col] == bar_index
                and abs(depth[row, col] - z_mm) <= max(2.0, 0.5 * diameter_mm))


def _apparent_widths(mat: Mat, bar_indices: list[int], tie_camera: NDArray[np.float64],
                     T_camera_mat: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Apparent width (px) of each upper bar at its crossing: its silhouette edges projected, for all
    crossings of a view at once (tie points ``tie_camera`` (N, 3), camera frame)."""
    if not bar_indices:
        return np.zeros(0)
    R = T_camera_mat[:3, :3]
    r = np.array([mat.bars[i].diameter_mm / 2 for i in bar_indices])
    axis_point = tie_camera - r[:, None] * (R @ np.array([0.0, 0.0, 1.0]))[None, :]
    a = np.array([mat.bars[i].direction for i in bar_indices]) @ R.T
    e = np.cross(a, axis_point)
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    pix, _ = project_camera_points(np.concatenate([axis_point + r[:, None] * e, axis_point - r[:, None] * e]),
                                   intrinsics)
    n = len(bar_indices)
    return np.asarray(np.linalg.norm(pix[:n] - pix[n:], axis=1))
