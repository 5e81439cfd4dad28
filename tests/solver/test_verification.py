"""solver.verification on a synthetic calibration (no rendering): the prediction and its
derivatives, the rebuilt covariance, the false-alarm rate and the power of both checks;
a camera fixed in the cell (eye-to-hand) predicted, verified and drift-checked."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from sim_backend.camera import default_T_camera_tcp
from sim_backend.fixed_cell import fixed_scene, fixed_viewing_tcp_poses, observe_fixed
from sim_backend.synthetic import seed000_pinhole_camera
from solver.camera_model import camera_matrix, project
from solver.documents.observations import parse_observations
from solver.drift import drift_estimate
from solver.methods import solve
from solver.poses import pose_to_matrix
from solver.verification import (
    FALSE_ALARM_RATE,
    HAND_EYE_TERMS,
    CalibratedModel,
    RightCamera,
    VerificationError,
    _covariance,
    calibrated_model,
    perturbed_result,
    predict_view,
    shifted,
    verify_views,
)

SIGMA_PX = 0.05
START = [0.4, -0.1, 0.5, np.pi, 0.0, 0.0]


def _poses(rng: np.random.Generator, n: int) -> list[list[float]]:
    """Views around the start: a few degrees of rotation about every axis, a few cm."""
    out = [list(START)]
    for _ in range(n - 1):
        T = pose_to_matrix(START)
        from scipy.spatial.transform import Rotation

        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.25, 3)).as_matrix()
        T[:3, 3] += rng.normal(0, 0.04, 3)
        rotvec = Rotation.from_matrix(T[:3, :3]).as_rotvec()
        out.append([*T[:3, 3], *rotvec])
    return out


@pytest.fixture(scope="module")
def cell() -> dict:
    return make_cell()


def make_cell() -> dict:
    """A true calibration, its calibration views (exact projections) and the model of
    an estimate whose covariance is rebuilt from those views."""
    rng = np.random.default_rng(7)
    T_ct = default_T_camera_tcp()
    K = camera_matrix(880.0, 882.0, 640.0, 400.0)
    dist = np.array([-0.03, 0.01, 0.0, 0.0, 0.0])
    # points 0.45-0.55 m in front of the camera at the start, in the TCP frame of view 1
    x_cam = np.column_stack([rng.uniform(-0.12, 0.12, (40, 2)), rng.uniform(0.45, 0.55, 40)])
    T_tc = np.linalg.inv(T_ct)
    X = x_cam @ T_tc[:3, :3].T + T_tc[:3, 3]
    ids = [str(i) for i in range(len(X))]
    model = CalibratedModel(
        K=K, dist=dist, R_camera_tcp=T_ct[:3, :3], t_camera_tcp=T_ct[:3, 3],
        T_base_tcp1=pose_to_matrix(START), point_ids=ids, points=X, sigma_px=SIGMA_PX,
        intrinsic_terms=["fx", "fy", "cx", "cy"], covariance=np.zeros((0, 0)),
        pose_sigma=(0.0, 0.0),
    )  # fmt: skip
    views = []
    for pose in _poses(rng, 8):
        pred = predict_view(model, pose, np.arange(len(ids)))
        views.append((pose, {t: tuple(uv) for t, uv in zip(ids, pred.uv, strict=True)}))
    model.covariance = _covariance(model, views)
    return {"model": model, "views": views, "rng": rng}


def _observe(model: CalibratedModel, poses, rng, noise: float, truth=None):
    """The views a (possibly different) true cell gives at ``poses``, with pixel noise."""
    truth = truth or model
    out = []
    for pose in poses:
        pred = predict_view(truth, pose, np.arange(len(truth.point_ids)))
        uv = pred.uv + rng.normal(0, noise, pred.uv.shape)
        out.append((pose, {t: tuple(p) for t, p in zip(truth.point_ids, uv, strict=True)}))
    return out


def _estimate(model: CalibratedModel, rng) -> CalibratedModel:
    """A calibration drawn from the model's own uncertainty: what a solver would return."""
    return shifted(
        model, np.linalg.cholesky(model.covariance) @ rng.normal(size=len(model.covariance))
    )


