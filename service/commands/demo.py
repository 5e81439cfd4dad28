"""``motioncal demo``: the main job on simulated data, printed beside the ground truth.

Until the full routine exists this simulates seed 000's experiment (a 12-view
scene of a 5x4x4 cm box at 50 cm seen by a 1500 px camera), solves it with
the affine method and prints each estimate next to the truth.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial.transform import Rotation

from service.commands.solve import summarise
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.affine import solve_affine
from solver.observations import parse_observations


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="solve a simulated scene and compare with the truth")
    p.add_argument("--noise", type=float, default=0.5, help="pixel noise (px)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--camera", choices=["affine", "pinhole"], default="affine")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    camera = seed000_pinhole_camera() if args.camera == "pinhole" else None
    doc, truth = seed000_scene(rng, camera=camera, noise_px=args.noise)
    result = solve_affine(parse_observations(doc))
    print(
        f"simulated: {len(doc['views'])} views, {len(truth.track_ids)} points, "
        f"{args.camera} camera, {args.noise} px noise\n"
    )
    print(summarise(result))
    if result["verdict"] != "ok":
        return 3
    R = np.array(result["hand_eye"]["R_camera_tcp"])
    err = np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude())
    print("\nagainst the ground truth")
    print(f"  hand-eye rotation error   {err:.3f} deg")
    ids = list(result["points_tcp"])
    est = np.array([result["points_tcp"][i] for i in ids])
    true = truth.points_tcp1()[[truth.track_ids.index(i) for i in ids]]
    rms_mm = 1000 * np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1)))
    print(f"  point RMS error           {rms_mm:.3f} mm")
    if hasattr(truth.camera, "A"):
        A = truth.camera.A
        print(
            f"  true aspect ratio fy/fx   {A[1, 1] / A[0, 0]:.4f}  "
            f"(estimated {result['intrinsics']['aspect_ratio']:.4f})"
        )
        print(
            f"  true skew b/c             {A[1, 0] / A[1, 1]:+.4f}  "
            f"(estimated {result['intrinsics']['skew']:+.4f})"
        )
    return 0
