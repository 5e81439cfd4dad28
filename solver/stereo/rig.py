"""A calibrated stereo pair's two-view geometry: ``E``, ``F``, the rectification, the
epipolar error of matches.

What the exports of a stereo rig (OpenCV YAML, ROS ``camera_info``, depthai) and the
checks before writing a calibration to a device share; pure functions of arrays.

Conventions (those of ``cv2.stereoCalibrate`` and ``cv2.stereoRectify``):
``R_right_left``, ``t_right_left`` map left-camera coordinates to right-camera ones,
``x_right = R x_left + t`` (metres); ``E = [t]x R``, so ``x_right^T E x_left = 0`` in
normalised coordinates, and ``F = K_right^-T E K_left^-1`` in pixels (the same
``x_right^T F x_left = 0`` as :mod:`solver.stereo.epipolar`). The rectification
(``cv2.stereoRectify``, :data:`RECTIFY_FLAGS`, :data:`RECTIFY_ALPHA`) gives the
rotations ``R1``, ``R2`` from each camera's frame to its rectified one, the rectified
projections ``P1``, ``P2`` (``P2[0, 3] = -f' * baseline``, ROS's ``Tx``) and the
disparity-to-depth matrix ``Q``. Distortion in OpenCV's order.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from solver.stereo.epipolar import cross_matrix, sampson_distance

RECTIFY_FLAGS = cv2.CALIB_ZERO_DISPARITY
"""Both rectified principal points at the same pixel (zero disparity at infinity), as
ROS's stereo_image_proc and depthai's StereoDepth assume."""

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
"""``cv2.undistortPoints`` iterated to convergence: its default of 5 fixed iterations
leaves up to ~1e-4 px near the corners with a few percent of distortion, 50 iterations
at a 1e-10 px tolerance leave nothing an epipolar check could see."""

RECTIFY_ALPHA = 0.0
"""``cv2.stereoRectify``'s free scaling: 0 keeps only valid pixels in the rectified
images (no black border), what a depth matcher wants."""


@dataclass(frozen=True, eq=False)
class Rectification:
    """``cv2.stereoRectify``'s output for the pair."""

    R1: np.ndarray  # left camera frame -> rectified left frame
    R2: np.ndarray  # right camera frame -> rectified right frame
    P1: np.ndarray  # 3x4, rectified left projection
    P2: np.ndarray  # 3x4, rectified right projection, P2[0, 3] = -f' * baseline
    Q: np.ndarray  # 4x4, disparity to depth


@dataclass(frozen=True, eq=False)
class StereoPair:
    """Both cameras of a rig and ``T_right_left``; ``image_size`` is ``(width, height)``."""

    K_left: np.ndarray
    dist_left: np.ndarray
    K_right: np.ndarray
    dist_right: np.ndarray
    R_right_left: np.ndarray
    t_right_left: np.ndarray  # metres
    image_size: tuple[int, int]

    @property
    def baseline_m(self) -> float:
        """Distance between the optical centres, ``|t_right_left|``."""
        return float(np.linalg.norm(self.t_right_left))

    def essential(self) -> np.ndarray:
        """``E = [t]x R``."""
        return cross_matrix(self.t_right_left) @ self.R_right_left

    def fundamental(self) -> np.ndarray:
        """``F = K_right^-T E K_left^-1`` (pixels), scaled to ``F[2, 2] = 1`` as
        ``cv2.stereoCalibrate`` returns it when that entry is not zero."""
        F = np.linalg.inv(self.K_right).T @ self.essential() @ np.linalg.inv(self.K_left)
        return F / F[2, 2] if abs(F[2, 2]) > 1e-12 * np.abs(F).max() else F

    def rectification(self) -> Rectification:
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            self.K_left,
            self.dist_left,
            self.K_right,
            self.dist_right,
            tuple(int(v) for v in self.image_size),
            self.R_right_left,
            self.t_right_left.reshape(3, 1),
            flags=RECTIFY_FLAGS,
            alpha=RECTIFY_ALPHA,
        )
        return Rectification(R1, R2, P1, P2, Q)

    def epipolar_residuals_px(self, x_left: np.ndarray, x_right: np.ndarray) -> np.ndarray:
        """Sampson distance (pixels of the undistorted images) of each left/right match
        ``(k, 2)`` (distorted pixels, as tracked) to this pair's ``F``."""
        und_left = undistort_px(x_left, self.K_left, self.dist_left)
        und_right = undistort_px(x_right, self.K_right, self.dist_right)
        return sampson_distance(self.fundamental(), und_left, und_right)

    def epipolar_rms_px(self, x_left: np.ndarray, x_right: np.ndarray) -> float:
        r = self.epipolar_residuals_px(x_left, x_right)
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")


def undistort_px(x: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Distorted pixels ``(k, 2)`` to the undistorted pixels of the same ``K``."""
    x = np.asarray(x, dtype=float).reshape(-1, 1, 2)
    if x.size == 0:
        return x.reshape(0, 2)
    return cv2.undistortPoints(x, K, dist, None, None, K, UNDISTORT_CRITERIA).reshape(-1, 2)
