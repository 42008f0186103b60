"""Hand-eye calibration: where the camera sits on the flange, T_flange_camera.

Three ways, from the same inputs (board views at known flange poses):

- ``hand_eye_from_known_board`` — the paper's. The board's pose in base is known from probe touches
  (``frame_alignment``); one PnP view at a known flange pose gives T_base_camera = T_base_board ·
  inv(T_camera_board), hence T_flange_camera = inv(T_base_flange) · T_base_camera. Several views are
  averaged. Its error includes the frame-alignment error one for one.
- ``calibrate_hand_eye`` — the classic AX = XB over many views with ``cv2.calibrateHandEye``, PARK and
  DANIILIDIS compared (TSAI silently returns identity below ~10° of rotation, so the pose set's rotation
  spread is checked first and a narrow set refused with ``PoseSetTooNarrow``). Independent of the probe.
- ``refine_hand_eye`` — a joint least-squares over all corner reprojections for T_flange_camera and
  T_base_board together, started from either of the above. The most accurate; it also reports the
  reprojection RMS, which proves the whole chain (intrinsics, arm poses, hand-eye) is consistent.

``solve_board_pose`` is the PnP step, with the paper's optional "depth replaces the computed z".
Units: mm, degrees in reports; camera frame is OpenCV's.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calibration.board import BoardObservation
from calibration.transforms import Matrix4, invert, make_transform, rotation_angle_deg
from vision.capture import CameraIntrinsics

log = logging.getLogger(__name__)


class HandEyeError(ValueError):
    """The views cannot give a hand-eye calibration (too few, mismatched, non-canonical, failed)."""


class PoseSetTooNarrow(HandEyeError):
    """The flange poses do not rotate enough (or only about one axis) to pin the hand-eye down."""

    def __init__(self, spread_deg: float, needed_deg: float, what: str = "rotation spread") -> None:
        self.spread_deg = spread_deg
        self.needed_deg = needed_deg
        super().__init__(
            f"the flange poses' {what} is {spread_deg:.1f}°, hand-eye needs at least {needed_deg:.1f}° "
            "(tilt the camera 15-25° in several directions and roll it about its axis)"
        )


def _pose_matrix(rvec: NDArray[np.float64], tvec: NDArray[np.float64]) -> Matrix4:
    return make_transform(cv2.Rodrigues(np.asarray(rvec, float))[0], np.asarray(tvec, float).ravel())


def solve_board_pose(
    observation: BoardObservation,
    intrinsics: CameraIntrinsics,
    depth_mm: NDArray[np.uint16] | None = None,
) -> Matrix4:
    """T_camera_board from one board view by PnP (IPPE on the corners flattened onto the board's plane,
    then Levenberg-Marquardt refinement on the corners as given, which may stand off it by a bow).

    With ``depth_mm`` (the registered depth image), the paper's "depth replaces the computed z": the
    median ratio of measured depth to PnP depth at the corners rescales the translation along the line
    of sight of the board origin (the image of the board stays put; only its distance changes). PnP
    distance is accurate to ~0.1 % with good intrinsics, far better than a ToF's ~1 %; the option only
    pays when the focal length is wrong (PnP distance scales with it) and the depth is well calibrated.

    Raises:
        HandEyeError: PnP failed, or the depth image has no valid returns at the corners.
    """
    obj = observation.object_points
    img = observation.image_points
    flat = obj.copy()
    flat[:, 2] = 0.0  # IPPE needs a plane; a bowed print's refined corners are refined by LM below
    ok, rvec, tvec = cv2.solvePnP(flat, img, intrinsics.K, intrinsics.dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise HandEyeError("solvePnP failed on the board view")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, intrinsics.K, intrinsics.dist_coeffs, rvec, tvec)
    T = _pose_matrix(np.asarray(rvec, dtype=float), np.asarray(tvec, dtype=float))
    if depth_mm is None:
        return T
    depth = np.asarray(depth_mm)
    h, w = depth.shape
    px = np.rint(img).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    z_pnp = (obj @ T[:3, :3].T + T[:3, 3])[:, 2]
    measured = np.zeros(len(img))
    measured[inside] = depth[px[inside, 1], px[inside, 0]]
    valid = measured > 0
    if valid.sum() < 4:
        raise HandEyeError(f"depth has only {int(valid.sum())} valid returns at the board corners (need 4)")
    ratio = float(np.median(measured[valid] / z_pnp[valid]))
    T[:3, 3] *= ratio
    return T


def _average_transforms(Ts: Sequence[Matrix4]) -> Matrix4:
    R = Rotation.from_matrix(np.array([T[:3, :3] for T in Ts])).mean().as_matrix()
    return make_transform(R, np.mean([T[:3, 3] for T in Ts], axis=0))


def _scatter(Ts: Sequence[Matrix4], mean: Matrix4) -> tuple[float, float]:
    """RMS translation (mm) and rotation (deg) scatter of transforms about ``mean``."""
    dt = [np.linalg.norm(T[:3, 3] - mean[:3, 3]) for T in Ts]
    dr = [rotation_angle_deg(T[:3, :3], mean[:3, :3]) for T in Ts]
    return float(np.sqrt(np.mean(np.square(dt)))), float(np.sqrt(np.mean(np.square(dr))))


@dataclass(frozen=True)
class RotationSpread:
    """How much a pose set rotates: the largest relative rotation between two poses, and the RMS spread
    of the orientations about their second principal axis (0 when all rotate about one axis). Degrees."""

    max_pair_deg: float
    second_axis_deg: float


def rotation_spread(T_base_flange: Sequence[Matrix4]) -> RotationSpread:
    rots = Rotation.from_matrix(np.array([np.asarray(T, float)[:3, :3] for T in T_base_flange]))
    n = len(rots)
    max_pair = 0.0
    for i in range(n):
        rel = rots[i].inv() * rots[i + 1 :] if i + 1 < n else None
        if rel is not None and len(rel) > 0:
            max_pair = max(max_pair, float(np.degrees(rel.magnitude().max())))
    mean = rots.mean()
    rv = (mean.inv() * rots).as_rotvec()
    sv = np.linalg.svd(rv - rv.mean(axis=0), compute_uv=False) / np.sqrt(max(n, 1))
    return RotationSpread(max_pair, float(np.degrees(sv[1])) if len(sv) > 1 else 0.0)


def check_pose_set(
    T_base_flange: Sequence[Matrix4], min_rotation_deg: float = 10.0, min_second_axis_deg: float = 3.0
) -> RotationSpread:
    """Raises PoseSetTooNarrow if the poses rotate less than ``min_rotation_deg`` between any two, or
    only about one axis (spread about a second axis below ``min_second_axis_deg``)."""
    spread = rotation_spread(T_base_flange)
    if spread.max_pair_deg < min_rotation_deg:
        raise PoseSetTooNarrow(spread.max_pair_deg, min_rotation_deg)
    if spread.second_axis_deg < min_second_axis_deg:
        raise PoseSetTooNarrow(spread.second_axis_deg, min_second_axis_deg, "rotation spread about a second axis")
    return spread


@dataclass(frozen=True)
class HandEyeResult:
    """T_flange_camera (4x4, mm) and how far to trust it.

    ``method`` names the estimate returned. ``candidates`` holds every estimate computed (by method name).
    ``disagreement_mm``/``_deg`` is the largest gap between the cross-checked methods. ``board_scatter_mm``
    /``_deg`` is the RMS scatter of the board pose each view implies through this T_flange_camera (a
    truth-free consistency figure), and ``T_base_board`` their mean. ``reprojection_rms_px`` is set by the
    joint refinement. ``warnings`` lists what the operator should see. ``board_scale`` is the factor on
    the board's corners the refinement found when its scale was free (1 otherwise).
    """

    T_flange_camera: Matrix4
    method: str
    candidates: dict[str, Matrix4] = field(default_factory=dict)
    disagreement_mm: float = 0.0
    disagreement_deg: float = 0.0
    rotation_spread: RotationSpread | None = None
    board_scatter_mm: float = 0.0
    board_scatter_deg: float = 0.0
    T_base_board: Matrix4 | None = None
    reprojection_rms_px: float | None = None
    warnings: tuple[str, ...] = ()
    board_scale: float = 1.0


def _check_views(T_base_flange: Sequence[Matrix4], T_camera_board: Sequence[Matrix4], min_views: int) -> None:
    if len(T_base_flange) != len(T_camera_board):
        raise HandEyeError(f"{len(T_base_flange)} flange poses but {len(T_camera_board)} board poses")
    if len(T_base_flange) < min_views:
        raise HandEyeError(f"hand-eye needs at least {min_views} views, got {len(T_base_flange)}")


def _board_in_base(T_base_flange: Sequence[Matrix4], T_camera_board: Sequence[Matrix4],
                   X: Matrix4) -> list[Matrix4]:
    return [np.asarray(F, float) @ X @ np.asarray(C, float) for F, C in zip(T_base_flange, T_camera_board, strict=True)]


def hand_eye_from_known_board(
    T_base_board: Matrix4, T_base_flange: Sequence[Matrix4], T_camera_board: Sequence[Matrix4]
) -> HandEyeResult:
    """The paper's method, averaged over views: mean of inv(F_i) · T_base_board · inv(C_i).

    Raises:
        HandEyeError: no views, or mismatched lists.
    """
    _check_views(T_base_flange, T_camera_board, 1)
    per_view = [invert(F) @ np.asarray(T_base_board, float) @ invert(C)
                for F, C in zip(T_base_flange, T_camera_board, strict=True)]
    X = _average_transforms(per_view)
    scatter = _scatter(per_view, X)
    return HandEyeResult(X, "known_board", {"known_board": X}, board_scatter_mm=scatter[0],
                         board_scatter_deg=scatter[1], T_base_board=np.asarray(T_base_board, float))


def calibrate_hand_eye(
    T_base_flange: Sequence[Matrix4],
    T_camera_board: Sequence[Matrix4],
    *,
    min_views: int = 5,
    min_rotation_deg: float = 10.0,
    warn_disagreement_mm: float = 1.0,
    warn_disagreement_deg: float = 0.1,
) -> HandEyeResult:
    """AX = XB over all views with PARK and DANIILIDIS; returns their mean, with the gap between them.

    Raises:
        HandEyeError: too few or mismatched views.
        PoseSetTooNarrow: the flange poses rotate too little, or about one axis only.
    """
    _check_views(T_base_flange, T_camera_board, min_views)
    spread = check_pose_set(T_base_flange, min_rotation_deg)
    Rg = [np.asarray(T, float)[:3, :3] for T in T_base_flange]
    tg = [np.asarray(T, float)[:3, 3] for T in T_base_flange]
    Rc = [np.asarray(T, float)[:3, :3] for T in T_camera_board]
    tc = [np.asarray(T, float)[:3, 3] for T in T_camera_board]
    candidates: dict[str, Matrix4] = {}
    for name, flag in (("park", cv2.CALIB_HAND_EYE_PARK), ("daniilidis", cv2.CALIB_HAND_EYE_DANIILIDIS)):
        try:
            R, t = cv2.calibrateHandEye(Rg, tg, Rc, tc, method=flag)
        except cv2.error as exc:
            raise HandEyeError(f"calibrateHandEye ({name}) failed: {exc.err}") from None
        if not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
            raise HandEyeError(f"calibrateHandEye ({name}) returned non-finite values")
        candidates[name] = make_transform(R, t)
    park, dan = candidates["park"], candidates["daniilidis"]
    gap_mm = float(np.linalg.norm(park[:3, 3] - dan[:3, 3]))
    gap_deg = rotation_angle_deg(park[:3, :3], dan[:3, :3])
    X = _average_transforms([park, dan])
    boards = _board_in_base(T_base_flange, T_camera_board, X)
    T_base_board = _average_transforms(boards)
    scatter = _scatter(boards, T_base_board)
    warnings = []
    if gap_mm > warn_disagreement_mm or gap_deg > warn_disagreement_deg:
        warnings.append(f"PARK and DANIILIDIS disagree by {gap_mm:.2f} mm / {gap_deg:.3f}° "
                        f"(limits {warn_disagreement_mm} mm / {warn_disagreement_deg}°): add views with more rotation")
        log.warning(warnings[-1])
    return HandEyeResult(X, "park+daniilidis", candidates, gap_mm, gap_deg, spread, scatter[0], scatter[1],
                         T_base_board, None, tuple(warnings))


def _pack(T: Matrix4) -> NDArray[np.float64]:
    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


def _unpack(x: NDArray[np.float64]) -> Matrix4:
    return make_transform(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6])


def refine_hand_eye(
    initial: HandEyeResult,
    T_base_flange: Sequence[Matrix4],
    observations: Sequence[BoardObservation],
    intrinsics: CameraIntrinsics,
    T_base_board: Matrix4 | None = None,
    free_scale: bool = False,
) -> HandEyeResult:
    """Jointly refine T_flange_camera and T_base_board by minimising all corner reprojection errors.

    Starts from ``initial`` (and ``T_base_board`` or ``initial.T_base_board``). Robust (soft-L1) loss,
    so a single bad corner cannot drag the result. With ``free_scale`` the board's size is a parameter
    too (a factor on every observation's corners): the arm's motions between views are metric, so the
    board's print scale is observable from them (``board_scale`` in the result).

    Raises:
        HandEyeError: mismatched inputs, non-canonical observations, or no starting board pose.
    """
    if len(T_base_flange) != len(observations):
        raise HandEyeError(f"{len(T_base_flange)} flange poses but {len(observations)} board views")
    if not all(o.canonical for o in observations):
        raise HandEyeError("hand-eye refinement needs canonical board correspondences (orientation resolved)")
    start_board = T_base_board if T_base_board is not None else initial.T_base_board
    if start_board is None:
        raise HandEyeError("hand-eye refinement needs a starting T_base_board")
    K, dist = intrinsics.K, intrinsics.dist_coeffs
    flanges = [np.asarray(F, float) for F in T_base_flange]

    def residuals(x: NDArray[np.float64]) -> NDArray[np.float64]:
        X, B = _unpack(x[:6]), _unpack(x[6:12])
        s = x[12] if free_scale else 1.0
        out = []
        for F, o in zip(flanges, observations, strict=True):
            T_cb = invert(F @ X) @ B
            rvec, _ = cv2.Rodrigues(T_cb[:3, :3])
            px, _ = cv2.projectPoints(o.object_points * s, rvec, T_cb[:3, 3], K, dist)
            out.append((px.reshape(-1, 2) - o.image_points).ravel())
        return np.concatenate(out)

    x0 = np.concatenate([_pack(initial.T_flange_camera), _pack(np.asarray(start_board, float)),
                         [1.0] if free_scale else []])
    sol = least_squares(residuals, x0, loss="soft_l1", f_scale=0.5, x_scale="jac")
    X, B = _unpack(sol.x[:6]), _unpack(sol.x[6:12])
    r = sol.fun.reshape(-1, 2)
    rms = float(np.sqrt((r**2).sum(axis=1).mean()))
    candidates = dict(initial.candidates)
    candidates["refined"] = X
    gap_mm = float(np.linalg.norm(X[:3, 3] - initial.T_flange_camera[:3, 3]))
    gap_deg = rotation_angle_deg(X[:3, :3], initial.T_flange_camera[:3, :3])
    warnings = list(initial.warnings)
    if rms > 1.0:
        warnings.append(f"joint refinement leaves {rms:.2f} px reprojection RMS: intrinsics, arm poses or "
                        "board views are inconsistent")
        log.warning(warnings[-1])
    return HandEyeResult(X, "refined", candidates, max(initial.disagreement_mm, gap_mm),
                         max(initial.disagreement_deg, gap_deg), initial.rotation_spread,
                         initial.board_scatter_mm, initial.board_scatter_deg, B, rms, tuple(warnings),
                         float(sol.x[12]) if free_scale else 1.0)
