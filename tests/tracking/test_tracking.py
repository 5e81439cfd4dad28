"""Tracking: frames of the simulated cell to observations, checked against the ground truth."""

from __future__ import annotations

import json
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera
from solver.documents.observations import Observations, observations_to_document, parse_observations
from solver.poses import matrix_to_pose, pose_to_matrix
from tracking import (
    IncrementalTracker,
    TrackingError,
    TrackingOptions,
    TrackingReport,
    affine_refine,
    epipolar_inliers,
    make_templates,
    nearest_tracked,
    track_views,
    tracking_order,
)
from tracking.prediction import _homography_jacobian, homography_projective


@dataclass
class Sequence:
    frames: list
    poses: list[list[float]]
    camera: SimCamera


def _turned(pose: list[float], centre: np.ndarray, rotvec: list[float], shift: list[float]):
    """``pose`` turned by ``rotvec`` (base frame) about ``centre``, then shifted (m)."""
    R = Rotation.from_rotvec(rotvec).as_matrix()
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = centre - R @ centre + np.asarray(shift)
    return matrix_to_pose(M @ pose_to_matrix(pose))


def _sequence(turns: list[tuple[list[float], list[float]]], stereo: bool = False) -> Sequence:
    arm = SimArm()
    camera = SimCamera(arm, stereo=stereo, noise_grey=2.0, seed=4)
    centre = camera.ground_truth.scene.T_base_scene[:3, 3]
    start = arm.true_tcp_pose()
    poses = [start] + [_turned(start, centre, r, s) for r, s in turns]
    frames = []
    for pose in poses:
        arm.move_linear(pose, 0.1, 0.5)
        f = camera.grab()
        frames.append((f.image, f.image_right) if stereo else f.image)
    return Sequence(frames, poses, camera)


SMALL_TURNS = [
    ([0.10, 0.0, 0.0], [0.0, 0.01, 0.0]),
    ([0.0, 0.12, 0.05], [0.01, 0.0, 0.0]),
    ([-0.08, 0.05, -0.10], [0.0, 0.0, 0.01]),
    ([0.05, -0.12, 0.08], [-0.01, 0.005, 0.0]),
]
"""Rotations of 6-8 degrees about the scene with a centimetre of shift."""

ROI = (440.0, 200.0, 840.0, 600.0)  # the scene's image at the start (the planner's circle)


@pytest.fixture(scope="module")
def small() -> Sequence:
    return _sequence(SMALL_TURNS)


@pytest.fixture(scope="module")
def small_tracked(small: Sequence) -> tuple[Observations, TrackingReport]:
    return track_views(small.frames, small.poses, TrackingOptions(roi=ROI))


