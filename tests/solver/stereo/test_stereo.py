"""Seed 001's stereo-rig closed form end to end (solver/stereo/), against simulated truth."""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

import numpy as np
import pytest

from service.cli import main as cli_main
from sim_backend.stereo_rig import (
    OAKD_BASELINE_M,
    WIDE_BASELINE_M,
    SkewedCamera,
    StereoRig,
    box_scene,
    general_rig_poses,
    make_rig,
    seed001_scene,
    simulate_stereo,
)
from sim_backend.synthetic import single_axis_poses
from solver.documents.observations import ObservationError, parse_observations
from solver.methods import METHODS, solve
from solver.stereo import solve_stereo

CAMERAS = ("left", "right")


def _K_error(result: dict[str, Any], truth) -> float:
    """Largest entrywise error of both K relative to each camera's alpha."""
    errs = []
    for cam, K_true in (("left", truth.rig.left.K), ("right", truth.rig.right.K)):
        K = np.array(result["intrinsics"][cam]["K"])
        errs.append(np.max(np.abs(K - K_true)) / K_true[0, 0])
    return float(max(errs))


def _relative_errors(result: dict[str, Any], K_true: np.ndarray, cam: str = "left") -> np.ndarray:
    """Seed 001, section 6.1: relative errors of alpha, k, u0, v0."""
    est = result["intrinsics"][cam]
    true = (K_true[0, 0], K_true[1, 1] / K_true[0, 0], K_true[0, 2], K_true[1, 2])
    return np.abs(np.array([est["alpha"], est["k"], est["u0"], est["v0"]]) / true - 1.0)


def _reasons(result: dict[str, Any], cam: str = "left") -> list[list[str]]:
    return [m[cam]["reasons"] for m in result["diagnostics"]["motions"]]


# --------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("motion", ["general", "planar"])
@pytest.mark.parametrize("baseline", [OAKD_BASELINE_M, WIDE_BASELINE_M])
@pytest.mark.parametrize("given_F", [True, False])
def test_zero_noise_is_exact_for_both_cameras(motion: str, baseline: float, given_F: bool) -> None:
    for seed in range(3):  # several random rigs
        doc, truth = seed001_scene(np.random.default_rng(seed), motion, baseline)
        F = truth.rig.fundamental_matrix() if given_F else None
        result = solve_stereo(parse_observations(doc), F=F)
        assert result["verdict"] == "ok"
        assert result["method"] == {"general": "stereo-general", "planar": "stereo-planar"}[motion]
        assert _K_error(result, truth) < 1e-9
        for cam in CAMERAS:
            K = np.array(result["intrinsics"][cam]["K"])
            assert K[1, 0] == K[2, 0] == K[2, 1] == 0 and K[2, 2] == 1 and K[0, 1] == 0
            assert result["diagnostics"]["motions_used"][cam] >= 2


def test_eq25_is_exact_on_general_motions_too() -> None:
    doc, truth = seed001_scene(np.random.default_rng(4), "general", OAKD_BASELINE_M)
    result = solve_stereo(parse_observations(doc), formula="eq25")
    assert result["verdict"] == "ok" and result["method"] == "stereo-planar"
    assert _K_error(result, truth) < 1e-9
    assert result["diagnostics"]["motions_used"]["left"] == len(result["diagnostics"]["motions"])


def test_consecutive_pairs_are_the_papers_motions_and_exact() -> None:
    doc, truth = seed001_scene(np.random.default_rng(5), "planar", WIDE_BASELINE_M)
    result = solve_stereo(parse_observations(doc), pairs="consecutive")
    assert [m["views"] for m in result["diagnostics"]["motions"]] == [
        [0, 1],
        [1, 2],
        [2, 3],
        [3, 4],
    ]
    assert _K_error(result, truth) < 1e-9


def test_exact_despite_stereo_mismatches_tracking_mismatches_and_missing_points() -> None:
    doc, truth = seed001_scene(
        np.random.default_rng(6),
        "general",
        WIDE_BASELINE_M,
        stereo_mismatch_fraction=0.15,
        mismatched_tracks=4,
        missing_fraction=0.15,
    )
    result = solve_stereo(parse_observations(doc))
    assert result["verdict"] == "ok"
    assert _K_error(result, truth) < 1e-9
    flagged = {(m["view"], m["track"]) for m in result["diagnostics"]["mismatched_pairs"]}
    assert flagged == set(truth.stereo_mismatches)
    assert {"mismatched_pairs_excluded", "tracks_excluded"} <= set(result["warnings"])


# --------------------------------------------------------------------------- statistics


