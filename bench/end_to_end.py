"""End to end: is the answer as good as it says (issue 13)?

Two tables.

1. The routine on the simulated cell (``service.routine.run_routine`` on the
   simulated UR5e and camera, mono and stereo), per seed and pooled: the plan's
   predicted rotation error, the result's reported 1-sigma, and the actual error
   against the simulator's truth for the hand-eye rotation, the camera centre in
   the TCP frame and fx; the normalised errors (error / reported 1-sigma, per
   axis for the rotation and the centre) and their RMS, which should lie in
   0.7-1.5; the mean signed fx error against its 1-sigma. Also the tracker's
   error against the truth (the 3-D point under the first view's pixel,
   projected into every view): mean, RMS, and the RMS of each track's mean
   offset (the error that follows a track), and the features' spread in the
   image.
2. Synthetic scenes (seed 000's experiment: 12 views x 132 points, 0.5 px) with
   exact and with perturbed robot poses (0.05 deg, 0.5 mm per view): RMS errors
   of ``refine`` with the default (the prior's width from the data,
   solver.refine.pose_prior), the poses taken as exact, and the previous
   default (a fixed UR-level width), and the estimated robot-pose error.

    python bench/end_to_end.py [--seeds 20] [--first-seed 0] [--scenes 20] [--views 8]
        [--skip-stereo]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from planner import plan  # noqa: E402
from service.calibration import plan_request_for  # noqa: E402
from service.routine import run_routine  # noqa: E402
from sim_backend.arm import SimArm  # noqa: E402
from sim_backend.camera import CameraTruth, SimCamera  # noqa: E402
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene  # noqa: E402
from solver.documents.observations import parse_observations  # noqa: E402
from solver.poses import matrix_to_pose, pose_to_matrix  # noqa: E402
from solver.refine import solve_refine  # noqa: E402

UR_POSE_ERROR = (0.05, 0.5)
"""deg, mm per view: a UR arm's kinematic error (issue 13, item 3)."""


def hand_eye_errors(result: dict[str, Any], T_camera_tcp: np.ndarray, fx_true: float):
    """Errors and normalised errors of rotation (per axis, camera frame), camera
    centre in the TCP frame (per axis) and fx; NaN normalised where no sigma."""
    he, intr = result["hand_eye"], result["intrinsics"]
    R = np.asarray(he["R_camera_tcp"])
    t = np.asarray(he["t_camera_tcp"])
    w = Rotation.from_matrix(R @ T_camera_tcp[:3, :3].T).as_rotvec()  # exp([w]x) R_true
    centre = -R.T @ t
    centre_true = -T_camera_tcp[:3, :3].T @ T_camera_tcp[:3, 3]
    unc = he.get("uncertainty") or {}
    sig_w = np.radians(np.asarray(unc.get("rotation_axes_deg") or [np.nan] * 3, float))
    # the centre's 1-sigma, from the joint covariance of rotation and translation
    sig_c = np.asarray(unc.get("centre_m") or [np.nan] * 3, float)
    fx = float(intr["K"][0][0])
    sig_fx = (intr.get("uncertainty") or {}).get("fx")
    return {
        "rot_deg": float(np.degrees(np.linalg.norm(w))),
        "rot_sigma_deg": float(unc.get("rotation_deg") or np.nan),
        "rot_norm": w / sig_w,
        "centre_mm": float(1000 * np.linalg.norm(centre - centre_true)),
        "centre_sigma_mm": float(1000 * np.linalg.norm(sig_c)),
        "centre_norm": (centre - centre_true) / sig_c,
        "fx_pct": 100 * (fx / fx_true - 1),
        "fx_sigma_pct": 100 * float(sig_fx if sig_fx is not None else np.nan) / fx_true,
        "fx_norm": (fx - fx_true) / float(sig_fx if sig_fx is not None else np.nan),
    }


def tracking_errors(obs_doc: dict[str, Any], truth: CameraTruth) -> dict[str, float]:
    """Tracked points against the truth's projections of the 3-D point the first
    view's pixel sees: mean, RMS, the RMS of each track's mean offset, and the
    features' RMS distance from the principal point."""
    views = obs_doc["views"]
    poses = [v["tcp_pose"] for v in views]
    first: dict[str, tuple[int, np.ndarray]] = {}
    errors, offsets = [], []
    per_track: dict[str, list[np.ndarray]] = {}
    for i, view in enumerate(views):
        for tid, uv in view["points"].items():
            if tid not in first:
                X = truth.scene_points(np.array([uv]), poses[i])[0]
                first[tid] = (i, X)
                continue
            X = first[tid][1]
            if np.isfinite(X).all():
                e = np.asarray(uv) - truth.project(X[None], poses[i])[0]
                errors.append(e)
                per_track.setdefault(tid, []).append(e)
    offsets = [np.mean(v, axis=0) for v in per_track.values()]
    uv0 = np.array([views[i]["points"][tid] for tid, (i, _) in first.items()])
    spread = np.linalg.norm(uv0 - truth.K[:2, 2], axis=1)
    err = np.array(errors).reshape(-1, 2)
    return {
        "tracks": len(first),
        "mean_px": float(np.linalg.norm(err.mean(axis=0))) if len(err) else np.nan,
        "rms_px": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) if len(err) else np.nan,
        "track_offset_rms_px": float(np.sqrt(np.mean(np.sum(np.array(offsets) ** 2, axis=1))))
        if offsets
        else np.nan,
        "spread_rms_px": float(np.sqrt(np.mean(spread**2))),
    }


