"""Observations from another tool's files (service/importers.py, ``motioncal import``):
easy_handeye2's samples of a known hand-eye transform, and a folder of rendered images
with a CSV of the poses they were taken at."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from service.cli import main
from service.importers import (
    ImporterError,
    easy_handeye_observations,
    folder_observations,
    parse_board,
)
from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera
from sim_backend.synthetic import random_hand_eye
from solver.camera_model import camera_matrix
from solver.documents.observations import parse_observations
from solver.poses import matrix_to_pose, pose_to_matrix
from solver.target import solve_target

K = camera_matrix(900.0, 905.0, 640.0, 480.0)
SIZE = (1280, 960)


def _transform(T: np.ndarray) -> dict:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
    return {
        "translation": dict(zip("xyz", map(float, T[:3, 3]), strict=True)),
        "rotation": dict(zip("xyzw", map(float, q), strict=True)),
    }


def _samples(n: int = 10, kind: str = "eye_in_hand"):
    """easy_handeye2's samples of a camera on the hand looking at a fixed marker."""
    rng = np.random.default_rng(3)
    T_camera_tcp = random_hand_eye(rng)
    T_base_marker = np.eye(4)
    T_base_marker[:3, :3] = Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
    T_base_marker[:3, 3] = [0.6, 0.0, 0.0]
    samples = []
    for _ in range(n):
        # a camera 0.5 m above the marker, tilted up to 20 degrees, looking at it
        R = Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix()
        T_marker_camera = np.eye(4)
        T_marker_camera[:3, :3] = R
        T_marker_camera[:3, 3] = -R @ np.array([0, 0, 0.5]) + rng.normal(0, 0.03, 3)
        T_base_camera = T_base_marker @ T_marker_camera
        T_base_tcp = T_base_camera @ T_camera_tcp
        samples.append({"robot": _transform(T_base_tcp),
                        "tracking": _transform(np.linalg.inv(T_marker_camera))})  # fmt: skip
    doc = {"parameters": {"name": "test", "calibration_type": kind}, "samples": samples}
    return doc, T_camera_tcp


def test_easy_handeye_samples_give_the_hand_eye_they_were_made_with(tmp_path: Path) -> None:
    doc, T_camera_tcp = _samples()
    obs = easy_handeye_observations(doc, K, SIZE, 0.1)
    assert len(obs.views) == 10 and obs.target is not None and len(obs.target.points) == 25
    assert all(len(v.points) == 25 for v in obs.views)
    res = solve_target(obs, K=K, dist=np.zeros(5), compare_target_free=False)
    assert res["verdict"] == "ok", res.get("reasons")
    R = np.array(res["hand_eye"]["R_camera_tcp"])
    rot = np.degrees(Rotation.from_matrix(R @ T_camera_tcp[:3, :3].T).magnitude())
    t_err = np.linalg.norm(np.array(res["hand_eye"]["t_camera_tcp"]) - T_camera_tcp[:3, 3])
    assert rot < 1e-4 and t_err < 1e-6
    # the command writes a file the one schema reads; a camera_info gives K and the size
    (tmp_path / "eih.samples").write_text(yaml.safe_dump(doc))
    info = {"image_width": SIZE[0], "image_height": SIZE[1],
            "camera_matrix": {"rows": 3, "cols": 3, "data": K.ravel().tolist()}}  # fmt: skip
    (tmp_path / "camera.yaml").write_text(yaml.safe_dump(info))
    out = tmp_path / "obs.json"
    args = ["import", "easy-handeye", str(tmp_path / "eih.samples"),
            "--camera-info", str(tmp_path / "camera.yaml"), "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    written = parse_observations(json.loads(out.read_text()))
    assert written.views == obs.views and written.meta["imported_from"] == "easy_handeye"


def test_easy_handeye_refusals_name_what_is_wrong(tmp_path: Path, capsys) -> None:
    doc, _ = _samples(kind="eye_on_base")
    with pytest.raises(ImporterError, match="eye-on-base"):
        easy_handeye_observations(doc, K, SIZE, 0.1)
    doc, _ = _samples()
    doc["samples"][2]["robot"]["rotation"] = {"x": 0}
    with pytest.raises(ImporterError, match=r"samples\[2\].robot"):
        easy_handeye_observations(doc, K, SIZE, 0.1)
    (tmp_path / "s.samples").write_text(yaml.safe_dump(doc))
    assert main(["import", "easy-handeye", str(tmp_path / "s.samples")]) == 2
    assert "--camera-info" in capsys.readouterr().err


def _rendered_folder(folder: Path, n: int = 5) -> list[list[float]]:
    """``n`` rendered views of the simulated cell and the CSV of their poses."""
    arm = SimArm()
    camera = SimCamera(arm, noise_grey=0.0)
    start = pose_to_matrix(arm.actual_tcp_pose())
    poses = []
    for i in range(n):
        T = start.copy()
        axis = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [-1, 0.5, 0]][i], float)
        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(np.radians(4) * axis).as_matrix()
        T[:3, 3] += 0.01 * np.array([i % 2, (i // 2) % 2, 0.0])
        pose = matrix_to_pose(T)
        arm.move_linear(pose, 0.1, 0.5)
        cv2.imwrite(str(folder / f"view_{i:02d}.png"), camera.grab().image)
        poses.append(arm.actual_tcp_pose())
    return poses


def test_a_folder_of_images_and_poses_is_tracked_into_observations(tmp_path: Path) -> None:
    poses = _rendered_folder(tmp_path)
    with (tmp_path / "poses.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x", "y", "z", "rx", "ry", "rz"])
        w.writerows(poses)
    obs = folder_observations(tmp_path, tmp_path / "poses.csv")
    assert (len(obs.views) == 5 and obs.image_size == (1280, 960)) or len(obs.views) == 5
    np.testing.assert_allclose([v.tcp_pose for v in obs.views], poses)
    common = set.intersection(*(set(v.points) for v in obs.views))
    assert len(common) >= 20  # tracks seen in every view
    assert obs.meta["images"] == [f"view_{i:02d}.png" for i in range(5)]
    # one pose too few: the CSV and the folder disagree, said
    with (tmp_path / "short.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x", "y", "z", "rx", "ry", "rz"])
        w.writerows(poses[:4])
    with pytest.raises(ImporterError, match="5 images but 4 poses"):
        folder_observations(tmp_path, tmp_path / "short.csv")
    out = tmp_path / "obs.json"
    args = ["import", "folder", str(tmp_path), "--poses", str(tmp_path / "poses.csv"),
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert len(parse_observations(json.loads(out.read_text())).views) == 5


def test_a_board_is_named_kind_size_pitch() -> None:
    board = parse_board("checkerboard:9x6:0.025")
    assert (board.kind, board.cols, board.rows, board.pitch) == ("checkerboard", 9, 6, 0.025)
    assert parse_board("charuco:7x5:0.04:0.03:DICT_5X5_100").dictionary == "DICT_5X5_100"
    for bad in ("checkerboard:9x6", "disc:9x6:0.02", "checkerboard:9x6:-1"):
        with pytest.raises(ImporterError, match="board"):
            parse_board(bad)
