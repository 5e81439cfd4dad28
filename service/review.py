"""Sample review (issue 17, item 4): each view's residual RMS, its tracked points over the
frame and its robot pose; views or tracks excluded and the observations solved again.

Views are numbered from 1 here as on every surface the operator sees
(``motioncal review``, ``GET /v1/calibrations/{id}/views``, the page's "Views" card);
track ids are the observations' own (``"17"``). What a view's RMS is:

- :func:`review_views`: per view the TCP pose (``T_base_tcp`` as a UR pose, m and
  rad), the number of tracked points (left, and right for a pair), the reprojection
  RMS of its inliers (px, the refinement's ``diagnostics.per_view_rms_px``; ``None``
  for a method that does not report it), the mismatches the robust refit set aside
  (``diagnostics.outliers``) and the saved frame;
- :func:`exclude`: the observations without some views and tracks (the frames list
  in ``meta`` kept in step), :class:`ExclusionError` naming what cannot be excluded;
- :func:`save_resolved`: a re-solve's result kept next to the job's own result,
  never over it (``resolved/NNN.json``, with what was excluded);
- :func:`overlay_png`: a frame with its tracked points drawn (green, the
  mismatches red), optionally scaled down for a thumbnail.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from service.png import encode_png
from solver.documents.observations import Observations
from solver.documents.result import to_jsonable

RESOLVED_DIR = "resolved"
"""Where a job's re-solves are kept (``resolved/001.json``...), beside ``result.json``."""
RESOLVE_FORMAT = "motioncal.resolve/1"
MIN_VIEWS_LEFT = 2
"""Fewest views an exclusion may leave: no method solves a hand-eye from one view."""
POINT_RADIUS_PX = 4
INLIER_BGR = (60, 200, 60)
OUTLIER_BGR = (40, 40, 230)


class ExclusionError(ValueError):
    """A view or track that cannot be excluded; the message names it."""


@dataclass(frozen=True)
class ViewReview:
    """One view as reviewed (``view`` numbered from 1)."""

    view: int
    tcp_pose: list[float] | None
    points: int
    points_right: int | None
    rms_px: float | None
    rms_px_right: float | None
    outliers: int
    frame: str | None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _at(values: Any, i: int) -> Any:
    return values[i] if isinstance(values, list) and i < len(values) else None


def review_views(observations: dict[str, Any], result: dict[str, Any] | None) -> list[ViewReview]:
    """Each view of an observations document, with the result's per-view figures when
    the result was solved from these observations (same number of views)."""
    views = observations.get("views") or []
    frames = (observations.get("meta") or {}).get("frames") or []
    diag = (result or {}).get("diagnostics") or {}
    if diag.get("views") not in (None, len(views)):
        diag = {}  # solved from other observations (a re-solve): its indices do not apply
    outliers = [0] * len(views)
    for o in diag.get("outliers") or []:
        if isinstance(o, dict) and isinstance(o.get("view"), int) and o["view"] < len(views):
            outliers[o["view"]] += 1
    rows = []
    for i, view in enumerate(views):
        right = view.get("points_right")
        rows.append(
            ViewReview(
                view=i + 1,
                tcp_pose=view.get("tcp_pose"),
                points=len(view.get("points") or {}),
                points_right=None if right is None else len(right),
                rms_px=_at(diag.get("per_view_rms_px"), i),
                rms_px_right=_at(diag.get("per_view_rms_px_right"), i),
                outliers=outliers[i],
                frame=_at(frames, i),
            )
        )
    return rows


def parse_numbers(text: str | None, option: str) -> list[int]:
    """``"3,5"`` as ``[3, 5]`` (views, from 1); :class:`ExclusionError` names ``option``."""
    if not text:
        return []
    try:
        numbers = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ExclusionError(f"{option}: expected view numbers like 3,5, got {text!r}") from None
    return numbers


def parse_ids(text: str | None) -> list[str]:
    """``"17,20"`` as ``["17", "20"]`` (track ids)."""
    return [part.strip() for part in (text or "").split(",") if part.strip()]


