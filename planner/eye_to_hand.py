"""Eye-to-hand motions: the TCP presents a carried scene to a camera fixed in the cell.

The solver treats a fixed camera as the eye-in-hand problem with every robot
pose inverted (docs/eye_to_hand.md): the "TCP poses" it sees are
``P_i = T_tcp_base_i``, its "hand-eye" is ``T_camera_base`` and its "scene" is
fixed in the TCP frame. The planner's own checks apply to that swapped problem
unchanged, except reach: seed 000's uniqueness condition (two rotation axes at a
clear angle, axes not all through one point) on the motions
``B_1i = P_i^-1 P_1``, the predicted errors, and the carried scene in view and in
depth range of the fixed camera (the camera's poses in the TCP frame,
``T_tcp_camera_i = P_i T_base_camera``, see the scene ball where it sits on the
tool). Reach, joint limits, straight moves and the workspace box are checked on
the real poses ``T_base_tcp_i`` (:func:`evaluate_fixed`).

Design (:func:`plan_fixed`): each view turns the carried scene, as the camera
sees it, by a tilt of :data:`TILT_DEG` about an axis across the line of sight
(azimuths spread round it) and a roll about the line of sight, about a pivot
offset from the scene centre by up to :data:`PIVOT_OFFSET_M` (so that the axes
do not meet in one point), moves it along the line of sight by up to
:data:`DEPTH_STEP_M`, and carries it across the image (:data:`IMAGE_SPREAD`:
the points then cover the image, which makes the lens distortion observable).
Random designs are drawn from the request's seed until one passes every check.

Frames: ``T_base_tcp`` (UR poses, base <- TCP), ``T_base_camera`` (the fixed
camera's nominal pose, ``PlanRequest.T_base_camera_nominal``), the scene centre
``scene_distance`` along its optical axis at the start (or
``scene_centre_base``), carried by the tool from there.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from planner.checks import VERDICT_ORDER, Findings, Plan, check_reach, evaluate
from planner.predict import SceneModel
from planner.request import Setup, setup_for
from planner.views import ViewCamera
from solver.documents.plan_request import PlanError, PlanRequest
from solver.poses import matrix_to_pose, pose_to_matrix

TILT_DEG = (12.0, 28.0)
"""Tilts of the carried scene between views: above seed 000's 5-degree axis spread
with room to spare (planner.margins.MIN_AXIS_ANGLE_DEG), below the angle at which a
textured face seen at 0.5 m loses most of its features to foreshortening (the
eye-in-hand designs tilt 15-30 degrees about the scene, planner.design)."""

ROLL_DEG = 35.0
"""Largest roll of the carried scene about the line of sight."""

PIVOT_OFFSET_M = 0.03
"""Largest offset of a view's rotation pivot from the scene centre (each axis): axes
that miss each other by centimetres make the scale observable (eq. (10)) while the
scene stays near the image centre."""

DEPTH_STEP_M = 0.04
"""Largest move of the scene along the line of sight: 8 % of 0.5 m, inside any
lens's depth of field at that distance."""

IMAGE_SPREAD = 0.7
"""Each view carries the scene across the fixed camera's image, to this fraction of the
half field of view (at the scene's depth) from the image centre, at azimuths spread
round it. A camera on the hand keeps the scene near the image centre; a fixed camera
can watch it anywhere, and it must: distortion is only observable where points reach
the image's outer half (solver.refine.thresholds.DISTORTION_OBSERVABLE_COVERAGE). On
the simulated cell the features of centred views reach 6 % of the image and the
unmodelled 4 px lens distortion biased the camera's rotation by 2-4 of its own sigmas
(bench/eye_to_hand.py). At 0.5 the points reached 0.64 of the half-diagonal: the
distortion was estimated but its ``k2`` and tangential terms traded against the
principal point, and a principal point 1 px off turned the camera by the same angle
(seed 6: cx -0.96 px, 3.6 of its sigmas, rotation 0.067 deg against 0.020 reported;
0.003 deg and cx -0.01 px at 0.7); over 20 seeds the RMS rotation error halved
(0.025 to 0.013 deg), the normalised RMS fell from 1.53 to 1.39, near the 1.33 of the
same cell without lens distortion (docs/eye_to_hand.md, "Measured"). 0.6 left one
seed of 20 unconverged; at 0.8 one of two seeds tried gave no result. The planner's
checks keep the scene's disc the 5 % margin inside the 72 x 49 degree lens's image
at 0.5 m (planner.margins.IMAGE_MARGIN_FRACTION), drawing designs until one passes."""

