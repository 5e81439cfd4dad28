"""Perspective refinement: a bundle adjustment with the robot motions known.

Beyond the seeds (issue 4). The closed forms (seed 000's affine method,
seed 001's stereo closed form, or :mod:`solver.refine.initialise` for planar
scenes) give initial values; the bundle adjustment fits the full perspective
model by maximum likelihood and reports how far to trust every parameter.

Model (frames named as everywhere in motioncal). For a scene point ``X`` in
the robot base frame seen in view ``i``:

- ``x_tcp = T_tcp_base_i X`` with ``T_tcp_base_i`` the inverse of the
  reported TCP pose; optionally corrected, ``y = R(phi_i) x_tcp + rho_i``, by
  a small per-view robot pose error ``(phi_i, rho_i)`` with a Gaussian prior;
- ``x_camera = R_camera_tcp y + t_camera_tcp``; for a stereo rig the right
  camera sees ``x_right = R_right_left x_camera + t_right_left``;
- pixels by OpenCV's pinhole model with distortion (:mod:`solver.camera_model`).

Unknowns: ``K`` (fx, fy, cx, cy; skew optional; fy tied to fx when the
aspect ratio is given), the chosen distortion coefficients, ``T_camera_tcp``
(rotation and translation: the perspective camera makes the translation
observable), the right camera and ``T_right_left`` for a stereo rig, and the
scene: the points in the base frame, or, with a known target
(:mod:`solver.target`), the target's pose ``T_base_target`` alone. The
robot motions have no gauge freedom to remove: the Fisher information is full
rank (docs/seed_notes.md, "Refinement").

The modules, in the order of the data flow:

- :mod:`~solver.refine.model`: the data and the model (what is observed, what is estimated);
- :mod:`~solver.refine.layout`: the parameter vector (rotations ``R = exp([w]_x) R_0``);
- :mod:`~solver.refine.jacobian`: the objective, residuals and analytic sparse Jacobian;
- :mod:`~solver.refine.schur`: the normal equations with the points eliminated, the damped step;
- :mod:`~solver.refine.optimiser`: Levenberg-Marquardt stages, robust loss, outliers;
- :mod:`~solver.refine.progress`: the stages and iterations reported while it runs;
- :mod:`~solver.refine.uncertainty`: ``sigma^2 (J^T J)^-1`` by a Schur complement;
- :mod:`~solver.refine.distortion`: the distortion model by BIC and a score test;
- :mod:`~solver.refine.initialise`, :mod:`~solver.refine.start`: initial values;
- :mod:`~solver.refine.result`: the result document and its verdict;
- :mod:`~solver.refine.method`: :func:`solve_refine`;
- :mod:`~solver.refine.thresholds`: the numbers behind the verdicts.
"""

from solver.refine.distortion import DISTORTION_MODELS, fit_model, predicted_bic_gain
from solver.refine.jacobian import Objective, pixel_residuals
from solver.refine.layout import Layout, Reference, make_reference, pack, unpack
from solver.refine.method import camera_spec, exclude_collapsed_views, pose_prior, solve_refine
from solver.refine.model import (
    BAData,
    BAModel,
    BAState,
    CameraSpec,
    CameraState,
    Observed,
    Problem,
    corrected_tcp_from_base,
    flatten_observations,
)
from solver.refine.optimiser import BAOutcome, Engine, JacobianKind, StageReport, bundle_adjust
from solver.refine.progress import Progress, ProgressEvent
from solver.refine.result import assess, refinement_result
from solver.refine.start import initial_from_affine, initial_state, initial_state_stereo
from solver.refine.uncertainty import Uncertainty, estimate_uncertainty

__all__ = [
    "DISTORTION_MODELS",
    "BAData",
    "BAModel",
    "BAOutcome",
    "BAState",
    "CameraSpec",
    "CameraState",
    "Engine",
    "JacobianKind",
    "Layout",
    "Objective",
    "Observed",
    "Problem",
    "Progress",
    "ProgressEvent",
    "Reference",
    "StageReport",
    "Uncertainty",
    "assess",
    "bundle_adjust",
    "camera_spec",
    "corrected_tcp_from_base",
    "estimate_uncertainty",
    "exclude_collapsed_views",
    "fit_model",
    "flatten_observations",
    "initial_from_affine",
    "initial_state",
    "initial_state_stereo",
    "make_reference",
    "pack",
    "pixel_residuals",
    "pose_prior",
    "predicted_bic_gain",
    "refinement_result",
    "solve_refine",
    "unpack",
]
