"""Subpixel refinement against the first view: inverse compositional affine Lucas-Kanade.

The first view's patch around each corner is the track's template
(:func:`make_templates`); :func:`affine_refine` aligns it into a later view
coarse to fine, accepted on normalised cross-correlation;
:func:`refine_tracks` tries each guess of a :class:`~tracking.prediction.MotionPrediction`
and grows failed tracks from their successful neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from tracking.prediction import MotionPrediction

AFFINE_HALF_WINDOW_PX = 10
AFFINE_LEVELS = 2
AFFINE_ITERATIONS = 20
AFFINE_CONVERGED_PX = 0.005
"""Affine Lucas-Kanade refinement: 21 x 21 patches, two pyramid levels (the
prediction is within a few pixels), iterations until the position moves less
than 0.005 px (20 iterations at most per level; most converge in 3-6)."""

GROW_ROUNDS = 3
GROW_NEIGHBOURS = 6
"""Tracks grown from their successful neighbours: rounds, and the neighbours
whose positions define the local affine map (6 points over-determine its 6
parameters; a neighbour on another surface is outvoted or the NCC refuses)."""

PROJECTIVE_FROM_PLANES = True
"""A patch's warp keeps the projective part of the predicted planes' homographies
(composed along the track, :func:`refine_tracks`), held fixed while the affine part
and the position are aligned. That part, about sin(view change) / f (~4e-4 /px for
20 degrees at f = 880 px), bends a 21 px patch by a few hundredths of a pixel at its
corners, and an affine fit over the symmetric window moves the centre by about that
much, outwards at the image's edges: simulated cell, seed 0, no lens distortion,
tracked points +0.023 px radially beyond 450 px from the principal point and -0.010
px within 150 px, fx 2 sigma low. Estimating it in the alignment (8 parameters)
removed that (+0.004 px beyond 450 px) but let interpolation error into the
position of an exactly affine warp (0.036 px, tests/tracking); taken from the planes,
where hundreds of ORB matches fix it, it costs the alignment nothing."""

PATCH_INTERPOLATION = cv2.INTER_LINEAR
"""How a later view's patches are sampled. Bilinear: on pure sub-pixel shifts of a flat
plane (bench/tracking_bias.py, noise-free) it errs by at most 0.005 px on average over
the points (by the shift's phase, about zero over all phases); OpenCV's bicubic
(a = -0.75, not exact for quadratics) pulled the points 0.04 px towards whole pixels."""

AFFINE_MIN_TEXTURE_STD = 2.0
"""A first-view patch with less grey-level spread than this cannot be aligned."""

AFFINE_MIN_SCALE = 0.4
AFFINE_MAX_SCALE = 2.5
"""Affine warps that shrink or grow a patch beyond these (square root of the
determinant) have diverged: calibration views change scale by far less."""


@dataclass(frozen=True)
class Templates:
    """Patches around the first view's corners at every pyramid level, with what the
    inverse compositional affine Lucas-Kanade precomputes from them."""

    patches: tuple[np.ndarray, ...]  # per level (k, P, P), zero mean, unit variance
    steepest: tuple[np.ndarray, ...]  # per level (k, P*P, 6)
    hessian_inv: tuple[np.ndarray, ...]  # per level (k, 6, 6)
    valid: np.ndarray  # (k,) textured enough at every level


def _pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    pyr = [image.astype(np.float32)]
    for _ in range(levels - 1):
        pyr.append(cv2.pyrDown(pyr[-1]))
    return pyr


def _patch_grid(pad: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Pixel offsets ``(P, P)`` of a patch around its centre (``P = 2 r + 1 + 2 pad``)."""
    r = AFFINE_HALF_WINDOW_PX + pad
    g = np.arange(-r, r + 1, dtype=np.float32)
    gx, gy = np.meshgrid(g, g)
    return gx, gy


def _sample_patches(
    image: np.ndarray, A: np.ndarray, c: np.ndarray, pad: int = 0, q: np.ndarray | None = None
) -> np.ndarray:
    """Patches ``(k, P, P)`` of ``image`` at ``x' = c + A x / (1 + q . x)`` over the patch
    grid (``q`` ``(k, 2)``: the warp's projective part, default none: affine)."""
    gx, gy = _patch_grid(pad)
    Af, cf = A.astype(np.float32), c.astype(np.float32)
    xs = Af[:, 0, 0, None, None] * gx + Af[:, 0, 1, None, None] * gy
    ys = Af[:, 1, 0, None, None] * gx + Af[:, 1, 1, None, None] * gy
    if q is not None:
        qf = q.astype(np.float32)
        w = 1.0 + qf[:, 0, None, None] * gx + qf[:, 1, None, None] * gy
        xs, ys = xs / w, ys / w
    xs, ys = xs + cf[:, 0, None, None], ys + cf[:, 1, None, None]
    k, P = len(c), gx.shape[0]
    out = cv2.remap(
        image, xs.reshape(k * P, P), ys.reshape(k * P, P), PATCH_INTERPOLATION,
        borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0,
    )  # fmt: skip
    return out.reshape(k, P, P)


def _normalise(patches: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = patches.mean(axis=(1, 2), keepdims=True)
    std = patches.std(axis=(1, 2), keepdims=True)
    return (patches - mean) / np.maximum(std, 1e-6), std.reshape(-1)


def make_templates(first_image: np.ndarray, corners: np.ndarray) -> Templates:
    """The first view's patches at the corners, for :func:`affine_refine`."""
    gx, gy = _patch_grid()
    k = len(corners)
    eye = np.tile(np.eye(2), (k, 1, 1))
    patches, steepest, hess_inv = [], [], []
    valid = np.ones(k, bool)
    for level, img in enumerate(_pyramid(first_image, AFFINE_LEVELS)):
        c = corners / 2.0**level
        raw = _sample_patches(img, eye, c, pad=1)
        valid &= raw.min(axis=(1, 2)) >= 0
        inner = raw[:, 1:-1, 1:-1]
        T, std = _normalise(inner)
        valid &= std >= AFFINE_MIN_TEXTURE_STD
        scale = 1.0 / np.maximum(std, 1e-6)[:, None, None]
        Tx = 0.5 * (raw[:, 1:-1, 2:] - raw[:, 1:-1, :-2]) * scale
        Ty = 0.5 * (raw[:, 2:, 1:-1] - raw[:, :-2, 1:-1]) * scale
        # warp x' = [[1 + p0, p1], [p2, 1 + p3]] x + [p4, p5]
        sd = np.stack([Tx * gx, Tx * gy, Ty * gx, Ty * gy, Tx, Ty], axis=-1).reshape(k, -1, 6)
        H = np.einsum("kpi,kpj->kij", sd, sd)
        H += np.eye(6) * 1e-6 * np.trace(H, axis1=1, axis2=2)[:, None, None]
        patches.append(T)
        steepest.append(sd)
        hess_inv.append(np.linalg.inv(H))
    return Templates(tuple(patches), tuple(steepest), tuple(hess_inv), valid)


def affine_refine(
    templates: Templates,
    index: np.ndarray,
    image: np.ndarray,
    A0: np.ndarray,
    c0: np.ndarray,
    q: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse compositional affine Lucas-Kanade of the first view's patches ``index``
    into ``image``, coarse to fine, from the warps ``x' = A0 x + c0``; with ``q``
    ``(k, 2)``, the warps ``x' = c + A x / (1 + q . x)`` with that projective part held
    fixed (:data:`PROJECTIVE_FROM_PLANES`).

    The affine model follows the patch's foreshortening however far the view
    has turned, and matching against the first view (not the previous one)
    does not drift. Intensities are normalised per patch (gain and offset).
    Returns the positions ``c`` ``(k, 2)``, the warps ``A`` ``(k, 2, 2)`` and
    the normalised cross-correlation with the template ``(k,)`` (-1 where the
    patch left the image or the warp degenerated).
    """
    A = np.array(A0, np.float64, copy=True)
    c = np.array(c0, np.float64, copy=True)
    k = len(index)
    if k == 0:
        return c, A, np.zeros(0)
    pyr = _pyramid(image, AFFINE_LEVELS)
    alive = np.ones(k, bool)
    for level in reversed(range(AFFINE_LEVELS)):
        scale = 2.0**level
        T = templates.patches[level][index]
        sd = templates.steepest[level][index]
        sdT = sd.transpose(0, 2, 1)
        Hinv = templates.hessian_inv[level][index]
        cl = c / scale
        active = np.arange(k)
        for _ in range(AFFINE_ITERATIONS):
            q_level = None if q is None else q[active] * scale  # q per template pixel
            warped = _sample_patches(pyr[level], A[active], cl[active], q=q_level)
            inside = warped.min(axis=(1, 2)) >= 0
            norm, _ = _normalise(warped)
            err = (norm - T[active]).reshape(len(active), -1, 1)
            dp = (Hinv[active] @ (sdT[active] @ err))[:, :, 0]
            dp[~inside] = 0.0
            # W <- W o W(dp)^-1 (inverse compositional update): with W(dp) = [D | d],
            # W(dp)^-1 = [D^-1 | -D^-1 d], so A <- A D^-1, c <- c - A D^-1 d
            D = np.stack([1 + dp[:, 0], dp[:, 1], dp[:, 2], 1 + dp[:, 3]], axis=1)
            D = D.reshape(-1, 2, 2)
            det_d = D[:, 0, 0] * D[:, 1, 1] - D[:, 0, 1] * D[:, 1, 0]
            D_inv = np.stack([D[:, 1, 1], -D[:, 0, 1], -D[:, 1, 0], D[:, 0, 0]], axis=1)
            D_inv = D_inv.reshape(-1, 2, 2) / det_d[:, None, None]
            A_new = A[active] @ D_inv
            cl[active] = cl[active] - (A_new @ dp[:, 4:, None])[:, :, 0]
            A[active] = A_new
            moving = inside & (np.abs(dp[:, 4:]).max(axis=1) >= AFFINE_CONVERGED_PX)
            active = active[moving]
            if len(active) == 0:
                break
        c = cl * scale
    det = np.linalg.det(A)
    alive &= (det > AFFINE_MIN_SCALE**2) & (det < AFFINE_MAX_SCALE**2)
    final = _sample_patches(pyr[0], A, c, q=q)
    alive &= final.min(axis=(1, 2)) >= 0
    norm, _ = _normalise(final)
    ncc = np.mean(norm * templates.patches[0][index], axis=(1, 2))
    return c, A, np.where(alive, ncc, -1.0)


def refine_tracks(
    templates: Templates,
    index: np.ndarray,
    image: np.ndarray,
    pts_from: np.ndarray,
    A_from: np.ndarray,
    prediction: MotionPrediction,
    min_ncc: float,
    q_from: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """:func:`affine_refine` of every point from its first guess, the failures from
    their next guesses (other planes), then grown from the tracks that succeeded: a
    point still failing is tried from the local affine map of its nearest
    successful neighbours (in the image it comes from), which follows the
    parallax of its own surface where the planes missed it.

    ``A_from`` is each track's warp (first view to ``pts_from``'s image), ``q_from``
    its projective part (default none). Returns positions, warps, their projective
    parts (that of ``q_from`` composed with the plane's, :data:`PROJECTIVE_FROM_PLANES`;
    a grown track keeps ``q_from``), NCC (as :func:`affine_refine`), and how many
    tracks the other planes and the growing recovered.
    """
    n = len(index)
    c = np.zeros((n, 2))
    A = np.tile(np.eye(2), (n, 1, 1))
    q_from = np.zeros((n, 2)) if q_from is None else np.asarray(q_from, float)
    q = q_from.copy()
    ncc = np.full(n, -1.0)
    retried = 0
    for attempt in range(len(prediction.guesses)):
        todo = np.flatnonzero(ncc < min_ncc)
        if len(todo) == 0:
            break
        # u' = J u_p / (1 + l . u_p) after u_p = A u / (1 + q . u): q' = q + A^T l
        q_t = q_from[todo]
        if PROJECTIVE_FROM_PLANES:
            l_t = prediction.projective[attempt][todo]
            q_t = q_t + np.einsum("kji,kj->ki", A_from[todo], l_t)
        c_t, A_t, ncc_t = affine_refine(
            templates, index[todo], image,
            prediction.jacobians[attempt][todo] @ A_from[todo], prediction.guesses[attempt][todo],
            q_t if PROJECTIVE_FROM_PLANES else None,
        )  # fmt: skip
        better = ncc_t > ncc[todo]
        if attempt:
            retried += int((better & (ncc_t >= min_ncc)).sum())
        take = todo[better]
        c[take], A[take], ncc[take] = c_t[better], A_t[better], ncc_t[better]
        q[take] = q_t[better]
    good = ncc >= min_ncc
    grown = 0
    for _ in range(GROW_ROUNDS):
        failed = np.flatnonzero(~good)
        if len(failed) == 0 or good.sum() < GROW_NEIGHBOURS:
            break
        src, dst = pts_from[good], c[good]
        _, nearest = cKDTree(src).query(pts_from[failed], k=GROW_NEIGHBOURS)
        M = _local_affine(src[nearest], dst[nearest])  # (f, 2, 3)
        guess = np.einsum("fij,fj->fi", M[:, :, :2], pts_from[failed]) + M[:, :, 2]
        c_f, A_f, ncc_f = affine_refine(
            templates, index[failed], image, M[:, :, :2] @ A_from[failed], guess,
            q_from[failed] if PROJECTIVE_FROM_PLANES else None,
        )  # fmt: skip
        new = ncc_f >= min_ncc
        if not new.any():
            break
        grown += int(new.sum())
        take = failed[new]
        c[take], A[take], ncc[take] = c_f[new], A_f[new], ncc_f[new]
        q[take] = q_from[take]
        good[take] = True
    return c, A, q, ncc, retried, grown


def _local_affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares affine maps ``(f, 2, 3)`` from point sets ``(f, m, 2)`` to ``(f, m, 2)``."""
    f, m, _ = src.shape
    X = np.concatenate([src, np.ones((f, m, 1))], axis=2)  # (f, m, 3)
    XtX = np.einsum("fmi,fmj->fij", X, X) + 1e-9 * np.eye(3)
    XtY = np.einsum("fmi,fmj->fij", X, dst)
    return np.linalg.solve(XtX, XtY).transpose(0, 2, 1)