def test_prediction_is_opencv_projection_and_its_jacobian_is_right(cell) -> None:
    model = cell["model"]
    pose = cell["views"][3][0]
    idx = np.arange(5)
    pred = predict_view(model, pose, idx)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = model.R_camera_tcp, model.t_camera_tcp
    T_cam_tcp1 = T @ np.linalg.inv(pose_to_matrix(pose)) @ model.T_base_tcp1
    x = model.points[idx] @ T_cam_tcp1[:3, :3].T + T_cam_tcp1[:3, 3]
    np.testing.assert_allclose(pred.uv, project(x, model.K, model.dist), atol=1e-9)
    # hand-eye columns against central differences
    from scipy.spatial.transform import Rotation

    h = 1e-6
    for j in range(6):
        step = np.zeros(6)
        step[j] = h
        uv = []
        for s in (1, -1):
            R = Rotation.from_rotvec(s * step[:3]).as_matrix() @ model.R_camera_tcp
            moved = dataclasses.replace(
                model, R_camera_tcp=R, t_camera_tcp=model.t_camera_tcp + s * step[3:]
            )
            uv.append(predict_view(moved, pose, idx).uv.ravel())
        numeric = (uv[0] - uv[1]) / (2 * h)
        np.testing.assert_allclose(pred.d_camera[:, 4 + j], numeric, rtol=1e-4, atol=1e-4)


def test_right_calibrations_pass_at_the_stated_rate_and_the_statistic_is_chi2(cell) -> None:
    model, rng = cell["model"], np.random.default_rng(11)
    new_poses = _poses(np.random.default_rng(3), 4)[1:]
    flagged, stats, dofs = 0, [], []
    trials = 60
    for _ in range(trials):
        estimate = _estimate(model, rng)
        report = verify_views(estimate, _observe(model, new_poses, rng, SIGMA_PX, truth=model))
        flagged += not report["passed"]
        stats.append(report["tests"]["residual"]["chi2"])
        dofs.append(report["tests"]["residual"]["dof"])
    # mean of a chi2(n) is n: the propagated covariance is the right one (to 5 %)
    assert np.mean(stats) == pytest.approx(np.mean(dofs), rel=0.05)
    # at 1 % per check, 60 checks flag more than 3 with probability 0.3 %
    assert flagged <= 3
    assert FALSE_ALARM_RATE == 0.01


def test_a_hand_eye_three_sigma_off_is_flagged(cell) -> None:
    model, rng = cell["model"], np.random.default_rng(5)
    new_poses = _poses(np.random.default_rng(3), 4)[1:]
    views = _observe(model, new_poses, rng, SIGMA_PX)
    sigma = np.sqrt(np.diag(model.covariance))[4:10]
    from scipy.spatial.transform import Rotation

    for signs in ([1] * 6, [-1, 1, -1, 1, -1, 1], [1, 1, -1, -1, 1, -1]):
        step = 3 * sigma * np.array(signs)  # 3 sigma in every component
        wrong = dataclasses.replace(
            model,
            R_camera_tcp=Rotation.from_rotvec(step[:3]).as_matrix() @ model.R_camera_tcp,
            t_camera_tcp=model.t_camera_tcp + step[3:],
        )
        report = verify_views(wrong, views)
        assert not report["passed"], signs
        assert report["tests"]["pose"]["p_value"] < FALSE_ALARM_RATE / 2


def test_drift_estimate_finds_a_moved_camera_and_its_sigma_covers_the_stored_one(cell) -> None:
    model, rng = cell["model"], np.random.default_rng(9)
    new_poses = _poses(np.random.default_rng(4), 5)[1:]
    still = drift_estimate(model, _observe(model, new_poses, rng, SIGMA_PX))
    assert still["verdict"] == "no_drift"
    stored_sigma = np.sqrt(np.diag(model.covariance))[: model.n_camera]
    recheck_sigma = np.array([p["sigma"] for p in still["parameters"]])
    assert np.all(recheck_sigma >= stored_sigma * (1 - 1e-9))
    # the true translation moved by 4 x the re-check's 1-sigma along x (camera frame)
    shift = np.zeros(3)
    shift[0] = 4 * recheck_sigma[7]
    moved_truth = dataclasses.replace(model, t_camera_tcp=model.t_camera_tcp + shift)
    moved = drift_estimate(model, _observe(model, new_poses, rng, SIGMA_PX, truth=moved_truth))
    assert moved["verdict"] == "drift"
    assert moved["tests"]["hand_eye_translation"]["significant"]
    tx = next(p for p in moved["parameters"] if p["name"] == "hand_eye.tx")
    assert abs(tx["change"] - shift[0]) < 3 * tx["sigma"]
    assert chi2.sf(moved["tests"]["hand_eye_translation"]["chi2"], 3) < FALSE_ALARM_RATE / 3


