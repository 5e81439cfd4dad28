"""The projective part of each track's warp, from the tracks themselves (first view to this one).

The affine Lucas-Kanade (:func:`tracking.lucas_kanade.affine_refine`) holds a patch's
projective part ``q`` fixed (:data:`tracking.lucas_kanade.PROJECTIVE_FROM_PLANES`): an
affine fit over the symmetric 21 x 21 window of a warp that bends moves the patch's
centre by about ``A s2 dq`` for an error ``dq`` in that part (``s2 = r (r + 1) / 3 =
36.7 px^2``, the window's second moment), the same for every track of a plane. The
prediction's ``q`` comes from ORB homographies between the parent and this view (half
resolution, a 4 px RANSAC threshold), composed along the parent chain
(:func:`tracking.lucas_kanade.refine_tracks`), so its errors add up from view to view.
On the eye-to-hand cell (a 20 cm plate, ~300 px across, whose homographies fix the
projective row poorly) it was off by 2.1e-3 /px on average over the tracks of a view
480 px from the centre (five times its true size): an apparent rigid
motion of the plate of 0.05-0.08 px (its six rigid-motion directions' chi2 263 against
the truth where independent errors give 6; seed 12, bench/tracking_bias.py
``--fixed``), the last verification false alarms (docs/eye_to_hand.md).

:func:`refit_projective` takes ``q`` instead from homographies fitted to the tracked
points themselves, the first view's corners to their refined positions in this view
(sub-pixel, ~0.03 px), plane after plane by RANSAC (:data:`PLANE_FIT_PX`), and aligns
the tracks on a plane once more with it, from where they converged. Against the
truth's projective part (an 8-parameter fit of the true warp, lens included, over the
window), on the tracks of a plane: the ORB-chain ``q`` errs by 0.8-15e-4 /px (mean over
a view), this by 0.06-0.5e-4 (seed 12, 10 views). A track on no plane (a face of fewer
than :data:`MIN_PLANE_TRACKS`, a mismatch) keeps the prediction's ``q``.

Per view, chi2 against the truth in its six rigid-motion directions over seeds 5-14
(bench/tracking_bias.py ``--fixed``): the far view 263 -> 6.2 (seed 12), 97 -> 15
(seed 10); the seeds' largest new view, median 32.6 -> 15.9; the calibration views'
median 8.3 -> 7.6. The second alignment starts where the first converged and moves a
track by 0.04-0.35 px (the largest per view); it costs about 40 % more tracking CPU (2.3
-> 3.3 s for 11 views of that cell).

It changes positions only: which tracks are lost or straddle two surfaces
(:data:`tracking.options.TRACK_MIN_NCC`, chosen on the first alignment's NCC) is decided
on the first alignment's NCC, as before. The parents' positions still steer the later
views' predictions, so the tracks kept can differ a little: on the eye-to-hand cell's
seed 1 one track mismatched by 11.7 px along its epipolar line in one view is kept
where the chain's tracking had none over 0.5 px (seed 13 has one such track with either).
"""

from __future__ import annotations

import numpy as np

from tracking.lucas_kanade import Templates, affine_refine
from tracking.prediction import homography_projective, sequential_homographies

PLANE_FIT_PX = 0.5
"""RANSAC inlier distance of a tracked point to its plane's homography (first view to
this view). The refined points err by 0.03-0.05 px; the lens's departure from a
homography over a plane's tracks is what the threshold must admit (the table of the
camera on the hand spans the image; a plane the lens bends further is split into
pieces that each fit, which serves as well: ``q`` is a local quantity); a track on
another surface is off by the parallax, pixels."""

MIN_PLANE_TRACKS = 8
"""Tracks a homography needs to count as a plane (twice its 8 parameters' 4 points). The
block faces of the simulated scenes hold 10-15 tracks each: at 15 (the prediction's
:data:`tracking.prediction.MIN_PREDICTION_MATCHES`) only the plate was found and 46 of
the far view's 119 tracks kept the chain's ``q`` (its chi2 162 against the truth); at 8
every face with 10 or more (seed 12: 4-6 planes a view, 5-10 tracks on none), chi2 6.2.
Points of two faces do not fit one homography to 0.5 px (parallax of 10-40 px)."""

MAX_TRACK_PLANES = 8
"""Planes fitted to the tracks of one view: the plate or table, the block tops and
sides that hold enough tracks, and pieces of a plane the lens bends."""


def track_planes(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Each track's plane (``(k,)`` index, -1: on none) and the homographies ``src -> dst``
    of the planes the tracks lie on, the largest first
    (:func:`tracking.prediction.sequential_homographies`)."""
    return sequential_homographies(
        src, dst, PLANE_FIT_PX, MIN_PLANE_TRACKS, MAX_TRACK_PLANES, max_iters=2000
    )


def refit_projective(
    templates: Templates,
    index: np.ndarray,
    image: np.ndarray,
    first_pts: np.ndarray,
    pts: np.ndarray,
    A: np.ndarray,
    q: np.ndarray,
    ncc: np.ndarray,
    min_ncc: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The tracks that converged (``ncc >= min_ncc``) aligned again with the projective
    part of their plane's homography from the first view (:func:`track_planes`), from
    their positions ``pts`` and warps ``A``; a track whose new alignment falls below
    ``min_ncc`` keeps its first. Returns positions, warps, projective parts, NCC and
    how many tracks took a plane's ``q``."""
    pts, A, q, ncc = pts.copy(), A.copy(), q.copy(), ncc.copy()
    good = np.flatnonzero(ncc >= min_ncc)
    if len(good) < MIN_PLANE_TRACKS:
        return pts, A, q, ncc, 0
    label, planes = track_planes(first_pts[good], pts[good])
    on = good[label >= 0]
    if len(on) == 0:
        return pts, A, q, ncc, 0
    q_on = np.empty((len(on), 2))
    for k, H in enumerate(planes):
        mine = label[label >= 0] == k
        q_on[mine] = homography_projective(H, first_pts[on[mine]])
    c_on, A_on, ncc_on = affine_refine(templates, index[on], image, A[on], pts[on], q_on)
    take = ncc_on >= min_ncc
    at = on[take]
    pts[at], A[at], q[at], ncc[at] = c_on[take], A_on[take], q_on[take], ncc_on[take]
    return pts, A, q, ncc, int(take.sum())
