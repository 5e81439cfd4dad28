"""Planned against random motions: hand-eye rotation accuracy of the affine method
(seed 000) vs the number of views, and the planner's own running time.

For each number of views, ``--starts`` start poses of a UR5e (tool down, 40-60 cm
up, scene 45-55 cm below) are planned with :func:`planner.plan`; "random"
motions of the same size replace each planned view by one of the same tilt of
the line of sight (30 degrees, or what the planner fell back to), a random
azimuth, a random roll of up to the planner's roll and the planner's image shift
in a random direction (reachability is not required of them). Every set is
observed by an exact affine camera equivalent to the 60-degree lens at 0.5 px
(``--trials`` noise draws, 100 points on a 5x4x4 cm box) and solved with
:func:`solver.affine.solve_affine_arrays`; the table gives the median and 90th
percentile of the rotation error over all sets and draws, the share of solves
refused or flipped (error > 90 degrees, counted in the percentiles too), and the
noise-free error through a pinhole camera of the same field of view (the affine
bias, median). Planning time is wall time per plan.

    python bench/planner.py [--trials 20] [--starts 5] [--noise 0.5]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

# This script is named like the package it measures: import the package, not itself.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from planner import PlanRequest, plan  # noqa: E402
from planner import margins as mg  # noqa: E402
from planner.predict import SceneModel, observe, rotation_error_deg  # noqa: E402
from planner.request import setup_for as _setup  # noqa: E402
from planner.views import StartFrame, ViewDesign, designed_camera_pose  # noqa: E402
from sim_backend.synthetic import SEED000_BOX_M, AffineCamera, box_faces_scene  # noqa: E402
from solver.affine import solve_affine_arrays  # noqa: E402
from solver.poses import pose_to_matrix  # noqa: E402

VIEWS = (3, 4, 5, 6, 8, 10, 12, 16, 20)


def starts(rng: np.random.Generator, k: int) -> list[list[float]]:
    out = []
    for _ in range(k):
        R = Rotation.from_rotvec(rng.normal(0, 0.1, 3)) * Rotation.from_rotvec([math.pi, 0, 0])
        xy = rng.uniform(0.3, 0.45) * np.array([1.0, rng.uniform(-0.5, 0.5)])
        out.append([*xy, rng.uniform(0.4, 0.6), *R.as_rotvec()])
    return [[float(v) for v in p] for p in out]


def random_like(
    T_base_tcp: np.ndarray, design: dict, scene: SceneModel, rng: np.random.Generator
) -> np.ndarray:
    """Views of the planned sizes (tilt, roll magnitude, shift length), random directions."""
    start = StartFrame.of(T_base_tcp[0] @ np.linalg.inv(scene.T_camera_tcp), scene.centre_base)
    views = [T_base_tcp[0]]
    for v in design["views"]:
        shift = float(np.hypot(*v["shift_px"]))
        turn = rng.uniform(0, 2 * np.pi)
        d = ViewDesign(
            math.radians(v["tilt_deg"]),
            rng.uniform(0, 2 * np.pi),
            rng.uniform(-1, 1) * math.radians(mg.MAX_ROLL_DEG),
            (shift * math.cos(turn), shift * math.sin(turn)),
        )
        T_cam = designed_camera_pose(start, scene.camera, d)
        views.append(T_cam @ scene.T_camera_tcp)
    return np.stack(views)


def accuracy(
    T_base_tcp: np.ndarray, scene: SceneModel, noise: float, trials: int, rng: np.random.Generator
) -> tuple[list[float], int, float | None]:
    """Rotation errors (refusals as 180 deg), refusals, and the noise-free pinhole error."""
    T_cam = scene.camera_poses(T_base_tcp)
    depth = float((np.linalg.inv(T_cam[0]) @ np.append(scene.centre_base, 1.0))[2])
    camera = AffineCamera(np.diag(scene.camera.focal_px / depth), scene.camera.centre_px)
    errors, refused = [], 0
    for _ in range(trials):
        points = box_faces_scene(rng, mg.PREDICTION_TRACKS, SEED000_BOX_M, scene.centre_base)
        uv = observe(T_cam, points, camera) + rng.normal(0, noise, (len(T_cam), len(points), 2))
        sol = solve_affine_arrays(uv, T_base_tcp)
        if sol.verdict != "ok" or sol.R_camera_tcp is None:
            refused += 1
            errors.append(180.0)
        else:
            errors.append(rotation_error_deg(sol.R_camera_tcp, scene.T_camera_tcp[:3, :3]))
    points = box_faces_scene(rng, mg.PREDICTION_TRACKS, SEED000_BOX_M, scene.centre_base)
    sol = solve_affine_arrays(observe(T_cam, points, scene.pinhole_camera()), T_base_tcp)
    bias = (
        rotation_error_deg(sol.R_camera_tcp, scene.T_camera_tcp[:3, :3])
        if sol.verdict == "ok" and sol.R_camera_tcp is not None
        else None
    )
    return errors, refused, bias


def summary(errors: list[float], refused: int, biases: list[float | None]) -> str:
    e = np.asarray(errors)
    ok_bias = [b for b in biases if b is not None]
    bias = f"{np.median(ok_bias):6.2f}" if ok_bias else "   -  "
    return (
        f"{np.median(e):7.3f} {np.percentile(e, 90):7.3f} {100 * refused / len(e):5.1f} "
        f"{100 * np.mean((e > 90) & (e < 180)):5.1f} {bias}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument("--noise", type=float, default=0.5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    start_poses = starts(rng, args.starts)
    print(
        f"UR5e, {args.starts} starts, {args.trials} noise draws per set, {args.noise} px, "
        f"{mg.PREDICTION_TRACKS} points on a 5x4x4 cm box at ~50 cm, 60x47 deg lens\n"
    )
    head = "       planned motions                       | random motions of the same size"
    cols = (
        "views    med     p90 refus%  flip%   bias |     med     p90 refus%  flip%   bias "
        "| plan s pred med"
    )
    print(head)
    print(cols)
    print("-" * len(cols))
    for n in VIEWS:
        planned_e, planned_r, planned_b = [], 0, []
        random_e, random_r, random_b = [], 0, []
        times, predicted = [], []
        for k, start in enumerate(start_poses):
            request = PlanRequest(
                start_pose=start,
                n_views=n,
                scene_distance=0.45 + 0.1 * k / max(1, args.starts - 1),
                scene_radius=float(np.linalg.norm(SEED000_BOX_M)) / 2,
                noise_px=args.noise,
                seed=k,
            )
            t0 = time.perf_counter()
            result = plan(request)
            times.append(time.perf_counter() - t0)
            if result.verdict != "ok":
                continue
            predicted.append(result.predicted["rotation_error_deg"])
            scene = _setup(request).scene
            T = np.stack([pose_to_matrix(p) for p in result.poses])
            e, r, b = accuracy(T, scene, args.noise, args.trials, rng)
            planned_e += e
            planned_r += r
            planned_b.append(b)
            T_rand = random_like(T, result.predicted["design"], scene, rng)
            e, r, b = accuracy(T_rand, scene, args.noise, args.trials, rng)
            random_e += e
            random_r += r
            random_b.append(b)
        print(
            f"{n:5d}  {summary(planned_e, planned_r, planned_b)} | "
            f"{summary(random_e, random_r, random_b)} | {np.median(times):6.2f}  "
            f"{np.median(predicted):7.3f}"
        )
    print(
        "\nmed/p90: hand-eye rotation error (deg), refusals counted as 180; refus%: solver "
        "verdict not ok;\nflip%: solved but > 90 deg off; bias: noise-free error through a "
        "pinhole camera (deg, median);\nplan s: planning time (s, median); pred med: the "
        "planner's predicted median error (deg)."
    )


if __name__ == "__main__":
    main()
