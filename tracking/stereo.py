"""Stereo matching: every left point of a view matched into the right image of the same
view, kept only on its epipolar line of the rig's one fundamental matrix (the rig is
rigid, so one matrix holds for every view)."""

from __future__ import annotations

import numpy as np

from tracking.epipolar import epipolar_distance, epipolar_inliers
from tracking.lucas_kanade import make_templates, refine_tracks
from tracking.options import TrackingOptions
from tracking.prediction import OrbFeatures, predict_motion
from tracking.report import TrackingReport, ViewStats


def stereo_candidates(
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
    matched, _, _, ncc, _, _ = refine_tracks(templates, idx, right, pts, eye, pred, options.min_ncc)
    good = (ncc >= options.min_ncc) & templates.valid
    stats.stereo_lost_affine = int((~good).sum())
    return {int(j): p for j, p, k in zip(ids, matched, good, strict=True) if k}


def stereo_filter(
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
