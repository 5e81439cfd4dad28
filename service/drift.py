"""Has the camera moved since it was calibrated? ``motioncal drift JOB --views 4``.

A short re-check run against the job's stored calibration: the planner
designs ``--views`` new poses (3-4 are enough: each view's points pin the
camera's pose and, with the stored scene, its intrinsics), the routine moves
there through its motion checks and grabs (``JOB/drift/NNN/``), and the
frames are tracked with the calibration's (:func:`service.verify.gather_and_track`).
:func:`solver.drift.drift_estimate` then estimates the change of every
estimated parameter (intrinsics, hand-eye; a stereo rig's right camera's intrinsics
and ``T_right_left`` too) with the scene held at the stored calibration's, with its
1-sigma (the stored calibration's own uncertainty included), the significance per
block at a stated false-alarm rate, and a verdict, ``drift`` or ``no_drift``;
``drift.json`` in the run's directory.
:func:`drift_history` lists a job's checks, oldest first.

Against a device's factory calibration (an OAK's EEPROM or its depthai JSON,
``motioncal drift --factory oak:// --robot URL --camera URL``), which holds
intrinsics only, :func:`factory_drift` runs a short calibration instead and
compares its intrinsics with the factory's.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from service.calibration import CalibrationSpec, calibrate
from service.routine import EventSink
from service.verify import CHECKS, DirectoryHooks, run_check
from solver.documents.result import to_jsonable
from solver.drift import drift_estimate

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


def factory_drift(
    spec: CalibrationSpec,
    factory: str,
    n_views: int,
    job_dir: Path,
    *,
    socket: str = "CAM_A",
    on_event: EventSink | None = None,
) -> dict[str, Any]:
    """A drift check against a device's factory calibration (``oak://...`` or a depthai
    JSON file): it holds intrinsics only (no scene, no hand-eye), so the re-check is a
    short calibration of ``n_views`` views after the start into ``job_dir``, solved, and
    every intrinsic of the result is compared with the factory's
    (:func:`service.oak_calibration.factory_comparison`: the difference over our
    1-sigma, the EEPROM keeping none; significant beyond
    :data:`solver.factory_prior.SIGNIFICANT_SIGMAS`). ``socket``: the factory camera a
    mono result is compared with. The factory calibration is read before anything moves."""
    from service.oak_calibration import factory_comparison, read_factory  # depthai: only here

    handler = read_factory(factory)
    spec = dataclasses.replace(spec, plan={**spec.plan, "n_views": n_views + 1})
    outcome = calibrate(spec, DirectoryHooks(Path(job_dir), on_event))
    report: dict[str, Any] = {"format": CHECKS[DRIFT_DIR][0], "against": factory}
    report.update(directory=str(job_dir), checked_at=time.time())
    report["plan"] = {"poses": outcome.plan.poses, "verdict": outcome.plan.verdict}
    routine = outcome.routine
    report["state"] = routine.state if routine is not None else "not_run"
    result = routine.result if routine is not None else None
    if routine is not None and routine.error:
        report["error"] = routine.error
    if result is not None and result.get("verdict") != "ok":
        report["error"] = f"the re-check's calibration has verdict {result.get('verdict')!r}"
    elif result is not None:
        size = tuple(result["intrinsics"]["image_size"])
        rows = factory_comparison(result, handler, size, socket)  # type: ignore[arg-type]
        report["parameters"] = [
            {"name": r.name, "unit": r.unit, "stored": r.factory, "recheck": r.ours,
             "change": r.difference, "sigma": r.sigma, "z": r.significance,
             "significant": r.significant}
            for r in rows
        ]  # fmt: skip
        report["verdict"] = "drift" if any(r.significant for r in rows) else "no_drift"
    Path(job_dir).mkdir(parents=True, exist_ok=True)
    (Path(job_dir) / DRIFT_FILE).write_text(json.dumps(to_jsonable(report), indent=1))
    return report
