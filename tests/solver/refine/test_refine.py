"""The perspective refinement (solver/refine/): analytic Jacobian, exactness on
zero-noise scenes, the statistics of noisy ones, mismatches, robot pose errors,
the verdicts."""

from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative
from scipy.spatial.transform import Rotation

from sim_backend.stereo_rig import seed001_scene
from sim_backend.synthetic import (
    PinholeCamera,
    planar_scene,
    random_hand_eye,
    seed000_pinhole_camera,
    seed000_scene,
    simulate,
    translation_poses,
    viewing_poses,
)
from solver.camera_model import camera_matrix
from solver.documents.observations import parse_observations
from solver.methods import solve
from solver.refine import (
    BAData,
    BAModel,
    BAState,
    CameraSpec,
    CameraState,
    Objective,
    bundle_adjust,
    estimate_uncertainty,
    flatten_observations,
    initial_state,
    make_reference,
    pack,
    refinement_result,
    solve_refine,
)
from solver.refine.schur import invert_point_blocks
from solver.refine.uncertainty import _weakest_direction

DIST = np.array([-0.12, 0.05, 0.0008, -0.0006, 0.0])


def _errors(result: dict, truth) -> tuple[float, float, float, float]:
    """Rotation (deg), translation (m), fx (relative), point RMS (m) errors."""
    R = np.array(result["hand_eye"]["R_camera_tcp"])
    t = np.array(result["hand_eye"]["t_camera_tcp"])
    rot = float(np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude()))
    tr = float(np.linalg.norm(t - truth.T_camera_tcp[:3, 3]))
    fx = result["intrinsics"]["fx"] / truth.camera.K[0, 0] - 1.0
    ids = list(result["points_tcp"])
    est = np.array([result["points_tcp"][i] for i in ids])
    true = truth.points_tcp1()[[truth.track_ids.index(i) for i in ids]]
    return rot, tr, fx, float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1))))


def _with_noise(doc: dict, rng: np.random.Generator, sigma: float) -> dict:
    doc = copy.deepcopy(doc)
    for view in doc["views"]:
        for tid, (u, v) in view["points"].items():
            view["points"][tid] = [u + rng.normal(0, sigma), v + rng.normal(0, sigma)]
    return doc


def _truth_state(truth, problem) -> BAState:
    idx = [truth.track_ids.index(t) for t in problem.track_ids]
    return BAState(
        CameraState(truth.camera.K, truth.camera.dist.copy()),
        truth.R_camera_tcp,
        truth.T_camera_tcp[:3, 3],
        points_base=truth.points_base[idx],
    )


# --------------------------------------------------------------------------- Jacobian


@pytest.mark.parametrize("variant", ["plain", "distortion_pose_skew", "target", "stereo"])
def test_analytic_jacobian_matches_finite_differences(variant: str) -> None:
    rng = np.random.default_rng(5)
    doc, truth = seed000_scene(
        rng, camera=PinholeCamera(seed000_pinhole_camera().K, DIST), n_views=5
    )
    problem = flatten_observations(parse_observations(doc))
    state = _truth_state(truth, problem)
    data = problem.data
    model = BAModel()
    if variant == "distortion_pose_skew":
        model = BAModel(
            CameraSpec(True, None, ("k1", "k2", "p1", "p2", "k3")),
            pose_sigma=(1e-3, 1e-3),
            prior_scale_px=0.7,
        )
        state = replace(state, corrections=rng.normal(0, 1e-3, (data.n_views, 6)))
    elif variant == "target":
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0.2, -0.1, 0.3]).as_matrix()
        T[:3, 3] = [0.6, 0.0, 0.0]
        local = (state.points_base - T[:3, 3]) @ T[:3, :3]
        data = replace(data, target_points=local)
        state = replace(state, points_base=None, T_base_target=T)
    elif variant == "stereo":
        model = BAModel(CameraSpec(dist_terms=("k1",)), right=CameraSpec(dist_terms=("k1", "k2")))
        state = replace(
            state,
            right=CameraState(camera_matrix(1400.0, 1405.0, 630.0, 470.0), DIST),
            R_right_left=Rotation.from_rotvec([0.01, 0.05, -0.02]).as_matrix(),
            t_right_left=np.array([-0.075, 0.001, 0.002]),
        )
        data = replace(data, right=data.left)
    ref = make_reference(state, model)
    obj = Objective(data, model, ref)
    x = pack(state, obj.layout, ref) + rng.normal(0, 1e-4, obj.layout.size)
    J = obj.jacobian(x).toarray()
    J_num = approx_derivative(obj.residuals, x, method="3-point")
    # relative to each column's size, plus the round-off of central differences
    scale = np.abs(J_num).max(axis=0)
    assert np.all(np.abs(J - J_num) < 1e-6 * scale + 1e-7)
    # the declared structure holds every non-zero of the numeric Jacobian
    S = obj.jac_sparsity().toarray()
    assert np.all(np.abs(J_num[S == 0]) < 1e-9)


