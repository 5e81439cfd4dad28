"""Images the service hands out (frames, overlays) as PNG, scaled down for thumbnails."""

from __future__ import annotations

import cv2
import numpy as np


def encode_png(image: np.ndarray, max_width: int | None = None) -> bytes:
    """``image`` as PNG, scaled down (area interpolation) to at most ``max_width`` pixels
    across; :class:`ValueError` if OpenCV cannot encode it."""
    if max_width is not None and 0 < max_width < image.shape[1]:
        height = max(1, round(image.shape[0] * max_width / image.shape[1]))
        image = cv2.resize(image, (max_width, height), interpolation=cv2.INTER_AREA)
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("could not encode the image as PNG")
    return png.tobytes()
