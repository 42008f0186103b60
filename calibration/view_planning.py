"""Where to put the camera for calibration views, from a rough idea of where the board is.

Intrinsic calibration wants the board in every part of the image, tilted (to separate focal length
from distance); hand-eye wants rotation spread about several axes (TSAI degenerates below ~10°). These
planners only need a guess of ``T_base_board`` and of ``T_flange_camera`` (a few mm / degrees off is
fine): each view is checked to keep every corner inside the image under the guessed intrinsics.

Frames: base, board (``calibration.board``), OpenCV camera, flange; mm and degrees in arguments.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec
from calibration.transforms import Matrix4, invert, make_transform
from vision.capture import CameraIntrinsics


@dataclass(frozen=True)
class ViewSpec:
    """One planned view: distance to the aim point (mm), tilt from the board normal and its direction
    (deg, about board z), roll about the optical axis (deg), and the pixel where the aim point should land.
    ``aim_board_mm`` is the aim point in board coordinates (x, y); None = the board centre."""

    distance_mm: float
    tilt_deg: float = 0.0
    tilt_dir_deg: float = 0.0
    roll_deg: float = 0.0
    aim_px: tuple[float, float] | None = None
    aim_board_mm: tuple[float, float] | None = None


def _rotation_between(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """The smallest rotation taking unit vector a to unit vector b."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        return np.eye(3)
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def camera_pose_for_view(
    board: BoardSpec, T_base_board: Matrix4, view: ViewSpec, intrinsics: CameraIntrinsics
) -> Matrix4:
    """T_base_camera for ``view``: the camera looks at the aim point from the board's printed side."""
    if view.aim_board_mm is None:
        aim = np.array([(board.cols - 1) * board.square_mm / 2, (board.rows - 1) * board.square_mm / 2, 0.0])
    else:
        aim = np.array([*view.aim_board_mm, 0.0])
    tilt, tdir, roll = np.radians([view.tilt_deg, view.tilt_dir_deg, view.roll_deg])
    # In the board frame: straight-on is looking along -z with camera x along board x, y along -board y.
    R0 = np.diag([1.0, -1.0, -1.0])
    tilt_axis = np.array([np.cos(tdir), np.sin(tdir), 0.0])
    R_tilt = Rotation.from_rotvec(tilt_axis * tilt).as_matrix()
    R_roll = Rotation.from_rotvec([0.0, 0.0, roll]).as_matrix()
    R = R_tilt @ R0 @ R_roll  # camera axes in the board frame; the optical axis points at the aim point
    if view.aim_px is not None:
        u, v = view.aim_px
        ray = cv2.undistortPoints(np.array([[[u, v]]], float), intrinsics.K, intrinsics.dist_coeffs).ravel()
        r_hat = np.array([ray[0], ray[1], 1.0])
        r_hat /= np.linalg.norm(r_hat)
        R = R @ _rotation_between(r_hat, np.array([0.0, 0.0, 1.0]))
        direction = R @ r_hat
    else:
        direction = R[:, 2]
    position = aim - direction * view.distance_mm
    return np.asarray(T_base_board, float) @ make_transform(R, position)


def board_fully_visible(
    board: BoardSpec, T_base_board: Matrix4, T_base_camera: Matrix4, intrinsics: CameraIntrinsics,
    margin_px: float = 25.0,
) -> bool:
    """Whether the whole printed sheet (with its margin) projects inside the image with ``margin_px``."""
    T_cb = invert(T_base_camera) @ np.asarray(T_base_board, float)
    x0, x1, y0, y1 = board.extent_mm()
    xs, ys = np.linspace(x0, x1, 9), np.linspace(y0, y1, 9)
    edge = np.array([[x, y0, 0] for x in xs] + [[x, y1, 0] for x in xs]
                    + [[x0, y, 0] for y in ys] + [[x1, y, 0] for y in ys], float)
    cam = edge @ T_cb[:3, :3].T + T_cb[:3, 3]
    if np.any(cam[:, 2] <= 0):
        return False
    rvec, _ = cv2.Rodrigues(T_cb[:3, :3])
    px, _ = cv2.projectPoints(edge, rvec, T_cb[:3, 3], intrinsics.K, intrinsics.dist_coeffs)
    px = px.reshape(-1, 2)
    return bool(np.all((px >= margin_px) & (px <= [intrinsics.width - margin_px, intrinsics.height - margin_px])))


