"""Where the 12 x 132 refine spends its time, stage by stage, and how much it varies (issue 14).

``bench/refine_speed.py`` times the whole ``solve_refine``; this splits one solve of the
same scene (seed 000's, ``default_rng(seed)``) into its stages, each timed by wrapping
the stage's function (CPU time, ``time.process_time``, best of N for the whole solve,
the split of that best run):

- ``checks``: the observations flattened and checked (``_checked_problem``);
- ``start``: the closed form (``_start``);
- ``fits``: every Levenberg-Marquardt stage, with its iterations and evaluations
  (residual-only and with the Jacobian: ``Objective._compute`` calls);
- ``score test``: the distortion model's score test (``predicted_bic_gain``);
- ``pose screen``: the robot-pose model's screen and prior (default poses only: the
  rest of ``fit_pose_prior`` beyond its fits);
- ``at solution``, ``uncertainty``, ``result build``, ``to_jsonable``: the result.

Then, per seed, the whole solve's best CPU ms with its iterations and evaluations, and
the first solve in the process against the best (imports done, a solve of another seed
before it): the figure moves with the seed (the start's distance from the answer) and
with what ran before in the process.

Measured 2026-12-18 (issue 14, h14h), seed 0, exact poses, against main at 2402a3c. The
machine's load went from 0.4 to 22 during the work and CPU milliseconds moved with it by
up to 30 % for the same code (two solves side by side alone: +10-13 %), so the figure
of record is the instruction count of one solve, which does not (valgrind
``--tool=cachegrind --cache-sim=no``, three solves less one, halved; ~7.5 G
instructions/s here, main's 262.6 M = 35 ms at load 0.4):

    | change (cumulative)                                  | exact, M instr | default |
    | main (2402a3c)                                       |  262.6         |  287.9  |
    | rotation_derivatives without np.cross                |  257.6  -1.9 % |         |
    | + the trial after an accepted step with its Jacobian |  240.0  -8.6 % |         |
    | + recentred by SO(3)'s left Jacobian, residual diag. |  235.6 -10.3 % |  257.4  |
    | + recentred's copy sharing the structure and plans   |  231.9 -11.7 % |         |
    | + to_jsonable's float lists, collapsed-view screen   |  228.2 -13.1 % |         |
    | main after h14i's merge (702ea8c)                    |  247.5  -5.7 % |  270.5  |
    | 702ea8c with this branch's changes                   |  216.8 -17.4 % |  238.0  |

Evaluations per seed, main and now (the same stops): 19, 10, 10, 9, 11, 12, 10, 10 for
seeds 0-7; with the Jacobian / residuals only, seed 0 17 / 18 -> 18 / 3, the others
11 / 9 -> 11 / 0 or so. Seed 0 (the bench's scene) is the slowest: its start is 43 % low
in fx (857 against 1503 px), and after four iterations the fit slides along a curved
valley of cx and the hand-eye rotation (cx 710 -> 624 px, wx, wy -0.05 -> -0.12 rad) for
eight more, each Gauss-Newton step meeting its predicted decrease to 1-15 % and the next
linearisation finding more: 15 iterations and 4 rejected steps, against 8-11 and none
on seeds 1-7. Split of seed 0 (load ~15, main -> now, ms): fits 30.4 -> 23.3, score
test 2.8 -> 2.7, start 3.5 -> 3.2, at solution 1.15 -> 0.61, uncertainty 1.9 -> 1.5,
result build and to_jsonable 2.9 -> 2.6, checks 1.40 -> 1.07.

    python bench/refine_stages.py [--poses exact|default] [--seeds 8] [--repeats 7]
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path
from typing import Any

# bench/ holds scripts named like packages (planner.py, service.py): import the packages.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

import solver.documents.result as documents  # noqa: E402
import solver.refine.distortion as distortion  # noqa: E402
import solver.refine.method as method  # noqa: E402
import solver.refine.optimiser as optimiser  # noqa: E402
import solver.refine.pose_prior as pose_prior  # noqa: E402
import solver.refine.result as result  # noqa: E402
from sim_backend import synthetic as syn  # noqa: E402
from solver.documents.observations import parse_observations  # noqa: E402
from solver.refine.jacobian import Objective  # noqa: E402

SPENT: dict[str, float] = {}
COUNTS: dict[str, int] = {}
_ACTIVE: set[str] = set()


def _timed(module: Any, name: str, label: str, exclusive: bool = False) -> None:
    """Wrap ``module.name`` so that its CPU time adds to ``SPENT[label]``, the outermost
    call only (``to_jsonable`` recurses); ``exclusive``: minus the time of the wrapped
    functions it calls."""
    inner = getattr(module, name)

    @functools.wraps(inner)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if label in _ACTIVE:
            return inner(*args, **kwargs)
        t0 = time.process_time()
        before = sum(SPENT.values())
        _ACTIVE.add(label)
        try:
            return inner(*args, **kwargs)
        finally:
            _ACTIVE.discard(label)
            spent = time.process_time() - t0
            if exclusive:
                spent -= sum(SPENT.values()) - before
            SPENT[label] = SPENT.get(label, 0.0) + spent

    setattr(module, name, wrapper)


def instrument() -> None:
    """The stages' functions wrapped where they are called from (module attributes)."""
    _timed(method, "_checked_problem", "checks")
    _timed(method, "_start", "start")
    _timed(optimiser, "_solve_stage", "fits")
    _timed(distortion, "predicted_bic_gain", "score test", exclusive=True)
    _timed(method, "fit_pose_prior", "pose screen", exclusive=True)
    _timed(result, "at_own_solution", "at solution")
    _timed(result, "estimate_uncertainty", "uncertainty")
    _timed(documents, "to_jsonable", "to_jsonable")
    _timed(method, "refinement_result", "result build", exclusive=True)
    compute = Objective._compute

    def counted(self: Objective, x: np.ndarray, with_jacobian: bool) -> Any:
        key = "jacobians" if with_jacobian else "residuals"
        COUNTS[key] = COUNTS.get(key, 0) + 1
        return compute(self, x, with_jacobian)

    Objective._compute = counted  # type: ignore[method-assign]
    lm = optimiser.lm_stage

    def lm_counted(*args: Any, **kwargs: Any) -> Any:
        x, report = lm(*args, **kwargs)
        COUNTS["stages"] = COUNTS.get("stages", 0) + 1
        COUNTS["evaluations"] = COUNTS.get("evaluations", 0) + report.nfev
        return x, report

    optimiser.lm_stage = lm_counted
    # the robot-pose prior's update stage calls its own import of lm_stage (its time is the
    # pose screen's; its stage and evaluations counted with the others)
    pose_prior.lm_stage = lm_counted