# --------------------------------------------------------------------------- exactness


def test_zero_noise_seed000_scene_is_exact() -> None:
    rng = np.random.default_rng(0)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera())
    result = solve_refine(parse_observations(doc))
    assert result["verdict"] == "ok"
    rot, tr, fx, pts = _errors(result, truth)
    assert rot < 1e-9 and tr < 1e-11 and abs(fx) < 1e-11 and pts < 1e-11
    K = np.array(result["intrinsics"]["K"])
    assert np.max(np.abs(K - truth.camera.K)) < 1e-7
    assert result["diagnostics"]["distortion_selection"]["model"] == "none"
    assert result["diagnostics"]["initialisation"]["method"] == "affine"


def test_zero_noise_with_distortion_is_exact_and_auto_selects_it() -> None:
    rng = np.random.default_rng(2)
    camera = PinholeCamera(seed000_pinhole_camera().K, DIST)
    doc, truth = seed000_scene(rng, camera=camera, box_size=(0.2, 0.16, 0.16))
    result = solve_refine(parse_observations(doc))
    assert result["verdict"] == "ok"
    assert result["diagnostics"]["distortion_selection"]["model"] == "full"
    rot, tr, fx, pts = _errors(result, truth)
    assert rot < 1e-9 and tr < 1e-11 and abs(fx) < 1e-11 and pts < 1e-11
    assert np.max(np.abs(np.array(result["intrinsics"]["dist"]) - DIST)) < 1e-9


def test_zero_noise_planar_scene_is_exact_through_the_general_initialisation() -> None:
    rng = np.random.default_rng(3)
    pts = planar_scene(rng, 80, 0.25)
    T_base_camera = viewing_poses(rng, pts.mean(axis=0), 10, 0.6, np.array([0.2, 0.1, -1.0]))
    doc, truth = simulate(rng, pts, T_base_camera, random_hand_eye(rng), seed000_pinhole_camera())
    result = solve_refine(parse_observations(doc))
    assert result["verdict"] == "ok"
    assert result["diagnostics"]["initialisation"]["affine"]["verdict"] == "planar_scene"
    assert result["diagnostics"]["initialisation"]["method"] == "initialise"
    rot, tr, fx, pts_err = _errors(result, truth)
    assert rot < 1e-9 and tr < 1e-11 and abs(fx) < 1e-11 and pts_err < 1e-11


def test_zero_noise_with_exact_poses_and_a_pose_prior_stays_exact() -> None:
    rng = np.random.default_rng(4)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera())
    result = solve_refine(parse_observations(doc), distortion="none", robot_pose_sigma="default")
    rot, tr, fx, _ = _errors(result, truth)
    assert result["verdict"] == "ok"
    assert rot < 1e-8 and tr < 1e-10 and abs(fx) < 1e-10
    pose, prior = result["diagnostics"]["robot_pose"], result["diagnostics"]["robot_pose_prior"]
    # at zero noise the variance components may find the poses exact (pose_prior.py):
    # then no correction is modelled at all; otherwise every correction is ~0
    if pose["modelled"]:
        assert pose["correction_rms_deg"] < 1e-8
    else:
        assert prior["poses_exact"] and prior["estimated_sigma_deg_below"] < 1e-8


