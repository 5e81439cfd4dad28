"""A frame's pose is on disk before (or with) the frame: after a kill -9 at any moment of
``service.routine`` no frame is on disk without its pose (issue 12, finding 12: in one
kill -9 round a frame was on disk without its pose)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import service.routine
from planner import plan
from service.calibration import plan_request_for
from service.routine import run_routine
from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera


def frames_without_pose(job: Path) -> list[str]:
    """The frames in ``job/frames`` whose view has no pose in ``job/observations.json``."""
    frames = sorted(p.name for p in (job / "frames").glob("view_*.png"))
    if not frames:
        return []
    try:
        views = json.loads((job / "observations.json").read_text())["views"]
    except FileNotFoundError:
        return frames
    posed = {i for i, v in enumerate(views) if v.get("tcp_pose") is not None}
    return [name for name in frames if int(name[len("view_") : len("view_") + 3]) not in posed]


@pytest.mark.parametrize("stereo", [False, True])
def test_every_state_the_disk_passes_through_has_each_frame_with_its_pose(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, stereo: bool
) -> None:
    """The files appear only by ``os.replace`` (each written to a temporary name first):
    the job directory is checked before and after every one, i.e. in every state a kill
    can leave it in."""
    job = tmp_path / "job"
    replace = os.replace
    states = []

    def checked_replace(src: str | Path, dst: str | Path) -> None:
        for _ in range(2):
            if (job / "frames").is_dir():
                states.append(frames_without_pose(job))
            if _ == 0:
                replace(src, dst)

    monkeypatch.setattr(service.routine.os, "replace", checked_replace)
    arm = SimArm()
    camera = SimCamera(arm, stereo=stereo)
    the_plan = plan(plan_request_for(arm, camera, n_views=4))
    out = run_routine(arm, camera, the_plan, job, method="stereo" if stereo else "affine")
    assert out.state == "succeeded", out.error
    assert all(missing == [] for missing in states), states
    assert len(states) >= 2 * 4 * (3 if stereo else 2)  # every view's files were seen


def test_kill_9_at_random_moments_never_leaves_a_frame_without_its_pose(tmp_path: Path) -> None:
    """A real ``motioncal calibrate`` on the simulated cell, killed with SIGKILL at
    random moments while it gathers its views."""
    rng = random.Random(12)
    for round_ in range(4):
        job = tmp_path / f"job{round_}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "calibrate", "--robot", "sim",
             "--camera", "sim", "--views", "8", "--job-dir", str(job)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 60
            while not (job / "frames").is_dir():
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.005)
            time.sleep(rng.uniform(0.0, 0.5))
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            proc.kill()
        assert frames_without_pose(job) == [], round_
