"""Predicted against measured: the plan's bound and the routine's errors (issue 13, item 5).

For each view count, the simulated routine (``service.routine.run_routine`` on the
simulated UR5e and camera, mono unless ``--stereo``) runs ``--seeds`` seeds on the
planner's plan. The table gives, per parameter (hand-eye rotation, camera centre in
the TCP frame, fx), the plan's prediction (the refinement's Cramér-Rao bound,
planner/bound.py, at the request's noise: the RMS over seeds; for ``--stereo`` the stereo
pair's bound, which scores stereo plans), the RMS of the actual
errors against the simulator's truth, their ratio (within 1/1.5..1.5 is the issue's
figure) and the RMS of the result's own 1-sigma. A second table re-measures what the
bound's nominal scene was taken from (planner/margins.py, "the refinement's bound";
solver/documents/plan_request.py, ``TRACKER_NOISE_PX``): tracks kept, the share of
views each is seen in, the tracker's error per image coordinate against the truth and
the RMS of each track's mean error, the share of the start image the tracked points
cover and their height above the simulated table (both as uniform widths,
planner.scene.image_scene's terms; the height in scene radii). A third splits the camera
centre's error (TCP frame) into its mean over seeds (a bias: it does not fall with more
views) and the spread about it, beside the bound and the bound on the tracker's own
observations (planner.bound.fisher_bound at the true points of the tracks, in the views
the tracker kept them, at its measured error), and the share of the in-image
observations the tracker keeps.

Measured (issue 13 item 5, mono, 20 seeds at 8 and 12 views, 10 at 5): the camera centre's
error has a mean over seeds along the TCP z axis (the optical axis) of -0.024 (5 views,
standard error 0.008), -0.011 (8, 0.003) and -0.020 mm (12, 0.003), 18 of 20 seeds
negative at 12 views, while the spread about it, 0.0144 mm at 8 and 12 views, is the
bound's (0.0182, 0.0145): at 12 views the bias is what leaves the error 1.7x the bound.
The tracked points' errors propagated through the linearised refinement reproduce each
seed's error; the ring 150-250 px from the principal point carries -0.016 of its -0.018 mm
(radial error -0.003 px in the nearer views, +0.005 px in the farther ones: the
tracker under-follows the zoom there); the same observations with their true pixels
refit to 1e-9 mm, and with independent noise at the tracker's 0.026 px to the bound.
Stereo plans (the stereo pair's bound): 5 views 4 seeds 1.15 / 0.89 / 1.07 (rotation /
centre / fx, measured over predicted), 8 views 16 seeds 1.16 / 1.31 / 1.07, 12 views 8 seeds
1.00 / 1.12 / 1.17; their centre shows no such bias (mean z -0.001 mm at 8 views).

    python bench/planner_accuracy.py [--seeds 20] [--views 5,8,12] [--stereo] [--no-distortion]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
from pathlib import Path
from typing import Any

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from planner import plan  # noqa: E402
from planner.bound import fisher_bound  # noqa: E402
from planner.request import setup_for  # noqa: E402
from service.calibration import plan_request_for  # noqa: E402
from service.routine import run_routine  # noqa: E402
from sim_backend.arm import SimArm  # noqa: E402
from sim_backend.camera import CameraTruth, SimCamera  # noqa: E402
from solver.poses import pose_to_matrix  # noqa: E402

_E2E = Path(__file__).with_name("end_to_end.py")
_spec = importlib.util.spec_from_file_location("end_to_end", _E2E)
assert _spec is not None and _spec.loader is not None
end_to_end = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(end_to_end)  # its hand-eye and tracking error measures

KEYS = (
    ("rotation_deg", "rot_deg", "rot_sigma_deg"),
    ("camera_centre_mm", "centre_mm", "centre_sigma_mm"),
    ("fx_pct", "fx_pct", "fx_sigma_pct"),
)
"""The bound's figure, the actual error's and the reported 1-sigma's (end_to_end.py)."""

ACCURACY_HEADER = (
    "| views | solved | parameter | predicted 1-sigma (RMS) | measured RMS error "
    "| measured / predicted | reported 1-sigma (RMS) |"
)
CENTRE_HEADER = (
    "| views | mean error x / y / z mm (TCP) | standard error of the mean z | spread about the "
    "mean mm | predicted 1-sigma | bound on the tracker's observations | observations kept "
    "/ in image |"
)
PROVENANCE_HEADER = (
    "| views | tracks | seen in (share of views) | effective full tracks "
    "| tracker error px per coordinate | per-track offset px per coordinate "
    "| image fraction (uniform) | relief (uniform, scene radii) | highest (scene radii) |"
)