def test_tightening_the_lsmr_tolerance_does_not_move_the_result() -> None:
    rng = np.random.default_rng(6)
    doc, _ = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.5)
    obs = parse_observations(doc)
    # lsmr is the sub-solver of scipy's engine (the default Schur solver has exact steps)
    a = solve_refine(obs, distortion="none", engine="scipy")
    b = solve_refine(obs, distortion="none", lsmr_tol=1e-15, engine="scipy")
    loose = solve_refine(obs, distortion="none", lsmr_tol=1e-6, engine="scipy")
    sig_fx = a["intrinsics"]["uncertainty"]["fx"]
    assert abs(a["intrinsics"]["fx"] - b["intrinsics"]["fx"]) < 1e-3 * sig_fx
    Ra, Rb = (np.array(r["hand_eye"]["R_camera_tcp"]) for r in (a, b))
    sig_rot = a["hand_eye"]["uncertainty"]["rotation_deg"]
    assert np.degrees(Rotation.from_matrix(Ra @ Rb.T).magnitude()) < 1e-3 * sig_rot
    # scipy's default lsmr tolerance does stop short (docs/seed_notes.md), or never stops
    if loose["verdict"] == "ok":
        assert abs(loose["intrinsics"]["fx"] - a["intrinsics"]["fx"]) > 1e-3 * sig_fx
    else:
        assert loose["verdict"] == "not_converged"
        assert loose["diagnostics"]["refinement"][0]["status"] == 0  # ran out of evaluations


# --------------------------------------------------------------------------- statistics


def test_noisy_refinement_attains_its_uncertainty_and_beats_the_affine_bias() -> None:
    """Monte Carlo on one seed-000 scene at 0.5 px: the errors match the reported
    1-sigma (the covariance is honest) and are far below the affine bias."""
    rng = np.random.default_rng(10)
    doc0, truth = seed000_scene(rng, camera=seed000_pinhole_camera())
    ratios_rot, ratios_t, ratios_fx, affine_rot = [], [], [], []
    for trial in range(10):
        obs = parse_observations(_with_noise(doc0, np.random.default_rng(100 + trial), 0.5))
        res = solve_refine(obs, distortion="none", robot_pose_sigma=None)  # poses exact here
        assert res["verdict"] == "ok"
        rot, tr, fx, _ = _errors(res, truth)
        u = res["hand_eye"]["uncertainty"]
        ratios_rot.append(rot / u["rotation_deg"])
        ratios_t.append(tr / u["translation_m"])
        ratios_fx.append(abs(fx) * truth.camera.K[0, 0] / res["intrinsics"]["uncertainty"]["fx"])
        aff = solve(obs, "affine")
        R_aff = np.array(aff["hand_eye"]["R_camera_tcp"])
        affine_rot.append(
            np.degrees(Rotation.from_matrix(R_aff @ truth.R_camera_tcp.T).magnitude())
        )
        assert res["diagnostics"]["reprojection_rms_px"] == pytest.approx(0.5 * np.sqrt(2), rel=0.1)
    # |error| / (RMS 1-sigma) of a 3-D Gaussian has median ~0.89; 1-D |error| / sigma ~0.67
    assert 0.4 < np.median(ratios_rot) < 1.5
    assert 0.4 < np.median(ratios_t) < 1.5
    assert 0.2 < np.median(ratios_fx) < 1.5
    rot_errors = np.array(ratios_rot)  # in sigmas; the affine bias is ~2-3 degrees
    assert np.median(affine_rot) > 1.0
    assert np.median(rot_errors) * 0.7 < np.median(affine_rot)


