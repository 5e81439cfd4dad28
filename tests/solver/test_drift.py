"""solver.drift on a synthetic stereo rig (no rendering): the right camera's own drift.

The stereo cell of tests/solver/test_verification.py (its helpers imported: pytest puts
this directory on the path): a calibration whose covariance is rebuilt from both
cameras' views, re-checked at new poses with both cameras' points."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_verification import SIGMA_PX, _estimate, _observe, _poses, _stereo, make_cell

import solver.drift
from solver.drift import RIGHT_DRIFT_BLOCKS, drift_estimate
from solver.poses import pose_to_matrix
from solver.verification import HAND_EYE_TERMS, CalibratedModel, _covariance, predict_view


def _both(truth: CalibratedModel, poses, rng, noise: float) -> list:
    """Both cameras' views of ``truth`` at ``poses`` with pixel noise."""
    ids = np.arange(len(truth.point_ids))
    out = []
    for pose in poses:
        seen = []
        for camera in ("left", "right"):
            uv = predict_view(truth, pose, ids, camera).uv
            uv = uv + rng.normal(0, noise, uv.shape)
            seen.append({t: tuple(p) for t, p in zip(truth.point_ids, uv, strict=True)})
        out.append((pose, *seen))
    return out


@pytest.fixture(scope="module")
def rig() -> CalibratedModel:
    cell = make_cell()
    model = _stereo(cell["model"])
    exact = _both(model, [v[0] for v in cell["views"]], np.random.default_rng(0), 0.0)
    model.covariance = _covariance(model, exact)
    return model


def test_a_still_rig_reports_the_right_cameras_parameters_and_no_drift(rig) -> None:
    rng = np.random.default_rng(41)
    new_poses = _poses(np.random.default_rng(8), 5)[1:]
    still = drift_estimate(rig, _both(rig, new_poses, rng, SIGMA_PX))
    assert still["verdict"] == "no_drift", still["tests"]
    assert still["cameras"] == ["left", "right"]
    names = [p["name"] for p in still["parameters"]]
    right_names = [f"right.{t}" for t in rig.right.intrinsic_terms]
    assert names[-10:] == right_names + [f"right_left.{t}" for t in HAND_EYE_TERMS]
    assert set(RIGHT_DRIFT_BLOCKS) <= set(still["tests"])
    by_name = {p["name"]: p for p in still["parameters"]}
    assert by_name["right.fx"]["stored"] == pytest.approx(rig.right.K[0, 0])
    # the change's 1-sigma includes the stored calibration's own
    stored = np.sqrt(np.diag(rig.covariance))[-10:]
    recheck = np.array([p["sigma"] for p in still["parameters"][-10:]])
    assert np.all(recheck >= stored * (1 - 1e-9))
    change = still["right_left_change"]
    assert change["frame"] == "right camera"
    sd = [by_name[f"right_left.t{a}"]["sigma"] * 1e3 for a in "xyz"]
    np.testing.assert_allclose(change["sigma_translation_mm_xyz"], sd, rtol=1e-9)


def test_a_shifted_t_right_left_is_found_and_measured(rig) -> None:
    """``T_right_left`` moved by 4 of the re-check's 1-sigma along x (the left camera and
    the hand-eye as they were): drift, in the ``right_left_translation`` block, and the
    estimated change within 3 sigma of the true one."""
    new_poses = _poses(np.random.default_rng(8), 5)[1:]
    still = drift_estimate(rig, _both(rig, new_poses, np.random.default_rng(42), SIGMA_PX))
    sigma = next(p["sigma"] for p in still["parameters"] if p["name"] == "right_left.tx")
    shift = np.array([4 * sigma, 0.0, 0.0])
    moved_rig = dataclasses.replace(rig.right, t_right_left=rig.right.t_right_left + shift)
    truth = dataclasses.replace(rig, right=moved_rig)
    moved = drift_estimate(rig, _both(truth, new_poses, np.random.default_rng(43), SIGMA_PX))
    assert moved["verdict"] == "drift"
    assert moved["tests"]["right_left_translation"]["significant"], moved["tests"]
    assert not moved["tests"]["hand_eye_translation"]["significant"]
    tx = next(p for p in moved["parameters"] if p["name"] == "right_left.tx")
    assert abs(tx["change"] - shift[0]) < 3 * tx["sigma"]
    assert moved["right_left_change"]["translation_mm_xyz"][0] == pytest.approx(1e3 * tx["change"])


