"""The simulated cameras: rendered images agree with the geometry the ground truth states."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.interfaces import Camera
from sim_backend.arm import SimArm
from sim_backend.camera import IMAGE_SIZE, SimCamera
from sim_backend.render import make_canvas, render
from sim_backend.scene3d import Facet, Scene, random_texture

TILTED = [0.42, -0.07, 0.47, 3.05, 0.25, 0.1]  # ~10 degrees and 4 cm from the start


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = (a - a.mean()) / a.std()
    b = (b - b.mean()) / b.std()
    return float(np.mean(a * b))


@pytest.fixture(scope="module")
def stereo_cell() -> tuple[SimArm, SimCamera]:
    arm = SimArm()
    return arm, SimCamera(arm, stereo=True, noise_grey=0.0)


def test_mono_and_stereo_frames(stereo_cell: tuple[SimArm, SimCamera]) -> None:
    arm, cam = stereo_cell
    mono = SimCamera(arm)
    assert isinstance(mono, Camera) and isinstance(cam, Camera)
    frame = mono.grab()
    assert frame.image.shape == (IMAGE_SIZE[1], IMAGE_SIZE[0]) and frame.image.dtype == np.uint8
    assert frame.image_right is None and not mono.stereo
    pair = cam.grab()
    assert cam.stereo and pair.image_right is not None
    assert pair.image_right.shape == pair.image.shape
    assert pair.image.std() > 30  # high-contrast texture


def test_ground_truth_round_trip_through_the_scene(stereo_cell: tuple[SimArm, SimCamera]) -> None:
    arm, cam = stereo_cell
    truth = cam.ground_truth
    pose = arm.true_tcp_pose()
    u, v = np.meshgrid(np.linspace(100, 1180, 9), np.linspace(80, 720, 7))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    points = truth.scene_points(pixels, pose)
    assert np.all(np.isfinite(points))
    np.testing.assert_allclose(truth.project(points, pose), pixels, atol=1e-7)


def test_objects_occlude_the_table(stereo_cell: tuple[SimArm, SimCamera]) -> None:
    arm, cam = stereo_cell
    truth = cam.ground_truth
    pose = arm.true_tcp_pose()
    # the scene origin (the table top under the frustum) is hidden by the frustum's top
    origin = truth.scene.T_base_scene[:3, 3]
    pixel = truth.project(origin[None], pose)
    hit = truth.scene_points(pixel, pose)[0]
    height = (hit - origin) @ truth.scene.T_base_scene[:3, 2]
    assert height == pytest.approx(0.03, abs=1e-9)  # the frustum is 3 cm high


def test_rendered_table_moves_with_the_true_homography() -> None:
    """Two distortion-free views: the table region of one, warped by the table plane's
    homography from the true poses and K, reproduces the other."""
    arm = SimArm()
    cam = SimCamera(arm, dist=np.zeros(5), noise_grey=0.0)
    truth = cam.ground_truth
    pose_a = arm.true_tcp_pose()
    image_a = cam.grab().image.astype(np.float32)
    arm.move_linear(TILTED, 0.1, 0.5)
    image_b = cam.grab().image.astype(np.float32)
    T_ab = truth.T_camera_base(TILTED) @ np.linalg.inv(truth.T_camera_base(pose_a))
    T_scene_a = truth.T_camera_base(pose_a) @ truth.scene.T_base_scene
    n_a, d_a = T_scene_a[:3, 2], float(T_scene_a[:3, 2] @ T_scene_a[:3, 3])  # n . x = d
    H = truth.K @ (T_ab[:3, :3] + np.outer(T_ab[:3, 3], n_a) / d_a) @ np.linalg.inv(truth.K)
    warped = cv2.warpPerspective(image_a, H, IMAGE_SIZE, borderValue=-1.0)
    # table pixels of view b (every 4th), seen in view a too, away from the objects' edges
    u, v = np.meshgrid(np.arange(20, IMAGE_SIZE[0] - 20, 4), np.arange(20, IMAGE_SIZE[1] - 20, 4))
    pixels = np.column_stack([u.ravel(), v.ravel()]).astype(float)
    points_b, facet_b = truth.scene.raycast(*truth.rays_base(pixels, TILTED))
    in_a = truth.project(np.nan_to_num(points_b), pose_a)
    points_a, facet_a = truth.scene.raycast(*truth.rays_base(in_a, pose_a))
    table = (facet_b == 0) & (facet_a == 0) & (np.linalg.norm(points_a - points_b, axis=1) < 1e-6)
    table &= np.linalg.norm(points_b - truth.scene.T_base_scene[:3, 3], axis=1) > 0.09
    table &= warped[v.ravel(), u.ravel()] >= 0
    diff = np.abs(warped[v.ravel(), u.ravel()] - image_b[v.ravel(), u.ravel()])[table]
    assert table.sum() > 20000
    assert np.median(diff) < 1.0 and np.percentile(diff, 95) < 4.0


def test_distortion_follows_opencv() -> None:
    """Undistorting a distorted render with OpenCV gives the distortion-free render."""
    arm = SimArm()
    plain = SimCamera(arm, dist=np.zeros(5), noise_grey=0.0).grab().image.astype(np.float32)
    cam = SimCamera(arm, dist=np.array([-0.12, 0.05, 0.001, -0.001, 0.0]), noise_grey=0.0)
    distorted = cam.grab().image
    truth = cam.ground_truth
    map_x, map_y = cv2.initUndistortRectifyMap(
        truth.K, truth.dist, None, truth.K, IMAGE_SIZE, cv2.CV_32FC1
    )
    undone = cv2.remap(distorted, map_x, map_y, cv2.INTER_LINEAR).astype(np.float32)
    inner = (slice(60, -60), slice(60, -60))
    assert _ncc(undone[inner], plain[inner]) > 0.97
    # ... and without undistorting they differ: the distortion is really there
    assert _ncc(distorted.astype(np.float32)[inner], plain[inner]) < 0.9


def test_right_camera_sees_the_points_where_the_truth_projects_them(
    stereo_cell: tuple[SimArm, SimCamera],
) -> None:
    arm, cam = stereo_cell
    truth = cam.ground_truth
    pose = arm.true_tcp_pose()
    frame = cam.grab()
    u, v = np.meshgrid(np.linspace(300, 980, 6), np.linspace(200, 600, 5))
    left = np.column_stack([u.ravel(), v.ravel()])
    right = truth.project(truth.scene_points(left, pose), pose, right=True)
    scores = []
    for (ul, vl), (ur, vr) in zip(left, right, strict=True):
        a = cv2.getRectSubPix(frame.image, (15, 15), (float(ul), float(vl))).astype(np.float32)
        b = cv2.getRectSubPix(frame.image_right, (15, 15), (float(ur), float(vr)))
        scores.append(_ncc(a, b.astype(np.float32)))
    assert np.median(scores) > 0.9
    disparity = left[:, 0] - right[:, 0]
    # 7.5 cm at ~0.5 m through ~880 px: ~130 px
    assert 100 < np.median(disparity) < 170


def test_pixel_noise_has_the_stated_spread() -> None:
    arm = SimArm()
    cam = SimCamera(arm, noise_grey=2.0, seed=5)
    a, b = cam.grab().image.astype(float), cam.grab().image.astype(float)
    inner = (slice(0, None), slice(0, None))
    # rounding to grey levels adds 1/12 per image
    assert np.std(a[inner] - b[inner]) == pytest.approx(np.sqrt(2 * (4.0 + 1 / 12)), rel=0.05)


def test_a_camera_on_an_arm_without_ground_truth_renders_the_reported_pose() -> None:
    """Any Arm will do (an emulated UR has no true pose): the reported one is used."""

    class ReportOnly:
        """The Arm protocol of a SimArm, without its ground truth."""

        def __init__(self, arm: SimArm) -> None:
            self._arm = arm

        def actual_tcp_pose(self) -> list[float]:
            return self._arm.actual_tcp_pose()

        def is_reachable(self, pose: list[float]) -> bool:
            return self._arm.is_reachable(pose)

        def move_linear(self, pose: list[float], speed: float, acceleration: float) -> None:
            self._arm.move_linear(pose, speed, acceleration)

        def stop(self) -> None:
            self._arm.stop()

        def close(self) -> None:
            self._arm.close()

    sim = SimArm()
    reporting = ReportOnly(sim)
    cam_direct = SimCamera(sim, noise_grey=0.0)
    cam_reported = SimCamera(reporting, noise_grey=0.0)
    reporting.move_linear(TILTED, 0.1, 0.5)
    np.testing.assert_array_equal(cam_direct.grab().image, cam_reported.grab().image)


def test_facet_outline_and_raycast_agree_with_the_rasteriser() -> None:
    """A single triangle facing the camera: rendered pixels are where rays hit it."""
    rng = np.random.default_rng(0)
    tex = random_texture(rng, (64, 64), 0.001)
    triangle = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    facet = Facet(
        np.array([-0.05, -0.05, 0.5]), np.array([0.1, 0.0, 0.0]), np.array([0.0, -0.1, 0.0]),
        tex, outline=triangle,
    )  # fmt: skip
    assert facet.normal @ np.array([0.0, 0.0, 1.0]) < 0  # faces a camera at the origin
    scene = Scene((facet,), background=0.0)
    K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
    image = render(scene, np.eye(4), make_canvas(K, None, (320, 240))).astype(float)
    u, v = np.meshgrid(np.arange(320), np.arange(240))
    rays = np.column_stack([u.ravel(), v.ravel(), np.ones(u.size)]) @ np.linalg.inv(K).T
    _, hit = scene.raycast(np.zeros(3), rays)
    hit = hit.reshape(u.shape) == 0
    covered = image > 0
    assert (hit != covered).sum() < 0.01 * hit.sum()  # only along the edges
