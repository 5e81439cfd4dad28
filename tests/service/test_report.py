"""``motioncal report``: the page and its plots are produced from real results, and
the numbers it shows are the result's."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.cli import main as cli_main
from service.report import build_report, motion_axes
from sim_backend.stereo_rig import seed001_scene
from sim_backend.synthetic import (
    planar_scene,
    random_hand_eye,
    seed000_pinhole_camera,
    seed000_scene,
    simulate,
    translation_poses,
    viewing_poses,
)
from solver.documents.observations import parse_observations
from solver.methods import solve
from solver.poses import pose_to_matrix

PNG = b"\x89PNG\r\n\x1a\n"


def _numbers(html_text: str) -> dict:
    m = re.search(
        r"<script type='application/json' id='report-numbers'>(.*?)</script>", html_text, re.S
    )
    assert m, "the page embeds its numbers"
    return json.loads(m.group(1).replace("<\\/", "</"))


@pytest.fixture(scope="module")
def refined():
    doc, _ = seed000_scene(
        np.random.default_rng(3),
        camera=seed000_pinhole_camera(),
        noise_px=0.5,
        n_views=8,
        outlier_tracks=3,
    )
    result = solve(parse_observations(doc), "refine")
    assert result["verdict"] == "ok"
    return json.loads(json.dumps(result))  # as a file would hold it


def test_cli_writes_the_page_and_every_plot(refined, tmp_path, capsys) -> None:
    path = tmp_path / "result.json"
    path.write_text(json.dumps(refined))
    out = tmp_path / "report"
    assert cli_main(["report", str(path), "--out", str(out)]) == 0
    assert str(out / "index.html") in capsys.readouterr().out
    page = (out / "index.html").read_text()
    for name in ("residuals", "residual_vectors", "scene", "motions"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000
        assert f"src='{name}.png'" in page
    assert "verdict ok" in re.sub(r"<[^>]+>", "", page).replace("\xa0", " ").replace("&nbsp;", "")


def test_the_numbers_shown_are_the_results(refined, tmp_path) -> None:
    report = build_report(refined, tmp_path)
    page = report.html.read_text()
    numbers = _numbers(page)
    assert numbers == json.loads(json.dumps(report.numbers))
    d = refined["diagnostics"]
    assert numbers["verdict"] == refined["verdict"] and numbers["method"] == "refine"
    params = {(p["group"], p["name"]): p for p in numbers["parameters"]}
    intr = refined["intrinsics"]
    for name in ("fx", "fy", "cx", "cy"):
        row = params[("camera", name)]
        assert row["value"] == intr[name] and row["sigma"] == intr["uncertainty"][name]
        assert row["unit"] == "px" and row["status"] == "estimated"
        assert f"{intr[name]:.2f}" in page
    he = refined["hand_eye"]
    R = np.array(he["R_camera_tcp"])
    rv = np.degrees(Rotation.from_matrix(R).as_rotvec())
    group = "camera_tcp"
    assert params[(group, "rotation vector x")]["value"] == pytest.approx(rv[0], abs=1e-12)
    assert params[(group, "z")]["value"] == pytest.approx(1000 * he["t_camera_tcp"][2], abs=1e-12)
    assert params[(group, "z")]["sigma"] == pytest.approx(
        1000 * he["uncertainty"]["t_camera_tcp_m"][2], rel=1e-12
    )
    assert params[(group, "rotation angle")]["sigma"] == he["uncertainty"]["rotation_deg"]
    # the camera's pose in the TCP frame, the other way round, in mm and deg
    xyz = -R.T @ np.array(he["t_camera_tcp"])
    for axis, value in zip("xyz", xyz, strict=True):
        row = params[("tcp_camera", axis)]
        assert row["value"] == pytest.approx(1000 * value, abs=1e-9) and row["unit"] == "mm"
        assert row["sigma"] > 0
    yaw = np.degrees(Rotation.from_matrix(R.T).as_euler("xyz"))[2]
    assert params[("tcp_camera", "yaw")]["value"] == pytest.approx(yaw, abs=1e-9)
    assert "T_tcp_camera" in page and "T_camera_tcp" in page
    # distortion the model selection left out is marked fixed, not shown as an estimate
    for name in ("k1", "k2", "p1", "p2", "k3"):
        if name not in intr["estimated"]:
            assert params[("camera", name)]["status"] == "fixed"
    assert numbers["per_view_rms_px"] == d["per_view_rms_px"]
    # the residual vectors the plots draw reproduce the result's reprojection RMS
    assert numbers["residuals"]["stride"] == 1
    assert numbers["residuals"]["rms_px"] == pytest.approx(d["reprojection_rms_px"], rel=1e-12)
    assert numbers["residuals"]["outliers"] == len(d["outliers"]) > 0
    assert numbers["points"] == len(refined["points_tcp"])
    # views numbered from 1 on the page, as everywhere the operator sees them (issue 16)
    n = len(d["per_view_rms_px"])
    assert f"<tr><td>{n}</td>" in page and f"1 &rarr; {n}</td>" in page
    assert "1 &rarr; 1</td>" not in page


def test_motion_axes_are_those_of_the_robot_poses(refined) -> None:
    poses = refined["diagnostics"]["tcp_poses"]
    motions = motion_axes(poses)
    assert len(motions) == len(poses) - 1
    T0 = pose_to_matrix(poses[0])
    for m in motions:
        B = np.linalg.inv(pose_to_matrix(poses[m["view"]])) @ T0
        rv = Rotation.from_matrix(B[:3, :3]).as_rotvec()
        assert m["angle_deg"] == pytest.approx(np.degrees(np.linalg.norm(rv)), abs=1e-9)
        assert np.allclose(np.array(m["axis_tcp"]) * np.linalg.norm(rv), rv, atol=1e-12)


def test_a_refusal_is_reported_with_its_diagnostics(tmp_path) -> None:
    rng = np.random.default_rng(4)
    pts = planar_scene(rng, 60, 0.2)
    start = viewing_poses(rng, pts.mean(axis=0), 1, 0.6, np.array([0.2, 0.1, -1.0]))[0]
    camera = seed000_pinhole_camera()
    doc, _ = simulate(rng, pts, translation_poses(start, rng, 6), random_hand_eye(rng), camera)
    result = solve(parse_observations(doc), "refine")
    assert result["verdict"] == "degenerate_motion"
    report = build_report(result, tmp_path)
    page = report.html.read_text()
    assert "degenerate_motion" in page
    assert report.numbers["reasons"] == result["reasons"] and result["reasons"]
    assert "Why:" in page and result["reasons"][-1] in page.replace("&#x27;", "'")
    assert {"residuals", "residual_vectors", "scene"} <= set(report.skipped)
    assert "Not shown" in page
    # the robot motions are in the result even so: no rotation at all, which is why
    assert "motions" in report.images
    assert max(m["angle_deg"] for m in report.numbers["motions"]) < 1e-6
    affine = build_report(solve(parse_observations(doc), "affine"), tmp_path / "affine")
    assert affine.numbers["verdict"] == "degenerate_motion" and "motions" in affine.skipped


def test_a_stereo_closed_form_result_shows_both_cameras(tmp_path) -> None:
    doc, _ = seed001_scene(np.random.default_rng(5), noise_px=0.3)
    result = solve(parse_observations(doc), "stereo")
    numbers = build_report(result, tmp_path).numbers
    groups = {p["group"] for p in numbers["parameters"]}
    assert {"left_camera", "right_camera"} <= groups
    assert any(r["name"] == "epipolar RMS" and r["unit"] == "px" for r in numbers["fit"])


def test_bad_input_is_refused_with_a_message(tmp_path, capsys) -> None:
    path = tmp_path / "x.json"
    path.write_text(json.dumps({"format": "motioncal.observations/1"}))
    assert cli_main(["report", str(path), "--out", str(tmp_path / "r")]) == 2
    assert "motioncal.result/1" in capsys.readouterr().err
    path.write_text("{not json")
    assert cli_main(["report", str(path), "--out", str(tmp_path / "r")]) == 2


def test_a_refined_stereo_result_shows_both_cameras_the_pair_and_the_epipolar_rms(tmp_path) -> None:
    """Issue 15: a stereo rig renders like a mono one: both cameras' K and distortion
    with 1-sigma, T_right_left with the baseline in mm, the left camera's hand-eye,
    the epipolar RMS."""
    doc, _ = seed001_scene(np.random.default_rng(12), "general", noise_px=0.2)
    result = json.loads(json.dumps(solve(parse_observations(doc), "refine")))
    assert result["verdict"] == "ok"
    report = build_report(result, tmp_path)
    params = {(p["group"], p["name"]): p for p in report.numbers["parameters"]}
    for cam, intr in (("left", result["intrinsics"]), ("right", result["intrinsics"]["right"])):
        row = params[(f"{cam}_camera", "fx")]
        assert row["value"] == intr["fx"] and row["sigma"] == intr["uncertainty"]["fx"] > 0
    rl = result["hand_eye"]["right_left"]
    baseline = params[("right_left", "baseline |t|")]
    assert baseline["value"] == pytest.approx(1000 * np.linalg.norm(rl["t_right_left"]))
    assert baseline["unit"] == "mm" and baseline["sigma"] > 0
    assert ("camera_tcp", "x") in params and ("tcp_camera", "roll") in params
    fit = {r["name"]: r for r in report.numbers["fit"]}
    assert 0 < fit["epipolar RMS"]["value"] < 1.0  # 0.2 px of noise
    page = report.html.read_text()
    assert "hand-eye of the left camera" in page and "T_right_left" in page
