"""``motioncal solve``: exit codes, JSON output, readable refusals."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.cli import main
from sim_backend.synthetic import (
    box_faces_scene,
    orbit_poses,
    random_hand_eye,
    seed000_affine_camera,
    seed000_pinhole_camera,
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
    assert "verdict  ok" in out and "camera <- TCP (T_camera_tcp" in out
    # an affine camera has no centre: the translation is said to be unobservable
    assert "[unobservable] an affine camera has no centre" in out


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
    assert "method   refine" in out
    assert "left camera: K and distortion" in out and "right camera: K and distortion" in out
    assert "right camera <- left camera (T_right_left" in out and "baseline |t|" in out
    assert "hand-eye of the left camera: camera <- TCP" in out
    assert re.search(r"\n  fx +[0-9.]+ px +± +[0-9.]+ px", out)  # units and 1-sigma
    assert re.search(r"epipolar RMS +[0-9.]+ px", out)
    assert main(["solve", path, "--method", "stereo"]) == 0
    out = capsys.readouterr().out
    assert out.count("alpha (fx)") == 2 and "spread over the" in out
    assert re.search(r"epipolar RMS +[0-9.]+ px", out)


def _printed(out: str, section: str, name: str) -> tuple[float, float | None]:
    """The value and 1-sigma of row ``name`` under the section titled ``section``."""
    block = out[out.index(section) :]
    m = re.search(rf"\n  {re.escape(name)} +(-?[0-9.]+) \S+ +(?:± +([0-9.e+-]+))?", block)
    assert m, (section, name)
    return float(m.group(1)), None if m.group(2) is None else float(m.group(2))


def test_the_hand_eye_prints_both_ways_round_with_units_and_sigma(tmp_path, capsys) -> None:
    """Issue 16: only camera<-TCP was shown (t_camera_tcp in m, no 1-sigma); a bracket
    drawing gives the camera's position in the TCP frame. Both are printed, labelled,
    in mm and deg with their 1-sigma, and distortion left out of the fit says so."""
    camera = seed000_pinhole_camera()
    doc, _ = seed000_scene(np.random.default_rng(0), camera=camera, noise_px=0.3, n_views=8)
    path = write(tmp_path, doc)
    assert main(["solve", path, "--method", "refine", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert main(["solve", path, "--method", "refine"]) == 0
    out = capsys.readouterr().out
    he = result["hand_eye"]
    R, t = np.array(he["R_camera_tcp"]), np.array(he["t_camera_tcp"])
    forward = "camera <- TCP (T_camera_tcp"
    inverse = "the camera's pose in the TCP frame (T_tcp_camera"
    for axis, value, sigma in zip("xyz", t, he["uncertainty"]["t_camera_tcp_m"], strict=True):
        shown, shown_sigma = _printed(out, forward, axis)
        assert shown == pytest.approx(1000 * value, abs=0.006)
        assert shown_sigma == pytest.approx(1000 * sigma, rel=0.06)
    xyz = -R.T @ t
    rpy = np.degrees(Rotation.from_matrix(R.T).as_euler("xyz"))
    for axis, value in zip("xyz", xyz, strict=True):
        shown, shown_sigma = _printed(out, inverse, axis)
        assert shown == pytest.approx(1000 * value, abs=0.006) and shown_sigma > 0
    for name, value in zip(("roll", "pitch", "yaw"), rpy, strict=True):
        shown, shown_sigma = _printed(out, inverse, name)
        assert shown == pytest.approx(value, abs=0.0006) and shown_sigma > 0
    if not any(n.startswith("k") for n in result["intrinsics"]["estimated"]):
        assert "distortion" in out and "[fixed] not estimated" in out


def test_a_refusal_prints_its_reasons(tmp_path, capsys) -> None:
    """Issue 16: a failed solve printed only its verdict, never the reason."""
    rng = np.random.default_rng(3)
    points = box_faces_scene(rng)
    doc, _ = simulate(
        rng, points, orbit_poses(points.mean(axis=0), 8), random_hand_eye(rng),
        seed000_affine_camera(rng),
    )  # fmt: skip
    assert main(["solve", write(tmp_path, doc), "--method", "affine"]) == 3
    out = capsys.readouterr().out
    assert "verdict  scale_unobservable" in out
    assert "why      every rotation axis passes through one point" in out
    assert "add a motion that shifts the scene in the image" in out
    assert "metres and a rotation vector in radians" in out  # the unit reminder