def _median_errors(
    motion: str, baseline: float, noise: float, trials: int, cam: str = "left", **options: Any
) -> np.ndarray:
    """Median relative errors of (alpha, k, u0, v0) over ``trials`` seeded scenes."""
    errs = []
    for seed in range(trials):
        doc, truth = seed001_scene(np.random.default_rng(1000 + seed), motion, baseline, noise)
        result = solve_stereo(parse_observations(doc), **options)
        if result["verdict"] == "ok":
            K_true = truth.rig.left.K if cam == "left" else truth.rig.right.K
            errs.append(_relative_errors(result, K_true, cam))
    assert len(errs) >= 0.9 * trials
    return np.median(errs, axis=0)


def test_half_a_pixel_on_a_20cm_baseline_gives_alpha_to_a_few_percent() -> None:
    """Seed 001's protocol (40 points, 5 views, general motions), fewer trials than its 100.
    The issue asks for ~10 % or better; measured ~1 % (bench/stereo_accuracy.py)."""
    for cam in CAMERAS:
        med = _median_errors("general", WIDE_BASELINE_M, 0.5, trials=15, cam=cam)
        assert med[0] < 0.05  # alpha
        assert med[1] < 0.05  # k
        assert max(med[2], med[3]) < 0.08  # u0, v0


def test_planar_motions_at_half_a_pixel() -> None:
    med = _median_errors("planar", WIDE_BASELINE_M, 0.5, trials=15)
    assert med[0] < 0.05 and med[2] < 0.08
    assert med[1] == 0.0  # the known aspect ratio


@pytest.mark.parametrize("motion", ["general", "planar"])
def test_degradation_with_noise_is_monotone(motion: str) -> None:
    noise = (0.25, 1.0, 2.0)
    med = [_median_errors(motion, OAKD_BASELINE_M, n, trials=12)[0] for n in noise]
    assert med[0] < med[1] < med[2]
    assert med[0] < 0.6 * med[1] and med[1] < 0.9 * med[2]


# --------------------------------------------------------------------------- rejections


def _scene_with_poses(seed: int, poses_of, baseline: float = WIDE_BASELINE_M, **kwargs):
    rng = np.random.default_rng(seed)
    rig = make_rig(rng, baseline)
    points = box_scene(rng)
    poses = poses_of(rng, points.mean(axis=0))
    return simulate_stereo(rng, rig, points, poses, **kwargs)


def test_small_rotations_are_rejected() -> None:
    def poses(rng, target):
        start = general_rig_poses(rng, target, 1)[0]
        return single_axis_poses(
            start, np.array([0.3, 0.5, 0.8]), target, np.array([0, 0.5, 1, 1.5]), 0.3
        )

    doc, _ = _scene_with_poses(0, poses)
    result = solve_stereo(parse_observations(doc))
    assert result["verdict"] == "no_valid_motion" and result["intrinsics"] is None
    for cam in CAMERAS:
        assert all(r == ["small_rotation"] for r in _reasons(result, cam))
        assert result["diagnostics"]["rejection_reasons"][cam] == {"small_rotation": 6}


def test_an_axis_in_a_camera_coordinate_plane_is_rejected() -> None:
    """A screw about the left camera's own y axis (a pure pan with a vertical translation)."""

    def poses(rng, target):
        start = general_rig_poses(rng, target, 1)[0]
        return single_axis_poses(start, start[:3, 1], target, np.array([0, 10, 20, 30]), 0.3)

    doc, _ = _scene_with_poses(1, poses)
    result = solve_stereo(parse_observations(doc))
    assert result["verdict"] == "no_valid_motion"
    for cam in CAMERAS:  # the right camera is rotated by under 2 degrees from the left one
        assert all(r == ["axis_in_camera_plane"] for r in _reasons(result, cam))


def test_planar_motions_are_rejected_by_eq22() -> None:
    doc, _ = seed001_scene(np.random.default_rng(2), "planar", WIDE_BASELINE_M)
    result = solve_stereo(parse_observations(doc), formula="eq22")
    assert result["verdict"] == "no_valid_motion" and result["method"] == "stereo-general"
    assert all("planar_motion" in r for r in _reasons(result))