def test_left_only_views_report_the_left_camera_only(rig) -> None:
    new_poses = _poses(np.random.default_rng(8), 5)[1:]
    views = [(p, left) for p, left, _ in _both(rig, new_poses, np.random.default_rng(44), SIGMA_PX)]
    report = drift_estimate(rig, views)
    assert report["cameras"] == ["left"] and "right_left_change" not in report
    assert not any(p["name"].startswith("right") for p in report["parameters"])
    assert set(report["tests"]) == {"intrinsics", "hand_eye_rotation", "hand_eye_translation"}


def _jittered(poses, rng, mm: float, deg: float) -> list:
    """``poses`` with a random error of ``mm`` and ``deg`` (1-sigma per axis) each: what
    the arm reports when it is not quite where it says."""
    from scipy.spatial.transform import Rotation

    out = []
    for pose in poses:
        T = pose_to_matrix(pose)
        T[:3, :3] = Rotation.from_rotvec(np.radians(rng.normal(0, deg, 3))).as_matrix() @ T[:3, :3]
        T[:3, 3] += rng.normal(0, mm * 1e-3, 3)
        out.append([*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_rotvec()])
    return out


def test_the_new_views_own_pose_errors_are_carried_not_called_drift(monkeypatch) -> None:
    """Re-check views whose reported poses are off (0.02 mm, 0.002 deg per axis, the
    model's poses exact; the truth drawn from the stored calibration's own uncertainty):
    the pose-like part of their residuals is estimated as a variance component and
    carried, so a still camera is not called drifted, where the model's noise alone
    flags most; views that fit as the model says keep its answer (no excess estimated)."""
    model = make_cell()["model"]
    new_poses = _poses(np.random.default_rng(4), 5)[1:]
    rng = np.random.default_rng(51)
    carried = plain = found = 0
    trials = 20
    for _ in range(trials):
        truth = _estimate(model, rng)
        seen = _observe(model, new_poses, rng, SIGMA_PX, truth=truth)  # the true poses
        views = [
            (p, pts)
            for p, (_, pts) in zip(_jittered(new_poses, rng, 0.02, 0.002), seen, strict=True)
        ]
        report = drift_estimate(model, views)
        found += report["view_pose_excess"] > 0
        carried += report["verdict"] == "drift"
        with monkeypatch.context() as m:
            m.setattr(solver.drift, "VIEW_POSE_ROUNDS", 0)
            plain += drift_estimate(model, views)["verdict"] == "drift"
    assert found >= trials - 2 and carried <= 1 and plain >= trials // 2, (found, carried, plain)
    exact = _observe(model, new_poses, np.random.default_rng(52), SIGMA_PX)
    report = drift_estimate(model, exact)
    assert report["view_pose_excess"] == 0.0
    with monkeypatch.context() as m:
        m.setattr(solver.drift, "VIEW_POSE_ROUNDS", 0)
        assert drift_estimate(model, exact)["tests"] == report["tests"]


def _shared_views(model: CalibratedModel, truth: CalibratedModel, poses, rng, shared: float):
    """Views of ``truth`` with the tracking noise ``sigma^2 I`` plus ``shared sigma^2 P_v``
    along each view's rigid-motion directions (the error shared by a view's tracks)."""
    ids = np.arange(len(truth.point_ids))
    out = []
    for pose in poses:
        pred = predict_view(truth, pose, ids)
        basis = np.linalg.qr(pred.d_pose)[0]
        sigma = model.sigma_px
        e = rng.normal(0, sigma, len(basis)) + np.sqrt(shared) * sigma * basis @ rng.normal(size=6)
        uv = pred.uv + e.reshape(-1, 2)
        out.append((pose, {t: tuple(p) for t, p in zip(truth.point_ids, uv, strict=True)}))
    return out


