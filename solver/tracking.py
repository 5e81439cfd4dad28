"""Frames to observations: detect, track, reject outliers, match a stereo pair.

The image-processing front end of the calibration routine. From the frames of
one camera (or a stereo pair) grabbed at successive robot poses it builds a
``motioncal.observations/1`` document whose track ids name the same scene
point in every view:

1. detection in the first view: Shi-Tomasi corners (``goodFeaturesToTrack``)
   inside a region of interest; the patch around each is the track's template;
2. order: the views form a spanning tree of short steps (:func:`tracking_order`,
   from the robot poses), each view tracked from its parent;
3. prediction for large motions (:func:`predict_motion`): homographies of the
   scene's dominant planes from ORB matches, and dense DIS flow for the
   parallax off the background (the parent image warped by its homography);
4. subpixel refinement (:func:`affine_refine`): inverse compositional affine
   Lucas-Kanade of the *first view's* patch into the view (no drift, the
   patch's foreshortening followed), coarse to fine, accepted on normalised
   cross-correlation; failed tracks are tried again from the local affine map
   of their successful neighbours (:func:`refine_tracks`);
5. geometric outlier rejection: a robust fit (LMedS) of the epipolar geometry
   between the first view and each later one; a track failing it anywhere is
   removed from every view (a mismatch may have started earlier);
6. stereo: every left point is matched into the right image of the same view
   (steps 3-4 with the left image as template) and kept only on its epipolar
   line of the rig's fundamental matrix, fitted robustly to the matches of all
   views at once (the rig is rigid, so one matrix holds for every view).

A lost track keeps its earlier observations (a solver that needs complete
tracks drops it and says so). :class:`TrackingReport` says how many tracks
survived each stage. A pure function of the images: no file I/O.

Pixels: origin at the centre of the top-left pixel, ``u`` right, ``v`` down
(OpenCV's and OBSERVATIONS.md's convention). Poses are passed through
unchanged as ``views[i].tcp_pose`` (``T_base_tcp``, UR ``[x, y, z, rx, ry, rz]``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from solver.documents.observations import FORMAT
from solver.poses import pose_to_matrix
from solver.stereo.epipolar import robust_fundamental

# ---- parameters (each with how it was chosen) --------------------------------

MAX_FEATURES = 400
"""Corners detected in the first view: seed 000 used 132 points; a few hundred
leave enough after losses and outlier rejection at a few ms per view."""

CORNER_QUALITY = 0.01
"""``goodFeaturesToTrack`` quality level (fraction of the strongest corner)."""

MIN_CORNER_DISTANCE_PX = 10.0
"""Spacing of detected corners: the 21 px patches overlap by half at most."""

DIS_PRESET = cv2.DISOPTICAL_FLOW_PRESET_FAST
"""DIS optical flow preset for the parallax off the background plane: FAST
predicts the simulated cell's points to 0.3-0.8 px (median) at ~0.03 s per
1280 x 800 pair, well inside the affine refinement's reach."""

EPIPOLAR_MAX_PX = 1.5
"""RANSAC inlier distance to the epipolar line. Pixel noise gives ~0.1 px; an
uncorrected lens distortion of a few pixels at the corners bends epipolar lines
by up to ~1 px, which must not be taken for an outlier; a mismatch is off by
several pixels."""

MIN_EPIPOLAR_MATCHES = 15
"""Fewer matches than this between two views are not tested against each other:
the 8-point samples of a robust fit need several times their size."""

ORB_FEATURES = 2000
ORB_FAST_THRESHOLD = 5
ORB_RATIO = 0.8
PREDICTION_SCALE = 0.5
PREDICTION_RANSAC_PX = 4.0
"""ORB matches for the motion prediction, at half resolution (4x faster, the
prediction is refined anyway), filtered by Lowe's ratio test, a homography
fitted by RANSAC with a 4 px inlier distance. A low FAST threshold and many
features reach the low-contrast background (the table, the largest plane):
with the default 2000 features at threshold 20 they all fell on the
high-contrast blocks and the homography of a wrong plane was 20-80 px off on
the table (simulated cell); with these settings it is within 0.1-2 px."""

