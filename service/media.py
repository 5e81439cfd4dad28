"""What the operator's page shows of a job, read from the job's directory: its frames
and its report.

Frames are the PNGs the routine wrote (:func:`service.routine.frame_path`), scaled
down on request for thumbnails. The report (:func:`service.report.build_report`) is
made when the job finishes (:func:`build_job_report`, from the job's thread) and
kept in ``<job dir>/report``; a GET only reads it (:func:`job_report`), so no
request writes a file.
Nothing here opens a path a client named: frames are found by index, report files
by checking the name against the files the report wrote.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2

from service.png import encode_png
from service.report import build_report
from service.routine import frame_path

REPORT_DIR = "report"
REPORT_MEDIA = {".png": "image/png", ".html": "text/html"}
SKIPPED_FILE = "skipped.json"  # the plots the report left out, and why


class MediaError(RuntimeError):
    """A file of the job that exists but cannot be served."""


def frame_png(job_dir: Path, index: int, right: bool, max_width: int | None) -> bytes | None:
    """Frame ``index`` (the right camera's with ``right``) as PNG, at most ``max_width``
    pixels across; ``None`` when the job has no such frame."""
    path = job_dir / frame_path(index, right=right)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if image is None:
        return None
    try:
        return encode_png(image, max_width)
    except ValueError as exc:
        raise MediaError(str(exc)) from None


def build_job_report(job_dir: Path, result: dict[str, Any], title: str) -> dict[str, str]:
    """Make the job's report from its result (:class:`service.report.ReportError` if it
    cannot); the plots it skipped (name -> why), also kept beside it."""
    out = job_dir / REPORT_DIR
    skipped = build_report(result, out, title=title).skipped
    (out / SKIPPED_FILE).write_text(json.dumps(skipped), encoding="utf-8")
    return skipped


def job_report(job_dir: Path) -> tuple[list[Path], dict[str, str]] | None:
    """The report's plots and the plots it skipped (name -> why); ``None`` when the job
    has no report. Reads only."""
    out = job_dir / REPORT_DIR
    if not (out / "index.html").is_file():
        return None
    try:
        skipped = json.loads((out / SKIPPED_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        skipped = {}
    return sorted(out.glob("*.png")), skipped


def report_file(job_dir: Path, name: str) -> Path | None:
    """The report's file ``name`` (its page or a plot); ``None`` for any other name."""
    out = job_dir / REPORT_DIR
    written = {p.name: p for p in out.glob("*") if p.suffix in REPORT_MEDIA} if out.is_dir() else {}
    return written.get(name)