def exclude(
    obs: Observations, views: Iterable[int] = (), tracks: Iterable[str] = ()
) -> Observations:
    """``obs`` without the ``views`` (numbered from 1) and the ``tracks`` (ids), the
    frames in ``meta`` kept in step with the views left."""
    views, tracks = sorted(set(views)), {str(t) for t in tracks}
    if not views and not tracks:
        return obs
    n = len(obs.views)
    bad = [k for k in views if not 1 <= k <= n]
    if bad:
        raise ExclusionError(f"no view {bad[0]}: the views are numbered 1 to {n}")
    unknown = sorted(tracks - set(obs.track_ids))
    if unknown:
        raise ExclusionError(f"no track {unknown[0]!r} in the observations")
    keep = [i for i in range(n) if i + 1 not in views]
    if len(keep) < MIN_VIEWS_LEFT:
        raise ExclusionError(
            f"excluding views {views} leaves {len(keep)} of {n}; at least {MIN_VIEWS_LEFT} "
            "are needed"
        )

    def without(points: dict[str, Any] | None) -> dict[str, Any] | None:
        return None if points is None else {t: p for t, p in points.items() if t not in tracks}

    kept = tuple(
        dataclasses.replace(v, points=without(v.points), points_right=without(v.points_right))
        for i, v in enumerate(obs.views)
        if i in keep
    )
    meta = dict(obs.meta)
    for key in ("frames", "frames_right"):
        if isinstance(meta.get(key), list):
            meta[key] = [meta[key][i] for i in keep if i < len(meta[key])]
    meta["excluded"] = {"views": views, "tracks": sorted(tracks)}
    return dataclasses.replace(obs, views=kept, meta=meta)


def save_resolved(
    job_dir: Path, result: dict[str, Any], views: list[int], tracks: list[str], method: str
) -> str:
    """Keep a re-solve's result in ``job_dir/resolved/NNN.json`` (the next free number,
    never over a kept one) with what was excluded; its name (``"001"``)."""
    folder = Path(job_dir) / RESOLVED_DIR
    folder.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": RESOLVE_FORMAT,
        "exclude_views": sorted(set(views)),
        "exclude_tracks": sorted({str(t) for t in tracks}),
        "method": method,
        "result": result,
    }
    data = json.dumps(to_jsonable(doc), indent=1).encode("utf-8")
    number = len(list(folder.glob("*.json"))) + 1
    while True:
        name = f"{number:03d}"
        try:  # O_EXCL: two re-solves at once never take one name
            fd = os.open(folder / f"{name}.json", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            number += 1
            continue
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        return name


def list_resolved(job_dir: Path) -> list[dict[str, Any]]:
    """The job's kept re-solves, oldest first, each with its ``name``."""
    folder = Path(job_dir) / RESOLVED_DIR
    out = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else ():
        try:
            out.append({"name": path.stem, **json.loads(path.read_text(encoding="utf-8"))})
        except (OSError, ValueError):
            continue
    return out


def outlier_tracks(result: dict[str, Any] | None, index: int, camera: str = "left") -> set[str]:
    """The tracks the robust refit set aside in view ``index`` (from 0) of ``camera``."""
    diag = (result or {}).get("diagnostics") or {}
    return {
        str(o.get("track"))
        for o in diag.get("outliers") or []
        if isinstance(o, dict) and o.get("view") == index and o.get("camera", "left") == camera
    }


def overlay_png(
    image: np.ndarray,
    points: dict[str, Any],
    outliers: set[str] = frozenset(),  # type: ignore[assignment]
    width: int | None = None,
) -> bytes:
    """``image`` (grey or BGR) with ``points`` (track id -> ``[u, v]`` px) drawn, the
    ``outliers`` red, as a PNG; ``width`` scales the frame down first (a thumbnail, its
    points drawn at the thumbnail's scale so that they stay visible)."""
    canvas = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    if canvas.dtype != np.uint8:
        canvas = cv2.convertScaleAbs(canvas, alpha=255.0 / max(float(canvas.max()), 1.0))
    scale = 1.0
    if width is not None and 0 < width < canvas.shape[1]:
        scale = width / canvas.shape[1]
        size = (width, max(1, round(canvas.shape[0] * scale)))
        canvas = cv2.resize(canvas, size, interpolation=cv2.INTER_AREA)
    radius = max(2, round(POINT_RADIUS_PX * min(1.0, 2 * scale)))
    for track, uv in points.items():
        centre = (round(float(uv[0]) * scale), round(float(uv[1]) * scale))
        colour = OUTLIER_BGR if track in outliers else INLIER_BGR
        cv2.circle(canvas, centre, radius, colour, 1, cv2.LINE_AA)
    return encode_png(canvas)
