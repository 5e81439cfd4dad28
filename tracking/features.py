"""Feature detection in the first view: Shi-Tomasi corners inside a region of interest.

Pixels: origin at the centre of the top-left pixel, ``u`` right, ``v`` down.
"""

from __future__ import annotations

import cv2
import numpy as np

from tracking.options import TrackingError, TrackingOptions

BORDER_PX = 16
"""Corners closer than this to the image border are not detected."""


def grey(image: np.ndarray) -> np.ndarray:
    """A grey-level ``uint8`` image (BGR converted, other types clipped)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


def detect_corners(image: np.ndarray, options: TrackingOptions) -> np.ndarray:
    """Shi-Tomasi corners ``(k, 2)`` inside the region of interest."""
    h, w = image.shape
    mask = np.zeros((h, w), np.uint8)
    u0, v0, u1, v1 = options.roi or (0, 0, w - 1, h - 1)
    u0, v0 = max(int(np.ceil(u0)), BORDER_PX), max(int(np.ceil(v0)), BORDER_PX)
    u1, v1 = min(int(u1), w - 1 - BORDER_PX), min(int(v1), h - 1 - BORDER_PX)
    if u1 <= u0 or v1 <= v0:
        raise TrackingError(f"region of interest {options.roi} leaves no image to detect in")
    mask[v0 : v1 + 1, u0 : u1 + 1] = 255
    corners = cv2.goodFeaturesToTrack(
        image, options.max_features, options.quality, options.min_distance_px, mask=mask,
        blockSize=7,
    )  # fmt: skip
    if corners is None:
        return np.zeros((0, 2), np.float32)
    # The first view's position defines the track (the patch around it is the
    # template every later view is aligned to, to subpixel): no refinement here.
    # cornerSubPix would move most of these blob-texture features by more than a
    # pixel towards saddle points, which are no better to track.
    return corners.reshape(-1, 2).astype(np.float64)
