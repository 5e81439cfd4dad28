"""Side by side on simulated scenes: the closed forms, the refinement, OpenCV, and the bound.

Issue 4's comparison. On seed 000's scene (a 5x4x4 cm box at 50 cm, 1500 px
pinhole camera, 132 points) and on a box 20 cm across, per trial a new scene,
hand-eye transform and noise draw:

- ``affine``: seed 000's closed form (rotation only; it has no translation);
- ``refine``: target-free bundle adjustment from it (distortion not estimated,
  the model of the bound; robot poses exact, as simulated);
- ``opencv-<m>``: ``cv2.calibrateHandEye`` by method ``m`` on ``solvePnP``
  target poses, given the scene as a known target **and the true K**;
- ``cc+opencv``: OpenCV's two stages as users run them (``calibrateCamera``,
  then the best of the five hand-eye methods by median error);
- ``target``: motioncal's known-target method (joint refinement from that);
- ``target+K``: the same given the true K (the like-for-like comparison with
  ``opencv-<m>``);
- the Cramer-Rao bound of each problem from the Fisher information at the true
  parameters (``free``: refine's; ``target``: known target, K unknown;
  ``target+K``: known target and K, the problem OpenCV-with-true-K solves),
  and each method's RMS error over its bound's RMS.

Plus a stereo rig (seed 001's scene, 20 cm baseline): seed 001's closed form
against the refinement with the robot poses; and timing. Prints tables.

    python bench/compare.py [--trials 30] [--quick]
"""

from __future__ import annotations

import argparse
import copy
import json
import resource
import subprocess
import sys
import time
import tracemalloc
import warnings
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from sim_backend.stereo_rig import seed001_scene
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.affine import solve_affine
from solver.documents.observations import parse_observations
from solver.refine import (
    BAModel,
    BAOutcome,
    BAState,
    CameraState,
    Objective,
    bundle_adjust,
    estimate_uncertainty,
    flatten_observations,
    initial_state,
    make_reference,
    pack,
    solve_refine,
)
from solver.stereo import solve_stereo
from solver.target import HAND_EYE_METHODS, opencv_baseline, solve_target, target_problem

BOX_5CM = (0.05, 0.04, 0.04)
BOX_20CM = (0.2, 0.16, 0.16)
BOX_30CM = (0.3, 0.24, 0.24)
OPENCV = [f"opencv-{m}" for m in HAND_EYE_METHODS]

Errors = dict[str, tuple[float, float, float] | None]  # method -> (rot deg, t mm, fx %)


# --------------------------------------------------------------------------- one trial


def _rot_deg(R: Any, R_true: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(np.asarray(R) @ R_true.T).magnitude()))


def _errors_of(res: dict, truth) -> tuple[float, float, float] | None:
    if res["verdict"] != "ok":
        return None
    he = res["hand_eye"]
    rot = _rot_deg(he["R_camera_tcp"], truth.R_camera_tcp)
    tr = 1000 * float(np.linalg.norm(np.array(he["t_camera_tcp"]) - truth.T_camera_tcp[:3, 3]))
    fx = 100 * abs(res["intrinsics"]["fx"] / truth.camera.K[0, 0] - 1)
    return rot, tr, fx


def truth_state(truth, track_ids: list[str]) -> BAState:
    """The true parameters, the points in the order of ``track_ids``."""
    idx = [truth.track_ids.index(t) for t in track_ids]
    return BAState(
        CameraState(truth.camera.K, np.zeros(5)),
        truth.R_camera_tcp,
        truth.T_camera_tcp[:3, 3],
        points_base=truth.points_base[idx],
    )


def bounds(obs, truth, sigma: float) -> dict[str, tuple[float, float, float]]:
    """1-sigma RMS bounds (rotation deg, translation mm, fx %) at the truth."""
    out = {}
    free = flatten_observations(obs)
    st = truth_state(truth, free.track_ids)
    tp = target_problem(obs)
    T_bt = np.eye(4)  # the bench's target frame is the base frame
    st_t = replace(st, points_base=None, T_base_target=T_bt)
    for name, problem, state in (("free", free, st), ("target", tp, st_t)):
        out[name] = _bound(problem.data, state, sigma)
    out["target+K"] = _bound_known_K(tp.data, st_t, sigma)
    return out


def _unc(data, state, sigma):
    model = BAModel()
    ref = make_reference(state, model)
    obj = Objective(data, model, ref)
    x = pack(state, obj.layout, ref)
    n = len(data.left)
    out = BAOutcome(
        state, x, obj, True, [], np.ones(n, bool), None, sigma, data, np.arange(data.n_points), None
    )
    return estimate_uncertainty(out, sigma_px=sigma)


