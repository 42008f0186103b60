"""Board geometry, the chessboard renderer, and corner detection (classic + SB, ChArUco)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.board import BoardError, BoardObservation, BoardSpec
from calibration.detection import BoardNotFound, CharucoBoardDetector, CharucoSpec, ChessboardDetector
from calibration.transforms import invert, make_transform, rot_z
from calibration.view_planning import ViewSpec, board_fully_visible, camera_pose_for_view
from mocks.chessboard import ChessboardScene
from mocks.rig import SimRig

BOARD = BoardSpec()
T_BASE_BOARD = make_transform(rot_z(np.radians(3.0)), [500.0, -150.0, -550.0])


@pytest.fixture(scope="module")
def scene() -> ChessboardScene:
    return ChessboardScene(BOARD, T_BASE_BOARD)


def test_board_points_and_colouring() -> None:
    pts = BOARD.corner_points()
    assert pts.shape == (54, 3)
    assert np.allclose(pts[BOARD.corner_index(8, 5)], [320.0, 200.0, 0.0])
    assert BOARD.is_black(np.array([-20.0]), np.array([-20.0]))[0]  # square (-1, -1) is black
    assert not BOARD.is_black(np.array([20.0]), np.array([-20.0]))[0]
    assert not BOARD.is_black(np.array([-55.0]), np.array([-20.0]))[0]  # the white margin
    assert BOARD.orientation_unambiguous
    assert not BoardSpec(cols=9, rows=7).orientation_unambiguous


def test_bad_board_specs_are_refused() -> None:
    with pytest.raises(BoardError, match="3x3"):
        BoardSpec(cols=2, rows=6)
    with pytest.raises(BoardError, match="square size"):
        BoardSpec(square_mm=0.0)
    with pytest.raises(BoardError, match="object points but"):
        BoardObservation(np.zeros((5, 3)), np.zeros((6, 2)))


@pytest.mark.parametrize(("tilt", "tilt_dir", "roll"), [(0.0, 0.0, 0.0), (25.0, 30.0, 90.0), (20.0, 200.0, 180.0),
                                                        (30.0, 120.0, -135.0)])
def test_rendered_corners_are_found_to_a_twentieth_of_a_pixel_in_canonical_order(
        scene: ChessboardScene, tilt: float, tilt_dir: float, roll: float) -> None:
    rig = SimRig()
    T_bc = camera_pose_for_view(BOARD, T_BASE_BOARD, ViewSpec(850.0, tilt, tilt_dir, roll), rig.intrinsics)
    assert board_fully_visible(BOARD, T_BASE_BOARD, T_bc, rig.intrinsics)
    bgr, _, truth = scene.render_arrays(T_bc, rig.intrinsics, np.random.default_rng(0))
    assert bgr.shape == (720, 1280, 3) and bgr.dtype == np.uint8
    obs = ChessboardDetector(BOARD).detect(bgr)
    assert obs.canonical
    err = np.linalg.norm(obs.image_points - np.array(truth["corners_px"]), axis=1)
    # Canonical order: each detected corner is the true corner of the same index (a flip would be ~100 px).
    assert np.sqrt(np.mean(err**2)) < 0.06 and err.max() < 0.2


def test_depth_is_the_camera_z_of_the_board(scene: ChessboardScene) -> None:
    rig = SimRig()
    T_bc = camera_pose_for_view(BOARD, T_BASE_BOARD, ViewSpec(700.0), rig.intrinsics)
    _, depth, truth = scene.render_arrays(T_bc, rig.intrinsics, np.random.default_rng(1))
    px = np.rint(np.array(truth["corners_px"])).astype(int)
    z_true = (scene.corners_in_base() @ invert(T_bc)[:3, :3].T + invert(T_bc)[:3, 3])[:, 2]
    measured = depth[px[:, 1], px[:, 0]].astype(float)
    assert np.abs(np.median(measured - z_true)) < 1.0
    assert np.all(depth > 0)  # the table continues around the board: no holes


def test_sb_detector_also_finds_the_board(scene: ChessboardScene) -> None:
    rig = SimRig()
    T_bc = camera_pose_for_view(BOARD, T_BASE_BOARD, ViewSpec(750.0, 20.0, 45.0, 10.0), rig.intrinsics)
    bgr, _, truth = scene.render_arrays(T_bc, rig.intrinsics, np.random.default_rng(2))
    obs = ChessboardDetector(BOARD, use_sb=True).detect(bgr)
    err = np.linalg.norm(obs.image_points - np.array(truth["corners_px"]), axis=1)
    assert err.max() < 0.3


def test_missing_or_cut_off_board_raises_board_not_found(scene: ChessboardScene) -> None:
    with pytest.raises(BoardNotFound, match="9x6"):
        ChessboardDetector(BOARD).detect(np.full((720, 1280, 3), 120, np.uint8))
    rig = SimRig()
    T_bc = camera_pose_for_view(BOARD, T_BASE_BOARD, ViewSpec(700.0, aim_px=(40.0, 360.0)), rig.intrinsics)
    bgr, _, truth = scene.render_arrays(T_bc, rig.intrinsics, np.random.default_rng(3))
    assert not truth["all_corners_in_image"]
    with pytest.raises(BoardNotFound):
        ChessboardDetector(BOARD).detect(bgr)


def test_charuco_board_is_detected_with_true_correspondences() -> None:
    spec = CharucoSpec()
    image = spec.make_board().generateImage((1000, 700), marginSize=40)
    H = np.array([[0.9, 0.08, 60.0], [-0.05, 0.85, 40.0], [1e-5, 4e-5, 1.0]])
    warped = cv2.warpPerspective(image, H, (1280, 720), borderValue=255)
    obs = CharucoBoardDetector(spec).detect(warped)
    assert obs.n_points >= 30
    # The correspondences must agree with one plane-to-image homography.
    Hfit, _ = cv2.findHomography(obs.object_points[:, :2], obs.image_points)
    proj = cv2.perspectiveTransform(obs.object_points[:, None, :2], Hfit).reshape(-1, 2)
    assert np.abs(proj - obs.image_points).max() < 1.0
    with pytest.raises(BoardNotFound, match="ChArUco"):
        CharucoBoardDetector(spec).detect(np.full((480, 640), 200, np.uint8))


def test_render_returns_a_rendered_view(scene: ChessboardScene) -> None:
    renderer = pytest.importorskip("mocks.renderer")
    rig = SimRig()
    T_bc = camera_pose_for_view(BOARD, T_BASE_BOARD, ViewSpec(700.0), rig.intrinsics)
    view = scene.render(T_bc, rig.intrinsics, np.random.default_rng(0))
    assert isinstance(view, renderer.RenderedView)
    assert view.depth.dtype == np.uint16 and view.truth["kind"] == "chessboard"
