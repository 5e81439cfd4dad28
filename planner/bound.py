"""The refinement's Cramér-Rao bound on planned poses, and how a plan is scored by it.

The answer a user gets is the bundle adjustment's (:mod:`solver.refine`), so a plan
is judged by that estimator's Fisher information on the planned poses: ``J^T J`` of
the reprojection residuals at the nominal scene, camera and mount (the robot poses
exact; fx, fy, cx, cy, the lens distortion the routine fits
(:data:`~planner.margins.BOUND_DISTORTION`, at zero) and the full hand-eye estimated),
the scene points eliminated by the Schur complement
(:func:`solver.refine.uncertainty.information_of`). Its inverse times the pixel
variance is the Cramér-Rao bound, reported as the 1-sigma of the hand-eye rotation
(deg, the root of the trace of its block), of the camera centre in the TCP frame (mm,
``c = -R^T t``) and of fx (%).

The scene is what the routine's tracker tracks (:func:`planner.scene.image_scene`):
points over the start image on a table at the stated scene's distance, with relief,
each observed in the views where it stays inside the image (the tracks are those of
the first view, :mod:`tracking`: a point that leaves the image is lost), sized by the
measurements on the simulated cell (:mod:`planner.margins`, "the
refinement's bound"). The affine closed form's prediction keeps its own small scene
(:meth:`planner.predict.SceneModel.points`, seed 000's relief limit).

A plan's *accuracy score* is the worst of the three 1-sigma over the accuracy asked
for (:class:`~solver.documents.plan_request.PlanAccuracy`, or
:data:`~planner.margins.DEFAULT_ACCURACY` when none is): below 1 the plan reaches it.

Frames: ``T_base_tcp`` ``(n, 4, 4)``, the first the start; ``T_camera_tcp`` maps
TCP-frame coordinates to camera-frame ones.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from planner import margins as mg
from planner.scene import image_scene
from solver.documents.plan_request import PlanAccuracy, PlanRequest
from solver.refine.distortion import DISTORTION_MODELS
from solver.refine.jacobian import Objective
from solver.refine.layout import make_reference, pack
from solver.refine.model import BAData, BAModel, BAState, CameraSpec, CameraState, Observed
from solver.refine.uncertainty import information_of

if TYPE_CHECKING:  # predict.py reports the bound: no import cycle at run time
    from planner.predict import SceneModel

BOUND_KEYS = ("rotation_deg", "camera_centre_mm", "fx_pct")
"""The bound's figures, named as :class:`PlanAccuracy`'s fields."""


def fisher_bound(
    T_base_tcp: np.ndarray,
    points_base: np.ndarray,
    K: np.ndarray,
    T_camera_tcp: np.ndarray,
    noise_px: float,
    image_size: tuple[int, int] | None = None,
) -> dict[str, float] | None:
    """The bound (module docstring) for points ``(k, 3)`` through the camera ``K`` (its
    distortion, zero, estimated), each seen in every view where it falls inside the
    image (``image_size``, ``(width, height)``; without it, in every view); ``None``
    when a point is behind a camera or the information is singular."""
    T_camera_base = np.linalg.inv(np.asarray(T_base_tcp, float) @ np.linalg.inv(T_camera_tcp))
    x_camera = (
        np.einsum("vij,kj->vki", T_camera_base[:, :3, :3], points_base)
        + T_camera_base[:, None, :3, 3]
    )
    if not np.all(x_camera[..., 2] > 0):
        return None
    uv = (x_camera[..., :2] / x_camera[..., 2:]) @ K[:2, :2].T + K[:2, 2]
    n, k = uv.shape[:2]
    observed = Observed(uv.reshape(-1, 2), np.repeat(np.arange(n), k), np.tile(np.arange(k), n))
    if image_size is not None:  # a point that leaves the image is not tracked there
        inside = np.all((uv >= 0) & (uv <= np.asarray(image_size, float) - 1), axis=-1)
        inside &= inside.sum(axis=0) >= 2  # a point seen once is not located
        observed = observed.subset(inside.ravel())
    data = BAData(observed, np.asarray(T_base_tcp, float), k)
    R, t = T_camera_tcp[:3, :3], T_camera_tcp[:3, 3]
    state = BAState(CameraState(np.asarray(K, float).copy(), np.zeros(5)), R, t, points_base)
    model = BAModel(CameraSpec(dist_terms=DISTORTION_MODELS[mg.BOUND_DISTORTION]))
    ref = make_reference(state, model)
    objective = Objective(data, model, ref)
    S = information_of(objective, pack(state, objective.layout, ref))[0]
    mask = objective.layout.is_point_column()
    names = [name for name, m in zip(objective.layout.names, mask, strict=True) if not m]
    if not np.all(np.isfinite(S)):
        return None
    try:
        S_inv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return None
    return _figures(noise_px**2 * S_inv, names, T_camera_tcp, K[0, 0])


def _figures(
    cov: np.ndarray, names: list[str], T_camera_tcp: np.ndarray, fx_px: float
) -> dict[str, float] | None:
    """The rotation (deg), camera-centre (mm) and fx (%) 1-sigma of a covariance."""
    R, t = T_camera_tcp[:3, :3], T_camera_tcp[:3, 3]
    he = [names.index(f"hand_eye.{a}") for a in ("wx", "wy", "wz", "tx", "ty", "tz")]
    C = cov[np.ix_(he, he)]
    skew_t = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    J_c = np.hstack([-R.T @ skew_t, -R.T])  # c = -R^T t under R <- exp([w]x) R
    fx = names.index("fx")
    if not (np.all(np.isfinite(C)) and np.all(np.diag(C) >= 0) and cov[fx, fx] >= 0):
        return None
    return {
        "rotation_deg": float(np.degrees(np.sqrt(np.trace(C[:3, :3])))),
        "camera_centre_mm": float(1000 * np.sqrt(max(np.trace(J_c @ C @ J_c.T), 0.0))),
        "fx_pct": float(100 * np.sqrt(cov[fx, fx]) / fx_px),
    }


def nominal_tracks(scene: SceneModel, T_base_tcp: np.ndarray, seed: int) -> np.ndarray:
    """The tracked points the bound assumes (base frame): over the start image, on a
    table at the scene centre's depth, with relief."""
    T_base_camera = scene.camera_poses(np.asarray(T_base_tcp)[:1])[0]
    distance = float((scene.centre_base - T_base_camera[:3, 3]) @ T_base_camera[:3, 2])
    return image_scene(
        np.random.default_rng(seed),
        mg.BOUND_TRACKS,
        scene.camera.K,
        scene.camera.image_size,
        T_base_camera,
        distance,
        mg.TRACKED_IMAGE_FRACTION,
        mg.TRACKED_RELIEF * scene.radius,
    )


