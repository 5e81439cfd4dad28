"""Seed 001's Fig. 2 and Fig. 3 as tables: accuracy of the stereo closed form on simulated rigs.

Protocol of seed 001, section 6.1: about 40 points, five viewpoints (four
motions) of a rigid stereo rig, general screw or planar motions, Gaussian image
noise of 0.3-2 px, 100 trials, median relative errors of ``alpha``, ``k``,
``u0``, ``v0`` of the left camera (and of the right one). Here for an
OAK-D-like 7.5 cm baseline and a 20 cm one (``sim_backend.stereo_rig``), ``F``
estimated from the noisy matches, motions combined by the median.

- Fig. 2: errors vs noise; general motions with eq. (22) and, with the known
  aspect ratio, eq. (25); planar motions with eq. (25). Seed 001 combined its
  four consecutive motions; the rows "all pairs" combine the 10 pairs of the
  5 views (the solver's default).
- Fig. 3: errors vs the number of consecutive motions combined (1 to 7, an
  8-view trajectory) at 1 px.
- The share of single motions rejected, and why (docs/seed_notes.md: 14-56 %).

``python bench/stereo_accuracy.py [--trials N]`` (default 100; ~10 min at 100).
"""

from __future__ import annotations

import argparse
from collections import Counter
from typing import Any

import numpy as np

from sim_backend.stereo_rig import OAKD_BASELINE_M, WIDE_BASELINE_M, seed001_scene
from solver.documents.observations import parse_observations
from solver.stereo import PARAMETERS, solve_stereo

NOISE_PX = (0.3, 0.5, 1.0, 1.5, 2.0)
BASELINES = (OAKD_BASELINE_M, WIDE_BASELINE_M)
CASES = (  # (motion, formula, pairs)
    ("general", "eq22", "consecutive"),
    ("general", "eq25", "consecutive"),
    ("planar", "eq25", "consecutive"),
    ("general", "eq22", "all"),
    ("general", "eq25", "all"),
    ("planar", "eq25", "all"),
)


def relative_errors(intrinsics: dict[str, Any], K: np.ndarray) -> np.ndarray:
    """Seed 001, section 6.1: ``|x - x*| / |x|`` for alpha, k, u0, v0."""
    true = np.array([K[0, 0], K[1, 1] / K[0, 0], K[0, 2], K[1, 2]])
    est = np.array([intrinsics[p] for p in PARAMETERS])
    return np.abs(est - true) / np.abs(true)


def run_trials(
    motion: str,
    baseline: float,
    noise: float,
    trials: int,
    formula: str,
    pairs: str,
    n_views: int = 5,
    view_counts: tuple[int, ...] | None = None,
) -> dict[str, Any]:
    """Median errors over ``trials`` scenes; with ``view_counts``, one entry per number of
    leading views of an ``n_views`` trajectory."""
    counts = view_counts or (n_views,)
    errors: dict[int, dict[str, list[np.ndarray]]] = {c: {"left": [], "right": []} for c in counts}
    failures = dict.fromkeys(counts, 0)
    reasons: Counter[str] = Counter()
    singles = 0
    for trial in range(trials):
        rng = np.random.default_rng(10_000 + trial)
        doc, truth = seed001_scene(rng, motion, baseline, noise, n_views=n_views)
        for c in counts:
            sub = dict(doc, views=doc["views"][:c])
            result = solve_stereo(parse_observations(sub), formula=formula, pairs=pairs)
            if c == counts[-1]:
                for m in result["diagnostics"].get("motions", []):
                    for cam in ("left", "right"):
                        singles += 1
                        reasons.update(m[cam]["reasons"] or ["valid"])
            if result["verdict"] != "ok":
                failures[c] += 1
                continue
            for cam, K in (("left", truth.rig.left.K), ("right", truth.rig.right.K)):
                errors[c][cam].append(relative_errors(result["intrinsics"][cam], K))
    medians = {
        c: {cam: np.median(v, axis=0) if v else np.full(4, np.nan) for cam, v in e.items()}
        for c, e in errors.items()
    }
    return {"medians": medians, "failures": failures, "reasons": reasons, "singles": singles}


def _row(label: str, med: dict[str, np.ndarray], failures: int) -> str:
    cells = " ".join(f"{100 * x:6.2f}" for x in med["left"])
    cells_r = " ".join(f"{100 * x:6.2f}" for x in med["right"])
    return f"{label:>22s} | {cells} | {cells_r} | {failures:4d}"


HEADER = (
    f"{'':>22s} | {'left camera, rel. error %':^27s} | "
    f"{'right camera':^27s} | fail\n"
    f"{'':>22s} | {'alpha':>6s} {'k':>6s} {'u0':>6s} {'v0':>6s} | "
    f"{'alpha':>6s} {'k':>6s} {'u0':>6s} {'v0':>6s} |"
)


def fig2(trials: int) -> None:
    print(f"Fig. 2: median relative errors (%) vs image noise, {trials} trials, 5 views")
    for motion, formula, pairs in CASES:
        for baseline in BASELINES:
            print(
                f"\n{motion} motions, {formula}, {pairs} pairs, "
                f"baseline {100 * baseline:.1f} cm, F estimated"
            )
            print(HEADER)
            reasons: Counter[str] = Counter()
            singles = 0
            for noise in NOISE_PX:
                out = run_trials(motion, baseline, noise, trials, formula, pairs)
                print(_row(f"{noise:.1f} px", out["medians"][5], out["failures"][5]))
                reasons += out["reasons"]
                singles += out["singles"]
            valid = reasons.pop("valid", 0)
            top = ", ".join(f"{r} {100 * n / singles:.0f}%" for r, n in reasons.most_common(4))
            print(f"single motions rejected (all noise levels): {100 * (1 - valid / singles):.0f}%")
            print(f"  reasons: {top}")


def fig3(trials: int) -> None:
    print(f"\nFig. 3: median relative errors (%) vs motions combined, 1 px, {trials} trials")
    for motion, formula in (("general", "eq22"), ("general", "eq25"), ("planar", "eq25")):
        for baseline in BASELINES:
            print(f"\n{motion} motions, {formula}, baseline {100 * baseline:.1f} cm")
            print(HEADER)
            out = run_trials(
                motion,
                baseline,
                1.0,
                trials,
                formula,
                "consecutive",
                n_views=8,
                view_counts=tuple(range(2, 9)),
            )
            for c in range(2, 9):
                print(_row(f"{c - 1} motion(s)", out["medians"][c], out["failures"][c]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--only", choices=["fig2", "fig3"])
    args = parser.parse_args()
    if args.only != "fig3":
        fig2(args.trials)
    if args.only != "fig2":
        fig3(args.trials)


if __name__ == "__main__":
    main()
