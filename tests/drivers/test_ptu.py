"""The pan-tilt driver through real pyserial against the pty emulator.

Hardware check (skipped unless asked for):
``MOTIONCAL_HARDWARE=ptu MOTIONCAL_PTU_URL=ptu:///dev/ttyUSB0?baud=9600``
``pytest tests/drivers/test_ptu.py``
"""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.interfaces import Arm, MotionError
from drivers.ptu import (
    ARCSEC_PER_RAD,
    REPLY_TIMEOUT_S,
    PanTiltArm,
    PtuBusyError,
    PtuDisconnectedError,
    PtuError,
    open_ptu,
    parse_ptu_url,
)
from planner.limits import MotionLimits, PanTiltLimits
from planner.pan_tilt import forward, head_geometry, plan_pan_tilt, spread_angles
from service.registry import DeviceUrlError, open_arm, open_camera
from service.routine import run_routine
from sim_backend.ptu_emulator import D46_RESOLUTION_ARCSEC, PtuEmulator, PtuSpec
from sim_backend.synthetic import box_faces_scene, seed000_affine_camera
from solver.affine import solve_affine_arrays
from solver.documents.result import VERDICTS
from solver.poses import matrix_to_pose, pose_to_matrix

STEP_RAD = D46_RESOLUTION_ARCSEC / ARCSEC_PER_RAD
FAST = PanTiltLimits(max_pan_speed=np.deg2rad(120.0), max_tilt_speed=np.deg2rad(120.0))


@pytest.fixture
def emulator():
    with PtuEmulator(PtuSpec(default_speed=2000)) as emu:
        yield emu


def _open(emu: PtuEmulator, limits: PanTiltLimits = FAST, query: str = "", **kwargs):
    return open_ptu(f"ptu://{emu.device}?baud=9600{query}", limits=limits, **kwargs)


def test_opening_configures_the_unit_and_reads_its_limits(emulator):
    unit = _open(emulator)
    try:
        # The unit starts echoing and verbose (power-on defaults); the driver turns both off.
        assert emulator.received[:4] == ["ED", "FT", "I", "LE"]
        assert not emulator.echo and emulator.terse and not emulator.slaved
        assert unit.info.pan_limits == (-3090, 3090)
        assert unit.info.tilt_limits == (-907, 604)
        assert unit.info.pan_resolution_arcsec == pytest.approx(D46_RESOLUTION_ARCSEC)
        # Effective limits: the tighter of the configuration and the unit's own.
        assert unit.limits.pan == pytest.approx((-3090 * STEP_RAD, 3090 * STEP_RAD))
        assert unit.limits.tilt == pytest.approx((-907 * STEP_RAD, 604 * STEP_RAD))
        assert unit.limits.max_pan_speed == pytest.approx(np.deg2rad(120.0))
    finally:
        unit.close()


@pytest.mark.parametrize("line_end", ["\r", "\r\n"])
def test_move_reaches_the_target_and_reports_the_pose(line_end):
    with PtuEmulator(PtuSpec(line_end=line_end)) as emu:
        unit = _open(emu)
        try:
            pan, tilt = np.deg2rad(12.0), np.deg2rad(-7.0)
            reached = unit.move_to(pan, tilt)
            # Quantised to the unit's steps: within half a step, and what the unit says.
            assert abs(reached[0] - pan) <= STEP_RAD / 2 + 1e-12
            assert abs(reached[1] - tilt) <= STEP_RAD / 2 + 1e-12
            assert emu.positions() == (round(pan / STEP_RAD), round(tilt / STEP_RAD))
            T = pose_to_matrix(unit.tcp_pose())
            assert np.allclose(T, forward(unit.geometry, *reached), atol=1e-9)
            assert "A" in emu.received  # the controller confirmed completion
        finally:
            unit.close()


