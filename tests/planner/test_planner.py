"""Tests of the planner (planner/plan.py and the request, checks, design, ordering,
views and predict modules it composes): planned
motions satisfy seed 000's uniqueness condition, reachability and visibility;
degenerate motions are refused by ``check`` with the right verdict; the predicted
accuracy agrees with an independent Monte Carlo."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from planner import PlanError, PlanRequest, check, plan
from planner import margins as mg
from planner.checks import stereo_pairs
from planner.kinematics import (
    HOME_JOINTS,
    UR_MODELS,
    configuration,
    get_model,
    inverse,
    linear_path,
    start_branch_joints,
    within_limits,
)
from planner.limits import MotionLimits
from planner.ordering import feasible_open_path, shortest_open_path
from planner.predict import SceneModel
from planner.views import ViewCamera
from sim_backend.arm import DEFAULT_START_POSE, SimArm
from sim_backend.camera import IMAGE_SIZE, NOMINAL_FOV_DEG, default_T_camera_tcp
from sim_backend.synthetic import (
    SEED000_BOX_M,
    AffineCamera,
    PinholeCamera,
    box_faces_scene,
    look_at,
    orbit_poses,
    simulate,
    single_axis_poses,
    translation_poses,
)
from solver.affine import analyse_motions, solve_affine
from solver.documents.observations import parse_observations
from solver.poses import matrix_to_pose, motion_tcp1_to_tcpi, pose_to_matrix

START = [0.4, -0.1, 0.5, math.pi, 0.0, 0.0]  # 50 cm above the base plane, tool down (UR5e)


def _matrices(poses: list[list[float]]) -> np.ndarray:
    return np.stack([pose_to_matrix(p) for p in poses])


def _mount(request: PlanRequest) -> np.ndarray:
    """``T_camera_tcp`` of the request."""
    m = request.T_camera_tcp_nominal
    return np.eye(4) if m is None else np.asarray(m, dtype=float)


def _scene_centre(request: PlanRequest) -> np.ndarray:
    T = pose_to_matrix(request.start_pose) @ np.linalg.inv(_mount(request))
    return T[:3, 3] + request.scene_distance * T[:3, 2]


def _pinhole(request: PlanRequest) -> PinholeCamera:
    w, h = request.image_size
    fx = (w / 2) / math.tan(math.radians(request.fov_deg[0]) / 2)
    fy = (h / 2) / math.tan(math.radians(request.fov_deg[1]) / 2)
    return PinholeCamera(np.array([[fx, 0, w / 2], [0, fy, h / 2], [0, 0, 1.0]]))


def assert_plan_sound(request: PlanRequest, poses: list[list[float]]) -> None:
    """The planned poses, checked independently of the planner's own bookkeeping."""
    T = _matrices(poses)
    assert len(poses) == request.n_views
    assert np.allclose(T[0], pose_to_matrix(request.start_pose))
    # seed 000's uniqueness condition with the planner's margins
    B = motion_tcp1_to_tcpi(T)
    motions = analyse_motions(B[:, :3, :3], B[:, :3, 3])
    assert motions.max_axis_angle_deg >= mg.MIN_AXIS_ANGLE_DEG
    if request.method == "affine":
        assert motions.fixed_point_residual >= mg.MIN_FIXED_POINT_RESIDUAL
    # reachability: in the box, IK within limits, and the simulated arm runs the moves
    model = get_model(request.robot)
    limits = MotionLimits.of(request.limits)  # the request's limits as the drivers apply them
    for pose in T:
        assert limits.contains(pose[:3, 3])
        q = inverse(model, pose)
        assert q is not None and within_limits(model, q)
    arm = SimArm(request.robot, limits, start_pose=request.start_pose)
    for pose in poses[1:]:
        arm.move_linear(pose, limits.max_speed, limits.max_acceleration)
    assert np.allclose(arm.true_tcp_pose(), poses[-1], atol=1e-7)
    # visibility: the whole scene ball projects inside the image with the margin
    camera = _pinhole(request)
    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(200, 3))
    sphere = _scene_centre(request) + request.scene_radius * sphere / np.linalg.norm(
        sphere, axis=1, keepdims=True
    )
    w, h = request.image_size
    margin = mg.IMAGE_MARGIN_FRACTION * min(w, h) - 2.0  # the planner's disc is a bound
    for pose in T @ np.linalg.inv(_mount(request)):  # T_base_camera
        x_camera = (sphere - pose[:3, 3]) @ pose[:3, :3]
        assert np.all(x_camera[:, 2] > 0)
        uv = camera.project(x_camera)
        assert np.all((uv >= margin) & (uv <= np.array([w, h]) - margin))