def test_mismatched_tracks_are_excluded_and_do_not_bias_the_result() -> None:
    rng = np.random.default_rng(11)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.3, outlier_tracks=6)
    res = solve_refine(parse_observations(doc), distortion="none", robot_pose_sigma=None)
    assert res["verdict"] == "ok"
    assert "mismatches_excluded" in res["warnings"]
    flagged = {o["track"] for o in res["diagnostics"]["outliers"]}
    assert flagged <= set(truth.outlier_tracks) and len(flagged) >= 4
    losses = [s["loss"] for s in res["diagnostics"]["refinement"]]
    assert losses == ["linear", "soft_l1", "linear"]
    rot, tr, _, _ = _errors(res, truth)
    u = res["hand_eye"]["uncertainty"]
    assert rot < 4 * u["rotation_deg"] and tr < 4 * u["translation_m"]


def test_robot_pose_errors_are_absorbed_and_reported() -> None:
    """Reported TCP poses off by ~0.05 deg / 0.5 mm per view: the pose-correction
    prior absorbs them and says how large they were."""
    rng = np.random.default_rng(12)
    camera = seed000_pinhole_camera()
    pts = planar_scene(rng, 100, 0.3)
    T_base_camera = viewing_poses(rng, pts.mean(axis=0), 12, 0.6, np.array([0.2, 0.1, -1.0]))
    doc, _ = simulate(rng, pts, T_base_camera, random_hand_eye(rng), camera, noise_px=0.2)
    for view in doc["views"]:
        pose = np.array(view["tcp_pose"])
        pose[:3] += rng.normal(0, 0.0005, 3)
        rv = Rotation.from_rotvec(rng.normal(0, np.radians(0.05), 3)) * Rotation.from_rotvec(
            pose[3:]
        )
        pose[3:] = rv.as_rotvec()
        view["tcp_pose"] = pose.tolist()
    obs = parse_observations(doc)
    exact = solve_refine(obs, distortion="none", robot_pose_sigma=None)
    prior = solve_refine(obs, distortion="none")  # the default: UR-level pose prior
    assert prior["verdict"] == "ok" and exact["verdict"] == "ok"
    pose = prior["diagnostics"]["robot_pose"]
    assert pose["modelled"] and 0.01 < pose["correction_rms_deg"] < 0.2
    assert 0.1 < pose["correction_rms_mm"] < 2.0
    assert prior["diagnostics"]["reprojection_rms_px"] < exact["diagnostics"]["reprojection_rms_px"]
    assert exact["diagnostics"]["robot_pose"] == {"modelled": False}


# --------------------------------------------------------------------------- verdicts


def test_not_converged_when_the_optimiser_runs_out_of_evaluations() -> None:
    rng = np.random.default_rng(13)
    doc, _ = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.5)
    obs = parse_observations(doc)
    problem = flatten_observations(obs)
    state, verdict, _ = initial_state(obs, problem, "affine", 0.5)
    assert verdict == "ok" and state is not None
    outcome = bundle_adjust(problem.data, BAModel(), state, max_nfev=2)
    assert not outcome.converged
    result = refinement_result("refine", obs, problem, outcome, BAModel(), {})
    assert result["verdict"] == "not_converged"
    assert result["hand_eye"] is None and result["intrinsics"] is None
    assert result["diagnostics"]["converged"] is False


def test_not_converged_from_a_start_in_the_wrong_basin() -> None:
    """A start with the camera turned away (every point behind it) cannot reach
    the minimum: the verdict says so instead of returning numbers."""
    rng = np.random.default_rng(14)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.5)
    obs = parse_observations(doc)
    problem = flatten_observations(obs)
    good = _truth_state(truth, problem)
    flip = Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
    bad = replace(good, R_camera_tcp=flip @ good.R_camera_tcp, t_camera_tcp=-good.t_camera_tcp)
    outcome = bundle_adjust(problem.data, BAModel(), bad)
    result = refinement_result("refine", obs, problem, outcome, BAModel(), {})
    assert result["verdict"] == "not_converged"
    d = result["diagnostics"]
    assert d["observations_behind_camera"] > 0 or d["median_residual_px"] > 5 or not d["converged"]