def test_out_of_range_positions_are_refused_before_sending(emulator):
    limits = PanTiltLimits(pan=(-0.5, 0.5), tilt=(-0.2, 0.2), max_pan_speed=1.0, max_tilt_speed=1.0)
    unit = _open(emulator, limits)
    try:
        sent = len(emulator.received)
        with pytest.raises(MotionError, match=r"pan 45\.000 deg outside"):
            unit.move_to(np.deg2rad(45.0), 0.0)
        with pytest.raises(MotionError, match="tilt"):
            unit.move_to(0.0, -0.3)
        assert len(emulator.received) == sent  # nothing went to the unit
        # A dry run of a whole plan names every position that may not be sent.
        reasons = unit.validate([(0.0, 0.0), (0.6, 0.0), (0.1, 0.1), (0.0, 0.25)])
        assert [r.split(":")[0] for r in reasons] == ["position 1", "position 3"]
        assert len(emulator.received) == sent
        with pytest.raises(MotionError, match="speed"):
            unit.set_speed(2.0)
    finally:
        unit.close()


def test_the_units_own_refusals_come_back_as_errors(emulator):
    unit = _open(emulator)
    try:
        # Out of range at the wire: the unit's limit check and its message.
        with pytest.raises(PtuError, match="Maximum allowable Pan position is 3090"):
            unit.connection.transact("PP5000")
        with pytest.raises(PtuError, match="Minimum allowable Tilt position is -907"):
            unit.connection.transact("TP-1000")
        with pytest.raises(PtuError, match="Maximum allowable Pan speed is 2900"):
            unit.connection.transact("PS9000")
        with pytest.raises(PtuError, match="Illegal Command"):
            unit.connection.transact("XYZZY")
        # A refusal in the middle of a move: the move fails and the unit is halted.
        emulator.fail_next("TP", "Tilt axis fault")
        with pytest.raises(PtuError, match="Tilt axis fault"):
            unit.move_to(0.1, 0.05)
        assert emulator.received[-1] == "H"
    finally:
        unit.close()


def test_cancel_halts_the_head_mid_move(emulator):
    unit = _open(emulator, query="&speed=10")
    try:
        cancel = threading.Event()
        threading.Timer(0.15, cancel.set).start()
        t0 = time.monotonic()
        with pytest.raises(PtuError, match="cancelled"):
            unit.move_to(np.deg2rad(40.0), np.deg2rad(10.0), cancel=cancel)
        assert time.monotonic() - t0 < 0.5
        assert "H" in emulator.received
        stopped = emulator.positions()
        assert 0 < stopped[0] < round(np.deg2rad(40.0) / STEP_RAD)
        time.sleep(0.1)
        assert emulator.positions() == stopped  # it stays where it halted
    finally:
        unit.close()


def test_stop_from_another_thread_halts_a_move(emulator):
    unit = _open(emulator, query="&speed=10")
    try:
        threading.Timer(0.1, unit.stop).start()
        with pytest.raises(PtuError, match="stopped"):
            unit.move_to(np.deg2rad(-40.0), 0.0)
        assert emulator.received[-1] == "H"
    finally:
        unit.close()


def test_unplugging_mid_move_fails_clearly_and_nothing_more_is_sent(emulator):
    unit = _open(emulator, query="&speed=10")
    threading.Timer(0.15, emulator.unplug).start()
    t0 = time.monotonic()
    with pytest.raises(PtuDisconnectedError, match="disconnected"):
        unit.move_to(np.deg2rad(40.0), 0.0)
    assert time.monotonic() - t0 < 1.0
    last = unit.command_log[-1]
    assert last.reply is None and "disconnected" in last.error
    # Later calls fail at once with the same cause; stop never raises.
    with pytest.raises(PtuDisconnectedError):
        unit.positions()
    unit.stop()
    unit.close()


def test_a_unit_that_stops_answering_times_out(emulator):
    # The default reply timeout: opening with a short one (0.2 s) made the handshake's
    # first reply race the emulator's thread on a loaded machine (one CI run).
    unit = _open(emulator)
    try:
        emulator.stall()
        t0 = time.monotonic()
        with pytest.raises(PtuError, match="no reply to 'PP'"):
            unit.positions()
        waited = time.monotonic() - t0
        assert REPLY_TIMEOUT_S * 0.9 < waited < REPLY_TIMEOUT_S + 0.6, waited
    finally:
        emulator.stall(False)
        unit.close()


