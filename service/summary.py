"""A ``motioncal.result/1`` document as the lines the CLI prints.

Used by ``motioncal solve`` and ``motioncal calibrate`` (local or ``--server``).
The lines are :mod:`service.presentation`'s rows, the same the report and the
page show: every estimate with its frame, unit, 1-sigma and status (estimated,
fixed, prior, unobservable), the hand-eye both ways round (camera <- TCP, and
the camera's pose in the TCP frame with URDF's roll, pitch, yaw), a stereo
rig's ``T_right_left`` with its baseline, the fit (reprojection and epipolar
RMS), the reasons of a refusal and the warnings.
"""

from __future__ import annotations

from typing import Any

from service.presentation import Row, Section, format_sigma, format_value, present

NAME_WIDTH = 26


def summarise(result: dict[str, Any], observations: Any = None) -> str:
    """The summary of a result document (``observations``: its coverage warnings)."""
    p = present(result, observations)
    lines = [f"method   {p.method}", f"verdict  {p.verdict}"]
    if result.get("start") == "factory":  # solver/refine/factory.py
        lines.append("start    the factory calibration (not the closed form)")
    for i, reason in enumerate(p.reasons):
        lines.append(("why      " if i == 0 else "         ") + reason)
    for w in p.warnings:
        lines.append(f"warning  {w.code}: {w.message}")
    for section in p.sections:
        if section.rows:
            lines += _section_lines(section)
    return "\n".join(lines)


def _section_lines(section: Section) -> list[str]:
    lines = [section.title]
    if section.note:
        lines.append(f"  ({section.note})")
    dist = [r for r in section.rows if r.unit == "-" and r.name[:1] in "kps" and len(r.name) == 2]
    for row in section.rows:
        if row in dist and all(r.status == "fixed" for r in dist):
            if row is dist[0]:
                values = " ".join(format_value(r.value, r.unit) for r in dist)
                lines.append(f"  {'distortion':{NAME_WIDTH}s} [{values}]  [fixed] not estimated")
            continue
        lines.append(_row_line(row))
    return lines


def _row_line(row: Row) -> str:
    unit = "" if row.unit == "-" else row.unit
    text = f"  {row.name:{NAME_WIDTH}s} {format_value(row.value, row.unit):>12s} {unit:4s}"
    sigma = format_sigma(row.sigma)
    text += f" ± {sigma:>7s} {unit:4s}" if sigma else " " * 15
    if row.status not in ("estimated", "measured"):
        text += f" [{row.status}]"
    if row.note:
        text += f" {row.note}"
    return text.rstrip()