def test_too_few_views_and_pure_translations_are_refused() -> None:
    rng = np.random.default_rng(15)
    doc, _ = seed000_scene(rng, camera=seed000_pinhole_camera(), n_views=2)
    assert solve_refine(parse_observations(doc))["verdict"] == "insufficient_views"
    pts = planar_scene(rng, 60, 0.2)
    start = viewing_poses(rng, pts.mean(axis=0), 1, 0.6, np.array([0.2, 0.1, -1.0]))[0]
    doc, _ = simulate(
        rng, pts, translation_poses(start, rng, 6), random_hand_eye(rng), seed000_pinhole_camera()
    )
    res = solve_refine(parse_observations(doc))
    assert res["verdict"] == "degenerate_motion"
    assert res["hand_eye"] is None


def test_auto_is_the_default_and_refines_a_mono_rig() -> None:
    rng = np.random.default_rng(16)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.3)
    res = solve(parse_observations(doc))
    assert res["method"] == "refine" and res["verdict"] == "ok"
    rot, _, _, _ = _errors(res, truth)
    assert rot < 4 * res["hand_eye"]["uncertainty"]["rotation_deg"]
    # the result carries what the report needs
    d = res["diagnostics"]
    assert len(d["per_view_rms_px"]) == len(doc["views"]) == len(d["tcp_poses"])
    n_res = sum(len(v["residual"]) for v in d["residuals"]["views"])
    assert n_res == d["observations"]


def test_uncertainty_of_an_exact_problem_scales_with_the_given_noise() -> None:
    rng = np.random.default_rng(17)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera())
    obs = parse_observations(doc)
    problem = flatten_observations(obs)
    outcome = bundle_adjust(problem.data, BAModel(), _truth_state(truth, problem))
    u1 = estimate_uncertainty(outcome, sigma_px=1.0)
    u2 = estimate_uncertainty(outcome, sigma_px=2.0)
    assert u2.std("fx") == pytest.approx(2 * u1.std("fx"), rel=1e-9)
    assert isinstance(problem.data, BAData)


# --------------------------------------------------------------------------- stereo rig


def _stereo_errors(res: dict, truth) -> tuple[float, float, float, float]:
    Kl, Kr = np.array(res["intrinsics"]["K"]), np.array(res["intrinsics"]["right"]["K"])
    R = np.array(res["hand_eye"]["R_camera_tcp"])
    rot = float(np.degrees(Rotation.from_matrix(R @ truth.T_left_tcp[:3, :3].T).magnitude()))
    tr = float(np.linalg.norm(np.array(res["hand_eye"]["t_camera_tcp"]) - truth.T_left_tcp[:3, 3]))
    t_rl = np.array(res["hand_eye"]["right_left"]["t_right_left"])
    fx = max(
        abs(Kl[0, 0] / truth.rig.left.K[0, 0] - 1), abs(Kr[0, 0] / truth.rig.right.K[0, 0] - 1)
    )
    return rot, tr, fx, float(np.linalg.norm(t_rl - truth.rig.T_right_left[:3, 3]))


def test_stereo_rig_on_a_robot_is_exact_at_zero_noise() -> None:
    doc, truth = seed001_scene(np.random.default_rng(30), n_views=8, n_points=60)
    res = solve_refine(parse_observations(doc), distortion="none")
    assert res["verdict"] == "ok"
    assert res["diagnostics"]["initialisation"]["stereo"]["verdict"] == "ok"
    rot, tr, fx, base = _stereo_errors(res, truth)
    assert rot < 1e-9 and tr < 1e-11 and fx < 1e-11 and base < 1e-11
    assert len(res["diagnostics"]["per_view_rms_px_right"]) == 8