def _truth_errors(
    seq: Sequence, obs: Observations, right: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Per (view, track) distance (px) of the tracked points to the truth's projection
    of the scene point the first view's point sees; and whether the track's first
    patch lies on one facet (a corner where a surface ends in front of another is
    no scene point: it slides along the occluding edge as the view turns)."""
    truth = seq.camera.ground_truth
    first = obs.views[0].points
    errors, clean = [], []
    for view, pose in zip(obs.views, seq.poses, strict=True):
        pts = view.points_right if right else view.points
        ids = sorted(pts)
        uv0 = np.array([first[i] for i in ids]).reshape(-1, 2)
        X = truth.scene_points(uv0, seq.poses[0])
        projected = truth.project(X, pose, right=right)
        errors.append(np.linalg.norm(projected - np.array([pts[i] for i in ids]), axis=1))
        facets = [
            truth.scene.raycast(*truth.rays_base(uv0 + offset, seq.poses[0]))[1]
            for offset in np.array(
                [[0, 0], [-1, -1], [1, -1], [-1, 1], [1, 1], [0, 1], [1, 0], [0, -1], [-1, 0]]
            )
            * 11
        ]
        clean.append(np.all([f == facets[0] for f in facets], axis=0))
    return np.concatenate(errors), np.concatenate(clean)


def test_tracks_match_the_projected_ground_truth_to_subpixel(
    small: Sequence, small_tracked: tuple[Observations, TrackingReport]
) -> None:
    obs, report = small_tracked
    assert obs.rig == "mono" and len(obs.views) == 5
    err, clean = _truth_errors(small, obs)
    assert np.median(err) < 0.1
    assert np.percentile(err, 95) < 0.5
    assert err[clean].max() < 1.5  # no mismatch survives
    assert report.complete_tracks >= 0.6 * report.detected


def test_track_ids_are_stable_and_the_report_adds_up(
    small: Sequence, small_tracked: tuple[Observations, TrackingReport]
) -> None:
    obs, report = small_tracked
    views = obs.views
    first = set(views[0].points)
    assert all(set(v.points) <= first for v in views)
    assert report.detected == len(first) + report.outlier_tracks + report.straddling_tracks
    for stats in report.views[1:]:
        assert stats.entering == report.views[stats.parent].alive
        lost = stats.lost_affine + stats.rejected_epipolar
        assert stats.alive == stats.entering - lost
    complete = set.intersection(*(set(v.points) for v in views))
    assert report.complete_tracks == len(complete)
    assert obs.meta["tracking"]["complete_tracks"] == len(complete)
    assert [list(v.tcp_pose) for v in views] == small.poses
    roi_u = [p[0] for p in views[0].points.values()]
    assert ROI[0] - 1 <= min(roi_u) and max(roi_u) <= ROI[2] + 1  # subpixel refinement: 1 px


def test_large_view_changes_are_followed() -> None:
    """30-degree tilts with 30-degree rolls, as the planner designs them."""
    seq = _sequence([([0.45, 0.25, 0.5], [0.0, 0.0, 0.0]), ([-0.35, 0.35, -0.5], [0.01, 0.0, 0.0])])
    obs, report = track_views(seq.frames, seq.poses, TrackingOptions(roi=ROI))
    err, clean = _truth_errors(seq, obs)
    assert report.complete_tracks >= 0.4 * report.detected
    assert np.median(err) < 0.1 and err[clean].max() < 1.5


def test_stereo_matches_lie_where_the_right_camera_sees_the_points() -> None:
    seq = _sequence(SMALL_TURNS[:2], stereo=True)
    obs, report = track_views(seq.frames, seq.poses, TrackingOptions(roi=ROI))
    assert obs.rig == "stereo"
    for view in obs.views:
        assert view.points_right and set(view.points_right) <= set(view.points)
    err, clean = _truth_errors(seq, obs, right=True)
    assert np.median(err) < 0.1 and err[clean].max() < 1.5
    assert report.stereo_complete_tracks is not None and report.stereo_complete_tracks > 50
    assert report.rig_fundamental_inliers is not None


def test_epipolar_test_rejects_mismatches(small: Sequence) -> None:
    """Points of a box around the scene seen from the start and a view turned by 25
    degrees, 15 % of the matches displaced 5-40 px across their epipolar lines."""
    truth = small.camera.ground_truth
    start = small.poses[0]
    centre = truth.scene.T_base_scene[:3, 3]
    turned = _turned(start, centre, [0.35, 0.25, 0.2], [0.01, 0, 0])
    rng = np.random.default_rng(7)
    X = centre + rng.uniform(-0.08, 0.08, (300, 3))
    a = truth.project(X, start)
    b = truth.project(X, turned) + rng.normal(0, 0.1, (300, 2))
    # across the epipolar line (through the images of two points of the first view's
    # ray): along it a mismatch is undetectable
    origin, rays = truth.rays_base(a, start)
    near = truth.project(origin + 0.3 * rays, turned)
    far = truth.project(origin + 0.8 * rays, turned)
    along = (far - near) / np.linalg.norm(far - near, axis=1, keepdims=True)
    across = np.column_stack([-along[:, 1], along[:, 0]])
    bad = rng.choice(300, 45, replace=False)
    b[bad] += rng.uniform(5, 40, (45, 1)) * rng.choice([-1, 1], (45, 1)) * across[bad]
    inliers, F = epipolar_inliers(a, b, 1.5)
    assert F is not None
    assert not inliers[bad].any()
    good = np.setdiff1d(np.arange(300), bad)
    assert inliers[good].mean() > 0.95
    few, none = epipolar_inliers(a[:10], b[:10], 1.5)
    assert few.all() and none is None  # too few to decide: nothing rejected


def test_a_corrupted_view_loses_tracks_instead_of_mismatching(small: Sequence) -> None:
    """Part of view 2 replaced by texture from elsewhere: the tracks there are lost or
    rejected, none survives at a wrong place."""
    frames = list(small.frames)
    broken = frames[2].copy()
    broken[300:420, 560:700] = np.rot90(frames[2][100:240, 100:220])
    frames[2] = broken
    obs, report = track_views(frames, small.poses, TrackingOptions(roi=ROI))
    err, clean = _truth_errors(small, obs)
    assert err[clean].max() < 1.5
    assert report.views[2].lost_affine + report.views[2].rejected_epipolar > 0


def test_affine_refinement_recovers_a_known_warp() -> None:
    """Zero noise: a texture and its affine warp; the refinement finds positions to
    interpolation accuracy and the warp's linear part."""
    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.normal(128, 60, (400, 400)).astype(np.float32), (0, 0), 2.0)
    A = np.array([[0.92, 0.18], [-0.12, 1.05]])
    c = np.array([12.3, -7.6])
    M = np.column_stack([A, c])
    warped = cv2.warpAffine(tex, M, (400, 400), flags=cv2.INTER_CUBIC)
    pts = rng.uniform(120, 280, (40, 2))
    templates = make_templates(tex, pts)
    truth = pts @ A.T + c
    guess = truth + rng.uniform(-2, 2, (40, 2))
    found, A_found, ncc = affine_refine(
        templates, np.arange(40), warped, np.tile(np.eye(2), (40, 1, 1)), guess
    )
    assert np.all(ncc > 0.99)
    # cv2.remap samples at 1/32 px: a few hundredths of a pixel is the floor
    assert np.max(np.linalg.norm(found - truth, axis=1)) < 0.03
    assert np.max(np.abs(A_found - A)) < 5e-3