SPREAD_SCENE_RADIUS_M = 0.05
"""The scene radius :data:`IMAGE_SPREAD` is for: the plan request's default 5 cm ball.
A larger carried scene (its radius in the request) has its centre carried less far, by
the difference of the radii, so that its disc reaches as far out as the default's and
stays in view (an 8 cm scene was ``out_of_view`` on the simulated cell before); a
smaller one is carried as far as the default. The routine tracks a fixed camera's scene
inside the plan's scene circle only (service.routine.scene_roi), so the radius given is
also how much of the carried object is tracked (bench/eye_to_hand.py
``--scene-radius``; docs/eye_to_hand.md, "Measured")."""

MAX_FACING_DEG = 50.0
"""Largest angle between the carried scene's side that faces the camera at the start
and its line of sight to the camera in a view. The planner's scene is a ball, which
looks the same from every side; a carried scene does not: turned further than this,
its texture is foreshortened below cos(50 deg) = 0.64 of its width, where tracked
patches deform past what the tracker follows, and beyond 90 degrees it shows its
back. Eye-in-hand designs never need it (a camera turned away loses the scene
itself); the eye-to-hand designs stay within 28 + 15 degrees (:data:`TILT_DEG`)."""

MAX_DESIGNS = 40
"""Random designs tried before the best failed one is returned (one takes 10-30 ms;
on the simulated cell the first or second passes)."""


@dataclass(frozen=True)
class FixedSetup:
    """A fixed-camera request in the planner's terms: the real robot (reach) and the
    swapped problem (motions, views)."""

    real: Setup  # the real poses: model, limits, start
    swapped: Setup  # the swapped problem's start P_1 = T_tcp_base_1 and scene
    T_base_camera: np.ndarray
    centre_base: np.ndarray  # the carried scene's centre at the start


def fixed_setup(request: PlanRequest) -> FixedSetup:
    """Validate ``request`` (``mount: "fixed"``) and build both problems;
    :class:`PlanError` names a missing or bad field."""
    if request.T_base_camera_nominal is None:
        raise PlanError("T_base_camera_nominal", "required for mount 'fixed', missing")
    real = setup_for(replace(request, T_camera_tcp_nominal=None))
    T_base_camera = np.asarray(request.T_base_camera_nominal, dtype=float)
    if request.scene_centre_base is not None:
        centre = np.asarray(request.scene_centre_base, dtype=float)
    else:
        centre = T_base_camera[:3, 3] + request.scene_distance * T_base_camera[:3, 2]
    T_tcp_base = np.linalg.inv(real.T_base_tcp_start)
    centre_tcp = T_tcp_base[:3, :3] @ centre + T_tcp_base[:3, 3]
    camera = ViewCamera.from_fov(request.image_size, request.fov_deg)
    scene = SceneModel(centre_tcp, request.scene_radius, camera, np.linalg.inv(T_base_camera))
    swapped = Setup(request, real.model, real.limits, T_tcp_base, scene)
    return FixedSetup(real, swapped, T_base_camera, centre)


def evaluate_fixed(T_base_tcp: np.ndarray, setup: FixedSetup) -> Plan:
    """All checks and the prediction for real poses ``(n, 4, 4)``: the swapped problem's
    (:func:`planner.checks.evaluate` on ``T_tcp_base_i``) but for reach and travel,
    which are the real poses' (:func:`planner.checks.check_reach`)."""
    swapped = evaluate(np.linalg.inv(T_base_tcp), setup.swapped)
    reach = Findings()
    joints, times = check_reach(T_base_tcp, setup.real, reach)
    swapped_only = ("unreachable:", "slow:")
    reasons = [r for r in swapped.reasons if not r.startswith(swapped_only)]
    reasons = reach.failed.get("unreachable", []) + reasons + facing_problems(T_base_tcp, setup)
    failed = {r.split(":", 1)[0] for r in reasons}
    pred = dict(swapped.predicted)
    pred["motion_time_s"] = float(sum(times))
    pred["move_times_s"] = times
    pred["travel_m"] = float(np.sum(np.linalg.norm(np.diff(T_base_tcp[:, :3, 3], axis=0), axis=1)))
    pred["joint_positions"] = joints
    pred["mount"] = "fixed"
    poses = [matrix_to_pose(T) for T in T_base_tcp]
    verdict = next((v for v in VERDICT_ORDER if v in failed), "ok")
    return Plan(poses, verdict, reasons, pred)


