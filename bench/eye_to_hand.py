"""Eye-to-hand end to end: is a fixed camera's pose as good as the result says (issue 17)?

The routine on the simulated eye-to-hand cell (``sim?mount=fixed``: a camera on a
stand, a textured plate with relief on the UR5e's tool, sim_backend/fixed_cell.py)
for each seed: planned by planner/eye_to_hand.py, moved, rendered, tracked and
solved (``refine``, through solver/eye_to_hand.py). Per seed: the camera's pose in
the base frame against the simulator's truth, the rotation (deg) and the camera
centre (mm) with the reported 1-sigma, and whether both lie within the reported
2-sigma (the issue's "done when"); pooled: the normalised errors' RMS (per axis,
error / reported 1-sigma: about 1 when the uncertainty is honest), fx, and the mean
of the 6-dof Mahalanobis distance of ``T_camera_base``'s error under the reported
covariance over 6 (``d2/6``, about 1 when honest; steadier than the count).

``--scene-radius`` tells the planner the carried scene's radius (default the plan
request's 5 cm ball; the simulated plate allows
``sim_backend.fixed_cell.PLATE_SCENE_RADIUS_M``), which is also the circle the routine
tracks; ``--noise`` the rendered images' noise in grey levels (0: what the renderer
and the tracker err by themselves).

    python bench/eye_to_hand.py [--seeds 20] [--views 8] [--scene-radius M] [--noise GREY]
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
from sim_backend.camera import NOISE_GREY  # noqa: E402
from sim_backend.fixed_cell import FixedSimCamera, fixed_errors  # noqa: E402


def mahalanobis_camera_base(result: dict[str, Any], T_camera_base: np.ndarray) -> float:
    """``d^2`` of the result's ``T_camera_base`` error ``(w, dt)`` (rotation
    ``exp([w]x) R``) under its reported 6x6 covariance: chi-square with 6 degrees of
    freedom, mean 6, when the covariance is honest."""
    cb = result["camera_base"]
    R = np.asarray(cb["R_camera_base"], dtype=float)
    w = Rotation.from_matrix(R @ T_camera_base[:3, :3].T).as_rotvec()
    dt = np.asarray(cb["t_camera_base"], dtype=float) - T_camera_base[:3, 3]
    e = np.concatenate([w, dt])
    return float(e @ np.linalg.solve(np.asarray(cb["uncertainty"]["covariance_w_t"]), e))


def fixed_seed(
    seed: int, n_views: int, scene_radius: float | None = None, noise: float = NOISE_GREY
) -> dict[str, Any]:
    """One simulated eye-to-hand routine: its verdict and errors against the truth."""
    arm = SimArm(seed=seed)
    camera = FixedSimCamera(arm, seed=seed, noise_grey=noise)
    fields = {} if scene_radius is None else {"scene_radius": scene_radius}
    the_plan = plan(plan_request_for(arm, camera, n_views=n_views, seed=seed, **fields))
    row: dict[str, Any] = {"seed": seed, "plan": the_plan.verdict}
    with tempfile.TemporaryDirectory() as job_dir:
        out = run_routine(arm, camera, the_plan, Path(job_dir), method="refine")
    res = out.result
    row["verdict"] = None if res is None else res["verdict"]
    if res is None or res["verdict"] != "ok":
        return row
    row.update(fixed_errors(res, camera.ground_truth.T_base_camera))
    fx, fx_true = res["intrinsics"]["fx"], camera.ground_truth.K[0, 0]
    row["fx_norm"] = (fx - fx_true) / res["intrinsics"]["uncertainty"]["fx"]
    row["d2"] = mahalanobis_camera_base(res, camera.ground_truth.T_camera_base)
    row["within_2_sigma"] = bool(
        row["rot_deg"] <= 2 * row["rot_sigma_deg"]
        and row["centre_mm"] <= 2 * row["centre_sigma_mm"]
    )
    return row


HEADER = (
    "| seed | rot ° (σ) | centre mm (σ) | RMS rot/σ | RMS centre/σ | fx/σ | within 2σ |\n"
    + "|---" * 7
    + "|"
)


def row_text(r: dict[str, Any]) -> str:
    if r.get("verdict") != "ok":
        return f"| {r['seed']} | plan {r['plan']}, verdict {r.get('verdict')} |" + " |" * 5
    return (
        f"| {r['seed']} | {r['rot_deg']:.3f} ({r['rot_sigma_deg']:.3f}) "
        f"| {r['centre_mm']:.2f} ({r['centre_sigma_mm']:.2f}) "
        f"| {np.sqrt(np.mean(r['rot_norm'] ** 2)):.2f} "
        f"| {np.sqrt(np.mean(r['centre_norm'] ** 2)):.2f} | {r['fx_norm']:+.2f} "
        f"| {'yes' if r['within_2_sigma'] else 'NO'} |"
    )


def pooled(rows: list[dict[str, Any]]) -> str:
    ok = [r for r in rows if r.get("verdict") == "ok"]
    if not ok:
        return f"no seed of {len(rows)} solved"
    rot = np.concatenate([r["rot_norm"] for r in ok])
    centre = np.concatenate([r["centre_norm"] for r in ok])
    fx = np.array([r["fx_norm"] for r in ok])
    inside = sum(r["within_2_sigma"] for r in ok)
    d2 = np.mean([r["d2"] for r in ok]) / 6
    return (
        f"{len(ok)} of {len(rows)} seeds solved, {inside} within their reported 2-sigma; "
        f"normalised RMS (per axis) rotation {np.sqrt(np.mean(rot**2)):.2f}, camera centre "
        f"{np.sqrt(np.mean(centre**2)):.2f}, fx {np.sqrt(np.mean(fx**2)):.2f}; RMS rotation "
        f"{np.sqrt(np.mean([r['rot_deg'] ** 2 for r in ok])):.3f}° (reported "
        f"{np.sqrt(np.mean([r['rot_sigma_deg'] ** 2 for r in ok])):.3f}°), centre "
        f"{np.sqrt(np.mean([r['centre_mm'] ** 2 for r in ok])):.2f} mm (reported "
        f"{np.sqrt(np.mean([r['centre_sigma_mm'] ** 2 for r in ok])):.2f} mm); "
        f"T_camera_base d2/6 {d2:.2f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--scene-radius", type=float, help="m (default: the plan request's)")
    ap.add_argument("--noise", type=float, default=NOISE_GREY, help="grey levels")
    args = ap.parse_args()
    radius = "default" if args.scene_radius is None else f"{args.scene_radius:g} m"
    print(
        f"## Eye-to-hand on the simulated cell, {args.views} views, refine, scene radius "
        f"{radius}, noise {args.noise:g} grey\n"
    )
    print(HEADER, flush=True)
    rows = []
    for seed in range(args.seeds):
        rows.append(fixed_seed(seed, args.views, args.scene_radius, args.noise))
        print(row_text(rows[-1]), flush=True)
    print("\n" + pooled(rows), flush=True)


if __name__ == "__main__":
    main()