def test_only_a_refined_calibration_with_a_camera_pose_is_checked() -> None:
    with pytest.raises(VerificationError, match="refined one"):
        calibrated_model({"verdict": "ok", "method": "affine"})
    with pytest.raises(VerificationError, match="refined one"):
        calibrated_model({"verdict": "degenerate_motion", "method": "refine"})
    with pytest.raises(VerificationError, match="mount 'fixed': camera_base"):
        calibrated_model({"verdict": "ok", "method": "refine", "mount": "fixed", "hand_eye": {}})
    with pytest.raises(VerificationError, match="mount 'hand': hand_eye"):
        calibrated_model({"verdict": "ok", "method": "refine", "hand_eye": {"R_camera_tcp": 1}})


# --------------------------------------------------------------------------- a fixed camera


def _fixed_views(rng, truth, n: int, noise: float) -> list:
    """``n`` new views of the fixed cell's truth: the carried scene at new poses."""
    centre = truth.points_tcp.mean(axis=0)
    poses = fixed_viewing_tcp_poses(rng, truth.T_base_camera, centre, n)
    doc, _ = observe_fixed(rng, truth.points_tcp, poses, truth.T_base_camera, truth.camera, noise)
    return [(v["tcp_pose"], {t: tuple(uv) for t, uv in v["points"].items()}) for v in doc["views"]]


@pytest.fixture(scope="module")
def fixed_cell() -> dict:
    """An eye-to-hand calibration (refined, 12 views at 0.2 px) and its truth."""
    rng = np.random.default_rng(11)
    doc, truth = fixed_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.2)
    result = solve(parse_observations(doc), "refine")
    assert result["verdict"] == "ok" and result["mount"] == "fixed"
    return {"result": result, "truth": truth, "rng": rng}


def test_a_fixed_camera_is_predicted_through_t_camera_base(fixed_cell) -> None:
    """At zero noise the model of an exact eye-to-hand result predicts the new views'
    points exactly: ``x = T_camera_base T_base_tcpk X_tcp``."""
    doc, truth = fixed_scene(np.random.default_rng(3), camera=seed000_pinhole_camera())
    model = calibrated_model(solve(parse_observations(doc), "refine"))
    assert model.mount == "fixed" and model.names[4].startswith("camera_base.")
    for pose, points in _fixed_views(np.random.default_rng(5), truth, 3, 0.0):
        ids = [t for t in points if t in model.point_ids]
        pred = predict_view(model, pose, np.array([model.point_ids.index(t) for t in ids]))
        np.testing.assert_allclose(pred.uv, [points[t] for t in ids], atol=1e-6)


def test_a_fixed_camera_passes_right_and_fails_three_sigma_off(fixed_cell) -> None:
    result, truth, rng = fixed_cell["result"], fixed_cell["truth"], fixed_cell["rng"]
    sigma = result["diagnostics"]["parameter_sigma"]  # the swapped solvers': T_camera_base's
    step = 3 * np.array([sigma[f"hand_eye.{t}"] for t in HAND_EYE_TERMS]) * [1, -1, 1, -1, 1, -1]
    wrong = perturbed_result(result, step[:3], step[3:])
    R = np.array(wrong["camera_base"]["R_camera_base"])
    assert np.allclose(np.array(wrong["base_camera"]["R_base_camera"]), R.T)
    passed = flagged = 0
    for _ in range(4):
        views = _fixed_views(rng, truth, 3, 0.2)
        passed += verify_views(calibrated_model(result), views)["passed"]
        flagged += not verify_views(calibrated_model(wrong), views)["passed"]
    assert passed == 4 and flagged == 4


def test_a_fixed_cameras_drift_is_its_pose_in_the_base_frame(fixed_cell) -> None:
    """A camera moved in the cell (the stored ``T_camera_base`` 3 sigma off, the scene on
    the tool as it was) is drift, reported as the change of ``T_base_camera``; the
    right one is not."""
    result, truth, rng = fixed_cell["result"], fixed_cell["truth"], fixed_cell["rng"]
    views = _fixed_views(rng, truth, 4, 0.2)
    still = drift_estimate(calibrated_model(result), views)
    assert still["verdict"] == "no_drift", still["tests"]
    names = [p["name"] for p in still["parameters"]]
    assert names[-6:] == [f"base_camera.{t}" for t in HAND_EYE_TERMS]
    position = still["mount_position_change_mm"]
    assert position["frame"] == "base"
    # the stored camera centre 3 sigma off along every axis of the change's uncertainty
    # ellipsoid (the base axes are correlated through the depth): dc = -R^T dt (w = 0)
    variances, axes = np.linalg.eigh(np.array(position["covariance_mm2"]) * 1e-6)
    dc = axes @ (3 * np.sqrt(variances) * [1, -1, 1])
    R = np.array(result["camera_base"]["R_camera_base"])
    moved = drift_estimate(calibrated_model(perturbed_result(result, np.zeros(3), -R @ dc)), views)
    assert moved["verdict"] == "drift", moved["tests"]
    change = {p["name"]: p for p in moved["parameters"]}
    for axis, t in enumerate("xyz"):
        p = change[f"base_camera.t{t}"]
        assert abs(p["change"] + dc[axis]) < 3 * p["sigma"]  # stored + change = the camera
        assert abs(moved["mount_position_change_mm"]["xyz"][axis] * 1e-3 - p["change"]) < 1e-9