NO_DISTORTION = {"dist": np.zeros(5), "dist_right": np.zeros(5)}
"""``--no-distortion``: the simulated lens without its barrel distortion."""


def uniform_width(x: np.ndarray) -> float:
    """The width of the uniform distribution with the spread of ``x`` (``sqrt(12)`` sigma)."""
    return float(np.sqrt(12.0) * np.std(x))


def tracked_geometry(obs: dict[str, Any], truth: CameraTruth, request) -> dict[str, float]:
    """Where the tracked points lie, in the terms of planner.scene.image_scene: the share
    of the start image's width and height they cover (as uniform widths), their height
    above the simulated table (its uniform width, and the highest, in scene radii), and
    how much of the plan each track is seen in."""
    views = obs["views"]
    w, h = obs["image_size"]
    first: dict[str, np.ndarray] = {}
    for v in views:
        for tid, uv in v["points"].items():
            if tid not in first:
                first[tid] = truth.scene_points(np.array([uv]), v["tcp_pose"])[0]
    P = np.array([p for p in first.values() if np.isfinite(p).all()])
    T_base_scene = truth.scene.T_base_scene
    height = (P - T_base_scene[:3, 3]) @ T_base_scene[:3, 2]  # above the table
    uv0 = np.array(list(views[0]["points"].values()), float)
    seen = np.mean([sum(tid in v["points"] for v in views) / len(views) for tid in first])
    r = setup_for(request).scene.radius
    return {
        "seen_fraction": float(seen),
        "image_fraction": 0.5 * (uniform_width(uv0[:, 0]) / w + uniform_width(uv0[:, 1]) / h),
        "relief": uniform_width(height) / r,
        "highest": float(np.max(height)) / r,
    }


def tracked_bound(obs: dict[str, Any], truth: CameraTruth, noise_px: float) -> dict[str, Any]:
    """The bound on what the tracker observed: at the true points of its tracks (those seen
    in two views), in the views it kept each, at ``noise_px``, with the true camera, mount
    and stereo pair; and the share of the in-image observations it kept."""
    views = obs["views"]
    first: dict[str, np.ndarray] = {}
    for v in views:
        for tid, uv in v["points"].items():
            if tid not in first:
                first[tid] = truth.scene_points(np.array([uv]), v["tcp_pose"])[0]
    ids = [t for t, p in first.items() if np.isfinite(p).all()]
    seen = np.array([[t in v["points"] for t in ids] for v in views])
    ids = [t for t, k in zip(ids, seen.sum(axis=0) >= 2, strict=True) if k]
    seen = seen[:, seen.sum(axis=0) >= 2]
    P = np.array([first[t] for t in ids])
    T_base_tcp = np.array([pose_to_matrix(v["tcp_pose"]) for v in views])
    T_camera_base = np.linalg.inv(T_base_tcp @ np.linalg.inv(truth.T_camera_tcp))
    x = np.einsum("vij,kj->vki", T_camera_base[:, :3, :3], P) + T_camera_base[:, None, :3, 3]
    uv = (x[..., :2] / x[..., 2:]) @ truth.K[:2, :2].T + truth.K[:2, 2]
    inside = np.all((uv >= 0) & (uv <= np.asarray(truth.image_size, float) - 1), axis=-1)
    args = (T_base_tcp, P, truth.K, truth.T_camera_tcp, noise_px, truth.image_size)
    bound = fisher_bound(*args, truth.T_right_left, seen)
    return {"bound": bound, "kept": float(seen.sum() / inside.sum())}


def centre_error_mm(result: dict[str, Any], truth: CameraTruth) -> np.ndarray:
    """The camera centre's error in the TCP frame (mm), signed."""
    R = np.asarray(result["hand_eye"]["R_camera_tcp"])
    t = np.asarray(result["hand_eye"]["t_camera_tcp"])
    R_true, t_true = truth.T_camera_tcp[:3, :3], truth.T_camera_tcp[:3, 3]
    return 1000 * (-R.T @ t + R_true.T @ t_true)