def test_an_axis_limit_hit_fails_the_move(emulator):
    unit = _open(emulator, query="&speed=10")
    try:
        threading.Timer(0.1, emulator.hit_limit, args=("tilt",)).start()
        with pytest.raises(PtuError, match="tilt axis hit its limit"):
            unit.move_to(np.deg2rad(20.0), np.deg2rad(15.0))
    finally:
        unit.close()


def test_one_owner_at_a_time(emulator):
    unit = _open(emulator)
    try:
        with pytest.raises(PtuBusyError, match="in use"):
            _open(emulator)
    finally:
        unit.close()
    with _open(emulator) as again:  # free again once the first owner closed
        assert again.positions() == (0.0, 0.0)


def test_every_command_is_logged_to_a_file(emulator, tmp_path):
    log_path = tmp_path / "ptu_commands.jsonl"
    unit = _open(emulator, log_path=log_path)
    try:
        unit.move_to(0.05, 0.02)
    finally:
        unit.close()
    records = [json.loads(line) for line in log_path.read_text().splitlines()]
    assert [r["command"] for r in records] == [r.command for r in unit.command_log]
    assert [r["command"] for r in records][:4] == ["ED", "FT", "I", "LE"]
    assert {"PP", "TP", "A"} <= {r["command"][:2].rstrip("0123456789-") for r in records}
    assert all(r["reply"] is not None for r in records)


def test_slaved_execution_starts_at_await(emulator):
    """The emulator's ``S`` mode, at the wire: positions are held until ``A``."""
    unit = _open(emulator)
    try:
        c = unit.connection
        c.transact("S")
        c.transact("PP100")
        c.transact("TP-50")
        time.sleep(0.05)
        assert (c.query_number("PP"), c.query_number("TP")) == (0, 0)
        assert c.query_number("PO") == 0  # the desired position is not yet taken up
        c.transact("A", timeout=2.0)
        assert (c.query_number("PP"), c.query_number("TP")) == (100, -50)
        c.transact("I")
        c.transact("PO-30")  # offset from the current position
        c.transact("A", timeout=2.0)
        assert c.query_number("PP") == 70
    finally:
        unit.close()


def test_a_head_drives_as_an_arm(emulator):
    geometry = head_geometry(axis_offset=0.03)
    unit = _open(emulator, geometry=geometry)
    arm = PanTiltArm(unit, MotionLimits())
    try:
        assert isinstance(arm, Arm)
        plan = plan_pan_tilt(geometry, spread_angles(4, np.deg2rad(10), np.deg2rad(6)))
        assert plan.verdict == "ok"
        for pose in plan.poses:
            assert arm.is_reachable(pose)
            arm.move_linear(pose, speed=0.05, acceleration=0.2)
            reached = pose_to_matrix(arm.actual_tcp_pose())
            # Within a step of rotation (0.9 mrad) and its lever on the mount offset.
            assert np.linalg.norm(reached[:3, 3] - pose_to_matrix(pose)[:3, 3]) < 1e-4
        # A pose with a roll no pan-tilt head can make is refused before any motion.
        T = pose_to_matrix(plan.poses[0])
        T[:3, :3] = T[:3, :3] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        sent = len(emulator.received)
        rolled = matrix_to_pose(T)
        assert not arm.is_reachable(rolled)
        with pytest.raises(MotionError, match="not reachable by the pan-tilt head"):
            arm.move_linear(rolled, speed=0.05, acceleration=0.2)
        with pytest.raises(MotionError, match="above the caps"):
            arm.move_linear(plan.poses[1], speed=1.0, acceleration=0.2)
        assert len(emulator.received) == sent  # refused before anything was sent
    finally:
        arm.close()


