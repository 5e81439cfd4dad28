"""What the refinement cannot observe is said, not silently fixed: distortion from
points in a central disc of the image (solver/refine/method.py)."""

from __future__ import annotations

import numpy as np

from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.refine import solve_refine


def test_distortion_from_points_in_a_central_disc_is_reported_unobservable() -> None:
    doc, _ = seed000_scene(np.random.default_rng(5), camera=seed000_pinhole_camera(), noise_px=0.3)
    result = solve_refine(parse_observations(doc), robot_pose_sigma="exact")
    selection = result["diagnostics"]["distortion_selection"]
    assert selection["model"] == "none" and selection["coverage"] < 0.5
    assert "distortion_unobservable" in result["warnings"]
    assert "not observable" in selection["fixed"]


def test_points_spread_over_the_image_measure_the_distortion() -> None:
    doc, _ = seed000_scene(
        np.random.default_rng(6),
        camera=seed000_pinhole_camera(np.array([-0.1, 0.03, 0.0, 0.0, 0.0])),
        noise_px=0.3,
        box_size=(0.3, 0.25, 0.25),
    )
    result = solve_refine(parse_observations(doc), robot_pose_sigma="exact")
    selection = result["diagnostics"]["distortion_selection"]
    assert selection["coverage"] >= 0.5 and selection["model"] != "none"
    assert "distortion_unobservable" not in result["warnings"]