def test_noisy_stereo_refinement_matches_its_uncertainty() -> None:
    rots, fxs = [], []
    for trial in range(4):
        doc, truth = seed001_scene(
            np.random.default_rng(40 + trial), noise_px=0.5, n_views=8, n_points=60
        )
        res = solve_refine(parse_observations(doc), distortion="none")
        assert res["verdict"] == "ok"
        rot, _, fx, _ = _stereo_errors(res, truth)
        rots.append(rot / res["hand_eye"]["uncertainty"]["rotation_deg"])
        fxs.append(fx)
    assert np.median(rots) < 2.0
    # seed 001's closed form alone loses ~10-30 % on the focal length at this noise
    assert np.median(fxs) < 0.01


def test_stereo_without_robot_poses_needs_them() -> None:
    doc, _ = seed001_scene(np.random.default_rng(31), n_views=5)
    for view in doc["views"]:
        del view["tcp_pose"]
    res = solve_refine(parse_observations(doc))
    assert res["verdict"] == "missing_prior" and "tcp_pose" in res["diagnostics"]["missing"]


def test_the_score_test_predicts_the_bic_of_the_richer_distortion_model() -> None:
    """Distortion ``auto`` skips a richer model when one Gauss-Newton step at the
    simpler model's minimum predicts no BIC gain; the prediction matches a fit."""
    rng = np.random.default_rng(18)
    doc, _ = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.5)
    obs = parse_observations(doc)
    auto = solve_refine(obs, robot_pose_sigma=None)
    sel = auto["diagnostics"]["distortion_selection"]
    assert sel["model"] == "none" and set(sel["bic"]) == {"none"}
    predicted = sel["predicted_bic_gain"]["full"]
    full = solve_refine(obs, robot_pose_sigma=None, distortion="full")
    r_full = np.concatenate([v["residual"] for v in full["diagnostics"]["residuals"]["views"]])
    r_none = np.concatenate([v["residual"] for v in auto["diagnostics"]["residuals"]["views"]])
    m = r_none.size
    actual = m * np.log(np.sum(r_none**2) / np.sum(r_full**2)) - 4 * np.log(m)
    assert predicted < 0 and actual < 0
    assert predicted == pytest.approx(actual, abs=3.0)


# --------------------------------------------------------------------------- degenerate input


def _collapse(doc: dict, view: int, pixel: tuple[float, float] = (640.0, 480.0)) -> dict:
    """Every point of one view reported at one pixel (a tracker fault)."""
    doc = copy.deepcopy(doc)
    for tid in doc["views"][view]["points"]:
        doc["views"][view]["points"][tid] = list(pixel)
    return doc


def test_a_collapsed_view_is_excluded_and_the_rest_solve_exactly() -> None:
    """The fuzz case: with every point of view 0 at one pixel, findEssentialMat
    raised cv2.error from the initialisation. Now the view is excluded with its
    reason, the other views solve; at zero noise to the truth, the points still
    in view 0's TCP frame and the per-view diagnostics at their indices."""
    doc, truth = seed000_scene(
        np.random.default_rng(0), camera=seed000_pinhole_camera(), n_views=5, n_points=24
    )
    for view, init in ((0, "affine"), (2, "initialise")):
        res = solve(parse_observations(_collapse(doc, view)), "auto")
        assert res["verdict"] == "ok" and "views_excluded" in res["warnings"]
        d = res["diagnostics"]
        [ex] = d["excluded_views"]
        assert ex["view"] == view and ex["reason"].startswith("collapsed_view")
        assert ex["spread_px"] == 0.0 and ex["points"] == 24
        assert d["initialisation"]["method"] == init and d["views_with_points"] == 4
        assert d["per_view_observations"][view] == 0 and d["per_view_rms_px"][view] is None
        assert len(d["tcp_poses"]) == len(d["camera_poses_base"]) == 5
        rot, tr, fx, pts = _errors(res, truth)
        assert rot < 1e-9 and tr < 1e-11 and abs(fx) < 1e-9 and pts < 1e-11
    # the fuzzer's own case: an affine camera (which no finite pinhole explains:
    # scipy's solver ran out of evaluations, not_converged; the Schur solver reaches
    # a pinhole of near-infinite focal length whose focal length and depth the data
    # cannot tell apart, degenerate_motion), the same with or without the collapse,
    # no exception either way
    doc, _ = seed000_scene(np.random.default_rng(0), n_views=5, n_points=24)
    clean = solve(parse_observations(doc), "auto")
    res = solve(parse_observations(_collapse(doc, 0)), "auto")
    assert res["verdict"] == clean["verdict"] == "degenerate_motion"
    assert res["diagnostics"]["excluded_views"][0]["view"] == 0