def test_tracking_order_is_a_spanning_tree_of_short_steps() -> None:
    start = [0.4, -0.1, 0.5, np.pi, 0.0, 0.0]
    centre = np.array([0.4, -0.1, 0.0])
    far = _turned(start, centre, [0.6, 0.0, 0.0], [0, 0, 0])
    near = _turned(start, centre, [0.1, 0.0, 0.0], [0, 0, 0])
    middle = _turned(start, centre, [0.35, 0.0, 0.0], [0, 0, 0])
    order = tracking_order([start, far, near, middle])
    assert order[0] == (0, -1)
    parents = dict(order)
    assert parents == {0: -1, 2: 0, 3: 2, 1: 3}  # far is reached through near and middle
    seen = set()
    for view, parent in order:
        assert parent == -1 or parent in seen
        seen.add(view)
    assert tracking_order([start, None, near]) == [(0, -1), (1, 0), (2, 1)]


def test_bad_inputs_are_refused(small: Sequence) -> None:
    with pytest.raises(TrackingError, match="no frames"):
        track_views([], [])
    with pytest.raises(TrackingError, match="2 frames but 3 poses"):
        track_views(small.frames[:2], small.poses[:3])
    with pytest.raises(TrackingError, match="image size"):
        track_views([small.frames[0], small.frames[1][:400]], small.poses[:2])
    with pytest.raises(TrackingError, match="right image"):
        track_views([(small.frames[0], small.frames[0]), small.frames[1]], small.poses[:2])
    with pytest.raises(TrackingError, match="no corners"):
        flat = np.full((800, 1280), 128, np.uint8)
        track_views([flat, flat], small.poses[:2])


def test_the_observations_are_what_the_parser_reads_from_their_document(
    small_tracked: tuple[Observations, TrackingReport],
) -> None:
    obs, _ = small_tracked
    doc = json.loads(json.dumps(observations_to_document(obs)))
    assert parse_observations(doc) == obs


def _track_offsets(seq: Sequence, obs: Observations) -> np.ndarray:
    """Per track seen after the first view, its mean signed error (px, ``(k, 2)``)
    against the truth's projections of the scene point its first-view pixel sees:
    the part of the error that follows the track from view to view."""
    truth = seq.camera.ground_truth
    first = obs.views[0].points
    ids = sorted(first)
    X = truth.scene_points(np.array([first[i] for i in ids]).reshape(-1, 2), seq.poses[0])
    offsets = []
    for j, tid in enumerate(ids):
        errs = [
            np.asarray(view.points[tid]) - truth.project(X[j : j + 1], pose)[0]
            for view, pose in zip(obs.views[1:], seq.poses[1:], strict=True)
            if tid in view.points
        ]
        if errs and np.isfinite(X[j]).all():
            offsets.append(np.mean(errs, axis=0))
    return np.array(offsets)


