"""``motioncal calibrate`` and ``motioncal demo`` on the simulated cell."""

from __future__ import annotations

import io
import json
import re
import threading
from pathlib import Path
from typing import Any

import pytest

from service.calibration import CalibrationHooks, CalibrationSpec, calibrate
from service.cli import main
from service.commands.common import EXIT_DEVICE
from service.commands.progress import progress_bar, progress_lines, progress_sink
from service.config import Device


def test_dry_run_prints_the_plan_and_moves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(
        ["calibrate", "--robot", "sim", "--camera", "sim", "--views", "5", "--dry-run",
         "--job-dir", str(tmp_path)]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert status == 0
    assert "plan     5 views, verdict ok" in out and "predicted hand-eye rotation error" in out
    assert len(re.findall(r"pose +\d+ +\[", out)) == 5
    assert "dry run" in out and "nothing was moved" in out
    assert json.loads((tmp_path / "plan.json").read_text())["verdict"] == "ok"
    assert not any((tmp_path / "frames").iterdir())


def test_demo_runs_the_routine_and_compares_with_the_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["demo", "--views", "5", "--job-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 0, out
    assert "verdict  ok" in out and "against the simulator's ground truth" in out
    error = float(re.search(r"hand-eye rotation error +([0-9.]+) deg", out).group(1))
    assert error < 3.0  # the affine bound of tests/test_routine.py; a refinement does better
    assert (tmp_path / "result.json").exists() and (tmp_path / "frames" / "view_004.png").exists()


def test_bad_devices_are_refused_with_exit_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "--robot", "sim:ur9", "--camera", "sim"]) == 2
    assert "unknown robot model 'ur9'" in capsys.readouterr().err
    assert main(["calibrate", "--robot", "sim", "--camera", "sim:fisheye"]) == 2
    assert "sim:fisheye" in capsys.readouterr().err


def test_progress_bar_shows_view_and_stage() -> None:
    stream = io.StringIO()
    progress_bar({"type": "frame_grabbed", "index": 2, "total": 6, "stage": "grabbing"}, stream)
    assert "[############............] 3/6 grabbing" in stream.getvalue()
    progress_bar(
        {"type": "tracked", "index": 5, "total": 6, "stage": "tracking", "tracks": 90}, stream
    )
    assert stream.getvalue().rstrip().endswith("6/6 tracking  90 tracks")


@pytest.mark.usefixtures("ur_watchdog")
def test_ctrl_c_on_a_ur_stops_the_arm_keeps_the_views_and_exits_130(emulator, tmp_path) -> None:
    """Issue 12, finding 11: Ctrl-C during ``motioncal calibrate`` on a UR stopped the arm
    but the CLI then crashed with ``KeyError: 'outcome'`` and exit 1. A real
    ``motioncal calibrate --robot ur://<emulator>`` gets SIGINT during its second move."""
    import signal
    import subprocess
    import sys
    import time

    from solver.documents.observations import parse_observations_json

    emulator.reset()
    job = tmp_path / "job"
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "calibrate", "--views", "5", "--camera", "sim",
         "--robot", f"ur://{emulator.host}?lock_dir={tmp_path}", "--job-dir", str(job)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while emulator.state()["n_motions"] < 2:  # the first view gathered, moving to the next
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.02)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyError" not in err
    assert "routine cancelled" in out and "kept:" in out
    state = emulator.wait_until_still()
    assert state["n_motions"] == 2  # no motion after the Ctrl-C
    names = [c["name"] for c in emulator.commands()]
    assert "stopl" in names[names.index("movel") :]  # the second move was stopped
    saved = parse_observations_json((job / "observations.json").read_text())
    assert len(saved.views) == 1 and (job / "frames" / "view_000.png").exists()


DEVICE_FAILURES = [
    (["--robot", "ur://127.0.0.61", "--camera", "sim"], "arm ur://127.0.0.61:", "RTDE"),
    (["--camera", "oak://"], "camera oak://:", "plugged in"),
    (["--camera", "uvc://7"], "camera uvc://7:", "v4l2-ctl"),
]


