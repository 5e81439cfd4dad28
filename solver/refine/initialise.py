"""Initial values for the perspective refinement where seed 000's closed form refuses.

Beyond the seeds (issue 4, "Real data"). The affine factorization needs a
3-D scene; a dot grid or a checkerboard is planar and seed 000 refuses it
(``planar_scene``). This module starts from the other end, a nominal pinhole
camera, and uses only two-view geometry and the known robot motions:

1. for each candidate focal length (a grid of nominal values, principal point
   at the image centre, no distortion), the relative rotation of the camera
   between view pairs: by decomposing the inter-image homography (planar
   scenes) or from the essential matrix (3-D scenes);
2. the rotation-only hand-eye solve: camera motions are the robot motions
   conjugated by the hand-eye rotation, ``R_A = R_camera_tcp R_B
   R_camera_tcp^T``, so their rotation axes satisfy ``a_A = R_camera_tcp a_B``
   (the rotation part of the classical ``AX = XB`` solution), solved by
   ``Rotation.align_vectors``;
3. the hand-eye translation and the scene points jointly by linear least
   squares (each observation's ray constraint is linear in both once the
   rotation and the robot poses are known), the points eliminated by a Schur
   complement per point;
4. the candidate that reprojects best is the initial value; the bundle
   adjustment (:mod:`solver.refine.optimiser`) takes it from there.

Frames: ``T_base_tcp`` (reported robot pose), ``T_camera_tcp`` (maps TCP
coordinates to camera ones), scene points in the base frame; the camera
motion between views ``i`` and ``j`` is ``A_ij = T_camera_tcp B_ij
T_camera_tcp^-1`` with ``B_ij = T_j^-1 T_i`` (docs/seed_notes.md's ``B_1i``
generalised to any pair). Pure functions of arrays (OpenCV for the
two-view estimators).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from solver.affine import thresholds as th
from solver.camera_model import camera_matrix, full_dist, project
from solver.refine import thresholds as rth


@dataclass(frozen=True)
class TrackedPoints:
    """Flattened image observations: ``uv[l]`` is point ``point[l]`` seen in view ``view[l]``."""

    uv: np.ndarray  # (m, 2)
    view: np.ndarray  # (m,) int
    point: np.ndarray  # (m,) int
    n_points: int


@dataclass
class Initialisation:
    """A starting point for the bundle adjustment, or the reason there is none."""

    verdict: str
    K: np.ndarray | None = None
    R_camera_tcp: np.ndarray | None = None
    t_camera_tcp: np.ndarray | None = None
    points_base: np.ndarray | None = None  # (k, 3)
    diagnostics: dict[str, Any] = field(default_factory=dict)


START_SUBSET_TRACKS = 200
"""The general initialisation chooses its start (the focal length from the grid, the
hand-eye rotation) from at most this many tracks spread over the image
(:func:`start_subset`); the chosen start's translation and points are then solved
from every track. The start only changes where the refinement begins, not its
minimum: at 50 x 2000 the focal grid over all the tracks cost about 1.2 s CPU, most
of the start (issue 14, bench/refine_speed.py); problems with no more tracks than
this keep the start from all of them."""


# --------------------------------------------------------------------------- linear pieces


def normalised_rays(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """Undistorted normalised image coordinates ``(m, 2)`` (``x/z, y/z``)."""
    d = full_dist(dist)
    if not np.any(d):
        Kinv = np.linalg.inv(K)
        h = np.column_stack([uv, np.ones(len(uv))]) @ Kinv.T
        return h[:, :2] / h[:, 2:]
    pts = cv2.undistortPoints(np.ascontiguousarray(uv, dtype=float).reshape(-1, 1, 2), K, d)
    return pts.reshape(-1, 2)


def collapsed_view(uv: np.ndarray) -> dict[str, Any] | None:
    """Why one view's image points ``(c, 2)`` carry no geometry, or ``None``.

    A view whose (two or more) points all sit within ``MIN_VIEW_SPREAD_PX`` of
    their centroid (RMS) sees every scene point along one ray: a tracker fault,
    not a scene. No camera explains it, and OpenCV's two-view estimators
    assert on it; such a view is excluded, with this as the reason.
    """
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if len(uv) < 2:
        return None
    spread = float(np.sqrt(np.mean(np.sum((uv - uv.mean(axis=0)) ** 2, axis=1))))
    if spread >= rth.MIN_VIEW_SPREAD_PX:
        return None
    return {
        "reason": "collapsed_view: all points within "
        f"{rth.MIN_VIEW_SPREAD_PX:g} px (RMS) of one pixel",
        "spread_px": spread,
        "points": len(uv),
    }


def _ray_rows(xy: np.ndarray) -> np.ndarray:
    """The two rows ``a`` of each observation's constraint ``a . x_camera = 0``:
    ``x_n e3 - e1`` and ``y_n e3 - e2`` (from ``x_n = x/z``, ``y_n = y/z``); ``(m, 2, 3)``."""
    m = len(xy)
    a = np.zeros((m, 2, 3))
    a[:, 0, 0] = -1.0
    a[:, 1, 1] = -1.0
    a[:, 0, 2] = xy[:, 0]
    a[:, 1, 2] = xy[:, 1]
    return a


def triangulate(
    tracked: TrackedPoints, K: np.ndarray, dist: np.ndarray | None, T_camera_base: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Linear multi-view triangulation with known cameras: points ``(k, 3)`` in the
    base frame and a mask of the points seen in at least two views."""
    xy = normalised_rays(tracked.uv, K, dist)
    a = _ray_rows(xy)
    R = T_camera_base[tracked.view, :3, :3]
    t = T_camera_base[tracked.view, :3, 3]
    A = a @ R  # (m, 2, 3): a . (R X + t) = 0
    b = -np.einsum("lab,lb->la", a, t)
    N = np.zeros((tracked.n_points, 3, 3))
    rhs = np.zeros((tracked.n_points, 3))
    np.add.at(N, tracked.point, np.einsum("lai,laj->lij", A, A))
    np.add.at(rhs, tracked.point, np.einsum("lai,la->li", A, b))
    counts = np.bincount(tracked.point, minlength=tracked.n_points)
    ok = (counts >= 2) & (np.abs(np.linalg.det(N)) > 1e-30)
    X = np.full((tracked.n_points, 3), np.nan)
    X[ok] = np.linalg.solve(N[ok], rhs[ok][..., None])[..., 0]
    return X, ok


