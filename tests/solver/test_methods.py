"""The method registry: what ``auto`` picks for each rig, and that it really solves."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend.stereo_rig import seed001_scene
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.methods import METHODS, pick_auto_method, solve


def test_auto_refines_a_mono_rig() -> None:
    doc, truth = seed000_scene(np.random.default_rng(0), camera=seed000_pinhole_camera())
    obs = parse_observations(doc)
    assert pick_auto_method(obs) == "refine"
    result = solve(obs)
    assert result["method"] == "refine" and result["verdict"] == "ok"
    np.testing.assert_allclose(result["intrinsics"]["K"], truth.camera.K, rtol=1e-6)


def test_auto_refines_a_stereo_rig_with_robot_poses_from_seed_001s_closed_form() -> None:
    doc, truth = seed001_scene(np.random.default_rng(10), "general", noise_px=0.5)
    obs = parse_observations(doc)
    assert all(view.tcp_pose is not None for view in obs.views)
    assert pick_auto_method(obs) == "refine"
    refined = solve(obs)
    closed = solve(obs, "stereo")
    assert refined["verdict"] == closed["verdict"] == "ok"
    assert refined["method"] == "refine" and closed["method"].startswith("stereo-")
    for side, camera in (("left", truth.rig.left), ("right", truth.rig.right)):
        K_true = camera.K
        refined_K = (
            refined["intrinsics"]["K"] if side == "left" else refined["intrinsics"][side]["K"]
        )
        fx_refined = abs(refined_K[0][0] / K_true[0, 0] - 1)
        fx_closed = abs(closed["intrinsics"][side]["K"][0][0] / K_true[0, 0] - 1)
        assert fx_refined < 0.01
        assert fx_refined <= fx_closed + 1e-3


def test_auto_keeps_the_closed_form_for_a_stereo_rig_without_poses() -> None:
    doc, _ = seed001_scene(np.random.default_rng(11), "general", noise_px=0.5)
    for view in doc["views"][1:]:
        del view["tcp_pose"]
    obs = parse_observations(doc)
    assert pick_auto_method(obs) == "stereo"
    assert solve(obs)["method"].startswith("stereo-")


def test_unknown_method_names_the_choices() -> None:
    doc, _ = seed000_scene(np.random.default_rng(1))
    with pytest.raises(KeyError, match="known"):
        solve(parse_observations(doc), "bogus")
    assert {"affine", "stereo", "refine", "target"} <= set(METHODS)


def test_auto_uses_a_known_target_when_the_observations_carry_one() -> None:
    doc, truth = seed000_scene(np.random.default_rng(3), camera=seed000_pinhole_camera())
    assert pick_auto_method(parse_observations(doc)) == "refine"
    doc["target"] = {
        "name": "box",
        "points": {t: p.tolist() for t, p in zip(truth.track_ids, truth.points_base, strict=True)},
    }
    obs = parse_observations(doc)
    assert pick_auto_method(obs) == "target"
    result = solve(obs)
    assert result["method"] == "target" and result["verdict"] == "ok"
