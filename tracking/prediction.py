"""Where points of one image are expected in another, however large the motion.

Homographies of the scene's dominant planes from ORB matches
(:func:`predict_planes`), the local affine part of each (its derivative), and
DIS dense flow for the parallax off the background plane
(:func:`predict_motion`). The guesses are refined by
:mod:`tracking.lucas_kanade`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tracking.options import TrackingOptions

DIS_PRESET = cv2.DISOPTICAL_FLOW_PRESET_FAST
"""DIS optical flow preset for the parallax off the background plane: FAST
predicts the simulated cell's points to 0.3-0.8 px (median) at ~0.03 s per
1280 x 800 pair, well inside the affine refinement's reach."""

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
    label, homographies = sequential_homographies(
        src, dst, PREDICTION_RANSAC_PX, MIN_PREDICTION_MATCHES, MAX_PLANES, max_iters=1000
    )
    return [PlanePrediction(H, src[label == k]) for k, H in enumerate(homographies)]


def sequential_homographies(
    src: np.ndarray,
    dst: np.ndarray,
    inlier_px: float,
    min_inliers: int,
    max_planes: int,
    max_iters: int,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Homographies ``src -> dst`` fitted one after the other by RANSAC (``inlier_px``,
    ``max_iters``), each to the points the previous ones left, until one explains fewer
    than ``min_inliers`` or ``max_planes`` are found; the largest first. Returns each
    point's plane (``(n,)`` index into the homographies, -1: on none) and the
    homographies."""
    label = np.full(len(src), -1)
    planes: list[np.ndarray] = []
    left = np.arange(len(src))
    while len(planes) < max_planes and len(left) >= min_inliers:
        H, inl = cv2.findHomography(
            src[left], dst[left], cv2.RANSAC, inlier_px, maxIters=max_iters, confidence=0.999
        )
        if H is None or inl is None or int(inl.sum()) < min_inliers:
            break
        inl = inl.ravel().astype(bool)
        label[left[inl]] = len(planes)
        planes.append(H)
        left = left[~inl]
    return label, planes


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
    projective: np.ndarray  # (attempts, k, 2): l of u' = J u / (1 + l . u) about the point
    inliers: int  # ORB matches the planes explain (0: no plane found)


def _homography_jacobian(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``(k, 2, 2)`` derivative of the homography's point map at ``pts``."""
    q = np.column_stack([pts, np.ones(len(pts))]) @ H.T
    w = q[:, 2]
    J = H[None, :2, :2] * w[:, None, None] - q[:, :2, None] * H[None, 2:3, :2]
    return J / (w**2)[:, None, None]


def homography_projective(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``(k, 2)`` projective part ``l`` of the homography about each point: with ``x = p + u``
    and ``x' = p' + u'``, ``u' = J u / (1 + l . u)`` where ``l = H[2, :2] / (H[2] . [p, 1])``
    (``J``: :func:`_homography_jacobian`)."""
    w = np.column_stack([pts, np.ones(len(pts))]) @ H[2]
    return H[None, 2, :2] / w[:, None]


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
        return MotionPrediction(
            guess[None], np.tile(np.eye(2), (1, n, 1, 1)), np.zeros((1, n, 2)), 0
        )
    h, w = image_to.shape
    background = cv2.warpPerspective(image_from, planes[0].H, (w, h), flags=cv2.INTER_LINEAR)
    parallax = dense_flow(background, image_to)
    guesses, jacobians, projective = [], [], []
    for k, plane in enumerate(planes):
        q = _apply_h(plane.H, pts_from)
        guesses.append(q + _sample(parallax, q) if k == 0 else q)
        jacobians.append(_homography_jacobian(plane.H, pts_from))
        projective.append(homography_projective(plane.H, pts_from))
    order = _plane_preference(planes, pts_from)[:, :PLANE_ATTEMPTS]  # (n, attempts)
    rows = np.arange(n)
    g, J, L = np.stack(guesses), np.stack(jacobians), np.stack(projective)
    return MotionPrediction(
        np.stack([g[order[:, a], rows] for a in range(order.shape[1])]),
        np.stack([J[order[:, a], rows] for a in range(order.shape[1])]),
        np.stack([L[order[:, a], rows] for a in range(order.shape[1])]),
        sum(len(p.support) for p in planes),
    )
