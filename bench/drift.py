"""The drift check on the simulated cell: a moved camera mount is found, a still one is not.

For each seed: a calibration of the simulated cell (``sim?seed=N``, 8 views),
then two re-check runs of ``--views`` new poses (:func:`service.drift.drift_job`):

- the same cell (a ``drift`` verdict is a false alarm); its p-values also with the
  distortion the calibration fixed at zero taken as exact (no prior), on the same views;
- the camera's mount moved after the calibration (``sim?...&mount_shift=X,Y,Z``,
  the optical centre shifted in the TCP frame) by 3 times the re-check's own
  1-sigma of the camera's position on the tool in each axis (from the first
  re-check; random signs): the verdict must be ``drift``.

``--mount fixed``: the eye-to-hand cell (``sim?mount=fixed``). Its simulated camera
has no ``mount_shift``; a camera moved in the cell is the stored calibration's
``T_camera_base`` moved the other way, the scene on the tool as it was (the scene
points are in the TCP frame, independent of the camera: the same residuals as a
camera moved by the shift), on the same re-check views; the shift is of the camera's
position in the base frame, 3 x its 1-sigma along each axis of the change's own
uncertainty ellipsoid (the base axes are correlated through the depth).

Prints one row per seed (the estimated shift against the true one, the re-check views'
pose-error variance component ``view_pose_excess`` of :mod:`solver.drift`) and the counts.

``--synthetic``: no rendering, the statistic's own calibration (:func:`synthetic_runs`):
an eye-to-hand calibration solved from a synthetic cell (sim_backend.fixed_cell, 12
views at 0.2 px), its model's shared per-view error set to ``--kappa``; per trial the
truth drawn from the stored calibration's own covariance, ``--views`` new views with
exactly the noise the model carries (``sigma^2 I + (kappa - 1) sigma^2 P_v``; with
``--extra K2``, ``K2 sigma^2 P_v`` more, a pose error per view the model does not hold),
the still run's p-values (uniform where the model holds) and the verdict, then the same
views with the camera moved in the cell by 3 x the still run's 1-sigma along each axis
of its translation block's uncertainty ellipsoid (non-centrality 27 in that block): its
detection against the power of the block's test, ``chi2(3)`` at 1 % / 3 (Bonferroni over
the three blocks), ``ncx2(3, 27)``.

``--keep DIR``: the seeds' calibration jobs and still re-check views are kept in ``DIR``
and reused by a later run with the same ``DIR`` (the estimate re-run on the same
rendered views; a hand-mounted cell's moved run is rendered again, its shift being of
the re-check's own 1-sigma).

    python bench/drift.py [--seeds 20] [--views 4] [--mount fixed] [--keep DIR]
    python bench/drift.py --synthetic [--trials 500] [--kappa 3] [--extra 0]

Measured (stop 23, 4 new views; "main" the estimate before the pose excess was measured
beyond the noise held, on the same rendered views and synthetic trials):

| run | main | now |
| --- | --- | --- |
| rendered fixed, 20 seeds: false alarms / 3 sigma found | 1 / 16 | 0 / 16 |
| ... still translation p < 0.1 (2 due); mean chi2 / 3 | 5; 1.27 | 5; 1.41 |
| rendered hand, 10 seeds: false alarms / found | 0 / 10 | 0 / 10 |
| rendered fixed on main 3aa8641 (h17k's tracker), 20 seeds | - | 1 / 19 |
| ... still translation p < 0.1 (2 due); mean chi2 / 3 | - | 2; 1.03 |
| rendered hand on main 3aa8641, 10 seeds: false alarms / found | - | 0 / 9 |
| synthetic, kappa 3, data matched (500): mean kappa^2; > 0 | 1.97; 92 % | 0.33; 18 % |
| ... translation p KS vs uniform; p < 0.1 | 2.6e-10; 4.0 % | 0.91; 9.2 % |
| ... false alarms (5 due) / found (power 0.958: 479) | 4 / 485 | 9 / 473 |
| synthetic, kappa 1, matched (300): false alarms / found (287) | - | 1 / 289 |
| synthetic, kappa 3, 3 more in the data (200): mean kappa^2 (3 due) | 4.70 | 2.73 |
| ... translation p KS; false alarms (2 due) / found (192) | 0.54; 2 / 195 | 0.004; 6 / 188 |
"""