def test_a_mismatched_track_does_not_drag_the_drift_estimate(cell) -> None:
    model, rng = cell["model"], np.random.default_rng(21)
    new_poses = _poses(np.random.default_rng(4), 5)[1:]
    views = _observe(model, new_poses, rng, SIGMA_PX)
    clean = drift_estimate(model, views)
    pose, points = views[1]
    u, v = points["7"]
    views[1] = (pose, {**points, "7": (u + 25.0, v - 10.0)})  # a mismatch, ~500 sigma off
    robust = drift_estimate(model, views)
    assert robust["outliers"] == 1 and clean["outliers"] == 0
    assert robust["verdict"] == "no_drift"
    for a, b in zip(clean["parameters"], robust["parameters"], strict=True):
        assert abs(a["change"] - b["change"]) < 0.2 * a["sigma"], a["name"]


# --------------------------------------------------------------------------- a stereo rig


def _stereo(model: CalibratedModel) -> CalibratedModel:
    """``model`` with a right camera 7.5 cm to the left camera's right, slightly turned."""
    from scipy.spatial.transform import Rotation

    right = RightCamera(
        K=camera_matrix(875.0, 876.0, 650.0, 395.0), dist=np.array([-0.02, 0.01, 0, 0, 0]),
        R_right_left=Rotation.from_rotvec([0.002, -0.01, 0.001]).as_matrix(),
        t_right_left=np.array([-0.075, 0.0005, 0.001]), intrinsic_terms=["fx", "fy", "cx", "cy"],
    )  # fmt: skip
    return dataclasses.replace(model, right=right, covariance=np.zeros((0, 0)))


def test_the_right_camera_is_predicted_through_t_right_left(cell) -> None:
    from scipy.spatial.transform import Rotation

    model = _stereo(cell["model"])
    pose, idx = cell["views"][2][0], np.arange(6)
    pred = predict_view(model, pose, idx, "right")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = model.R_camera_tcp, model.t_camera_tcp
    x = (
        model.points[idx] @ (T @ np.linalg.inv(pose_to_matrix(pose)) @ model.T_base_tcp1)[:3, :3].T
        + (T @ np.linalg.inv(pose_to_matrix(pose)) @ model.T_base_tcp1)[:3, 3]
    )
    rig = model.right
    x_right = x @ rig.R_right_left.T + rig.t_right_left
    np.testing.assert_allclose(pred.uv, project(x_right, rig.K, rig.dist), atol=1e-9)
    assert np.all(pred.d_camera[:, :4] == 0)  # the left intrinsics do not move it
    h = 1e-6
    for j in range(6):  # hand-eye columns and T_right_left columns, central differences
        step = np.zeros(6)
        step[j] = h
        for which in ("hand_eye", "right_left"):
            uv = []
            for s in (1, -1):
                dR = Rotation.from_rotvec(s * step[:3]).as_matrix()
                if which == "hand_eye":
                    moved = dataclasses.replace(
                        model, R_camera_tcp=dR @ model.R_camera_tcp,
                        t_camera_tcp=model.t_camera_tcp + s * step[3:],
                    )  # fmt: skip
                else:
                    moved = dataclasses.replace(model, right=dataclasses.replace(
                        rig, R_right_left=dR @ rig.R_right_left,
                        t_right_left=rig.t_right_left + s * step[3:],
                    ))  # fmt: skip
                uv.append(predict_view(moved, pose, idx, "right").uv.ravel())
            numeric = (uv[0] - uv[1]) / (2 * h)
            column = pred.d_camera[:, 4 + j] if which == "hand_eye" else pred.d_right[:, 4 + j]
            np.testing.assert_allclose(column, numeric, rtol=1e-4, atol=1e-4)


