"""The refinement's covariance with errors correlated along a track (solver.refine.uncertainty)."""

from __future__ import annotations

import numpy as np

from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.refine import solve_refine


def _scene(offset_px: float, noise_px: float, seed: int = 7):
    rng = np.random.default_rng(seed)
    doc, _ = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=noise_px)
    tracks = sorted({t for v in doc["views"] for t in v["points"]})
    # each track's points slid by the same offset in every view after the first (a
    # tracked point that is not the first view's point on the surface)
    slide = dict(zip(tracks, rng.normal(0.0, offset_px, (len(tracks), 2)), strict=True))
    for view in doc["views"][1:]:
        for t, uv in view["points"].items():
            view["points"][t] = [uv[0] + slide[t][0], uv[1] + slide[t][1]]
    return parse_observations(doc)


def test_errors_that_follow_a_track_inflate_the_stated_uncertainty() -> None:
    """Independent noise: the clustered covariance agrees with sigma^2 (J^T J)^-1 (an
    inflation near 1); the same scene with each track slid by 0.5 px after its first
    view: the stated 1-sigma grows (1.28 and 1.37 on seeds 7 and 8, against 1.04 and
    1.10 for independent noise)."""
    iid = solve_refine(_scene(0.0, 0.5), robot_pose_sigma="exact")
    slid = solve_refine(_scene(0.5, 0.1), robot_pose_sigma="exact")
    assert iid["verdict"] == "ok" and slid["verdict"] == "ok"
    inflation_iid = iid["diagnostics"]["track_correlation_inflation"]
    inflation_slid = slid["diagnostics"]["track_correlation_inflation"]
    assert 1.0 <= inflation_iid < 1.15
    assert inflation_slid > 1.2 and inflation_slid > inflation_iid + 0.15