MIN_PREDICTION_MATCHES = 15
"""A plane needs this many ORB matches agreeing on its homography."""

MAX_PLANES = 4
"""Planes fitted for the prediction: the background and the largest surfaces in
front of it (block tops: their parallax off the background reaches 80 px for a
20-degree view change on the simulated cell, beyond what dense flow follows)."""

PLANE_VOTE_NEIGHBOURS = 7
"""ORB matches nearest to a point that vote for the plane it is tried on first."""

PLANE_ATTEMPTS = 2
"""Planes a point is tried on before growing from its neighbours: the one its
neighbours vote for and the next; further ones rarely recovered a track."""

AFFINE_HALF_WINDOW_PX = 10
AFFINE_LEVELS = 2
AFFINE_ITERATIONS = 20
AFFINE_CONVERGED_PX = 0.005
"""Affine Lucas-Kanade refinement: 21 x 21 patches, two pyramid levels (the
prediction is within a few pixels), iterations until the position moves less
than 0.005 px (20 iterations at most per level; most converge in 3-6)."""

AFFINE_MIN_NCC = 0.9
"""Normalised cross-correlation with the first view's patch below which a track
is taken as lost (occluded, or matched to the wrong surface). Pixel noise of 2
grey levels on these textures leaves correct matches at 0.97-0.99."""

GROW_ROUNDS = 3
GROW_NEIGHBOURS = 6
"""Tracks grown from their successful neighbours: rounds, and the neighbours
whose positions define the local affine map (6 points over-determine its 6
parameters; a neighbour on another surface is outvoted or the NCC refuses)."""

AFFINE_MIN_TEXTURE_STD = 2.0
"""A first-view patch with less grey-level spread than this cannot be aligned."""

AFFINE_MIN_SCALE = 0.4
AFFINE_MAX_SCALE = 2.5
"""Affine warps that shrink or grow a patch beyond these (square root of the
determinant) have diverged: calibration views change scale by far less."""

ORDER_DEPTH_M = 0.5
"""Typical scene depth converting a translation into the rotation angle (rad) that
moves the image about as much, for the :func:`tracking_order`."""

BORDER_PX = 16
"""Corners closer than this to the image border are not detected."""


@dataclass(frozen=True)
class TrackingOptions:
    """Knobs of :func:`track_views`; the defaults are the constants above."""

    max_features: int = MAX_FEATURES
    quality: float = CORNER_QUALITY
    min_distance_px: float = MIN_CORNER_DISTANCE_PX
    roi: tuple[float, float, float, float] | None = None  # (u0, v0, u1, v1) in the first view
    min_ncc: float = AFFINE_MIN_NCC
    epipolar_max_px: float = EPIPOLAR_MAX_PX
    predict: bool = True  # ORB planes + dense flow (False: dense flow on the raw images)
    seed: int = 0  # OpenCV's RNG for RANSAC (deterministic results)


@dataclass
class ViewStats:
    """Tracks of one view through the stages (view 0: only ``alive``)."""

    view: int
    parent: int = -1  # the view it was tracked from (-1: the first view)
    entering: int = 0  # alive tracks of the parent view
    prediction_inliers: int = 0  # ORB matches explained by the predicted planes
    retried: int = 0  # failed from the first plane's guess, tracked from another's
    recovered: int = 0  # failed from every plane, tracked from their neighbours' motion
    lost_affine: int = 0  # the affine refinement diverged or matched badly: lost
    rejected_epipolar: int = 0  # RANSAC outliers against the first view: removed everywhere
    alive: int = 0
    stereo_candidates: int = 0
    stereo_lost_affine: int = 0
    stereo_rejected_epipolar: int = 0
    stereo_matched: int = 0