from __future__ import annotations

import argparse
import pickle
import sys
import tempfile
from pathlib import Path
from typing import Any

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from scipy.stats import chi2, kstest, ncx2  # noqa: E402

from bench.verify import calibrated_sim_job  # noqa: E402
from service.drift import drift_job  # noqa: E402
from service.verify import gather_and_track  # noqa: E402
from sim_backend.fixed_cell import fixed_scene, fixed_viewing_tcp_poses  # noqa: E402
from sim_backend.synthetic import seed000_pinhole_camera  # noqa: E402
from solver.documents.observations import parse_observations  # noqa: E402
from solver.drift import _pose_jacobian, drift_estimate  # noqa: E402
from solver.methods import solve  # noqa: E402
from solver.poses import matrix_to_pose  # noqa: E402
from solver.verification import (  # noqa: E402
    FALSE_ALARM_RATE,
    CalibratedModel,
    calibrated_model,
    perturbed_result,
    predict_view,
    shifted,
)

SHIFT_SIGMAS = 3.0
SYNTHETIC_NOISE_PX = 0.2
"""The synthetic eye-to-hand calibration's pixel noise (as tests/solver/test_verification.py's
fixed cell)."""


def one_seed(seed: int, views: int, root: Path, mount: str = "hand") -> dict[str, Any]:
    rng = np.random.default_rng(2000 + seed)
    job = root / f"{mount}{seed:02d}"
    result, new_views = _calibration_and_views(seed, views, job, mount)
    if result.get("verdict") != "ok":
        return {"seed": seed, "verdict": result.get("verdict")}
    still = drift_estimate(calibrated_model(result), new_views)
    exact = drift_estimate(calibrated_model(result, distortion_prior=False), new_views)
    signs = rng.choice([-1.0, 1.0], 3)
    if mount == "fixed":
        change = still["mount_position_change_mm"]
        variances, axes = np.linalg.eigh(np.array(change["covariance_mm2"]))
        shift = axes @ (SHIFT_SIGMAS * np.sqrt(variances) * signs)  # mm, base frame
        R = np.array(result["camera_base"]["R_camera_base"])
        stored = perturbed_result(result, np.zeros(3), R @ shift * 1e-3)  # centre -shift
        moved = drift_estimate(calibrated_model(stored), new_views)
    else:
        sigma = np.array(still["mount_position_change_mm"]["sigma_xyz"])
        shift = SHIFT_SIGMAS * sigma * signs
        url = f"sim?seed={seed}&mount_shift=" + ",".join(f"{v:.6f}" for v in shift)
        moved = drift_job(job, views, camera_url=url)
    return {"seed": seed, "verdict": "ok", "still": still, "moved": moved, "shift": shift,
            "exact": exact}  # fmt: skip


def _calibration_and_views(seed: int, views: int, job: Path, mount: str) -> tuple[dict, list]:
    """The seed's calibration and its still re-check views, from ``job`` when an earlier
    run kept them there (``--keep``)."""
    kept = job / f"still_views_{views}.pickle"
    if kept.is_file():
        with kept.open("rb") as f:
            return pickle.load(f)
    result = calibrated_sim_job(seed, job, mount=mount)
    new_views: list = []
    if result.get("verdict") == "ok":
        camera = f"sim?mount=fixed&seed={seed}" if mount == "fixed" else f"sim?seed={seed}"
        _, _, new_views = gather_and_track(job, "drift", views, camera_url=camera)
    with kept.open("wb") as f:
        pickle.dump((result, new_views), f)
    return result, new_views


