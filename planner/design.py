"""View design: the candidate sets of views, each made feasible, and the image shift.

A planned view is the start view turned about the scene centre
(:mod:`planner.views`): tilts of the line of sight at azimuths spread round the
start image (distinct rotation axes, seed 000 section 4 (i)), rolls about it
(axes out of the image plane), and one small image shift of the scene against
the start (the scale, hence the sign of eq. (10)'s ``mu``). The affine designs
spread the azimuths round the circle (:func:`affine_designs`); the stereo designs
walk a ring of diagonal steps (:func:`stereo_designs`, seed 001). Each view is
made feasible one by one (:func:`realise`: the first of its fallbacks inside the
workspace box, with the scene in view, on the start's IK branch), and for the
affine method :func:`choose_shift` picks the image shift that makes the scale
observable at the least predicted perspective bias.

Frames: ``T_base_camera`` of designed views, ``T_base_tcp = T_base_camera
T_camera_tcp`` through the nominal mount; the start's TCP pose comes first.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np

from planner import margins as mg
from planner.bound import design_score
from planner.kinematics import start_branch_joints
from planner.predict import conditioning, perspective_bias, start_depth
from planner.request import Setup
from planner.views import ViewDesign, designed_camera_pose, visibility


def affine_designs(m: int) -> list[list[ViewDesign]]:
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


def depth_variant(designs: list[ViewDesign]) -> list[ViewDesign]:
    """The same views with the scene distance alternating by
    :data:`~planner.margins.AFFINE_DEPTH_STEP` up and down (with the roll's sign)."""
    return [
        replace(d, depth_factor=1 + (mg.AFFINE_DEPTH_STEP if k % 2 else -mg.AFFINE_DEPTH_STEP))
        for k, d in enumerate(designs)
    ]


_GOLDEN = (math.sqrt(5.0) - 1) / 2
"""Image shifts of the stereo views turn by the golden angle: no two alike."""

_STEREO_RING = ((1, 1), (2, 0), (1, -1), (0, -2), (-1, -1), (-2, 0), (-1, 1), (0, 2))
"""Tilt rotation vectors (units of half the maximum tilt, start-image x and y) of the
stereo designs: every step between neighbours, and from the start to a corner,
is diagonal in the image."""


def stereo_designs(m: int) -> list[list[ViewDesign]]:
    """Views for seed 001, where each motion between consecutive views counts.

    The views walk round :data:`_STEREO_RING` from one of its corners: every
    consecutive motion turns about an axis near an image diagonal (clear of the
    camera's x-z and y-z planes), plus the alternating roll (out of the image
    plane). A pair of look-at views differs by a rotation about the scene
    centre, a planar motion; its screw pitch is the difference of the scene
    centre's camera coordinates along the axis, so the distance alternates
    (:data:`~planner.margins.STEREO_DEPTH_STEP`) and the scene's image
    position differs from view to view (:data:`~planner.margins.STEREO_SHIFT_PX`).
    Two views (a three-view plan) also get :func:`opposite_corner_designs`.
    """
    unit = np.radians(mg.MAX_TILT_DEG) / 2
    roll = np.radians(mg.STEREO_ROLL_DEG)
    shift = mg.STEREO_SHIFT_PX
    designs = opposite_corner_designs(unit, roll, shift) if m == 2 else []
    for first in (0, 2, 4, 6):
        for way in (1, -1):
            views = []
            for k in range(m):
                i, j = _STEREO_RING[(first + way * k) % len(_STEREO_RING)]
                sign = -1.0 if (k + k // len(_STEREO_RING)) % 2 == 0 else 1.0  # laps alternate
                views.append(
                    ViewDesign(
                        unit * math.hypot(i, j),
                        math.atan2(j, i),
                        sign * roll,
                        shift_px=_golden_shift(k, shift),
                        depth_factor=1 + sign * mg.STEREO_DEPTH_STEP,
                    )
                )
            designs.append(views)
    return designs


def _golden_shift(k: int, shift: float) -> tuple[float, float]:
    turn = 2 * np.pi * ((k * _GOLDEN) % 1.0)
    return shift * math.cos(turn), shift * math.sin(turn)


def opposite_corner_designs(unit: float, roll: float, shift: float) -> list[list[ViewDesign]]:
    """Two views for a three-view stereo plan: a corner of :data:`_STEREO_RING` and the
    opposite one, rolled the same way, one nearer and one farther than the start.

    With three views, two of the three view pairs contain the start, so the motion from the
    start to each view counts as much as the one between them. The ring's walk puts the
    second view on an edge point, a tilt about the start image's x or y axis (its axis in a
    camera plane), and the first view's depth step can cancel its image shift along the axis
    (no screw pitch, planar): 13 of 300 random starts with a mono plan
    (bench/stereo_plans.py, seed 1) had a single good pair of three, none since. Opposite
    corners make every motion diagonal (start to each corner, corner to corner); the common
    roll keeps the two motions from the start ~70 degrees apart (seed 000's axis spread) and
    the depth steps of opposite sign give the corner-to-corner motion its pitch.
    """
    designs = []
    for first in (0, 2, 4, 6):
        i, j = _STEREO_RING[first]
        for roll_sign in (-1.0, 1.0):
            designs.append(
                [
                    ViewDesign(
                        unit * math.hypot(i, j),
                        math.atan2(side * j, side * i),
                        roll_sign * roll,
                        shift_px=_golden_shift(k, shift),
                        depth_factor=1 - side * mg.STEREO_DEPTH_STEP,
                    )
                    for k, side in enumerate((1, -1))
                ]
            )
    return designs


def candidate_designs(m: int, method: str) -> list[list[ViewDesign]]:
    return stereo_designs(m) if method == "stereo" else affine_designs(m)


def view_ok(T_base_camera: np.ndarray, setup: Setup, q_start: np.ndarray) -> bool:
    """Pose-level checks of one designed view: box, scene in the image, joints reached
    continuously from the start's (:func:`start_branch_joints`)."""
    T_base_tcp = T_base_camera @ setup.scene.T_camera_tcp
    if not setup.limits.contains(T_base_tcp[:3, 3]):
        return False
    vis = visibility(T_base_camera, setup.scene.camera, setup.scene.centre_base, setup.scene.radius)
    if not vis.in_view(setup.scene.camera):
        return False
    return start_branch_joints(setup.model, T_base_tcp, q_start) is not None


def fallback_designs(design: ViewDesign) -> Iterator[ViewDesign]:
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


def realise(
    designs: list[ViewDesign], setup: Setup, q_start: np.ndarray
) -> tuple[list[ViewDesign], np.ndarray] | None:
    """The designs made feasible one by one (the first feasible of
    :func:`fallback_designs`), with their ``T_base_camera``; ``None`` if some view
    cannot be made feasible."""
    done, poses = [], []
    for d in designs:
        for trial in fallback_designs(d):
            T = designed_camera_pose(setup.start_frame, setup.scene.camera, trial)
            if view_ok(T, setup, q_start):
                done.append(trial)
                poses.append(T)
                break
        else:
            return None
    return done, np.stack(poses)


def camera_poses(setup: Setup, designs: list[ViewDesign]) -> np.ndarray:
    """``T_base_camera`` of designed views ``(m, 4, 4)``."""
    return np.stack(
        [designed_camera_pose(setup.start_frame, setup.scene.camera, d) for d in designs]
    )


def tcp_poses(setup: Setup, T_base_camera_views: np.ndarray) -> np.ndarray:
    return np.concatenate(
        [setup.T_base_tcp_start[None], T_base_camera_views @ setup.scene.T_camera_tcp]
    )


def scale_ok(T_base_tcp: np.ndarray, setup: Setup) -> bool:
    """Eq. (10) and the fixed-point test clear their margins (noise-free)."""
    pred = conditioning(T_base_tcp, setup.scene, start_depth(setup.scene, T_base_tcp))
    return (
        pred["motions"]["fixed_point_residual"] >= mg.MIN_FIXED_POINT_RESIDUAL
        and pred["eq10_condition"] <= mg.MAX_EQ10_CONDITION
    )


def choose_shift(
    designs: list[ViewDesign], setup: Setup, q_start: np.ndarray
) -> tuple[list[ViewDesign], np.ndarray, dict[str, Any]] | None:
    """The image shift that makes the scale observable: in each direction the smallest
    that clears the margins, of the directions the one the refinement's bound scores
    best (:func:`planner.bound.design_score`), preferring a perspective bias under
    :data:`~planner.margins.MARGINAL_BIAS_DEG`."""
    best: tuple[tuple[bool, float], list[ViewDesign], np.ndarray, dict[str, Any]] | None = None
    for k in range(mg.SHIFT_DIRECTIONS):
        angle = 2 * np.pi * k / mg.SHIFT_DIRECTIONS
        direction = np.array([math.cos(angle), math.sin(angle)])
        for step in mg.SHIFT_STEPS_PX:
            shift = (float(step * direction[0]), float(step * direction[1]))
            shifted = [replace(d, shift_px=shift) for d in designs]
            T_cam = camera_poses(setup, shifted)
            T_tcp = tcp_poses(setup, T_cam)
            if not scale_ok(T_tcp, setup):
                continue
            if not all(view_ok(T, setup, q_start) for T in T_cam):
                break  # a larger shift in this direction will not come back into view
            bias, _ = perspective_bias(T_tcp, setup.scene)
            accuracy, bound = design_score(T_tcp, setup.scene, setup.request)
            score = (bias is None or bias > mg.MARGINAL_BIAS_DEG, accuracy)
            if best is None or score < best[0]:
                best = (
                    score,
                    shifted,
                    T_tcp,
                    {
                        "shift_px": step,
                        "shift_direction_deg": math.degrees(angle),
                        "perspective_bias_deg": bias,
                        "design_score": accuracy,
                        "design_bound": bound,
                    },
                )
            break
    if best is None:
        return None
    return best[1], best[2], best[3]
