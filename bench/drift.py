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

``--keep DIR``: the seeds' calibration jobs and still re-check views are kept in ``DIR``
and reused by a later run with the same ``DIR`` (the estimate re-run on the same
rendered views; a hand-mounted cell's moved run is rendered again, its shift being of
the re-check's own 1-sigma).

    python bench/drift.py [--seeds 20] [--views 4] [--mount fixed] [--keep DIR]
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

from bench.verify import calibrated_sim_job  # noqa: E402
from service.drift import drift_job  # noqa: E402
from service.verify import gather_and_track  # noqa: E402
from solver.drift import drift_estimate  # noqa: E402
from solver.verification import calibrated_model, perturbed_result  # noqa: E402

SHIFT_SIGMAS = 3.0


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


def _p(report: dict[str, Any]) -> str:
    return " ".join(f"{t['p_value']:8.2g}" for t in report["tests"].values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--mount", choices=["hand", "fixed"], default="hand")
    ap.add_argument("--keep", type=Path, help="keep (and reuse) the seeds' jobs here")
    args = ap.parse_args()
    print(f"mount {args.mount}; re-check {args.views} new views; shift {SHIFT_SIGMAS:g} x "
          "the re-check's 1-sigma per axis; false-alarm rate 1%; "
          "p: intrinsics, rotation, translation")  # fmt: skip
    print("seed | still: verdict   p (3 blocks)          | p, distortion exact       |"
          " moved: true shift mm       estimated mm              verdict")  # fmt: skip
    false_alarms = exact_alarms = found = n = 0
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


if __name__ == "__main__":
    main()
