"""The tracker: :func:`track_views` takes the views in :func:`~tracking.order.tracking_order`,
detects corners in the first (:mod:`tracking.features`), follows them into each later
view from its parent (:mod:`tracking.prediction`, :mod:`tracking.lucas_kanade`),
rejects the tracks off the epipolar geometry (:mod:`tracking.epipolar`), matches the
right images of a stereo pair (:mod:`tracking.stereo`) and returns the solver's
:class:`~solver.documents.observations.Observations` (:mod:`tracking.build`).

:class:`IncrementalTracker` does the same for views that arrive one at a time (the
routine, tracking while the arm moves on): each new view is tracked once, from the
nearest view tracked before it (:func:`~tracking.order.nearest_tracked`), so the
k-th view costs one view's tracking instead of tracking all k again.

Poses are passed through unchanged as ``views[i].tcp_pose`` (``T_base_tcp``, UR
``[x, y, z, rx, ry, rz]``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from solver.documents.observations import Observations
from tracking.build import observations_of
from tracking.epipolar import epipolar_inliers
from tracking.features import detect_corners, grey
from tracking.lucas_kanade import Templates, make_templates, refine_tracks
from tracking.options import TrackingError, TrackingOptions
from tracking.order import nearest_tracked, tracking_order
from tracking.prediction import OrbFeatures, orb_features, predict_motion
from tracking.projective import refit_projective
from tracking.report import TrackingReport, ViewStats
from tracking.stereo import stereo_candidates, stereo_filter

Frame = np.ndarray | tuple[np.ndarray, np.ndarray | None]

CACHED_IMAGES = 3
"""Grey left images kept in memory: the parent of the next view is almost always
among the last few tracked (a lazy frame sequence reads the others again)."""


def track_views(
    frames: Sequence[Frame],
    tcp_poses: Sequence[list[float] | None],
    options: TrackingOptions | None = None,
    meta: dict[str, Any] | None = None,
) -> tuple[Observations, TrackingReport]:
    """Track the frames of the views into the solver's :class:`Observations`.

    ``frames[i]`` is view *i*'s image (mono) or ``(left, right)`` pair (stereo);
    a lazy sequence that reads each frame from disk when indexed keeps only a
    few images in memory. ``tcp_poses[i]`` is view *i*'s ``T_base_tcp`` (it
    also decides the :func:`tracking_order`). Returns the observations and the
    :class:`TrackingReport` (also stored under ``meta["tracking"]``).
    """
    options = options or TrackingOptions()
    _check_inputs(frames, tcp_poses)
    tracker = _Tracker(frames, options)
    for view, parent in tracking_order(tcp_poses):
        tracker.track(view, parent)
    return tracker.finish(tcp_poses, meta)


def _check_inputs(frames: Sequence[Frame], tcp_poses: Sequence[list[float] | None]) -> None:
    if len(frames) == 0:
        raise TrackingError("no frames to track")
    if len(tcp_poses) != len(frames):
        raise TrackingError(f"{len(frames)} frames but {len(tcp_poses)} poses")


class IncrementalTracker:
    """Tracks kept between calls as the views arrive: :meth:`extend` tracks only the
    views added since the last call, :meth:`observations` builds the value of the
    views so far (outlier and straddling tracks removed, the stereo matches
    filtered over all of them: the cheap steps, redone each time).

    The views are tracked in arrival order, each from the nearest earlier view
    (:func:`~tracking.order.nearest_tracked`), where :func:`track_views` uses the
    spanning tree of all the poses; the two agree when the views are visited in
    short steps, as a plan orders them.
    """

    def __init__(self, options: TrackingOptions | None = None) -> None:
        self.options = options or TrackingOptions()
        self._tracker: _Tracker | None = None
        self._poses: list[list[float] | None] = []

    @property
    def tracked(self) -> int:
        """How many views are tracked."""
        return len(self._poses)

    def extend(self, frames: Sequence[Frame], tcp_poses: Sequence[list[float] | None]) -> None:
        """Track views ``tracked..len(frames)-1``: ``frames`` and ``tcp_poses`` are every
        view so far (the earlier ones as before; a lazy sequence reads only the new
        frames and the parents it needs). A view that fails raises
        :class:`TrackingError` and is tried again by the next call."""
        _check_inputs(frames, tcp_poses)
        if len(frames) < self.tracked:
            raise TrackingError(f"{len(frames)} frames but {self.tracked} already tracked")
        if self._tracker is None:
            self._tracker = _Tracker(frames, self.options)
        self._tracker.grow(frames)
        for view in range(self.tracked, len(frames)):
            self._tracker.track(view, nearest_tracked(tcp_poses, view))
            self._poses.append(None if tcp_poses[view] is None else list(tcp_poses[view]))  # type: ignore[arg-type]

    def observations(
        self, meta: dict[str, Any] | None = None
    ) -> tuple[Observations, TrackingReport]:
        """The observations and report of the views tracked so far (as :func:`track_views`)."""
        if self._tracker is None or not self._poses:
            raise TrackingError("no frames to track")
        n = self.tracked
        return self._tracker.finish(self._poses, meta, n)


class _Tracker:
    """The tracks as they grow, one view at a time."""

    def __init__(self, frames: Sequence[Frame], options: TrackingOptions) -> None:
        self.options = options
        first = frames[0]
        self.stereo = isinstance(first, tuple) and first[1] is not None
        self.first_shape = grey(first[0] if isinstance(first, tuple) else first).shape
        self.report = TrackingReport()
        self.cache: dict[int, np.ndarray] = {}
        self.features: dict[int, OrbFeatures] = {}
        self.points: list[dict[int, np.ndarray]] = []
        self.right_candidates: list[dict[int, np.ndarray]] = []
        self.outliers: set[int] = set()
        self.straddling: set[int] = set()  # tracks whose NCC fell below track_min_ncc
        self.first_pts = np.zeros((0, 2))
        self.templates: Templates | None = None
        self.warps: dict[int, np.ndarray] = {}  # per view, the affine warp of each alive track
        self.warp_ids: dict[int, np.ndarray] = {}  # ... and the tracks' indices (sorted)
        self.projective: dict[int, np.ndarray] = {}  # per view, the warps' projective parts
        self.grow(frames)

    def grow(self, frames: Sequence[Frame]) -> None:
        """Room for every view of ``frames`` (the earlier views' state kept)."""
        self.frames = frames
        for i in range(len(self.points), len(frames)):
            self.report.views.append(ViewStats(view=i))
            self.points.append({})
            self.right_candidates.append({})

    def orb(self, i: int, image: np.ndarray) -> OrbFeatures | None:
        """View ``i``'s ORB features (computed once), when the options predict motion."""
        if not self.options.predict:
            return None
        if i not in self.features:
            self.features[i] = orb_features(image)
        return self.features[i]

    def load(self, i: int) -> tuple[np.ndarray, np.ndarray | None]:
        """View ``i``'s grey images (left, right or ``None``), checked against view 0's."""
        item = self.frames[i]
        left, right = item if isinstance(item, tuple) else (item, None)
        left = grey(left)
        if left.shape != self.first_shape:
            size = left.shape[::-1]
            raise TrackingError(f"view {i + 1}: image size {size} differs from view 1's")
        if (right is not None) != self.stereo:
            raise TrackingError(f"view {i + 1}: a stereo sequence needs a right image in each view")
        if len(self.cache) >= CACHED_IMAGES:
            self.cache.pop(next(iter(self.cache)))
        self.cache[i] = left
        return left, None if right is None else grey(right)

    def track(self, view: int, parent: int) -> None:
        """Detect (the first view) or follow the tracks from ``parent`` into ``view``."""
        cv2.setRNGSeed(self.options.seed + view)  # RANSAC: the same answer in any thread
        stats = self.report.views[view]
        image, right = self.load(view)
        if parent < 0:
            ids, pts = self._detect(view, image)
        else:
            ids, pts = self._follow(view, parent, image, stats)
        stats.alive = len(ids)
        self.warp_ids[view] = ids
        self.points[view] = {int(j): p for j, p in zip(ids, pts, strict=True)}
        if right is not None:
            self.right_candidates[view] = stereo_candidates(
                image, right, ids, pts, self.options, stats, self.orb(view, image)
            )

    def _detect(self, view: int, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The first view's corners that have a template: every track starts here."""
        first_pts = detect_corners(image, self.options).astype(np.float64)
        if len(first_pts):
            first_pts = first_pts[make_templates(image, first_pts).valid]
        if len(first_pts) == 0:
            raise TrackingError("no corners detected in the first view")
        self.first_pts = first_pts
        self.templates = make_templates(image, first_pts)
        self.report.detected = len(first_pts)
        ids = np.arange(len(first_pts))
        self.warps[view] = np.tile(np.eye(2), (len(ids), 1, 1))
        self.projective[view] = np.zeros((len(ids), 2))
        return ids, first_pts

    def _follow(
        self, view: int, parent: int, image: np.ndarray, stats: ViewStats
    ) -> tuple[np.ndarray, np.ndarray]:
        """The parent's alive tracks predicted, refined against the first view's patches
        (aligned again with their planes' projective part, :mod:`tracking.projective`),
        and tested against the first view's epipolar geometry."""
        assert self.templates is not None
        options, points = self.options, self.points
        prev = self.cache[parent] if parent in self.cache else self.load(parent)[0]
        ids = np.array(sorted(points[parent]), dtype=int)
        prev_pts = np.array([points[parent][j] for j in ids]).reshape(-1, 2)
        stats.parent = parent
        stats.entering = len(ids)
        pred = predict_motion(
            prev, image, prev_pts, options, self.orb(parent, prev), self.orb(view, image)
        )
        stats.prediction_inliers = pred.inliers
        at = np.searchsorted(self.warp_ids[parent], ids)
        A_parent, q_parent = self.warps[parent][at], self.projective[parent][at]
        pts, A, q, ncc, stats.retried, stats.recovered = refine_tracks(
            self.templates, ids, image, prev_pts, A_parent, pred, options.min_ncc, q_parent
        )
        if options.planes_from_tracks:  # positions only: the tracks kept are decided below
            pts, A, q, _, _ = refit_projective(
                self.templates, ids, image, self.first_pts[ids], pts, A, q, ncc, options.min_ncc
            )
        good = ncc >= options.min_ncc
        stats.lost_affine = int((~good).sum())
        self.straddling.update(ids[good & (ncc < options.track_min_ncc)].tolist())
        ids, pts, A, q = ids[good], pts[good], A[good], q[good]
        inl, _ = epipolar_inliers(self.first_pts[ids], pts, options.epipolar_max_px)
        self.warps[view], self.projective[view] = A[inl], q[inl]
        stats.rejected_epipolar = int((~inl).sum())
        self.outliers.update(ids[~inl].tolist())
        return ids[inl], pts[inl]

    def finish(
        self,
        tcp_poses: Sequence[list[float] | None],
        meta: dict[str, Any] | None,
        n_views: int | None = None,
    ) -> tuple[Observations, TrackingReport]:
        """Outlier tracks removed from every view, the stereo matches filtered, the
        observations of the first ``n_views`` (default all) built; the tracks' state is
        left as it was (a copy of the report is completed)."""
        n = len(self.points) if n_views is None else n_views
        report = copy.deepcopy(self.report)
        report.views = report.views[:n]
        report.outlier_tracks = len(self.outliers)
        report.straddling_tracks = len(self.straddling - self.outliers)
        removed = self.outliers | self.straddling
        points = [{j: p for j, p in v.items() if j not in removed} for v in self.points[:n]]
        right_points = (
            stereo_filter(points, self.right_candidates[:n], self.options, report)
            if self.stereo
            else None
        )
        report.complete_tracks = len(set.intersection(*(set(v) for v in points)))
        h, w = self.first_shape
        meta = {**(meta or {}), "source": "tracking", "tracking": report.to_dict()}
        return observations_of(points, right_points, tcp_poses, (w, h), meta), report
