"""Where the routine's mean fx error comes from: the tracker or the solver (issue 13)?

Two tables.

1. The routine on the simulated cell (mono, ``--views`` views), per seed: fx's
   normalised error (error / reported 1-sigma) solved, the way the routine solves,
   from (a) the tracked observations, (b) the truth's projections of the same
   tracks (the 3-D point under the first view's pixel, projected into every view),
   exact, (c) those projections plus, in each view after a track's first, that
   track's mean tracked error (the error that follows the track), and with
   ``--with-noise`` (d) the projections plus independent Gaussian noise of the
   tracked points' own RMS error. (b) is the solver's own bias at zero noise, (d)
   against (a) what the tracker adds beyond noise. Then the tracked points' mean error
   against the truth per radial ring (distance from the principal point; radial
   and tangential components, mean not median) and per view.
2. A flat textured plane seen straight on, the camera shifted parallel to it by
   sub-pixel steps (pure image translations, known exactly): the tracker's mean
   error per fractional shift, the bias of its sub-pixel interpolation.
3. With ``--fixed N``: the eye-to-hand cell (``sim?mount=fixed``), seeds
   ``--first-seed`` on, a calibration (8 views) and a verification's re-check (3 new
   views; one at a pose the calibration used is left out), all tracked as the check
   tracks them (an :class:`IncrementalTracker`), with the tracks' projective parts
   from their own planes and from the prediction's chain
   (``planes_from_tracks``, :mod:`tracking.projective`): per view, the tracked error
   against the truth in the view's six rigid-motion directions (:func:`shared_chi2`),
   median and max over the calibration's views and the new ones, and the tracking's
   CPU time.

    python bench/tracking_bias.py [--seeds 6] [--first-seed 0] [--views 8] [--skip-routine]
        [--no-distortion] [--with-noise] [--save DIR] [--fixed N]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from planner import plan  # noqa: E402
from service.calibration import (  # noqa: E402
    CalibrationSpec,
    calibrate,
    is_new_pose,
    plan_request_for,
    read_job,
)
from service.config import Device  # noqa: E402
from service.routine import SavedFrames, run_routine, scene_roi  # noqa: E402
from service.solve_progress import solve_reporting  # noqa: E402
from service.verify import DirectoryHooks, gather_and_track  # noqa: E402
from sim_backend.arm import SimArm  # noqa: E402
from sim_backend.camera import CameraTruth, SimCamera  # noqa: E402
from sim_backend.fixed_cell import FixedSimCamera  # noqa: E402
from sim_backend.render import make_canvas, render  # noqa: E402
from sim_backend.scene3d import Scene, make_facet  # noqa: E402
from solver.documents.observations import parse_observations  # noqa: E402
from tracking import IncrementalTracker, TrackingOptions, track_views  # noqa: E402
from tracking.lucas_kanade import AFFINE_HALF_WINDOW_PX  # noqa: E402

RINGS_PX = (0, 150, 300, 450, 800)
"""Radial rings (distance from the principal point, px) of the per-ring table."""


def truth_points(doc: dict[str, Any], truth: CameraTruth) -> dict[str, np.ndarray]:
    """Per track, the base-frame 3-D point under its first view's pixel."""
    points: dict[str, np.ndarray] = {}
    for view in doc["views"]:
        new = [tid for tid in view["points"] if tid not in points]
        if new:
            uv = np.array([view["points"][tid] for tid in new])
            for tid, X in zip(new, truth.scene_points(uv, view["tcp_pose"]), strict=True):
                points[tid] = X
    return points


def substituted(
    doc: dict[str, Any],
    truth: CameraTruth,
    points: dict[str, np.ndarray],
    rng: np.random.Generator | None,
    noise_px: float,
) -> dict[str, Any]:
    """``doc`` with every tracked point replaced by the truth's projection of its 3-D
    point (plus Gaussian noise of ``noise_px`` per coordinate when ``rng`` is given)."""
    out = copy.deepcopy(doc)
    for view in out["views"]:
        tids = [t for t in view["points"] if np.isfinite(points[t]).all()]
        uv = truth.project(np.array([points[t] for t in tids]), view["tcp_pose"])
        if rng is not None:
            uv = uv + rng.normal(0.0, noise_px, uv.shape)
        view["points"] = {t: [float(a), float(b)] for t, (a, b) in zip(tids, uv, strict=True)}
    return out


