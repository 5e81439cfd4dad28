"""Observations from another tool's files, so that a user of another robot can use the
solver (issue 17, item 4): each importer returns a parsed
:class:`~solver.documents.observations.Observations` that has been through the one
schema (:func:`checked`), ready to be written as ``motioncal.observations/1``.

**easy_handeye** (:func:`easy_handeye_observations`): the samples easy_handeye2 saves
(``~/.ros2/easy_handeye2/calibrations/NAME.samples``, YAML): ``parameters``
(``calibration_type``: ``eye_in_hand`` or ``eye_on_base``) and ``samples``, each a
``robot`` and a ``tracking`` transform, ``translation {x, y, z}`` (m) and
``rotation {x, y, z, w}`` (a unit quaternion, scalar last). Eye-in-hand, ``robot`` is
``robot_base_frame <- robot_effector_frame`` (``T_base_tcp``, the UR pose here) and
``tracking`` is ``tracking_base_frame <- tracking_marker_frame``
(``T_camera_marker``, the tracking base being the camera's optical frame). The older
ROS 1 samples (``robot`` and ``optical``) read the same. easy_handeye keeps no image
points, only the tracker's marker pose: the importer puts a grid of
:data:`MARKER_GRID` x :data:`MARKER_GRID` points on the marker (side
``marker_size_m``) and projects them with the camera's ``K``, so that the result is
what the tracker's pose estimate implies (a board with known geometry: the ``target``
method), not its raw detections. Eye-on-base (camera fixed, marker on the hand) is
refused: motioncal's solvers are eye-in-hand.

**A folder** (:func:`folder_observations`): images (``*.png``, ``*.jpg``, ...) and a
CSV of UR poses, ``x, y, z, rx, ry, rz`` (m, rotation vector in rad; ``T_base_tcp``),
one row per image: with an ``image`` column naming the file, or in the images' sorted
order. Without a board the images are tracked target-free (:func:`tracking.track_views`),
with one (``checkerboard:9x6:0.025``, ``circle_grid:...``, ``charuco:...``,
:func:`parse_board`) the board's points are detected (:func:`tracking.board_observations`).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from solver.documents.observations import (
    Observations,
    Target,
    View,
    observations_to_document,
    parse_observations,
)
from solver.poses import matrix_to_pose
from tracking import Board, TrackingError, board_observations, track_views

MARKER_GRID = 5
"""Points per side of the grid put on an easy_handeye marker: 25 points, enough for the
target method's per-view fit (it needs 6), few enough to stay one marker's worth."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
"""The image files a folder import reads."""

POSE_COLUMNS = ("x", "y", "z", "rx", "ry", "rz")
"""The CSV's pose columns (UR's ``[x, y, z, rx, ry, rz]``)."""


class ImporterError(ValueError):
    """A file could not be imported; the message names the file and the field."""


def checked(obs: Observations) -> Observations:
    """``obs`` through the one observations schema (what ``solve`` will read)."""
    return parse_observations(observations_to_document(obs))


# --------------------------------------------------------------------------- easy_handeye


def _transform(entry: Any, where: str) -> np.ndarray:
    """A ``{translation: {x,y,z}, rotation: {x,y,z,w}}`` as a 4x4 matrix."""
    try:
        t = [float(entry["translation"][a]) for a in "xyz"]
        q = [float(entry["rotation"][a]) for a in "xyzw"]
    except (KeyError, TypeError, ValueError):
        raise ImporterError(
            f"{where}: expected translation {{x, y, z}} and rotation {{x, y, z, w}}"
        ) from None
    if not np.all(np.isfinite([*t, *q])) or not np.linalg.norm(q) > 0:
        raise ImporterError(f"{where}: not a finite transform with a non-zero quaternion")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = t
    return T


def marker_grid(marker_size_m: float, n: int = MARKER_GRID) -> np.ndarray:
    """``(n*n, 3)`` points over the marker's square, centred on its origin, z = 0."""
    s = np.linspace(-marker_size_m / 2, marker_size_m / 2, n)
    return np.array([[x, y, 0.0] for y in s for x in s])


