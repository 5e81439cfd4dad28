"""The reference answers of the refinement's optimiser: what the solver before issue 14
(scipy's ``least_squares``) gave on a few problems, stored in
``tests/data/refine_engine_reference.json`` and compared with by
``test_engine_reference.py``.

The problems cover the paths of the default ``refine``: exact robot poses and
the robot-pose model, the distortion model selection (none chosen, and full_k3
chosen on the real set), the robust refit with mismatches dropped, real
detections. Per problem: the chosen distortion model, the stages' losses, the
inlier count, the physical parameters (K, distortion, hand-eye rotation vector
and translation, scene points, robot-pose corrections) and the covariance of
the non-point parameters (:func:`solver.refine.estimate_uncertainty`).

Made by running this file with the old solver on the path, from a worktree of
the commit before the change (the file records it)::

    git worktree add /tmp/before <commit>
    PYTHONPATH=/tmp/before OPENBLAS_NUM_THREADS=1 \
        python tests/solver/refine/engine_reference.py <commit>
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from sim_backend.rct_dataset import load_rct_dataset
from sim_backend.synthetic import PinholeCamera, seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.refine import (
    BAModel,
    camera_spec,
    estimate_uncertainty,
    fit_model,
    flatten_observations,
    initial_state,
    pose_prior,
)
from solver.refine.optimiser import full_state, inlier_mask

DATA = Path(__file__).resolve().parents[2] / "data"
REFERENCE = DATA / "refine_engine_reference.json"
DIST = np.array([-0.12, 0.05, 0.0008, -0.0006, 0.0])


def problems() -> dict[str, tuple[dict[str, Any], str]]:
    """Name -> (observation document, robot_pose_sigma)."""
    pinhole = seed000_pinhole_camera()
    doc, _ = seed000_scene(np.random.default_rng(0), camera=pinhole, noise_px=0.5)
    mismatched, _ = seed000_scene(
        np.random.default_rng(7),
        camera=PinholeCamera(pinhole.K, DIST),
        noise_px=0.5,
        outlier_tracks=4,
    )
    real = load_rct_dataset(DATA / "robot_cal_tools_10x10").observations
    return {
        "12x132 exact": (doc, "exact"),
        "12x132 default": (doc, "default"),
        "12x132 mismatches, distortion": (mismatched, "default"),
        "15x100 real default": (real, "default"),
    }


def figures(doc: dict[str, Any], sigma: str, **options: Any) -> dict[str, Any]:
    """The default refine's answer on ``doc`` (as :func:`solver.refine.solve_refine`
    runs it: the closed-form start, the distortion model by ``auto``, robust)."""
    obs = parse_observations(doc)
    problem = flatten_observations(obs)
    state, verdict, _ = initial_state(obs, problem, "auto", 0.5)
    assert state is not None, verdict
    model = BAModel(camera_spec(obs), None, pose_prior(sigma))
    outcome, model, diag = fit_model(problem.data, model, state, "auto", True, **options)
    unc = estimate_uncertainty(outcome)
    s = full_state(outcome)
    params = {
        "K": s.camera.K[[0, 1, 0, 1, 0], [0, 1, 2, 2, 1]].tolist(),  # fx fy cx cy skew
        "dist": np.asarray(s.camera.dist, float).tolist(),
        "rotvec_camera_tcp": Rotation.from_matrix(s.R_camera_tcp).as_rotvec().tolist(),
        "t_camera_tcp": s.t_camera_tcp.tolist(),
        "points_base": s.points_base.ravel().tolist(),
        "corrections": [] if s.corrections is None else s.corrections.ravel().tolist(),
    }
    return {
        "model": diag["model"],
        "stages": [st.loss for st in outcome.stages],
        "inliers": int(inlier_mask(outcome).sum()),
        "kept_points": outcome.point_index.tolist(),  # the rest: the robust stage's estimate
        "parameters": params,
        "names": unc.names,
        "covariance": unc.covariance.tolist(),
    }


def main() -> None:
    out = {
        "made_by": "tests/solver/refine/engine_reference.py, the solver of commit "
        f"{sys.argv[1] if len(sys.argv) > 1 else 'unknown'} (scipy least_squares)",
        "problems": {name: figures(doc, sigma) for name, (doc, sigma) in problems().items()},
    }
    REFERENCE.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
