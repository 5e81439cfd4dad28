"""Board geometry and detection (tracking/boards.py) on rendered images:
points where the rendering put them, ids consistent with the geometry, and the
whole chain from images to a target calibration."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import look_at, random_hand_eye, seed000_pinhole_camera
from solver.poses import matrix_to_pose
from solver.target import solve_target
from tracking.boards import Board, board_observations, detect

PPM = 2000.0  # rendering resolution, pixels per metre of board
MARGIN = 40


def _render(board: Board) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A flat rendering of the board and where each point is in it (pixel-centre
    convention)."""
    geo = {k: np.array(v[:2]) for k, v in board.geometry().items()}
    if board.kind == "charuco":
        W = round(board.cols * board.pitch * PPM) + 2 * MARGIN
        H = round(board.rows * board.pitch * PPM) + 2 * MARGIN
        img = board.charuco().generateImage((W, H), marginSize=MARGIN)
        return img, {k: MARGIN + p * PPM - 0.5 for k, p in geo.items()}
    ss = 8  # supersampling, then area-averaged: anti-aliased edges
    if board.kind == "checkerboard":
        nx, ny = board.cols + 1, board.rows + 1
        W = round(nx * board.pitch * PPM) + 2 * MARGIN
        H = round(ny * board.pitch * PPM) + 2 * MARGIN
        big = np.full((H * ss, W * ss), 255, np.uint8)
        s = board.pitch * PPM * ss
        for r in range(ny):
            for c in range(nx):
                if (r + c) % 2 == 0:
                    x0, y0 = MARGIN * ss + c * s, MARGIN * ss + r * s
                    big[round(y0) : round(y0 + s), round(x0) : round(x0 + s)] = 0
        img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
        return img, {k: MARGIN + (p + board.pitch) * PPM - 0.5 for k, p in geo.items()}
    ext = np.max(list(geo.values()), axis=0)
    W, H = round(ext[0] * PPM) + 2 * MARGIN, round(ext[1] * PPM) + 2 * MARGIN
    big = np.full((H * ss, W * ss), 255, np.uint8)
    for p in geo.values():
        cx, cy = (MARGIN + p * PPM + 0.5) * ss - 0.5
        radius = board.pitch * PPM * 0.3 * ss
        cv2.circle(big, (round(cx * 16), round(cy * 16)), round(radius * 16), 0, -1, cv2.LINE_AA, 4)
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    return img, {k: MARGIN + p * PPM for k, p in geo.items()}


BOARDS = [
    Board("charuco", 7, 5, 0.03, 0.022),
    Board("checkerboard", 8, 6, 0.025),
    Board("circle_grid", 7, 6, 0.02),
    Board("circle_grid", 4, 11, 0.02, asymmetric=True),
]


@pytest.mark.parametrize("board", BOARDS, ids=lambda b: b.name)
def test_detected_points_are_where_the_rendering_put_them(board: Board) -> None:
    flat, expected = _render(board)
    # seen obliquely: a homography that tilts, rotates and shrinks the board
    h, w = flat.shape
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[60, 40], [w * 0.8 + 90, 70], [w * 0.75 + 60, h * 0.85 + 50], [40, h * 0.8]])
    H = cv2.getPerspectiveTransform(src, dst)
    # warpPerspective maps pixel centres, so apply H to pixel-centre coordinates
    image = cv2.warpPerspective(
        flat, H, (w + 200, h + 150), flags=cv2.INTER_LINEAR, borderValue=255
    )
    found = detect(image, board)
    assert set(found) == set(board.geometry())
    pts = np.array([expected[k] for k in found])
    mapped = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H).reshape(-1, 2)
    err = np.linalg.norm(np.array(list(found.values())) - mapped, axis=1)
    assert np.median(err) < 0.15 and err.max() < 0.5


def test_geometry_is_planar_and_metric() -> None:
    geo = Board("checkerboard", 8, 6, 0.025).geometry()
    assert len(geo) == 48 and geo["1"] == [0.025, 0.0, 0.0] and geo["8"] == [0.0, 0.025, 0.0]
    asym = Board("circle_grid", 4, 11, 0.02, asymmetric=True).geometry()
    assert asym["4"] == pytest.approx([0.02, 0.02, 0.0])
    charuco = Board("charuco", 7, 5, 0.03, 0.022).geometry()
    assert len(charuco) == 24 and all(p[2] == 0.0 for p in charuco.values())
    with pytest.raises(ValueError, match="dictionary"):
        Board("charuco", 7, 5, 0.03, 0.022, dictionary="DICT_NONE").geometry()


def test_nothing_found_on_a_blank_image() -> None:
    blank = np.full((480, 640), 200, np.uint8)
    for board in BOARDS:
        assert detect(blank, board) == {}


def test_images_of_a_charuco_board_to_a_target_calibration() -> None:
    """Render a ChArUco board through a simulated camera on a robot, detect it,
    calibrate: the chain from pixels to the hand-eye transform."""
    rng = np.random.default_rng(0)
    board = Board("charuco", 9, 7, 0.03, 0.022)
    flat, _ = _render(board)
    K = seed000_pinhole_camera().K
    T_camera_tcp = random_hand_eye(rng)
    # board frame = base frame here; its front is seen from z < 0 (x right, y down)
    centre = np.array([0.135, 0.105, 0.0])
    # flat-image pixel -> board metres: x = (u + 0.5 - MARGIN) / PPM
    S = np.array(
        [[1 / PPM, 0, (0.5 - MARGIN) / PPM], [0, 1 / PPM, (0.5 - MARGIN) / PPM], [0, 0, 1]]
    )
    images, poses = [], []
    for _ in range(8):
        d = Rotation.from_rotvec(rng.normal(0, 0.35, 3)).apply([0.0, 0.0, 1.0])
        if d[2] < 0.6:
            d = np.array([0.2, -0.1, 1.0])
        aim = centre + rng.uniform(-0.02, 0.02, 3) * [1, 1, 0]
        T_base_camera = look_at(aim - 0.55 * d / np.linalg.norm(d), aim, rng.uniform(-0.5, 0.5))
        T_cb = np.linalg.inv(T_base_camera)
        H_board = K @ np.column_stack([T_cb[:3, 0], T_cb[:3, 1], T_cb[:3, 3]])
        image = cv2.warpPerspective(flat, H_board @ S, (1280, 960), flags=cv2.INTER_LINEAR)
        images.append(image)
        poses.append(matrix_to_pose(T_base_camera @ T_camera_tcp))
    obs, missed = board_observations(images, poses, board)
    assert missed == [] and len(obs.views) == 8
    res = solve_target(obs, distortion="none")
    assert res["verdict"] == "ok"
    R = np.array(res["hand_eye"]["R_camera_tcp"])
    rot = np.degrees(Rotation.from_matrix(R @ T_camera_tcp[:3, :3].T).magnitude())
    tr = np.linalg.norm(np.array(res["hand_eye"]["t_camera_tcp"]) - T_camera_tcp[:3, 3])
    assert rot < 0.1 and tr < 1e-3
    assert abs(res["intrinsics"]["fx"] / K[0, 0] - 1) < 2e-3
    assert res["diagnostics"]["reprojection_rms_px"] < 0.2
