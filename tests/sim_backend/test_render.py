"""sim_backend/render.py: a distorted camera's image is as sharp as an ideal one everywhere.

Resampling the ideal image at each pixel's undistorted position (a second bilinear
interpolation) blurred it by an amount that follows the sub-pixel phase of the
distortion over the image (local gradient energy down to 0.72 of the ideal image's
on fine texture), and moved the content with it: the tracker followed that, fx
+0.55 sigma on the simulated cell (bench/tracking_bias.py). Sampling the texture
once, at each pixel's undistorted position, keeps it as sharp as without distortion.
"""

from __future__ import annotations

import numpy as np

from sim_backend.camera import DIST_LEFT
from sim_backend.render import make_canvas, render
from sim_backend.scene3d import Scene, make_facet

SIZE = (640, 400)
K = np.array([[440.0, 0.0, 321.5], [0.0, 441.0, 198.0], [0.0, 0.0, 1.0]])
PLANE_DISTANCE_M = 0.6
"""Texture blobs of 1.5 mm about 1.1 px wide: fine content, where resampling shows."""

BLOCK_PX = 40


def _block_gradient_energy(image: np.ndarray) -> np.ndarray:
    img = image.astype(float)
    g = np.diff(img, axis=1)[:-1, :] ** 2 + np.diff(img, axis=0)[:, :-1] ** 2
    h, w = (s // BLOCK_PX * BLOCK_PX for s in g.shape)
    return g[:h, :w].reshape(h // BLOCK_PX, BLOCK_PX, w // BLOCK_PX, BLOCK_PX).mean(axis=(1, 3))


def test_a_distorted_render_is_as_sharp_as_the_ideal_one_in_every_block() -> None:
    half = 0.8 * PLANE_DISTANCE_M
    facet = make_facet(
        np.random.default_rng(7), np.array([-half, half, PLANE_DISTANCE_M]),
        np.array([2 * half, 0.0, 0.0]), np.array([0.0, -2 * half, 0.0]), 0.001, 1.0,
    )  # fmt: skip
    scene = Scene((facet,))
    ideal = _block_gradient_energy(render(scene, np.eye(4), make_canvas(K, None, SIZE)))
    distorted = _block_gradient_energy(render(scene, np.eye(4), make_canvas(K, DIST_LEFT, SIZE)))
    ratio = distorted / ideal
    # barrel distortion compresses the image towards the corners (sharper there); no
    # block may lose sharpness to the resampling
    assert ratio.min() > 0.95, ratio.round(2)