def track_constant(
    doc: dict[str, Any], truth: CameraTruth, points: dict[str, np.ndarray]
) -> dict[str, Any]:
    """The truth's projections (as :func:`substituted`) plus, in every view after a
    track's first, that track's mean tracked error (the part of the error that follows
    the track)."""
    out = substituted(doc, truth, points, None, 0.0)
    errors: dict[str, list[np.ndarray]] = {}
    seen: set[str] = set()
    for view, exact in zip(doc["views"], out["views"], strict=True):
        for t, uv in exact["points"].items():
            if t in seen:
                errors.setdefault(t, []).append(np.subtract(view["points"][t], uv))
        seen.update(view["points"])
    seen = set()
    for exact in out["views"]:
        for t, uv in exact["points"].items():
            if t in seen:
                exact["points"][t] = [float(a) for a in np.add(uv, np.mean(errors[t], axis=0))]
        seen.update(exact["points"])
    return out


def window_shifts(
    doc: dict[str, Any], truth: CameraTruth, points: dict[str, np.ndarray]
) -> dict[tuple[int, str], np.ndarray]:
    """Per later view of each track, where an affine fit of the true warp (first view's
    patch to this view, through the point's facet plane, with the lens) over a uniform
    21 x 21 window puts the centre, against the true projection: the centre shift of an
    affine patch model on the warp's bending."""
    g = np.arange(-AFFINE_HALF_WINDOW_PX, AFFINE_HALF_WINDOW_PX + 1, dtype=float)
    grid = np.stack([a.ravel() for a in np.meshgrid(g, g)], axis=1)
    fit = np.linalg.pinv(np.column_stack([grid, np.ones(len(grid))]))  # (3, P)
    centre = len(grid) // 2
    first: dict[str, tuple[int, np.ndarray]] = {}
    for i, view in enumerate(doc["views"]):
        for t, p in view["points"].items():
            first.setdefault(t, (i, np.asarray(p, float)))
    out = {}
    for i, view in enumerate(doc["views"]):
        for t in view["points"]:
            i0, p0 = first[t]
            if i0 == i or not np.isfinite(points[t]).all():
                continue
            origin, dirs = truth.rays_base(p0 + grid, doc["views"][i0]["tcp_pose"])
            _, hit = truth.scene.raycast(origin[None], dirs[centre : centre + 1])
            facet = truth.scene.facets[hit[0]]
            depth = ((facet.origin - origin) @ facet.normal) / (dirs @ facet.normal)
            y = truth.project(origin + depth[:, None] * dirs, view["tcp_pose"])
            out[(i, t)] = (fit @ y)[2] - y[centre]
    return out


def lens_bending(
    doc: dict[str, Any], truth: CameraTruth, points: dict[str, np.ndarray]
) -> tuple[float, float]:
    """The lens's part of :func:`window_shifts` (with the distortion less without it):
    its RMS (px) and the fx error (ppm) it alone gives on the truth's projections."""
    with_lens = window_shifts(doc, truth, points)
    without = window_shifts(doc, dataclasses.replace(truth, dist=np.zeros(5)), points)
    out = substituted(doc, truth, points, None, 0.0)
    shifts = []
    for i, view in enumerate(out["views"]):
        for t, uv in view["points"].items():
            if (i, t) in with_lens:
                d = with_lens[(i, t)] - without[(i, t)]
                shifts.append(d)
                view["points"][t] = [float(a) for a in np.add(uv, d)]
    res = solve_reporting(parse_observations(out), "auto", None)
    fx = float(res["intrinsics"]["K"][0][0]) if res.get("verdict") == "ok" else float("nan")
    rms = float(np.sqrt(np.mean(np.sum(np.array(shifts) ** 2, axis=1))))
    return rms, 1e6 * (fx / truth.K[0, 0] - 1)


def fx_norm(doc: dict[str, Any], fx_true: float) -> float:
    """fx's normalised error of the routine's solve (``auto``) of ``doc``."""
    obs = parse_observations(doc)
    res = solve_reporting(obs, "auto", None)
    if res.get("verdict") != "ok":
        return float("nan")
    intr = res["intrinsics"]
    return (float(intr["K"][0][0]) - fx_true) / float(intr["uncertainty"]["fx"])


def track_errors(doc: dict[str, Any], truth: CameraTruth, points: dict[str, np.ndarray]):
    """Tracked minus true pixels of every later view: ``(view, uv_true, error, uv_first)``
    rows (``uv_first``: the track's pixel in its first view)."""
    rows = []
    first: dict[str, np.ndarray] = {}
    for i, view in enumerate(doc["views"]):
        tids = [t for t in view["points"] if t in first and np.isfinite(points[t]).all()]
        first.update({t: np.asarray(p) for t, p in view["points"].items() if t not in first})
        if not tids:
            continue
        uv_true = truth.project(np.array([points[t] for t in tids]), view["tcp_pose"])
        err = np.array([view["points"][t] for t in tids]) - uv_true
        rows.extend((i, u, e, first[t]) for u, e, t in zip(uv_true, err, tids, strict=True))
    return rows