def _bound(data, state, sigma) -> tuple[float, float, float]:
    u = _unc(data, state, sigma)
    rot = np.degrees(np.sqrt(np.trace(u.block([f"hand_eye.w{a}" for a in "xyz"]))))
    tr = 1000 * np.sqrt(np.trace(u.block([f"hand_eye.t{a}" for a in "xyz"])))
    return float(rot), float(tr), float(100 * u.std("fx") / state.camera.K[0, 0])


def _bound_known_K(data, state, sigma) -> tuple[float, float, float]:
    """Known target and K: the information of the hand-eye and target pose only."""
    u = _unc(data, state, sigma)
    H = np.linalg.inv(u.covariance) * sigma**2  # information of the non-point parameters
    keep = [i for i, n in enumerate(u.names) if n.startswith(("hand_eye", "target"))]
    cov = sigma**2 * np.linalg.inv(H[np.ix_(keep, keep)])
    names = [u.names[i] for i in keep]
    r = [names.index(f"hand_eye.w{a}") for a in "xyz"]
    t = [names.index(f"hand_eye.t{a}") for a in "xyz"]
    rot = np.degrees(np.sqrt(np.trace(cov[np.ix_(r, r)])))
    return float(rot), float(1000 * np.sqrt(np.trace(cov[np.ix_(t, t)]))), 0.0


def with_target(doc: dict, truth) -> dict:
    doc = copy.deepcopy(doc)
    points = {t: p.tolist() for t, p in zip(truth.track_ids, truth.points_base, strict=True)}
    doc["target"] = {"name": "the scene as a known target", "points": points}
    return doc


def trial(
    seed: int,
    noise: float,
    n_views: int,
    box: tuple[float, float, float],
    methods: set[str],
    with_bounds: bool = True,
) -> tuple[Errors, dict[str, tuple[float, float, float]]]:
    rng = np.random.default_rng(seed)
    doc, truth = seed000_scene(
        rng, camera=seed000_pinhole_camera(), noise_px=noise, n_views=n_views, box_size=box
    )
    obs = parse_observations(with_target(doc, truth))
    errs: Errors = {}
    if "affine" in methods:
        res = solve_affine(obs)
        errs["affine"] = (
            (_rot_deg(res["hand_eye"]["R_camera_tcp"], truth.R_camera_tcp), np.nan, np.nan)
            if res["verdict"] == "ok"
            else None
        )
    if "refine" in methods:
        errs["refine"] = _errors_of(
            solve_refine(obs, distortion="none", robot_pose_sigma=None), truth
        )
    if any(m.startswith("opencv") for m in methods):
        base = opencv_baseline(obs, K=truth.camera.K)
        for name, T in base.hand_eye.items():
            rot = _rot_deg(T[:3, :3], truth.R_camera_tcp)
            errs[f"opencv-{name}"] = (
                rot,
                1000 * float(np.linalg.norm(T[:3, 3] - truth.T_camera_tcp[:3, 3])),
                np.nan,
            )
    if "target+K" in methods:
        e = _errors_of(solve_target(obs, K=truth.camera.K, robot_pose_sigma=None), truth)
        errs["target+K"] = None if e is None else (e[0], e[1], np.nan)
    if "target" in methods or "cc+opencv" in methods:
        res = solve_target(obs, distortion="none", robot_pose_sigma=None)
        errs["target"] = _errors_of(res, truth)
        if "baseline" not in res:
            return errs, (bounds(obs, truth, noise) if with_bounds and noise > 0 else {})
        K_cc = np.array(res["baseline"]["calibrate_camera"]["K"])
        fx_cc = 100 * abs(K_cc[0, 0] / truth.camera.K[0, 0] - 1)
        for name, h in res["baseline"]["hand_eye"].items():
            tr = 1000 * float(
                np.linalg.norm(np.array(h["t_camera_tcp"]) - truth.T_camera_tcp[:3, 3])
            )
            errs[f"cc+opencv-{name}"] = (_rot_deg(h["R_camera_tcp"], truth.R_camera_tcp), tr, fx_cc)
    return errs, (bounds(obs, truth, noise) if with_bounds and noise > 0 else {})


# --------------------------------------------------------------------------- statistics


