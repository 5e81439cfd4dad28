"""Write this data set as the files another tool's user has, for ``motioncal import``.

- ``poses.csv``: one row per image, ``image, x, y, z, rx, ry, rz`` (the base<-wrist
  pose of ``poses/N.yaml`` as a UR pose: metres, rotation vector in radians), for
  ``motioncal import folder images --poses poses.csv``;
- ``easy_handeye.samples``: easy_handeye2's saved samples (eye-in-hand): ``robot`` the
  same pose as a translation and a quaternion, ``tracking`` the grid's pose in the
  camera (``cv2.solvePnP`` of the detected dots with the authors' intrinsics,
  ``camera_intr_calibrated.yaml``, no distortion), its frame moved to the grid's centre
  as a marker's is; the marker's side is the grid's, 9 x 25.4 mm = 0.2286 m.

Run from the repository root: ``python tests/data/robot_cal_tools_10x10/derive_imports.py``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from sim_backend.rct_dataset import load_rct_dataset
from solver.poses import pose_to_matrix

HERE = Path(__file__).resolve().parent


def _transform(T: np.ndarray) -> dict[str, dict[str, float]]:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    t = T[:3, 3]
    return {
        "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
        "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
    }


def main() -> None:
    data = load_rct_dataset(HERE)
    doc = data.observations
    ref = data.intrinsics_reference or {}
    K = np.array([[ref["fx"], 0, ref["cx"]], [0, ref["fy"], ref["cy"]], [0, 0, 1]])
    grid = doc["target"]["points"]
    centre = np.mean(np.array(list(grid.values())), axis=0)
    samples = []
    with (HERE / "poses.csv").open("w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(["image", "x", "y", "z", "rx", "ry", "rz"])
        for name, view in zip(data.image_files, doc["views"], strict=True):
            out.writerow([Path(name).name, *(f"{v:.9g}" for v in view["tcp_pose"])])
            ids = sorted(view["points"], key=int)
            X = np.array([grid[i] for i in ids], float)
            uv = np.array([view["points"][i] for i in ids], float)
            ok, rvec, tvec = cv2.solvePnP(X, uv, K, None)
            assert ok, name
            T_camera_grid = np.eye(4)
            T_camera_grid[:3, :3] = cv2.Rodrigues(rvec)[0]
            T_camera_grid[:3, 3] = tvec.ravel()
            T_grid_marker = np.eye(4)
            T_grid_marker[:3, 3] = centre
            samples.append(
                {
                    "robot": _transform(pose_to_matrix(view["tcp_pose"])),
                    "tracking": _transform(T_camera_grid @ T_grid_marker),
                }
            )
    samples_doc = {
        "parameters": {"name": "robot_cal_tools_10x10", "calibration_type": "eye_in_hand"},
        "samples": samples,
    }
    (HERE / "easy_handeye.samples").write_text(
        yaml.safe_dump(samples_doc, sort_keys=False), encoding="utf-8"
    )


if __name__ == "__main__":
    main()