def motion_scale(rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> float:
    """The least-squares ``eps`` of ``error = eps (uv_true - uv_first)``: a tracker that
    over- (``eps > 0``) or under-states the image motion, in parts per million."""
    d = np.array([r[1] - r[3] for r in rows])
    e = np.array([r[2] for r in rows])
    return float(1e6 * np.sum(e * d) / np.sum(d * d))


def ring_table(rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]], c: np.ndarray) -> None:
    uv = np.array([r[1] for r in rows])
    err = np.array([r[2] for r in rows])
    d = uv - c
    r = np.linalg.norm(d, axis=1)
    radial = np.sum(err * d, axis=1) / np.maximum(r, 1e-9)
    tangential = (err[:, 1] * d[:, 0] - err[:, 0] * d[:, 1]) / np.maximum(r, 1e-9)
    print("\n| ring px | points | mean radial px (± s.e.) | mean tangential px | mean u, v px |")
    print("|---" * 5 + "|")
    for lo, hi in itertools.pairwise(RINGS_PX):
        s = (r >= lo) & (r < hi)
        if not s.any():
            continue
        se = radial[s].std() / np.sqrt(s.sum())
        mu = err[s].mean(axis=0)
        print(
            f"| {lo}-{hi} | {s.sum()} | {radial[s].mean():+.4f} (± {se:.4f}) "
            f"| {tangential[s].mean():+.4f} | {mu[0]:+.4f}, {mu[1]:+.4f} |"
        )
    views = np.array([r[0] for r in rows])
    print("\n| view | points | mean radial px | mean u, v px | RMS px |")
    print("|---" * 5 + "|")
    for v in np.unique(views):
        s = views == v
        mu = err[s].mean(axis=0)
        rms = np.sqrt(np.mean(np.sum(err[s] ** 2, axis=1)))
        print(
            f"| {v} | {s.sum()} | {radial[s].mean():+.4f} | {mu[0]:+.4f}, {mu[1]:+.4f} "
            f"| {rms:.4f} |"
        )


def routine_tables(
    seeds: range,
    n_views: int,
    save: Path | None,
    with_noise: bool,
    distortion: bool,
    with_bending: bool,
) -> None:
    lens = "" if distortion else ", no lens distortion"
    print(f"\n## The routine, mono, {n_views} views{lens}: fx / sigma from each source\n")
    print(
        "| seed | tracked | truth exact | truth + track-constant error | truth + noise "
        "| tracked RMS px per coord | motion scale ppm | lens bending px RMS / fx ppm |"
    )
    print("|---" * 8 + "|", flush=True)
    all_rows, norms = [], []
    for seed in seeds:
        arm = SimArm()
        camera = SimCamera(arm, seed=seed, dist=None if distortion else np.zeros(5))
        the_plan = plan(plan_request_for(arm, camera, n_views=n_views, seed=seed))
        with tempfile.TemporaryDirectory() as job_dir:
            out = run_routine(arm, camera, the_plan, Path(job_dir))
        truth, doc = camera.ground_truth, out.observations
        if doc is None or out.result is None or out.result.get("verdict") != "ok":
            print(f"| {seed} | verdict {out.state} | | | | | | |")
            continue
        if save is not None:
            (save / f"observations_{seed}.json").write_text(json.dumps(doc))
        points = truth_points(doc, truth)
        rows = track_errors(doc, truth, points)
        all_rows.extend(rows)
        noise = float(np.sqrt(np.mean(np.array([r[2] for r in rows]) ** 2)))
        fx_true = truth.K[0, 0]
        intr = out.result["intrinsics"]
        row = [
            (float(intr["K"][0][0]) - fx_true) / float(intr["uncertainty"]["fx"]),
            fx_norm(substituted(doc, truth, points, None, 0.0), fx_true),
            fx_norm(track_constant(doc, truth, points), fx_true),
            fx_norm(substituted(doc, truth, points, np.random.default_rng(seed), noise), fx_true)
            if with_noise
            else float("nan"),
        ]
        norms.append(row)
        bending = ""
        if with_bending and distortion:
            b_rms, b_fx = lens_bending(doc, truth, points)
            bending = f"{b_rms:.5f} / {b_fx:+.1f}"
        print(
            f"| {seed} | {row[0]:+.2f} | {row[1]:+.2f} | {row[2]:+.2f} | {row[3]:+.2f} "
            f"| {noise:.4f} "
            f"| {motion_scale(rows):+.1f} | {bending} |",
            flush=True,
        )
    if norms:
        m = np.array(norms)
        se = np.nanstd(m, axis=0) / np.sqrt(len(m))
        print(
            "| mean (± s.e.) | "
            + " | ".join(
                f"{a:+.2f} (± {b:.2f})" for a, b in zip(np.nanmean(m, axis=0), se, strict=True)
            )
            + " | | | |"
        )
    if all_rows:
        ring_table(all_rows, np.asarray(SimCamera(SimArm()).ground_truth.K[:2, 2]))


