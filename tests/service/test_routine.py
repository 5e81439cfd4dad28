"""The calibration routine end to end on the simulated cell: rendered images, tracked,
solved; cancel, dry run and refusals before moving.

Bounds (how they were chosen):

- Mono, seed 000's affine method, 6 planned views: the hand-eye rotation is off
  by the affine model's bias on a pinhole camera (docs/seed_notes.md), which on this
  cell (a 9 cm frustum and two boxes at 0.5 m, an 880 px camera) measured
  0.7-1.8 degrees over 8 seeds, the same to 0.05 degree when the solver is given
  the exact projections of the very same tracks instead of the tracked points.
  Bound: 3 degrees; and the tracking may add at most 0.3 degree to the bias.
- Stereo, seed 001's closed form: fx came out 1.0-1.8 % high on 9 seeds (the
  unmodelled lens distortion of ~4 px at the corners; docs/seed_notes.md's ~10 %
  at 0.3 px is for noisier matches than these ~0.05 px ones), the principal
  point 5-17 px off. Bounds: 3 % and 25 px.
"""

from __future__ import annotations

import copy
import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner import Plan, plan
from service.calibration import plan_request_for
from service.routine import SCENE_ROI_FRACTION, frame_path, run_routine, scene_roi, track_job
from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera
from solver.documents.observations import (
    complete_tracks,
    parse_observations,
    parse_observations_json,
)
from solver.methods import solve

AFFINE_BOUND_DEG = 3.0
TRACKING_EXCESS_DEG = 0.3
STEREO_FOCAL_BOUND = 0.03
STEREO_PRINCIPAL_POINT_BOUND_PX = 25.0
EVENT_TYPES = {
    "plan", "progress", "pose_reached", "frame_grabbed", "tracked", "solved", "failed",
    "cancelled",
}  # fmt: skip


def _rotation_error_deg(R: Any, R_true: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(np.asarray(R) @ R_true.T).magnitude()))


@pytest.fixture(scope="module")
def mono_plan() -> Plan:
    arm = SimArm()
    the_plan = plan(plan_request_for(arm, SimCamera(arm), n_views=6))
    assert the_plan.verdict == "ok", the_plan.reasons
    return the_plan


def test_mono_routine_recovers_the_hand_eye_rotation(mono_plan: Plan, tmp_path: Path) -> None:
    arm = SimArm()
    camera = SimCamera(arm)
    events: list[dict[str, Any]] = []
    out = run_routine(arm, camera, mono_plan, tmp_path, method="affine", on_event=events.append)
    assert out.state == "succeeded", out.error
    result = out.result
    assert result is not None and result["verdict"] == "ok"
    truth = camera.ground_truth
    err = _rotation_error_deg(result["hand_eye"]["R_camera_tcp"], truth.R_camera_tcp)
    assert err < AFFINE_BOUND_DEG

    # the same tracks, projected exactly: what the affine model alone costs
    obs = parse_observations(out.observations)
    ids, uv = complete_tracks(obs.views)
    X = truth.scene_points(uv[0], mono_plan.poses[0])
    exact = copy.deepcopy(out.observations)
    for view, pose in zip(exact["views"], mono_plan.poses, strict=True):
        view["points"] = dict(zip(ids, truth.project(X, pose).tolist(), strict=True))
    bias = solve(parse_observations(exact), "affine")
    bias_deg = _rotation_error_deg(bias["hand_eye"]["R_camera_tcp"], truth.R_camera_tcp)
    assert err < bias_deg + TRACKING_EXCESS_DEG

    # the job directory
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        Path(frame_path(i)).name for i in range(6)
    ]
    saved = json.loads((tmp_path / "observations.json").read_text())
    assert saved == json.loads(json.dumps(out.observations))
    assert json.loads((tmp_path / "result.json").read_text())["verdict"] == "ok"
    assert json.loads((tmp_path / "plan.json").read_text())["poses"] == mono_plan.poses
    # the recorded poses are the ones the arm reported, one move per view
    assert [v["tcp_pose"] for v in saved["views"]] == [
        e["pose"] for e in events if e["type"] == "pose_reached"
    ]
    assert len(arm.moves()) == 6

    # events: JSON-ready, in order, with index/total/stage
    json.dumps(events)
    assert {e["type"] for e in events} <= EVENT_TYPES
    assert events[0]["type"] == "plan" and events[-1]["type"] == "solved"
    assert all(e["total"] == 6 and "index" in e and "stage" in e for e in events)
    grabbed = [e for e in events if e["type"] == "frame_grabbed"]
    assert [e["index"] for e in grabbed] == list(range(6))
    assert [e["frame"] for e in grabbed] == [frame_path(i) for i in range(6)]
    tracked = next(e for e in events if e["type"] == "tracked")
    assert tracked["tracks"] == len(ids)


