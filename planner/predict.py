"""The predicted conditioning and accuracy of a plan: seed 000's systems simulated on it.

Before anything moves, the planned TCP poses are "observed" in simulation: a
scene model (points on three faces of a cube inscribed in the stated scene
ball, :func:`planner.scene.box_faces_scene`) is projected through the
nominal mount into an exact affine camera equivalent to the stated field of
view at the start's distance (seed 000, section 2), and

- the noise-free systems give the conditioning: the singular values of eq. (9)
  (:func:`solver.affine.solve_eq9`) and of eq. (10)
  (:func:`solver.affine.solve_eq10`), and the motions' own test
  (:func:`solver.affine.analyse_motions`);
- a Monte Carlo at the stated pixel noise, solved by the affine method itself
  (:func:`solver.affine.solve_affine_arrays`), gives the expected hand-eye
  rotation error (median and 90th percentile, degrees) and how often the
  solver would refuse or flip;
- one noise-free solve through a pinhole camera of the same field of view
  gives the affine model's perspective bias (docs/seed_notes.md);
- the Fisher information of the refinement itself
  (:func:`planner.bound.refinement_bound`: the bundle adjustment's Jacobian at
  the nominal tracked scene through the pinhole camera, the poses exact, the
  scene points eliminated) gives the Cramér-Rao bound of the answer a user gets:
  1-sigma of the hand-eye rotation, of the camera centre in the TCP frame and of
  fx.

Frames: ``T_base_tcp`` ``(n, 4, 4)``; ``T_camera_tcp`` maps TCP-frame
coordinates to camera-frame ones; motions ``B_1i = T_i^-1 T_1``.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from planner import margins as mg
from planner.bound import refinement_bound
from planner.scene import box_faces_scene
from planner.views import ViewCamera, scene_in_camera
from solver.affine import (
    affine_factorization,
    analyse_motions,
    solve_affine_arrays,
    solve_eq9,
    solve_eq10,
)
from solver.camera_model import AffineCamera, project
from solver.poses import motion_tcp1_to_tcpi


@dataclass(frozen=True)
class SceneModel:
    """What the planner assumes of the cell: the scene ball, the camera, the mount."""

    centre_base: np.ndarray
    radius: float
    camera: ViewCamera
    T_camera_tcp: np.ndarray

    def camera_poses(self, T_base_tcp: np.ndarray) -> np.ndarray:
        """``T_base_camera`` of every TCP pose ``(n, 4, 4)``."""
        return T_base_tcp @ np.linalg.inv(self.T_camera_tcp)

    def points(self, rng: np.random.Generator, k: int = mg.PREDICTION_TRACKS) -> np.ndarray:
        """``k`` scene points (base frame) on three faces of the cube inscribed in the ball."""
        side = 2.0 * self.radius / math.sqrt(3.0)
        return box_faces_scene(rng, k, (side, side, side), self.centre_base)

    def affine_camera(self, depth: float) -> AffineCamera:
        """The exact affine camera equivalent to the pinhole at ``depth`` (weak perspective)."""
        return AffineCamera(np.diag(self.camera.focal_px / depth), self.camera.centre_px.copy())

    def pinhole_camera(self) -> PinholeProjection:
        """The stated pinhole camera, without distortion (:func:`solver.camera_model.project`)."""
        return PinholeProjection(self.camera.K.copy())


@dataclass(frozen=True)
class PinholeProjection:
    """A pinhole camera ``K`` as :func:`observe` projects through it."""

    K: np.ndarray

    def project(self, x_camera: np.ndarray) -> np.ndarray:
        return project(x_camera, self.K)


def observe(
    T_base_camera: np.ndarray, points_base: np.ndarray, camera: AffineCamera | PinholeProjection
) -> np.ndarray:
    """Noise-free image points ``(n, k, 2)`` of ``points_base`` in every view."""
    uv = []
    for T in T_base_camera:
        x_camera = (points_base - T[:3, 3]) @ T[:3, :3]
        uv.append(camera.project(x_camera))
    return np.stack(uv)


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R_est @ R_true.T).magnitude()))


def start_depth(scene: SceneModel, T_base_tcp: np.ndarray) -> float:
    """Distance of the scene centre along the first view's optical axis."""
    T_base_camera = scene.camera_poses(T_base_tcp[:1])[0]
    return float(scene_in_camera(T_base_camera, scene.centre_base)[2])


