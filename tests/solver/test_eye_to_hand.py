"""Eye-to-hand (solver/eye_to_hand.py): the eye-in-hand solvers through the role swap,
checked against the fixed cell's own model (sim_backend/fixed_cell.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.fixed_cell import FixedGroundTruth, fixed_scene
from sim_backend.synthetic import seed000_pinhole_camera
from solver.documents.observations import (
    ObservationError,
    observations_to_document,
    parse_observations,
)
from solver.documents.result import decode_result
from solver.eye_to_hand import inverse_covariance, swapped_observations
from solver.methods import solve


def _rot_deg(R: np.ndarray, R_true: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R @ R_true.T).magnitude()))


def _errors(result: dict, truth: FixedGroundTruth) -> dict[str, float]:
    """Rotation (deg) and translation (m) errors of both directions, point RMS (m)."""
    cb, bc = result["camera_base"], result["base_camera"]
    T_cb = truth.T_camera_base
    ids = list(result["points_tcp"])
    est = np.array([result["points_tcp"][i] for i in ids])
    true = truth.points_tcp[[truth.track_ids.index(i) for i in ids]]
    return {
        "rot_cb": _rot_deg(np.array(cb["R_camera_base"]), T_cb[:3, :3]),
        "rot_bc": _rot_deg(np.array(bc["R_base_camera"]), truth.T_base_camera[:3, :3]),
        "t_cb": float(np.linalg.norm(np.array(cb["t_camera_base"]) - T_cb[:3, 3])),
        "t_bc": float(np.linalg.norm(np.array(bc["t_base_camera"]) - truth.T_base_camera[:3, 3])),
        "points": float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1)))),
    }


def test_mount_defaults_to_hand_and_round_trips() -> None:
    doc, _ = fixed_scene(np.random.default_rng(0), n_views=4, n_points=20)
    obs = parse_observations(doc)
    assert obs.mount == "fixed"
    assert observations_to_document(obs)["mount"] == "fixed"
    del doc["mount"]
    hand = parse_observations(doc)
    assert hand.mount == "hand" and "mount" not in observations_to_document(hand)
    doc["mount"] = "ceiling"
    with pytest.raises(ObservationError, match=r"^mount: expected one of \['hand', 'fixed'\]"):
        parse_observations(doc)


def test_swap_inverts_every_pose() -> None:
    doc, truth = fixed_scene(np.random.default_rng(1), n_views=5, n_points=20)
    swapped = swapped_observations(parse_observations(doc))
    assert swapped.mount == "hand"
    for view, T in zip(swapped.views, truth.T_base_tcp, strict=True):
        assert np.allclose(view.T_base_tcp @ T, np.eye(4), atol=1e-12)


def test_zero_noise_affine_on_an_affine_camera_is_exact() -> None:
    doc, truth = fixed_scene(np.random.default_rng(2))
    result = solve(parse_observations(doc), "affine")
    assert result["verdict"] == "ok" and result["mount"] == "fixed"
    assert result["hand_eye"] is None
    assert (
        _rot_deg(np.array(result["camera_base"]["R_camera_base"]), truth.T_camera_base[:3, :3])
        < 1e-9
    )
    # seed 000 reconstructs the scene in metres: here the carried box, in the TCP frame
    ids = list(result["points_tcp"])
    est = np.array([result["points_tcp"][i] for i in ids])
    true = truth.points_tcp[[truth.track_ids.index(i) for i in ids]]
    assert np.max(np.abs(est - true)) < 1e-9


def test_zero_noise_refine_is_exact_in_both_directions() -> None:
    doc, truth = fixed_scene(np.random.default_rng(3), camera=seed000_pinhole_camera())
    result = solve(parse_observations(doc), "refine")
    assert result["verdict"] == "ok" and result["mount"] == "fixed"
    err = _errors(result, truth)
    assert err["rot_cb"] < 1e-9 and err["rot_bc"] < 1e-9
    assert err["t_cb"] < 1e-9 and err["t_bc"] < 1e-9 and err["points"] < 1e-9
    assert np.max(np.abs(np.array(result["intrinsics"]["K"]) - truth.camera.K)) < 1e-7
    est = decode_result(result)
    assert est.mount == "fixed" and est.hand_eye is None
    assert est.base_camera is not None and est.camera_base is not None
    assert "camera_poses_tcp" in result["diagnostics"]
    poses = np.array(result["diagnostics"]["tcp_poses"])
    assert np.allclose(poses, [v["tcp_pose"] for v in doc["views"]])


def test_inverse_covariance_matches_a_numerical_jacobian() -> None:
    rng = np.random.default_rng(4)
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.normal(0, 0.5, 3)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-6

    def inverse_params(d: np.ndarray) -> np.ndarray:
        Rp = Rotation.from_rotvec(d[:3]).as_matrix() @ R
        tp = t + d[3:]
        R_inv, t_inv = Rp.T, -Rp.T @ tp
        w = Rotation.from_matrix(R_inv @ R).as_rotvec()  # R_inv = exp([w]x) R^T
        return np.concatenate([w, t_inv - (-R.T @ t)])

    eps = 1e-7
    J = np.column_stack(
        [(inverse_params(e * eps) - inverse_params(-e * eps)) / (2 * eps) for e in np.eye(6)]
    )
    assert np.allclose(inverse_covariance(R, t, cov), J @ cov @ J.T, rtol=1e-6, atol=1e-14)


def test_noisy_refine_attains_its_uncertainty() -> None:
    """Monte Carlo at 0.5 px (poses exact): the errors of T_camera_base and of
    T_base_camera match their reported 1-sigma, like the eye-in-hand path."""
    doc0, truth = fixed_scene(np.random.default_rng(10), camera=seed000_pinhole_camera())
    ratios: dict[str, list[float]] = {"rot_cb": [], "t_cb": [], "rot_bc": [], "t_bc": []}
    for trial in range(8):
        rng = np.random.default_rng(100 + trial)
        doc = {**doc0, "views": []}
        for view in doc0["views"]:
            pts = {
                k: [u + rng.normal(0, 0.5), v + rng.normal(0, 0.5)]
                for k, (u, v) in view["points"].items()
            }
            doc["views"].append({"tcp_pose": view["tcp_pose"], "points": pts})
        res = solve(parse_observations(doc), "refine", distortion="none", robot_pose_sigma=None)
        assert res["verdict"] == "ok"
        err = _errors(res, truth)
        ucb, ubc = res["camera_base"]["uncertainty"], res["base_camera"]["uncertainty"]
        ratios["rot_cb"].append(err["rot_cb"] / ucb["rotation_deg"])
        ratios["t_cb"].append(err["t_cb"] / ucb["translation_m"])
        ratios["rot_bc"].append(err["rot_bc"] / ubc["rotation_deg"])
        ratios["t_bc"].append(err["t_bc"] / ubc["translation_m"])
    # |error| / (RMS 1-sigma) of a 3-D Gaussian has median ~0.89
    for name, r in ratios.items():
        assert 0.4 < np.median(r) < 1.5, (name, r)
    # the rotation's 1-sigma is the same angle both ways round
    assert ubc["rotation_deg"] == pytest.approx(ucb["rotation_deg"], rel=1e-9)
