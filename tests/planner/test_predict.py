"""The plan's prediction of the refinement's own accuracy (planner/bound.py,
refinement_bound): the Cramér-Rao bound of the bundle adjustment on the planned
poses, against the refinement's errors on the same nominal scene (with the lens
distortion the bound estimates)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from planner.bound import nominal_tracks, refinement_bound
from planner.margins import BOUND_DISTORTION
from planner.predict import SceneModel, observe
from planner.views import ViewCamera
from sim_backend.camera import default_nominal
from sim_backend.synthetic import viewing_poses
from solver.documents.observations import parse_observations
from solver.poses import matrix_to_pose
from solver.refine import solve_refine

NOISE_PX = 0.5
TRIALS = 10


def _errors(result, T_camera_tcp: np.ndarray, fx: float) -> tuple[float, float, float]:
    R = np.asarray(result["hand_eye"]["R_camera_tcp"])
    t = np.asarray(result["hand_eye"]["t_camera_tcp"])
    rot = np.degrees(Rotation.from_matrix(R @ T_camera_tcp[:3, :3].T).magnitude())
    centre = -R.T @ t + T_camera_tcp[:3, :3].T @ T_camera_tcp[:3, 3]
    return rot, 1000 * float(np.linalg.norm(centre)), 100 * (result["intrinsics"]["fx"] / fx - 1)


def test_the_bound_predicts_the_refinements_errors() -> None:
    rng = np.random.default_rng(7)
    camera = ViewCamera.from_fov((1280, 800), (72.0, 49.0))
    T_camera_tcp = default_nominal()
    centre = np.array([0.5, 0.0, 0.0])
    T_base_camera = viewing_poses(rng, centre, 8, 0.5, np.array([0.0, 0.3, -1.0]), 30.0)
    scene = SceneModel(centre, 0.05, camera, T_camera_tcp)
    T_base_tcp = T_base_camera @ T_camera_tcp
    bound = refinement_bound(T_base_tcp, scene, NOISE_PX, seed=3)
    assert bound is not None
    points = nominal_tracks(scene, T_base_tcp, seed=3)
    uv = observe(T_base_camera, points, scene.pinhole_camera())
    errors = []
    w, h = camera.image_size

    def inside(p: np.ndarray) -> bool:  # as the bound: a point outside the image is not seen
        return bool(0 <= p[0] <= w - 1 and 0 <= p[1] <= h - 1)

    for _ in range(TRIALS):
        noisy = uv + rng.normal(0.0, NOISE_PX, uv.shape)
        doc = {
            "format": "motioncal.observations/1",
            "rig": "mono",
            "image_size": [1280, 800],
            "views": [
                {
                    "tcp_pose": matrix_to_pose(T),
                    "points": {str(j): p.tolist() for j, p in enumerate(v) if inside(p)},
                }
                for T, v in zip(T_base_tcp, noisy, strict=True)
            ],
        }
        res = solve_refine(
            parse_observations(doc), robot_pose_sigma="exact", distortion=BOUND_DISTORTION
        )
        assert res["verdict"] == "ok"
        errors.append(_errors(res, T_camera_tcp, camera.K[0, 0]))
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    predicted = np.array([bound["rotation_deg"], bound["camera_centre_mm"], bound["fx_pct"]])
    ratio = rms / predicted
    # 10 trials estimate an RMS to about +-25 %: within 1.5x of the bound either way
    assert np.all(ratio > 1 / 1.5) and np.all(ratio < 1.5), (rms, predicted)