def scene(seed: int) -> Any:
    doc, _ = syn.seed000_scene(
        np.random.default_rng(seed), syn.seed000_pinhole_camera(), noise_px=0.5
    )
    return parse_observations(doc)


def solve(obs: Any, poses: str) -> tuple[float, dict[str, float], dict[str, int]]:
    """CPU seconds of one whole solve, its split and its counts."""
    SPENT.clear()
    COUNTS.clear()
    t0 = time.process_time()
    method.solve_refine(obs, robot_pose_sigma=poses)
    return time.process_time() - t0, dict(SPENT), dict(COUNTS)


def best(obs: Any, poses: str, repeats: int) -> tuple[float, dict[str, float], dict[str, int]]:
    return min((solve(obs, poses) for _ in range(repeats)), key=lambda run: run[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", default="exact", choices=("exact", "default"))
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    instrument()
    first_obs = scene(1)
    solve(first_obs, args.poses)  # imports and first-call set-up, on another seed
    obs0 = scene(0)
    first, _, _ = solve(obs0, args.poses)
    total, split, counts = best(obs0, args.poses, args.repeats)
    print(f"12x132 seed 0, {args.poses} poses: best of {args.repeats} {1000 * total:.1f} ms CPU")
    print(f"{'stage':14s} | {'ms':>6s} | share")
    for label, spent in split.items():
        print(f"{label:14s} | {1000 * spent:6.2f} | {spent / total:5.0%}")
    rest = total - sum(split.values())
    print(f"{'(the rest)':14s} | {1000 * rest:6.2f} | {rest / total:5.0%}")
    print(
        f"LM stages {counts.get('stages', 0)}, evaluations {counts.get('evaluations', 0)};"
        f" Jacobian / residual-only evaluations {counts.get('jacobians', 0)}"
        f" / {counts.get('residuals', 0)}; first solve of this scene {1000 * first:.1f} ms"
    )
    print(f"\n{'seed':>4s} | {'best ms':>7s} | {'evals':>5s} | jac/res")
    for seed in range(args.seeds):
        t, _, c = best(scene(seed), args.poses, args.repeats)
        jr = f"{c.get('jacobians', 0)}/{c.get('residuals', 0)}"
        print(f"{seed:4d} | {1000 * t:7.1f} | {c.get('evaluations', 0):5d} | {jr}")


if __name__ == "__main__":
    main()