def routine_seed(seed: int, stereo: bool, n_views: int) -> dict[str, Any]:
    arm = SimArm()
    camera = SimCamera(arm, stereo=stereo, seed=seed)
    the_plan = plan(plan_request_for(arm, camera, n_views=n_views, seed=seed))
    with tempfile.TemporaryDirectory() as job_dir:
        out = run_routine(arm, camera, the_plan, Path(job_dir))
    truth = camera.ground_truth
    row: dict[str, Any] = {"seed": seed, "state": out.state}
    predicted = the_plan.predicted if isinstance(the_plan.predicted, dict) else {}
    row["predicted_rot_deg"] = predicted.get("rotation_error_deg")
    row["bound"] = predicted.get("refinement_bound") or {}
    res = out.result
    if res is None or res.get("verdict") != "ok":
        row["verdict"] = None if res is None else res.get("verdict")
        return row
    row["verdict"] = "ok"
    row.update(hand_eye_errors(res, truth.T_camera_tcp, truth.K[0, 0]))
    prior = res["diagnostics"].get("robot_pose_prior") or {}
    row["pose_exact"] = prior.get("poses_exact")
    row["distortion"] = res["diagnostics"].get("distortion_selection", {}).get("model")
    row["inflation"] = res["diagnostics"].get("track_correlation_inflation")
    assert out.observations is not None
    row.update(tracking_errors(out.observations, truth))
    return row


def _fmt(v: Any, spec: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v, spec)


ROUTINE_HEADER = (
    "| seed | predicted rot ° (bound rot ° / centre mm / fx %) | rot ° (σ) | centre mm (σ) "
    "| fx % (σ) | |rot/σ| | |c/σ| | fx/σ | σ inflation | track RMS px | track offset px "
    "| spread px | distortion |\n" + "|---" * 13 + "|"
)


def _predicted(r: dict[str, Any]) -> str:
    """The plan's eq. (9) rotation error and the refinement's bound (rot, centre, fx)."""
    b = r.get("bound") or {}
    return (
        f"{_fmt(r['predicted_rot_deg'])} ({_fmt(b.get('rotation_deg'))} / "
        f"{_fmt(b.get('camera_centre_mm'), '.2f')} / {_fmt(b.get('fx_pct'))})"
    )


def routine_row(r: dict[str, Any]) -> str:
    if r.get("verdict") != "ok":
        return f"| {r['seed']} | verdict {r.get('verdict')} ({r['state']}) |" + " |" * 11
    return (
        f"| {r['seed']} | {_predicted(r)} "
        f"| {r['rot_deg']:.3f} ({r['rot_sigma_deg']:.3f}) "
        f"| {r['centre_mm']:.2f} ({r['centre_sigma_mm']:.2f}) "
        f"| {r['fx_pct']:+.3f} ({r['fx_sigma_pct']:.3f}) "
        f"| {np.sqrt(np.mean(r['rot_norm'] ** 2)):.2f} "
        f"| {np.sqrt(np.mean(r['centre_norm'] ** 2)):.2f} | {r['fx_norm']:+.2f} "
        f"| {_fmt(r.get('inflation'), '.2f')} "
        f"| {r['rms_px']:.3f} | {r['track_offset_rms_px']:.3f} | {r['spread_rms_px']:.0f} "
        f"| {r['distortion']} |"
    )


def pooled_line(rows: list[dict[str, Any]]) -> str:
    ok = [r for r in rows if r.get("verdict") == "ok"]
    if not ok:
        return f"no seed of {len(rows)} solved"
    rot_n = np.concatenate([r["rot_norm"] for r in ok])
    c_n = np.concatenate([r["centre_norm"] for r in ok])
    fx_n = np.array([r["fx_norm"] for r in ok])

    def rms(key: str) -> float:
        return float(np.sqrt(np.mean([r[key] ** 2 for r in ok])))

    predicted = [r["predicted_rot_deg"] for r in ok if r["predicted_rot_deg"] is not None]
    bound = {
        k: _fmt(
            float(np.median(v)) if (v := [r["bound"][k] for r in ok if k in r["bound"]]) else None
        )
        for k in ("rotation_deg", "camera_centre_mm", "fx_pct")
    }
    return (
        f"pooled over {len(ok)} of {len(rows)} seeds: normalised RMS rotation "
        f"{np.sqrt(np.nanmean(rot_n**2)):.2f}, camera centre {np.sqrt(np.nanmean(c_n**2)):.2f}, "
        f"fx {np.sqrt(np.nanmean(fx_n**2)):.2f}; mean fx error {np.nanmean(fx_n):+.2f} sigma; "
        f"RMS rotation {rms('rot_deg'):.3f}° (reported {rms('rot_sigma_deg'):.3f}°, predicted "
        f"{_fmt(float(np.median(predicted)) if predicted else None)}°), centre "
        f"{rms('centre_mm'):.2f} mm (reported {rms('centre_sigma_mm'):.2f}), fx "
        f"{rms('fx_pct'):.3f} % (reported {rms('fx_sigma_pct'):.3f}); the plan's refinement "
        f"bound (median) {bound['rotation_deg']}° / {bound['camera_centre_mm']} mm / "
        f"{bound['fx_pct']} %"
    )


