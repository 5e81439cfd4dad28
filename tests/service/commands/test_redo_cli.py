"""``motioncal redo JOBDIR --view K`` on the simulated cell (issue 17, item 4: redo a
view from the CLI): the view's planned pose through the routine's checks, a new grab,
the old frame kept, every view tracked again, the result left as it was.
``redo --server`` is tested with the other remote commands (test_remote_routine.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from service.calibration import CalibrationSpec, calibrate
from service.cli import main
from service.config import Device
from service.verify import DirectoryHooks


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    job_dir = tmp_path_factory.mktemp("redo") / "job"
    spec = CalibrationSpec(
        Device("sim", "sim?seed=5"), Device("sim", "sim?seed=5"), plan={"n_views": 4}
    )
    outcome = calibrate(spec, DirectoryHooks(job_dir, None))
    assert outcome.routine is not None and outcome.routine.state == "succeeded"
    return job_dir


def test_redo_gathers_the_view_again_and_keeps_the_old_frame(job: Path, capsys) -> None:
    old = (job / "frames" / "view_002.png").read_bytes()
    result = (job / "result.json").read_bytes()
    assert main(["redo", str(job), "--view", "3"]) == 0
    captured = capsys.readouterr()
    assert "tracks" in captured.out and "motioncal solve" in captured.out
    assert "motioncal: view 3: pose reached" in captured.err
    assert (job / "frames" / "view_002.before-redo-1.png").read_bytes() == old
    assert (job / "frames" / "view_002.png").read_bytes() != old  # a new grab
    obs = json.loads((job / "observations.json").read_text())
    assert [r["view"] for r in obs["meta"]["redone"]] == [3]
    assert all(v["points"] for v in obs["views"])  # every view tracked again
    plan = json.loads((job / "plan.json").read_text())
    assert obs["views"][2]["tcp_pose"] == pytest.approx(plan["poses"][2], abs=1e-3)
    assert (job / "result.json").read_bytes() == result
    assert main(["solve", str(job / "observations.json")]) == 0


def test_redo_refuses_a_view_the_job_does_not_have(job: Path, tmp_path: Path, capsys) -> None:
    assert main(["redo", str(job), "--view", "5"]) == 2
    assert "no view 5" in capsys.readouterr().err
    assert main(["redo", str(job), "--view", "0"]) == 2
    assert main(["redo", str(tmp_path), "--view", "1"]) == 2
    assert "job.json" in capsys.readouterr().err