def test_stereo_routine_recovers_the_intrinsics(tmp_path: Path) -> None:
    arm = SimArm()
    camera = SimCamera(arm, stereo=True)
    the_plan = plan(plan_request_for(arm, camera, n_views=6))
    assert the_plan.verdict == "ok", the_plan.reasons
    out = run_routine(arm, camera, the_plan, tmp_path, method="stereo")
    assert out.state == "succeeded", out.error
    assert out.result is not None and out.result["verdict"] == "ok"
    assert (tmp_path / frame_path(5, right=True)).exists()
    truth = camera.ground_truth
    for side, K_true in (("left", truth.K), ("right", truth.K_right)):
        K = np.asarray(out.result["intrinsics"][side]["K"])
        assert abs(K[0, 0] / K_true[0, 0] - 1) < STEREO_FOCAL_BOUND
        assert abs(K[1, 1] / K_true[1, 1] - 1) < STEREO_FOCAL_BOUND
        assert np.hypot(*(K[:2, 2] - K_true[:2, 2])) < STEREO_PRINCIPAL_POINT_BOUND_PX


def test_cancel_between_views_stops_the_arm_and_keeps_the_views(
    mono_plan: Plan, tmp_path: Path
) -> None:
    arm = SimArm()
    camera = SimCamera(arm)
    cancel = threading.Event()
    events: list[dict[str, Any]] = []

    def on_event(event: dict[str, Any]) -> None:
        events.append(event)
        if event["type"] == "frame_grabbed" and event["index"] == 1:
            cancel.set()

    out = run_routine(arm, camera, mono_plan, tmp_path, on_event=on_event, cancel=cancel)
    assert out.state == "cancelled" and "view" in (out.error or "")
    assert len(arm.moves()) == 2  # no motion after the cancel
    assert "stop" in [e["command"] for e in arm.log[arm.log.index(arm.moves()[-1]) :]]
    assert out.observations is not None and len(out.observations["views"]) == 2
    saved = parse_observations_json((tmp_path / "observations.json").read_text())
    assert len(saved.views) == 2 and saved.views[1].tcp_pose is not None
    assert (tmp_path / frame_path(1)).exists() and not (tmp_path / frame_path(2)).exists()
    assert not (tmp_path / "result.json").exists() and out.result is None
    assert events[-1]["type"] == "cancelled"


def test_cancel_during_a_move_stops_the_arm_mid_way(mono_plan: Plan, tmp_path: Path) -> None:
    arm = SimArm(time_scale=0.3)  # the moves take ~0.5 s of real time
    camera = SimCamera(arm)
    cancel = threading.Event()

    def on_event(event: dict[str, Any]) -> None:
        if event["type"] == "progress" and event["index"] == 1 and event["stage"] == "moving":
            threading.Timer(0.15, cancel.set).start()

    out = run_routine(arm, camera, mono_plan, tmp_path, on_event=on_event, cancel=cancel)
    assert out.state == "cancelled"
    moves = arm.moves()
    assert len(moves) == 2 and moves[-1]["outcome"].startswith("stopped")
    gap = np.subtract(arm.true_tcp_pose()[:3], mono_plan.poses[1][:3])
    assert np.linalg.norm(gap) > 0.01  # it stopped on the way
    assert out.observations is not None and len(out.observations["views"]) == 1


def test_dry_run_checks_and_sends_no_motion(mono_plan: Plan, tmp_path: Path) -> None:
    arm = SimArm()
    out = run_routine(arm, SimCamera(arm), mono_plan, tmp_path, dry_run=True)
    assert out.state == "dry_run" and out.error is None
    assert arm.moves() == []
    assert (tmp_path / "plan.json").exists() and not any((tmp_path / "frames").iterdir())


def test_an_unreachable_pose_stops_the_routine_before_moving(
    mono_plan: Plan, tmp_path: Path
) -> None:
    arm = SimArm()
    poses = [list(p) for p in mono_plan.poses]
    poses[2] = [1.6, 0.0, 0.3, np.pi, 0.0, 0.0]
    bad = Plan(poses, "ok", [], mono_plan.predicted)
    events: list[dict[str, Any]] = []
    out = run_routine(arm, SimCamera(arm), bad, tmp_path, on_event=events.append)
    assert out.state == "failed"
    assert "pose 3 of 6" in out.error and "unreachable" in out.error
    assert arm.moves() == [] and events[-1]["type"] == "failed"


def test_a_refused_plan_is_not_run(mono_plan: Plan, tmp_path: Path) -> None:
    arm = SimArm()
    refused = Plan(mono_plan.poses, "scale_unobservable", ["all axes meet"], {})
    out = run_routine(arm, SimCamera(arm), refused, tmp_path)
    assert out.state == "failed" and "scale_unobservable" in out.error
    assert arm.moves() == []


def test_a_motion_failure_stops_the_arm_and_names_the_cause(
    mono_plan: Plan, tmp_path: Path
) -> None:
    arm = SimArm()
    out = run_routine(arm, SimCamera(arm), mono_plan, tmp_path, speed=0.5)  # above the cap
    assert out.state == "failed"
    assert "view 1 of 6" in out.error and "speed 0.5" in out.error
    assert arm.log[-1]["command"] == "stop"
    assert out.observations is None


