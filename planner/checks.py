"""The planner's checks on a list of poses, and the plan document they give.

Seed 000, section 4: the hand-eye rotation, the affine intrinsics and the
metric scale are unique when (i) two motions ``B_1i`` rotate about clearly
different axes and (ii) the scale is observable, which seed 000 guarantees by
a screw motion and which also holds for axes that do not meet in one point
(docs/seed_notes.md). A look-at orbit fails (ii): every axis passes through the
scene centre. So does any set of views that keeps the scene centre on one
image point: eq. (10)'s right-hand side, the image motion of the scene's
centroid, is then zero (:mod:`planner.margins`, ``MAX_EQ10_CONDITION``).
:func:`check_motions` applies both with the planner's margins.

For the stereo method (seed 001) the rig motions between views (every pair of
views, as :func:`solver.stereo.solve_stereo` uses by default) should rotate
clearly, about an axis clear of the camera's x-z and y-z planes (eq. (22) is
0/0 there), and not be planar (eq. (22) rejects planar motions); at least two
must (:func:`check_stereo`).

Every pose must be inside the workspace box and reachable within the joint
limits, every straight move between consecutive poses feasible
(:func:`check_reach`); the scene must stay in view, near the image centre, and
(affine method) far enough for the affine model (:func:`check_views`).
:func:`evaluate` runs them all with the prediction. Verdicts: ``ok`` or the
first failed condition of :data:`VERDICT_ORDER`; reasons list every failed
condition, then the marginal ones.

Frames: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]``;
``T_camera_tcp`` maps TCP-frame coordinates to camera-frame ones; motions
``B_1i = T_i^-1 T_1`` (TCP frame of view 1 to that of view i).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from planner import margins as mg
from planner.kinematics import HOME_JOINTS, inverse, linear_path, motion_duration
from planner.predict import SceneModel, predict
from planner.request import Setup
from planner.views import Visibility, visibility
from solver.affine import thresholds as th
from solver.documents.result import to_jsonable
from solver.poses import matrix_to_pose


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
    "accuracy_unreachable",
)
"""The verdict is the first failed condition in this order (the motions' own
defects first: they do not go away by moving the cell); ``accuracy_unreachable``
is the fewest-views search's (planner/accuracy.py), given when every other check
passes."""


@dataclass
class Findings:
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


def check_motions(pred: dict[str, Any], shift_px: float, method: str, f: Findings) -> None:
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


def check_stereo(T_base_camera: np.ndarray, setup: Setup, f: Findings) -> dict[str, Any]:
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


def check_reach(
    T_base_tcp: np.ndarray, setup: Setup, f: Findings
) -> tuple[list[list[float]] | None, list[float]]:
    """Every pose inside the box and within joint limits, every straight move feasible;
    the joint positions and each move's time (None where unknown)."""
    lim = setup.limits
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


def check_views(vis: list[Visibility], setup: Setup, f: Findings) -> None:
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


def evaluate(T_base_tcp: np.ndarray, setup: Setup) -> Plan:
    """All checks and the prediction for poses ``(n, 4, 4)``."""
    req = setup.request
    f = Findings()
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
    pred = predict(T_base_tcp, setup.scene, req.noise_px, req.seed, req.method == "stereo")
    if pred["motions"] is not None:
        centres = [v.centre_px for v in vis if v.centre_px is not None]
        shift = (
            max(float(np.linalg.norm(np.subtract(c, centres[0]))) for c in centres)
            if centres
            else 0.0
        )
        check_motions(pred, shift, req.method, f)
    if req.method == "stereo" and n >= 2:
        pred["stereo"] = check_stereo(T_base_camera, setup, f)
    joints, times = check_reach(T_base_tcp, setup, f)
    check_views(vis, setup, f)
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
