"""The tracker's knobs (:class:`TrackingOptions`), their defaults, and its refusal.

Each default is a named constant with how it was chosen; the constants that are
not options live in the module that uses them.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_FEATURES = 400
"""Corners detected in the first view: seed 000 used 132 points; a few hundred
leave enough after losses and outlier rejection at a few ms per view."""

CORNER_QUALITY = 0.01
"""``goodFeaturesToTrack`` quality level (fraction of the strongest corner)."""

MIN_CORNER_DISTANCE_PX = 10.0
"""Spacing of detected corners: the 21 px patches overlap by half at most."""

EPIPOLAR_MAX_PX = 1.5
"""RANSAC inlier distance to the epipolar line. Pixel noise gives ~0.1 px; an
uncorrected lens distortion of a few pixels at the corners bends epipolar lines
by up to ~1 px, which must not be taken for an outlier; a mismatch is off by
several pixels."""

AFFINE_MIN_NCC = 0.9
"""Normalised cross-correlation with the first view's patch below which a track
is taken as lost (occluded, or matched to the wrong surface). Pixel noise of 2
grey levels on these textures leaves correct matches at 0.97-0.99."""

TRACK_MIN_NCC = 0.97
"""A track whose normalised cross-correlation falls below this in any view where it
was kept is removed from every view: its patch straddles two surfaces (a fold or an
occluding edge of the relief), where one affine warp cannot map the whole patch and
the aligned centre slides over the surface as the viewpoint changes -- an error
that follows the track from view to view, which the bundle adjustment absorbs into
the camera (fx 1-1.5 % low on the simulated cell). Measured on the simulated cell
(seed 0, 8 views, 2 grey levels of noise; truth: the 3-D point under the first
view's pixel): tracks whose 21 px patch lies on one facet err by 0.05 px RMS,
those straddling a facet edge by 0.39 px; a minimum NCC of 0.95 keeps 16 of 103
straddling tracks and 55 of 78 single-surface ones (kept RMS 0.07 px), 0.97 keeps
6 of 103 but only 46 of 78. 0.97 is chosen: on 4 seeds of the routine (no lens
distortion) fx is then 0.06-0.10 % low, at 0.95 0.07-0.64 %, at the former 0.9
(none removed) 0.9-1.5 % (bench/end_to_end.py prints the tracker's error per seed)."""


@dataclass(frozen=True)
class TrackingOptions:
    """Knobs of :func:`track_views`; the defaults are the constants above."""

    max_features: int = MAX_FEATURES
    quality: float = CORNER_QUALITY
    min_distance_px: float = MIN_CORNER_DISTANCE_PX
    roi: tuple[float, float, float, float] | None = None  # (u0, v0, u1, v1) in the first view
    min_ncc: float = AFFINE_MIN_NCC
    track_min_ncc: float = TRACK_MIN_NCC  # below it in any view: the track goes
    epipolar_max_px: float = EPIPOLAR_MAX_PX
    predict: bool = True  # ORB planes + dense flow (False: dense flow on the raw images)
    planes_from_tracks: bool = True  # projective parts from the tracks (tracking.projective)
    seed: int = 0  # OpenCV's RNG for RANSAC (deterministic results)


class TrackingError(ValueError):
    """Frames that cannot be tracked (none, inconsistent sizes, nothing detected)."""