@dataclass
class TrackingReport:
    """How many tracks survived each stage."""

    detected: int = 0
    views: list[ViewStats] = field(default_factory=list)
    outlier_tracks: int = 0  # removed from every view by the epipolar test
    complete_tracks: int = 0  # seen in every view (after outlier removal)
    stereo_complete_tracks: int | None = None  # seen in every view on both sides
    rig_fundamental_inliers: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        last = self.views[-1].alive if self.views else 0
        line = (
            f"{self.detected} detected, {last} tracked to the last view, "
            f"{self.outlier_tracks} outlier tracks removed, {self.complete_tracks} complete"
        )
        if self.stereo_complete_tracks is not None:
            line += f", {self.stereo_complete_tracks} complete on both cameras"
        return line


class TrackingError(ValueError):
    """Frames that cannot be tracked (none, inconsistent sizes, nothing detected)."""


# ---- helpers -------------------------------------------------------------------


def _grey(image: np.ndarray) -> np.ndarray:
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


@dataclass(frozen=True)
class OrbFeatures:
    """ORB keypoints (full-resolution pixels) and descriptors of one image."""

    points: np.ndarray  # (m, 2)
    descriptors: np.ndarray | None


def orb_features(image: np.ndarray) -> OrbFeatures:
    """ORB features of ``image`` detected at :data:`PREDICTION_SCALE` resolution."""
    small = cv2.resize(
        image, None, fx=PREDICTION_SCALE, fy=PREDICTION_SCALE, interpolation=cv2.INTER_AREA
    )
    orb = cv2.ORB_create(ORB_FEATURES, fastThreshold=ORB_FAST_THRESHOLD)
    kp, desc = orb.detectAndCompute(small, None)
    pts = np.float64([k.pt for k in kp]).reshape(-1, 2) / PREDICTION_SCALE
    return OrbFeatures(pts, desc)


@dataclass(frozen=True)
class PlanePrediction:
    """A homography between two images and the ORB matches (source side) it explains."""

    H: np.ndarray
    support: np.ndarray  # (m, 2) source points of its inlier matches


def predict_planes(features_from: OrbFeatures, features_to: OrbFeatures) -> list[PlanePrediction]:
    """Homographies of the scene's dominant planes, fitted one after the other by RANSAC to
    the ORB matches (Lowe's ratio test) the previous ones left unexplained; the
    largest plane first. Empty when too few matches agree."""
    d1, d2 = features_from.descriptors, features_to.descriptors
    if d1 is None or d2 is None or len(d1) < 2 or len(d2) < 2:
        return []
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d1, d2, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ORB_RATIO * p[1].distance]
    src = features_from.points[[m.queryIdx for m in good]].reshape(-1, 2)
    dst = features_to.points[[m.trainIdx for m in good]].reshape(-1, 2)
    planes: list[PlanePrediction] = []
    left = np.arange(len(src))
    while len(planes) < MAX_PLANES and len(left) >= MIN_PREDICTION_MATCHES:
        H, inl = cv2.findHomography(
            src[left], dst[left], cv2.RANSAC, PREDICTION_RANSAC_PX, maxIters=1000,
            confidence=0.999,
        )  # fmt: skip
        if H is None or inl is None or int(inl.sum()) < MIN_PREDICTION_MATCHES:
            break
        inl = inl.ravel().astype(bool)
        planes.append(PlanePrediction(H, src[left[inl]]))
        left = left[~inl]
    return planes


def _plane_preference(planes: list[PlanePrediction], pts: np.ndarray) -> np.ndarray:
    """Per point, the planes ordered by how many of its nearest ORB matches each
    explains (most first): ``(k, n_planes)`` plane indices."""
    support = np.concatenate([p.support for p in planes])
    label = np.concatenate([np.full(len(p.support), i) for i, p in enumerate(planes)])
    k = min(PLANE_VOTE_NEIGHBOURS, len(support))
    d2 = ((pts[:, None, :] - support[None, :, :]) ** 2).sum(axis=2)
    nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
    votes = np.stack([(label[nearest] == i).sum(axis=1) for i in range(len(planes))], axis=1)
    # most votes first; ties to the larger plane (lower index)
    return np.argsort(-votes * (len(planes) + 1) + np.arange(len(planes)), axis=1, kind="stable")