@pytest.mark.parametrize(("flags", "device", "check"), DEVICE_FAILURES)
def test_a_device_that_does_not_answer_is_one_line_and_exit_5(
    flags: list[str], device: str, check: str, capfd: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: each of these was a 20-line traceback and exit 1."""
    assert main(["calibrate", *flags, "--dry-run", "--job-dir", "unused"]) == EXIT_DEVICE
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"motioncal: {device}") and "check:" in lines[0]
    assert check in lines[0]
    assert not Path("unused").exists()


def test_job_directories_go_under_the_data_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: job directories were left in /tmp."""
    flags = ["--views", "5", "--dry-run", "--data-dir", str(tmp_path)]
    assert main(["calibrate", *flags]) == 0
    (job,) = (tmp_path / "jobs").iterdir()
    assert f"job directory  {job}" in capsys.readouterr().out
    assert (job / "plan.json").is_file() and (job / "job.json").is_file()


def test_progress_lines_are_plain_lines_for_logs() -> None:
    """Issue 16: a carriage-return progress bar made one long line in logs."""
    stream = io.StringIO()
    for event in (
        {"type": "progress", "index": 0, "total": 6, "stage": "moving"},
        {"type": "pose_reached", "index": 0, "total": 6, "stage": "moving"},
        {"type": "frame_grabbed", "index": 0, "total": 6, "stage": "grabbing"},
        {"type": "tracked", "index": 5, "total": 6, "stage": "tracking", "tracks": 90},
        {"type": "solved", "index": 5, "total": 6, "stage": "solving", "verdict": "ok",
         "method": "refine"},
    ):  # fmt: skip
        progress_lines(event, stream)
    text = stream.getvalue()
    assert "\r" not in text
    assert text.splitlines() == [
        "motioncal: view 1/6: pose reached",
        "motioncal: view 1/6: frame saved",
        "motioncal: tracked 6 views: 90 complete tracks",
        "motioncal: solved: method refine, verdict ok",
    ]
    assert progress_sink("auto") is progress_lines  # pytest's output is not a terminal
    assert progress_sink("bar") is progress_bar


class _CancelAfter(CalibrationHooks):
    """Hooks that cancel the routine once view ``index`` (from 0) is grabbed."""

    def __init__(self, job_dir: Path, index: int) -> None:
        self.job_dir, self.index = job_dir, index
        self.cancel = threading.Event()

    def planned(self, the_plan: Any) -> Path:
        return self.job_dir

    def on_event(self, event: dict[str, Any]) -> None:
        if event["type"] == "frame_grabbed" and event["index"] == self.index:
            self.cancel.set()


def test_an_interrupted_job_is_tracked_and_resumed_from_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: nothing tracked the saved frames of an interrupted run, and it could
    not be finished. ``motioncal track JOBDIR``, ``motioncal calibrate --resume JOBDIR``."""
    spec = CalibrationSpec(robot=Device("sim", "sim"), camera=Device("sim", "sim"),
                           plan={"n_views": 5})  # fmt: skip
    done = calibrate(spec, _CancelAfter(tmp_path, 2))
    assert done.routine is not None and done.routine.state == "cancelled"

    assert main(["track", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"motioncal solve {tmp_path / 'observations.json'}" in out
    tracked = json.loads((tmp_path / "observations.json").read_text())
    assert len(tracked["views"]) == 3 and all(v["points"] for v in tracked["views"])

    assert main(["calibrate", "--resume", str(tmp_path), "--progress", "lines"]) == 0
    captured = capsys.readouterr()
    assert f"resuming the job in {tmp_path}" in captured.out and "verdict  ok" in captured.out
    grabbed = re.findall(r"view (\d)/5: frame saved", captured.err)
    assert grabbed == ["4", "5"]  # views 1-3 were kept, not grabbed again
    assert json.loads((tmp_path / "result.json").read_text())["verdict"] == "ok"
    assert len(json.loads((tmp_path / "observations.json").read_text())["views"]) == 5

    assert main(["calibrate", "--resume", str(tmp_path)]) == 0  # a finished job: its result
    out = capsys.readouterr().out
    assert "nothing to resume" in out and "verdict  ok" in out


def test_resume_names_what_is_missing(tmp_path: Path, capsys) -> None:
    assert main(["calibrate", "--resume", str(tmp_path)]) == 2
    assert f"cannot resume: {tmp_path / 'job.json'}: cannot read" in capsys.readouterr().err
    assert main(["track", str(tmp_path)]) == 2
    assert f"{tmp_path / 'observations.json'}: cannot read" in capsys.readouterr().err