def conditioning(T_base_tcp: np.ndarray, scene: SceneModel, depth: float) -> dict[str, Any]:
    """The noise-free systems of seed 000 on these poses: eq. (9), eq. (10), the motions."""
    B = motion_tcp1_to_tcpi(T_base_tcp)
    R, t = B[:, :3, :3], B[:, :3, 3]
    motions = analyse_motions(R, t)
    out: dict[str, Any] = {
        "motions": {
            "rotation_angles_deg": motions.angles_deg.tolist(),
            "max_axis_angle_deg": motions.max_axis_angle_deg,
            "max_screw_fraction": motions.screw_fraction,
            "fixed_point_residual": motions.fixed_point_residual,
        }
    }
    rng = np.random.default_rng(0)
    uv = observe(scene.camera_poses(T_base_tcp), scene.points(rng), scene.affine_camera(depth))
    fact = affine_factorization(uv)
    X1, s9 = solve_eq9(fact.N, R)
    out["eq9_singular_values"] = s9.tolist()
    out["eq9_second_smallest_relative"] = float(s9[-2] / s9[0]) if s9[0] > 0 else 0.0
    _, _, s10 = solve_eq10(fact.N, fact.n, X1, R, t)
    out["eq10_singular_values"] = s10.tolist()
    out["eq10_condition"] = float(s10[0] / s10[-1]) if s10[-1] > 0 else math.inf
    return out


def perspective_bias(T_base_tcp: np.ndarray, scene: SceneModel) -> tuple[float | None, str]:
    """Noise-free hand-eye rotation error of the affine method through a pinhole camera
    of the stated field of view, and the solver's verdict there."""
    rng = np.random.default_rng(1)
    uv = observe(scene.camera_poses(T_base_tcp), scene.points(rng), scene.pinhole_camera())
    sol = solve_affine_arrays(uv, T_base_tcp)
    if sol.verdict != "ok" or sol.R_camera_tcp is None:
        return None, sol.verdict
    return rotation_error_deg(sol.R_camera_tcp, scene.T_camera_tcp[:3, :3]), sol.verdict


def monte_carlo(
    T_base_tcp: np.ndarray,
    scene: SceneModel,
    noise_px: float,
    seed: int,
    trials: int = mg.PREDICTION_TRIALS,
) -> dict[str, Any]:
    """The affine method solved on ``trials`` noisy simulated observation sets."""
    depth = start_depth(scene, T_base_tcp)
    T_base_camera = scene.camera_poses(T_base_tcp)
    camera = scene.affine_camera(depth)
    rng = np.random.default_rng(seed)
    errors, verdicts = [], Counter()
    for _ in range(trials):
        uv = observe(T_base_camera, scene.points(rng), camera)
        uv = uv + rng.normal(0.0, noise_px, uv.shape) if noise_px > 0 else uv
        sol = solve_affine_arrays(uv, T_base_tcp)
        verdicts[sol.verdict] += 1
        if sol.verdict == "ok" and sol.R_camera_tcp is not None:
            errors.append(rotation_error_deg(sol.R_camera_tcp, scene.T_camera_tcp[:3, :3]))
    ok = len(errors)
    err = np.asarray(errors)
    return {
        "rotation_error_deg": float(np.median(err)) if ok else None,
        "rotation_error_p90_deg": float(np.percentile(err, 90)) if ok else None,
        "solver_ok_fraction": ok / trials,
        "flip_fraction": float(np.mean(err > 90.0)) if ok else None,
        "solver_verdicts": dict(verdicts),
        "trials": trials,
        "tracks": mg.PREDICTION_TRACKS,
        "noise_px": noise_px,
    }


def predict(
    T_base_tcp: np.ndarray, scene: SceneModel, noise_px: float, seed: int, stereo: bool = False
) -> dict[str, Any]:
    """Everything above for one plan (see the module docstring); JSON-ready values, the
    same keys always (``None`` where nothing can be predicted: fewer than two poses, or
    the scene not in front of the first camera)."""
    depth = start_depth(scene, T_base_tcp)
    out: dict[str, Any] = {
        "motions": None,
        "eq9_singular_values": None,
        "eq9_second_smallest_relative": None,
        "eq10_singular_values": None,
        "eq10_condition": None,
        "rotation_error_deg": None,
        "rotation_error_p90_deg": None,
        "solver_ok_fraction": None,
        "flip_fraction": None,
        "solver_verdicts": {},
        "trials": 0,
        "tracks": mg.PREDICTION_TRACKS,
        "noise_px": noise_px,
        "perspective_bias_deg": None,
        "perspective_solver_verdict": None,
        "refinement_bound": None,
        "model": {
            "camera": "affine, equivalent to the stated field of view at the start's distance",
            "scene": "points on three faces of the cube inscribed in the scene ball",
            "start_depth_m": depth,
            "focal_px": scene.camera.focal_px.tolist(),
        },
    }
    if not depth > scene.radius or len(T_base_tcp) < 2:
        return out
    out.update(conditioning(T_base_tcp, scene, depth))
    out.update(monte_carlo(T_base_tcp, scene, noise_px, seed))
    out["perspective_bias_deg"], out["perspective_solver_verdict"] = perspective_bias(
        T_base_tcp, scene
    )
    out["refinement_bound"] = refinement_bound(T_base_tcp, scene, noise_px, seed, stereo)
    return out
