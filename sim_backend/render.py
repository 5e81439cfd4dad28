"""Rasterise a :class:`~sim_backend.scene3d.Scene` through an OpenCV pinhole camera.

Per facet: the plane-induced homography from texel coordinates to pixels
(``H = K [R e_u, R e_v, R o + t]``) warps the facet's texture (from the mipmap
level whose texels are about one pixel) into the facet's bounding box with
``cv2.warpPerspective``; the facet's polygon, clipped at the near plane, is
its mask; a z-buffer on ``1/z`` (affine in the pixel coordinates for a plane)
keeps the nearest facet. The cost is proportional to the area the facets
cover, about 20-40 ms for a 1280 x 800 view.

Lens distortion (OpenCV's ``k1, k2, p1, p2, k3``): the ideal image is rasterised
on a canvas large enough for every distorted pixel, which says which facet each
pixel sees (the nearest canvas pixel to its undistorted position); each pixel's
grey level is then sampled from that facet's texture directly, at the texel its
undistorted position maps to (:func:`render`). The texture is interpolated once,
as without distortion: resampling the ideal image instead (a second bilinear
interpolation, at a sub-pixel phase that follows the distortion over the image)
moved the image content by up to a few thousandths of a pixel in a pattern
fixed to the image, which the tracker followed (simulated cell, 8 views: fx
+0.55 sigma over 9 seeds from the error that follows each track; none without
distortion, bench/tracking_bias.py).

Frames: ``T_camera_base`` maps base-frame coordinates to camera-frame ones
(``x`` right, ``y`` down, ``z`` along the optical axis). Pixels: origin at the
centre of the top-left pixel (OpenCV's convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import RectBivariateSpline

from sim_backend.scene3d import Facet, Scene

NEAR_PLANE_M = 0.01
"""Facet parts closer to the camera than this are clipped."""

DISTORTION_MARGIN_PX = 4
"""Extra canvas around the undistorted positions of the image's pixels."""

DISTORTION_GRID_PX = 16
"""Spacing of the grid on which the undistortion is computed exactly; a bicubic
spline in between is within 1e-4 px for lens distortions of a few pixels."""


REMAP_ROW = 1024
"""Texels sampled per row of ``cv2.remap``'s maps (it limits a map's width)."""


@dataclass(frozen=True)
class FacetSampler:
    """How a drawn facet's texture is sampled: the mipmap level and the homography
    from canvas pixels to that level's texel coordinates."""

    texture: np.ndarray
    canvas_to_texel: np.ndarray  # 3x3
    shade: float


@dataclass(frozen=True)
class Canvas:
    """Where the ideal (distortion-free) image is rendered, and how to distort it."""

    K: np.ndarray  # the camera matrix shifted to the canvas
    size: tuple[int, int]  # (width, height)
    map_x: np.ndarray | None  # per output pixel, its position on the canvas
    map_y: np.ndarray | None
    nearest: np.ndarray | None = None  # per output pixel, the flat index of its canvas pixel


def make_canvas(K: np.ndarray, dist: np.ndarray | None, image_size: tuple[int, int]) -> Canvas:
    """The canvas of a camera; computed once per camera (the maps take ~0.1 s)."""
    w, h = image_size
    if dist is None or not np.any(np.asarray(dist) != 0):
        return Canvas(np.asarray(K, float), (w, h), None, None)
    # undistorted positions on a coarse grid (covering the image), cubic in between
    step = DISTORTION_GRID_PX
    gu = np.arange(-step, w + 2 * step, step, dtype=np.float64)
    gv = np.arange(-step, h + 2 * step, step, dtype=np.float64)
    u, v = np.meshgrid(gu, gv)
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    coarse = cv2.undistortPoints(
        pix, K, np.asarray(dist, float), P=K,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9),
    ).reshape(len(gv), len(gu), 2)  # fmt: skip
    rows, cols = np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64)
    ideal = np.stack(
        [RectBivariateSpline(gv, gu, coarse[..., k])(rows, cols) for k in (0, 1)], axis=-1
    )
    lo = np.floor(ideal.reshape(-1, 2).min(axis=0)) - DISTORTION_MARGIN_PX
    hi = np.ceil(ideal.reshape(-1, 2).max(axis=0)) + DISTORTION_MARGIN_PX
    lo = np.minimum(lo, 0)
    hi = np.maximum(hi, [w - 1, h - 1])
    K_canvas = np.asarray(K, float).copy()
    K_canvas[0, 2] -= lo[0]
    K_canvas[1, 2] -= lo[1]
    size = (int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1)
    map_x = (ideal[..., 0] - lo[0]).astype(np.float32)
    map_y = (ideal[..., 1] - lo[1]).astype(np.float32)
    cols = np.clip(np.rint(map_x).astype(np.intp), 0, size[0] - 1)
    rows = np.clip(np.rint(map_y).astype(np.intp), 0, size[1] - 1)
    return Canvas(K_canvas, size, map_x, map_y, (rows * size[0] + cols).ravel())


