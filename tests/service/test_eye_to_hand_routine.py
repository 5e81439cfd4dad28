"""Eye-to-hand end to end on the simulated cell: ``calibrate --mount fixed``, the
result's frames, the exports (urdf base_link -> camera, easy_handeye YAML)."""

from __future__ import annotations

import importlib.util
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from service.cli import main
from service.exports import export
from service.presentation import present

BENCH = Path(__file__).resolve().parents[2] / "bench"


@pytest.fixture(scope="module")
def fixed_job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    job = tmp_path_factory.mktemp("fixed_job")
    status = main(
        ["calibrate", "--robot", "sim", "--camera", "sim?mount=fixed", "--mount", "fixed",
         "--views", "6", "--job-dir", str(job), "--progress", "lines"]
    )  # fmt: skip
    assert status == 0
    return job


def test_calibrate_mount_fixed_solves_the_camera_in_the_base_frame(
    fixed_job: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    obs = json.loads((fixed_job / "observations.json").read_text())
    result = json.loads((fixed_job / "result.json").read_text())
    assert obs["mount"] == "fixed" and result["mount"] == "fixed"
    assert result["verdict"] == "ok" and result["hand_eye"] is None
    R = np.array(result["base_camera"]["R_base_camera"])
    t = np.array(result["base_camera"]["t_base_camera"])
    T_cb = np.eye(4)
    T_cb[:3, :3], T_cb[:3, 3] = (
        result["camera_base"]["R_camera_base"],
        result["camera_base"]["t_camera_base"],
    )
    assert np.allclose(np.linalg.inv(T_cb)[:3, :3], R) and np.allclose(
        np.linalg.inv(T_cb)[:3, 3], t
    )
    sections = {s.key: s for s in present(result, obs).sections}
    assert "camera in base frame" in sections["base_camera"].title
    assert "camera_tcp" not in sections


def test_the_routine_is_near_the_truth_for_two_seeds() -> None:
    """bench/eye_to_hand.py with two seeds (the 20-seed table is the bench's): the fixed
    camera's pose against the simulator's truth, within 5 times its reported 1-sigma and
    0.5 deg / 3 mm (a frame or sign error would be off by degrees and decimetres)."""
    spec = importlib.util.spec_from_file_location("bench_eye_to_hand", BENCH / "eye_to_hand.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    fixed_seed = bench.fixed_seed
    for seed in (0, 1):
        row = fixed_seed(seed, 6)
        assert row["verdict"] == "ok", row
        assert row["rot_deg"] < min(0.5, 5 * row["rot_sigma_deg"])
        assert row["centre_mm"] < min(3.0, 5 * row["centre_sigma_mm"])


def test_exports_give_the_joint_base_link_to_camera(fixed_job: Path) -> None:
    result = json.loads((fixed_job / "result.json").read_text())
    t = np.array(result["base_camera"]["t_base_camera"])
    R = np.array(result["base_camera"]["R_base_camera"])
    urdf = ET.fromstring(export("urdf", result, None).content)
    joint = urdf.find("joint")
    assert joint is not None and joint.find("parent").get("link") == "base_link"
    origin = joint.find("origin")
    assert np.allclose([float(v) for v in origin.get("xyz").split()], t)
    rpy = [float(v) for v in origin.get("rpy").split()]
    assert np.allclose(Rotation.from_euler("xyz", rpy).as_matrix(), R)
    doc = yaml.safe_load(export("easy_handeye", result, None).content)
    assert doc["parameters"]["eye_on_hand"] is False
    assert doc["parameters"]["robot_base_frame"] == "base_link"
    tr = doc["transformation"]
    assert np.allclose([tr["x"], tr["y"], tr["z"]], t)
    q = [tr["qx"], tr["qy"], tr["qz"], tr["qw"]]
    assert np.allclose(Rotation.from_quat(q).as_matrix(), R)


def test_a_mount_the_camera_contradicts_is_refused(tmp_path: Path) -> None:
    status = main(
        ["calibrate", "--robot", "sim", "--camera", "sim?mount=fixed", "--mount", "hand",
         "--dry-run", "--job-dir", str(tmp_path)]
    )  # fmt: skip
    assert status == 2