def dense_flow(image_from: np.ndarray, image_to: np.ndarray) -> np.ndarray:
    """Dense optical flow ``(H, W, 2)`` by DIS (coarse to fine patch search)."""
    dis = cv2.DISOpticalFlow_create(DIS_PRESET)
    return dis.calc(image_from, image_to, None)


def _sample(field_: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(k, c)`` of a ``(H, W, c)`` field at ``pts`` ``(k, 2)``."""
    if len(pts) == 0:
        return np.zeros((0, field_.shape[2]))
    x = pts[:, 0].astype(np.float32).reshape(-1, 1)
    y = pts[:, 1].astype(np.float32).reshape(-1, 1)
    out = cv2.remap(field_, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(len(pts), -1).astype(np.float64)


def _apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)


@dataclass(frozen=True)
class MotionPrediction:
    """Where points of one image are expected in the next: per point, a guess and the
    local affine part of the motion for each of the planes it may lie on, in the
    order the nearby ORB matches vote for (:func:`predict_motion`)."""

    guesses: np.ndarray  # (attempts, k, 2)
    jacobians: np.ndarray  # (attempts, k, 2, 2)
    inliers: int  # ORB matches the planes explain (0: no plane found)


def _homography_jacobian(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``(k, 2, 2)`` derivative of the homography's point map at ``pts``."""
    q = np.column_stack([pts, np.ones(len(pts))]) @ H.T
    w = q[:, 2]
    J = H[None, :2, :2] * w[:, None, None] - q[:, :2, None] * H[None, 2:3, :2]
    return J / (w**2)[:, None, None]


def predict_motion(
    image_from: np.ndarray,
    image_to: np.ndarray,
    pts_from: np.ndarray,
    options: TrackingOptions,
    features_from: OrbFeatures | None = None,
    features_to: OrbFeatures | None = None,
) -> MotionPrediction:
    """Predict where ``pts_from`` move into ``image_to``, however large the motion.

    The scene's dominant planes are found from ORB matches
    (:func:`predict_planes`; pass the images' :func:`orb_features` when they
    are at hand). A point on a plane moves by that plane's homography, whose
    derivative is the local affine deformation of its patch: rotations about
    the optical axis, changes of scale and foreshortening. For the largest
    plane (the background) DIS dense flow between ``image_from`` warped by its
    homography and ``image_to`` adds the parallax of whatever is off it. Each
    point gets one guess per plane, ordered by the votes of its nearest ORB
    matches (:data:`PLANE_ATTEMPTS` at most); with no plane found (or
    ``options.predict`` false), the dense flow between the raw images.
    """
    pts_from = np.asarray(pts_from, np.float64).reshape(-1, 2)
    n = len(pts_from)
    planes: list[PlanePrediction] = []
    if options.predict and n:
        planes = predict_planes(
            features_from or orb_features(image_from), features_to or orb_features(image_to)
        )
    if not planes:
        guess = pts_from + _sample(dense_flow(image_from, image_to), pts_from)
        return MotionPrediction(guess[None], np.tile(np.eye(2), (1, n, 1, 1)), 0)
    h, w = image_to.shape
    background = cv2.warpPerspective(image_from, planes[0].H, (w, h), flags=cv2.INTER_LINEAR)
    parallax = dense_flow(background, image_to)
    guesses, jacobians = [], []
    for k, plane in enumerate(planes):
        q = _apply_h(plane.H, pts_from)
        guesses.append(q + _sample(parallax, q) if k == 0 else q)
        jacobians.append(_homography_jacobian(plane.H, pts_from))
    order = _plane_preference(planes, pts_from)[:, :PLANE_ATTEMPTS]  # (n, attempts)
    rows = np.arange(n)
    g, J = np.stack(guesses), np.stack(jacobians)
    return MotionPrediction(
        np.stack([g[order[:, a], rows] for a in range(order.shape[1])]),
        np.stack([J[order[:, a], rows] for a in range(order.shape[1])]),
        sum(len(p.support) for p in planes),
    )


# ---- affine refinement against the first view ---------------------------------------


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


def _sample_patches(image: np.ndarray, A: np.ndarray, c: np.ndarray, pad: int = 0) -> np.ndarray:
    """Patches ``(k, P, P)`` of ``image`` at ``x' = A x + c`` over the patch grid."""
    gx, gy = _patch_grid(pad)
    Af, cf = A.astype(np.float32), c.astype(np.float32)
    xs = Af[:, 0, 0, None, None] * gx + Af[:, 0, 1, None, None] * gy + cf[:, 0, None, None]
    ys = Af[:, 1, 0, None, None] * gx + Af[:, 1, 1, None, None] * gy + cf[:, 1, None, None]
    k, P = len(c), gx.shape[0]
    out = cv2.remap(
        image, xs.reshape(k * P, P), ys.reshape(k * P, P), cv2.INTER_LINEAR,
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse compositional affine Lucas-Kanade of the first view's patches ``index``
    into ``image``, coarse to fine, from the warps ``x' = A0 x + c0``.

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
            warped = _sample_patches(pyr[level], A[active], cl[active])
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
    final = _sample_patches(pyr[0], A, c)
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """:func:`affine_refine` of every point from its first guess, the failures from
    their next guesses (other planes), then grown from the tracks that succeeded: a
    point still failing is tried from the local affine map of its nearest
    successful neighbours (in the image it comes from), which follows the
    parallax of its own surface where the planes missed it.

    ``A_from`` is each track's warp (first view to ``pts_from``'s image).
    Returns positions, warps, NCC (as :func:`affine_refine`), and how many
    tracks the other planes and the growing recovered.
    """
    n = len(index)
    c = np.zeros((n, 2))
    A = np.tile(np.eye(2), (n, 1, 1))
    ncc = np.full(n, -1.0)
    retried = 0
    for attempt in range(len(prediction.guesses)):
        todo = np.flatnonzero(ncc < min_ncc)
        if len(todo) == 0:
            break
        c_t, A_t, ncc_t = affine_refine(
            templates, index[todo], image,
            prediction.jacobians[attempt][todo] @ A_from[todo], prediction.guesses[attempt][todo],
        )  # fmt: skip
        better = ncc_t > ncc[todo]
        if attempt:
            retried += int((better & (ncc_t >= min_ncc)).sum())
        take = todo[better]
        c[take], A[take], ncc[take] = c_t[better], A_t[better], ncc_t[better]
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
            templates, index[failed], image, M[:, :, :2] @ A_from[failed], guess
        )
        new = ncc_f >= min_ncc
        if not new.any():
            break
        grown += int(new.sum())
        take = failed[new]
        c[take], A[take], ncc[take] = c_f[new], A_f[new], ncc_f[new]
        good[take] = True
    return c, A, ncc, retried, grown


def _local_affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares affine maps ``(f, 2, 3)`` from point sets ``(f, m, 2)`` to ``(f, m, 2)``."""
    f, m, _ = src.shape
    X = np.concatenate([src, np.ones((f, m, 1))], axis=2)  # (f, m, 3)
    XtX = np.einsum("fmi,fmj->fij", X, X) + 1e-9 * np.eye(3)
    XtY = np.einsum("fmi,fmj->fij", X, dst)
    return np.linalg.solve(XtX, XtY).transpose(0, 2, 1)


def epipolar_inliers(
    pts_a: np.ndarray, pts_b: np.ndarray, threshold_px: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Matches within ``threshold_px`` (Sampson distance) of the epipolar geometry
    fitted robustly to them (:func:`solver.epipolar.robust_fundamental`: LMedS on
    normalised 8-point samples, polished), and ``F`` (``x_b^T F x_a = 0``); all
    inliers and ``None`` when there are too few matches to decide.

    A scene dominated by one plane (or parallel planes) leaves the epipole weakly
    determined: a mismatch displaced like the parallax of another epipole then
    passes. The test is a safeguard; the solvers' residual tests decide last.
    """
    n = len(pts_a)
    if n < MIN_EPIPOLAR_MATCHES:
        return np.ones(n, bool), None
    estimate = robust_fundamental(np.asarray(pts_a, float), np.asarray(pts_b, float))
    return np.abs(estimate.residuals_px) <= threshold_px, estimate.F


def epipolar_distance(F: np.ndarray, pts_a: np.ndarray, pts_b: np.ndarray) -> np.ndarray:
    """Symmetric distance (px) of matches to their epipolar lines (``x_b^T F x_a = 0``)."""
    a = np.column_stack([pts_a, np.ones(len(pts_a))])
    b = np.column_stack([pts_b, np.ones(len(pts_b))])
    lb = a @ F.T  # lines in image b
    la = b @ F  # lines in image a
    r = np.abs(np.sum(b * lb, axis=1))
    return 0.5 * (r / np.hypot(lb[:, 0], lb[:, 1]) + r / np.hypot(la[:, 0], la[:, 1]))


# ---- the tracker ---------------------------------------------------------------


def tracking_order(tcp_poses: Sequence[list[float] | None]) -> list[tuple[int, int]]:
    """``(view, parent)`` pairs in the order to track them, the first ``(0, -1)``.

    The views form a minimum spanning tree rooted at view 0 (Prim's algorithm)
    over how far apart their poses are (rotation angle plus translation over
    :data:`ORDER_DEPTH_M`, both about proportional to the image motion they
    cause); each view is tracked from its parent, so no step is larger than it
    must be whatever order the poses were visited in. Without poses: in order.
    """
    n = len(tcp_poses)
    if n == 0:
        return []
    if any(p is None for p in tcp_poses):
        return [(i, i - 1) for i in range(n)]
    T = np.stack([pose_to_matrix(p) for p in tcp_poses])  # type: ignore[arg-type]
    rot = Rotation.from_matrix(T[:, :3, :3])
    cost = np.zeros((n, n))
    for i in range(n):
        cost[i] = (rot[i].inv() * rot).magnitude()
        cost[i] += np.linalg.norm(T[:, :3, 3] - T[i, :3, 3], axis=1) / ORDER_DEPTH_M
    order = [(0, -1)]
    in_tree = np.zeros(n, bool)
    in_tree[0] = True
    best, parent = cost[0].copy(), np.zeros(n, int)
    for _ in range(n - 1):
        j = int(np.argmin(np.where(in_tree, np.inf, best)))
        order.append((j, int(parent[j])))
        in_tree[j] = True
        closer = cost[j] < best
        best[closer], parent[closer] = cost[j][closer], j
    return order


def track_views(
    frames: Sequence[np.ndarray | tuple[np.ndarray, np.ndarray | None]],
    tcp_poses: Sequence[list[float] | None],
    options: TrackingOptions | None = None,
    meta: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], TrackingReport]:
    """Track the frames of the views into a ``motioncal.observations/1`` document.

    ``frames[i]`` is view *i*'s image (mono) or ``(left, right)`` pair (stereo);
    a lazy sequence that reads each frame from disk when indexed keeps only a
    few images in memory. ``tcp_poses[i]`` is view *i*'s ``T_base_tcp`` (it
    also decides the :func:`tracking_order`). Returns the document and the
    :class:`TrackingReport` (also stored under ``meta["tracking"]``).
    """
    options = options or TrackingOptions()
    n_views = len(frames)
    if n_views == 0:
        raise TrackingError("no frames to track")
    if len(tcp_poses) != n_views:
        raise TrackingError(f"{n_views} frames but {len(tcp_poses)} poses")
    cv2.setRNGSeed(options.seed)
    report = TrackingReport(views=[ViewStats(view=i) for i in range(n_views)])
    cache: dict[int, np.ndarray] = {}
    features: dict[int, OrbFeatures] = {}

    def orb(i: int, image: np.ndarray) -> OrbFeatures | None:
        if not options.predict:
            return None
        if i not in features:
            features[i] = orb_features(image)
        return features[i]

    def load(i: int) -> tuple[np.ndarray, np.ndarray | None]:
        item = frames[i]
        left, right = item if isinstance(item, tuple) else (item, None)
        left = _grey(left)
        if left.shape != first_shape:
            raise TrackingError(f"view {i}: image size {left.shape[::-1]} differs from view 0's")
        if (right is not None) != stereo:
            raise TrackingError(f"view {i}: a stereo sequence needs a right image in every view")
        if len(cache) >= 3:
            cache.pop(next(iter(cache)))
        cache[i] = left
        return left, None if right is None else _grey(right)

    first_item = frames[0]
    stereo = isinstance(first_item, tuple) and first_item[1] is not None
    first_shape = _grey(first_item[0] if isinstance(first_item, tuple) else first_item).shape
    points: list[dict[int, np.ndarray]] = [{} for _ in range(n_views)]
    right_candidates: list[dict[int, np.ndarray]] = [{} for _ in range(n_views)]
    outliers: set[int] = set()
    first_pts = np.zeros((0, 2))
    templates: Templates | None = None
    warps: dict[int, np.ndarray] = {}  # per view, the affine warp of each alive track
    warp_ids: dict[int, np.ndarray] = {}  # ... and the tracks' indices (sorted)
    for view, parent in tracking_order(tcp_poses):
        stats = report.views[view]
        image, right = load(view)
        if parent < 0:
            first_pts = detect_corners(image, options).astype(np.float64)
            if len(first_pts):
                first_pts = first_pts[make_templates(image, first_pts).valid]
            if len(first_pts) == 0:
                raise TrackingError("no corners detected in the first view")
            templates = make_templates(image, first_pts)
            report.detected = len(first_pts)
            ids, pts = np.arange(len(first_pts)), first_pts
            warps[view] = np.tile(np.eye(2), (len(ids), 1, 1))
        else:
            prev = cache[parent] if parent in cache else load(parent)[0]
            ids = np.array(sorted(points[parent]), dtype=int)
            prev_pts = np.array([points[parent][j] for j in ids]).reshape(-1, 2)
            stats.parent = parent
            stats.entering = len(ids)
            pred = predict_motion(
                prev, image, prev_pts, options, orb(parent, prev), orb(view, image)
            )
            stats.prediction_inliers = pred.inliers
            A_parent = warps[parent][np.searchsorted(warp_ids[parent], ids)]
            pts, A, ncc, stats.retried, stats.recovered = refine_tracks(
                templates, ids, image, prev_pts, A_parent, pred, options.min_ncc
            )
            good = ncc >= options.min_ncc
            stats.lost_affine = int((~good).sum())
            ids, pts, warps[view] = ids[good], pts[good], A[good]
            inl, _ = epipolar_inliers(first_pts[ids], pts, options.epipolar_max_px)
            warps[view] = warps[view][inl]
            stats.rejected_epipolar = int((~inl).sum())
            outliers.update(ids[~inl].tolist())
            ids, pts = ids[inl], pts[inl]
        stats.alive = len(ids)
        warp_ids[view] = ids
        points[view] = {int(j): p for j, p in zip(ids, pts, strict=True)}
        if right is not None:
            right_candidates[view] = _stereo_candidates(
                image, right, ids, pts, options, stats, orb(view, image)
            )
    report.outlier_tracks = len(outliers)
    points = [{j: p for j, p in view.items() if j not in outliers} for view in points]
    right_points = _stereo_filter(points, right_candidates, options, report) if stereo else None
    report.complete_tracks = len(set.intersection(*(set(v) for v in points)))
    h, w = first_shape
    doc = _document(points, right_points, tcp_poses, (w, h), report, meta)
    return doc, report


