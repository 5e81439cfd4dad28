"""The known-target method (solver/target.py): OpenCV's baseline wired the right
way round, motioncal's joint refinement exact on zero-noise data and better
than the two-stage baseline on noisy data."""

from __future__ import annotations

import copy

import numpy as np
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import (
    PinholeCamera,
    random_hand_eye,
    seed000_pinhole_camera,
    seed000_scene,
    simulate,
    viewing_poses,
)
from solver.documents.observations import parse_observations
from solver.target import dlt_camera_matrix, is_planar, opencv_baseline, solve_target

T_BASE_TARGET = np.eye(4)
T_BASE_TARGET[:3, :3] = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
T_BASE_TARGET[:3, 3] = [0.6, 0.0, 0.01]
DIST = np.array([-0.12, 0.05, 0.0008, -0.0006, 0.0])


def _with_target(doc: dict, truth) -> dict:
    """The scene's points, in a target frame, as the document's known target."""
    local = (truth.points_base - T_BASE_TARGET[:3, 3]) @ T_BASE_TARGET[:3, :3]
    doc = copy.deepcopy(doc)
    doc["target"] = {
        "name": "box",
        "points": {t: p.tolist() for t, p in zip(truth.track_ids, local, strict=True)},
    }
    return doc


def _grid_scene(rng: np.random.Generator, camera, noise: float, n_views: int = 10):
    """A 9 x 7 dot grid of 3 cm pitch (a planar target) seen from 10 poses."""
    g = np.array([[c * 0.03, r * 0.03, 0.0] for r in range(7) for c in range(9)])
    pts = g @ T_BASE_TARGET[:3, :3].T + T_BASE_TARGET[:3, 3]
    normal = T_BASE_TARGET[:3, 2]
    T_base_camera = viewing_poses(rng, pts.mean(axis=0), n_views, 0.6, -normal, spread_deg=30)
    doc, truth = simulate(rng, pts, T_base_camera, random_hand_eye(rng), camera, noise)
    points = {t: p.tolist() for t, p in zip(truth.track_ids, g, strict=True)}
    doc["target"] = {"name": "grid", "points": points}
    return doc, truth


def _errors(R, t, truth) -> tuple[float, float]:
    rot = np.degrees(Rotation.from_matrix(np.array(R) @ truth.R_camera_tcp.T).magnitude())
    return float(rot), float(np.linalg.norm(np.array(t) - truth.T_camera_tcp[:3, 3]))


def test_opencv_baseline_is_exact_with_the_true_camera_and_inverted_right() -> None:
    rng = np.random.default_rng(0)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera())
    base = opencv_baseline(parse_observations(_with_target(doc, truth)), K=truth.camera.K)
    assert set(base.hand_eye) == {"tsai", "park", "horaud", "andreff", "daniilidis"}
    for name, T in base.hand_eye.items():
        rot, tr = _errors(T[:3, :3], T[:3, 3], truth)
        assert rot < 1e-6 and tr < 1e-8, name
        assert np.max(np.abs(base.T_base_target[name] - T_BASE_TARGET)) < 1e-8


def test_zero_noise_box_target_is_exact() -> None:
    rng = np.random.default_rng(1)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera())
    res = solve_target(parse_observations(_with_target(doc, truth)))
    assert res["verdict"] == "ok" and res["method"] == "target"
    rot, tr = _errors(res["hand_eye"]["R_camera_tcp"], res["hand_eye"]["t_camera_tcp"], truth)
    assert rot < 1e-9 and tr < 1e-11
    assert np.max(np.abs(np.array(res["intrinsics"]["K"]) - truth.camera.K)) < 1e-7
    pose = res["target_pose"]
    assert np.max(np.abs(np.array(pose["t_base_target"]) - T_BASE_TARGET[:3, 3])) < 1e-11
    assert set(res["baseline"]["hand_eye"]) == {"tsai", "park", "horaud", "andreff", "daniilidis"}