def collect(
    seeds: range, run: Callable[[int], tuple[Errors, dict]]
) -> tuple[dict[str, np.ndarray], dict[str, int], dict[str, np.ndarray]]:
    rows: dict[str, list] = {}
    failed: dict[str, int] = {}
    bnd: dict[str, list] = {}
    for s in seeds:
        errs, b = run(s)
        for m, e in errs.items():
            if e is None:
                failed[m] = failed.get(m, 0) + 1
            else:
                rows.setdefault(m, []).append(e)
        for k, v in b.items():
            bnd.setdefault(k, []).append(v)
    return (
        {m: np.array(v, float) for m, v in rows.items()},
        failed,
        {k: np.array(v, float) for k, v in bnd.items()},
    )


def _best_cc(rows: dict[str, np.ndarray], name_it: bool = True) -> dict[str, np.ndarray]:
    """Replace the five cc+opencv-<m> rows by the best of them (by median rotation
    error), named ``cc+opencv-<m>``, or ``cc+opencv-best`` when ``name_it`` is off."""
    cc = {m: v for m, v in rows.items() if m.startswith("cc+opencv-")}
    out = {m: v for m, v in rows.items() if not m.startswith("cc+opencv-")}
    if cc:
        best = min(cc, key=lambda m: np.median(cc[m][:, 0]))
        out[f"cc+{best[3:]}" if name_it else "cc+opencv-best"] = cc[best]
    return out


BOUND_OF = {
    "refine": "free",
    "target": "target",
    "target+K": "target+K",
    **{m: "target+K" for m in OPENCV},
}


