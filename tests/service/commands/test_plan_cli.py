"""Tests of ``motioncal plan`` (service/commands/plan.py): planning, ``--check`` on plan
documents and observation files, exit codes and bad-input messages."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from service.cli import main
from sim_backend.synthetic import AffineCamera, box_faces_scene, orbit_poses, simulate
from solver.poses import pose_to_matrix

START = "0.4,-0.1,0.5,3.141592653589793,0,0"


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(["plan", *args])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_plan_json_then_check_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(["--robot", "ur5e", "--start", START, "--views", "4", "--json"], capsys)
    assert status == 0
    doc = json.loads(out)
    assert doc["verdict"] == "ok" and len(doc["poses"]) == 4
    assert np.allclose(doc["poses"][0], [float(v) for v in START.split(",")])
    assert doc["predicted"]["rotation_error_deg"] > 0
    path = tmp_path / "plan.json"
    path.write_text(out)
    status, out, _ = run(["--check", str(path)], capsys)
    assert status == 0
    assert out.startswith("verdict  ok")
    assert "predicted hand-eye rotation error" in out


def test_human_readable_plan(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(["--start", START, "--scene-distance", "0.45", "--views", "3"], capsys)
    assert status == 0
    assert "poses    3" in out and "eq. (10) condition number" in out


def test_check_an_observations_file_of_an_orbit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    T0 = pose_to_matrix([float(v) for v in START.split(",")])
    centre = T0[:3, 3] + 0.5 * T0[:3, 2]
    T_base_camera = orbit_poses(centre, 5, 0.5, 25.0, direction=np.array([0.0, 0.0, -1.0]))
    rng = np.random.default_rng(0)
    camera = AffineCamera(np.diag([2200.0, 2200.0]), np.array([640.0, 480.0]))
    doc, _ = simulate(
        rng, box_faces_scene(rng, 30, centre=centre), T_base_camera, np.eye(4), camera
    )
    path = tmp_path / "obs.json"
    path.write_text(json.dumps(doc))
    c = ",".join(f"{v:.6f}" for v in centre)
    status, out, _ = run(["--check", str(path), "--scene-centre", c, "--json"], capsys)
    assert status == 3
    result = json.loads(out)
    assert result["verdict"] == "scale_unobservable"
    assert len(result["poses"]) == 5


def test_too_few_views_is_bad_input_and_too_few_poses_a_verdict(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the plan request's one bound (3..60 views) names the option; poses to check are data
    status, out, err = run(["--start", START, "--views", "2"], capsys)
    assert status == 2 and out == "" and "--views" in err
    path = tmp_path / "two.json"
    path.write_text(json.dumps({"poses": [[float(v) for v in START.split(",")]] * 2}))
    status, out, _ = run(["--check", str(path)], capsys)
    assert status == 3
    assert out.startswith("verdict  insufficient_views")


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--start", "1,2,3"], "--start"),
        ([], "--start: required"),
        (["--start", START, "--scene-radius", "-0.1"], "--scene-radius"),
        (["--start", START, "--fov", "60"], "--fov"),
        (["--start", START, "--views", "0"], "--views"),
        (["--start", START, "--max-speed", "0"], "--max-speed"),
        (["--start", START, "--accuracy", "0.1"], "--accuracy: expected numbers with units"),
        (["--start", START, "--accuracy", "0deg"], "--accuracy: Input should be greater than 0"),
        (
            ["--start", START, "--workspace-min", "1,1,1", "--workspace-max", "0,0,0"],
            "--workspace-max",
        ),
        (["--check", "/nonexistent/poses.json"], "cannot read"),
    ],
)
def test_bad_input_names_the_option(
    args: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    status, out, err = run(args, capsys)
    assert status == 2
    assert out == ""
    assert named in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("content", "named"),
    [
        ("not json", "not valid JSON"),
        ('{"views": []}', "poses"),
        ('{"poses": [[0, 0, 0.5, 3.14, 0, 0], [1, 2]]}', "poses[1]"),
        ('{"format": "motioncal.observations/1", "rig": "mono"}', "image_size"),
    ],
)
def test_bad_poses_files_name_the_field(
    tmp_path: Path, content: str, named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "poses.json"
    path.write_text(content)
    status, _, err = run(["--check", str(path)], capsys)
    assert status == 2
    assert named in err


def test_a_pose_out_of_reach_is_unreachable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    start = [float(v) for v in START.split(",")]
    far = [2.0, 0.0, 0.5, math.pi, 0.0, 0.0]
    path = tmp_path / "plan.json"
    path.write_text(json.dumps({"poses": [start, far, far]}))
    status, out, _ = run(["--check", str(path)], capsys)
    assert status == 3
    assert "unreachable" in out


def test_views_are_numbered_from_1_with_the_units_said(capsys) -> None:
    """Issue 16: plan numbered its poses from 0, calibrate from 1."""
    status, out, _ = run(["--start", START, "--views", "3"], capsys)
    assert status == 0
    assert "m, rx, ry, rz a rotation vector in rad; pose 1 is the start" in out
    numbers = [line.split()[0] for line in out.splitlines() if line.startswith("   ")]
    assert numbers[:3] == ["1", "2", "3"]


def test_camera_mount_is_the_cameras_pose_in_the_tcp_frame() -> None:
    """Issue 16: --camera-mount took T_camera_tcp, the opposite of what a UR pose means.
    A camera 70 mm along the TCP's y and 35 mm along its z, turned 90 degrees about z."""
    from service.cli import build_parser
    from service.commands.plan import _request

    mount = [0.0, 0.07, 0.035, 0.0, 0.0, math.pi / 2]
    args = build_parser().parse_args(
        ["plan", "--start", START, "--camera-mount", ",".join(map(str, mount))]
    )
    request = _request(args, [float(v) for v in START.split(",")], {})
    T_camera_tcp = np.asarray(request.T_camera_tcp_nominal)
    T_tcp_camera = np.linalg.inv(T_camera_tcp)
    assert np.allclose(T_tcp_camera, pose_to_matrix(mount))
    assert np.allclose(T_tcp_camera[:3, 3], [0.0, 0.07, 0.035])  # where it sits on the flange