def test_a_camera_with_skew_gives_tau_sigma_and_dual_conic_rejections() -> None:
    """Seed 001's cameras have zero skew; a skewed left camera breaks eq. (21)."""
    found: Counter[str] = Counter()
    for seed in range(2):
        rng = np.random.default_rng(seed)
        rig = make_rig(rng, WIDE_BASELINE_M)
        K = rig.left.K.copy()
        K[0, 1] = 0.3 * K[0, 0]
        rig = StereoRig(SkewedCamera(K), rig.right, rig.T_right_left, rig.image_size)
        doc, _ = seed001_scene(rng, "general", rig=rig)
        result = solve_stereo(parse_observations(doc))
        for reasons in _reasons(result, "left"):
            found.update(reasons)
            if "tau_not_positive" in reasons or "sigma_not_positive" in reasons:
                assert "dual_conic_not_positive_definite" in reasons
        # the right camera has no skew: it keeps its valid motions
        assert sum(not r for r in _reasons(result, "right")) >= 5
    assert found["tau_not_positive"] and found["sigma_not_positive"]
    assert found["dual_conic_not_positive_definite"]


def test_a_rig_that_is_not_rigid_gives_ill_conditioned_collineations() -> None:
    """Every other view taken with a third of the baseline (F unchanged): the collineation
    between such views is similar to a similarity, not to a rigid motion."""
    rng = np.random.default_rng(3)
    rig = make_rig(rng, WIDE_BASELINE_M)
    T = rig.T_right_left.copy()
    T[:3, 3] /= 3.0
    short = StereoRig(rig.left, rig.right, T, rig.image_size)
    points = box_scene(rng)
    poses = general_rig_poses(rng, points.mean(axis=0), 5)
    doc, truth = simulate_stereo(rng, rig, points, poses)
    doc_short, _ = simulate_stereo(rng, short, points, poses)
    doc["views"] = [(doc if i % 2 == 0 else doc_short)["views"][i] for i in range(5)]
    result = solve_stereo(parse_observations(doc))
    for m in result["diagnostics"]["motions"]:
        i, j = m["views"]
        for cam in CAMERAS:
            assert ("ill_conditioned" in m[cam]["reasons"]) == ((i - j) % 2 == 1)
    # the motions among views of one baseline are rigid: exact
    assert result["verdict"] == "ok" and _K_error(result, truth) < 1e-9


def test_coplanar_points_give_planar_scene() -> None:
    rng = np.random.default_rng(4)
    rig = make_rig(rng, WIDE_BASELINE_M)
    points = box_scene(rng, 40, size=(0.7, 0.45, 0.0))  # a horizontal plane
    doc, _ = simulate_stereo(rng, rig, points, general_rig_poses(rng, points.mean(axis=0), 5))
    result = solve_stereo(parse_observations(doc))
    assert result["verdict"] == "planar_scene"
    assert all("planar_points" in r for r in _reasons(result))


def test_views_sharing_too_few_points_give_insufficient_points() -> None:
    doc, _ = seed001_scene(np.random.default_rng(5), "general", WIDE_BASELINE_M)
    for i, view in enumerate(doc["views"]):
        keep = {str(t) for t in range(4)} | {str(t) for t in range(4 + 7 * i, 11 + 7 * i)}
        view["points"] = {t: p for t, p in view["points"].items() if t in keep}
        view["points_right"] = {t: p for t, p in view["points_right"].items() if t in keep}
    result = solve_stereo(parse_observations(doc))
    assert result["verdict"] == "insufficient_points"
    assert all(r == ["insufficient_points"] for r in _reasons(result))
    assert all(m["shared_points"] <= 4 for m in result["diagnostics"]["motions"])


def test_planar_motions_without_the_aspect_ratio_give_missing_prior() -> None:
    doc, _ = seed001_scene(np.random.default_rng(6), "planar", WIDE_BASELINE_M, with_priors=False)
    obs = parse_observations(doc)
    result = solve_stereo(obs)
    assert result["verdict"] == "missing_prior" and result["method"] == "stereo-planar"
    assert "aspect_ratio" in result["diagnostics"]["missing_prior"]
    doc, _ = seed001_scene(np.random.default_rng(6), "general", WIDE_BASELINE_M, with_priors=False)
    assert solve_stereo(parse_observations(doc), formula="eq25")["verdict"] == "missing_prior"
    # eq. (22) needs no prior
    assert solve_stereo(parse_observations(doc))["verdict"] == "ok"


def test_the_right_aspect_ratio_defaults_to_the_left_one_with_a_warning() -> None:
    doc, truth = seed001_scene(np.random.default_rng(7), "planar", WIDE_BASELINE_M)
    del doc["priors"]["aspect_ratio_right"]
    result = solve_stereo(parse_observations(doc))
    assert result["verdict"] == "ok"
    assert "aspect_ratio_right_assumed_equal_to_left" in result["warnings"]
    assert result["intrinsics"]["right"]["k"] == pytest.approx(doc["priors"]["aspect_ratio"])
    np.testing.assert_allclose(
        result["intrinsics"]["left"]["K"], truth.rig.left.K, rtol=0, atol=1e-9 * 1000
    )