def refinement_bound(
    T_base_tcp: np.ndarray, scene: SceneModel, noise_px: float, seed: int
) -> dict[str, float] | None:
    """The refinement's Cramér-Rao bound on the planned poses at the nominal tracked
    scene (:func:`nominal_tracks`), camera and mount; ``None`` when the views do not all
    see the scene or the information is singular."""
    points = nominal_tracks(scene, T_base_tcp, seed)
    camera = scene.camera
    return fisher_bound(
        T_base_tcp, points, camera.K, scene.T_camera_tcp, noise_px, camera.image_size
    )


def goal_of(accuracy: PlanAccuracy | None) -> dict[str, float]:
    """The figures a plan is scored against: those asked for, else the default ones."""
    default = mg.DEFAULT_ACCURACY
    if accuracy is None:
        return dict(zip(BOUND_KEYS, default, strict=True))
    asked = {k: getattr(accuracy, k) for k in BOUND_KEYS}
    return {k: v for k, v in asked.items() if v is not None}


def accuracy_score(bound: dict[str, float] | None, goal: dict[str, float]) -> float:
    """The worst of the bound's figures over the goal's (below 1: reached); infinite
    without a bound."""
    if bound is None:
        return math.inf
    return max(bound[k] / v for k, v in goal.items())


def worst_parameter(bound: dict[str, float], goal: dict[str, float]) -> str:
    """The bound's figure furthest from its goal."""
    return max(goal, key=lambda k: bound[k] / goal[k])


def design_score(
    T_base_tcp: np.ndarray, scene: SceneModel, request: PlanRequest
) -> tuple[float, dict[str, float] | None]:
    """How a candidate design is ranked (smaller is better), and its bound: the worst
    of the bound's figures over the request's goal (:func:`goal_of`) plus
    :data:`~planner.margins.ACCURACY_TIE_WEIGHT` times their mean. The ranking does
    not depend on the noise (the bound is proportional to it); without noise it is
    taken at 1 px."""
    noise = request.noise_px if request.noise_px > 0 else 1.0
    bound = refinement_bound(T_base_tcp, scene, noise, request.seed)
    goal = goal_of(request.accuracy)
    if bound is None:
        return math.inf, None
    ratios = [bound[k] / v for k, v in goal.items()]
    return max(ratios) + mg.ACCURACY_TIE_WEIGHT * float(np.mean(ratios)), bound