def print_table(title: str, rows, failed, bnd, n_trials: int) -> None:
    rows = _best_cc(rows)
    print(f"\n{title}  ({n_trials} trials)")
    hdr = (
        f"{'method':22s} | {'rot med':>8s} {'p90':>7s} | {'t mm med':>8s} {'p90':>7s} | "
        f"{'fx% med':>7s} {'p90':>6s} | {'RMS/bound rot':>13s} {'t':>5s} {'fx':>5s} | {'fail':>4s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for m, v in rows.items():
        med, p90 = np.nanmedian(v, axis=0), np.nanpercentile(v, 90, axis=0)
        ratio = "                         "
        b = bnd.get(BOUND_OF.get(m, ""))
        if b is not None and len(b) == len(v):
            rms = np.sqrt(np.nanmean(v**2, axis=0))
            brms = np.sqrt(np.mean(b**2, axis=0))
            r = [rms[i] / brms[i] if brms[i] > 0 else np.nan for i in range(3)]
            ratio = f"{r[0]:13.2f} {r[1]:5.2f} {r[2]:5.2f}"
        print(
            f"{m:22s} | {med[0]:8.3f} {p90[0]:7.3f} | {med[1]:8.2f} {p90[1]:7.2f} | "
            f"{med[2]:7.3f} {p90[2]:6.3f} | {ratio} | {failed.get(m, 0):4d}"
        )
    for k, b in bnd.items():
        rms = np.sqrt(np.mean(b**2, axis=0))
        print(f"{'bound ' + k:22s} | {rms[0]:8.3f} {'':7s} | {rms[1]:8.2f} {'':7s} | {rms[2]:7.3f}")


# --------------------------------------------------------------------------- tables


def table_noise(trials: int) -> None:
    methods = {"affine", "refine", "target", "target+K", "cc+opencv", *OPENCV}
    for noise in (0.3, 0.5, 1.0, 2.0):
        rows, failed, bnd = collect(
            range(trials), lambda s, n=noise: trial(s, n, 12, BOX_5CM, methods)
        )
        print_table(
            f"seed 000 scene (5x4x4 cm at 50 cm), 12 views, {noise} px", rows, failed, bnd, trials
        )


def table_scene_20cm(trials: int) -> None:
    methods = {"affine", "refine", "target", "target+K", "cc+opencv", *OPENCV}
    rows, failed, bnd = collect(range(trials), lambda s: trial(s, 0.5, 12, BOX_20CM, methods))
    print_table("box 20 cm across at 50 cm, 12 views, 0.5 px", rows, failed, bnd, trials)


def table_views(trials: int) -> None:
    print(
        "\nseed 000 scene, 0.5 px, vs number of views: median rotation error (deg)"
        f"  ({trials} trials)"
    )
    methods = {"affine", "refine", *OPENCV}
    views = (3, 4, 6, 8, 12, 20)
    print(f"{'method':14s} | " + " ".join(f"{n:>7d}" for n in views))
    results = {}
    for n in views:
        results[n] = collect(range(trials), lambda s, n=n: trial(s, 0.5, n, BOX_5CM, methods))
    names = ["affine", "refine", *OPENCV]
    for m in names:
        cells = []
        for n in views:
            rows = results[n][0]
            cells.append(f"{np.median(rows[m][:, 0]):7.3f}" if m in rows else "    -  ")
        print(f"{m:14s} | " + " ".join(cells))
    for key, label in (("free", "bound free"), ("target+K", "bound target+K")):
        cells = [f"{np.sqrt(np.mean(results[n][2][key][:, 0] ** 2)):7.3f}" for n in views]
        print(f"{label:14s} | " + " ".join(cells))
    fails = [f"{results[n][1].get('refine', 0):7d}" for n in views]
    print(f"{'refine not ok':14s} | " + " ".join(fails))
    ratio = []
    for n in views:
        rows, _, bnd = results[n]
        if "refine" in rows and len(rows["refine"]) == len(bnd["free"]):
            ratio.append(f"{_rms(rows['refine'][:, 0]) / _rms(bnd['free'][:, 0]):7.2f}")
        else:  # failures make the sets differ: compare on the trials that converged
            ratio.append("    -  ")
    print(f"{'refine/bound':14s} | " + " ".join(ratio))


def table_views_needed(trials: int) -> None:
    views = (3, 4, 5, 6, 8, 10, 12, 16, 20, 30)
    methods = {"refine", "target", "target+K", "cc+opencv", *OPENCV}
    med: dict[str, dict[int, float]] = {}
    for n in views:
        rows, _, _ = collect(
            range(trials), lambda s, n=n: trial(s, 0.5, n, BOX_20CM, methods, False)
        )
        for m, v in _best_cc(rows, name_it=False).items():
            med.setdefault(m, {})[n] = float(np.median(v[:, 0]))
    print(
        "\nbox 20 cm, 0.5 px: median rotation error (deg) vs views, and views needed for"
        f" 0.1 deg  ({trials} trials)"
    )
    print(f"{'method':22s} | " + " ".join(f"{n:>6d}" for n in views) + " | needed")
    for m, d in med.items():
        needed = next((n for n in views if d.get(n, np.inf) <= 0.1), None)
        cells = " ".join(f"{d[n]:6.3f}" if n in d else "     -" for n in views)
        print(f"{m:22s} | {cells} | {needed if needed else '>' + str(views[-1])}")


def table_bound_vs_size(trials: int) -> None:
    print(f"\nCramer-Rao bound (RMS, 0.5 px, 12 views) vs scene size  ({trials} scenes)")
    print(
        f"{'scene':8s} | {'free rot':>8s} {'t mm':>6s} {'fx%':>6s} | {'target rot':>10s} | "
        f"{'target+K rot':>12s} | weakest direction (free)"
    )
    base = None
    for label, box in (("5 cm", BOX_5CM), ("20 cm", BOX_20CM), ("30 cm", BOX_30CM)):
        b_all, weak = [], {}
        for s in range(trials):
            rng = np.random.default_rng(s)
            doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera(), box_size=box)
            obs = parse_observations(with_target(doc, truth))
            b = bounds(obs, truth, 0.5)
            b_all.append([*b["free"], b["target"][0], b["target+K"][0]])
            if s == 0:
                free = flatten_observations(obs)
                weak = _unc(free.data, truth_state(truth, free.track_ids), 0.5).weakest_direction
        rms = np.sqrt(np.mean(np.array(b_all) ** 2, axis=0))
        base = rms[0] if base is None else base
        w = ", ".join(f"{k} {v:+.2f}" for k, v in weak.items())
        print(
            f"{label:8s} | {rms[0]:8.3f} {rms[1]:6.2f} {rms[2]:6.3f} | {rms[3]:10.3f} | "
            f"{rms[4]:12.3f} | {w}   (5 cm / this: {base / rms[0]:.1f}x)"
        )


def table_stereo(trials: int) -> None:
    print(
        "\nstereo rig on a robot (seed 001 scene, 20 cm baseline, 8 views, 60 points)"
        f"  ({trials} trials)"
    )
    print(
        f"{'noise':>5s} | {'closed form fx% med':>19s} {'p90':>6s} | {'refine fx% med':>14s} "
        f"{'p90':>6s} | {'refine rot med':>14s} | {'closed not ok':>13s}"
    )
    for noise in (0.3, 0.5, 1.0):
        cf, rf, rr, bad = [], [], [], 0
        for s in range(trials):
            doc, truth = seed001_scene(
                np.random.default_rng(s), noise_px=noise, n_views=8, n_points=60
            )
            obs = parse_observations(doc)
            fx_true = truth.rig.left.K[0, 0]
            c = solve_stereo(obs)
            if c["verdict"] == "ok":
                cf.append(100 * abs(c["intrinsics"]["left"]["alpha"] / fx_true - 1))
            else:
                bad += 1
            r = solve_refine(obs, distortion="none", robot_pose_sigma=None)
            if r["verdict"] == "ok":
                rf.append(100 * abs(r["intrinsics"]["fx"] / fx_true - 1))
                rr.append(_rot_deg(r["hand_eye"]["R_camera_tcp"], truth.T_left_tcp[:3, :3]))
        print(
            f"{noise:5.1f} | {np.median(cf):19.2f} {np.percentile(cf, 90):6.2f} | "
            f"{np.median(rf):14.3f} {np.percentile(rf, 90):6.3f} | {np.median(rr):14.3f} | "
            f"{bad:13d}"
        )


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


