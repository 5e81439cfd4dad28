"""A known camera (an OAK's factory calibration) as the refinement's start and prior
(solver/refine/start.py's initial_state_factory, solver/refine/factory.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.presentation import present
from sim_backend.stereo_rig import seed001_scene
from sim_backend.synthetic import PinholeCamera, seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.factory_prior import FactoryCamera, FactoryRig
from solver.refine import solve_refine
from solver.refine.factory import fuse

DIST = np.array([-0.12, 0.05, 0.0008, -0.0006, 0.0])


def _scene(noise_px: float, seed: int = 2):
    camera = PinholeCamera(seed000_pinhole_camera().K, DIST)
    rng = np.random.default_rng(seed)
    return seed000_scene(rng, camera=camera, noise_px=noise_px, box_size=(0.2, 0.16, 0.16))


def test_an_exact_factory_start_recovers_the_truth() -> None:
    doc, truth = _scene(0.0)
    rig = FactoryRig({"left": FactoryCamera(truth.camera.K, truth.camera.dist)})
    res = solve_refine(parse_observations(doc), factory=rig)
    assert res["verdict"] == "ok"
    assert res["start"] == "factory"
    assert res["diagnostics"]["initialisation"]["method"] == "factory"
    R = np.array(res["hand_eye"]["R_camera_tcp"])
    rot = np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude())
    t_err = np.linalg.norm(np.array(res["hand_eye"]["t_camera_tcp"]) - truth.T_camera_tcp[:3, 3])
    assert rot < 1e-9 and t_err < 1e-9
    assert np.max(np.abs(np.array(res["intrinsics"]["K"]) - truth.camera.K)) < 1e-9
    assert np.max(np.abs(np.array(res["intrinsics"]["dist"]) - DIST)) < 1e-9
    assert "prior" not in res["intrinsics"]  # a start only: every intrinsic estimated
    rows = {r["name"]: r for r in res["diagnostics"]["factory_comparison"]}
    assert abs(rows["left.fx"]["difference"]) < 1e-9 and rows["left.fx"]["factory"] == 1500.0


def test_an_exact_factory_start_of_a_stereo_rig_recovers_the_truth() -> None:
    doc, truth = seed001_scene(np.random.default_rng(30), n_views=8, n_points=60)
    cams = {"left": truth.rig.left, "right": truth.rig.right}
    rig = FactoryRig(
        {k: FactoryCamera(c.K, np.zeros(5)) for k, c in cams.items()}, truth.rig.T_right_left
    )
    res = solve_refine(parse_observations(doc), distortion="none", factory=rig)
    assert res["verdict"] == "ok" and res["start"] == "factory"
    for side, K in (("left", res["intrinsics"]["K"]), ("right", res["intrinsics"]["right"]["K"])):
        assert np.max(np.abs(np.array(K) - cams[side].K)) < 1e-9
    t_rl = np.array(res["hand_eye"]["right_left"]["t_right_left"])
    assert np.max(np.abs(t_rl - truth.rig.T_right_left[:3, 3])) < 1e-9


def test_a_prior_with_a_small_sigma_pulls_fx_to_the_prior() -> None:
    doc, truth = _scene(0.3)
    obs = parse_observations(doc)
    free = solve_refine(obs)
    K_factory = truth.camera.K.copy()
    K_factory[0, 0] += 20.0  # a factory fx 20 px off, known to 0.05 px
    rig = FactoryRig({"left": FactoryCamera(K_factory, DIST)}, sigma={"left.fx": 0.05})
    res = solve_refine(obs, factory=rig)
    assert res["verdict"] == "ok"
    s_free = free["intrinsics"]["uncertainty"]["fx"]
    expected, s_post = fuse(free["intrinsics"]["fx"], s_free, K_factory[0, 0], 0.05)
    assert res["intrinsics"]["fx"] == pytest.approx(expected, abs=0.05 * s_free)
    assert abs(res["intrinsics"]["fx"] - K_factory[0, 0]) < 0.01 * 20.0
    assert res["intrinsics"]["uncertainty"]["fx"] == pytest.approx(s_post)
    assert res["intrinsics"]["prior"] == ["fx"]
    assert "fx" not in res["intrinsics"]["estimated"] and "fy" in res["intrinsics"]["estimated"]
    rows = {r.name: r for r in present(res).section("camera").rows}
    assert rows["fx"].status == "prior" and rows["fy"].status == "estimated"


def test_a_wide_prior_leaves_the_free_estimate() -> None:
    doc, truth = _scene(0.3)
    obs = parse_observations(doc)
    free = solve_refine(obs)
    rig = FactoryRig({"left": FactoryCamera(truth.camera.K, DIST)}, sigma={"left.fx": 1e6})
    res = solve_refine(obs, factory=rig)
    s_free = free["intrinsics"]["uncertainty"]["fx"]
    assert res["intrinsics"]["fx"] == pytest.approx(free["intrinsics"]["fx"], abs=0.05 * s_free)
    assert res["intrinsics"]["uncertainty"]["fx"] == pytest.approx(s_free, rel=1e-6)


def test_fuse_is_the_inverse_variance_mean() -> None:
    assert fuse(10.0, 1.0, 20.0, 1.0) == pytest.approx((15.0, np.sqrt(0.5)))
    assert fuse(10.0, 1.0, 20.0, 0.0) == (20.0, 0.0)
    assert fuse(10.0, float("nan"), 20.0, 2.0) == (20.0, 2.0)
