"""The general initialisation (solver/refine/initialise.py): its linear pieces exact on
zero-noise data, and the whole chain close enough to the truth for the
refinement on planar and 3-D scenes."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import (
    planar_scene,
    random_hand_eye,
    seed000_pinhole_camera,
    seed000_scene,
    simulate,
    viewing_poses,
)
from solver.documents.observations import parse_observations
from solver.refine.initialise import (
    TrackedPoints,
    ViewPair,
    camera_poses,
    camera_rotation_candidates,
    collapsed_view,
    hand_eye_rotation,
    initialise,
    translation_and_points,
    triangulate,
)


def _tracked(doc: dict) -> tuple[TrackedPoints, np.ndarray, list[str]]:
    obs = parse_observations(doc)
    ids = obs.track_ids
    index = {t: j for j, t in enumerate(ids)}
    uv, v, p = [], [], []
    for i, view in enumerate(obs.views):
        for tid, x in view.points.items():
            uv.append(x)
            v.append(i)
            p.append(index[tid])
    return (
        TrackedPoints(np.array(uv), np.array(v), np.array(p), len(ids)),
        obs.T_base_tcp_all(),
        ids,
    )


def _planar(rng: np.random.Generator, noise: float = 0.0):
    pts = planar_scene(rng, 100, 0.25)
    T_base_camera = viewing_poses(rng, pts.mean(axis=0), 12, 0.6, np.array([0.2, 0.1, -1.0]))
    return simulate(rng, pts, T_base_camera, random_hand_eye(rng), seed000_pinhole_camera(), noise)


def _rot_err_deg(R: np.ndarray, R_true: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R @ R_true.T).magnitude()))


def test_linear_pieces_are_exact_on_zero_noise_data() -> None:
    rng = np.random.default_rng(0)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera())
    tracked, T_base_tcp, ids = _tracked(doc)
    K = truth.camera.K
    X_true = truth.points_base[[truth.track_ids.index(t) for t in ids]]
    # triangulation with the true cameras
    X, ok = triangulate(tracked, K, None, camera_poses(T_base_tcp, truth.T_camera_tcp))
    assert ok.all() and np.max(np.abs(X - X_true)) < 1e-10
    # hand-eye translation and points with the true K and rotation
    t, X2, cond = translation_and_points(tracked, K, truth.R_camera_tcp, T_base_tcp)
    assert np.max(np.abs(t - truth.T_camera_tcp[:3, 3])) < 1e-10
    assert np.max(np.abs(X2 - X_true)) < 1e-10 and np.isfinite(cond)
    # rotation-only hand-eye from conjugate rotations
    R_B = Rotation.random(5, random_state=1).as_matrix()
    R_A = truth.R_camera_tcp @ R_B @ truth.R_camera_tcp.T
    assert _rot_err_deg(hand_eye_rotation(R_A, R_B), truth.R_camera_tcp) < 1e-9


def test_planar_scene_initialises_near_the_truth() -> None:
    for seed, noise in ((1, 0.0), (2, 0.5)):
        doc, truth = _planar(np.random.default_rng(seed), noise)
        tracked, T_base_tcp, _ = _tracked(doc)
        ini = initialise(tracked, T_base_tcp, (1280, 960))
        assert ini.verdict == "ok"
        assert ini.diagnostics["planar_pairs"] == ini.diagnostics["pairs"] > 10
        assert _rot_err_deg(ini.R_camera_tcp, truth.R_camera_tcp) < 3.0
        assert np.linalg.norm(ini.t_camera_tcp - truth.T_camera_tcp[:3, 3]) < 0.1
        assert abs(ini.K[0, 0] / truth.camera.K[0, 0] - 1) < 0.35


def test_three_dimensional_scene_initialises_from_essential_matrices() -> None:
    doc, truth = seed000_scene(
        np.random.default_rng(3), camera=seed000_pinhole_camera(), noise_px=0.5
    )
    tracked, T_base_tcp, _ = _tracked(doc)
    ini = initialise(tracked, T_base_tcp, (1280, 960))
    assert ini.verdict == "ok" and ini.diagnostics["planar_pairs"] == 0
    assert _rot_err_deg(ini.R_camera_tcp, truth.R_camera_tcp) < 10.0
    assert ini.diagnostics["in_front_fraction"] == 1.0


def test_known_focal_length_is_used_alone() -> None:
    doc, truth = _planar(np.random.default_rng(4))
    tracked, T_base_tcp, _ = _tracked(doc)
    ini = initialise(tracked, T_base_tcp, (1280, 960), focal_px=1500.0)
    assert len(ini.diagnostics["candidates"]) == 1
    assert _rot_err_deg(ini.R_camera_tcp, truth.R_camera_tcp) < 1.0


def test_too_few_rotating_pairs_is_degenerate() -> None:
    rng = np.random.default_rng(5)
    doc, _ = _planar(rng)
    doc["views"] = doc["views"][:2]
    tracked, T_base_tcp, _ = _tracked(doc)
    assert initialise(tracked, T_base_tcp, (1280, 960)).verdict == "degenerate_motion"


def test_a_collapsed_view_is_left_out_and_opencv_failures_give_no_candidate() -> None:
    """Every point of one view at one pixel made findEssentialMat's polynomial
    solver assert (cv2.error out of the solver). The view is now left out
    with its reason, the other four decide; a pair with such a view gives no
    rotation candidate instead of an exception."""
    doc, truth = seed000_scene(
        np.random.default_rng(0), camera=seed000_pinhole_camera(), n_views=5, n_points=24
    )
    tracked, T_base_tcp, _ = _tracked(doc)
    uv = tracked.uv.copy()
    uv[tracked.view == 0] = [640.0, 480.0]
    collapsed = TrackedPoints(uv, tracked.view, tracked.point, tracked.n_points)
    ini = initialise(collapsed, T_base_tcp, (1280, 960))
    assert ini.verdict == "ok"
    [ex] = ini.diagnostics["excluded_views"]
    assert ex["view"] == 0 and ex["reason"].startswith("collapsed_view") and ex["points"] == 24
    assert _rot_err_deg(ini.R_camera_tcp, truth.R_camera_tcp) < 10.0
    assert collapsed_view(uv[tracked.view == 1]) is None
    assert collapsed_view(uv[tracked.view == 0][:1]) is None  # one point is not a collapse
    # the OpenCV guard itself: the pair (0, 1) as it was before the exclusion
    a, b = (tracked.view == 0), (tracked.view == 1)
    assert np.array_equal(tracked.point[a], tracked.point[b])
    B = np.linalg.inv(T_base_tcp[1]) @ T_base_tcp[0]
    pair = ViewPair(0, 1, uv[a], uv[b], B[:3, :3], None, float("inf"))
    assert camera_rotation_candidates(pair, truth.camera.K) == []
