"""The planner's running time: a plan for a view count, and the fewest-views search.

Wall time of :func:`planner.plan` on the simulated cell's request (the simulated UR5e
at its start, the simulated camera's mount, lens and image) for each view count, and
for a few accuracies (``plan --accuracy``): the views found, the view counts tried
and the time. One core (``OPENBLAS_NUM_THREADS=1``); on a shared machine the figures
are upper bounds.

    python bench/planner_time.py [--views 3,5,8,12,20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from planner import plan  # noqa: E402
from service.calibration import plan_request_for  # noqa: E402
from sim_backend.arm import SimArm  # noqa: E402
from sim_backend.camera import SimCamera  # noqa: E402

ACCURACIES = (
    "0.1deg,1mm,0.2%",
    "0.03deg,0.1mm,0.03%",
    "0.004deg,0.02mm,0.002%",
    "0.002deg",
    "0.0005deg",
)
"""The issue's example, and goals that take more views at the bound since issue 13 (the
whole image tracked: 0.004 deg, 0.02 mm, 0.002 % take about 10 views), or none."""


def timed(request) -> tuple[float, object]:
    t0 = time.perf_counter()
    result = plan(request)
    return time.perf_counter() - t0, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", default="3,5,8,12,20")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    arm = SimArm()
    request = plan_request_for(arm, SimCamera(arm, seed=0), n_views=8, seed=0)
    print("\n## Planning time, the simulated cell\n")
    print(f"| views | verdict | best of {args.repeats} s | median of {args.repeats} s |")
    print("|---|---|---|---|")
    for n in (int(v) for v in args.views.split(",")):
        runs = [timed(replace(request, n_views=n)) for _ in range(args.repeats)]
        times = sorted(t for t, _ in runs)
        print(f"| {n} | {runs[0][1].verdict} | {times[0]:.2f} | {times[len(times) // 2]:.2f} |")
    print("\n## The fewest views for an accuracy (plan --accuracy)\n")
    print("| accuracy | verdict | views | view counts tried | s |")
    print("|---|---|---|---|---|")
    for accuracy in ACCURACIES:
        seconds, result = timed(replace(request, accuracy=accuracy))
        search = result.predicted["accuracy"]
        tried = ", ".join(search["worst_ratio_by_views"])
        print(f"| {accuracy} | {result.verdict} | {search['views']} | {tried} | {seconds:.1f} |")


if __name__ == "__main__":
    main()
