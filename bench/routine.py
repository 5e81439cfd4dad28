"""The calibration routine on the simulated cell: where the time goes, and peak memory.

Runs ``service.routine.run_routine`` on the simulated UR5e and camera
(``time_scale=0``: motions take no real time, their duration is counted on the
arm's simulated clock) and splits the wall time by the routine's own events:
planning, moving (the straight-line path checks), grabbing (rendering, from
the camera's own counter, and writing the PNGs), tracking, solving. Each row is
the median of ``--repeats`` runs. Then the peak resident memory of a 20-view
routine at 1280 x 800 (the issue's bound: 500 MB), each in a fresh interpreter
so that one measurement does not inherit another's heap.

    python bench/routine.py [--views 12] [--repeats 3] [--memory-views 20]
"""

from __future__ import annotations

import argparse
import itertools
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# bench/planner.py would shadow the planner package: import the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from planner import plan  # noqa: E402
from service.calibration import plan_request_for  # noqa: E402
from service.routine import run_routine  # noqa: E402
from sim_backend.arm import SimArm  # noqa: E402
from sim_backend.camera import SimCamera  # noqa: E402

MEMORY_BOUND_MB = 500.0


def run_once(n_views: int, stereo: bool, method: str, seed: int = 0) -> dict[str, Any]:
    """One routine; seconds per stage, the simulated motion time and the outcome."""
    arm = SimArm()
    camera = SimCamera(arm, stereo=stereo, seed=seed)
    t0 = time.perf_counter()
    the_plan = plan(plan_request_for(arm, camera, n_views=n_views, seed=seed))
    planning = time.perf_counter() - t0
    marks: list[tuple[float, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory() as job_dir:
        t1 = time.perf_counter()
        out = run_routine(
            arm, camera, the_plan, Path(job_dir), method=method,
            on_event=lambda e: marks.append((time.perf_counter(), e)),
        )  # fmt: skip
        total = time.perf_counter() - t1
    spent = {"moving": 0.0, "grabbing": 0.0, "tracking": 0.0, "solving": 0.0}
    for (t_a, e_a), (t_b, _) in itertools.pairwise(marks):
        stage = e_a.get("stage")
        if e_a["type"] == "pose_reached":
            stage = "grabbing"
        if stage in spent and e_a["type"] not in ("frame_grabbed", "tracked", "solved"):
            spent[stage] += t_b - t_a
    row: dict[str, Any] = {
        "planning": planning,
        **spent,
        "rendering": camera.render_seconds,
        "routine": total,
        "simulated_motion": arm.clock,
        "state": out.state,
        "verdict": out.result["verdict"] if out.result else None,
        "tracks": (out.observations or {})
        .get("meta", {})
        .get("tracking", {})
        .get("complete_tracks"),
    }
    result = out.result or {}
    truth = camera.ground_truth
    if (result.get("hand_eye") or {}).get("R_camera_tcp") is not None:
        R = np.asarray(result["hand_eye"]["R_camera_tcp"])
        row["rotation_error_deg"] = float(
            np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude())
        )
    intr = result.get("intrinsics") or {}
    K = (intr.get("left") or {}).get("K") if "left" in intr else intr.get("K")
    if K is not None:
        row["fx_error_pct"] = 100 * (K[0][0] / truth.K[0, 0] - 1)
    return row


def _resident_mb() -> float:
    """Current resident memory (Linux ``/proc/self/status``), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def memory_child(n_views: int, stereo: bool, method: str) -> None:
    """In a fresh interpreter: resident memory after the imports, and the peak over the
    whole process once a routine has run, printed as JSON."""
    before = _resident_mb()
    row = run_once(n_views, stereo, method)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"imports_mb": before, "peak_mb": peak, "state": row["state"]}))


def measure_memory(n_views: int, stereo: bool, method: str) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--child", str(n_views), method]
    if stereo:
        cmd.append("--stereo")
    done = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=900)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--memory-views", type=int, default=20)
    parser.add_argument("--child", nargs=2, metavar=("VIEWS", "METHOD"), help=argparse.SUPPRESS)
    parser.add_argument("--stereo", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        memory_child(int(args.child[0]), args.stereo, args.child[1])
        return

    cases = [("mono", False, "affine"), ("mono", False, "auto"), ("stereo", True, "stereo")]
    stages = ("planning", "moving", "rendering", "grabbing", "tracking", "solving", "routine")
    print(f"{args.views}-view routine on the simulated cell, median of {args.repeats} runs (s)")
    print("  (grabbing = rendering + writing the PNGs; routine = everything after planning)")
    header = f"{'camera':7s} {'method':7s} " + " ".join(f"{s:>9s}" for s in stages)
    print(header + f" {'sim.motion':>10s} {'tracks':>6s} {'error':>14s}")
    for name, stereo, method in cases:
        rows = [run_once(args.views, stereo, method, seed=r) for r in range(args.repeats)]
        med = {s: float(np.median([r[s] for r in rows])) for s in stages}
        sim = float(np.median([r["simulated_motion"] for r in rows]))
        tracks = int(np.median([r["tracks"] or 0 for r in rows]))
        if stereo:
            errors = [r.get("fx_error_pct") for r in rows]
            err = f"fx {np.median([e for e in errors if e is not None]):+.2f} %"
        else:
            errors = [r.get("rotation_error_deg") for r in rows]
            err = f"R {np.median([e for e in errors if e is not None]):.2f} deg"
        states = {r["state"] for r in rows} | {r["verdict"] for r in rows}
        line = f"{name:7s} {method:7s} " + " ".join(f"{med[s]:9.2f}" for s in stages)
        print(line + f" {sim:10.1f} {tracks:6d} {err:>14s}  {sorted(map(str, states))}")

    print(f"\npeak resident memory of a {args.memory_views}-view routine at 1280 x 800 (MB)")
    print(f"{'camera':7s} {'after imports':>14s} {'peak':>8s}  bound {MEMORY_BOUND_MB:.0f}")
    for name, stereo, method in (("mono", False, "affine"), ("stereo", True, "stereo")):
        mem = measure_memory(args.memory_views, stereo, method)
        print(f"{name:7s} {mem['imports_mb']:14.0f} {mem['peak_mb']:8.0f}  {mem['state']}")


if __name__ == "__main__":
    main()