def _clip_near(points_camera: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon ``(m, 3)`` to ``z >= NEAR_PLANE_M``."""
    out = []
    m = len(points_camera)
    for i in range(m):
        a, b = points_camera[i], points_camera[(i + 1) % m]
        a_in, b_in = a[2] >= NEAR_PLANE_M, b[2] >= NEAR_PLANE_M
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (NEAR_PLANE_M - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


def _draw_facet(
    facet: Facet,
    T_camera_base: np.ndarray,
    canvas: Canvas,
    image: np.ndarray,
    inv_depth: np.ndarray,
    facet_index: np.ndarray | None = None,
    index: int = 0,
) -> FacetSampler | None:
    """Draw ``facet`` where it is nearest (its texture into ``image``, its ``1/z``); with
    ``facet_index``, write ``index`` there instead of the texture (the distorted image
    samples it itself). Returns how its texture is sampled (``None``: not drawn)."""
    R, t = T_camera_base[:3, :3], T_camera_base[:3, 3]
    n_c = R @ facet.normal
    o_c = R @ facet.origin + t
    plane_d = float(n_c @ o_c)  # n . x = d for points x of the plane (camera frame)
    if plane_d >= 0:  # the camera is behind the facet (or in its plane)
        return None
    poly = _clip_near(facet.corners() @ R.T + t)
    if len(poly) < 3:
        return None
    K = canvas.K
    uvw = poly @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    W, H = canvas.size
    x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int), [W - 1, H - 1])
    if x1 < x0 or y1 < y0:
        return None
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    mask = np.zeros((bh, bw), np.uint8)
    shift = 4
    pts = np.round((uv - [x0, y0]) * (1 << shift)).astype(np.int32)
    cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=shift)

    # 1/z of the plane at every pixel: affine in (u, v).
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    # ray r = K^-1 [u, v, 1]; 1/z = (n . r) / d
    ry_v = 1.0 / fy
    rx_u, rx_v = 1.0 / fx, -skew / (fx * fy)
    rx_c = -cx / fx - rx_v * cy
    ry_c = -cy / fy
    a = n_c[0] * rx_u / plane_d
    b = (n_c[0] * rx_v + n_c[1] * ry_v) / plane_d
    c = (n_c[0] * rx_c + n_c[1] * ry_c + n_c[2]) / plane_d
    us = np.arange(x0, x1 + 1, dtype=np.float32)
    vs = np.arange(y0, y1 + 1, dtype=np.float32)
    invz = np.float32(a) * us[None, :] + (np.float32(b) * vs[:, None] + np.float32(c))
    zb = inv_depth[y0 : y1 + 1, x0 : x1 + 1]
    sel = (mask > 0) & (invz > zb)
    if not sel.any():
        return None

    # Texel -> pixel homography, then the mipmap level with texels of about a pixel.
    H0 = K @ (R @ facet.texel_to_base() + np.outer(t, [0.0, 0.0, 1.0]))
    centre = poly.mean(axis=0)
    scale = _texel_footprint_px(H0, facet, centre, R, t)
    levels = facet.mipmaps or (facet.texture,)
    level = int(np.clip(np.floor(np.log2(max(1.0 / max(scale, 1e-9), 1.0))), 0, len(levels) - 1))
    Hl = H0 @ np.diag([2.0**level, 2.0**level, 1.0])
    zb[sel] = invz[sel]
    if facet_index is not None:  # the distorted image samples the texture itself
        facet_index[y0 : y1 + 1, x0 : x1 + 1][sel] = index
    else:
        shift_m = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        warped = cv2.warpPerspective(
            levels[level], shift_m @ Hl, (bw, bh), flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )  # fmt: skip
        region = image[y0 : y1 + 1, x0 : x1 + 1]
        region[sel] = warped[sel].astype(np.float32) * np.float32(facet.shade)
    return FacetSampler(levels[level], np.linalg.inv(Hl), float(facet.shade))


def _texel_footprint_px(
    H0: np.ndarray, facet: Facet, centre_camera: np.ndarray, R: np.ndarray, t: np.ndarray
) -> float:
    """Size in pixels of one level-0 texel near the visible part's centre."""
    M = facet.texel_to_base()
    # texel coordinates of the centre (least squares on the facet plane)
    st, *_ = np.linalg.lstsq(M[:, :2], R.T @ (centre_camera - t) - M[:, 2], rcond=None)
    p = np.array([st[0], st[1], 1.0])
    q = H0 @ p
    J = (H0[:2, :2] * q[2] - np.outer(q[:2], H0[2, :2])) / q[2] ** 2
    return float(np.sqrt(abs(np.linalg.det(J))))


def render_ideal(
    scene: Scene, T_camera_base: np.ndarray, canvas: Canvas
) -> tuple[np.ndarray, np.ndarray]:
    """The distortion-free canvas image (float32 grey levels) and its ``1/z`` buffer."""
    image, inv_depth, _, _ = _rasterise(scene, T_camera_base, canvas, with_index=False)
    return image, inv_depth


def _rasterise(
    scene: Scene, T_camera_base: np.ndarray, canvas: Canvas, with_index: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[FacetSampler | None]]:
    """The canvas image (the background only, with ``with_index``), its ``1/z`` buffer,
    the index of the facet each canvas pixel sees (-1: the background; with
    ``with_index``) and each facet's sampler."""
    W, H = canvas.size
    image = np.full((H, W), scene.background, np.float32)
    inv_depth = np.zeros((H, W), np.float32)
    index = np.full((H, W), -1, np.int32) if with_index else None
    samplers = [
        _draw_facet(facet, T_camera_base, canvas, image, inv_depth, index, i)
        for i, facet in enumerate(scene.facets)
    ]
    return image, inv_depth, index, samplers


def _distorted(scene: Scene, T_camera_base: np.ndarray, canvas: Canvas) -> np.ndarray:
    """The distorted image: each pixel sees the facet nearest along its ray (the canvas
    pixel nearest to its undistorted position) and takes that facet's texture sampled
    once, bilinearly, at the texel of its undistorted position."""
    assert canvas.map_x is not None and canvas.map_y is not None
    _, _, index, samplers = _rasterise(scene, T_camera_base, canvas, with_index=True)
    assert index is not None
    assert canvas.nearest is not None
    seen = index.ravel()[canvas.nearest]
    order = np.argsort(seen, kind="stable")  # the pixels grouped by the facet they see
    bounds = np.concatenate([[0], np.cumsum(np.bincount(seen + 1, minlength=len(samplers) + 1))])
    map_x, map_y = canvas.map_x.ravel(), canvas.map_y.ravel()
    out = np.full(seen.shape, scene.background, np.float32)
    for i, sampler in enumerate(samplers):
        pixels = order[bounds[i + 1] : bounds[i + 2]]
        if sampler is None or len(pixels) == 0:
            continue
        x, y = map_x[pixels].astype(np.float64), map_y[pixels].astype(np.float64)
        M = sampler.canvas_to_texel  # float64 (float32 errs by up to 5e-4 texel)
        w = M[2, 0] * x + M[2, 1] * y + M[2, 2]
        st = np.zeros((2, -(-len(x) // REMAP_ROW) * REMAP_ROW), np.float32)  # whole rows
        st[0, : len(x)] = (M[0, 0] * x + M[0, 1] * y + M[0, 2]) / w
        st[1, : len(x)] = (M[1, 0] * x + M[1, 1] * y + M[1, 2]) / w
        grey = cv2.remap(
            sampler.texture, st[0].reshape(-1, REMAP_ROW), st[1].reshape(-1, REMAP_ROW),
            cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE,
        )  # fmt: skip
        out[pixels] = grey.ravel()[: len(x)].astype(np.float32) * np.float32(sampler.shade)
    return out.reshape(canvas.map_x.shape)


def render(
    scene: Scene,
    T_camera_base: np.ndarray,
    canvas: Canvas,
    rng: np.random.Generator | None = None,
    noise_grey: float = 0.0,
) -> np.ndarray:
    """The camera's ``H x W`` uint8 image: rendered (with the lens distortion, the
    texture sampled once, :func:`_distorted`), with Gaussian pixel noise."""
    if canvas.map_x is None:
        image, _ = render_ideal(scene, T_camera_base, canvas)
    else:
        image = _distorted(scene, T_camera_base, canvas)
    if noise_grey > 0:
        rng = rng if rng is not None else np.random.default_rng()
        image = image + rng.normal(0.0, noise_grey, image.shape).astype(np.float32)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)