def routine_table(seeds: range, stereo: bool, n_views: int) -> None:
    print(f"\n## The routine, {'stereo' if stereo else 'mono'}, {n_views} views\n")
    print(ROUTINE_HEADER, flush=True)
    rows = []
    for s in seeds:
        rows.append(routine_seed(s, stereo, n_views))
        print(routine_row(rows[-1]), flush=True)
    print("\n" + pooled_line(rows), flush=True)


def perturbed(doc: dict[str, Any], rng: np.random.Generator, error: tuple[float, float]) -> None:
    """Add per-view robot-pose errors (deg, mm, 1-sigma per axis) to the reported poses."""
    for view in doc["views"]:
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, np.radians(error[0]), 3)).as_matrix()
        D[:3, 3] = rng.normal(0.0, error[1] / 1000.0, 3)
        view["tcp_pose"] = matrix_to_pose(pose_to_matrix(view["tcp_pose"]) @ D)


SYNTHETIC_MODELS = {
    "default (width from the data)": "default",
    "poses exact": "exact",
    "fixed UR width (previous default)": UR_POSE_ERROR,
}


def synthetic_table(n_scenes: int) -> None:
    print("\n## Synthetic scenes (12 views x 132 points, 0.5 px)\n")
    print(
        "| poses | model | RMS rot ° | RMS centre mm | RMS fx % | norm. RMS rot / centre / fx "
        "| estimated pose error |"
    )
    print("|---" * 7 + "|")
    for label, error in (("exact", None), ("0.05°, 0.5 mm", UR_POSE_ERROR)):
        rows: dict[str, list[dict[str, Any]]] = {name: [] for name in SYNTHETIC_MODELS}
        estimates = []
        for s in range(n_scenes):
            rng = np.random.default_rng(1000 + s)
            doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.5)
            if error is not None:
                perturbed(doc, rng, error)
            obs = parse_observations(doc)
            for name, sigma in SYNTHETIC_MODELS.items():
                res = solve_refine(obs, robot_pose_sigma=sigma)
                if res["verdict"] != "ok":
                    continue
                rows[name].append(hand_eye_errors(res, truth.T_camera_tcp, truth.camera.K[0, 0]))
                if sigma == "default":
                    p = res["diagnostics"].get("robot_pose_prior") or {}
                    estimates.append(
                        "exact"
                        if p.get("poses_exact")
                        else (p.get("estimated_sigma_deg"), p.get("estimated_sigma_mm"))
                    )
        for name, rs in rows.items():
            rms = [np.sqrt(np.mean([r[k] ** 2 for r in rs])) for k in ("rot_deg", "centre_mm")]
            fx = np.sqrt(np.mean([r["fx_pct"] ** 2 for r in rs]))
            norm = [
                np.sqrt(np.nanmean(np.concatenate([np.atleast_1d(r[k]) for r in rs]) ** 2))
                for k in ("rot_norm", "centre_norm", "fx_norm")
            ]
            est = ""
            if SYNTHETIC_MODELS[name] == "default":
                exact = sum(e == "exact" for e in estimates)
                widths = np.array([e for e in estimates if e != "exact"], float).reshape(-1, 2)
                est = f"exact in {exact}/{len(estimates)}"
                if len(widths):
                    est += (
                        f"; median {np.median(widths[:, 0]):.3f}° {np.median(widths[:, 1]):.2f} mm"
                    )
            print(
                f"| {label} | {name} | {rms[0]:.4f} | {rms[1]:.3f} | {fx:.4f} "
                f"| {norm[0]:.2f} / {norm[1]:.2f} / {norm[2]:.2f} | {est} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--skip-stereo", action="store_true")
    ap.add_argument("--only-stereo", action="store_true")
    ap.add_argument("--skip-routine", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    args = ap.parse_args()
    if not args.skip_routine:
        kinds = [True] if args.only_stereo else [False] if args.skip_stereo else [False, True]
        for stereo in kinds:
            routine_table(range(args.first_seed, args.first_seed + args.seeds), stereo, args.views)
    if not args.skip_synthetic:
        synthetic_table(args.scenes)


if __name__ == "__main__":
    main()
