"""Recorded data playback: the ``robot_cal_tools`` eye-in-hand sets as observations.

A recorded data set stands in for the hardware the same way the simulator
does: it is what a real arm and camera produced. This reads the layout of
``tests/data/robot_cal_tools_10x10/`` (``cal_data.yaml`` pairs of pose and
image files, ``poses/N.yaml`` base<-wrist poses as position + quaternion,
``target.yaml`` the dot grid) and turns it into a ``motioncal.observations/1``
document:

- images may be colour (the original release) or 8-bit grayscale (the copy in
  ``tests/data``); the grid is found on the grayscale image either way;

- the grid is found with ``cv2.findCirclesGrid`` (dark dots, the blob
  detector settings of ``target.yaml``);
- track ids are grid indices ``row * cols + col``, made consistent across views
  by the grid's one large dot, which marks index 0, and by the grid's
  handedness (the target is always seen from the front);
- ``target`` carries the grid's geometry (``x = col * spacing``,
  ``y = row * spacing``, ``z = 0``) for target-based methods; target-free
  methods ignore it.

The wrist frame of the data set is used as the TCP frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from solver.documents.observations import FORMAT


@dataclass(frozen=True)
class RecordedSet:
    """A recorded set: the observations, the images, and what was not detected."""

    observations: dict[str, Any]
    images: list[np.ndarray]
    image_files: list[str]
    undetected: list[str]
    intrinsics_reference: dict[str, float] | None


def _blob_detector(params: dict[str, Any]) -> cv2.SimpleBlobDetector:
    p = cv2.SimpleBlobDetector_Params()
    for key, value in params.items():
        if hasattr(p, key) and key != "circleInclusionRadius":
            setattr(p, key, type(getattr(p, key))(value))
    p.blobColor = int(params.get("circleColor", 0))
    return cv2.SimpleBlobDetector_create(p)


def _canonical_grid(
    centres: np.ndarray, rows: int, cols: int, detector: cv2.SimpleBlobDetector, gray: np.ndarray
) -> np.ndarray | None:
    """Reorder a ``(rows, cols, 2)`` grid so the large dot is index 0 and the
    grid is right-handed in the image (row direction x column direction > 0)."""
    keypoints = detector.detect(gray)
    if not keypoints:
        return None
    kp_xy = np.array([k.pt for k in keypoints])
    kp_size = np.array([k.size for k in keypoints])

    def blob_size_at(xy: np.ndarray) -> float:
        return float(kp_size[np.argmin(np.linalg.norm(kp_xy - xy, axis=1))])

    grid = centres
    best = max(range(4), key=lambda turns: blob_size_at(np.rot90(centres, turns)[0, 0]))
    grid = np.rot90(centres, best)  # only square grids can be turned by 90 degrees
    if grid.shape[:2] != (rows, cols):
        return None
    along_row, along_col = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
    if along_row[0] * along_col[1] - along_row[1] * along_col[0] < 0:
        grid = grid.transpose(1, 0, 2)
        if grid.shape[:2] != (rows, cols):
            return None
    return grid


def _grayscale(image: np.ndarray) -> np.ndarray:
    """The 8-bit grayscale image the detector works on, from a gray, BGR or BGRA file."""
    if image.ndim == 2:
        return image
    code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
    return cv2.cvtColor(image, code)


def _read_yaml(path: Path) -> Any:
    return yaml.safe_load(path.read_text())


def _pose_from_yaml(doc: dict[str, float]) -> list[float]:
    rotvec = Rotation.from_quat([doc["qx"], doc["qy"], doc["qz"], doc["qw"]]).as_rotvec()
    return [float(doc["x"]), float(doc["y"]), float(doc["z"]), *map(float, rotvec)]


def load_rct_dataset(root: str | Path) -> RecordedSet:
    """Read a ``robot_cal_tools`` data set directory into observations and images.

    Views whose grid is not found are left out and listed in ``undetected``.
    """
    root = Path(root)
    finder = _read_yaml(root / "target.yaml")["target_finder"]
    rows, cols, spacing = int(finder["rows"]), int(finder["cols"]), float(finder["spacing"])
    detector = _blob_detector(finder.get("circle_detector_params", {}))
    pairs = _read_yaml(root / "cal_data.yaml")
    pairs = sorted(pairs, key=lambda e: int(Path(e["image"]).stem))
    views, images, files, undetected = [], [], [], []
    size = None
    for entry in pairs:
        image = cv2.imread(str(root / entry["image"]), cv2.IMREAD_UNCHANGED)
        if image is None:
            undetected.append(entry["image"])
            continue
        gray = _grayscale(image)
        found, centres = cv2.findCirclesGrid(
            gray, (cols, rows), flags=cv2.CALIB_CB_SYMMETRIC_GRID, blobDetector=detector
        )
        grid = None
        if found:
            grid = _canonical_grid(centres.reshape(rows, cols, 2), rows, cols, detector, gray)
        if grid is None:
            undetected.append(entry["image"])
            continue
        size = [int(gray.shape[1]), int(gray.shape[0])]
        points = {
            str(r * cols + c): [float(grid[r, c, 0]), float(grid[r, c, 1])]
            for r in range(rows)
            for c in range(cols)
        }
        pose = _pose_from_yaml(_read_yaml(root / entry["pose"]))
        views.append({"tcp_pose": pose, "points": points})
        images.append(image)
        files.append(entry["image"])
    target = {
        "name": f"dot grid {rows}x{cols} {spacing * 1000:.1f} mm",
        "points": {
            str(r * cols + c): [c * spacing, r * spacing, 0.0]
            for r in range(rows)
            for c in range(cols)
        },
    }
    doc = {
        "format": FORMAT,
        "rig": "mono",
        "image_size": size or [0, 0],
        "views": views,
        "target": target,
        "meta": {"source": f"robot_cal_tools data set {root.name}"},
    }
    reference = None
    ref_path = root / "camera_intr_calibrated.yaml"
    if ref_path.exists():
        reference = {k: float(v) for k, v in _read_yaml(ref_path)["intrinsics"].items()}
    return RecordedSet(doc, images, files, undetected, reference)