def _synthetic_cell(seed: int, kappa: float) -> tuple[CalibratedModel, Any]:
    """A refined eye-to-hand calibration of a synthetic cell, its model's shared per-view
    error set to ``kappa``; the model and the cell's truth (for the new views' poses)."""
    rng = np.random.default_rng(seed)
    doc, truth = fixed_scene(rng, camera=seed000_pinhole_camera(), noise_px=SYNTHETIC_NOISE_PX)
    model = calibrated_model(solve(parse_observations(doc), "refine"))
    model.view_excess = kappa
    return model, truth


def _views(truth: CalibratedModel, poses: list, noise: list[np.ndarray]) -> list:
    ids = np.arange(len(truth.point_ids))
    out = []
    for pose, e in zip(poses, noise, strict=True):
        uv = predict_view(truth, pose, ids).uv + e.reshape(-1, 2)
        out.append((pose, {t: tuple(p) for t, p in zip(truth.point_ids, uv, strict=True)}))
    return out


def _noise(model: CalibratedModel, truth: CalibratedModel, poses: list, shared: float, rng):
    """Per view: ``sigma`` white plus ``shared sigma^2 P_v`` along its rigid-motion
    directions (``P_v`` from the view's pose-correction columns)."""
    ids = np.arange(len(truth.point_ids))
    out = []
    for pose in poses:
        basis = np.linalg.qr(predict_view(truth, pose, ids).d_pose)[0]
        e = rng.normal(0.0, model.sigma_px, len(basis))
        out.append(e + np.sqrt(max(shared, 0.0)) * model.sigma_px * basis @ rng.normal(size=6))
    return out


def synthetic_runs(
    trials: int, n_views: int, kappa: float, extra: float = 0.0, seed: int = 11
) -> list[dict[str, Any]]:
    """Per trial (module docstring, ``--synthetic``): the still run's p-values and
    verdict, the moved run's translation-block significance and verdict."""
    model, cell = _synthetic_cell(seed, kappa)
    rng = np.random.default_rng(seed + 1)
    L = np.linalg.cholesky(model.covariance)
    ni = len(model.intrinsic_terms)
    centre = cell.points_tcp.mean(axis=0)
    rows = []
    for _ in range(trials):
        truth = shifted(model, L @ rng.normal(size=len(L)))  # the stored calibration's error
        poses = [
            matrix_to_pose(T)
            for T in fixed_viewing_tcp_poses(rng, cell.T_base_camera, centre, n_views)
        ]
        noise = _noise(model, truth, poses, kappa - 1.0 + extra, rng)
        still = drift_estimate(model, _views(truth, poses, noise))
        C = np.array(still["mount_position_change_mm"]["covariance_mm2"]) * 1e-6
        variances, axes = np.linalg.eigh(C)
        s = axes @ (SHIFT_SIGMAS * np.sqrt(variances) * rng.choice([-1.0, 1.0], 3))
        step = np.zeros(len(L))
        step[ni : ni + 6] = np.linalg.solve(_pose_jacobian(model), np.r_[np.zeros(3), s])
        moved = drift_estimate(model, _views(shifted(truth, step), poses, noise))
        rows.append({
            "p": {k: t["p_value"] for k, t in still["tests"].items()},
            "still": still["verdict"],
            "kappa2": still["view_pose_excess"],
            "moved_translation": moved["tests"]["hand_eye_translation"]["significant"],
            "moved": moved["verdict"],
        })  # fmt: skip
    return rows