# --------------------------------------------------------------------------- flat plane

PLANE_DISTANCE_M = 0.5
PLANE_SIZE_M = 0.8
SHIFTS_PX = np.arange(8) / 8.0
"""The flat plane: 0.5 m in front of the camera, 0.8 m wide (fills the image);
image shifts of 0, 1/8, ..., 7/8 px along u and v."""


def plane_table(noise_grey: float) -> None:
    """The tracker on pure sub-pixel translations of a flat plane, no distortion."""
    K = np.array([[880.0, 0.0, 643.5], [0.0, 880.0, 396.0], [0.0, 0.0, 1.0]])
    size = (1280, 800)
    half = PLANE_SIZE_M / 2
    facet = make_facet(
        np.random.default_rng(7),
        np.array([-half, half, PLANE_DISTANCE_M]),
        np.array([PLANE_SIZE_M, 0.0, 0.0]),
        np.array([0.0, -PLANE_SIZE_M, 0.0]),
        0.001,
        1.0,
    )  # fmt: skip (its front, x cross -y, faces the camera)
    scene = Scene((facet,))
    canvas = make_canvas(K, None, size)
    rng = np.random.default_rng(0)
    frames, poses, shifts = [], [], []
    for du in SHIFTS_PX:
        for dv in (0.0, 0.5):
            T = np.eye(4)  # camera at -d * z / f: the image moves by +d px
            T[:3, 3] = [du * PLANE_DISTANCE_M / K[0, 0], dv * PLANE_DISTANCE_M / K[1, 1], 0.0]
            frames.append(render(scene, T, canvas, rng, noise_grey))
            poses.append([-T[0, 3], -T[1, 3], 0.0, 0.0, 0.0, 0.0])
            shifts.append((du, dv))
    obs, _ = track_views(frames, poses, TrackingOptions(predict=True))
    print(f"\n## Flat plane, pure image shifts, noise {noise_grey} grey\n")
    print("| shift u, v px | points | mean error u, v px | RMS px |")
    print("|---" * 4 + "|")
    first = obs.views[0].points
    for i, (du, dv) in enumerate(shifts):
        if i == 0:
            continue
        pts = obs.views[i].points
        tids = [t for t in pts if t in first]
        err = np.array([np.asarray(pts[t]) - np.asarray(first[t]) - [du, dv] for t in tids])
        rms = np.sqrt(np.mean(np.sum(err**2, axis=1)))
        mu = err.mean(axis=0)
        print(f"| {du:.3f}, {dv:.2f} | {len(tids)} | {mu[0]:+.4f}, {mu[1]:+.4f} | {rms:.4f} |")


# --------------------------------------------------------------------------- fixed cell


def fixed_truth_errors(obs: Any, poses: list[list[float]], truth: Any) -> list[Any]:
    """Per view of a fixed-camera tracking: ``(error (k, 2), d uv / d camera pose (2k, 6))``
    of the tracks against the truth (the plate's point under the first view's pixel,
    projected with the lens), ``None`` for a track's first view or a view of few tracks."""
    K, dist = truth.K, truth.dist
    first: dict[str, int] = {}
    X: dict[str, np.ndarray] = {}
    out: list[Any] = []
    for i, view in enumerate(obs.views):
        T_camera_tcp = truth.T_camera_tcp(poses[i])
        R, t = T_camera_tcp[:3, :3], T_camera_tcp[:3, 3]
        new = [tid for tid in view.points if tid not in X]
        if new:
            uv = np.array([view.points[tid] for tid in new], float).reshape(-1, 1, 2)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-14)
            ideal = cv2.undistortPoints(uv, K, dist, criteria=criteria).reshape(-1, 2)
            rays = np.column_stack([ideal, np.ones(len(ideal))]) @ R  # R^T d, TCP frame
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            hits, _ = truth.scene.raycast((-R.T @ t)[None], rays)
            X.update(zip(new, hits, strict=True))
            first.update(dict.fromkeys(new, i))
        tids = [tid for tid in view.points if first[tid] != i and np.isfinite(X[tid]).all()]
        if len(tids) < 8:
            out.append(None)
            continue
        x_camera = np.array([X[tid] for tid in tids]) @ R.T + t
        uv, jac = cv2.projectPoints(x_camera, np.zeros(3), np.zeros(3), K, dist)
        err = np.array([view.points[tid] for tid in tids]) - uv.reshape(-1, 2)
        out.append((err, jac[:, :6]))
    return out


