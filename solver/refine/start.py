"""Initial values of the refinement, from the closed forms.

A mono rig: seed 000's affine closed form (:mod:`solver.affine`), or
:mod:`solver.refine.initialise` where it refuses (planar scenes). A stereo rig
on a robot: seed 001's ``K`` and ``K'`` (:mod:`solver.stereo`), then each
camera's hand-eye transform by :func:`solver.refine.initialise.initialise`.
A known camera (an OAK's factory calibration, :class:`solver.factory_prior.FactoryRig`)
replaces the closed form's ``K`` (and ``T_right_left``): :func:`initial_state_factory`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from solver.affine import AffineSolution, Eq10Form, solve_affine_arrays
from solver.camera_model import camera_matrix
from solver.documents.observations import Observations, View, complete_tracks
from solver.factory_prior import FactoryRig
from solver.refine.initialise import (
    TrackedPoints,
    camera_poses,
    initialise,
    triangulate,
)
from solver.refine.model import BAState, CameraState, Observed, Problem
from solver.stereo import solve_stereo

CLOSED_FORM_RADIUS_FRACTION = 0.2
CLOSED_FORM_MIN_TRACKS = 20
"""The closed forms the refinement starts from (seed 000's affine camera, seed 001's
stereo one) get the tracks whose first point lies within this fraction of the image
width of its centre (when at least :data:`CLOSED_FORM_MIN_TRACKS` do; else all): the
affine camera models a small central scene (docs/seed_notes.md), and neither models
lens distortion, which grows towards the corners. The routine tracks the central
90 % of the image (service.routine.SCENE_ROI_FRACTION); from all its tracks the
affine start left the refinement at 30 px RMS after 200 evaluations (simulated cell,
seed 11), and the stereo closed form found focal lengths of 540 and 420 px for 880
(stereo cell, seed 15, the table's plane dominating); from the central ones both
converge."""


def _central_ids(views: list[View] | tuple[View, ...], image_size: tuple[int, int]) -> set[str]:
    """The tracks whose first point (left camera) is central (see above); all when too few."""
    w, h = image_size
    first: dict[str, tuple[float, float]] = {}
    for view in views:
        for tid, uv in view.points.items():
            first.setdefault(tid, uv)
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    central = {
        t for t, uv in first.items()
        if np.hypot(*(np.asarray(uv) - centre)) <= CLOSED_FORM_RADIUS_FRACTION * w
    }  # fmt: skip
    return central if len(central) >= CLOSED_FORM_MIN_TRACKS else set(first)


def _central_tracks(
    ids: list[str], uv: np.ndarray, views: list[View], image_size: tuple[int, int]
) -> tuple[list[str], np.ndarray]:
    """Of the complete tracks ``ids``, ``uv`` ``(views, n, 2)``, the central ones."""
    central = _central_ids(views, image_size)
    keep = np.array([t in central for t in ids], bool)
    if not keep.any():
        return ids, uv
    return [t for t, k in zip(ids, keep, strict=True) if k], uv[:, keep]


def _central_observations(obs: Observations) -> Observations:
    """``obs`` with the central tracks only (both cameras)."""
    central = _central_ids(obs.views, obs.image_size)

    def keep(points: dict[str, tuple[float, float]] | None):
        return None if points is None else {t: p for t, p in points.items() if t in central}

    views = tuple(View(v.tcp_pose, keep(v.points) or {}, keep(v.points_right)) for v in obs.views)
    return dataclasses.replace(obs, views=views)


def tracked_points(obs: Observed, n_points: int) -> TrackedPoints:
    return TrackedPoints(obs.uv, obs.view, obs.point, n_points)


def initial_from_affine(
    sol: AffineSolution,
    complete_ids: list[str],
    problem: Problem,
    image_size: tuple[int, int],
    depth_m: float,
    reference_view: int = 0,
) -> BAState:
    """Initial values from seed 000's closed form (docs/seed_notes.md, "Refinement").

    ``R_camera_tcp`` from the affine solve; ``fx, fy`` the affine magnifications
    times an assumed depth; the principal point at the image centre;
    ``t_camera_tcp`` puts the image of the TCP origin where the affine model
    has it (``n = A t_xy + c``) at the assumed mean depth; the points of the
    affine reconstruction, the other tracks triangulated with that camera.
    ``reference_view``: the view whose TCP frame the closed form's points are
    in (its first view; not 0 when views without points were left out of it).
    """
    assert sol.A is not None and sol.R_camera_tcp is not None
    assert sol.points_tcp1 is not None and sol.n is not None and sol.inliers is not None
    w, h = image_size
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    A = sol.A
    K = camera_matrix(A[0, 0] * depth_m, A[1, 1] * depth_m, c[0], c[1])
    R = sol.R_camera_tcp
    t = np.zeros(3)
    t[:2] = np.linalg.solve(A, sol.n - c)
    t[2] = depth_m - float(np.mean(sol.points_tcp1 @ R[2]))
    T_ct = np.eye(4)
    T_ct[:3, :3], T_ct[:3, 3] = R, t
    data = problem.data
    T_camera_base = camera_poses(data.T_base_tcp, T_ct)
    X, _ = triangulate(tracked_points(data.left, data.n_points), K, None, T_camera_base)
    T_b1 = data.T_base_tcp[reference_view]
    index = {tid: j for j, tid in enumerate(problem.track_ids)}
    inlier_ids = [complete_ids[j] for j in np.flatnonzero(sol.inliers)]
    for tid, p in zip(inlier_ids, sol.points_tcp1, strict=True):
        if tid in index:
            X[index[tid]] = T_b1[:3, :3] @ p + T_b1[:3, 3]
    X[~np.isfinite(X).all(axis=1)] = np.mean(X[np.isfinite(X).all(axis=1)], axis=0)
    return BAState(CameraState(K, np.zeros(5)), R, t, points_base=X)


def initial_state(
    obs: Observations,
    problem: Problem,
    init: str,
    depth_m: float,
    eq10: Eq10Form = "substituted",
) -> tuple[BAState | None, str, dict[str, Any]]:
    """Initial values: seed 000's closed form, or :mod:`solver.refine.initialise` where it
    refuses (or when asked for); ``(state, verdict, diagnostics)``."""
    data = problem.data
    diag: dict[str, Any] = {}
    if init in ("auto", "affine"):
        # the closed form on the views that have points (excluded views have none)
        used = [i for i, v in enumerate(obs.views) if v.points]
        ids, uv = complete_tracks([obs.views[i] for i in used])
        ids, uv = _central_tracks(ids, uv, [obs.views[i] for i in used], obs.image_size)
        sol = solve_affine_arrays(uv, data.T_base_tcp[used], eq10)
        diag["affine"] = {"verdict": sol.verdict}
        if sol.verdict == "ok":
            diag["method"] = "affine"
            diag["assumed_depth_m"] = depth_m
            state = initial_from_affine(sol, ids, problem, obs.image_size, depth_m, used[0])
            return state, "ok", diag
        if init == "affine":
            diag["affine"].update(sol.diagnostics)
            return None, sol.verdict, diag
    elif init != "initialise":
        raise ValueError(f"init: expected 'auto', 'affine' or 'initialise', got {init!r}")
    ini = initialise(tracked_points(data.left, data.n_points), data.T_base_tcp, obs.image_size)
    diag["method"] = "initialise"
    diag["initialise"] = ini.diagnostics
    if ini.verdict != "ok":
        return None, ini.verdict, diag
    assert ini.K is not None and ini.R_camera_tcp is not None and ini.t_camera_tcp is not None
    state = BAState(
        CameraState(ini.K, np.zeros(5)), ini.R_camera_tcp, ini.t_camera_tcp, ini.points_base
    )
    return state, "ok", diag


def initial_state_stereo(
    obs: Observations, problem: Problem, **stereo_options: Any
) -> tuple[BAState | None, str, dict[str, Any]]:
    """Initial values for a stereo rig on a robot: ``K`` and ``K'`` from seed 001's
    closed form (a nominal-focal grid where it fails), then each camera's
    hand-eye transform by :func:`solver.refine.initialise.initialise` with that ``K``;
    ``T_right_left = T_right_tcp T_left_tcp^-1``; the points from the left camera."""
    data = problem.data
    assert data.right is not None
    closed = solve_stereo(_central_observations(obs), **stereo_options)
    diag: dict[str, Any] = {"method": "stereo+initialise", "stereo": {"verdict": closed["verdict"]}}
    Ks: dict[str, np.ndarray | None] = {"left": None, "right": None}
    if closed["verdict"] == "ok":
        for cam in Ks:
            Ks[cam] = np.array(closed["intrinsics"][cam]["K"], dtype=float)
    inits = {}
    for cam, observed in (("left", data.left), ("right", data.right)):
        tracked = tracked_points(observed, data.n_points)
        ini = initialise(tracked, data.T_base_tcp, obs.image_size, K=Ks[cam])
        if ini.verdict != "ok" and Ks[cam] is not None:
            ini = initialise(tracked, data.T_base_tcp, obs.image_size)
        diag[cam] = {k: v for k, v in ini.diagnostics.items() if k != "candidates"}
        if ini.verdict != "ok":
            return None, ini.verdict, diag
        inits[cam] = ini
    L, R = inits["left"], inits["right"]
    assert L.K is not None and L.R_camera_tcp is not None and L.t_camera_tcp is not None
    assert R.K is not None and R.R_camera_tcp is not None and R.t_camera_tcp is not None
    assert L.points_base is not None
    R_rl = R.R_camera_tcp @ L.R_camera_tcp.T
    t_rl = R.t_camera_tcp - R_rl @ L.t_camera_tcp
    X = L.points_base.copy()
    bad = ~np.isfinite(X).all(axis=1)
    X[bad] = np.mean(X[~bad], axis=0)
    state = BAState(
        CameraState(L.K, np.zeros(5)),
        L.R_camera_tcp,
        L.t_camera_tcp,
        X,
        right=CameraState(R.K, np.zeros(5)),
        R_right_left=R_rl,
        t_right_left=t_rl,
    )
    return state, "ok", diag


def initial_state_factory(
    obs: Observations, problem: Problem, rig: FactoryRig
) -> tuple[BAState | None, str, dict[str, Any]]:
    """Initial values from a known camera (``rig``: the factory calibration at our image
    size): its ``K`` and distortion for each camera, each hand-eye by
    :func:`solver.refine.initialise.initialise` with that ``K``; a stereo rig's
    ``T_right_left`` the factory's and the right hand-eye ``T_right_left T_left_tcp``."""
    data = problem.data
    diag: dict[str, Any] = {"method": "factory"}
    left = rig.cameras["left"]
    ini = initialise(
        tracked_points(data.left, data.n_points), data.T_base_tcp, obs.image_size, K=left.K
    )
    diag["left"] = {k: v for k, v in ini.diagnostics.items() if k != "candidates"}
    if ini.verdict != "ok":
        return None, ini.verdict, diag
    assert ini.R_camera_tcp is not None and ini.t_camera_tcp is not None
    assert ini.points_base is not None
    X = ini.points_base.copy()
    bad = ~np.isfinite(X).all(axis=1)
    X[bad] = np.mean(X[~bad], axis=0)
    camera = CameraState(np.array(left.K, dtype=float), _dist5(left.dist))
    if data.right is None:
        return BAState(camera, ini.R_camera_tcp, ini.t_camera_tcp, X), "ok", diag
    if "right" not in rig.cameras or rig.T_right_left is None:
        return None, "missing_prior", {**diag, "missing": "the factory's right camera"}
    right = rig.cameras["right"]
    T_rl = rig.T_right_left
    state = BAState(
        camera,
        ini.R_camera_tcp,
        ini.t_camera_tcp,
        X,
        right=CameraState(np.array(right.K, dtype=float), _dist5(right.dist)),
        R_right_left=T_rl[:3, :3].copy(),
        t_right_left=T_rl[:3, 3].copy(),
    )
    return state, "ok", diag


def _dist5(dist: np.ndarray) -> np.ndarray:
    """OpenCV's first five coefficients ``k1, k2, p1, p2, k3`` (zeros where absent)."""
    out = np.zeros(5)
    d = np.asarray(dist, dtype=float).ravel()[:5]
    out[: d.size] = d
    return out
