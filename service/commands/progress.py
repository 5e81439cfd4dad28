"""How a routine's progress is shown: a bar redrawn on a terminal, or one plain line per
step for logs and pipes (``--progress bar|lines|auto``), the same for ``motioncal
calibrate`` on this machine and on a service (``--server``), and for ``motioncal solve``.

The events are the routine's (:mod:`service.routine`: ``progress``, ``pose_reached``,
``frame_grabbed``, ``tracked``, ``solved``...) and the refinement's
(``solve_progress``: its stage and iteration, :mod:`service.solve_progress`). Views
are numbered from 1, as everywhere the operator sees them.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any, TextIO

BAR_WIDTH = 24


def progress_sink(mode: str) -> Callable[[dict[str, Any]], None]:
    """The progress display: ``bar``, ``lines``, or ``auto`` (the bar when stdout and
    stderr are terminals, plain lines in a log or a pipe)."""
    if mode == "auto":
        mode = "bar" if sys.stdout.isatty() and sys.stderr.isatty() else "lines"
    return progress_bar if mode == "bar" else progress_lines


def _progress_text(event: dict[str, Any]) -> tuple[int, int, str]:
    """Views done, views in all, and the step's words, of a routine event."""
    total = max(int(event.get("total") or 1), 1)
    done = int(event.get("index", 0)) + (1 if event["type"] == "frame_grabbed" else 0)
    if event.get("stage") in ("tracking", "solving") or event["type"] in ("tracked", "solved"):
        done = total
    text = f"{event.get('stage', ''):9s}"
    if event["type"] == "solve_progress":
        text += f" {solve_words(event)}"
    elif event["type"] == "tracked":
        text += f" {event.get('tracks', 0)} tracks"
    elif event["type"] == "solved":
        text += f" verdict {event.get('verdict')}"
    elif event["type"] in ("failed", "cancelled"):
        text += f" {event['type']}"
    return done, total, text


def solve_words(event: dict[str, Any]) -> str:
    """A ``solve_progress`` event in words: the refinement's stage, its iteration and cost."""
    words = str(event.get("refine_stage", ""))
    if event.get("iteration") is not None:
        words += f", iteration {event['iteration']}"
    if event.get("cost") is not None:
        words += f", cost {float(event['cost']):.4g}"
    return words


def progress_bar(event: dict[str, Any], stream: TextIO | None = None) -> None:
    """One line on ``stream`` (stderr) redrawn at every event."""
    stream = stream or sys.stderr
    done, total, text = _progress_text(event)
    filled = round(BAR_WIDTH * done / total)
    stream.write(
        "\r" + f"[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {done}/{total} {text}".ljust(60)
    )
    stream.flush()


LINE_EVENTS = (
    "pose_reached", "frame_grabbed", "tracked", "solve_progress", "solved", "failed", "cancelled",
)  # fmt: skip
"""The events :func:`progress_lines` prints (a step done, or the end)."""


def progress_lines(event: dict[str, Any], stream: TextIO | None = None) -> None:
    """One plain line on ``stream`` (stderr) per step done, for logs and pipes: views
    numbered from 1, as everywhere the operator sees them."""
    if event["type"] not in LINE_EVENTS:
        return
    stream = stream or sys.stderr
    total = max(int(event.get("total") or 1), 1)
    view = int(event.get("index", 0)) + 1
    words = {
        "pose_reached": f"view {view}/{total}: pose reached",
        "frame_grabbed": f"view {view}/{total}: frame saved",
        "tracked": f"tracked {total} views: {event.get('tracks', 0)} complete tracks",
        "solve_progress": f"solving: {solve_words(event)}",
        "solved": f"solved: method {event.get('method')}, verdict {event.get('verdict')}",
    }.get(event["type"], f"{event['type']} at view {view}/{total}: {event.get('error', '')}")
    print(f"motioncal: {words}", file=stream, flush=True)