def test_a_calibration_run_on_the_emulated_head(emulator):
    """Plan, move the emulated head as an arm, record the poses it reports, solve:
    the affine method recovers the hand-eye rotation from the reached poses."""
    geometry = head_geometry(axis_offset=0.05)
    arm = PanTiltArm(_open(emulator, geometry=geometry))
    try:
        plan = plan_pan_tilt(geometry, spread_angles(8, np.deg2rad(24), np.deg2rad(16)))
        assert plan.verdict == "ok"
        reached = []
        for pose in plan.poses:
            arm.move_linear(pose, speed=0.05, acceleration=0.2)
            reached.append(pose_to_matrix(arm.actual_tcp_pose()))
    finally:
        arm.close()
    T_base_tcp = np.stack(reached)
    rng = np.random.default_rng(5)
    points = box_faces_scene(rng, 60, (0.05, 0.04, 0.04), centre=np.array([0.5, 0.0, 0.05]))
    camera = seed000_affine_camera(distance=0.5)
    R_camera_tcp = Rotation.from_rotvec([0.02, -0.03, 0.05]).as_matrix()
    uv = np.array(
        [camera.project((points - T[:3, 3]) @ T[:3, :3] @ R_camera_tcp.T) for T in T_base_tcp]
    )
    sol = solve_affine_arrays(uv, T_base_tcp)
    assert sol.verdict == "ok"
    assert Rotation.from_matrix(sol.R_camera_tcp @ R_camera_tcp.T).magnitude() < 1e-8


def test_the_routine_runs_a_head_opened_through_the_registry(tmp_path):
    """ptu:// through service.registry, a simulated camera on the head, the routine:
    a dry run sends no motion, a run records the poses the head reports, a cancel
    mid-move halts the head and keeps what was gathered."""
    with PtuEmulator(PtuSpec(default_speed=2900)) as emu:
        arm = open_arm(f"ptu://{emu.device}?axis_offset=0.05&max_speed=120&speed=120")
        try:
            camera = open_camera("sim", arm)
            plan = plan_pan_tilt(arm.unit.geometry, spread_angles(5, np.deg2rad(20), 0.25))
            assert plan.verdict == "ok"
            sent = len(emu.received)
            dry = run_routine(arm, camera, plan, tmp_path / "dry", dry_run=True)
            assert dry.state == "dry_run" and len(emu.received) == sent  # checked, not moved
            out = run_routine(arm, camera, plan, tmp_path / "run", method="affine", settle_s=0.0)
            assert out.state == "succeeded", out.error
            views = out.observations["views"]
            assert len(views) == 5 and out.result["verdict"] in VERDICTS
            for view, pose in zip(views, plan.poses, strict=True):
                T = pose_to_matrix(view["tcp_pose"])
                assert np.linalg.norm(T[:3, 3] - pose_to_matrix(pose)[:3, 3]) < 1e-4
            # Cancel during a slow move: the watcher's stop() halts the head at once.
            arm.unit.set_speed(np.deg2rad(5.0))
            cancel = threading.Event()
            threading.Timer(0.3, cancel.set).start()
            p, t = arm.unit.positions()  # the first view where the head already is
            far = plan_pan_tilt(arm.unit.geometry, [(p, t), (p + 0.4, t), (p + 0.4, t + 0.2)])
            out = run_routine(arm, camera, far, tmp_path / "cancel", cancel=cancel, settle_s=0.0)
            assert out.state == "cancelled" and "H" in emu.received
            assert out.observations is not None and len(out.observations["views"]) == 1
        finally:
            arm.close()


def test_bad_urls_are_named():
    assert parse_ptu_url("ptu:///dev/ttyUSB0?baud=19200")[0].baudrate == 19200
    assert parse_ptu_url("ptu:///dev/ttyUSB0")[0].port == "/dev/ttyUSB0"
    assert parse_ptu_url("ptu:///dev/ttyUSB0?timeout=0.2")[0].reply_timeout == 0.2
    assert parse_ptu_url("ptu:///dev/ttyUSB0")[0].reply_timeout == REPLY_TIMEOUT_S
    with pytest.raises(ValueError, match="no serial port"):
        parse_ptu_url("ptu://")
    with pytest.raises(ValueError, match=r"baud=.fast. is not an integer"):
        parse_ptu_url("ptu:///dev/ttyUSB0?baud=fast")
    with pytest.raises(ValueError, match="not a ptu"):
        parse_ptu_url("uvc://0")
    with pytest.raises(PtuError, match="cannot open"):
        open_ptu("ptu:///dev/does-not-exist")
    with pytest.raises(ValueError, match="unknown options"):
        open_ptu("ptu:///dev/does-not-exist?colour=red")
    with pytest.raises(DeviceUrlError, match="pan_range='10' is not 2 comma-separated"):
        open_arm("ptu:///dev/does-not-exist?pan_range=10")