@st.composite
def requests(
    draw: st.DrawFn, method: str = "affine", n_views: st.SearchStrategy[int] | None = None
) -> PlanRequest:
    robot = draw(st.sampled_from(sorted(UR_MODELS)))
    reach = get_model(robot).reach
    rho = draw(st.floats(0.35, 0.6)) * reach
    azimuth = draw(st.floats(0.0, 2 * math.pi))
    height = draw(st.floats(0.3, 0.6)) * reach
    yaw = draw(st.floats(0.0, 2 * math.pi))
    lean = draw(st.lists(st.floats(-0.25, 0.25), min_size=3, max_size=3))
    R = (
        Rotation.from_rotvec(lean)
        * Rotation.from_euler("z", yaw)
        * Rotation.from_rotvec([math.pi, 0, 0])
    )
    start = [rho * math.cos(azimuth), rho * math.sin(azimuth), height, *R.as_rotvec()]
    assume(inverse(get_model(robot), pose_to_matrix(start)) is not None)  # a start it can be at
    return PlanRequest(
        start_pose=[float(v) for v in start],
        robot=robot,
        scene_distance=draw(st.floats(0.35, 0.65)) * reach,
        n_views=draw(st.integers(3, 7) if n_views is None else n_views),
        method=method,
        seed=draw(st.integers(0, 100)),
    )


