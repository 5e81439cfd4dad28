"""``motioncal demo --stereo``: the OAK-D-like pair end to end, both cameras against the truth
(issue 15: it used to crash printing the summary)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from service.cli import main


def test_the_stereo_demo_prints_both_cameras_against_the_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["demo", "--stereo", "--views", "5", "--job-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 0, out
    assert "verdict  ok" in out and "against the simulator's ground truth" in out
    assert "left camera: K and distortion" in out and "right camera: K and distortion" in out
    assert "T_right_left" in out and "baseline |t|" in out
    left = re.search(r"\n  focal length fx +([0-9.]+) px \(true ([0-9.]+)", out)
    right = re.search(r"right focal length fx +([0-9.]+) px \(true ([0-9.]+)", out)
    assert left and right, out
    for found in (left, right):
        estimate, truth = float(found.group(1)), float(found.group(2))
        assert abs(estimate / truth - 1) < 0.05  # a few px at 880 px (measured 0.6-0.8 %)
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["intrinsics"]["right"]["K"] and result["hand_eye"]["right_left"]
    assert (tmp_path / "frames" / "view_004_right.png").exists()
