"""The synthetic generator itself: its documents are valid and its truth is consistent."""

from __future__ import annotations

import numpy as np

from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations


def test_document_is_valid_and_projects_the_truth() -> None:
    rng = np.random.default_rng(0)
    camera = seed000_pinhole_camera()
    doc, truth = seed000_scene(rng, camera=camera)
    obs = parse_observations(doc)
    assert len(obs.views) == 12 and len(obs.track_ids) == 132
    # project the truth by hand (no OpenCV) and compare with what the generator wrote
    for view, T_base_tcp in zip(obs.views, truth.T_base_tcp, strict=True):
        np.testing.assert_allclose(view.T_base_tcp, T_base_tcp, atol=1e-12)
        T_camera_base = truth.T_camera_tcp @ np.linalg.inv(T_base_tcp)
        x = truth.points_base @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
        uv = (x @ camera.K.T)[:, :2] / x[:, 2:]
        got = np.array([view.points[t] for t in truth.track_ids])
        np.testing.assert_allclose(got, uv, atol=1e-9)
        assert np.all(x[:, 2] > 0.3) and np.all(x[:, 2] < 0.7)
        assert np.all((got > 0) & (got < [1280, 960]))


def test_points_tcp1_are_the_base_points_seen_from_view_1() -> None:
    _, truth = seed000_scene(np.random.default_rng(1))
    x = np.c_[truth.points_tcp1(), np.ones(len(truth.track_ids))] @ truth.T_base_tcp[0].T
    np.testing.assert_allclose(x[:, :3], truth.points_base, atol=1e-12)


def test_noise_outliers_and_missing_points() -> None:
    rng = np.random.default_rng(2)
    noisy, truth_n = seed000_scene(rng, noise_px=1.0, missing_fraction=0.1, outlier_tracks=4)
    assert len(truth_n.outlier_tracks) == 4
    counts = [len(v["points"]) for v in noisy["views"]]
    assert 0.8 * 132 < np.mean(counts) < 0.97 * 132