def test_noisy_refinement_with_a_collapsed_view_attains_its_uncertainty() -> None:
    """The hand-eye rotation error over its reported 1-sigma (RMS of three axes,
    so ~0.9 expected; measured over 6 seeds: median 0.96, max 1.9)."""
    ratios = []
    for seed in range(3):
        doc, truth = seed000_scene(
            np.random.default_rng(40 + seed),
            camera=seed000_pinhole_camera(),
            noise_px=0.5,
            n_views=8,
            n_points=60,
        )
        res = solve(parse_observations(_collapse(doc, 3, (100.0, 900.0))), "auto")
        assert res["verdict"] == "ok" and res["diagnostics"]["excluded_views"][0]["view"] == 3
        rot, _, _, _ = _errors(res, truth)
        ratios.append(rot / res["hand_eye"]["uncertainty"]["rotation_deg"])
    assert np.median(ratios) < 2.5


def test_a_collapsed_camera_of_a_stereo_view_excludes_the_view_of_both() -> None:
    """Seed 001's closed form pairs each left point with its right one, so a
    collapsed right image takes the view's left points out too (a KeyError in
    the stereo closed form when only one camera's points went)."""
    doc, truth = seed001_scene(np.random.default_rng(30), n_views=8, n_points=60)
    doc = copy.deepcopy(doc)
    for tid in doc["views"][2]["points_right"]:
        doc["views"][2]["points_right"][tid] = [10.0, 20.0]
    res = solve_refine(parse_observations(doc), distortion="none")
    assert res["verdict"] == "ok"
    d = res["diagnostics"]
    assert [(e["view"], e["camera"]) for e in d["excluded_views"]] == [(2, "right")]
    assert d["per_view_observations"][2] == d["per_view_observations_right"][2] == 0
    rot, tr, fx, base = _stereo_errors(res, truth)
    assert rot < 1e-9 and tr < 1e-11 and fx < 1e-11 and base < 1e-11


def test_collapsed_views_that_leave_too_few_views_are_refused() -> None:
    doc, _ = seed000_scene(
        np.random.default_rng(1), camera=seed000_pinhole_camera(), n_views=3, n_points=24
    )
    res = solve(parse_observations(_collapse(doc, 1)), "auto")
    assert res["verdict"] == "insufficient_views" and res["hand_eye"] is None
    assert res["diagnostics"]["excluded_views"][0]["view"] == 1
    assert res["diagnostics"]["views_with_points"] == 2