def test_one_view_is_insufficient() -> None:
    doc, _ = seed001_scene(np.random.default_rng(8), "general", n_views=1)
    assert solve_stereo(parse_observations(doc))["verdict"] == "insufficient_views"


# --------------------------------------------------------------------------- input and output


def test_bad_input_is_refused_with_the_field() -> None:
    doc, truth = seed001_scene(np.random.default_rng(9), "general")
    obs = parse_observations(doc)
    with pytest.raises(ValueError, match="formula"):
        solve_stereo(obs, formula="eq23")
    with pytest.raises(ValueError, match="pairs"):
        solve_stereo(obs, pairs="some")
    with pytest.raises(ValueError, match="F: expected"):
        solve_stereo(obs, F=np.eye(2))
    with pytest.raises(ValueError, match="F: expected"):
        solve_stereo(obs, F=[[1, 2, 3], [4, 5]])
    with pytest.raises(ValueError, match="F: rank"):
        solve_stereo(obs, F=np.diag([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="unknown option"):
        solve_stereo(obs, eq10="paper")
    mono = dict(doc, rig="mono")
    for v in mono["views"]:
        v.pop("points_right")
    with pytest.raises(ObservationError, match="rig"):
        solve_stereo(parse_observations(mono))
    # a full-rank "F" is projected to rank 2, with a warning
    F = truth.rig.fundamental_matrix() + 1e-7 * np.eye(3)
    assert "given_F_rank_corrected" in solve_stereo(obs, F=F)["warnings"]


def test_result_document_and_per_motion_diagnostics() -> None:
    doc, _ = seed001_scene(np.random.default_rng(10), "general", noise_px=0.5)
    result = solve(parse_observations(doc), "stereo")
    assert result["format"] == "motioncal.result/1" and result["method"] == "stereo-general"
    intr = result["intrinsics"]
    assert intr["model"] == "pinhole"
    for cam in CAMERAS:
        assert {"K", "alpha", "k", "u0", "v0", "motions_used", "spread"} <= set(intr[cam])
    json.dumps(result, allow_nan=False)
    motion = result["diagnostics"]["motions"][0]
    for cam in CAMERAS:
        d = motion[cam]
        for key in ("valid", "reasons", "angle_deg", "motion_type", "tau", "sigma", "mu"):
            assert key in d
        assert len(d["singular_values_H_minus_I"]) == 4
    assert "stereo" in METHODS


def test_cli_solves_a_stereo_file(tmp_path, capsys) -> None:
    doc, _ = seed001_scene(np.random.default_rng(11), "planar", noise_px=0.3)
    path = tmp_path / "obs.json"
    path.write_text(json.dumps(doc))
    assert cli_main(["solve", str(path), "--method", "stereo", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["method"] == "stereo-planar"
    doc, _ = seed001_scene(np.random.default_rng(11), "planar", with_priors=False)
    path.write_text(json.dumps(doc))
    assert cli_main(["solve", str(path), "--method", "stereo"]) == 3  # missing_prior


def test_cli_takes_a_formula_and_a_known_fundamental_matrix(tmp_path, capsys) -> None:
    doc, truth = seed001_scene(np.random.default_rng(12), "general")
    obs_path, f_path = tmp_path / "obs.json", tmp_path / "F.json"
    obs_path.write_text(json.dumps(doc))
    f_path.write_text(json.dumps(truth.rig.fundamental_matrix().tolist()))
    args = ["solve", str(obs_path), "--method", "stereo", "--formula", "eq25"]
    args += ["--fundamental", str(f_path), "--json"]
    assert cli_main(args) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["method"] == "stereo-planar" and result["diagnostics"]["F"]["source"] == "given"
    assert _K_error(result, truth) < 1e-9
    assert cli_main(["solve", str(obs_path), "--method", "stereo"]) == 0  # a summary
    assert "alpha=" in capsys.readouterr().out
    # auto on a rig with robot poses: seed 001's closed form (given F) refined
    assert cli_main(["solve", str(obs_path), "--fundamental", str(f_path), "--json"]) == 0
    refined = json.loads(capsys.readouterr().out)
    assert refined["method"] == "refine" and refined["verdict"] == "ok"
    f_path.write_text("[[1, 2], [3, 4]]")
    assert cli_main(["solve", str(obs_path), "--fundamental", str(f_path)]) == 2
    assert "F: expected" in capsys.readouterr().err
