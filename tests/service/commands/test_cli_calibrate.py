"""``motioncal calibrate`` and ``motioncal demo`` on the simulated cell."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import pytest

from service.cli import main
from service.commands.calibrate import progress_bar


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