def shared_chi2(errors: list[Any]) -> tuple[np.ndarray, float]:
    """Per view, ``e^T P e / s^2`` with ``P`` the projection on the view's six rigid-motion
    directions and ``s^2`` the pooled (median over views) variance of the error orthogonal
    to them: about 6 for errors independent from track to track (NaN: no view); and ``s``."""
    q, rest = [], []
    for x in errors:
        if x is None:
            q.append(np.nan)
            continue
        err, J = x
        r = err.ravel()
        qv = float(r @ J @ np.linalg.solve(J.T @ J, J.T @ r))
        q.append(qv)
        rest.append((float(r @ r) - qv) / (len(r) - 6))
    s2 = float(np.median(rest))
    return np.array(q) / s2, float(np.sqrt(s2))


def fixed_table(seeds: range) -> None:
    """Table 3 of the module docstring."""
    print(
        "\n## The eye-to-hand cell: shared error per view, chi2 in its 6 rigid-motion directions\n"
    )
    print(
        "| seed | q from | sigma px | calibration views median / max "
        "| new views median / max | RMS px | tracking CPU s |"
    )
    print("|---" * 7 + "|", flush=True)
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            job = Path(tmp)
            spec = CalibrationSpec(
                robot=Device("sim", f"sim?seed={seed}"),
                camera=Device("sim", f"sim?mount=fixed&seed={seed}"),
                plan={"n_views": 8},
            )
            calibrate(spec, DirectoryHooks(job, None))
            _, run_dir, _ = gather_and_track(job, "verify", 3)
            recorded, cal_plan, cal_obs = read_job(job)
            new = json.loads((run_dir / "observations.json").read_text())
            poses = [list(v.tcp_pose) for v in cal_obs.views]
            n_cal = len(poses)
            poses += [list(v["tcp_pose"]) for v in new["views"]]
            frames = [
                *SavedFrames(job, n_cal, False),
                *SavedFrames(run_dir, len(poses) - n_cal, False),
            ]
            roi = scene_roi(cal_plan, cal_obs.image_size, recorded.method)
            truth = FixedSimCamera(None, seed=seed).ground_truth
            for from_tracks in (True, False):
                t0 = time.process_time()
                tracker = IncrementalTracker(
                    TrackingOptions(roi=roi, planes_from_tracks=from_tracks)
                )
                tracker.extend(frames, poses)
                obs, _ = tracker.observations()
                cpu = time.process_time() - t0
                errors = fixed_truth_errors(obs, poses, truth)
                chi2, s = shared_chi2(errors)
                fresh = [
                    i for i in range(n_cal, len(poses)) if is_new_pose(poses[i], poses[:n_cal])
                ]
                cal, later = chi2[1:n_cal], chi2[fresh]
                rms = np.sqrt(np.mean(np.concatenate([x[0] for x in errors if x]) ** 2))
                print(
                    f"| {seed} | {'tracks' if from_tracks else 'chain'} | {s:.4f} "
                    f"| {np.nanmedian(cal):.1f} / {np.nanmax(cal):.1f} "
                    f"| {np.nanmedian(later):.1f} / {np.nanmax(later):.1f} | {rms:.4f} "
                    f"| {cpu:.1f} |",
                    flush=True,
                )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--skip-routine", action="store_true")
    ap.add_argument("--skip-plane", action="store_true")
    ap.add_argument("--save", type=Path, help="a directory for each seed's observations")
    ap.add_argument("--with-noise", action="store_true", help="also truth + Gaussian noise")
    ap.add_argument("--no-distortion", action="store_true", help="the lens without distortion")
    ap.add_argument(
        "--lens-bending", action="store_true", help="the fx error of the lens's patch bending"
    )
    ap.add_argument("--fixed", type=int, default=0, help="seeds of the eye-to-hand table")
    args = ap.parse_args()
    if args.fixed:
        fixed_table(range(args.first_seed, args.first_seed + args.fixed))
        return
    if not args.skip_plane:
        plane_table(0.0)
    if not args.skip_routine:
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        routine_tables(
            seeds, args.views, args.save, args.with_noise, not args.no_distortion,
            args.lens_bending,
        )  # fmt: skip


if __name__ == "__main__":
    main()
