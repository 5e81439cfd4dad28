"""The motion planner: robot displacements that make the calibration unique and well
conditioned, and the same checks on any list of poses.

:func:`plan` composes the planner's parts. It validates the request
(:mod:`planner.request`), designs candidate sets of views turned about the
scene centre and makes each feasible (:mod:`planner.design`: distinct rotation
axes and an image shift, seed 000 section 4), keeps the design whose refinement
is predicted the most accurate against the request's goal (:mod:`planner.bound`:
the worst of the rotation, camera centre and fx 1-sigma over the accuracy asked
for), orders its views for short travel with every straight-line move feasible
(:mod:`planner.ordering`), and
runs the checks with the prediction on the result (:mod:`planner.checks`):
uniqueness, reachability, the workspace box, visibility. :func:`check` runs the
same checks on any poses.

Frames: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]``;
``T_camera_tcp`` maps TCP-frame coordinates to camera-frame ones; motions
``B_1i = T_i^-1 T_1`` (TCP frame of view 1 to that of view i).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from planner import margins as mg
from planner.accuracy import fewest_views
from planner.bound import design_score
from planner.checks import VERDICT_ORDER, Findings, Plan, check_reach, evaluate, stereo_pairs
from planner.design import (
    camera_poses,
    candidate_designs,
    choose_shift,
    depth_variant,
    realise,
    tcp_poses,
)
from planner.eye_to_hand import check_fixed, plan_fixed
from planner.kinematics import HOME_JOINTS, inverse
from planner.ordering import order_views, shortest_open_path, travel_costs
from planner.request import Setup, setup_for
from planner.views import ViewDesign, visibility
from solver.documents.plan_request import PlanError, PlanRequest, validate_pose
from solver.poses import pose_to_matrix

UNREACHABLE_DESIGNS = (
    "unreachable: no design of views at the scene's distance stays reachable (on the "
    "start's IK branch), inside the workspace box and with the scene in view; move "
    "the start or the scene"
)
UNORDERABLE_DESIGNS = (
    "unreachable: none of the {n} feasible designs has an order of its views with every "
    "straight move feasible from the start's joints (and, for the affine method, an image "
    "shift that makes the scale observable); move the start or the scene"
)


def plan(request: PlanRequest) -> Plan:
    """Plan ``request.n_views`` positions (the start first), or with ``request.accuracy``
    the fewest that reach it (:func:`planner.accuracy.fewest_views`); see the module
    docstring.

    Raises :class:`PlanError` naming a malformed field of ``request``.
    """
    request = setup_for(request).request  # validated: the accuracy text parsed
    if request.accuracy is None:
        return plan_views(request)
    t0 = time.perf_counter()
    result = fewest_views(request, plan_views)
    result.predicted["planning_time_s"] = time.perf_counter() - t0
    return result


def plan_views(request: PlanRequest) -> Plan:
    """Plan ``request.n_views`` positions (the start first); see the module docstring."""
    t0 = time.perf_counter()
    if request.mount == "fixed":  # a camera fixed in the cell (planner.eye_to_hand)
        return _with_timing(plan_fixed(request), t0, {})
    setup = setup_for(request)
    q_start = inverse(setup.model, setup.T_base_tcp_start, HOME_JOINTS)
    scene = setup.scene
    vis0 = visibility(setup.T_base_camera_start, scene.camera, scene.centre_base, scene.radius)
    if q_start is None or not vis0.in_view(scene.camera):
        return _with_timing(_start_only(setup), t0, {})
    scored = _ranked_designs(setup, q_start)
    if not scored:
        tried = {"designs_tried": len(candidate_designs(*_views_and_method(setup)))}
        return _with_timing(_start_only(setup, UNREACHABLE_DESIGNS), t0, tried)
    # The best designs are tried in turn until one has an image shift that fixes the
    # scale and an order with every straight move feasible (all of them if need be,
    # ~0.1 s each); failing that, the best design in its shortest order.
    tried: list[tuple[np.ndarray, dict[str, Any]]] = []
    for attempt, (score, designs) in enumerate(scored):
        info: dict[str, Any] = {"designs_feasible": len(scored), "design_score": score}
        info["designs_rejected"] = attempt
        ordered, feasible = _shift_and_order(designs, setup, q_start, info)
        if feasible:
            return _with_timing(evaluate(ordered, setup), t0, info)
        tried.append((ordered, info))
    ordered, info = tried[0]
    result = evaluate(ordered, setup)
    first = next((i for i, r in enumerate(result.reasons) if r.startswith("unreachable:")), None)
    if first is not None:
        result.reasons.insert(first, UNORDERABLE_DESIGNS.format(n=len(tried)))
    return _with_timing(result, t0, info)


def _views_and_method(setup: Setup) -> tuple[int, str]:
    """How many views to design (the start is given) and for which method."""
    return setup.request.n_views - 1, setup.request.method


def _ranked_designs(setup: Setup, q_start: np.ndarray) -> list[tuple[float, list[ViewDesign]]]:
    """The feasible designs, the best by the refinement's bound first
    (:func:`planner.bound.design_score`; for the stereo method the share of poor view
    pairs is added). For the affine method the best
    :data:`~planner.margins.DEPTH_VARIANTS_TRIED` designs are also tried with the scene
    distance alternating (:func:`~planner.design.depth_variant`)."""
    scored = [_scored(d, setup, q_start) for d in candidate_designs(*_views_and_method(setup))]
    scored = sorted((s for s in scored if s is not None), key=lambda s: s[0])
    if setup.request.method == "affine":
        best = scored[: mg.DEPTH_VARIANTS_TRIED]
        variants = [_scored(depth_variant(d), setup, q_start) for _, d in best]
        scored = sorted(scored + [s for s in variants if s is not None], key=lambda s: s[0])
    return scored


def _scored(
    designs: list[ViewDesign], setup: Setup, q_start: np.ndarray
) -> tuple[float, list[ViewDesign]] | None:
    """One design made feasible and its score; ``None`` if some view cannot be. An affine
    design is scored with the provisional image shift :data:`~planner.margins.SCORE_SHIFT_PX`
    (without one, look-at views leave the scale, hence the bound, undetermined);
    :func:`choose_shift` picks the shift itself."""
    realised = realise(designs, setup, q_start)
    if realised is None:
        return None
    done, T_cam = realised
    if setup.request.method == "affine":
        shifted = [replace(d, shift_px=(mg.SCORE_SHIFT_PX, 0.0)) for d in done]
        T_cam = camera_poses(setup, shifted)
    T_tcp = tcp_poses(setup, T_cam)
    score, _ = design_score(T_tcp, setup.scene, setup.request)
    if setup.request.method == "stereo":
        pairs = stereo_pairs(setup.scene.camera_poses(T_tcp), setup.scene)
        score += 1.0 - pairs["good_pairs"] / pairs["pairs"]
    return score, done


def _shift_and_order(
    designs: list[ViewDesign], setup: Setup, q_start: np.ndarray, info: dict[str, Any]
) -> tuple[np.ndarray, bool]:
    """One design's views with the image shift that fixes the scale and the sign of
    ``mu`` (affine method; stereo designs have theirs), in an order of short travel, and
    whether every straight move of that order is feasible; ``info`` gets the shift, the
    moves avoided and the views."""
    affine = setup.request.method == "affine"
    chosen = choose_shift(designs, setup, q_start) if affine else None
    if chosen is not None:
        designs, T_tcp, shift_info = chosen
        info.update(shift_info)
    else:
        T_tcp = tcp_poses(setup, camera_poses(setup, designs))
    if _motions_ok(T_tcp, setup, chosen is not None):
        order, notes, feasible = order_views(T_tcp, setup, q_start)
    else:  # the final check refuses the motions: not worth checking the moves
        order = shortest_open_path(travel_costs(T_tcp, setup.limits))
        notes, feasible = [], False
    ordered = T_tcp[order]
    if feasible:  # the final check's own walk, joints carried from move to move
        reach = Findings()
        check_reach(ordered, setup, reach)
        if "unreachable" in reach.failed:
            notes += [f"order refused by the final check: {r}" for r in reach.failed["unreachable"]]
            feasible = False
    info["order_repairs"] = notes
    info["views"] = [_view_document(d) for d in designs]
    return ordered, feasible


def _view_document(design: ViewDesign) -> dict[str, Any]:
    return {
        "tilt_deg": math.degrees(design.tilt),
        "azimuth_deg": math.degrees(design.azimuth) % 360,
        "roll_deg": math.degrees(design.roll),
        "shift_px": list(design.shift_px),
        "depth_factor": design.depth_factor,
    }


def _motions_ok(T_base_tcp: np.ndarray, setup: Setup, shifted: bool) -> bool:
    """Whether a design's motions can pass the final check: for the affine method an
    image shift made the scale observable; for the stereo method enough view pairs fit
    seed 001's closed form."""
    if setup.request.method == "affine":
        return shifted
    pairs = stereo_pairs(setup.scene.camera_poses(T_base_tcp), setup.scene)
    return pairs["good_pairs"] >= mg.MIN_STEREO_GOOD_MOTIONS


def _start_only(setup: Setup, failure: str | None = None) -> Plan:
    """The plan of the start alone, when no views could be planned: the start's own
    problems (out of reach, scene not in view) or ``failure`` as the verdict (the
    request asked for enough views, so the start alone is not ``insufficient_views``)."""
    result = evaluate(setup.T_base_tcp_start[None], setup)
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
    checked = [validate_pose(p, f"poses[{i}]") for i, p in enumerate(poses)]
    T = np.stack([pose_to_matrix(p) for p in checked])
    start = [float(v) for v in checked[0]]
    request = (
        PlanRequest(start_pose=start) if request is None else replace(request, start_pose=start)
    )
    if request.mount == "fixed":
        return check_fixed(checked, request)
    return evaluate(T, setup_for(request))