def _stereo_candidates(
    left: np.ndarray,
    right: np.ndarray,
    ids: np.ndarray,
    pts: np.ndarray,
    options: TrackingOptions,
    stats: ViewStats,
    features_left: OrbFeatures | None,
) -> dict[int, np.ndarray]:
    """Left points matched into the right image of the same view: predicted by
    :func:`predict_motion`, refined by :func:`refine_tracks` against the left patches."""
    stats.stereo_candidates = len(ids)
    if len(ids) == 0:
        return {}
    pred = predict_motion(left, right, pts, options, features_left)
    templates = make_templates(left, pts)
    idx = np.arange(len(pts))
    eye = np.tile(np.eye(2), (len(pts), 1, 1))
    matched, _, ncc, _, _ = refine_tracks(templates, idx, right, pts, eye, pred, options.min_ncc)
    good = (ncc >= options.min_ncc) & templates.valid
    stats.stereo_lost_affine = int((~good).sum())
    return {int(j): p for j, p, k in zip(ids, matched, good, strict=True) if k}


def _stereo_filter(
    points: list[dict[int, np.ndarray]],
    candidates: list[dict[int, np.ndarray]],
    options: TrackingOptions,
    report: TrackingReport,
) -> list[dict[int, np.ndarray]]:
    """Keep the left-right matches on their epipolar lines of the rig's one ``F``."""
    pairs = [(i, j) for i, cand in enumerate(candidates) for j in cand if j in points[i]]
    right: list[dict[int, np.ndarray]] = [{} for _ in points]
    if not pairs:
        report.stereo_complete_tracks = 0
        return right
    a = np.array([points[i][j] for i, j in pairs])
    b = np.array([candidates[i][j] for i, j in pairs])
    inl, F = epipolar_inliers(a, b, options.epipolar_max_px)
    if F is not None:
        inl &= epipolar_distance(F, a, b) <= options.epipolar_max_px
    report.rig_fundamental_inliers = int(inl.sum())
    for (i, j), p, keep in zip(pairs, b, inl, strict=True):
        if keep:
            right[i][j] = p
        else:
            report.views[i].stereo_rejected_epipolar += 1
    for i, view in enumerate(right):
        report.views[i].stereo_matched = len(view)
    report.stereo_complete_tracks = len(set.intersection(*(set(v) for v in right)))
    return right


def _document(
    points: list[dict[int, np.ndarray]],
    right_points: list[dict[int, np.ndarray]] | None,
    tcp_poses: Sequence[list[float] | None],
    image_size: tuple[int, int],
    report: TrackingReport,
    meta: dict[str, Any] | None,
) -> dict[str, Any]:
    views = []
    for i, view in enumerate(points):
        entry: dict[str, Any] = {}
        if tcp_poses[i] is not None:
            entry["tcp_pose"] = [float(v) for v in tcp_poses[i]]  # type: ignore[union-attr]
        entry["points"] = {str(j): [float(p[0]), float(p[1])] for j, p in sorted(view.items())}
        if right_points is not None:
            entry["points_right"] = {
                str(j): [float(p[0]), float(p[1])] for j, p in sorted(right_points[i].items())
            }
        views.append(entry)
    return {
        "format": FORMAT,
        "rig": "stereo" if right_points is not None else "mono",
        "image_size": list(image_size),
        "views": views,
        "meta": {**(meta or {}), "source": "solver.tracking", "tracking": report.to_dict()},
    }