def test_tracks_straddling_two_surfaces_are_removed(
    small: Sequence, small_tracked: tuple[Observations, TrackingReport]
) -> None:
    """A patch across a fold or an occluding edge slides as the view turns (an error
    that follows the track); the minimum-NCC test removes such tracks from every view."""
    obs, report = small_tracked
    kept = _track_offsets(small, obs)
    assert report.straddling_tracks > 0
    everything, _ = track_views(
        small.frames, small.poses, TrackingOptions(roi=ROI, track_min_ncc=0)
    )
    slid = _track_offsets(small, everything)
    kept_rms = float(np.sqrt(np.mean(np.sum(kept**2, axis=1))))
    all_rms = float(np.sqrt(np.mean(np.sum(slid**2, axis=1))))
    assert kept_rms < 0.1
    assert all_rms > 2 * kept_rms


class _CountingFrames:
    """The first ``count`` frames, counting how often each is read (in ``reads``)."""

    def __init__(self, frames: list, count: int, reads: dict[int, int]) -> None:
        self.frames, self.count, self.reads = frames, count, reads

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, i: int):
        self.reads[i] = self.reads.get(i, 0) + 1
        return self.frames[i]


def test_the_incremental_tracker_tracks_each_view_once_and_agrees_with_track_views(
    small: Sequence, small_tracked: tuple[Observations, TrackingReport]
) -> None:
    tracker = IncrementalTracker(TrackingOptions(roi=ROI))
    reads: dict[int, int] = {}
    for k in range(1, len(small.frames) + 1):
        tracker.extend(_CountingFrames(small.frames, k, reads), small.poses[:k])
        obs, report = tracker.observations({"k": k})
        assert len(obs.views) == k and len(report.views) == k and obs.meta["k"] == k
    # each view read when tracked, and again at most as a parent no longer cached (view 0
    # also for its image size): linear in the views, where tracking all again after
    # every view reads k(k+1)/2
    n = len(small.frames)
    assert sorted(reads) == list(range(n)) and sum(reads.values()) <= 2 * n + 1, reads
    batch, _ = small_tracked
    assert [v.tcp_pose for v in obs.views] == [v.tcp_pose for v in batch.views]
    for view, ref in zip(obs.views, batch.views, strict=True):
        common = set(view.points) & set(ref.points)
        assert len(common) >= 0.9 * len(ref.points)
        d = [np.subtract(view.points[j], ref.points[j]) for j in common]
        assert np.max(np.abs(d)) < 0.05  # the same first-view patch aligned: same answer
    with pytest.raises(TrackingError):
        tracker.extend(small.frames[:2], small.poses[:2])


def test_nearest_tracked_is_the_closest_earlier_pose() -> None:
    start = [0.4, 0.0, 0.5, np.pi, 0.0, 0.0]
    centre = np.array([0.4, 0.0, 0.0])
    far = _turned(start, centre, [0.3, 0.0, 0.0], [0.0, 0.0, 0.0])
    near_far = _turned(far, centre, [0.02, 0.0, 0.0], [0.0, 0.0, 0.0])
    poses = [start, far, near_far]
    assert [nearest_tracked(poses, i) for i in range(3)] == [-1, 0, 1]
    assert nearest_tracked([start, None, far], 2) == 1  # no pose: the previous view


def test_the_projective_part_of_a_warp_removes_the_affine_fits_bias() -> None:
    """Zero noise: a texture under a homography. An affine warp cannot follow the
    patch's projective bending and its centre slides; with the homography's local
    projective part held fixed (as the tracker takes it from the predicted planes) the
    positions are back at interpolation accuracy."""
    rng = np.random.default_rng(2)
    tex = cv2.GaussianBlur(rng.normal(128, 60, (400, 400)).astype(np.float32), (0, 0), 2.0)
    H = np.array([[1.0, 0.04, 6.0], [-0.03, 1.02, -4.0], [2.5e-3, -1.5e-3, 1.0]])
    warped = cv2.warpPerspective(tex, H, (400, 400), flags=cv2.INTER_CUBIC)
    pts = rng.uniform(120, 260, (40, 2))
    templates = make_templates(tex, pts)
    truth = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H).reshape(-1, 2)
    J = _homography_jacobian(H, pts)
    q = homography_projective(H, pts)
    guess = truth + rng.uniform(-1, 1, (40, 2))
    errors = {}
    for name, q_given in (("affine", None), ("projective", q)):
        found, _, ncc = affine_refine(templates, np.arange(40), warped, J, guess, q_given)
        assert np.all(ncc > 0.98)
        errors[name] = np.linalg.norm(found - truth, axis=1)
    assert np.max(errors["projective"]) < 0.03  # the same floor as an affine warp's
    assert np.sqrt(np.mean(errors["affine"] ** 2)) > 3 * np.sqrt(np.mean(errors["projective"] ** 2))