@pytest.mark.parametrize("size", ["640,480", "640 480", "0x480"])
def test_image_size_has_one_syntax(size: str, capsys) -> None:
    """Issue 16: --image-size was W,H here and WxH in export; now WxH everywhere."""
    status, _, err = run(["--start", START, "--image-size", size], capsys)
    assert status == 2 and "--image-size: expected WxH in px" in err
    status, _, _ = run(["--start", START, "--views", "3", "--image-size", "640x480"], capsys)
    assert status == 0


@pytest.mark.parametrize(
    ("start", "words"),
    [
        ("400,-100,350,3.14,0,0", "was it millimetres?"),
        ("0.4,-0.1,0.35,180,0,0", "was it degrees?"),
    ],
)
def test_a_pose_in_mm_or_degrees_gets_a_hint(start: str, words: str, tmp_path, capsys) -> None:
    """Issue 16: poses in mm or degrees got no hint."""
    status, out, err = run(["--start", start], capsys)
    assert status == 2 and out == "" and err.startswith("motioncal: --start: ") and words in err
    path = tmp_path / "poses.json"
    poses = [[0.4, -0.1, 0.35, 3.14, 0, 0], [float(v) for v in start.split(",")]]
    path.write_text(json.dumps({"poses": poses}))
    status, _, err = run(["--check", str(path)], capsys)
    assert status == 2 and "poses[1] (pose 2)" in err and words in err


def test_plan_for_an_accuracy(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(["--start", START, "--accuracy", "0.1deg,1mm,0.2%", "--json"], capsys)
    assert status == 0
    doc = json.loads(out)
    search = doc["predicted"]["accuracy"]
    assert search["reached"] and search["views"] == len(doc["poses"])
    assert search["goal"] == {"rotation_deg": 0.1, "camera_centre_mm": 1.0, "fx_pct": 0.2}
    status, out, _ = run(["--start", START, "--accuracy", "0.1deg,1mm,0.2%"], capsys)
    assert status == 0
    assert f"reached with {len(doc['poses'])} views" in out
    assert "predicted 1-sigma of the refinement" in out


def test_an_accuracy_out_of_reach_is_a_verdict(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(["--start", START, "--accuracy", "0.0002deg"], capsys)
    assert status == 3
    assert out.startswith("verdict  accuracy_unreachable")
    assert "no plan within the workspace reaches 0.0002 deg" in out and "not reached" in out