def run_seed(seed: int, n_views: int, stereo: bool, distortion: bool = True) -> dict[str, Any]:
    arm = SimArm()
    camera = SimCamera(arm, stereo=stereo, seed=seed, **({} if distortion else NO_DISTORTION))
    request = plan_request_for(arm, camera, n_views=n_views, seed=seed)
    the_plan = plan(request)
    row: dict[str, Any] = {"seed": seed, "bound": the_plan.predicted.get("refinement_bound")}
    with tempfile.TemporaryDirectory() as job_dir:
        out = run_routine(arm, camera, the_plan, Path(job_dir))
    res = out.result
    if res is None or res.get("verdict") != "ok" or out.observations is None:
        return row
    truth = camera.ground_truth
    row["errors"] = end_to_end.hand_eye_errors(res, truth.T_camera_tcp, truth.K[0, 0])
    row["tracking"] = end_to_end.tracking_errors(out.observations, truth)
    row["geometry"] = tracked_geometry(out.observations, truth, request)
    row["centre"] = centre_error_mm(res, truth)
    noise = row["tracking"]["rms_px"] / np.sqrt(2)  # per coordinate
    row["observed"] = tracked_bound(out.observations, truth, noise)
    return row


def rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else float("nan")


def accuracy_rows(n_views: int, rows: list[dict[str, Any]]) -> list[str]:
    ok = [r for r in rows if "errors" in r and r["bound"]]
    lines = []
    for bound_key, err_key, sigma_key in KEYS:
        predicted = rms([r["bound"][bound_key] for r in ok])
        measured = rms([abs(r["errors"][err_key]) for r in ok])
        reported = rms([r["errors"][sigma_key] for r in ok])
        lines.append(
            f"| {n_views} | {len(ok)}/{len(rows)} | {bound_key} | {predicted:.4g} | {measured:.4g} "
            f"| {measured / predicted:.2f} | {reported:.4g} |"
        )
    return lines


def provenance_row(n_views: int, rows: list[dict[str, Any]]) -> str:
    ok = [r for r in rows if "errors" in r]
    tracks = np.mean([r["tracking"]["tracks"] for r in ok])
    per_coordinate = rms([r["tracking"]["rms_px"] for r in ok]) / np.sqrt(2)
    offset = rms([r["tracking"]["track_offset_rms_px"] for r in ok]) / np.sqrt(2)
    g = {k: np.mean([r["geometry"][k] for r in ok]) for k in ok[0]["geometry"]}
    seen = g["seen_fraction"]
    return (
        f"| {n_views} | {tracks:.1f} | {seen:.2f} | {tracks * seen:.0f} "
        f"| {per_coordinate:.3f} | {offset:.3f} | {g['image_fraction']:.2f} "
        f"| {g['relief']:.2f} | {g['highest']:.2f} |"
    )


def centre_row(n_views: int, rows: list[dict[str, Any]]) -> str:
    ok = [r for r in rows if "errors" in r and r["bound"] and r["observed"]["bound"]]
    c = np.array([r["centre"] for r in ok])
    mean = c.mean(axis=0)
    sem_z = c[:, 2].std(ddof=1) / np.sqrt(len(c)) if len(c) > 1 else float("nan")
    spread = float(np.sqrt(np.mean(np.sum((c - mean) ** 2, axis=1))))
    predicted = rms([r["bound"]["camera_centre_mm"] for r in ok])
    observed = rms([r["observed"]["bound"]["camera_centre_mm"] for r in ok])
    kept = np.mean([r["observed"]["kept"] for r in ok])
    return (
        f"| {n_views} | {mean[0]:+.4f} / {mean[1]:+.4f} / {mean[2]:+.4f} | {sem_z:.4f} "
        f"| {spread:.4f} | {predicted:.4f} | {observed:.4f} | {kept:.2f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--views", default="5,8,12")
    ap.add_argument("--stereo", action="store_true")
    ap.add_argument("--no-distortion", action="store_true", help="a lens without distortion")
    args = ap.parse_args()
    counts = [int(v) for v in args.views.split(",")]
    results = {}
    for n in counts:
        results[n] = []
        for s in range(args.seeds):
            results[n].append(run_seed(s, n, args.stereo, not args.no_distortion))
            print(f"views {n} seed {s} done", file=sys.stderr, flush=True)
    rig = ("stereo" if args.stereo else "mono") + (", no distortion" if args.no_distortion else "")
    print(f"\n## Predicted (bound) against measured, the simulated routine ({rig})\n")
    print(ACCURACY_HEADER)
    print("|---" * 7 + "|")
    for n in counts:
        print("\n".join(accuracy_rows(n, results[n])))
    print("\n## The camera centre's error: bias and spread\n")
    print(CENTRE_HEADER)
    print("|---" * 7 + "|")
    for n in counts:
        print(centre_row(n, results[n]))
    print("\n## What the bound's constants were taken from\n")
    print(PROVENANCE_HEADER)
    print("|---" * 9 + "|")
    for n in counts:
        print(provenance_row(n, results[n]))


if __name__ == "__main__":
    main()
