"""Speed of the whole default ``refine`` against OpenCV's ``calibrateCamera`` (issue 14).

Per problem, in one run and on the same detections: the whole default
``solve_refine`` (start, distortion selection, robust refit, uncertainty,
result) with the robot-pose model (``robot_pose_sigma="default"``) and with
exact poses, and ``cv2.calibrateCamera`` (default flags, the board geometry
given, which the target-free refinement does not have). Each figure is the
best of N of the process CPU time (``time.process_time``, the machine is
shared) with the wall time beside it. The problems:

- ``12x132``: seed 000's scene (a 5x4x4 cm box at 50 cm, 1500 px pinhole,
  0.5 px noise); no ``calibrateCamera`` (its points are not coplanar and
  OpenCV needs a planar board or a given K for a 3-D one);
- ``15x100 real``: the robot_cal_tools dot grid (tests/data), real detections
  and real robot poses;
- ``30x476``: a 28 x 17 checkerboard-like grid (15 mm pitch) seen from 30
  views at 50 cm with distortion and 0.3 px noise;
- ``50x2000``: a 50 x 40 grid (5 mm pitch) from 50 views, plus its peak
  memory (tracemalloc of numpy and Python, and the process's peak RSS).

``today`` is the solver this issue replaced (scipy ``least_squares``:
trust-region reflective with ``lsmr``, MINPACK for small problems), or any
commit given with ``--today REV``: a ``git worktree`` of it in a temporary
directory, served by a worker process running this file (``--serve``); each of
its runs starts together with one of the new solver's, so that both see the
same load (this machine is shared: with the runs alternated instead, 12x132's
main/new read 0.8, side by side 1.0, and two processes solving it at once 1.08).
50 x 2000 only with ``--today-50x2000`` (the scipy solver did not finish it in
10 CPU minutes); without ``--today`` the column is omitted.

Earlier passes (issue 14, best CPU ms under load 15-22, main -> new in one run): h14b
and h14c, 12x132 default 275 -> 181, 30x476 default 2066 -> 1422, 50x2000 default
14772 -> 11216; h14f (the projection's derivatives column-major and only the estimated
terms', the start chosen from 200 tracks), 30x476 default 928 -> 764, 50x2000 default
6479 -> 4453 and exact 4927 -> 3417, 238 MB traced and 436 MB RSS at 50 x 2000; final
answers to 3e-7 (30x476) and 5e-8 (50x2000) relative of its main's.

Measured 2026-12-18 (issue 14, h14i: the Jacobian's row columns kept as runs and the
normal equations' plan read from them, the point product made in chunks of 8192 rows
with no work arrays kept between calls, the undamped Schur complement by Cholesky
factors from 64 unknowns, the projection without its zero terms, the start's products
row by row; ``--today main --today-50x2000 --repeats 3``, main at 2402a3c, 50 x 2000
best of 2; load average 18-20 on 2 CPUs, wall 5-7x CPU). Best CPU ms:

    | problem | poses   | main | new  | calibrateCamera | new/cc | main/new |
    | 12x132  | default |   42 |   42 |               - |      - |      1.0 |
    | 12x132  | exact   |   37 |   37 |               - |      - |      1.0 |
    | 15x100  | default |  585 |  627 |              27 |     24 |      0.9 |
    | 15x100  | exact   |  147 |  144 |              27 |    5.4 |      1.0 |
    | 30x476  | default |  472 |  425 |             101 |    4.2 |      1.1 |
    | 30x476  | exact   |  411 |  371 |             101 |    3.7 |      1.1 |
    | 50x2000 | default | 2952 | 2472 |             718 |    3.4 |      1.2 |
    | 50x2000 | exact   | 2167 | 1936 |             718 |    2.7 |      1.1 |
    50 x 2000 peak memory: 145 MB traced, 327 MB RSS (main 258 MB, 470 MB). 15x100
    default is within the noise: 546 / 562 and 579 / 566 ms (main / new, best of 5, one
    after the other) in two later runs. Final answers against main within 1e-9 relative (parameters,
    covariance) on the four problems, with the same verdicts and evaluation counts.

An earlier pass's evaluations of the whole default refine (main -> new): 12x132 73 -> 54, 15x100
163 -> 163 (its prior estimate converges at once), 30x476 68 -> 50, 50x2000 64 ->
54: the robot-pose prior's widths and fit now converge together
(solver/refine/pose_prior.py). On 30x476 and 50x2000 (exact poses simulated) the
estimation now ends at ``poses_exact``, where main's stopped at 2.5e-4 deg after six
estimates.

    python bench/refine_speed.py [--repeats 3] [--today main] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

# bench/ holds scripts named like packages (planner.py, service.py): import the packages.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from sim_backend import synthetic as syn  # noqa: E402
from solver.documents.observations import parse_observations  # noqa: E402
from solver.refine import solve_refine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RCT = ROOT / "tests" / "data" / "robot_cal_tools_10x10"
DIST = np.array([-0.12, 0.05, 0.0008, -0.0006, 0.0])
"""A moderate barrel distortion, the one tests/solver/refine/test_refine.py simulates."""


def grid_problem(seed: int, cols: int, rows: int, pitch_m: float, n_views: int, noise_px: float):
    """A planar grid (a checkerboard's corners) seen from ``n_views`` views: the
    observation document and the board-frame corners ``(k, 3)`` for OpenCV."""
    rng = np.random.default_rng(seed)
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    board = np.column_stack([c.ravel() * pitch_m, r.ravel() * pitch_m, np.zeros(c.size)])
    board -= board.mean(axis=0) * np.array([1, 1, 0])
    centre = np.array([0.6, 0.0, 0.0])
    points_base = board + centre
    T_base_camera = syn.viewing_poses(rng, centre, n_views, direction=np.array([0.3, 0.2, -1.0]))
    camera = syn.PinholeCamera(syn.seed000_pinhole_camera().K, DIST)
    doc, _ = syn.simulate(
        rng, points_base, T_base_camera, syn.random_hand_eye(rng), camera, noise_px
    )
    return doc, board


def problems(quick: bool) -> dict[str, tuple[dict[str, Any], np.ndarray | None]]:
    """Name -> (observation document, board geometry for calibrateCamera or None)."""
    from sim_backend.rct_dataset import load_rct_dataset

    doc12, _ = syn.seed000_scene(
        np.random.default_rng(0), syn.seed000_pinhole_camera(), noise_px=0.5
    )
    rct = load_rct_dataset(RCT).observations
    target = rct.get("target", {}).get("points")
    board = None
    if target is not None:
        board = np.array([target[str(j)] for j in range(len(target))], dtype=float)
    out = {
        "12x132": (doc12, None),
        "15x100 real": (rct, board),
        "30x476": grid_problem(1, 28, 17, 0.015, 30, 0.3),
    }
    if not quick:
        out["50x2000"] = grid_problem(2, 50, 40, 0.005, 50, 0.3)
    return out


LARGE_REPEATS = 2
"""50 x 2000 is solved best of 2 (of ``--repeats`` when fewer): its first run in a
process pays for fresh memory pages that later ones reuse, and one run varied by 30 %
under load."""


def best_of(fn, repeats: int) -> tuple[float, float]:
    """Best CPU and best wall seconds of ``repeats`` runs of ``fn``."""
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return min(cpu), min(wall)


def calibrate_camera(doc: dict[str, Any], board: np.ndarray) -> None:
    obj, img = [], []
    for view in doc["views"]:
        ids = sorted(view["points"], key=int)
        obj.append(board[[int(i) for i in ids]].astype(np.float32))
        img.append(np.array([view["points"][i] for i in ids], dtype=np.float32))
    size = tuple(int(v) for v in doc["image_size"])
    cv2.calibrateCamera(obj, img, size, None, None)


def _solve(obs: Any, sigma: str) -> None:
    solve_refine(obs, robot_pose_sigma=sigma)


def measure(
    repeats: int, quick: bool, today: Any = None, today_large: bool = False
) -> dict[str, dict[str, Any]]:
    """Per problem: CPU and wall seconds of refine (pose model, exact poses) and
    calibrateCamera; with ``today`` (a :class:`TodayWorker`), today's solver on the
    same problem, each of its runs at the same time as one of the new solver's (so
    a load that changes during the run weighs on both alike); on 50 x 2000 only
    with ``today_large``."""
    rows: dict[str, dict[str, Any]] = {}
    for name, (doc, board) in problems(quick).items():
        obs = parse_observations(doc)
        n = min(LARGE_REPEATS, repeats) if name.startswith("50x") else repeats
        row: dict[str, Any] = {}
        for sigma in ("default", "exact"):
            if today is not None and (today_large or not name.startswith("50x")):
                row[sigma], row[f"today_{sigma}"] = _side_by_side(obs, name, sigma, n, today)
            else:
                row[sigma] = best_of(lambda o=obs, s=sigma: _solve(o, s), n)
        if board is not None:
            row["cv"] = best_of(lambda d=doc, b=board: calibrate_camera(d, b), max(repeats, 3))
        if name.startswith("50x"):
            tracemalloc.start()
            solve_refine(obs)
            row["peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            row["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        rows[name] = row
    return rows


def _side_by_side(obs: Any, name: str, sigma: str, n: int, today: Any):
    """Best (CPU, wall) of ``n`` runs of the new solver and of today's, each pair of
    runs started together (today's in its worker process)."""
    new, old = [], []
    for _ in range(n):
        today.start(name, sigma)
        new.append(best_of(lambda: _solve(obs, sigma), 1))
        old.append(today.result())
    best = lambda runs: (min(c for c, _ in runs), min(w for _, w in runs))  # noqa: E731
    return best(new), best(old)


def serve(large: bool) -> None:
    """The worker of :class:`TodayWorker`: the problems (50 x 2000 with ``large``), then
    one solve per request line ``name<TAB>sigma``, answered by a JSON ``[cpu, wall]`` line."""
    found = problems(not large).items()
    observations = {name: parse_observations(doc) for name, (doc, _) in found}
    print("ready", flush=True)
    for line in sys.stdin:
        name, sigma = line.rstrip("\n").split("\t")
        cpu, wall = best_of(lambda o=observations[name], s=sigma: _solve(o, s), 1)
        print(json.dumps([cpu, wall]), flush=True)


class TodayWorker:
    """Today's solver (the code of commit ``rev``, a ``git worktree`` in a temporary
    directory) in a subprocess running this file's :func:`serve`."""

    def __init__(self, rev: str, large: bool = False) -> None:
        self.tmp = tempfile.TemporaryDirectory()
        self.tree = Path(self.tmp.name) / "today"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(self.tree), rev],
            check=True,
            capture_output=True,
        )
        env = {**os.environ, "PYTHONPATH": str(self.tree)}
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--serve"] + (["--today-50x2000"] if large else []),
            env=env,
            cwd=self.tree,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        if self.proc.stdout.readline().strip() != "ready":
            self.close()
            raise RuntimeError("today's worker did not start")

    def start(self, name: str, sigma: str) -> None:
        """Ask for one solve; :meth:`result` waits for its (CPU, wall) seconds."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(f"{name}\t{sigma}\n")
        self.proc.stdin.flush()

    def result(self) -> tuple[float, float]:
        assert self.proc.stdout is not None
        cpu, wall = json.loads(self.proc.stdout.readline())
        return cpu, wall

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=60)
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(self.tree)],
            check=True,
            capture_output=True,
        )
        self.tmp.cleanup()


TARGETS: dict[tuple[str, str], tuple[str, Any]] = {
    ("12x132", "default"): ("< 60 ms", lambda row: row["default"][0] < 0.060),
    ("12x132", "exact"): ("< 30 ms", lambda row: row["exact"][0] < 0.030),
    ("30x476", "default"): ("<= 10x cc", lambda row: row["default"][0] <= 10 * row["cv"][0]),
    ("50x2000", "default"): (
        "< 3 s, 500 MB",
        lambda row: row["default"][0] < 3.0 and row.get("peak_mb", 0.0) < 500,
    ),
}
"""Issue 14's figures, per (problem, poses): what it asks, and whether a row meets it
(CPU seconds; the 50 x 2000 memory as traced)."""


def _target(name: str, sigma: str, row: dict[str, Any]) -> str:
    if (name, sigma) not in TARGETS:
        return ""
    what, met = TARGETS[(name, sigma)]
    return f" | {what} {'met' if met(row) else 'NOT met'}"


def _ms(pair: tuple[float, float] | None) -> str:
    return "-" if pair is None else f"{1000 * pair[0]:.0f} ({1000 * pair[1]:.0f})"


def print_table(new: dict[str, dict[str, Any]]) -> None:
    print("whole default refine vs cv2.calibrateCamera: best CPU ms (best wall ms)")
    head = f"{'problem':12s} | {'poses':7s} | {'today':>13s} | {'new':>11s} | "
    print(head + f"{'calibrateCamera':>15s} | {'new/cc':>6s} | {'today/new':>9s} | target")
    for name, row in new.items():
        for sigma in ("default", "exact"):
            t = row.get(f"today_{sigma}")
            cv = row.get("cv")
            ratio = f"{row[sigma][0] / cv[0]:6.1f}" if cv else f"{'-':>6s}"
            speedup = f"{t[0] / row[sigma][0]:9.1f}" if t else f"{'-':>9s}"
            cells = f"{_ms(t):>13s} | {_ms(row[sigma]):>11s} | {_ms(cv):>15s}"
            target = _target(name, sigma, row)
            print(f"{name:12s} | {sigma:7s} | {cells} | {ratio} | {speedup}{target}")
        if "peak_mb" in row:
            mb = f"{row['peak_mb']:.0f} MB traced, {row['rss_mb']:.0f} MB RSS"
            print(f"{'':12s}   peak memory: {mb}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="best of N (default 3)")
    parser.add_argument("--today", default="", help="git revision of the solver to compare with")
    parser.add_argument("--quick", action="store_true", help="without the 50 x 2000 problem")
    parser.add_argument(
        "--today-50x2000",
        action="store_true",
        help="today's solver on 50 x 2000 too (one run each; not for the scipy solver)",
    )
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve(args.today_50x2000)
        return
    large = args.today_50x2000 and not args.quick
    today = TodayWorker(args.today, large) if args.today else None
    try:
        new = measure(args.repeats, args.quick, today, large)
    finally:
        if today is not None:
            today.close()
    print_table(new)


if __name__ == "__main__":
    main()
