"""The plan's prediction of the refinement's own accuracy (planner/bound.py,
refinement_bound): the Cramér-Rao bound of the bundle adjustment on the planned
poses, against the refinement's errors on the same nominal scene (with the lens
distortion the bound estimates)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner import PlanRequest, plan
from planner.bound import nominal_T_right_left, nominal_tracks, refinement_bound
from planner.margins import BOUND_DISTORTION
from planner.predict import SceneModel, observe
from planner.request import setup_for
from planner.views import ViewCamera
from sim_backend.camera import default_nominal
from sim_backend.synthetic import viewing_poses
from solver.documents.observations import parse_observations
from solver.poses import matrix_to_pose, pose_to_matrix
from solver.refine import solve_refine

START = [0.4, -0.1, 0.5, math.pi, 0.0, 0.0]  # tool down over the table (UR5e)
NOISE_PX = 0.5
TRIALS = 10


def _errors(result, T_camera_tcp: np.ndarray, fx: float) -> tuple[float, float, float]:
    R = np.asarray(result["hand_eye"]["R_camera_tcp"])
    t = np.asarray(result["hand_eye"]["t_camera_tcp"])
    rot = np.degrees(Rotation.from_matrix(R @ T_camera_tcp[:3, :3].T).magnitude())
    centre = -R.T @ t + T_camera_tcp[:3, :3].T @ T_camera_tcp[:3, 3]
    return rot, 1000 * float(np.linalg.norm(centre)), 100 * (result["intrinsics"]["fx"] / fx - 1)


def _case(seed: int) -> tuple[SceneModel, np.ndarray, np.ndarray]:
    """A nominal scene and 8 views looking at it (``T_base_camera``, ``T_base_tcp``)."""
    rng = np.random.default_rng(seed)
    camera = ViewCamera.from_fov((1280, 800), (72.0, 49.0))
    T_camera_tcp = default_nominal()
    centre = np.array([0.5, 0.0, 0.0])
    T_base_camera = viewing_poses(rng, centre, 8, 0.5, np.array([0.0, 0.3, -1.0]), 30.0)
    scene = SceneModel(centre, 0.05, camera, T_camera_tcp)
    return scene, T_base_camera, T_base_camera @ T_camera_tcp


def _refined_rms(
    scene: SceneModel, T_base_tcp: np.ndarray, rng: np.random.Generator, stereo: bool
) -> np.ndarray:
    """The RMS errors (rotation deg, centre mm, fx %) of the refinement over ``TRIALS``
    noise draws on the bound's nominal tracks (seed 3), each seen where the bound sees it."""
    camera = scene.camera
    points = nominal_tracks(scene, T_base_tcp, seed=3)
    T_base_camera = scene.camera_poses(T_base_tcp)
    uv = observe(T_base_camera, points, scene.pinhole_camera())
    uv_right = observe(
        T_base_camera @ np.linalg.inv(nominal_T_right_left()), points, scene.pinhole_camera()
    )
    w, h = camera.image_size

    def inside(p: np.ndarray) -> bool:  # as the bound: a point outside the image is not seen
        return bool(0 <= p[0] <= w - 1 and 0 <= p[1] <= h - 1)

    errors = []
    for _ in range(TRIALS):
        noisy = uv + rng.normal(0.0, NOISE_PX, uv.shape)
        noisy_right = uv_right + rng.normal(0.0, NOISE_PX, uv.shape)
        views = []
        for T, v, v_right in zip(T_base_tcp, noisy, noisy_right, strict=True):
            view = {
                "tcp_pose": matrix_to_pose(T),
                "points": {str(j): p.tolist() for j, p in enumerate(v) if inside(p)},
            }
            if stereo:  # the left camera's tracks matched where the right one sees them
                view["points_right"] = {
                    j: v_right[int(j)].tolist() for j in view["points"] if inside(v_right[int(j)])
                }
            views.append(view)
        doc = {
            "format": "motioncal.observations/1",
            "rig": "stereo" if stereo else "mono",
            "image_size": [w, h],
            "views": views,
        }
        res = solve_refine(
            parse_observations(doc), robot_pose_sigma="exact", distortion=BOUND_DISTORTION
        )
        assert res["verdict"] == "ok"
        errors.append(_errors(res, scene.T_camera_tcp, camera.K[0, 0]))
    return np.sqrt(np.mean(np.square(errors), axis=0))


@pytest.mark.parametrize("stereo", [False, True], ids=["mono", "stereo"])
def test_the_bound_predicts_the_refinements_errors(stereo: bool) -> None:
    """The mono bound, and the stereo pair's (two cameras, the right one's intrinsics,
    distortion and T_right_left estimated), against the refinement's errors."""
    scene, _, T_base_tcp = _case(7)
    bound = refinement_bound(T_base_tcp, scene, NOISE_PX, seed=3, stereo=stereo)
    assert bound is not None
    rms = _refined_rms(scene, T_base_tcp, np.random.default_rng(7), stereo)
    predicted = np.array([bound["rotation_deg"], bound["camera_centre_mm"], bound["fx_pct"]])
    ratio = rms / predicted
    # 10 trials estimate an RMS to about +-25 %: within 1.5x of the bound either way
    assert np.all(ratio > 1 / 1.5) and np.all(ratio < 1.5), (rms, predicted)


def test_a_stereo_plan_is_predicted_with_the_stereo_pairs_bound() -> None:
    scene, _, T_base_tcp = _case(7)
    mono = refinement_bound(T_base_tcp, scene, NOISE_PX, seed=3)
    stereo = refinement_bound(T_base_tcp, scene, NOISE_PX, seed=3, stereo=True)
    assert mono is not None and stereo is not None
    # the right camera's views fix the depth in every view: the centre and fx gain most
    assert stereo["camera_centre_mm"] < mono["camera_centre_mm"]
    assert stereo["fx_pct"] < mono["fx_pct"]
    request = PlanRequest(start_pose=START, n_views=5, method="stereo")
    the_plan = plan(request)
    T_planned = np.array([pose_to_matrix(p) for p in the_plan.poses])
    expected = refinement_bound(
        T_planned, setup_for(request).scene, request.noise_px, request.seed, stereo=True
    )
    assert the_plan.predicted["refinement_bound"] == pytest.approx(expected, rel=1e-9)