def translation_and_points(
    tracked: TrackedPoints, K: np.ndarray, R_camera_tcp: np.ndarray, T_base_tcp: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Hand-eye translation and scene points by linear least squares.

    With ``x_camera = R_camera_tcp (R_tb_i X + t_tb_i) + t`` each ray row
    ``a . x_camera = 0`` is linear in ``X`` and ``t``. The points are eliminated
    point by point (Schur complement), ``t`` solved from the reduced 3x3
    system, then every point back-substituted. Returns ``t``, the points
    ``(k, 3)`` (base frame; NaN for a point seen in fewer than two views) and
    the reduced system's condition number (all NaN and an infinite condition
    when the reduced system is singular: no view pair constrains ``t``).
    """
    T_tcp_base = np.linalg.inv(T_base_tcp)
    M = R_camera_tcp @ T_tcp_base[:, :3, :3]  # (n, 3, 3)
    c = T_tcp_base[:, :3, 3] @ R_camera_tcp.T  # (n, 3)
    k = tracked.n_points
    # only points seen in two views or more carry information on t
    use = np.bincount(tracked.point, minlength=k)[tracked.point] >= 2
    p, view = tracked.point[use], tracked.view[use]
    x, y = normalised_rays(tracked.uv[use], K).T
    # the ray rows a_0 = (-1, 0, x), a_1 = (0, -1, y) (:func:`_ray_rows`) times the view's
    # M (the coefficients of X) and c (beta = -a . c), row by row
    Mv, cv = M[view], c[view]
    A0 = x[:, None] * Mv[:, 2] - Mv[:, 0]
    A1 = y[:, None] * Mv[:, 2] - Mv[:, 1]
    beta0, beta1 = cv[:, 0] - x * cv[:, 2], cv[:, 1] - y * cv[:, 2]
    # per observation A^T A, A^T B (B = the ray rows, the coefficients of t), A^T beta;
    # summed per point by one sparse product
    m = len(p)
    terms = np.empty((m, 21))
    AtA, AtB = terms[:, :9].reshape(m, 3, 3), terms[:, 9:18].reshape(m, 3, 3)
    np.multiply(A0[:, :, None], A0[:, None, :], out=AtA)
    AtA += A1[:, :, None] * A1[:, None, :]
    AtB[:, :, 0], AtB[:, :, 1] = -A0, -A1
    AtB[:, :, 2] = A0 * x[:, None] + A1 * y[:, None]
    terms[:, 18:] = A0 * beta0[:, None] + A1 * beta1[:, None]
    sums = sp.csr_matrix((np.ones(m), (p, np.arange(m))), shape=(k, m)) @ terms
    N_pp, N_pt, b_p = sums[:, :9].reshape(k, 3, 3), sums[:, 9:18].reshape(k, 3, 3), sums[:, 18:]
    # B^T B and B^T beta over every row
    N_tt = np.array([[m, 0.0, -x.sum()], [0.0, m, -y.sum()], [-x.sum(), -y.sum(), x @ x + y @ y]])
    b_t = np.array([-beta0.sum(), -beta1.sum(), x @ beta0 + y @ beta1])
    ok = np.abs(np.linalg.det(N_pp)) > 1e-30
    N_pp_inv = np.zeros_like(N_pp)
    N_pp_inv[ok] = np.linalg.inv(N_pp[ok])
    S = N_tt - np.einsum("kai,kab,kbj->ij", N_pt, N_pp_inv, N_pt)
    rhs = b_t - np.einsum("kai,kab,kb->i", N_pt, N_pp_inv, b_p)
    if not np.all(np.isfinite(S)) or not np.all(np.isfinite(rhs)):
        return np.full(3, np.nan), np.full((k, 3), np.nan), float("inf")
    try:
        t = np.linalg.solve(S, rhs)
    except np.linalg.LinAlgError:  # no view pair constrains the translation
        return np.full(3, np.nan), np.full((k, 3), np.nan), float("inf")
    X = np.matmul(N_pp_inv, (b_p - N_pt @ t)[:, :, None])[..., 0]
    X[~ok] = np.nan
    return t, X, float(np.linalg.cond(S))


def hand_eye_rotation(R_camera_motions: np.ndarray, R_tcp_motions: np.ndarray) -> np.ndarray:
    """Rotation-only hand-eye solve: ``R_A = R_camera_tcp R_B R_camera_tcp^T`` for ``R_camera_tcp``.

    The rotation vectors of conjugate rotations are related by
    ``v_A = R_camera_tcp v_B`` (the rotation part of ``AX = XB``); their
    angle-weighted alignment is ``Rotation.align_vectors``.
    """
    v_A = Rotation.from_matrix(R_camera_motions).as_rotvec()
    v_B = Rotation.from_matrix(R_tcp_motions).as_rotvec()
    R, _ = Rotation.align_vectors(v_A, v_B)
    return R.as_matrix()


# --------------------------------------------------------------------------- two-view geometry


@dataclass(frozen=True)
class ViewPair:
    """Two views with enough common points; what is known of the pair."""

    i: int
    j: int
    uv_i: np.ndarray  # (c, 2) common points
    uv_j: np.ndarray
    R_tcp_motion: np.ndarray  # B_ij rotation: TCP coordinates of view i -> view j
    homography: np.ndarray | None  # when the pair sees a plane
    homography_rms_px: float
    rows_i: np.ndarray | None = None  # the common points' observation rows (view_pairs' input)
    rows_j: np.ndarray | None = None


def view_pairs(
    tracked: TrackedPoints,
    T_base_tcp: np.ndarray,
    image_size: tuple[int, int],
    max_pairs_per_view: int = 4,
) -> list[ViewPair]:
    """Pairs of views with at least 8 common points and a robot rotation of at
    least ``MIN_PAIR_ROTATION_DEG``; each view paired with its nearest
    ``max_pairs_per_view`` neighbours in view order."""
    n = len(T_base_tcp)
    # row of each (view, point) observation, -1 where the view does not see the point
    row = np.full((n, tracked.n_points), -1)
    row[tracked.view, tracked.point] = np.arange(len(tracked.view))
    diag = float(np.hypot(*image_size))
    pairs = []
    for i in range(n):
        for j in range(i + 1, min(n, i + 1 + max_pairs_per_view)):
            common = np.flatnonzero((row[i] >= 0) & (row[j] >= 0))  # in point order
            if len(common) < 8:
                continue
            B = np.linalg.inv(T_base_tcp[j]) @ T_base_tcp[i]
            angle = np.degrees(Rotation.from_matrix(B[:3, :3]).magnitude())
            if angle < rth.MIN_PAIR_ROTATION_DEG:
                continue
            rows_i, rows_j = row[i, common], row[j, common]
            uv_i, uv_j = tracked.uv[rows_i], tracked.uv[rows_j]
            H = _homography(uv_i, uv_j)
            rms = float("inf")
            if H is not None:
                h = np.column_stack([uv_i, np.ones(len(uv_i))]) @ H.T
                rms = float(np.sqrt(np.mean(np.sum((h[:, :2] / h[:, 2:] - uv_j) ** 2, axis=1))))
            planar = rms < rth.PLANAR_HOMOGRAPHY_RMS_FRACTION * diag
            H_planar = H if planar else None
            pairs.append(ViewPair(i, j, uv_i, uv_j, B[:3, :3], H_planar, rms, rows_i, rows_j))
    return pairs


def _homography(uv_i: np.ndarray, uv_j: np.ndarray) -> np.ndarray | None:
    """Least-squares homography ``uv_i -> uv_j``; ``None`` where OpenCV has none
    (degenerate points: coincident or collinear ones make its solver assert)."""
    try:
        H, _ = cv2.findHomography(uv_i, uv_j, 0)
    except cv2.error:
        return None
    if H is None or H.shape != (3, 3) or not np.all(np.isfinite(H)):
        return None
    return H


def camera_rotation_candidates(
    pair: ViewPair, K: np.ndarray, rays: np.ndarray | None = None
) -> list[np.ndarray]:
    """Physically possible rotations of the camera from view ``i`` to view ``j``.

    Planar pair: the decompositions of ``H = K (R + t n^T / d) K^-1`` that keep
    the points in front of both cameras (up to two). 3-D pair: the rotation of
    the essential matrix that passes the cheirality test. No candidate (an
    empty list) where OpenCV's estimators fail on degenerate points: e.g. a
    view whose points all sit at one pixel makes ``findEssentialMat``'s
    polynomial solver assert (``solvePoly``), which raises ``cv2.error``.
    ``rays``: :func:`normalised_rays` of every observation the pair's rows index
    (computed once per ``K`` for all pairs; the same values as per pair).
    """
    try:
        return _rotation_candidates(pair, K, rays)
    except cv2.error:
        return []


def _pair_rays(pair: ViewPair, K: np.ndarray, rays: np.ndarray | None):
    if rays is None or pair.rows_i is None or pair.rows_j is None:
        return normalised_rays(pair.uv_i, K), normalised_rays(pair.uv_j, K)
    return rays[pair.rows_i], rays[pair.rows_j]


def _rotation_candidates(
    pair: ViewPair, K: np.ndarray, rays: np.ndarray | None
) -> list[np.ndarray]:
    xi, xj = _pair_rays(pair, K, rays)
    if pair.homography is not None:
        _, Rs, _, normals = cv2.decomposeHomographyMat(pair.homography, K)
        xi = xi.reshape(-1, 1, 2).astype(np.float32)
        xj = xj.reshape(-1, 1, 2).astype(np.float32)
        keep = cv2.filterHomographyDecompByVisibleRefpoints(Rs, normals, xi, xj)
        idx = range(len(Rs)) if keep is None else [int(k) for k in np.ravel(keep)]
        return [np.asarray(Rs[k]) for k in idx]
    thresh = 2.0 / K[0, 0]
    E, mask = cv2.findEssentialMat(xi, xj, np.eye(3), cv2.RANSAC, 0.999, thresh)
    if E is None or E.shape != (3, 3):
        return []
    _, R, _, _ = cv2.recoverPose(E, xi, xj, np.eye(3), mask=mask)
    R = np.asarray(R)
    return [R] if np.all(np.isfinite(R)) else []


def _choose_rotations(
    candidates: list[list[np.ndarray]], R_tcp: list[np.ndarray]
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Pick one candidate per pair and the hand-eye rotation consistent with them.

    Start from the candidate whose angle matches the robot's (conjugate rotations
    have equal angles), solve the hand-eye rotation, re-pick each pair's
    candidate nearest to ``R_camera_tcp R_B R_camera_tcp^T``, and repeat.
    """
    flat = np.concatenate([np.asarray(c) for c in candidates])  # every candidate, (N, 3, 3)
    starts = np.cumsum([0] + [len(c) for c in candidates])
    owner = np.repeat(np.arange(len(candidates)), np.diff(starts))
    RB = np.stack(R_tcp)
    angle_B = Rotation.from_matrix(RB).magnitude()
    pick = _first_minimum(np.abs(Rotation.from_matrix(flat).magnitude() - angle_B[owner]), starts)
    R_ct = hand_eye_rotation(flat[pick], RB)
    for _ in range(3):
        predicted = R_ct @ RB @ R_ct.T
        off = Rotation.from_matrix(flat @ predicted[owner].transpose(0, 2, 1)).magnitude()
        pick = _first_minimum(off, starts)
        R_ct = hand_eye_rotation(flat[pick], RB)
    chosen = list(flat[pick])
    return R_ct, chosen