def _load_average() -> str:
    with open("/proc/loadavg") as f:
        return f.read().split()[0]


def table_timing() -> None:
    rng = np.random.default_rng(0)
    doc, _ = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.5)
    obs = parse_observations(doc)
    problem = flatten_observations(obs)
    state, _, _ = initial_state(obs, problem, "auto", 0.5)
    ba, full = [], []
    for _ in range(15):
        t0 = time.perf_counter()
        bundle_adjust(problem.data, BAModel(), state)
        ba.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        solve_refine(obs, robot_pose_sigma=None)
        full.append(time.perf_counter() - t0)
    print(
        "\ntiming (this machine: 2 cores shared with other jobs; load average at start "
        f"{_load_average()})"
    )
    print(
        f"  12 views x 132 points: bundle adjustment median {1000 * np.median(ba):.0f} ms "
        f"(min {1000 * min(ba):.0f}); whole 'refine' (affine, distortion choice, covariance, "
        f"result) median {1000 * np.median(full):.0f} ms"
    )
    out = subprocess.run(
        [sys.executable, __file__, "--big"], capture_output=True, text=True, check=True
    )
    big = json.loads(out.stdout.strip().splitlines()[-1])
    print(
        f"  50 views x 2000 points: bundle adjustment {big['ba_s']:.1f} s "
        f"({big['nfev']} evaluations), "
        f"whole 'refine' {big['full_s']:.1f} s; peak numpy/Python memory {big['peak_mb']:.0f} MB, "
        f"process peak RSS {big['rss_mb']:.0f} MB"
    )


def big_case() -> None:
    rng = np.random.default_rng(0)
    doc, _ = seed000_scene(
        rng,
        camera=seed000_pinhole_camera(),
        noise_px=0.5,
        n_views=50,
        n_points=2000,
        box_size=BOX_20CM,
    )
    obs = parse_observations(doc)
    tracemalloc.start()
    problem = flatten_observations(obs)
    state, _, _ = initial_state(obs, problem, "auto", 0.5)
    t0 = time.perf_counter()
    out = bundle_adjust(problem.data, BAModel(), state)
    ba = time.perf_counter() - t0
    estimate_uncertainty(out)
    t0 = time.perf_counter()
    solve_refine(obs, distortion="none", robot_pose_sigma=None)
    full = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {
                "ba_s": ba,
                "full_s": full,
                "peak_mb": peak,
                "rss_mb": rss,
                "nfev": sum(s.nfev for s in out.stages),
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--quick", action="store_true", help="8 trials per cell")
    parser.add_argument("--big", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument(
        "--only", default="", help="comma list: noise,views,20cm,needed,size,stereo,timing"
    )
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)  # nan columns (no translation, K given)
    if args.big:
        big_case()
        return
    n = 8 if args.quick else args.trials
    only = (
        set(args.only.split(","))
        if args.only
        else {"noise", "views", "20cm", "needed", "size", "stereo", "timing"}
    )
    print("rot: hand-eye rotation error (deg); t: translation error (mm); fx: |fx error| (%);")
    print("RMS/bound: RMS error over the RMS Cramer-Rao bound of the method's problem")
    print("(refine: target-free; target: known target, K unknown; opencv-*: known target and K).")
    if "noise" in only:
        table_noise(n)
    if "20cm" in only:
        table_scene_20cm(n)
    if "views" in only:
        table_views(max(n * 2 // 3, 5))
    if "needed" in only:
        table_views_needed(max(n // 2, 5))
    if "size" in only:
        table_bound_vs_size(min(max(n // 3, 3), 5))
    if "stereo" in only:
        table_stereo(max(n // 2, 5))
    if "timing" in only:
        table_timing()


if __name__ == "__main__":
    main()