def test_zero_noise_planar_grid_with_distortion_is_exact() -> None:
    rng = np.random.default_rng(2)
    camera = PinholeCamera(seed000_pinhole_camera().K, DIST)
    doc, truth = _grid_scene(rng, camera, 0.0)
    obs = parse_observations(doc)
    assert is_planar(np.array(list(obs.target.points.values())))
    res = solve_target(obs)
    assert res["verdict"] == "ok"
    assert res["diagnostics"]["distortion_selection"]["model"] == "full"
    rot, tr = _errors(res["hand_eye"]["R_camera_tcp"], res["hand_eye"]["t_camera_tcp"], truth)
    assert rot < 1e-9 and tr < 1e-11
    assert np.max(np.abs(np.array(res["intrinsics"]["dist"]) - DIST)) < 1e-9


def test_joint_refinement_beats_the_two_stage_baseline_on_noisy_grids() -> None:
    """Monte Carlo, 0.5 px, a planar grid with distortion: motioncal's target
    method against OpenCV's calibrateCamera + calibrateHandEye (best of five)."""
    camera = PinholeCamera(seed000_pinhole_camera().K, DIST)
    ours, theirs, calibrated = [], [], []
    for trial in range(6):
        doc, truth = _grid_scene(np.random.default_rng(20 + trial), camera, 0.5)
        res = solve_target(parse_observations(doc))
        assert res["verdict"] == "ok"
        rot, _ = _errors(res["hand_eye"]["R_camera_tcp"], res["hand_eye"]["t_camera_tcp"], truth)
        ours.append(rot)
        calibrated.append(rot / res["hand_eye"]["uncertainty"]["rotation_deg"])
        theirs.append(
            min(
                _errors(h["R_camera_tcp"], h["t_camera_tcp"], truth)[0]
                for h in res["baseline"]["hand_eye"].values()
            )
        )
    assert np.median(ours) < np.median(theirs)
    assert 0.3 < np.median(calibrated) < 1.6


def test_dlt_recovers_the_camera_of_a_3d_target() -> None:
    rng = np.random.default_rng(3)
    K = seed000_pinhole_camera().K
    X = rng.uniform(-0.1, 0.1, (20, 3)) + np.array([0.0, 0.0, 0.6])
    uv = X[:, :2] / X[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    assert np.max(np.abs(dlt_camera_matrix(X, uv) - K)) < 1e-6


def test_without_a_target_the_method_says_what_is_missing() -> None:
    rng = np.random.default_rng(4)
    doc, _ = seed000_scene(rng, camera=seed000_pinhole_camera())
    res = solve_target(parse_observations(doc))
    assert res["verdict"] == "missing_prior" and res["diagnostics"]["missing"] == "target"
    assert res["hand_eye"] is None


def test_where_opencv_fails_the_target_method_starts_from_the_closed_form() -> None:
    """calibrateCamera cannot calibrate from seed 000's 5 cm box at 2 px (its
    answers reproject hundreds of pixels off through the robot poses): the
    target method starts from the target-free closed form instead and converges."""
    rng = np.random.default_rng(18)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=2.0)
    points = {t: p.tolist() for t, p in zip(truth.track_ids, truth.points_base, strict=True)}
    doc["target"] = {"name": "box, target frame = base frame", "points": points}
    res = solve_target(parse_observations(doc), distortion="none")
    assert res["verdict"] == "ok"
    assert res["baseline"]["start"].startswith("target-free closed form")
    rot, _ = _errors(res["hand_eye"]["R_camera_tcp"], res["hand_eye"]["t_camera_tcp"], truth)
    assert rot < 4 * res["hand_eye"]["uncertainty"]["rotation_deg"]
    opencv_best = min(
        _errors(h["R_camera_tcp"], h["t_camera_tcp"], truth)[0]
        for h in res["baseline"]["hand_eye"].values()
    )
    assert opencv_best > 10.0
