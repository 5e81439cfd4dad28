"""Known calibration boards: their geometry, and finding them in an image.

Frames of a known board to observations, for the target-based method
(:mod:`solver.target`): each detector takes a
grey-level image (a numpy array, no file I/O) and returns the image points
keyed by a track id that names the same board point in every image; each
board's ``geometry`` gives those points in the board frame (metres, ``z = 0``,
origin at the first point, ``x`` along a row, ``y`` down the columns), the
``target`` of the observations (:class:`~solver.documents.observations.Target`).

- ChArUco (``cv2.aruco.CharucoDetector``, OpenCV >= 4.7 / 5.x API): the
  track id is the ChArUco corner id; corners are found from the markers, so a
  partly visible board still gives consistent ids.
- Checkerboard (``cv2.findChessboardCornersSB``): inner corners,
  id ``row * cols + col``; the whole board must be visible. The sector-based
  detector is already sub-pixel.
- Circle grid (``cv2.findCirclesGrid``, symmetric or asymmetric): id
  ``row * cols + col``; the whole grid must be visible.

A symmetric checkerboard or circle grid has a 180-degree ambiguity; the
points are ordered so that the first is the one nearest the image's top-left
corner, which is consistent across views as long as the board is not seen
half-turned between them (a ChArUco board has no ambiguity).

Pixel convention: OpenCV's, origin at the centre of the top-left pixel
(docs/observations.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from solver.documents.observations import Observations, Target, View

BoardKind = Literal["charuco", "checkerboard", "circle_grid"]

ARUCO_DICTIONARIES = {
    name: getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")
}


@dataclass(frozen=True)
class Board:
    """A board's kind and geometry.

    ``cols`` x ``rows``: squares for ChArUco, inner corners for a checkerboard,
    circles for a circle grid. ``pitch``: square side or circle spacing (m).
    ``marker``: ChArUco marker side (m); ``dictionary``: an OpenCV ``DICT_*`` name.
    """

    kind: BoardKind
    cols: int
    rows: int
    pitch: float
    marker: float = 0.0
    dictionary: str = "DICT_4X4_50"
    asymmetric: bool = False
    legacy_pattern: bool = False

    @property
    def name(self) -> str:
        return f"{self.kind} {self.cols}x{self.rows} {self.pitch * 1000:g} mm"

    def charuco(self) -> cv2.aruco.CharucoBoard:
        if self.kind != "charuco":
            raise ValueError(f"board: a {self.kind} is not a ChArUco board")
        if self.dictionary not in ARUCO_DICTIONARIES:
            raise ValueError(f"board.dictionary: unknown ArUco dictionary {self.dictionary!r}")
        dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARIES[self.dictionary])
        board = cv2.aruco.CharucoBoard((self.cols, self.rows), self.pitch, self.marker, dictionary)
        board.setLegacyPattern(self.legacy_pattern)
        return board

    def geometry(self) -> dict[str, list[float]]:
        """Board-frame coordinates (m) of every point, by track id."""
        if self.kind == "charuco":
            corners = self.charuco().getChessboardCorners()
            return {str(i): [float(c) for c in p] for i, p in enumerate(corners)}
        pts = {}
        for r in range(self.rows):
            for c in range(self.cols):
                x = (2 * c + r % 2) * self.pitch if self.asymmetric else c * self.pitch
                y = r * self.pitch
                pts[str(r * self.cols + c)] = [float(x), float(y), 0.0]
        return pts

    def target(self) -> Target:
        """The observations' ``target``: this board's points by track id."""
        points = {k: (p[0], p[1], p[2]) for k, p in self.geometry().items()}
        return Target(self.name, points)


def _gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


def detect(image: np.ndarray, board: Board) -> dict[str, list[float]]:
    """The board's points found in ``image``, by track id (empty if not found)."""
    gray = _gray(image)
    if board.kind == "charuco":
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board.charuco()).detectBoard(gray)
        if ids is None or corners is None:
            return {}
        return {
            str(int(i)): [float(c[0]), float(c[1])]
            for i, c in zip(np.ravel(ids), corners.reshape(-1, 2), strict=True)
        }
    if board.kind == "checkerboard":
        found, corners = cv2.findChessboardCornersSB(gray, (board.cols, board.rows))
    elif board.kind == "circle_grid":
        flags = cv2.CALIB_CB_ASYMMETRIC_GRID if board.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
        found, corners = cv2.findCirclesGrid(gray, (board.cols, board.rows), flags=flags)
    else:
        raise ValueError(
            f"board.kind: expected charuco, checkerboard or circle_grid, got {board.kind!r}"
        )
    if not found:
        return {}
    pts = corners.reshape(-1, 2)
    if not board.asymmetric and pts[0].sum() > pts[-1].sum():
        pts = pts[::-1]  # the 180-degree ambiguity: first point nearest the image's top left
    return {str(j): [float(p[0]), float(p[1])] for j, p in enumerate(pts)}


def board_observations(
    images: list[np.ndarray], tcp_poses: list[list[float]], board: Board, min_points: int = 6
) -> tuple[Observations, list[int]]:
    """The :class:`Observations` of a mono rig (``target`` filled in) from images and the
    TCP pose of each; and the indices of the images in which the board was not found
    (left out)."""
    views, missed = [], []
    size = (0, 0)
    for i, (image, pose) in enumerate(zip(images, tcp_poses, strict=True)):
        points = detect(image, board)
        if len(points) < min_points:
            missed.append(i)
            continue
        size = (int(image.shape[1]), int(image.shape[0]))
        uv = {k: (p[0], p[1]) for k, p in points.items()}
        views.append(View(tuple(float(v) for v in pose), uv))
    return Observations("mono", size, tuple(views), target=board.target()), missed
