"""The tracks' projective parts from their own planes (tracking.projective)."""

from __future__ import annotations

import cv2
import numpy as np

from tracking import affine_refine, make_templates
from tracking.prediction import _homography_jacobian, homography_projective
from tracking.projective import MIN_PLANE_TRACKS, refit_projective, track_planes


def test_track_planes_separates_two_planes_and_leaves_a_stray_track_on_none() -> None:
    rng = np.random.default_rng(0)
    H1 = np.array([[1.02, 0.03, 5.0], [-0.02, 0.99, -3.0], [2e-4, -1e-4, 1.0]])
    H2 = np.array([[0.97, -0.05, 40.0], [0.04, 1.03, 12.0], [-3e-4, 2e-4, 1.0]])
    src1, src2 = rng.uniform(0, 600, (60, 2)), rng.uniform(200, 400, (20, 2))
    stray = np.array([[300.0, 300.0]])
    src = np.vstack([src1, src2, stray])
    dst = np.vstack(
        [
            cv2.perspectiveTransform(src1.reshape(-1, 1, 2), H1).reshape(-1, 2),
            cv2.perspectiveTransform(src2.reshape(-1, 1, 2), H2).reshape(-1, 2),
            stray + 25.0,
        ]
    )
    dst[:-1] += rng.normal(0.0, 0.03, dst[:-1].shape)  # tracked points' noise
    label, planes = track_planes(src, dst)
    assert len(planes) == 2
    assert np.all(label[:60] == 0) and np.all(label[60:80] == 1) and label[80] == -1
    for k, (H, pts) in enumerate(((H1, src1), (H2, src2))):
        l_fit = homography_projective(planes[k], pts)
        assert np.max(np.abs(l_fit - homography_projective(H, pts))) < 2e-5


def test_a_wrong_projective_part_shifts_the_tracks_together_and_the_refit_removes_it() -> None:
    """Zero noise, a texture under a homography: tracks aligned with a projective part
    2e-3 /px off (the prediction's chain on the eye-to-hand cell's far view) all slide
    the same way by ~0.07 px; aligned again with their plane's, fitted to those tracks,
    they are back at interpolation accuracy."""
    rng = np.random.default_rng(2)
    tex = cv2.GaussianBlur(rng.normal(128, 60, (400, 400)).astype(np.float32), (0, 0), 2.0)
    H = np.array([[1.0, 0.04, 6.0], [-0.03, 1.02, -4.0], [2.5e-4, -1.5e-4, 1.0]])
    warped = cv2.warpPerspective(tex, H, (400, 400), flags=cv2.INTER_CUBIC)
    n = 40
    assert n >= MIN_PLANE_TRACKS
    pts = rng.uniform(60, 320, (n, 2))
    templates = make_templates(tex, pts)
    truth = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H).reshape(-1, 2)
    J = _homography_jacobian(H, pts)
    q_wrong = homography_projective(H, pts) + np.array([2e-3, -1e-3])
    index = np.arange(n)
    found, A, ncc = affine_refine(templates, index, warped, J, truth, q_wrong)
    assert np.all(ncc > 0.95)
    shared = np.linalg.norm((found - truth).mean(axis=0))
    assert shared > 0.03
    refit, _, q, ncc2, taken = refit_projective(
        templates, index, warped, pts, found, A, q_wrong, ncc, 0.9
    )
    assert taken == n and np.all(ncc2 >= ncc - 1e-3)
    assert np.max(np.abs(q - homography_projective(H, pts))) < 1e-4
    err = np.linalg.norm(refit - truth, axis=1)
    assert np.max(err) < 0.03  # the floor of test_tracking's exactly projective warp
    assert np.linalg.norm((refit - truth).mean(axis=0)) < shared / 5