def test_a_stereo_rig_is_checked_on_both_cameras(cell) -> None:
    """The covariance rebuilt from both cameras, the new views' points of both tested:
    a right calibration passes, a ``T_right_left`` 1 mm off (the left camera and the
    hand-eye right) is flagged, which a left-camera-only check cannot see."""
    model, rng = _stereo(cell["model"]), np.random.default_rng(31)

    def both(truth: CalibratedModel, poses, noise: float) -> list:
        out = []
        for pose in poses:
            ids = np.arange(len(truth.point_ids))
            cams = [predict_view(truth, pose, ids, c).uv for c in ("left", "right")]
            pts = [
                {t: tuple(p) for t, p in zip(truth.point_ids, uv + rng.normal(0, noise, uv.shape),
                                             strict=True)}
                for uv in cams
            ]  # fmt: skip
            out.append((pose, pts[0], pts[1]))
        return out

    calibration = both(model, [v[0] for v in cell["views"]], 0.0)
    model.covariance = _covariance(model, calibration)
    assert len(model.covariance) == len(model.names) == len(cell["model"].names) + 10
    new_poses = _poses(np.random.default_rng(8), 4)[1:]
    right = verify_views(model, both(model, new_poses, SIGMA_PX))
    assert right["passed"] and right["cameras"] == ["left", "right"], right["tests"]
    moved_rig = dataclasses.replace(
        model.right, t_right_left=model.right.t_right_left + np.array([0.001, 0.0, 0.0])
    )
    truth = dataclasses.replace(model, right=moved_rig)
    wrong = verify_views(model, both(truth, new_poses, SIGMA_PX))
    assert not wrong["passed"]
    left_only = verify_views(model, [(p, left) for p, left, _ in both(truth, new_poses, SIGMA_PX)])
    assert left_only["passed"] and left_only["cameras"] == ["left"]


def _fitted(model: CalibratedModel, views: list) -> CalibratedModel:
    """The calibration's estimate from ``views``: one Gauss-Newton step from ``model`` (the
    truth; the problem is linear at this noise)."""
    from solver.verification import _view_rows

    rows = [_view_rows(model, v) for v in views]
    J = np.vstack([J for _, _, J in rows])
    r = np.concatenate(
        [uv - np.concatenate([p.uv.ravel() for _, _, p in preds]) for uv, preds, _ in rows]
    )
    return shifted(model, np.linalg.lstsq(J, r, rcond=None)[0])


def test_the_error_shared_within_a_view_is_measured_on_the_calibration(cell) -> None:
    """``kappa`` (the excess of the tracks' error along each view's six rigid-motion
    directions) is about 1 for independent errors and finds an injected shared error of
    ``(kappa - 1) sigma^2`` per direction; a camera pose moved alone does not change it."""
    from solver.verification import _view_excess, _view_projection, _view_rows

    model, rng = cell["model"], np.random.default_rng(21)
    poses = _poses(np.random.default_rng(8), 16)
    measured = {}
    for kappa in (1.0, 4.0):
        views = []
        for pose, points in _observe(model, poses, rng, SIGMA_PX):
            pred = predict_view(model, pose, np.arange(len(model.point_ids)))
            shared = (kappa - 1.0) * SIGMA_PX**2 * _view_projection(pred.d_pose)
            w, V = np.linalg.eigh(shared)
            e = (V * np.sqrt(np.clip(w, 0.0, None))) @ rng.normal(size=len(w))
            uv = np.array([points[t] for t in model.point_ids]).ravel() + e
            views.append((pose, {t: tuple(p) for t, p in zip(model.point_ids, uv.reshape(-1, 2),
                                                              strict=True)}))  # fmt: skip
        fit = _fitted(model, views)
        fit = dataclasses.replace(fit, covariance=_covariance(fit, views))
        rows = [_view_rows(fit, v) for v in views]
        measured[kappa] = _view_excess(fit, rows, fit.covariance)
        moved = shifted(fit, np.r_[np.zeros(4), 3e-4, -2e-4, 1e-4, 5e-4, 0, -4e-4,
                                   np.zeros(len(fit.names) - 10)])  # fmt: skip
        moved_rows = [_view_rows(moved, v) for v in views]
        assert _view_excess(moved, moved_rows, fit.covariance) == pytest.approx(
            measured[kappa], rel=0.05
        )
    assert measured[1.0] < 1.4
    assert 2.8 < measured[4.0] < 5.5
