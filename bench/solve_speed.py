"""Speed of one affine solve (seed 000) vs views and points; stereo rows when available.

Times ``solve_affine_arrays`` (the method on arrays: factorization, outlier
rejection, eqs. (9)-(10), LQ) and, for the seed-000 size, the whole
document path (``solve_affine`` on parsed observations, result assembly).
Run on one core: ``taskset -c 0 python bench/solve_speed.py``. Target: 12
views x 132 points under 1 ms median, cost linear in points.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np

from sim_backend.synthetic import seed000_scene
from solver.affine import solve_affine, solve_affine_arrays
from solver.documents.observations import complete_tracks, parse_observations


def median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def affine_rows() -> None:
    print("affine solve (solve_affine_arrays), median of repeated runs")
    print(f"{'views':>5s} {'points':>6s} | {'median ms':>9s} | {'us/point':>8s}")
    for n_views, n_points in [
        (3, 132),
        (6, 132),
        (12, 132),
        (25, 132),
        (50, 132),
        (12, 10),
        (12, 100),
        (12, 500),
        (12, 1000),
        (12, 2000),
    ]:
        doc, _ = seed000_scene(
            np.random.default_rng(0), n_views=n_views, n_points=n_points, noise_px=0.5
        )
        obs = parse_observations(doc)
        _, uv = complete_tracks(obs.views)
        T = obs.T_base_tcp_all()
        repeats = 200 if n_points <= 500 else 50
        t = median_time(lambda uv=uv, T=T: solve_affine_arrays(uv, T), repeats)
        print(f"{n_views:5d} {n_points:6d} | {1000 * t:9.3f} | {1e6 * t / n_points:8.2f}")
    doc, _ = seed000_scene(np.random.default_rng(0), noise_px=0.5)
    obs = parse_observations(doc)
    t_doc = median_time(lambda: solve_affine(obs), 200)
    t_parse = median_time(lambda: parse_observations(doc), 200)
    print(
        f"\n12 x 132 document path: solve_affine {1000 * t_doc:.3f} ms, "
        f"parse_observations {1000 * t_parse:.3f} ms"
    )


def stereo_rows() -> None:
    path = Path(__file__).with_name("stereo_speed.py")
    if not path.exists():
        return
    spec = importlib.util.spec_from_file_location("stereo_speed", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    print("\nstereo closed form")
    module.main()


if __name__ == "__main__":
    affine_rows()
    stereo_rows()
