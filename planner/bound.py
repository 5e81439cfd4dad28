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
``c = -R^T t``) and of fx (%). A stereo plan is scored and predicted with the stereo
refinement's bound: a second camera at the nominal pair's pose
(:func:`nominal_T_right_left`), its intrinsics, distortion and ``T_right_left``
estimated with the rest, seeing the left camera's tracks where they fall in its image.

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
    T_right_left: np.ndarray | None = None,
    seen: np.ndarray | None = None,
) -> dict[str, float] | None:
    """The bound (module docstring) for points ``(k, 3)`` through the camera ``K`` (its
    distortion, zero, estimated), each seen in every view where it falls inside the
    image (``image_size``, ``(width, height)``; without it, in every view); ``None``
    when a point is behind a camera or the information is singular.

    With ``T_right_left`` (left-camera to right-camera coordinates) the rig is a stereo
    pair, as the stereo refinement fits it: a right camera of the same nominal ``K``,
    its own intrinsics and distortion estimated, and ``T_right_left`` estimated; the
    right camera sees a point in a view where the left one tracks it and it falls inside
    the right image (the right tracks are the left ones matched, :mod:`tracking.stereo`).

    ``seen`` ``(n, k)``, when given, says which observations are made instead (the bound
    on a tracker's actual observations, bench/planner_accuracy.py)."""
    T_base_tcp = np.asarray(T_base_tcp, float)
    T_camera_base = np.linalg.inv(T_base_tcp @ np.linalg.inv(T_camera_tcp))
    uv = _projections(T_camera_base, points_base, K)
    if uv is None:
        return None
    seen = _tracked(uv, image_size) if seen is None else np.asarray(seen, bool)
    right = None
    if T_right_left is not None:
        uv_right = _projections(T_right_left @ T_camera_base, points_base, K)
        if uv_right is None:
            return None
        right = _observed(uv_right, seen & _tracked(uv_right, image_size, min_views=1))
    data = BAData(_observed(uv, seen), T_base_tcp, len(points_base), right)
    R, t = T_camera_tcp[:3, :3], T_camera_tcp[:3, 3]
    spec = CameraSpec(dist_terms=DISTORTION_MODELS[mg.BOUND_DISTORTION])
    camera = CameraState(np.asarray(K, float).copy(), np.zeros(5))
    if T_right_left is None:
        state, model = BAState(camera, R, t, points_base), BAModel(spec)
    else:
        R_rl, t_rl = T_right_left[:3, :3], T_right_left[:3, 3]
        state = BAState(
            camera, R, t, points_base, right=camera, R_right_left=R_rl, t_right_left=t_rl
        )
        model = BAModel(spec, right=spec)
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


def _projections(T_camera_base: np.ndarray, points_base: np.ndarray, K: np.ndarray):
    """The pixels ``(n, k, 2)`` of the points in every view, ``None`` when a point is
    behind a camera."""
    x_camera = (
        np.einsum("vij,kj->vki", T_camera_base[:, :3, :3], points_base)
        + T_camera_base[:, None, :3, 3]
    )
    if not np.all(x_camera[..., 2] > 0):
        return None
    return (x_camera[..., :2] / x_camera[..., 2:]) @ K[:2, :2].T + K[:2, 2]


def _tracked(uv: np.ndarray, image_size: tuple[int, int] | None, min_views: int = 2) -> np.ndarray:
    """Which of the pixels ``(n, k, 2)`` are observed, ``(n, k)``: those inside the image
    (a point that leaves it is not tracked there) of points seen in ``min_views`` views at
    least (a point seen once is not located); all of them without an image size."""
    if image_size is None:
        return np.ones(uv.shape[:2], bool)
    inside = np.all((uv >= 0) & (uv <= np.asarray(image_size, float) - 1), axis=-1)
    return inside & (inside.sum(axis=0) >= min_views)


def _observed(uv: np.ndarray, seen: np.ndarray) -> Observed:
    """The observations of ``uv`` ``(n, k, 2)`` where ``seen`` ``(n, k)``."""
    n, k = uv.shape[:2]
    observed = Observed(uv.reshape(-1, 2), np.repeat(np.arange(n), k), np.tile(np.arange(k), n))
    return observed.subset(seen.ravel())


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


def nominal_T_right_left() -> np.ndarray:
    """The stereo pair the bound assumes: the right camera
    :data:`~planner.margins.BOUND_STEREO_BASELINE_M` along the left one's x axis, parallel
    to it (left-camera to right-camera coordinates)."""
    T = np.eye(4)
    T[0, 3] = -mg.BOUND_STEREO_BASELINE_M
    return T


def refinement_bound(
    T_base_tcp: np.ndarray, scene: SceneModel, noise_px: float, seed: int, stereo: bool = False
) -> dict[str, float] | None:
    """The refinement's Cramér-Rao bound on the planned poses at the nominal tracked
    scene (:func:`nominal_tracks`), camera and mount, for a stereo pair
    (:func:`nominal_T_right_left`) when ``stereo``; ``None`` when the views do not all
    see the scene or the information is singular."""
    points = nominal_tracks(scene, T_base_tcp, seed)
    camera = scene.camera
    T_right_left = nominal_T_right_left() if stereo else None
    return fisher_bound(
        T_base_tcp, points, camera.K, scene.T_camera_tcp, noise_px, camera.image_size, T_right_left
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
    taken at 1 px. A stereo request is scored with the stereo pair's bound."""
    noise = request.noise_px if request.noise_px > 0 else 1.0
    stereo = request.method == "stereo"
    bound = refinement_bound(T_base_tcp, scene, noise, request.seed, stereo)
    goal = goal_of(request.accuracy)
    if bound is None:
        return math.inf, None
    ratios = [bound[k] / v for k, v in goal.items()]
    return max(ratios) + mg.ACCURACY_TIE_WEIGHT * float(np.mean(ratios)), bound