@pytest.mark.skipif(
    os.environ.get("MOTIONCAL_HARDWARE") != "ptu",
    reason="needs a pan-tilt unit: MOTIONCAL_HARDWARE=ptu "
    "MOTIONCAL_PTU_URL=ptu:///dev/ttyUSB0?baud=9600 pytest tests/drivers/test_ptu.py",
)
def test_hardware_small_move_and_back():
    unit = open_ptu(os.environ.get("MOTIONCAL_PTU_URL", "ptu:///dev/ttyUSB0?baud=9600"))
    try:
        start = unit.positions()
        reached = unit.move_to(start[0] + np.deg2rad(2.0), start[1])
        assert abs(reached[0] - start[0] - np.deg2rad(2.0)) < 2 * STEP_RAD
        unit.move_to(*start)
    finally:
        unit.close()


def test_a_stop_at_any_point_of_a_move_is_never_lost(emulator, stop_at_line):
    """Issue 12, finding 2 on the pan-tilt arm: ``move_to`` cleared its stop flag after
    its checks. A stop sent at every line ``PanTiltArm.move_linear`` executes before the
    head moves, and at lines spread over the move: before the ``PP``/``TP`` move commands
    nothing moves; after them the head is halted (``H``) with at most one tick of
    position polling after the stop; after the move the next one answers it."""
    import re

    import drivers.ptu
    import planner.limits
    from drivers import interfaces

    geometry = head_geometry()
    unit = _open(emulator, query="&speed=20", geometry=geometry)
    arm = PanTiltArm(unit, MotionLimits())
    poses = [matrix_to_pose(forward(geometry, np.deg2rad(a), 0.0)) for a in (0.0, 4.0)]
    probe = stop_at_line(
        [drivers.ptu.__file__, interfaces.__file__, planner.limits.__file__],
        arm.stop, unit._stop.pending, at_stop=lambda: len(emulator.received),
    )  # fmt: skip
    move = re.compile(r"[PT]P-?\d+")
    try:
        arm.move_linear(poses[0], 0.05, 0.2)
        n_lines = probe.count(lambda: arm.move_linear(poses[1], 0.05, 0.2))
        outcomes = {"refused": 0, "stopped": 0, "after": 0}
        k = 0
        while k < n_lines:
            k += 1 if outcomes["stopped"] == 0 else max(1, n_lines // 25)
            arm.move_linear(poses[0], 0.05, 0.2)  # from one end (at once if it is there)
            sent = len(emulator.received)
            error, at_stop = probe.run(lambda: arm.move_linear(poses[1], 0.05, 0.2), k)
            if at_stop is None:
                continue
            after_stop = emulator.received[at_stop:]
            if error is None:  # after the motion: the next move answers it, sends nothing
                outcomes["after"] += 1
                before = len(emulator.received)
                with pytest.raises(PtuError, match="stopped on request"):
                    arm.move_linear(poses[0], 0.05, 0.2)
                assert not any(move.fullmatch(c) for c in emulator.received[before:])
                continue
            assert isinstance(error, PtuError) and "stopped on request" in str(error), k
            if not any(move.fullmatch(c) for c in emulator.received[sent:]):
                outcomes["refused"] += 1  # nothing moved the head
                continue
            outcomes["stopped"] += 1
            assert "H" in after_stop  # halted
            polls = after_stop[: after_stop.index("H")]
            assert sum(c in ("PP", "TP") for c in polls) <= 2, (k, polls)  # one tick at most
        assert min(outcomes.values()) > 0, outcomes
    finally:
        arm.close()
