"""``motioncal solve``: exit codes, JSON output, readable refusals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from service.cli import main
from sim_backend.synthetic import (
    box_faces_scene,
    orbit_poses,
    random_hand_eye,
    seed000_affine_camera,
    seed000_scene,
    simulate,
)


def write(tmp_path: Path, doc: object, name: str = "obs.json") -> str:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return str(path)


def test_ok_result_as_json_exits_0(tmp_path, capsys) -> None:
    doc, truth = seed000_scene(np.random.default_rng(0), noise_px=0.3)
    assert main(["solve", write(tmp_path, doc), "--method", "affine", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["format"] == "motioncal.result/1" and result["verdict"] == "ok"
    assert set(result) >= {
        "method",
        "warnings",
        "intrinsics",
        "hand_eye",
        "points_tcp",
        "diagnostics",
    }
    assert result["intrinsics"]["model"] == "affine"
    assert len(result["points_tcp"]) == len(truth.track_ids)


def test_readable_summary(tmp_path, capsys) -> None:
    doc, _ = seed000_scene(np.random.default_rng(1))
    assert main(["solve", write(tmp_path, doc), "--method", "affine"]) == 0
    out = capsys.readouterr().out
    assert "verdict  ok" in out and "R_camera_tcp" in out


def test_paper_form_is_selectable(tmp_path, capsys) -> None:
    doc, _ = seed000_scene(np.random.default_rng(2))
    assert (
        main(["solve", write(tmp_path, doc), "--method", "affine", "--eq10", "paper", "--json"])
        == 0
    )
    assert json.loads(capsys.readouterr().out)["diagnostics"]["eq10_form"] == "paper"


def test_non_ok_verdict_exits_3_and_still_prints_json(tmp_path, capsys) -> None:
    rng = np.random.default_rng(3)
    points = box_faces_scene(rng)
    doc, _ = simulate(
        rng,
        points,
        orbit_poses(points.mean(axis=0), 8),
        random_hand_eye(rng),
        seed000_affine_camera(rng),
    )
    assert main(["solve", write(tmp_path, doc), "--method", "affine", "--json"]) == 3
    result = json.loads(capsys.readouterr().out)
    assert result["verdict"] == "scale_unobservable" and result["hand_eye"] is None


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        (
            {
                "format": "motioncal.observations/1",
                "rig": "mono",
                "image_size": [640, 480],
                "views": [{"tcp_pose": [0, 0, 0, 0, 0], "points": {}}],
            },
            "views[0].tcp_pose: expected 6 finite numbers, got 5",
        ),
    ],
)
def test_malformed_file_exits_2_with_the_field_named(tmp_path, capsys, content, message) -> None:
    assert main(["solve", write(tmp_path, content)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_missing_file_exits_2(tmp_path, capsys) -> None:
    assert main(["solve", str(tmp_path / "nope.json")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_console_script_runs_without_traceback(tmp_path) -> None:
    path = write(tmp_path, {"format": "wrong"})
    proc = subprocess.run(
        [sys.executable, "-m", "service.cli", "solve", path],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "format: expected 'motioncal.observations/1'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_stereo_file_prints_both_cameras_and_the_pair(tmp_path, capsys) -> None:
    """Issue 15: the summary of a stereo rig (refined, and seed 001's closed form) used
    to stop with KeyError 'alpha'; it prints both cameras and T_right_left."""
    from sim_backend.stereo_rig import seed001_scene

    doc, _ = seed001_scene(np.random.default_rng(12), "general", noise_px=0.2)
    path = write(tmp_path, doc)
    assert main(["solve", path]) == 0  # auto: the closed form, then the refinement
    out = capsys.readouterr().out
    assert "method   refine" in out and "left K" in out and "right K" in out
    assert "T_right_left baseline" in out and "1-sigma fx" in out
    assert main(["solve", path, "--method", "stereo"]) == 0
    out = capsys.readouterr().out
    assert "left     alpha=" in out and "right    alpha=" in out