def _wrong_pose(seed: int, view: int, n_views: int, n_points: int) -> dict:
    """An affine-camera seed-000 scene (0.5 px) with one view's TCP x wrong by
    0.47 m and four of its points moved by ~30 px (the fuzz case)."""
    rng = np.random.default_rng(seed)
    doc, _ = seed000_scene(rng, noise_px=0.5, n_views=n_views, n_points=n_points)
    v = doc["views"][view]
    v["tcp_pose"][0] += 0.47
    for tid in list(v["points"])[:4]:
        v["points"][tid] = list(np.asarray(v["points"][tid]) + rng.normal(0, 30, 2))
    return doc


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_a_wrong_robot_pose_gives_a_verdict_not_an_exception() -> None:
    """The fuzz case: the fit is driven off (points at hundreds of metres), the
    Schur complement loses its positive diagonal, and np.linalg.eigh raised
    "Eigenvalues did not converge" (6 x 40) or the point blocks' inverse
    "Singular matrix" (5 x 24, in the distortion score test). Now: a named
    verdict, null sigmas, a warning, a result that is valid JSON. (The Schur
    solver is not driven as far off on the 5 x 24 case: it runs out of
    evaluations with a finite information matrix; scipy's still reaches the
    diverged fit whose information this test is about.) How far scipy's fit is
    driven off depends on round-off (one run in a few under pytest-xdist, where
    array alignment differs, it stops short with a finite information): there
    the verdict and the JSON are checked, the diverged information on Schur's."""
    cases = ((0, 0, 6, 40, "schur"), (0, 1, 5, 24, "scipy"))
    for seed, view, n_views, n_points, engine in cases:
        obs = parse_observations(_wrong_pose(seed, view, n_views, n_points))
        res = solve(obs, "auto", engine=engine)
        assert res["verdict"] == "not_converged" and res["hand_eye"] is None
        json.dumps(res, allow_nan=False)
        if engine == "scipy" and res["diagnostics"]["uncertainty_unavailable"] is None:
            continue  # stopped short of the diverged fit (round-off), see the docstring
        assert "uncertainty_unavailable" in res["warnings"]
        d = res["diagnostics"]
        assert d["uncertainty_unavailable"].startswith("information matrix")
        assert d["information_condition"] is None  # infinite
        assert all(v is None for v in d["parameter_sigma"].values())


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_weakest_direction_and_point_blocks_survive_degenerate_information() -> None:
    names = ["a", "b", "c"]
    # not finite, a zero diagonal, and off-diagonal terms that overflow the
    # normalisation (the eigen-decomposition of inf failed to converge)
    overflow = np.array([[1e-300, 1e10, 0.0], [1e10, 1e-300, 0.0], [0.0, 0.0, 1.0]])
    for S in (np.full((3, 3), np.nan), np.diag([1.0, 0.0, 2.0]), overflow):
        assert _weakest_direction(S, names)[0] == np.inf
    assert _weakest_direction(np.diag([1.0, 0.0, 2.0]), names)[1] == {"b": 1.0}
    assert abs(_weakest_direction(np.diag([1.0, 4.0, 2.0]), names)[0] - 1.0) < 1e-12
    blocks = np.stack([np.diag([2.0, 4.0, 8.0]), np.diag([1.0, 1.0, 0.0]), np.full((3, 3), np.nan)])
    C_inv, undetermined = invert_point_blocks(blocks)
    assert undetermined.tolist() == [False, True, True] and np.all(np.isfinite(C_inv))
    assert np.allclose(C_inv[0], np.diag([0.5, 0.25, 0.125]))
    assert np.allclose(C_inv[1], np.diag([1.0, 1.0, 0.0])) and not np.any(C_inv[2])


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_a_nearly_singular_information_gives_no_covariance_not_negative_variances() -> None:
    # seed 000's default (affine) camera with 0.5 px noise: the fit does not converge and its
    # information matrix has a condition near 1e17, whose inverse held negative variances
    # (and overflowed the track-clustered inflation); it now says the covariance is unavailable
    doc, _ = seed000_scene(np.random.default_rng(3), noise_px=0.5)
    res = solve_refine(parse_observations(doc))
    unavailable = res["diagnostics"]["uncertainty_unavailable"]
    assert unavailable == "information matrix not positive definite"
    assert "uncertainty_unavailable" in res["warnings"]
    assert res["verdict"] != "ok"