def easy_handeye_observations(
    doc: Any,
    K: np.ndarray,
    image_size: tuple[int, int],
    marker_size_m: float,
    source: str = "samples",
) -> Observations:
    """easy_handeye's samples as observations (module text)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("samples"), list):
        raise ImporterError(f"{source}: not easy_handeye samples (no 'samples' list)")
    params = doc.get("parameters") or {}
    kind = str(params.get("calibration_type") or "")
    if kind == "eye_on_base" or params.get("eye_on_hand") is False:
        raise ImporterError(
            f"{source}: an eye-on-base calibration (camera fixed, marker on "
            "the hand); motioncal's solvers calibrate a camera on the hand"
        )
    if not marker_size_m > 0:
        raise ImporterError("marker size: expected a positive length in metres")
    w, h = image_size
    X_marker = marker_grid(marker_size_m)
    ids = [f"m{j}" for j in range(len(X_marker))]
    views = []
    for i, sample in enumerate(doc["samples"]):
        where = f"{source}: samples[{i}]"
        if not isinstance(sample, dict):
            raise ImporterError(f"{where}: expected robot and tracking transforms")
        T_base_tcp = _transform(sample.get("robot"), f"{where}.robot")
        tracking = sample.get("tracking", sample.get("optical"))
        T_camera_marker = _transform(tracking, f"{where}.tracking")
        x_cam = X_marker @ T_camera_marker[:3, :3].T + T_camera_marker[:3, 3]
        uv = (x_cam / x_cam[:, 2:3]) @ K.T
        seen = (x_cam[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1)
        seen &= (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        points = {ids[j]: (float(uv[j, 0]), float(uv[j, 1])) for j in np.flatnonzero(seen)}
        views.append(View(tuple(matrix_to_pose(T_base_tcp)), points))
    if not views:
        raise ImporterError(f"{source}: no samples")
    target = Target(
        f"easy_handeye marker {1000 * marker_size_m:g} mm",
        {t: tuple(p) for t, p in zip(ids, X_marker.tolist(), strict=True)},
    )
    meta = {
        "imported_from": "easy_handeye",
        "source": source,
        "note": "points: the marker's pose re-projected with the given K, not detections",
    }
    obs = Observations("mono", (int(w), int(h)), tuple(views), target=target, meta=meta)
    return checked(obs)


def camera_info_K(doc: Any, source: str = "camera_info") -> tuple[np.ndarray, tuple[int, int]]:
    """``K`` and the image size of a ROS ``camera_info`` YAML (``image_width``,
    ``image_height``, ``camera_matrix.data``)."""
    try:
        K = np.array(doc["camera_matrix"]["data"], dtype=float).reshape(3, 3)
        size = (int(doc["image_width"]), int(doc["image_height"]))
    except (KeyError, TypeError, ValueError):
        raise ImporterError(
            f"{source}: expected image_width, image_height and camera_matrix.data (9 numbers)"
        ) from None
    return K, size


# --------------------------------------------------------------------------- a folder


def read_pose_csv(path: Path) -> tuple[list[str | None], list[list[float]]]:
    """The CSV's image names (``None`` without an ``image`` column) and poses."""
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ImporterError(f"{path}: cannot read a CSV: {exc}") from None
    if not rows or any(c not in rows[0] for c in POSE_COLUMNS):
        raise ImporterError(
            f"{path}: expected a header with {', '.join(POSE_COLUMNS)} (and optionally image)"
        )
    names, poses = [], []
    for n, row in enumerate(rows, start=2):
        try:
            pose = [float(row[c]) for c in POSE_COLUMNS]
        except (TypeError, ValueError):
            raise ImporterError(f"{path}: line {n}: a pose value is not a number") from None
        if not np.all(np.isfinite(pose)):
            raise ImporterError(f"{path}: line {n}: a pose value is not finite")
        names.append(row.get("image") or None)
        poses.append(pose)
    return names, poses


def _image_files(folder: Path, names: Sequence[str | None]) -> list[Path]:
    if all(n is not None for n in names):
        files = [folder / str(n) for n in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise ImporterError(f"{folder}: the CSV names images that are not there: {missing[:3]}")
        return files
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if len(files) != len(names):
        raise ImporterError(
            f"{folder}: {len(files)} images but {len(names)} poses in the CSV "
            "(name each row's image in an 'image' column)"
        )
    return files


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImporterError(f"{path}: not an image OpenCV can read")
    return image


class _LazyImages(Sequence):
    """The images, each read from disk when indexed (the tracker keeps a few)."""

    def __init__(self, files: list[Path]) -> None:
        self.files = files

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i):  # type: ignore[override]
        return _read_image(self.files[i])


def parse_board(text: str) -> Any:
    """``KIND:COLSxROWS:PITCH_M[:MARKER_M[:DICT]]`` as a :class:`tracking.boards.Board`
    (checkerboard: inner corners; circle_grid: circles; charuco: squares)."""
    parts = text.split(":")
    try:
        kind, size, pitch = parts[0], parts[1], float(parts[2])
        cols, rows = (int(v) for v in size.lower().split("x"))
        marker = float(parts[3]) if len(parts) > 3 else 0.0
    except (IndexError, ValueError):
        raise ImporterError(
            f"board {text!r}: expected KIND:COLSxROWS:PITCH_M (e.g. checkerboard:9x6:0.025)"
        ) from None
    if kind not in ("checkerboard", "circle_grid", "charuco") or not pitch > 0:
        raise ImporterError(
            f"board {text!r}: the kind is checkerboard, circle_grid or charuco, "
            "the pitch a positive length in metres"
        )
    extra = {"dictionary": parts[4]} if len(parts) > 4 else {}
    return Board(kind, cols, rows, pitch, marker, **extra)  # type: ignore[arg-type]


def folder_observations(folder: Path, poses_csv: Path, board: str | None = None) -> Observations:
    """A folder of images and a CSV of poses as observations (module text)."""
    names, poses = read_pose_csv(poses_csv)
    files = _image_files(folder, names)
    meta: dict[str, Any] = {"imported_from": "folder", "images": [f.name for f in files]}
    if board is not None:
        the_board = parse_board(board)
        images = [_read_image(f) for f in files]
        obs, missed = board_observations(images, poses, the_board)
        if len(obs.views) == 0:
            raise ImporterError(f"{folder}: the board {board} was found in none of the images")
        meta["board_not_found"] = [files[i].name for i in missed]
        return checked(
            Observations(obs.rig, obs.image_size, obs.views, target=obs.target, meta=meta)
        )
    try:
        obs, _ = track_views(_LazyImages(files), poses, meta=meta)
    except TrackingError as exc:
        raise ImporterError(f"{folder}: tracking failed: {exc}") from None
    return checked(obs)
