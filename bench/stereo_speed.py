"""Speed of seed 001's stereo closed form: time per motion and per 5-view solve.

"Per motion" is one pair of views for both cameras: the two collineations
(:func:`solver.stereo.motion_geometry`, with their mismatch checks) and the two
closed forms with their checks (:func:`solver.stereo.closed_form_estimate`), on
reconstructions already made. "Per solve" is the whole document path of
:func:`solver.stereo.solve_stereo` (matches, F, the canonical frames, every
motion, combination, result document). Target: under 2 ms per motion for 40
points. Run on one core: ``taskset -c 0 python bench/stereo_speed.py``;
:func:`stereo_rows` returns the rows for ``bench/solve_speed.py``.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from solve_speed import median_time

from sim_backend.stereo_rig import WIDE_BASELINE_M, seed001_scene
from solver.documents.observations import Observations, parse_observations
from solver.stereo import closed_form_estimate, motion_geometry, solve_stereo, stereo_matches
from solver.stereo.epipolar import canonical_frame, hartley_normalisation

Row = tuple[str, int, int, float, float, float]
"""what, points per view, motions, median wall ms, mean CPU ms, CPU ms per motion."""
HEADER = (
    f"{'what':42s} {'points':>6s} {'motions':>7s} | {'wall ms':>8s} | {'cpu ms':>8s} | "
    f"{'cpu ms/motion':>13s}"
)


def timings(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall time and mean CPU time (``time.process_time``, which a busy shared
    machine disturbs less) of ``fn``, in milliseconds."""
    wall = median_time(fn, repeats)
    t0 = time.process_time()
    for _ in range(repeats):
        fn()
    return 1e3 * wall, 1e3 * (time.process_time() - t0) / repeats


def _scene(n_points: int, motion: str = "general") -> tuple[Observations, np.ndarray]:
    doc, truth = seed001_scene(
        np.random.default_rng(0), motion, WIDE_BASELINE_M, 0.5, n_points=n_points
    )
    return parse_observations(doc), truth.rig.fundamental_matrix()


def one_motion(obs: Observations, F: np.ndarray, formula: str = "eq22") -> Callable[[], None]:
    """The per-motion work of views 0 and 1, both cameras, as a callable."""
    sm = stereo_matches(obs)
    Tl, Tr = hartley_normalisation(sm.x_left), hartley_normalisation(sm.x_right)
    frames = {"left": canonical_frame(F, Tl, Tr)}
    frames["right"] = frames["left"].swapped()
    px = {"left": 1.0 / Tl[0, 0], "right": 1.0 / Tr[0, 0]}
    shared = sorted(set(obs.views[0].points_right) & set(obs.views[1].points_right))
    data = {}
    for cam in frames:
        xs = []
        for i in (0, 1):
            v = obs.views[i]
            a = np.array([v.points[t] for t in shared])
            b = np.array([v.points_right[t] for t in shared])
            xs.append(frames[cam].reconstruct(*((a, b) if cam == "left" else (b, a))))
        data[cam] = xs
    k = obs.priors.aspect_ratio

    def run() -> None:
        for cam, (M1, M2) in data.items():
            geo = motion_geometry(M1, M2, frames[cam], px[cam])
            closed_form_estimate(geo, frames[cam], formula, k)

    return run


def stereo_rows(repeats: int = 30) -> list[Row]:
    """Timing rows: per motion vs points, and per 5-view solve."""
    rows: list[Row] = []
    cases = [("general", "eq22", n) for n in (20, 40, 100, 200)] + [("planar", "eq25", 40)]
    for motion, formula, n_points in cases:
        obs, F = _scene(n_points, motion)
        wall, cpu = timings(one_motion(obs, F, formula), repeats * 3)
        rows.append((f"one motion, both cameras, {motion}, {formula}", n_points, 1, wall, cpu, cpu))
    for motion in ("general", "planar"):
        obs, F = _scene(40, motion)
        for pairs, n in (("consecutive", 4), ("all", 10)):
            wall, cpu = timings(
                lambda obs=obs, F=F, p=pairs: solve_stereo(obs, F=F, pairs=p), repeats
            )
            rows.append((f"5-view solve, {motion}, given F, {pairs}", 40, n, wall, cpu, cpu / n))
        wall, cpu = timings(lambda obs=obs: solve_stereo(obs), repeats)
        rows.append((f"5-view solve, {motion}, F estimated, all", 40, 10, wall, cpu, cpu / 10))
    return rows


def format_rows(rows: list[Row]) -> str:
    lines = [HEADER]
    for what, points, motions, wall, cpu, per in rows:
        lines.append(
            f"{what:42s} {points:6d} {motions:7d} | {wall:8.3f} | {cpu:8.3f} | {per:13.3f}"
        )
    return "\n".join(lines)


def main() -> None:
    print("stereo closed form (seed 001)")
    print(format_rows(stereo_rows()))


if __name__ == "__main__":
    main()