def _first_minimum(values: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per segment ``starts[i]:starts[i + 1]`` of ``values``, the index of its first
    smallest entry (the choice of Python's ``min``)."""
    return np.array([a + int(np.argmin(values[a:b])) for a, b in itertools.pairwise(starts)])


# --------------------------------------------------------------------------- the initialisation


def reprojection_errors(
    tracked: TrackedPoints,
    K: np.ndarray,
    T_camera_base: np.ndarray,
    points_base: np.ndarray,
    dist: np.ndarray | None = None,
) -> np.ndarray:
    """Reprojection error (px) of every observation; ``inf`` behind the camera."""
    R = T_camera_base[tracked.view, :3, :3]
    t = T_camera_base[tracked.view, :3, 3]
    x_cam = np.matmul(R, points_base[tracked.point][:, :, None])[..., 0] + t
    err = np.full(len(x_cam), np.inf)
    front = x_cam[:, 2] > 0
    if front.any():
        uv = project(x_cam[front], K, dist)
        err[front] = np.linalg.norm(uv - tracked.uv[front], axis=1)
    return err


def camera_poses(T_base_tcp: np.ndarray, T_camera_tcp: np.ndarray) -> np.ndarray:
    """``T_camera_base`` of every view, ``(n, 4, 4)``."""
    return T_camera_tcp @ np.linalg.inv(T_base_tcp)


def initialise_with_K(
    tracked: TrackedPoints, T_base_tcp: np.ndarray, K: np.ndarray, pairs: list[ViewPair]
) -> Initialisation:
    """Steps 1-3 for one nominal ``K``; ``diagnostics['median_reprojection_px']`` scores it."""
    ini = _rotation_with_K(tracked, T_base_tcp, K, pairs)
    if ini.verdict != "ok":
        return ini
    assert ini.R_camera_tcp is not None
    return _translation_and_points_with_K(tracked, T_base_tcp, K, ini.R_camera_tcp, ini.diagnostics)


def _rotation_with_K(
    tracked: TrackedPoints, T_base_tcp: np.ndarray, K: np.ndarray, pairs: list[ViewPair]
) -> Initialisation:
    """Steps 1-2 for one nominal ``K``: the hand-eye rotation (verdict ``ok``) or why not."""
    cands, R_tcp = [], []
    rays = normalised_rays(tracked.uv, K)  # every observation's, once for all pairs
    for pair in pairs:
        c = camera_rotation_candidates(pair, K, rays)
        if c:
            cands.append(c)
            R_tcp.append(pair.R_tcp_motion)
    diag: dict[str, Any] = {
        "focal_px": float(K[0, 0]),
        "pairs_used": len(cands),
        "pairs_without_rotation": len(pairs) - len(cands),
    }
    if len(cands) < 2:
        return Initialisation("degenerate_motion", diagnostics=diag)
    axes = Rotation.from_matrix(np.stack(R_tcp)).as_rotvec()
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    spread = float(np.degrees(np.arccos(np.clip(np.abs(axes @ axes.T), 0, 1).min())))
    diag["max_axis_angle_deg"] = spread
    if spread < th.MIN_AXIS_ANGLE_DEG:
        return Initialisation("degenerate_motion", diagnostics=diag)
    R_ct, chosen = _choose_rotations(cands, R_tcp)
    RA, RB = np.stack(chosen), np.stack(R_tcp)
    resid = np.degrees(
        Rotation.from_matrix(RA @ (R_ct @ RB @ R_ct.T).transpose(0, 2, 1)).magnitude()
    )
    diag["rotation_residual_deg_median"] = float(np.median(resid))
    return Initialisation("ok", K, R_ct, diagnostics=diag)


def _translation_and_points_with_K(
    tracked: TrackedPoints,
    T_base_tcp: np.ndarray,
    K: np.ndarray,
    R_ct: np.ndarray,
    diagnostics: dict[str, Any],
) -> Initialisation:
    """Step 3 for one nominal ``K`` and its hand-eye rotation, and the score."""
    diag = dict(diagnostics)
    t, X, cond = translation_and_points(tracked, K, R_ct, T_base_tcp)
    diag["translation_condition"] = cond
    if not np.all(np.isfinite(t)):
        return Initialisation("degenerate_motion", diagnostics=diag)
    T_ct = np.eye(4)
    T_ct[:3, :3], T_ct[:3, 3] = R_ct, t
    err = reprojection_errors(tracked, K, camera_poses(T_base_tcp, T_ct), X)
    diag["median_reprojection_px"] = float(np.median(err))
    diag["in_front_fraction"] = float(np.mean(np.isfinite(err)))
    return Initialisation("ok", K, R_ct, t, X, diag)


def start_subset(tracked: TrackedPoints, image_size: tuple[int, int]) -> TrackedPoints:
    """The observations of at most ``START_SUBSET_TRACKS`` tracks, spread over the image,
    for the choice of the start (all of ``tracked`` when it has no more).

    The tracks seen in two views or more are binned by their mean image position on a
    ``g x g`` grid (``g = ceil(sqrt(START_SUBSET_TRACKS))``); from each occupied cell the
    track seen most often (the first such), then, to make up the number, the others
    evenly in track order. Deterministic."""
    counts = np.bincount(tracked.point, minlength=tracked.n_points)
    eligible = np.flatnonzero(counts >= 2)
    n = START_SUBSET_TRACKS
    if len(eligible) <= n:
        return tracked
    mean_uv = (
        np.column_stack(
            [np.bincount(tracked.point, tracked.uv[:, a], tracked.n_points) for a in (0, 1)]
        )[eligible]
        / counts[eligible, None]
    )
    g = int(np.ceil(np.sqrt(n)))
    cell_xy = np.clip((mean_uv / np.asarray(image_size, float) * g).astype(int), 0, g - 1)
    cell = cell_xy[:, 1] * g + cell_xy[:, 0]
    order = np.lexsort((np.arange(len(eligible)), -counts[eligible], cell))  # by cell, most seen
    first = order[np.r_[True, np.diff(cell[order]) != 0]]
    chosen = np.sort(first)[:n]
    if len(chosen) < n:
        rest = np.setdiff1d(np.arange(len(eligible)), chosen)
        pick = np.linspace(0, len(rest) - 1, n - len(chosen)).round().astype(int)
        chosen = np.sort(np.concatenate([chosen, rest[pick]]))
    keep = np.zeros(tracked.n_points, bool)
    keep[eligible[chosen]] = True
    rows = keep[tracked.point]
    return TrackedPoints(
        tracked.uv[rows], tracked.view[rows], tracked.point[rows], tracked.n_points
    )


def initialise(
    tracked: TrackedPoints,
    T_base_tcp: np.ndarray,
    image_size: tuple[int, int],
    focal_px: float | None = None,
    K: np.ndarray | None = None,
) -> Initialisation:
    """The general initialisation (module text): the best of a grid of nominal
    focal lengths; or ``focal_px`` alone when it is known; or a known camera
    matrix ``K`` (e.g. seed 001's closed form for a stereo rig). Collapsed
    views (:func:`collapsed_view`) are left out, listed in
    ``diagnostics['excluded_views']``; the rest decide."""
    w, h = image_size
    excluded = []
    for i in range(len(T_base_tcp)):
        why = collapsed_view(tracked.uv[tracked.view == i])
        if why is not None:
            excluded.append({"view": i, **why})
    if excluded:
        keep = ~np.isin(tracked.view, [e["view"] for e in excluded])
        tracked = TrackedPoints(
            tracked.uv[keep], tracked.view[keep], tracked.point[keep], tracked.n_points
        )
    full, tracked = tracked, start_subset(tracked, image_size)
    pairs = view_pairs(tracked, T_base_tcp, image_size)
    planar = sum(p.homography is not None for p in pairs)
    diag: dict[str, Any] = {
        "method": "two_view_rotations",
        "pairs": len(pairs),
        "planar_pairs": planar,
        "excluded_views": excluded,
        "tracks_used": len(np.unique(tracked.point)),
    }
    if len(pairs) < 2:
        return Initialisation("degenerate_motion", diagnostics=diag)
    if K is not None:
        cameras = [np.asarray(K, dtype=float)]
    else:
        focals = [focal_px] if focal_px else [g * w for g in rth.NOMINAL_FOCAL_GRID]
        cameras = [camera_matrix(f, f, (w - 1) / 2.0, (h - 1) / 2.0) for f in focals]
    tried = []
    best: Initialisation | None = None
    for K_try in cameras:
        cand = initialise_with_K(tracked, T_base_tcp, K_try, pairs)
        score = cand.diagnostics.get("median_reprojection_px", float("inf"))
        tried.append({"focal_px": float(K_try[0, 0]), "median_reprojection_px": score})
        if cand.verdict == "ok" and (
            best is None or score < best.diagnostics["median_reprojection_px"]
        ):
            best = cand
    diag["candidates"] = tried
    if best is None:
        return Initialisation("degenerate_motion", diagnostics=diag)
    if tracked is not full:  # the chosen camera's translation and every track's point
        assert best.K is not None and best.R_camera_tcp is not None
        best = _translation_and_points_with_K(
            full, T_base_tcp, best.K, best.R_camera_tcp, best.diagnostics
        )
        if best.verdict != "ok":
            diag.update(best.diagnostics)
            return Initialisation(best.verdict, diagnostics=diag)
    diag.update(best.diagnostics)
    best.diagnostics = diag
    if not best.diagnostics["median_reprojection_px"] < rth.MAX_INIT_RMS_PX:
        best.verdict = "not_converged"
    return best
