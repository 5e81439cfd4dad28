"""How often a stereo plan (seed 001) fails where a mono plan (seed 000) succeeds, by the
number of views.

Random starts as the planner's property tests draw them (every UR model, 35-60 % of
its reach out and 30-60 % up, a tool-down orientation at a random yaw leaning up to
0.25 rad, the scene 35-65 % of the reach away, a start the arm can be at); for every
start whose affine plan is ``ok`` the stereo plan of the same request is made, and
the table gives the share refused, with the verdicts. Before
``planner.design.opposite_corner_designs``: 13 of 300 3-view starts refused
(seed 1, all ``degenerate_motion``: one good view pair of three); after: 0 of 300
(seed 1) and 0 of 150 (seed 2); 4 views: 0 of 60.

    python bench/stereo_plans.py [--starts 300] [--views 3 4] [--seed 1]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

# bench/planner.py is named like the package: import the package, not the script beside us.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from planner import PlanRequest, plan  # noqa: E402
from planner.kinematics import UR_MODELS, get_model, inverse  # noqa: E402
from solver.poses import pose_to_matrix  # noqa: E402


def random_request(rng: np.random.Generator, n_views: int) -> PlanRequest | None:
    """A start drawn like tests/planner/test_planner.py's ``requests`` (None: unreachable)."""
    robot = str(rng.choice(sorted(UR_MODELS)))
    reach = get_model(robot).reach
    rho, azimuth = rng.uniform(0.35, 0.6) * reach, rng.uniform(0, 2 * math.pi)
    height, yaw = rng.uniform(0.3, 0.6) * reach, rng.uniform(0, 2 * math.pi)
    R = (
        Rotation.from_rotvec(rng.uniform(-0.25, 0.25, 3))
        * Rotation.from_euler("z", yaw)
        * Rotation.from_rotvec([math.pi, 0, 0])
    )
    start = [rho * math.cos(azimuth), rho * math.sin(azimuth), height, *R.as_rotvec()]
    if inverse(get_model(robot), pose_to_matrix(start)) is None:
        return None
    return PlanRequest(
        start_pose=[float(v) for v in start],
        robot=robot,
        scene_distance=float(rng.uniform(0.35, 0.65) * reach),
        n_views=n_views,
        method="affine",
        seed=int(rng.integers(0, 100)),
    )


def failure_rate(rng: np.random.Generator, n_views: int, n_starts: int) -> tuple[int, Counter]:
    """Starts with an ``ok`` mono plan tried, and the stereo verdicts that were not ``ok``."""
    tried, failed = 0, Counter()
    while tried < n_starts:
        request = random_request(rng, n_views)
        if request is None or plan(request).verdict != "ok":
            continue
        tried += 1
        stereo = plan(replace(request, method="stereo"))
        if stereo.verdict != "ok":
            failed[stereo.verdict] += 1
    return tried, failed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=300)
    ap.add_argument("--views", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    print(f"{'views':>5} {'mono ok':>8} {'stereo refused':>15} {'share':>7}  verdicts")
    for n in args.views:
        tried, failed = failure_rate(np.random.default_rng(args.seed), n, args.starts)
        k = sum(failed.values())
        print(f"{n:>5} {tried:>8} {k:>15} {100 * k / tried:>6.1f}%  {dict(failed)}")


if __name__ == "__main__":
    main()
