"""Has the camera moved since it was calibrated? ``motioncal drift JOB --views 4``.

A short re-check run against the job's stored calibration: the planner
designs ``--views`` new poses (3-4 are enough: each view's points pin the
camera's pose and, with the stored scene, its intrinsics), the routine moves
there through its motion checks and grabs (``JOB/drift/NNN/``), and the
frames are tracked with the calibration's (:func:`service.verify.gather_and_track`).
:func:`solver.verification.drift_estimate` then estimates the change of every
estimated parameter (intrinsics, hand-eye) with the scene held at the stored
calibration's, with its 1-sigma (the stored calibration's own uncertainty
included), the significance per block at a stated false-alarm rate, and a
verdict, ``drift`` or ``no_drift``; ``drift.json`` in the run's directory.
:func:`drift_history` lists a job's checks, oldest first.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from service.routine import EventSink
from service.verify import CHECKS, run_check
from solver.verification import drift_estimate

DRIFT_DIR = "drift"
DRIFT_FILE = CHECKS[DRIFT_DIR][1]


def drift_job(
    job_dir: Path,
    n_views: int = 4,
    *,
    dry_run: bool = False,
    camera_url: str | None = None,
    on_event: EventSink | None = None,
) -> dict[str, Any]:
    """Re-check the job's calibration at ``n_views`` new poses (module docstring); the
    report (also ``drift.json``). ``camera_url`` replaces the job's camera (the
    simulated cell's ``sim?mount_shift=X,Y,Z`` moves its mount)."""
    return run_check(
        job_dir, DRIFT_DIR, n_views, drift_estimate, dry_run=dry_run, camera_url=camera_url,
        on_event=on_event,
    )  # fmt: skip


def drift_history(job_dir: Path) -> list[dict[str, Any]]:
    """The job's drift checks that estimated a change, oldest first."""
    base = Path(job_dir) / DRIFT_DIR
    out = []
    for path in sorted(base.glob(f"*/{DRIFT_FILE}")) if base.is_dir() else []:
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if "verdict" in doc:
            out.append(doc)
    return out
