"""The result document ``motioncal.result/1`` every method returns.

One shape for all methods: ``format``, ``method``, ``verdict``, ``warnings``,
``intrinsics``, ``hand_eye``, ``points_tcp`` and ``diagnostics``. A verdict
other than ``ok`` carries ``null`` for every estimate (a solver never returns
a number it cannot stand behind) and the diagnostics that show why.
"""

from __future__ import annotations

from typing import Any

import numpy as np

RESULT_FORMAT = "motioncal.result/1"

VERDICTS = (
    "ok",
    "insufficient_views",
    "insufficient_points",
    "planar_scene",
    "degenerate_motion",
    "scale_unobservable",
    "degenerate_camera",
    "no_valid_motion",
    "missing_prior",
    "not_converged",
)


def make_result(
    method: str,
    verdict: str,
    warnings: list[str],
    diagnostics: dict[str, Any],
    intrinsics: dict[str, Any] | None = None,
    hand_eye: dict[str, Any] | None = None,
    points_tcp: dict[str, list[float]] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """Assemble a JSON-ready result; estimates only when ``verdict == "ok"``."""
    if verdict not in VERDICTS:
        raise ValueError(f"unknown verdict {verdict!r}")
    ok = verdict == "ok"
    doc: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "method": method,
        "verdict": verdict,
        "warnings": list(warnings),
        "intrinsics": intrinsics if ok else None,
        "hand_eye": hand_eye if ok else None,
        "points_tcp": points_tcp if ok else None,
        "diagnostics": to_jsonable(diagnostics),
    }
    doc.update(to_jsonable(extra))
    return doc


def to_jsonable(value: Any) -> Any:
    """numpy scalars and arrays to plain Python; non-finite floats to ``None``."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if np.isfinite(f) else None
    return value