def plan_flange_poses(
    board: BoardSpec, T_base_board_guess: Matrix4, T_flange_camera_guess: Matrix4,
    intrinsics_guess: CameraIntrinsics, views: Sequence[ViewSpec], margin_px: float = 25.0,
    max_distance_mm: float | None = None, distance_step_mm: float = 25.0,
    reachable: Callable[[Matrix4], bool] | None = None, keep_distance: bool = False,
) -> list[Matrix4]:
    """T_base_flange for each view that keeps the board fully in the image; the others are skipped.

    With ``max_distance_mm``, a view that does not fit is backed off along its line of sight in
    ``distance_step_mm`` steps, and if no distance fits, its aim pixel is pulled towards the image
    centre (in tenths) and the search repeated. This puts the board as far towards its target border
    as the board's size allows. ``reachable`` (T_base_flange → bool), if given, vetoes candidates the
    arm cannot reach (the planner knows nothing of the arm's kinematics). With ``keep_distance`` each
    view stays at its own distance and only its aim pixel is pulled towards the centre until it fits
    (the depth calibration needs its distances as planned).
    """
    poses = []
    centre = (intrinsics_guess.width / 2.0, intrinsics_guess.height / 2.0)
    for view in views:
        limit = view.distance_mm if max_distance_mm is None or keep_distance else max_distance_mm
        distances = np.arange(view.distance_mm, limit + 1e-9, distance_step_mm) if limit > view.distance_mm \
            else np.array([view.distance_mm])
        pulls = (0.0,) if view.aim_px is None or (max_distance_mm is None and not keep_distance) \
            else tuple(np.linspace(0, 1, 11))
        pose = None
        for pull in pulls:
            aim = None if view.aim_px is None else (
                view.aim_px[0] + (centre[0] - view.aim_px[0]) * pull,
                view.aim_px[1] + (centre[1] - view.aim_px[1]) * pull)
            for distance in distances:
                candidate = replace(view, distance_mm=float(distance), aim_px=aim)
                T_bc = camera_pose_for_view(board, T_base_board_guess, candidate, intrinsics_guess)
                if not board_fully_visible(board, T_base_board_guess, T_bc, intrinsics_guess, margin_px):
                    continue
                flange = T_bc @ invert(T_flange_camera_guess)
                if reachable is None or reachable(flange):
                    pose = flange
                    break
            if pose is not None:
                poses.append(pose)
                break
    return poses


def intrinsics_views(intrinsics: CameraIntrinsics, distance_mm: float = 550.0) -> list[ViewSpec]:
    """Views that sweep the board over the image: centre and eight border positions, each tilted two
    ways, plus a few rolled views. Plan them with ``max_distance_mm`` so each backs off until it fits."""
    w, h = intrinsics.width, intrinsics.height
    fx, fy = (0.5, 0.15, 0.85), (0.5, 0.15, 0.85)
    specs = [ViewSpec(distance_mm, 0.0, 0.0, 0.0, (w * 0.5, h * 0.5))]
    k = 0
    for ax in fx:
        for ay in fy:
            if ax == 0.5 and ay == 0.5:
                continue
            # Tilt towards the image centre and away from it: both constrain distortion and focal.
            tdir = float(np.degrees(np.arctan2(-(ay - 0.5), ax - 0.5)))
            for sign in (1.0, -1.0):
                specs.append(ViewSpec(distance_mm, 40.0 * sign, tdir + 90.0,
                                      8.0 * ((k % 2) * 2 - 1), (w * ax, h * ay)))
                k += 1
    for roll, tilt, tdir in ((25.0, 30.0, 0.0), (-25.0, 30.0, 90.0), (15.0, 30.0, 45.0), (-15.0, 30.0, 135.0)):
        specs.append(ViewSpec(distance_mm + 100.0, tilt, tdir, roll, (w * 0.5, h * 0.5)))
    return specs


def hand_eye_views(distance_mm: float = 700.0, tilt_deg: float = 20.0, n_directions: int = 8) -> list[ViewSpec]:
    """Views aimed at the board centre from ``n_directions`` tilt directions, alternating roll ±20°,
    plus a straight-on view: relative rotations of 20-40° about well-spread axes."""
    specs = [ViewSpec(distance_mm, 0.0, 0.0, 0.0)]
    for k in range(n_directions):
        roll = 20.0 if k % 2 == 0 else -20.0
        specs.append(ViewSpec(distance_mm + 60.0 * ((k % 3) - 1), tilt_deg, 360.0 * k / n_directions, roll))
    return specs


def depth_views(intrinsics: CameraIntrinsics, near_mm: float = 520.0, far_mm: float = 1060.0, step_mm: float = 60.0,
                tilt_deg: float = 12.0) -> list[ViewSpec]:
    """Views for the depth calibration, to plan with ``keep_distance``: the board from heights ``step_mm``
    apart (the ToF's scale and its wiggling show only across distances; a tilt of ``tilt_deg`` spreads
    each view over ±45 mm of depth, so together they cover the range without gaps, which the spline
    needs), at the image centre and towards each of its four corners as far as the board fits (the
    registration tilt and the ray-length dependence show only across the image). Mild tilts only: the
    board plane from PnP is best, and a ToF's return cleanest, near normal incidence."""
    w, h = intrinsics.width, intrinsics.height
    aims = ((0.5, 0.5), (0.15, 0.15), (0.85, 0.15), (0.85, 0.85), (0.15, 0.85))
    specs: list[ViewSpec] = []
    for k, d in enumerate(np.arange(near_mm, far_mm + 1e-9, step_mm)):
        for j, (ax, ay) in enumerate(aims):
            specs.append(ViewSpec(float(d), tilt_deg, 90.0 * ((j + k) % 4) + 45.0 * (k % 2), 0.0, (w * ax, h * ay)))
    return specs
