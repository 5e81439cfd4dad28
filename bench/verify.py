"""Verification on the simulated cell: right calibrations pass, wrong hand-eyes are flagged.

For each seed: a calibration of the simulated cell (``sim?seed=N``: its own
scene and noise; 8 views, method ``auto``), then one re-check run of
``--views`` new poses (:func:`service.verify.gather_and_track`), against which
three calibrations are tested (:func:`solver.verification.verify_views`):

- the calibration as solved (a flag is a false alarm);
- its hand-eye perturbed by 3 times its own 1-sigma in every component
  (rotation about each camera axis, translation along each; random signs), the
  scene points kept: a calibration whose hand-eye is wrong;
- the same along one random direction, 3 sigma in the hand-eye's joint
  covariance (Mahalanobis norm 3: each component only ~1.2 sigma), the harder case;
- that joint 3-sigma hand-eye with the rest of the calibration (intrinsics,
  scene points) moved with it to where its own covariance says it goes (the
  conditional mean): a wrong calibration that still fits its own images, the
  hardest case, detectable only as far as the new views say more than the
  calibration did (reported, no bound asked).

Prints one row per seed and the counts. The issue's bound: at most one false
alarm in 20 seeds, every perturbed calibration flagged. ``--mount fixed`` runs the
same on the eye-to-hand cell (``sim?mount=fixed``): the perturbed pose is then
``T_camera_base`` (the result's 1-sigma of it, the swapped solvers' ``hand_eye.*``).

    python bench/verify.py [--seeds 20] [--views 3] [--cal-views 8] [--mount fixed]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from service.calibration import CalibrationSpec, calibrate  # noqa: E402
from service.config import Device  # noqa: E402
from service.verify import DirectoryHooks, gather_and_track, read_result  # noqa: E402
from solver.verification import (  # noqa: E402
    HAND_EYE_TERMS,
    calibrated_model,
    perturbed_result,
    shifted,
    verify_views,
)

PERTURBATION_SIGMAS = 3.0


def calibrated_sim_job(
    seed: int, job_dir: Path, n_views: int = 8, mount: str = "hand"
) -> dict[str, Any]:
    """Calibrate the simulated cell of ``seed`` (``mount`` fixed: the eye-to-hand cell)
    into ``job_dir``; its result."""
    camera = f"sim?mount=fixed&seed={seed}" if mount == "fixed" else f"sim?seed={seed}"
    spec = CalibrationSpec(
        robot=Device("sim", f"sim?seed={seed}"),
        camera=Device("sim", camera),
        plan={"n_views": n_views},
    )
    calibrate(spec, DirectoryHooks(job_dir, None))
    return read_result(job_dir)


def hand_eye_sigma(result: dict[str, Any]) -> np.ndarray:
    """The result's own 1-sigma of the hand-eye perturbation (rad, m; a fixed camera's
    ``T_camera_base``, which the swapped solvers name the hand-eye)."""
    sigma = result["diagnostics"]["parameter_sigma"]
    return np.array([sigma[f"hand_eye.{t}"] for t in HAND_EYE_TERMS])


def one_seed(
    seed: int, views: int, cal_views: int, root: Path, mount: str = "hand"
) -> dict[str, Any]:
    rng = np.random.default_rng(1000 + seed)
    job = root / f"seed{seed:02d}"
    t0 = time.perf_counter()
    result = calibrated_sim_job(seed, job, cal_views, mount)
    t_cal = time.perf_counter() - t0
    if result.get("verdict") != "ok":
        return {"seed": seed, "verdict": result.get("verdict")}
    t0 = time.perf_counter()
    _, _, new_views = gather_and_track(job, "verify", views)
    t_check = time.perf_counter() - t0
    model = calibrated_model(result)
    row: dict[str, Any] = {"seed": seed, "verdict": "ok", "t_cal": t_cal, "t_check": t_check}
    row["right"] = verify_views(model, new_views)
    sigma = hand_eye_sigma(result)
    each = PERTURBATION_SIGMAS * sigma * rng.choice([-1.0, 1.0], 6)
    row["each"] = verify_views(
        calibrated_model(perturbed_result(result, each[:3], each[3:])), new_views
    )
    block = model.covariance[len(model.intrinsic_terms) : model.n_camera][
        :, len(model.intrinsic_terms) : model.n_camera
    ]
    u = rng.normal(size=6)
    direction = np.linalg.cholesky(block) @ (u / np.linalg.norm(u)) * PERTURBATION_SIGMAS
    row["joint"] = verify_views(
        calibrated_model(perturbed_result(result, direction[:3], direction[3:])), new_views
    )
    ni, nc = len(model.intrinsic_terms), model.n_camera
    cov = model.covariance
    step = cov[:, ni:nc] @ np.linalg.solve(cov[ni:nc, ni:nc], direction)
    row["consistent"] = verify_views(shifted(model, step), new_views)
    return row


def _ok(report: dict[str, Any]) -> str:
    return "yes" if report["passed"] else "no "


def _row(row: dict[str, Any]) -> str:
    r, e, j, c = row["right"], row["each"], row["joint"], row["consistent"]
    rt, jt = r["tests"], j["tests"]
    right = (
        f"{rt['residual']['chi2']:6.0f}/{rt['residual']['dof']:<4d} {rt['pose']['chi2']:7.2f}"
        f" ({rt['pose']['threshold']:4.1f})"
    )
    return (
        f"{r['rms_px']:6.3f}  {right}  {_ok(r)} | {e['rms_px']:6.3f}  {_ok(e)} |"
        f" {j['rms_px']:6.3f}  {jt['pose']['chi2']:9.1f}  {_ok(j)} |"
        f" {c['rms_px']:6.3f}  {c['tests']['pose']['chi2']:7.2f}  {_ok(c)} |"
        f" {row['t_cal']:5.1f}  {row['t_check']:5.1f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--cal-views", type=int, default=8)
    ap.add_argument("--mount", choices=["hand", "fixed"], default="hand")
    args = ap.parse_args()
    print(f"mount {args.mount}; verify {args.views} new views; calibration {args.cal_views} views; "
          f"perturbation {PERTURBATION_SIGMAS:g} sigma; false-alarm rate 1%")  # fmt: skip
    print("seed | right: rms px  chi2/dof   pose chi2 (threshold)  pass | 3s each: rms px  pass | "
          "3s joint: rms px  pose chi2  pass | consistent: rms px  pose chi2  pass | "
          "s cal  s check")  # fmt: skip
    counts = {"right": 0, "each": 0, "joint": 0, "consistent": 0, "n": 0}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seeds):
            row = one_seed(seed, args.views, args.cal_views, Path(tmp), args.mount)
            if row["verdict"] != "ok":
                print(f"{seed:4d} | calibration verdict {row['verdict']}: skipped")
                continue
            counts["n"] += 1
            for key in ("right", "each", "joint", "consistent"):
                counts[key] += not row[key]["passed"]
            print(f"{seed:4d} | {_row(row)}", flush=True)
    n = counts["n"]
    print(f"false alarms (right calibration flagged): {counts['right']} of {n}")
    print(f"3 sigma in every component flagged: {counts['each']} of {n}")
    print(f"3 sigma joint (one direction) flagged: {counts['joint']} of {n}")
    print(f"3 sigma joint, the rest consistent with it, flagged: {counts['consistent']} of {n}")


if __name__ == "__main__":
    main()
