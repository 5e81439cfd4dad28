"""Seed 000's experiment in simulation (section 6): accuracy of the affine method vs noise.

12 views, 132 points on a 5x4x4 cm box at 50 cm; an exact affine camera and a
1500 px pinhole camera; both forms of eq. (10). Prints medians and 90th
percentiles of the hand-eye rotation error, aspect-ratio and skew errors and
the point RMS over ``--trials`` trials per row.

    python bench/affine_accuracy.py [--trials 100]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import seed000_affine_camera, seed000_pinhole_camera, seed000_scene
from solver.affine import solve_affine
from solver.documents.observations import parse_observations

NOISES_PX = (0.0, 0.3, 0.5, 1.0, 2.0)


def trial(seed: int, camera_kind: str, noise: float, eq10: str) -> tuple[float, ...] | None:
    rng = np.random.default_rng(seed)
    camera = seed000_pinhole_camera() if camera_kind == "pinhole" else seed000_affine_camera(rng)
    doc, truth = seed000_scene(rng, camera=camera, noise_px=noise)
    result = solve_affine(parse_observations(doc), eq10=eq10)
    if result["verdict"] != "ok":
        return None
    R = np.array(result["hand_eye"]["R_camera_tcp"])
    rot = np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude())
    ids = list(result["points_tcp"])
    est = np.array([result["points_tcp"][i] for i in ids])
    true = truth.points_tcp1()[[truth.track_ids.index(i) for i in ids]]
    pts_mm = 1000 * np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1)))
    if camera_kind == "pinhole":
        true_aspect, true_skew = camera.K[1, 1] / camera.K[0, 0], 0.0
    else:
        A = camera.A
        true_aspect, true_skew = A[1, 1] / A[0, 0], A[1, 0] / A[1, 1]
    intr = result["intrinsics"]
    return (
        rot,
        100 * abs(intr["aspect_ratio"] / true_aspect - 1),
        abs(intr["skew"] - true_skew),
        pts_mm,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    args = parser.parse_args()
    header = (
        f"{'camera':8s} {'eq10':11s} {'noise':>5s} | {'rot med':>8s} {'rot p90':>8s} | "
        f"{'aspect% med':>11s} {'p90':>6s} | {'skew med':>8s} {'p90':>7s} | "
        f"{'pts mm med':>10s} {'p90':>7s} | {'not ok':>6s}"
    )
    print(f"seed 000 scene, 12 views x 132 points, {args.trials} trials per row\n")
    print(header)
    print("-" * len(header))
    for camera_kind in ("affine", "pinhole"):
        for eq10 in ("substituted", "paper"):
            for noise in NOISES_PX:
                rows = [trial(s, camera_kind, noise, eq10) for s in range(args.trials)]
                good = np.array([r for r in rows if r is not None])
                failed = len(rows) - len(good)
                med, p90 = np.median(good, axis=0), np.percentile(good, 90, axis=0)
                print(
                    f"{camera_kind:8s} {eq10:11s} {noise:5.1f} | {med[0]:8.3f} {p90[0]:8.3f} | "
                    f"{med[1]:11.3f} {p90[1]:6.3f} | {med[2]:8.4f} {p90[2]:7.4f} | "
                    f"{med[3]:10.3f} {p90[3]:7.3f} | {failed:6d}"
                )
    print("\nrot: hand-eye rotation error (deg); aspect: |fy/fx error| (%); skew: |b/c error|;")
    print("pts: RMS error of the points in the TCP frame of view 1 (mm).")


if __name__ == "__main__":
    main()
