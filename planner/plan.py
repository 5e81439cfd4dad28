"""The motion planner: robot displacements that make the calibration unique and well
conditioned, and the same checks on any list of poses.

Seed 000, section 4: the hand-eye rotation, the affine intrinsics and the
metric scale are unique when (i) two motions ``B_1i`` rotate about clearly
different axes and (ii) the scale is observable, which seed 000 guarantees by
a screw motion and which also holds for axes that do not meet in one point
(SEED_NOTES.md). A look-at orbit fails (ii): every axis passes through the
scene centre. So does any set of views that keeps the scene centre on one
image point: eq. (10)'s right-hand side, the image motion of the scene's
centroid, is then zero (:mod:`planner.margins`, ``MAX_EQ10_CONDITION``).

:func:`plan` designs the views as the start view turned about the scene centre
(:mod:`planner.views`): tilts of the line of sight at azimuths spread round the
start image (distinct axes), rolls about it (axes out of the image plane), and
one small image shift of the scene against the start (the scale, hence the
sign of eq. (10)'s ``mu``). It keeps each view reachable (closed-form IK within
joint limits, inside the workspace box), the scene inside the image and near
its centre at the start's distance (the affine model's fair range), picks the
design with the smallest predicted error (:mod:`planner.predict`), orders the
views for short travel with every straight-line move feasible, and predicts
the accuracy. :func:`check` runs the same checks on any poses.

For the stereo method (seed 001) the rig motions between views (every pair of
views, as :func:`solver.stereo.solve_stereo` uses by default) should rotate
clearly, about an axis clear of the camera's x-z and y-z planes (eq. (22) is
0/0 there), and not be planar (eq. (22) rejects planar motions); at least two
must. Verdicts: ``ok`` or the first failed condition of :data:`VERDICT_ORDER`;
reasons list every failed condition, then the marginal ones.

Frames: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]``;
``T_camera_tcp`` maps TCP-frame coordinates to camera-frame ones; motions
``B_1i = T_i^-1 T_1`` (TCP frame of view 1 to that of view i).
"""

from __future__ import annotations

import itertools
import math
import numbers
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.interfaces import MotionLimits
from planner import margins as mg
from planner.kinematics import (
    HOME_JOINTS,
    ROTATION_LEVER_ARM_M,
    URModel,
    configuration,
    get_model,
    inverse,
    linear_path,
    motion_duration,
)
from planner.predict import (
    SceneModel,
    conditioning,
    design_score,
    perspective_bias,
    predict,
    start_depth,
)
from planner.views import (
    StartFrame,
    ViewCamera,
    ViewDesign,
    Visibility,
    designed_camera_pose,
    visibility,
)
from solver.affine import thresholds as th
from solver.documents.observations import ObservationError
from solver.poses import matrix_to_pose, pose_to_matrix
from solver.result import to_jsonable

METHODS = ("affine", "stereo")
MAX_VIEWS = 60


class PlanError(ObservationError):
    """A malformed plan request: like an observation error, ``field`` names the
    offending field (``start_pose``, ``limits.max_speed``, ``poses[3]``) and
    ``reason`` says what is wrong with it."""


@dataclass(frozen=True)
class PlanRequest:
    """What the planner needs to know (see the contract in notes/contracts.md)."""

    start_pose: list[float]  # T_base_tcp of the start, UR [x, y, z, rx, ry, rz]
    robot: str = "ur5e"  # ur3e | ur5e | ur10e | ur16e
    scene_distance: float = 0.5  # m along the camera's optical axis at the start pose
    scene_radius: float = 0.05  # m
    scene_centre_base: list[float] | None = None  # overrides scene_distance when given
    n_views: int = 6  # positions including the start (the method needs >= 3)
    method: str = "affine"  # "affine" | "stereo"
    T_camera_tcp_nominal: list[list[float]] | None = None  # None: camera axes = TCP axes
    image_size: tuple[int, int] = (1280, 960)
    fov_deg: tuple[float, float] = (60.0, 47.0)  # horizontal, vertical
    limits: MotionLimits = field(default_factory=MotionLimits)
    noise_px: float = 0.5  # for the predicted accuracy
    seed: int = 0


@dataclass
class Plan:
    """Planned (or checked) poses, the verdict on them and what is predicted."""

    poses: list[list[float]]  # base<-TCP UR poses, the first is the start
    verdict: str  # "ok" or a named reason
    reasons: list[str]  # one per failed or marginal condition
    predicted: dict[str, Any]

    def to_document(self) -> dict[str, Any]:
        """``{"poses", "verdict", "reasons", "predicted"}``, JSON-ready."""
        return to_jsonable(
            {
                "poses": self.poses,
                "verdict": self.verdict,
                "reasons": self.reasons,
                "predicted": self.predicted,
            }
        )


VERDICT_ORDER = (
    "insufficient_views",
    "degenerate_motion",
    "scale_unobservable",
    "unreachable",
    "out_of_view",
    "depth_out_of_range",
)
"""The verdict is the first failed condition in this order (the motions' own
defects first: they do not go away by moving the cell)."""


# --------------------------------------------------------------------------- validation


@dataclass(frozen=True)
class _Setup:
    """A validated request, in the planner's terms."""

    request: PlanRequest
    model: URModel
    T_base_tcp_start: np.ndarray
    scene: SceneModel

    @property
    def T_base_camera_start(self) -> np.ndarray:
        return self.scene.camera_poses(self.T_base_tcp_start[None])[0]

    @cached_property
    def start_frame(self) -> StartFrame:
        return StartFrame.of(self.T_base_camera_start, self.scene.centre_base)