def _excess_and_p(model: CalibratedModel, shared: float, trials: int, seed: int) -> tuple:
    """``view_pose_excess`` and the blocks' p-values over ``trials`` re-checks of 4 new
    views whose data carry ``shared`` (the truth drawn from the stored covariance)."""
    rng = np.random.default_rng(seed)
    excess, p = [], []
    for _ in range(trials):
        poses = _poses(rng, 5)[1:]
        views = _shared_views(model, _estimate(model, rng), poses, rng, shared)
        report = drift_estimate(model, views)
        excess.append(report["view_pose_excess"])
        p += [t["p_value"] for t in report["tests"].values()]
    return np.array(excess), np.array(p)


def test_the_calibrations_shared_error_is_counted_once() -> None:
    """A model carrying the calibration's shared per-view error (``kappa`` 3) and data with
    exactly that noise: the views' pose excess is ~0 (it was 1.1-3.6, mean 2.3, when the
    fit's pose-like residuals were measured against ``sigma^2`` alone and ``kappa^2``
    added on top of the ``(kappa - 1) sigma^2 P_v`` already in the noise); data with 3
    more (``kappa - 1 + 3``) give the 3 beyond what the model carries."""
    model = dataclasses.replace(make_cell()["model"], view_excess=3.0)
    matched, p = _excess_and_p(model, 2.0, 30, 61)
    assert np.mean(matched) < 0.3 and np.median(matched) == 0.0, matched
    assert 0.3 < np.median(p) < 0.7 and np.mean(p < 0.05) < 0.15
    more, _ = _excess_and_p(model, 5.0, 30, 62)
    assert np.all(more[more > 0] > 0.5) and np.mean(more > 0) > 0.8
    assert 1.8 < np.median(more) < 4.5, np.sort(more)


def test_a_fixed_camera_moved_three_sigma_is_found_at_the_tests_power() -> None:
    """The drift statistic's calibration on a refined eye-to-hand calibration whose model
    carries a shared per-view error (``kappa`` 3) and data that match it, the truth drawn
    from the stored covariance (bench/drift.py ``--synthetic`` is the 500-trial run): the
    still runs' p-values spread as uniform ones, and a camera moved in the cell by 3 of
    the still run's 1-sigma along each axis of its translation's uncertainty ellipsoid
    (non-centrality 27) is found in the translation block at about the power of its test,
    ``chi2(3)`` at 1 % / 3: ``ncx2(3, 27)`` 0.958."""
    from sim_backend.fixed_cell import fixed_scene, fixed_viewing_tcp_poses
    from sim_backend.synthetic import seed000_pinhole_camera
    from solver.documents.observations import parse_observations
    from solver.drift import _pose_jacobian
    from solver.methods import solve
    from solver.poses import matrix_to_pose
    from solver.verification import calibrated_model, shifted

    rng = np.random.default_rng(11)
    doc, cell = fixed_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.2)
    model = dataclasses.replace(calibrated_model(solve(parse_observations(doc), "refine")))
    model.view_excess = 3.0
    ni, centre = len(model.intrinsic_terms), cell.points_tcp.mean(axis=0)
    trials, p, alarms, found = 20, [], 0, 0
    for _ in range(trials):
        truth = _estimate(model, rng)
        poses = [
            matrix_to_pose(T) for T in fixed_viewing_tcp_poses(rng, cell.T_base_camera, centre, 4)
        ]
        state = rng.bit_generator.state
        still = drift_estimate(model, _shared_views(model, truth, poses, rng, 2.0))
        p.append(still["tests"]["hand_eye_translation"]["p_value"])
        alarms += still["verdict"] == "drift"
        variances, axes = np.linalg.eigh(
            np.array(still["mount_position_change_mm"]["covariance_mm2"]) * 1e-6
        )
        s = axes @ (3.0 * np.sqrt(variances) * rng.choice([-1.0, 1.0], 3))
        step = np.zeros(len(model.covariance))
        step[ni : ni + 6] = np.linalg.solve(_pose_jacobian(model), np.r_[np.zeros(3), s])
        rng.bit_generator.state = state  # the same noise as the still run
        moved = drift_estimate(model, _shared_views(model, shifted(truth, step), poses, rng, 2.0))
        found += moved["tests"]["hand_eye_translation"]["significant"]
    assert 0.25 < np.median(p) < 0.75 and np.mean(np.array(p) < 0.1) <= 0.25, np.sort(p)
    assert alarms <= 2 and found >= 16, (alarms, found)