PROPERTY_SETTINGS = settings(
    derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
"""The planner's property tests run the same examples on every run (no flaky CI);
the hard cases found so far are pinned with ``@example``."""

BASE_AT_ITS_LIMIT = PlanRequest(
    start_pose=[-0.3410672692305788, -0.08108546688625691, 0.38244374999999997, math.pi, 0, 0],
    robot="ur3e",
    scene_distance=0.33995,
    n_views=3,
)
"""Found by this test: the start's joints nearest HOME_JOINTS put the base 8.6 degrees
from its +360 degree limit; the designed view that needs the base turned further is
on the start's IK branch only one full turn of the base away, so no straight move
reaches it. The planner used to return such a plan, refused by its own final check."""

WALL_AND_BASE_LIMIT = PlanRequest(
    start_pose=[
        -0.8610230179516017,
        -0.10491711194393395,
        0.883603699285819,
        -2.8722864255585963,
        -0.549753952384232,
        -0.07658484474224268,
    ],
    robot="ur10e",
    scene_distance=0.8220127694887435,
    n_views=5,
    seed=46,
)
"""4 cm from the workspace box's wall and the base 3 degrees from its limit: feasible
views on one side of the scene only (far azimuth fallbacks)."""

SHIFT_OUT_OF_REACH = PlanRequest(
    start_pose=[
        -0.25150870710276657,
        -0.0988557745341393,
        0.25259401725325714,
        -2.2674281447158537,
        -2.00202574047267,
        -0.08791928193952418,
    ],
    robot="ur3e",
    scene_distance=0.3731228842111158,
    n_views=6,
    seed=85,
)
"""The best design's views have no image shift that keeps them reachable (the planner
used to return it scale_unobservable); the next design has, after a repaired order."""

EIGHTH_DESIGN = PlanRequest(
    start_pose=[
        -0.3532986159372462,
        -0.11019746751187032,
        0.22104603511628096,
        -1.9769192592828444,
        -2.1099855649255255,
        0.0642995410894701,
    ],
    robot="ur3e",
    scene_distance=0.3740654731107228,
    n_views=4,
    seed=14,
)
"""The seven best designs have no order of feasible straight moves (the planner used
to give up after four, unreachable); the eighth has."""


@settings(PROPERTY_SETTINGS, max_examples=8)
@example(request=BASE_AT_ITS_LIMIT)
@example(request=WALL_AND_BASE_LIMIT)
@example(request=SHIFT_OUT_OF_REACH)
@example(request=EIGHTH_DESIGN)
@given(request=requests())
def test_every_affine_plan_is_unique_reachable_and_in_view(request: PlanRequest) -> None:
    result = plan(request)
    assert result.verdict == "ok", result.reasons
    assert_plan_sound(request, result.poses)
    assert check(result.poses, request).verdict == "ok"


MANY_MOVES_AVOIDED = PlanRequest(
    start_pose=[
        0.11669701405341841,
        0.280911733171921,
        0.21758217354490395,
        -0.3867056158189315,
        3.0680254539552365,
        0.1267954781202206,
    ],
    robot="ur3e",
    scene_distance=0.3449450342100494,
    n_views=7,
    method="stereo",
    seed=68,
)
"""A stereo plan whose shortest orders pass singularities (several moves avoided)."""


def _identity_mount_scene(request: PlanRequest) -> SceneModel:
    """The planner's scene model of a request with the identity mount."""
    return SceneModel(
        _scene_centre(request),
        request.scene_radius,
        ViewCamera.from_fov(request.image_size, request.fov_deg),
        np.eye(4),
    )


@settings(PROPERTY_SETTINGS, max_examples=3)
@example(request=MANY_MOVES_AVOIDED)
@given(request=requests(method="stereo"))
def test_every_stereo_plan_has_good_view_pairs(request: PlanRequest) -> None:
    result = plan(request)
    assert result.verdict == "ok", result.reasons
    assert_plan_sound(request, result.poses)
    T = _matrices(result.poses)  # identity mount: the camera poses
    pairs = stereo_pairs(T, _identity_mount_scene(request))
    assert pairs["good_pairs"] >= max(mg.MIN_STEREO_GOOD_MOTIONS, pairs["pairs"] // 3)


THREE_VIEW_EDGE_AND_PLANAR = PlanRequest(
    start_pose=[
        -0.6877244785087596,
        0.31716715900455555,
        0.8262613139390884,
        -1.2407456863698996,
        2.7337597950420656,
        0.16562318834856277,
    ],
    robot="ur10e",
    scene_distance=0.6030909272100016,
    n_views=3,
    seed=72,
)
"""Found by a search over random starts (13 of 300 3-view stereo plans failed where the
mono plan succeeded, bench/stereo_plans.py): every ring design put its second view on an
edge point (a tilt about the start image's y axis: axis in a camera plane from the
start) and the first view's depth step cancelled its image shift along the axis
(planar), one good pair of three. planner.design.opposite_corner_designs fixes it."""

THREE_VIEW_UR3E = PlanRequest(
    start_pose=[
        0.27328578607694304,
        -0.014288675325122666,
        0.35213883366329435,
        2.6353770768670306,
        -1.2075570999763285,
        0.01121379509261529,
    ],
    robot="ur3e",
    scene_distance=0.3229021769068346,
    n_views=3,
    seed=9,
)
"""The same failure on a UR3e (found by the same search)."""


@settings(PROPERTY_SETTINGS, max_examples=12)
@example(request=THREE_VIEW_EDGE_AND_PLANAR)
@example(request=THREE_VIEW_UR3E)
@given(request=requests(method="affine", n_views=st.just(3)))
def test_a_three_view_stereo_plan_exists_wherever_a_mono_plan_does(request: PlanRequest) -> None:
    """Issue 15: the stereo design fails on 3 views from no start that reaches a mono plan."""
    assume(plan(request).verdict == "ok")
    stereo = replace(request, method="stereo")
    result = plan(stereo)
    assert result.verdict == "ok", result.reasons
    assert_plan_sound(stereo, result.poses)
    pairs = stereo_pairs(_matrices(result.poses), _identity_mount_scene(stereo))
    assert pairs["good_pairs"] >= mg.MIN_STEREO_GOOD_MOTIONS


def test_plan_for_the_simulated_cell_mount_and_lens() -> None:
    """The simulated cell's camera: 7 cm off the flange axis, ~7.5 degrees misaligned,
    a 72x49 degree lens on 1280x800 (what the routine plans for)."""
    request = PlanRequest(
        start_pose=list(DEFAULT_START_POSE),
        n_views=8,
        scene_radius=0.08,
        T_camera_tcp_nominal=default_T_camera_tcp().tolist(),
        image_size=IMAGE_SIZE,
        fov_deg=NOMINAL_FOV_DEG,
    )
    result = plan(request)
    assert result.verdict == "ok", result.reasons
    assert_plan_sound(request, result.poses)


def test_plan_is_deterministic_and_its_document_is_json() -> None:
    request = PlanRequest(start_pose=START, n_views=4)
    a, b = plan(request), plan(request)
    assert a.poses == b.poses
    doc = json.loads(json.dumps(a.to_document()))
    assert set(doc) == {"poses", "verdict", "reasons", "predicted"}
    pred = doc["predicted"]
    assert pred["noise_px"] == request.noise_px
    assert len(pred["eq9_singular_values"]) == 9
    assert pred["eq9_second_smallest_relative"] >= mg.MIN_EQ9_SECOND_SMALLEST
    assert pred["eq10_condition"] <= mg.MAX_EQ10_CONDITION
    assert pred["motion_time_s"] > 0 and len(pred["move_times_s"]) == 3


def test_too_few_views_is_insufficient_views() -> None:
    # a request for fewer than seed 000's three views is malformed (one bound, 3..60,
    # in solver/documents/plan_request.py); fewer poses to check are a verdict
    with pytest.raises(PlanError) as err:
        plan(PlanRequest(start_pose=START, n_views=2))
    assert err.value.field == "n_views"
    assert check([START, START]).verdict == "insufficient_views"


@pytest.mark.parametrize(
    ("field", "changes"),
    [
        ("start_pose", {"start_pose": [0.4, 0.0, 0.5]}),
        ("robot", {"robot": "ur7e"}),
        ("n_views", {"n_views": 0}),
        ("method", {"method": "bundle"}),
        ("scene_radius", {"scene_radius": -0.1}),
        ("fov_deg", {"fov_deg": (200.0, 40.0)}),
        ("T_camera_tcp_nominal", {"T_camera_tcp_nominal": (2 * np.eye(4)).tolist()}),
        ("limits.max_speed", {"limits": MotionLimits(max_speed=0.0)}),
    ],
)
def test_bad_requests_name_the_field(field: str, changes: dict) -> None:
    request = PlanRequest(**{"start_pose": START, **changes})
    with pytest.raises(PlanError) as err:
        plan(request)
    assert err.value.field == field


# --------------------------------------------------------------------------- refusals


def _camera_start() -> tuple[np.ndarray, np.ndarray]:
    T0 = pose_to_matrix(START)
    return T0, T0[:3, 3] + 0.5 * T0[:3, 2]


def _check(T_base_camera: np.ndarray, **request_fields) -> tuple[str, list[str]]:
    poses = [matrix_to_pose(T) for T in T_base_camera]  # identity mount
    result = check(poses, PlanRequest(start_pose=poses[0], **request_fields))
    return result.verdict, result.reasons


def test_look_at_orbit_is_scale_unobservable() -> None:
    _, centre = _camera_start()
    orbit = orbit_poses(centre, 6, 0.5, 25.0, direction=np.array([0.0, 0.0, -1.0]))
    verdict, reasons = _check(orbit, scene_centre_base=centre.tolist())
    assert verdict == "scale_unobservable"
    assert "through one point" in reasons[0] and "orbit" in reasons[0]


def test_look_at_views_at_varied_distances_are_scale_unobservable() -> None:
    """No common fixed point (the solver's motion test passes), but the scene centre
    stays on the image centre: eq. (10)'s right-hand side vanishes."""
    T0, centre = _camera_start()
    rng = np.random.default_rng(4)
    views = [T0]
    for i in range(5):
        d = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).apply([0.0, 0.0, -1.0])
        views.append(look_at(centre - (0.45 + 0.02 * i) * d, centre, rng.uniform(-0.5, 0.5)))
    B = motion_tcp1_to_tcpi(np.stack(views))
    assert analyse_motions(B[:, :3, :3], B[:, :3, 3]).fixed_point_residual > 0.05
    verdict, reasons = _check(np.stack(views), scene_centre_base=centre.tolist())
    assert verdict == "scale_unobservable"
    assert "eq. (10) condition" in reasons[0] and "moves 0 px" in reasons[0]


def test_single_axis_rotations_are_degenerate_motion() -> None:
    T0, centre = _camera_start()
    poses = single_axis_poses(
        T0, np.array([1.0, 0.3, 0.2]), centre, np.array([0, 10, 20, -10, -20, 30])
    )
    verdict, reasons = _check(poses)
    assert verdict == "degenerate_motion"
    assert "single rotation axis" in reasons[0]


def test_pure_translations_are_degenerate_motion() -> None:
    T0, _ = _camera_start()
    verdict, reasons = _check(translation_poses(T0, np.random.default_rng(0), 6, 0.04))
    assert verdict == "degenerate_motion"
    assert "pure translations" in reasons[0]


def _pan_tilt(T0: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """A pan-tilt head: pan about the vertical through ``pivot``, tilt about the
    camera's x axis through it."""
    poses = []
    for pan, tilt in [(0, 0), (15, 0), (-15, 0), (0, 12), (15, 12), (-15, -12)]:
        R = (
            Rotation.from_rotvec([0, 0, math.radians(pan)])
            * Rotation.from_rotvec(T0[:3, 0] * math.radians(tilt))
        ).as_matrix()
        S = np.eye(4)
        S[:3, :3] = R
        S[:3, 3] = pivot - R @ pivot
        poses.append(S @ T0)
    return np.stack(poses)


def test_pan_tilt_motions_are_refused_for_both_methods() -> None:
    T0, _ = _camera_start()
    poses = _pan_tilt(T0, T0[:3, 3] + np.array([0.0, 0.0, 0.05]))
    verdict, reasons = _check(poses)
    assert verdict == "scale_unobservable"
    assert "pan-tilt" in reasons[0]
    verdict, reasons = _check(poses, method="stereo")
    assert verdict == "degenerate_motion"
    assert "seed 001" in reasons[0]
    assert any("x-z or y-z plane" in r for r in reasons)
    assert any("planar" in r for r in reasons)


def test_unreachable_and_out_of_view_poses_are_named() -> None:
    good = plan(PlanRequest(start_pose=START, n_views=4)).poses
    far = [*good[:3], [2.0, 0.0, 0.5, math.pi, 0.0, 0.0]]
    verdict, reasons = check(far).verdict, check(far).reasons
    assert verdict == "unreachable"
    assert any("pose 3" in r and "workspace box" in r for r in reasons)
    assert any("pose 3 is out of reach" in r for r in reasons)
    away = [
        *good[:3],
        matrix_to_pose(pose_to_matrix(good[3]) @ pose_to_matrix([0, 0, 0, 0.9, 0, 0])),
    ]
    result = check(away)
    assert result.verdict == "out_of_view"
    assert any(r.startswith("out_of_view: pose 3") for r in result.reasons)


def test_a_view_one_base_turn_away_is_out_of_reach_from_the_start() -> None:
    """The cause of BASE_AT_ITS_LIMIT: a pose on the start's IK branch whose joints,
    within the limits, are a full base turn away; no straight move gets there."""
    model = get_model(BASE_AT_ITS_LIMIT.robot)
    T_start = pose_to_matrix(BASE_AT_ITS_LIMIT.start_pose)
    q_start = inverse(model, T_start, HOME_JOINTS)
    assert q_start[0] > 2 * math.pi - math.radians(9)  # the base 8.6 deg from +360 deg
    view = [-0.34851446783750295, -0.21687268163168893, 0.35415324940063725]
    view += [-2.6721977275801483, -0.716013223121382, -0.18820808816172724]
    T_view = pose_to_matrix(view)  # a view the planner used to accept
    q_view = inverse(model, T_view, q_start)
    assert configuration(model, q_view) == configuration(model, q_start)
    assert abs(q_view[0] - q_start[0]) > math.pi  # wrapped round by the limit
    assert start_branch_joints(model, T_view, q_start) is None
    assert not linear_path(model, T_start, q_start, T_view).feasible


class _ForbiddenMoves:
    """Moves between graph nodes, feasible unless listed (for the order search alone)."""

    def __init__(self, forbidden: set[tuple[int, int]]) -> None:
        self.forbidden = forbidden

    def failure(self, a: int, b: int) -> str | None:
        return "forbidden" if (a, b) in self.forbidden else None


def test_feasible_open_path_backtracks_round_infeasible_moves() -> None:
    x = np.array([0.0, 1.0, 2.0, 3.0])
    cost = np.abs(x[:, None] - x[None, :])
    moves = _ForbiddenMoves({(0, 1), (1, 3), (2, 3)})  # 0-2-1 and 0-2-3 are dead ends
    assert shortest_open_path(cost) == [0, 1, 2, 3]
    assert feasible_open_path(cost, moves) == [0, 3, 2, 1]
    assert feasible_open_path(cost, _ForbiddenMoves({(0, 1), (0, 2), (0, 3)})) is None


def test_shortest_open_path_orders_points_on_a_line() -> None:
    x = np.array([0.0, 0.7, 0.2, 0.9, 0.4])
    cost = np.abs(x[:, None] - x[None, :])
    assert shortest_open_path(cost) == [0, 2, 4, 1, 3]


# --------------------------------------------------------------------------- prediction


@pytest.mark.parametrize(("n_views", "noise_px"), [(3, 0.5), (6, 1.0)])
def test_predicted_accuracy_agrees_with_monte_carlo(n_views: int, noise_px: float) -> None:
    """Seed 000's 5x4x4 cm box (a different scene from the planner's model) observed
    from the planned poses by an exact affine camera, solved through the document path."""
    half_diagonal = float(np.linalg.norm(SEED000_BOX_M)) / 2
    request = PlanRequest(
        start_pose=START, n_views=n_views, noise_px=noise_px, scene_radius=half_diagonal
    )
    result = plan(request)
    assert result.verdict == "ok"
    predicted = result.predicted["rotation_error_deg"]
    T_base_camera = _matrices(result.poses)  # identity mount
    depth = result.predicted["model"]["start_depth_m"]
    fx, fy = result.predicted["model"]["focal_px"]
    camera = AffineCamera(np.diag([fx / depth, fy / depth]), np.array([640.0, 480.0]))
    rng = np.random.default_rng(2024)
    errors = []
    for _ in range(60):
        points = box_faces_scene(rng, mg.PREDICTION_TRACKS, SEED000_BOX_M, _scene_centre(request))
        doc, truth = simulate(rng, points, T_base_camera, np.eye(4), camera, noise_px)
        out = solve_affine(parse_observations(doc))
        assert out["verdict"] == "ok"
        R = np.array(out["hand_eye"]["R_camera_tcp"])
        errors.append(np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude()))
    measured = float(np.median(errors))
    assert 0.5 < predicted / measured < 2.0, (predicted, measured)


def test_zero_noise_prediction_is_exact_and_bias_is_reported() -> None:
    result = plan(PlanRequest(start_pose=START, n_views=5, noise_px=0.0))
    assert result.verdict == "ok"
    assert result.predicted["rotation_error_deg"] < 1e-6
    assert result.predicted["solver_ok_fraction"] == 1.0
    assert result.predicted["perspective_bias_deg"] is not None