def _cancel_after_view(index: int) -> tuple[threading.Event, Any]:
    """A cancel event set when view ``index`` (from 0) has been grabbed."""
    cancel = threading.Event()

    def on_event(event: dict[str, Any]) -> None:
        if event["type"] == "frame_grabbed" and event["index"] == index:
            cancel.set()

    return cancel, on_event


MIN_TRACKS_KEPT = 50
"""Complete tracks an interrupted three-view run must keep: a full six-view run keeps
~100 of ~200 detected (tracks are lost with each larger motion), three views more."""


def test_an_interrupted_run_keeps_tracked_observations(mono_plan: Plan, tmp_path: Path) -> None:
    """Issue 16: after a cancel the kept observations.json had zero points (tracking ran
    only at the end). Now every view gathered carries its tracked points."""
    arm = SimArm()
    cancel, on_event = _cancel_after_view(2)
    out = run_routine(arm, SimCamera(arm), mono_plan, tmp_path, on_event=on_event, cancel=cancel)
    assert out.state == "cancelled"
    saved = parse_observations_json((tmp_path / "observations.json").read_bytes())
    assert len(saved.views) == 3 and all(v.tcp_pose is not None for v in saved.views)
    ids, uv = complete_tracks(saved.views)
    assert len(ids) >= MIN_TRACKS_KEPT and uv.shape == (3, len(ids), 2)
    assert saved.meta["frames"] == [frame_path(i) for i in range(3)]
    assert saved.meta["tracking"]["complete_tracks"] == len(ids)


def test_a_resumed_run_goes_on_from_the_view_where_it_stopped(
    mono_plan: Plan, tmp_path: Path
) -> None:
    arm = SimArm()
    cancel, on_event = _cancel_after_view(2)
    run_routine(arm, SimCamera(arm), mono_plan, tmp_path, on_event=on_event, cancel=cancel)
    kept = parse_observations_json((tmp_path / "observations.json").read_bytes())
    first_frames = [(tmp_path / frame_path(i)).read_bytes() for i in range(3)]

    arm = SimArm()  # a new session: the same cell, the arm where the controller left it
    events: list[dict[str, Any]] = []
    out = run_routine(
        arm, SimCamera(arm), mono_plan, tmp_path, method="affine", on_event=events.append,
        gathered=kept,
    )  # fmt: skip
    assert out.state == "succeeded", out.error
    assert out.result is not None and out.result["verdict"] == "ok"
    grabbed = [e["index"] for e in events if e["type"] == "frame_grabbed"]
    assert grabbed == [3, 4, 5] and len(arm.moves()) == 3  # only the views not gathered
    assert [(tmp_path / frame_path(i)).read_bytes() for i in range(3)] == first_frames
    saved = parse_observations_json((tmp_path / "observations.json").read_bytes())
    assert [v.tcp_pose for v in saved.views[:3]] == [v.tcp_pose for v in kept.views]
    assert len(saved.views) == 6 and saved.meta["frames"] == [frame_path(i) for i in range(6)]


def test_track_job_tracks_the_saved_frames_again(mono_plan: Plan, tmp_path: Path) -> None:
    arm = SimArm()
    cancel, on_event = _cancel_after_view(1)
    run_routine(arm, SimCamera(arm), mono_plan, tmp_path, on_event=on_event, cancel=cancel)
    kept = json.loads((tmp_path / "observations.json").read_text())
    for view in kept["views"]:
        view["points"] = {}  # as a crash before any tracking would have left it
    (tmp_path / "observations.json").write_text(json.dumps(kept))
    report = track_job(tmp_path)
    saved = parse_observations_json((tmp_path / "observations.json").read_bytes())
    ids, _ = complete_tracks(saved.views)
    assert len(saved.views) == 2 and report.complete_tracks == len(ids) >= MIN_TRACKS_KEPT


def test_the_tracked_region_is_most_of_the_image_except_for_the_closed_forms() -> None:
    circle = {"views": [{"scene_centre_px": [640.0, 400.0], "scene_radius_px": 100.0}]}
    the_plan = Plan([], "ok", [], circle)
    size = (1280, 800)
    u0, v0, u1, v1 = scene_roi(the_plan, size, "auto")
    assert (u1 - u0) >= SCENE_ROI_FRACTION * 1279 - 1e-9
    assert (v1 - v0) >= SCENE_ROI_FRACTION * 799 - 1e-9
    assert scene_roi(the_plan, size, "refine") == (u0, v0, u1, v1)
    for closed_form in ("affine", "stereo"):  # the plan's circle enlarged by 10 %
        assert scene_roi(the_plan, size, closed_form) == pytest.approx((530, 290, 750, 510))
    # a circle reaching beyond the central region grows it (clipped to the image)
    wide = Plan(
        [], "ok", [], {"views": [{"scene_centre_px": [100.0, 400.0], "scene_radius_px": 150.0}]}
    )
    assert scene_roi(wide, size, "auto")[0] == 0.0
