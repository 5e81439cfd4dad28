"""The full calibration routine on the emulated UR (through ``ur://``, the real
``ur_rtde`` client and :class:`drivers.ur.URArm`) with a simulated camera that
renders from the pose the emulated arm reports; and each fault mid-routine
ending it cleanly: arm stopped, error named, the views gathered so far kept.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.ur import URArm
from planner import plan
from planner.limits import MotionLimits
from service.calibration import plan_request_for
from service.registry import open_arm, open_camera
from service.routine import RoutineOutcome, run_routine
from sim_backend.ur_emulator import EmulatorProcess
from solver.documents.observations import parse_observations

SPEED, ACCELERATION = 0.5, 2.0
"""Faster than the routine's defaults (the emulated arm moves in real time)."""
LIMITS = MotionLimits(max_speed=SPEED, max_acceleration=ACCELERATION)

HAND_EYE_TOLERANCE_DEG = 1.0
"""The simulated cell's refined hand-eye rotation is ~0.2 deg off the truth with
these views; 1 deg is the margin for this one seeded run."""


pytestmark = pytest.mark.usefixtures("ur_watchdog")  # tests/conftest.py: no hang, one emulator


def routine(
    emu: EmulatorProcess, job_dir: Path, n_views: int, fault: str | None = None
) -> tuple[RoutineOutcome, Any, URArm, int]:
    """Run the routine on a reset emulator; the outcome, the camera's ground truth,
    the (closed) arm and the index of the first emulator command it sent."""
    emu.reset()
    first = len(emu.commands())
    arm = open_arm(f"ur://{emu.host}?lock_dir={job_dir}", LIMITS)
    assert isinstance(arm, URArm)
    camera = open_camera("sim", arm)
    try:
        the_plan = plan(plan_request_for(arm, camera, n_views=n_views))
        assert the_plan.verdict == "ok", the_plan.reasons
        if fault is not None:
            # 0.3 s into the third move (the first one goes to the start pose)
            duration = 1.0 if fault == "drop_connection" else None
            emu.inject(fault, on_motion=3, delay=0.3, duration=duration)
        outcome = run_routine(
            arm, camera, the_plan, job_dir, speed=SPEED, acceleration=ACCELERATION
        )
        return outcome, camera.ground_truth, arm, first
    finally:
        camera.close()
        arm.close()


def test_the_full_routine_on_the_emulated_ur(emulator: EmulatorProcess, tmp_path: Path) -> None:
    t0 = time.monotonic()
    outcome, truth, _, first = routine(emulator, tmp_path, n_views=5)
    elapsed = time.monotonic() - t0
    assert outcome.state == "succeeded", outcome.error
    assert outcome.result is not None and outcome.result["verdict"] == "ok"
    R = np.asarray(outcome.result["hand_eye"]["R_camera_tcp"])
    error_deg = np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude())
    assert error_deg < HAND_EYE_TOLERANCE_DEG
    # the poses recorded are those the emulated controller reached: the plan's
    obs = parse_observations(json.loads((tmp_path / "observations.json").read_text()))
    planned = outcome.plan.poses
    assert len(obs.views) == len(planned) == 5
    for view, pose in zip(obs.views, planned, strict=True):
        assert np.allclose(view.tcp_pose, pose, atol=1e-9)
    # and the controller received exactly one moveL per view, with the caps
    moves = [c for c in emulator.commands(first) if c["name"] == "movel"]
    assert [m["pose"] for m in moves] == [pytest.approx(p) for p in planned]
    assert all(m["v"] == SPEED and m["a"] == ACCELERATION for m in moves)
    durations = [
        e["duration"] for e in emulator.request("events")["events"] if e["event"] == "movel"
    ]
    assert elapsed > sum(durations[-5:])  # the arm moved in real time


FAULTS = {
    "protective_stop": "protective stop",
    "drop_connection": "lost connection",
    "freeze_stream": "frozen",
}
"""The emulator's faults (an emergency stop takes the protective stop's path through
the driver; tests/test_ur_driver.py covers it)."""


@pytest.mark.parametrize("kind", list(FAULTS))
def test_a_fault_mid_routine_ends_it_cleanly(
    emulator: EmulatorProcess, tmp_path: Path, kind: str
) -> None:
    outcome, _, arm, first = routine(emulator, tmp_path, n_views=4, fault=kind)
    assert outcome.state == "failed"
    assert outcome.error is not None and FAULTS[kind] in outcome.error
    assert "view 3 of 4" in outcome.error
    # the views gathered before the fault are kept, on disk too
    assert outcome.observations is not None and len(outcome.observations["views"]) == 2
    on_disk = json.loads((tmp_path / "observations.json").read_text())
    assert len(on_disk["views"]) == 2
    assert (tmp_path / "frames" / "view_001.png").exists()
    assert not (tmp_path / "frames" / "view_002.png").exists()
    # the arm is stopped, latched, and nothing moved after the fault
    state = emulator.wait_until_still()
    assert state["runtime_state"] == "STOPPED"
    assert arm.fault is not None and FAULTS[kind] in arm.fault
    moves = [c for c in emulator.commands(first) if c["name"] == "movel"]
    assert len(moves) == 3
    emulator.clear()
