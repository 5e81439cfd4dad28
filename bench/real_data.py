"""Real data: target-free against board-based, side by side with the 1-sigma (issue 13,
item 6).

1. robot_cal_tools' 10x10 dot grid (tests/data/robot_cal_tools_10x10: 15 real images
   and robot poses): per parameter OpenCV's two stages (``calibrateCamera``, then
   ``calibrateHandEye``'s best method through the robot poses; no 1-sigma), the
   ``target`` method (the board's geometry, joint refinement) and the target-free
   ``refine`` (the same dots as unknown scene points), each with its 1-sigma, the
   disagreement in combined sigma (solver/board_check.py) and the authors' own
   intrinsics; then the robot-pose error each fit estimates.
2. The check itself on synthetic scenes (seed 000's box, 0.3 px, its points also a
   board): how often a right board is flagged (false alarms) and how often a board
   stated 5 % too large is (detections), over ``--seeds`` seeds.

    python bench/real_data.py [--seeds 20] [--skip-synthetic]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from sim_backend.rct_dataset import load_rct_dataset  # noqa: E402
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene  # noqa: E402
from solver.board_check import DISAGREEMENT_WARNING  # noqa: E402
from solver.documents.observations import parse_observations  # noqa: E402
from solver.target import solve_target  # noqa: E402

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "robot_cal_tools_10x10"


def _fmt(value: float | None, sigma: float | None = None, digits: int = 2) -> str:
    if value is None:
        return "-"
    text = f"{value:.{digits}f}"
    return text if sigma is None else f"{text} ± {sigma:.{digits}f}"


def _opencv_rows(baseline: dict) -> dict[str, float]:
    """OpenCV's answer: calibrateCamera's K, and calibrateHandEye's method with the lowest
    reprojection RMS through the robot poses."""
    K = np.array(baseline["calibrate_camera"]["K"])
    best = min(baseline["hand_eye"].values(), key=lambda h: h["reprojection_rms_px"])
    t = 1e3 * np.array(best["t_camera_tcp"])
    rows = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    rows.update({f"t_camera_tcp {a}": t[k] for k, a in enumerate("xyz")})
    rows["R_camera_tcp"] = np.array(best["R_camera_tcp"])
    return rows


def real_table() -> None:
    recorded = load_rct_dataset(DATA)
    obs = parse_observations(recorded.observations)
    t0 = time.perf_counter()
    target = solve_target(obs)
    seconds = time.perf_counter() - t0
    check = target["diagnostics"]["board_check"]
    opencv = _opencv_rows(target["baseline"])
    ref = recorded.intrinsics_reference
    n_views, n_points = len(obs.views), sum(len(v.points) for v in obs.views)
    print(f"## robot_cal_tools 10x10: {n_views} views, {n_points} image points "
          f"(target + target-free solve and check: {seconds:.1f} s)\n")  # fmt: skip
    print("| parameter | OpenCV 2-stage | target (board) | refine (target-free) "
          "| board - free | sigmas | authors |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for row in check["rows"]:
        name, unit = row["name"], row["unit"]
        sigma_b, sigma_f = row["sigma_board"], row["sigma_target_free"]
        cv = opencv.get(name)
        if name.startswith("rotation about camera"):
            k = "xyz".index(name[-1])
            R_free = _free_rotation(target, check)
            w = np.degrees(Rotation.from_matrix(opencv["R_camera_tcp"] @ R_free.T).as_rotvec())
            cv = w[k]  # OpenCV's rotation against the target-free one, per camera axis
        if name.startswith(
            "rotation about camera"
        ):  # the free one is the reference: its own 1-sigma
            sigma_f = row["sigma_target_free"]
        print(
            f"| {name} ({unit}) | {_fmt(cv)} | {_fmt(row['board'], sigma_b)} "
            f"| {_fmt(row['target_free'], sigma_f)} | {_fmt(row['difference'])} "
            f"| {_fmt(row['sigmas'], digits=1)} | {_fmt(ref.get(name))} |"
        )
    pose = check["robot_pose_error"] or {}
    measured = target["diagnostics"].get("robot_pose_measured") or {}
    print(
        f"\nrotation rows: board's (and OpenCV's) rotation against the target-free one, "
        f"per camera axis; combined 1-sigma {[_fmt(r['sigma']) for r in check['rows'][:3]]}"
    )
    print(
        f"robot-pose error: target-free estimate {_fmt(pose.get('deg'), digits=3)} deg / "
        f"{_fmt(pose.get('mm'))} mm per view; the board's implied corrections "
        f"{_fmt(measured.get('sigma_deg'), digits=3)} deg / {_fmt(measured.get('sigma_mm'))} mm"
    )
    print(f"warnings: {target['warnings']}")
    print(f"disagreeing beyond {check['threshold_sigmas']:g} sigma: {check['disagreeing']}\n")


def _free_rotation(target: dict, check: dict) -> np.ndarray:
    """The target-free ``R_camera_tcp``, from the board's and their difference."""
    w = np.radians([r["board"] for r in check["rows"][:3]])
    R_board = np.array(target["hand_eye"]["R_camera_tcp"])
    return Rotation.from_rotvec(w).as_matrix().T @ R_board


def synthetic_table(seeds: int) -> None:
    counts = {1.0: 0, 1.05: 0}
    worst: dict[float, list[float]] = {1.0: [], 1.05: []}
    for seed in range(seeds):
        doc, truth = seed000_scene(
            np.random.default_rng(seed), camera=seed000_pinhole_camera(), noise_px=0.3
        )
        for scale in counts:
            d = copy.deepcopy(doc)
            d["target"] = {"name": "box", "points": {
                t: (scale * p).tolist()
                for t, p in zip(truth.track_ids, truth.points_base, strict=True)}}  # fmt: skip
            res = solve_target(parse_observations(d))
            rows = res["diagnostics"]["board_check"]["rows"]
            counts[scale] += DISAGREEMENT_WARNING in res["warnings"]
            worst[scale].append(max(abs(r["sigmas"]) for r in rows))
    print(f"## the check on synthetic scenes ({seeds} seeds, seed 000's box, 0.3 px)\n")
    print("| board | flagged | median largest disagreement (sigma) |")
    print("|---|---|---|")
    for scale, label in ((1.0, "right"), (1.05, "stated 5 % too large")):
        print(f"| {label} | {counts[scale]} / {seeds} | {np.median(worst[scale]):.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--skip-synthetic", action="store_true")
    args = parser.parse_args()
    real_table()
    if not args.skip_synthetic:
        synthetic_table(args.seeds)


if __name__ == "__main__":
    main()