def synthetic_main(args: argparse.Namespace) -> None:
    rows = synthetic_runs(args.trials, args.views, args.kappa, args.extra)
    n = len(rows)
    print(f"synthetic eye-to-hand; {n} trials; {args.views} new views; model kappa "
          f"{args.kappa:g}, data kappa {args.kappa:g} + extra {args.extra:g}")  # fmt: skip
    print("block               | p<0.01 p<0.05 p<0.1  p<0.5 | median p | KS p (uniform)")
    for block in rows[0]["p"]:
        p = np.array([r["p"][block] for r in rows])
        frac = " ".join(f"{np.mean(p < a):6.3f}" for a in (0.01, 0.05, 0.1, 0.5))
        print(f"{block:19s} | {frac} | {np.median(p):8.3f} | {kstest(p, 'uniform').pvalue:.3g}")
    k2 = np.array([r["kappa2"] for r in rows])
    print(f"view_pose_excess: mean {k2.mean():.3f}, > 0 in {np.mean(k2 > 0):.3f}, "
          f"quartiles {np.percentile(k2, [25, 50, 75]).round(3).tolist()}")  # fmt: skip
    level = FALSE_ALARM_RATE / 3
    power = float(ncx2.sf(chi2.isf(level, 3), 3, SHIFT_SIGMAS**2 * 3))
    print(f"still: 'drift' {sum(r['still'] == 'drift' for r in rows)} of {n} "
          f"(at most {FALSE_ALARM_RATE:g} x {n} = {FALSE_ALARM_RATE * n:g} due)")  # fmt: skip
    found = sum(r["moved_translation"] for r in rows)
    print(f"moved 3 sigma: translation block significant {found} of {n} (power of chi2(3) "
          f"at {level:.4f}, ncx2(3, 27): {power:.3f} -> {power * n:.1f}); "
          f"verdict 'drift' {sum(r['moved'] == 'drift' for r in rows)} of {n}")  # fmt: skip


def _p(report: dict[str, Any]) -> str:
    return " ".join(f"{t['p_value']:8.2g}" for t in report["tests"].values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--mount", choices=["hand", "fixed"], default="hand")
    ap.add_argument("--keep", type=Path, help="keep (and reuse) the seeds' jobs here")
    ap.add_argument("--synthetic", action="store_true", help="no rendering (module docstring)")
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--kappa", type=float, default=3.0)
    ap.add_argument("--extra", type=float, default=0.0)
    args = ap.parse_args()
    if args.synthetic:
        synthetic_main(args)
        return
    print(f"mount {args.mount}; re-check {args.views} new views; shift {SHIFT_SIGMAS:g} x "
          "the re-check's 1-sigma per axis; false-alarm rate 1%; "
          "p: intrinsics, rotation, translation")  # fmt: skip
    print("seed | still: verdict   p (3 blocks)          | p, distortion exact       |"
          " moved: true shift mm       estimated mm              verdict")  # fmt: skip
    false_alarms = exact_alarms = found = n = 0
    still_p: list[list[float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) if args.keep is None else args.keep
        root.mkdir(parents=True, exist_ok=True)
        for seed in range(args.seeds):
            row = one_seed(seed, args.views, root, args.mount)
            if row["verdict"] != "ok":
                print(f"{seed:4d} | calibration verdict {row['verdict']}: skipped")
                continue
            still, moved = row["still"], row["moved"]
            n += 1
            still_p.append([t["p_value"] for t in still["tests"].values()])
            false_alarms += still["verdict"] == "drift"
            exact_alarms += row["exact"]["verdict"] == "drift"
            found += moved["verdict"] == "drift"
            true = ", ".join(f"{v:+.3f}" for v in row["shift"])
            est = ", ".join(f"{v:+.3f}" for v in moved["mount_position_change_mm"]["xyz"])
            print(
                f"{seed:4d} | {still['verdict']:9s} {_p(still)} | {_p(row['exact'])} |"
                f" [{true}] [{est}] {moved['verdict']}"
                f"  kappa2 {still.get('view_pose_excess', 0.0):.2f}",
                flush=True,
            )
    print(f"false alarms (no shift, 'drift'): {false_alarms} of {n}")
    print(f"... with the fixed distortion taken as exact (no prior): {exact_alarms} of {n}")
    print(f"shift of 3 x the re-check's 1-sigma found: {found} of {n}")
    if still_p:
        low = ", ".join(str(int(c)) for c in np.sum(np.array(still_p) < 0.1, axis=0))
        print(f"still runs' p-values below 0.1 per block: {low} of {n} ({0.1 * n:g} due)")


if __name__ == "__main__":
    main()