def facing_problems(T_base_tcp: np.ndarray, setup: FixedSetup) -> list[str]:
    """``out_of_view`` for each view that turns the carried scene more than
    :data:`MAX_FACING_DEG` away from the camera (the sight lines in the TCP frame)."""
    centre_tcp = setup.swapped.scene.centre_base
    T_tcp_camera = setup.swapped.scene.camera_poses(np.linalg.inv(T_base_tcp))
    sight = T_tcp_camera[:, :3, 3] - centre_tcp
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    angles = np.degrees(np.arccos(np.clip(sight @ sight[0], -1.0, 1.0)))
    return [
        f"out_of_view: pose {i}: the carried scene is turned {a:.0f} deg away from the camera "
        f"(more than {MAX_FACING_DEG:g} deg from the side it shows at the start)"
        for i, a in enumerate(angles)
        if a > MAX_FACING_DEG
    ]


def _screw(axis: np.ndarray, angle: float, pivot: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """The base-frame motion turning by ``angle`` about ``axis`` through ``pivot``, then
    moving by ``shift``."""
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(axis * angle).as_matrix()
    M[:3, 3] = pivot - M[:3, :3] @ pivot + shift
    return M


def design_fixed(rng: np.random.Generator, setup: FixedSetup, n_views: int) -> np.ndarray:
    """One random design: the start, then ``n_views - 1`` poses (module docstring)."""
    T0, c = setup.real.T_base_tcp_start, setup.centre_base
    sight = c - setup.T_base_camera[:3, 3]
    sight /= np.linalg.norm(sight)
    across = np.cross(sight, setup.T_base_camera[:3, 1])
    across /= np.linalg.norm(across)
    poses = [T0]
    azimuths = rng.permutation(np.linspace(0, 2 * np.pi, n_views - 1, endpoint=False))
    places = rng.permutation(np.linspace(0, 2 * np.pi, n_views - 1, endpoint=False))
    for az, place in zip(azimuths + rng.uniform(-0.3, 0.3, n_views - 1), places, strict=True):
        axis = Rotation.from_rotvec(sight * az).apply(across)
        tilt = _screw(axis, np.radians(rng.uniform(*TILT_DEG)), c, np.zeros(3))
        roll = np.radians(rng.uniform(-ROLL_DEG, ROLL_DEG))
        pivot = c + rng.uniform(-PIVOT_OFFSET_M, PIVOT_OFFSET_M, 3)
        step = sight * rng.uniform(-DEPTH_STEP_M, DEPTH_STEP_M)
        step += _across_image(setup, place)
        poses.append(_screw(sight, roll, pivot, step) @ tilt @ T0)
    return np.stack(poses)


def _across_image(setup: FixedSetup, place: float) -> np.ndarray:
    """The move (base frame) that carries the scene centre :data:`IMAGE_SPREAD` of the
    half field of view from the image centre, towards ``place`` (radians, from the
    image's ``x`` towards its ``y``), at the scene's depth."""
    T = setup.T_base_camera
    depth = float(np.dot(setup.centre_base - T[:3, 3], T[:3, 2]))
    half = np.tan(np.radians(np.asarray(setup.real.request.fov_deg, dtype=float)) / 2)
    larger = max(setup.real.request.scene_radius - SPREAD_SCENE_RADIUS_M, 0.0)
    reach = np.clip(IMAGE_SPREAD * depth * half - larger, 0.0, None)
    du, dv = reach * np.array([np.cos(place), np.sin(place)])
    return du * T[:3, 0] + dv * T[:3, 1]


def plan_fixed(request: PlanRequest) -> Plan:
    """Plan ``request.n_views`` eye-to-hand positions (the start first): random designs
    (:func:`design_fixed`) from ``request.seed`` until one passes every check, else
    the one with the fewest failed checks."""
    setup = fixed_setup(request)
    rng = np.random.default_rng(request.seed)
    start = evaluate_fixed(setup.real.T_base_tcp_start[None], setup)
    blocking = [r for r in start.reasons if r.startswith(("unreachable:", "out_of_view:"))]
    if blocking:  # the start itself: no design can mend it
        return replace(start, verdict=blocking[0].split(":", 1)[0], reasons=blocking)
    best: Plan | None = None
    for attempt in range(MAX_DESIGNS):
        candidate = evaluate_fixed(design_fixed(rng, setup, request.n_views), setup)
        candidate.predicted["designs_tried"] = attempt + 1
        if candidate.verdict == "ok":
            return candidate
        failures = sum(r.split(":", 1)[0] in VERDICT_ORDER for r in candidate.reasons)
        if best is None or failures < best.predicted["failures"]:
            best = candidate
            best.predicted["failures"] = failures
    assert best is not None
    return best


def check_fixed(poses: list[list[float]], request: PlanRequest) -> Plan:
    """The checks of :func:`evaluate_fixed` on the operator's poses."""
    return evaluate_fixed(pose_to_matrix(np.asarray(poses, dtype=float)), fixed_setup(request))