def _finite(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PlanError(where, f"expected numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise PlanError(where, f"expected finite numbers of shape {shape}, got {value!r}")
    return arr


def _positive(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value > 0:
        raise PlanError(where, f"expected a positive number, got {value!r}")
    if not math.isfinite(value):
        raise PlanError(where, f"expected a finite number, got {value!r}")
    return float(value)


def _setup(request: PlanRequest) -> _Setup:
    """Check every field of ``request``; :class:`PlanError` names the first bad one."""
    T_start = pose_to_matrix(_finite(request.start_pose, (6,), "start_pose"))
    try:
        model = get_model(str(request.robot))
    except KeyError as exc:
        raise PlanError("robot", str(exc.args[0])) from None
    radius = _positive(request.scene_radius, "scene_radius")
    if request.method not in METHODS:
        raise PlanError("method", f"expected one of {list(METHODS)}, got {request.method!r}")
    n = request.n_views
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not 1 <= n <= MAX_VIEWS:
        raise PlanError("n_views", f"expected an integer in 1..{MAX_VIEWS}, got {n!r}")
    if request.T_camera_tcp_nominal is None:
        T_camera_tcp = np.eye(4)
    else:
        T_camera_tcp = _finite(request.T_camera_tcp_nominal, (4, 4), "T_camera_tcp_nominal")
        R = T_camera_tcp[:3, :3]
        if not (
            np.allclose(R @ R.T, np.eye(3), atol=1e-6)
            and np.linalg.det(R) > 0
            and np.allclose(T_camera_tcp[3], [0, 0, 0, 1])
        ):
            raise PlanError("T_camera_tcp_nominal", "expected a rigid 4x4 transform")
    size = request.image_size
    if (
        not isinstance(size, list | tuple)
        or len(size) != 2
        or not all(
            isinstance(v, numbers.Integral) and not isinstance(v, bool) and v > 0 for v in size
        )
    ):
        raise PlanError(
            "image_size", f"expected [width, height] as positive integers, got {size!r}"
        )
    fov = _finite(request.fov_deg, (2,), "fov_deg")
    if not np.all((fov > 0) & (fov < 180)):
        raise PlanError("fov_deg", f"expected two angles in (0, 180) degrees, got {list(fov)}")
    lim = request.limits
    _positive(lim.max_speed, "limits.max_speed")
    _positive(lim.max_acceleration, "limits.max_acceleration")
    lo = _finite(lim.workspace_min, (3,), "limits.workspace_min")
    hi = _finite(lim.workspace_max, (3,), "limits.workspace_max")
    if not np.all(lo < hi):
        raise PlanError("limits.workspace_max", "expected every coordinate above workspace_min")
    noise = request.noise_px
    if isinstance(noise, bool) or not isinstance(noise, numbers.Real) or not 0 <= noise < 100:
        raise PlanError("noise_px", f"expected a number in [0, 100) px, got {noise!r}")
    if isinstance(request.seed, bool) or not isinstance(request.seed, numbers.Integral):
        raise PlanError("seed", f"expected an integer, got {request.seed!r}")
    T_base_camera = T_start @ np.linalg.inv(T_camera_tcp)
    if request.scene_centre_base is not None:
        centre = _finite(request.scene_centre_base, (3,), "scene_centre_base")
    else:
        distance = _positive(request.scene_distance, "scene_distance")
        centre = T_base_camera[:3, 3] + distance * T_base_camera[:3, 2]
    camera = ViewCamera.from_fov((int(size[0]), int(size[1])), (float(fov[0]), float(fov[1])))
    return _Setup(request, model, T_start, SceneModel(centre, radius, camera, T_camera_tcp))


# --------------------------------------------------------------------------- the checks


@dataclass
class _Findings:
    """Failed conditions (by verdict) and marginal ones, as they are found."""

    failed: dict[str, list[str]] = field(default_factory=dict)
    marginal: list[str] = field(default_factory=list)

    def fail(self, verdict: str, reason: str) -> None:
        self.failed.setdefault(verdict, []).append(f"{verdict}: {reason}")

    def note(self, name: str, reason: str) -> None:
        self.marginal.append(f"{name}: {reason}")

    def verdict(self) -> str:
        return next((v for v in VERDICT_ORDER if v in self.failed), "ok")

    def reasons(self) -> list[str]:
        ordered = [r for v in VERDICT_ORDER for r in self.failed.get(v, [])]
        return ordered + self.marginal


def _check_motions(pred: dict[str, Any], shift_px: float, method: str, f: _Findings) -> None:
    """Seed 000's uniqueness condition (section 4) with the planner's margins.

    ``shift_px``: how far the scene centre's image moves from the start's, at most.
    """
    motions = pred["motions"]
    angles = np.asarray(motions["rotation_angles_deg"])
    if not np.any(angles > th.MIN_ROTATION_DEG):
        f.fail(
            "degenerate_motion",
            f"no motion rotates by more than {th.MIN_ROTATION_DEG:g} deg (pure translations): "
            "eq. (9) cannot fix the affine-to-Euclidean upgrade (seed 000, section 4 (i))",
        )
        return
    spread = motions["max_axis_angle_deg"]
    if spread < mg.MIN_AXIS_ANGLE_DEG:
        f.fail(
            "degenerate_motion",
            f"the rotation axes are {spread:.1f} deg apart at most (a single rotation axis); "
            f"a plan needs two at {mg.MIN_AXIS_ANGLE_DEG:g} deg or more "
            f"(the solver refuses below {th.MIN_AXIS_ANGLE_DEG:g})",
        )
        return  # X1 is not determined, so eq. (10), built on it, says nothing
    if pred["eq9_second_smallest_relative"] < mg.MIN_EQ9_SECOND_SMALLEST:
        f.fail(
            "degenerate_motion",
            f"eq. (9) is weakly conditioned: s8/s1 = {pred['eq9_second_smallest_relative']:.3f} "
            f"< {mg.MIN_EQ9_SECOND_SMALLEST:g} (rotations too small or axes too close)",
        )
        return
    if method == "stereo":
        return  # the stereo method does not use eq. (10); its own checks follow
    fp = motions["fixed_point_residual"]
    cond = pred["eq10_condition"]
    if fp < mg.MIN_FIXED_POINT_RESIDUAL:
        f.fail(
            "scale_unobservable",
            f"every motion is a rotation about an axis through one point (fixed-point "
            f"residual {fp:.3f} < {mg.MIN_FIXED_POINT_RESIDUAL:g}, eq. (10) condition "
            f"{cond:.3g}): translations orthogonal to concurrent axes, as in a look-at orbit "
            "or on a pan-tilt head; add screw pitch or non-concurrent axes",
        )
    elif not cond <= mg.MAX_EQ10_CONDITION:
        f.fail(
            "scale_unobservable",
            f"eq. (10) condition number {cond:.3g} > {mg.MAX_EQ10_CONDITION:g}: the scene "
            f"centre's image moves {shift_px:.0f} px at most, too little for its image motion "
            "to fix the scale and the sign of mu; shift the scene in the image between views",
        )


def _camera_motion(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, np.ndarray]:
    """Angle (deg) and unit axis of the camera motion from view a to view b, in
    camera-a coordinates (``T_camera_a <- camera_b``)."""
    rv = Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3]).as_rotvec()
    angle = float(np.linalg.norm(rv))
    return float(np.degrees(angle)), (rv / angle if angle > 0 else np.zeros(3))


STEREO_PROBLEMS = {
    "small_rotation": f"rotate less than {mg.MIN_STEREO_ROTATION_DEG:g} deg",
    "axis_in_camera_plane": (
        f"turn about an axis within {mg.MIN_STEREO_AXIS_PLANE_DEG:g} deg of the camera's x-z or "
        "y-z plane (eq. (22) is 0/0 there)"
    ),
    "planar": "are (nearly) planar, translation orthogonal to the axis (eq. (22) rejects them)",
}


def stereo_pair_problems(
    T_base_camera_a: np.ndarray, T_base_camera_b: np.ndarray, scene: SceneModel
) -> list[str]:
    """Why the rig motion between two views is poor for seed 001, as keys of
    :data:`STEREO_PROBLEMS` (empty: it is good)."""
    angle, axis = _camera_motion(T_base_camera_a, T_base_camera_b)
    if angle < mg.MIN_STEREO_ROTATION_DEG:
        return ["small_rotation"]
    problems = []
    plane = np.degrees(np.arcsin(np.minimum(np.abs(axis), 1.0)))  # to the planes x=0, y=0
    if min(plane[0], plane[1]) < mg.MIN_STEREO_AXIS_PLANE_DEG:
        problems.append("axis_in_camera_plane")
    if _planar_ratio(T_base_camera_a, T_base_camera_b, scene) < mg.MIN_STEREO_SCREW_RATIO:
        problems.append("planar")
    return problems


def _planar_ratio(T_a: np.ndarray, T_b: np.ndarray, scene: SceneModel) -> float:
    """Seed 001, section 4.2's motion type, on the Euclidean motion: the third over the
    first singular value of ``H - I`` in a frame centred on the scene with unit
    scene radius (0 for a planar motion)."""
    M = np.linalg.inv(T_a) @ T_b
    c = np.linalg.inv(T_a)[:3, :3] @ scene.centre_base + np.linalg.inv(T_a)[:3, 3]
    R = M[:3, :3]
    H_minus_I = np.zeros((4, 4))
    H_minus_I[:3, :3] = R - np.eye(3)
    H_minus_I[:3, 3] = (M[:3, 3] + R @ c - c) / scene.radius
    s = np.linalg.svd(H_minus_I, compute_uv=False)
    return float(s[2] / s[0]) if s[0] > 0 else 0.0


def stereo_pairs(T_base_camera: np.ndarray, scene: SceneModel) -> dict[str, Any]:
    """Seed 001's view pairs (every pair ``i < j``, as :func:`solver.stereo.solve_stereo`
    uses by default): how many are good, and how many are poor for each reason."""
    poor = dict.fromkeys(STEREO_PROBLEMS, 0)
    pairs = list(itertools.combinations(range(len(T_base_camera)), 2))
    good = 0
    for i, j in pairs:
        problems = stereo_pair_problems(T_base_camera[i], T_base_camera[j], scene)
        good += not problems
        for p in problems:
            poor[p] += 1
    return {"pairs": len(pairs), "good_pairs": good, "poor_pairs": poor}


def _check_stereo(T_base_camera: np.ndarray, setup: _Setup, f: _Findings) -> dict[str, Any]:
    out = stereo_pairs(T_base_camera, setup.scene)
    for key, count in out["poor_pairs"].items():
        if count:
            f.note("stereo_motion", f"{count} of {out['pairs']} view pairs {STEREO_PROBLEMS[key]}")
    if out["good_pairs"] < mg.MIN_STEREO_GOOD_MOTIONS:
        f.fail(
            "degenerate_motion",
            f"{out['good_pairs']} of {out['pairs']} view pairs fit seed 001's closed form; "
            f"the stereo method needs {mg.MIN_STEREO_GOOD_MOTIONS}",
        )
    return out


def _check_reach(
    T_base_tcp: np.ndarray, setup: _Setup, f: _Findings
) -> tuple[list[list[float]] | None, list[float]]:
    """Every pose inside the box and within joint limits, every straight move feasible;
    the joint positions and each move's time (None where unknown)."""
    lim = setup.request.limits
    model = setup.model
    q = inverse(model, T_base_tcp[0], HOME_JOINTS)
    joints: list[list[float]] = []
    times: list[float] = []
    for i, T in enumerate(T_base_tcp):
        if not lim.contains(T[:3, 3]):
            f.fail(
                "unreachable",
                f"pose {i} at {np.round(T[:3, 3], 3).tolist()} m is outside the workspace box "
                f"{list(lim.workspace_min)}..{list(lim.workspace_max)}",
            )
        if q is None:
            break
        if i == 0:
            joints.append(q.tolist())
            continue
        path = linear_path(model, T_base_tcp[i - 1], q, T)
        if not path.feasible:
            reached = inverse(model, T, q)
            where = (
                f"pose {i} is out of reach of the {model.name} within its joint limits"
                if reached is None
                else f"the straight move from pose {i - 1} to pose {i}: {path.failure}"
            )
            f.fail("unreachable", where)
            q = reached
            if q is None:
                break
            joints.append(q.tolist())
            continue
        t_linear = motion_duration(path.distance, lim.max_speed, lim.max_acceleration)
        joint_travel = np.abs(np.diff(np.vstack([q, *path.joints]), axis=0)).sum(axis=0)
        times.append(max(t_linear, float(joint_travel.max()) / model.max_joint_speed))
        q = path.joints[-1]
        joints.append(q.tolist())
    if q is None and not joints:
        f.fail("unreachable", f"the start pose is out of reach of the {model.name}")
    if len(joints) < len(T_base_tcp):
        return None, times
    return joints, times


def _poses_text(indices: list[int]) -> str:
    return ("pose " if len(indices) == 1 else "poses ") + ", ".join(map(str, indices))


def _check_views(vis: list[Visibility], setup: _Setup, f: _Findings) -> None:
    """Visibility, centring and (affine) depth of every view; marginal conditions are
    reported once each, with the poses concerned and the worst value."""
    camera = setup.scene.camera
    side = min(camera.image_size)
    margin = mg.IMAGE_MARGIN_FRACTION * side
    for i, v in enumerate(vis):
        if v.centre_px is None:
            f.fail("out_of_view", f"pose {i}: the scene is behind the camera or around it")
        elif not v.in_view(camera):
            f.fail(
                "out_of_view",
                f"pose {i}: the scene (centre at {np.round(v.centre_px, 1).tolist()} px, radius "
                f"{v.radius_px:.0f} px) is {margin - v.border_px:.0f} px short of staying "
                f"{margin:.0f} px inside the image",
            )
    seen = [(i, v) for i, v in enumerate(vis) if v.centre_px is not None]
    off = [
        (i, v.centre_offset_px)
        for i, v in seen
        if v.centre_offset_px > mg.MAX_CENTRE_OFFSET_FRACTION * side
    ]
    if off:
        f.note(
            "off_centre",
            f"{_poses_text([i for i, _ in off])}: the scene centre is up to "
            f"{max(o for _, o in off):.0f} px from the image centre "
            "(the affine bias grows with it)",
        )
    small = [
        (i, 2 * v.radius_px) for i, v in seen if 2 * v.radius_px < mg.MIN_SCENE_FRACTION * side
    ]
    if small:
        f.note(
            "scene_small",
            f"{_poses_text([i for i, _ in small])}: the scene is only "
            f"{min(d for _, d in small):.0f} px across",
        )
    if setup.request.method != "affine" or not seen:
        return
    relief = [(i, setup.scene.radius / v.depth_m) for i, v in seen]
    far = [(i, r) for i, r in relief if r > mg.MAX_RELIEF_RATIO]
    if far:
        f.fail(
            "depth_out_of_range",
            f"{_poses_text([i for i, _ in far])}: scene radius / distance up to "
            f"{max(r for _, r in far):.2f} > {mg.MAX_RELIEF_RATIO:g}, "
            "too close for an affine camera",
        )
    fair = [(i, r) for i, r in relief if mg.FAIR_RELIEF_RATIO < r <= mg.MAX_RELIEF_RATIO]
    if fair:
        f.note(
            "relief",
            f"{_poses_text([i for i, _ in fair])}: scene radius / distance up to "
            f"{max(r for _, r in fair):.2f} > {mg.FAIR_RELIEF_RATIO:g} (perspective grows)",
        )
    depth0 = vis[0].depth_m
    varied = [i for i, v in seen if i and abs(v.depth_m / depth0 - 1) > mg.MAX_DEPTH_VARIATION]
    if varied:
        f.note(
            "depth_variation",
            f"{_poses_text(varied)}: the scene distance differs by more than "
            f"{100 * mg.MAX_DEPTH_VARIATION:.0f}% from the start's {depth0:.3f} m",
        )


def _evaluate(T_base_tcp: np.ndarray, setup: _Setup) -> Plan:
    """All checks and the prediction for poses ``(n, 4, 4)``."""
    req = setup.request
    f = _Findings()
    poses = [matrix_to_pose(T) for T in T_base_tcp]
    n = len(T_base_tcp)
    T_base_camera = setup.scene.camera_poses(T_base_tcp)
    vis = [
        visibility(T, setup.scene.camera, setup.scene.centre_base, setup.scene.radius)
        for T in T_base_camera
    ]
    if n < th.MIN_VIEWS_AFFINE:
        f.fail(
            "insufficient_views",
            f"{n} position(s); the method needs {th.MIN_VIEWS_AFFINE} "
            "(two motions, seed 000 section 3)",
        )
    pred = predict(T_base_tcp, setup.scene, req.noise_px, req.seed)
    if pred["motions"] is not None:
        centres = [v.centre_px for v in vis if v.centre_px is not None]
        shift = (
            max(float(np.linalg.norm(np.subtract(c, centres[0]))) for c in centres)
            if centres
            else 0.0
        )
        _check_motions(pred, shift, req.method, f)
    if req.method == "stereo" and n >= 2:
        pred["stereo"] = _check_stereo(T_base_camera, setup, f)
    joints, times = _check_reach(T_base_tcp, setup, f)
    _check_views(vis, setup, f)
    bias = pred.get("perspective_bias_deg")
    if bias is not None and bias > mg.MARGINAL_BIAS_DEG:
        f.note(
            "perspective_bias",
            f"the affine closed form is predicted {bias:.1f} deg off on a pinhole camera "
            "(refine it with a perspective model)",
        )
    total = float(sum(times))
    if total > mg.MAX_MOTION_TIME_S:
        f.note("slow", f"the moves take {total:.0f} s at the speed caps")
    pred["motion_time_s"] = total
    pred["move_times_s"] = times
    pred["travel_m"] = float(np.sum(np.linalg.norm(np.diff(T_base_tcp[:, :3, 3], axis=0), axis=1)))
    pred["joint_positions"] = joints
    pred["views"] = [
        {
            "depth_m": v.depth_m,
            "scene_centre_px": v.centre_px,
            "scene_radius_px": v.radius_px,
            "border_px": v.border_px,
        }
        for v in vis
    ]
    pred["method"] = req.method
    return Plan(poses, f.verdict(), f.reasons(), pred)


def check(poses: list[list[float]], request: PlanRequest | None = None) -> Plan:
    """The planner's checks on any poses (an operator's own, or recorded ones).

    The first pose is the start (it replaces ``request.start_pose``): the
    scene is ``scene_distance`` along its optical axis unless
    ``scene_centre_base`` is given; the mount, the camera, the robot and the
    limits come from ``request`` (default: :class:`PlanRequest`'s defaults).
    Raises :class:`PlanError` naming a malformed field.
    """
    if not isinstance(poses, list | tuple) or not poses:
        raise PlanError("poses", "expected a non-empty list of [x, y, z, rx, ry, rz]")
    T = np.stack([pose_to_matrix(_finite(p, (6,), f"poses[{i}]")) for i, p in enumerate(poses)])
    start = [float(v) for v in poses[0]]
    request = (
        PlanRequest(start_pose=start) if request is None else replace(request, start_pose=start)
    )
    return _evaluate(T, _setup(request))


# --------------------------------------------------------------------------- planning


def _affine_designs(m: int) -> list[list[ViewDesign]]:
    """Views of full tilt and roll for the affine method: azimuths spread round the
    circle (axes spread over the image plane, views all round the scene) in two
    interleavings, turned by four phases; rolls alternating in sign, both ways."""
    tilt, roll = np.radians(mg.MAX_TILT_DEG), np.radians(mg.MAX_ROLL_DEG)
    i = np.arange(m)
    signs = np.where(i % 2 == 0, -1.0, 1.0)
    designs = []
    for azimuths in (2 * np.pi * i / m, np.pi * i / m + np.pi * (i % 2)):
        for phase in np.arange(4) * (2 * np.pi / m) / 4:
            for roll_signs in (signs, -signs):
                designs.append(
                    [
                        ViewDesign(tilt, float(a + phase), float(s * roll))
                        for a, s in zip(azimuths, roll_signs, strict=True)
                    ]
                )
    return designs


_GOLDEN = (math.sqrt(5.0) - 1) / 2
"""Image shifts of the stereo views turn by the golden angle: no two alike."""

_STEREO_RING = ((1, 1), (2, 0), (1, -1), (0, -2), (-1, -1), (-2, 0), (-1, 1), (0, 2))
"""Tilt rotation vectors (units of half the maximum tilt, start-image x and y) of the
stereo designs: every step between neighbours, and from the start to a corner,
is diagonal in the image."""


def _stereo_designs(m: int) -> list[list[ViewDesign]]:
    """Views for seed 001, where each motion between consecutive views counts.

    The views walk round :data:`_STEREO_RING` from one of its corners: every
    consecutive motion turns about an axis near an image diagonal (clear of the
    camera's x-z and y-z planes), plus the alternating roll (out of the image
    plane). A pair of look-at views differs by a rotation about the scene
    centre, a planar motion; its screw pitch is the difference of the scene
    centre's camera coordinates along the axis, so the distance alternates
    (:data:`~planner.margins.STEREO_DEPTH_STEP`) and the scene's image
    position differs from view to view (:data:`~planner.margins.STEREO_SHIFT_PX`).
    """
    unit = np.radians(mg.MAX_TILT_DEG) / 2
    roll = np.radians(mg.STEREO_ROLL_DEG)
    shift = mg.STEREO_SHIFT_PX
    designs = []
    for first in (0, 2, 4, 6):
        for way in (1, -1):
            views = []
            for k in range(m):
                i, j = _STEREO_RING[(first + way * k) % len(_STEREO_RING)]
                sign = -1.0 if (k + k // len(_STEREO_RING)) % 2 == 0 else 1.0  # laps alternate
                turn = 2 * np.pi * ((k * _GOLDEN) % 1.0)
                views.append(
                    ViewDesign(
                        unit * math.hypot(i, j),
                        math.atan2(j, i),
                        sign * roll,
                        shift_px=(shift * math.cos(turn), shift * math.sin(turn)),
                        depth_factor=1 + sign * mg.STEREO_DEPTH_STEP,
                    )
                )
            designs.append(views)
    return designs


def _candidate_designs(m: int, method: str) -> list[list[ViewDesign]]:
    return _stereo_designs(m) if method == "stereo" else _affine_designs(m)


def _start_branch_joints(
    model: URModel, T_base_tcp: np.ndarray, q_start: np.ndarray
) -> np.ndarray | None:
    """The joints reaching ``T_base_tcp`` continuously from ``q_start``: on the start's IK
    branch (a move to another branch passes a singularity) and with no joint more than
    half a turn from the start's. :func:`~planner.kinematics.inverse` wraps a joint that
    would pass its +-360 degree limit by a full turn (the solution nearest ``q_start``
    within the limits); no move from the start reaches that one without turning the
    joint the long way round, so it counts as out of reach. ``None`` if there is none."""
    q = inverse(model, T_base_tcp, q_start)
    if q is None or configuration(model, q) != configuration(model, q_start):
        return None
    return q if np.all(np.abs(q - q_start) < np.pi) else None


def _view_ok(T_base_camera: np.ndarray, setup: _Setup, q_start: np.ndarray) -> bool:
    """Pose-level checks of one designed view: box, scene in the image, joints reached
    continuously from the start's (:func:`_start_branch_joints`)."""
    T_base_tcp = T_base_camera @ setup.scene.T_camera_tcp
    if not setup.request.limits.contains(T_base_tcp[:3, 3]):
        return False
    vis = visibility(T_base_camera, setup.scene.camera, setup.scene.centre_base, setup.scene.radius)
    if not vis.in_view(setup.scene.camera):
        return False
    return _start_branch_joints(setup.model, T_base_tcp, q_start) is not None


def _fallback_designs(design: ViewDesign) -> Iterator[ViewDesign]:
    """``design`` and its fallbacks, in the order tried: the near azimuth turns at every
    tilt (largest first), then the far ones."""
    for turns in (mg.AZIMUTH_FALLBACKS_DEG, mg.FAR_AZIMUTH_FALLBACKS_DEG):
        for tilt_f in mg.TILT_FALLBACKS:
            for daz in turns:
                yield replace(
                    design,
                    tilt=design.tilt * tilt_f,
                    azimuth=design.azimuth + math.radians(daz),
                    shift_px=(design.shift_px[0] * tilt_f, design.shift_px[1] * tilt_f),
                )


def _realise(
    designs: list[ViewDesign], setup: _Setup, q_start: np.ndarray
) -> tuple[list[ViewDesign], np.ndarray] | None:
    """The designs made feasible one by one (the first feasible of
    :func:`_fallback_designs`), with their ``T_base_camera``; ``None`` if some view
    cannot be made feasible."""
    done, poses = [], []
    for d in designs:
        for trial in _fallback_designs(d):
            T = designed_camera_pose(setup.start_frame, setup.scene.camera, trial)
            if _view_ok(T, setup, q_start):
                done.append(trial)
                poses.append(T)
                break
        else:
            return None
    return done, np.stack(poses)


def _camera_poses(setup: _Setup, designs: list[ViewDesign]) -> np.ndarray:
    """``T_base_camera`` of designed views ``(m, 4, 4)``."""
    return np.stack(
        [designed_camera_pose(setup.start_frame, setup.scene.camera, d) for d in designs]
    )


def _tcp_poses(setup: _Setup, T_base_camera_views: np.ndarray) -> np.ndarray:
    return np.concatenate(
        [setup.T_base_tcp_start[None], T_base_camera_views @ setup.scene.T_camera_tcp]
    )


def _scale_ok(T_base_tcp: np.ndarray, setup: _Setup) -> bool:
    """Eq. (10) and the fixed-point test clear their margins (noise-free)."""
    pred = conditioning(T_base_tcp, setup.scene, start_depth(setup.scene, T_base_tcp))
    return (
        pred["motions"]["fixed_point_residual"] >= mg.MIN_FIXED_POINT_RESIDUAL
        and pred["eq10_condition"] <= mg.MAX_EQ10_CONDITION
    )


def _choose_shift(
    designs: list[ViewDesign], setup: _Setup, q_start: np.ndarray
) -> tuple[list[ViewDesign], np.ndarray, dict[str, Any]] | None:
    """The image shift that makes the scale observable at the least perspective bias."""
    best: tuple[float, list[ViewDesign], np.ndarray, dict[str, Any]] | None = None
    for k in range(mg.SHIFT_DIRECTIONS):
        angle = 2 * np.pi * k / mg.SHIFT_DIRECTIONS
        direction = np.array([math.cos(angle), math.sin(angle)])
        for step in mg.SHIFT_STEPS_PX:
            shift = (float(step * direction[0]), float(step * direction[1]))
            shifted = [replace(d, shift_px=shift) for d in designs]
            T_cam = _camera_poses(setup, shifted)
            T_tcp = _tcp_poses(setup, T_cam)
            if not _scale_ok(T_tcp, setup):
                continue
            if not all(_view_ok(T, setup, q_start) for T in T_cam):
                break  # a larger shift in this direction will not come back into view
            bias, _ = perspective_bias(T_tcp, setup.scene)
            score = math.inf if bias is None else bias
            if best is None or score < best[0]:
                best = (
                    score,
                    shifted,
                    T_tcp,
                    {
                        "shift_px": step,
                        "shift_direction_deg": math.degrees(angle),
                        "perspective_bias_deg": bias,
                    },
                )
            break
    if best is None:
        return None
    return best[1], best[2], best[3]


def _travel_costs(T_base_tcp: np.ndarray, limits: MotionLimits) -> np.ndarray:
    """Estimated time (s) of the straight move between every two poses ``(n, n)``."""
    n = len(T_base_tcp)
    cost = np.zeros((n, n))
    for a, b in itertools.permutations(range(n), 2):
        dp = float(np.linalg.norm(T_base_tcp[a, :3, 3] - T_base_tcp[b, :3, 3]))
        dr = Rotation.from_matrix(T_base_tcp[a, :3, :3].T @ T_base_tcp[b, :3, :3]).magnitude()
        cost[a, b] = motion_duration(
            max(dp, dr * ROTATION_LEVER_ARM_M), limits.max_speed, limits.max_acceleration
        )
    return cost


@dataclass
class _Moves:
    """The straight moves between the poses of one design, each checked once, lazily.

    Every pose has one joint position, the one reached continuously from the start's
    (:func:`_start_branch_joints`), and a move counts as feasible only when its path
    ends there: whether a move is feasible then does not depend on the moves before
    it, so an order can be searched for move by move.
    """

    model: URModel
    T_base_tcp: np.ndarray
    joints: list[np.ndarray | None]
    failures: dict[tuple[int, int], str | None] = field(default_factory=dict)

    @classmethod
    def of(cls, T_base_tcp: np.ndarray, model: URModel, q_start: np.ndarray) -> _Moves:
        joints = [q_start] + [_start_branch_joints(model, T, q_start) for T in T_base_tcp[1:]]
        return cls(model, T_base_tcp, joints)

    def failure(self, a: int, b: int) -> str | None:
        """Why the straight move from pose ``a`` to pose ``b`` is infeasible (None: it is not)."""
        if (a, b) not in self.failures:
            q_a, q_b = self.joints[a], self.joints[b]
            if q_a is None or q_b is None:
                reason = "an end is not reached continuously from the start's joints"
            else:
                path = linear_path(self.model, self.T_base_tcp[a], q_a, self.T_base_tcp[b])
                if not path.feasible:
                    reason = path.failure
                elif np.max(np.abs(path.joints[-1] - q_b)) > mg.MOVE_END_TOLERANCE_RAD:
                    reason = "it ends on joints other than those reached from the start"
                else:
                    reason = None
            self.failures[(a, b)] = reason
        return self.failures[(a, b)]


def _motions_ok(T_base_tcp: np.ndarray, setup: _Setup, shifted: bool) -> bool:
    """Whether a design's motions can pass the final check: for the affine method an
    image shift made the scale observable; for the stereo method enough view pairs fit
    seed 001's closed form."""
    if setup.request.method == "affine":
        return shifted
    pairs = stereo_pairs(setup.scene.camera_poses(T_base_tcp), setup.scene)
    return pairs["good_pairs"] >= mg.MIN_STEREO_GOOD_MOTIONS


def _order(
    T_base_tcp: np.ndarray, setup: _Setup, q_start: np.ndarray
) -> tuple[list[int], list[str], bool]:
    """The views after the start in an order of short travel whose every straight move is
    feasible, the moves avoided on the way, and whether such an order was found (if not,
    the order of short travel).

    The shortest order by estimated move times (nearest neighbour, then 2-opt) is
    taken if its moves are feasible; an infeasible move is priced out (one way) and the
    order recomputed, :data:`~planner.margins.MAX_ORDER_REPAIRS` times; then a
    depth-first search over feasible moves, cheapest first, settles it.
    """
    moves = _Moves.of(T_base_tcp, setup.model, q_start)
    cost = _travel_costs(T_base_tcp, setup.request.limits)
    notes: list[str] = []
    order = _shortest_open_path(cost)
    for _ in range(mg.MAX_ORDER_REPAIRS):
        bad = next(((a, b) for a, b in itertools.pairwise(order) if moves.failure(a, b)), None)
        if bad is None:
            return order, notes, True
        cost[bad] = math.inf
        notes.append(f"move {bad[0]}->{bad[1]} avoided: {moves.failure(*bad)}")
        order = _shortest_open_path(cost)
        if not np.isfinite(sum(cost[a, b] for a, b in itertools.pairwise(order))):
            break  # no order by short travel avoids the moves found infeasible
    found = _feasible_open_path(cost, moves)
    return (order, notes, False) if found is None else (found, notes, True)


def _feasible_open_path(cost: np.ndarray, moves: _Moves) -> list[int] | None:
    """An open path from node 0 through every node by feasible moves only: depth first,
    the cheapest move first; ``None`` if there is none or the search gives up after
    :data:`~planner.margins.MAX_ORDER_SEARCH_STEPS` steps."""
    n = len(cost)
    path, left = [0], set(range(1, n))
    branches = [sorted(left, key=lambda j: cost[0, j])]
    for _ in range(mg.MAX_ORDER_SEARCH_STEPS):
        if not left:
            return path
        if not branches[-1]:  # every continuation of this path is a dead end
            branches.pop()
            if not branches:
                return None
            left.add(path.pop())
            continue
        nxt = branches[-1].pop(0)
        if moves.failure(path[-1], nxt) is None:
            path.append(nxt)
            left.remove(nxt)
            branches.append(sorted(left, key=lambda j, a=nxt: cost[a, j]))
    return None


def _shortest_open_path(cost: np.ndarray) -> list[int]:
    """An open path from node 0 through every node, short by ``cost``: nearest neighbour
    then 2-opt (segment reversals) until no reversal shortens it."""
    n = len(cost)
    order, left = [0], set(range(1, n))
    while left:
        nxt = min(left, key=lambda j: cost[order[-1], j])
        order.append(nxt)
        left.remove(nxt)

    def length(o: list[int]) -> float:
        return float(sum(cost[a, b] for a, b in itertools.pairwise(o)))

    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            for j in range(i + 1, n):
                cand = order[:i] + order[i : j + 1][::-1] + order[j + 1 :]
                if length(cand) < length(order) - 1e-12:
                    order, improved = cand, True
    return order


def plan(request: PlanRequest) -> Plan:
    """Plan ``request.n_views`` positions (the start first); see the module docstring.

    Raises :class:`PlanError` naming a malformed field of ``request``.
    """
    t0 = time.perf_counter()
    setup = _setup(request)
    m = request.n_views - 1
    q_start = inverse(setup.model, setup.T_base_tcp_start, HOME_JOINTS)
    vis0 = visibility(
        setup.T_base_camera_start, setup.scene.camera, setup.scene.centre_base, setup.scene.radius
    )
    if m < th.MIN_VIEWS_AFFINE - 1 or q_start is None or not vis0.in_view(setup.scene.camera):
        return _with_timing(_start_only(setup), t0, {})

    # 1. the rotations: the feasible design with the least predicted eq. (9) error
    scored = []
    for designs in _candidate_designs(m, request.method):
        realised = _realise(designs, setup, q_start)
        if realised is None:
            continue
        done, T_cam = realised
        T_tcp = _tcp_poses(setup, T_cam)
        score = design_score(T_tcp, setup.scene, request.noise_px, request.seed)
        if request.method == "stereo":  # the share of poor view pairs outweighs accuracy
            pairs = stereo_pairs(setup.scene.camera_poses(T_tcp), setup.scene)
            score += 1.0 - pairs["good_pairs"] / pairs["pairs"]
        scored.append((score, done))
    if not scored:
        reason = (
            "unreachable: no design of views at the scene's distance stays reachable (on the "
            "start's IK branch), inside the workspace box and with the scene in view; move "
            "the start or the scene"
        )
        tried = {"designs_tried": len(_candidate_designs(m, request.method))}
        return _with_timing(_start_only(setup, reason), t0, tried)
    scored.sort(key=lambda s: s[0])

    # 2. the image shift that fixes the scale and the sign of mu (stereo designs have
    # theirs); 3. an order of short travel with every straight move feasible. The best
    # designs are tried in turn until one has both (all of them if need be, ~0.1 s each).
    tried: list[tuple[np.ndarray, dict[str, Any]]] = []
    for attempt, (score, designs) in enumerate(scored):
        info: dict[str, Any] = {"designs_feasible": len(scored), "design_score": score}
        info["designs_rejected"] = attempt
        chosen = _choose_shift(designs, setup, q_start) if request.method == "affine" else None
        if chosen is not None:
            designs, T_tcp, shift_info = chosen
            info.update(shift_info)
        else:
            T_tcp = _tcp_poses(setup, _camera_poses(setup, designs))
        if _motions_ok(T_tcp, setup, chosen is not None):
            order, notes, feasible = _order(T_tcp, setup, q_start)
        else:  # the final check refuses the motions: not worth checking the moves
            order = _shortest_open_path(_travel_costs(T_tcp, request.limits))
            notes, feasible = [], False
        ordered = T_tcp[order]
        if feasible:  # the final check's own walk, joints carried from move to move
            reach = _Findings()
            _check_reach(ordered, setup, reach)
            if "unreachable" in reach.failed:
                notes += [
                    f"order refused by the final check: {r}" for r in reach.failed["unreachable"]
                ]
                feasible = False
        info["order_repairs"] = notes
        info["views"] = [
            {
                "tilt_deg": math.degrees(d.tilt),
                "azimuth_deg": math.degrees(d.azimuth) % 360,
                "roll_deg": math.degrees(d.roll),
                "shift_px": list(d.shift_px),
                "depth_factor": d.depth_factor,
            }
            for d in designs
        ]
        if feasible:
            return _with_timing(_evaluate(ordered, setup), t0, info)
        tried.append((ordered, info))
    ordered, info = tried[0]  # the best design, in its shortest order, with its failures
    result = _evaluate(ordered, setup)
    first = next((i for i, r in enumerate(result.reasons) if r.startswith("unreachable:")), None)
    if first is not None:
        result.reasons.insert(
            first,
            f"unreachable: none of the {len(tried)} feasible designs has an order of its views "
            "with every straight move feasible from the start's joints (and, for the affine "
            "method, an image shift that makes the scale observable); move the start or the "
            "scene",
        )
    return _with_timing(result, t0, info)


def _start_only(setup: _Setup, failure: str | None = None) -> Plan:
    """The plan of the start alone, when no views could be planned: the start's own
    problems (out of reach, scene not in view) or ``failure`` as the verdict."""
    result = _evaluate(setup.T_base_tcp_start[None], setup)
    if setup.request.n_views >= th.MIN_VIEWS_AFFINE:
        result.reasons = [r for r in result.reasons if not r.startswith("insufficient_views:")]
    if failure is not None:
        result.reasons.insert(0, failure)
    failed = {r.split(":", 1)[0] for r in result.reasons}
    result.verdict = next((v for v in VERDICT_ORDER if v in failed), "ok")
    return result


def _with_timing(plan_: Plan, t0: float, design: dict[str, Any]) -> Plan:
    plan_.predicted["design"] = design
    plan_.predicted["planning_time_s"] = time.perf_counter() - t0
    return plan_
