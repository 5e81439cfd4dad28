"""Parse and validate the observation exchange format ``motioncal.observations/1``.

The format is described in ``shared/OBSERVATIONS.md``. This module is the
boundary: every check happens here, and every refusal is an
:class:`ObservationError` whose message names the field and the view, e.g.
``views[3].tcp_pose: expected 6 finite numbers, got 5``. Inside the solver the
parsed :class:`Observations` are trusted.

Frames and conventions:
- ``views[i].tcp_pose`` is ``T_base_tcp`` of view *i* in UR's
  ``[x, y, z, rx, ry, rz]`` form (metres, rotation vector in radians).
- Pixels: origin at the centre of the top-left pixel, ``u`` right, ``v`` down.
- The seeds' motion between views 1 and *i* is ``B_1i = T_i^-1 T_1``
  (:func:`motion_tcp1_to_tcpi`): it maps TCP-frame coordinates of view 1 to
  those of view *i*.

No file I/O here: callers read the JSON text and hand it to
:func:`parse_observations_json` or :func:`parse_observations`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

FORMAT = "motioncal.observations/1"
RIGS = ("mono", "stereo")


class ObservationError(ValueError):
    """A malformed observation document; ``field`` is the offending field path."""

    def __init__(self, field_path: str, message: str) -> None:
        super().__init__(f"{field_path}: {message}")
        self.field = field_path
        self.reason = message


@dataclass(frozen=True)
class View:
    """One robot position: the TCP pose and the image points seen there."""

    tcp_pose: tuple[float, ...] | None
    points: dict[str, tuple[float, float]]
    points_right: dict[str, tuple[float, float]] | None = None

    @property
    def T_base_tcp(self) -> np.ndarray:
        """4x4 transform mapping TCP-frame coordinates to base-frame ones."""
        if self.tcp_pose is None:
            raise ValueError("this view has no tcp_pose")
        return pose_to_matrix(self.tcp_pose)


@dataclass(frozen=True)
class Priors:
    """What the user knows of the camera (OBSERVATIONS.md, ``priors``)."""

    aspect_ratio: float | None = None
    aspect_ratio_right: float | None = None
    zero_skew: bool = True


@dataclass(frozen=True)
class Target:
    """A known calibration target: target-frame coordinates (m) by track id."""

    name: str
    points: dict[str, tuple[float, float, float]]


@dataclass(frozen=True)
class Observations:
    """A validated ``motioncal.observations/1`` document."""

    rig: str
    image_size: tuple[int, int]
    views: tuple[View, ...]
    priors: Priors = field(default_factory=Priors)
    target: Target | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def track_ids(self) -> list[str]:
        """Every track id seen in any view, in a stable (numeric-aware) order."""
        ids: set[str] = set()
        for view in self.views:
            ids.update(view.points)
        return sorted(ids, key=_track_sort_key)

    def T_base_tcp_all(self) -> np.ndarray:
        """Stack of the views' ``T_base_tcp``, shape ``(n, 4, 4)``."""
        return np.stack([view.T_base_tcp for view in self.views])


def _track_sort_key(track_id: str) -> tuple[int, int | str]:
    return (0, int(track_id)) if track_id.isdigit() else (1, track_id)


def pose_to_matrix(pose: tuple[float, ...] | list[float] | np.ndarray) -> np.ndarray:
    """UR pose ``[x, y, z, rx, ry, rz]`` to a 4x4 homogeneous transform."""
    pose = np.asarray(pose, dtype=float)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(pose[3:6]).as_matrix()
    T[:3, 3] = pose[:3]
    return T


def matrix_to_pose(T: np.ndarray) -> list[float]:
    """4x4 homogeneous transform to a UR pose ``[x, y, z, rx, ry, rz]``."""
    rotvec = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return [float(v) for v in (*T[:3, 3], *rotvec)]


def motion_tcp1_to_tcpi(T_base_tcp: np.ndarray) -> np.ndarray:
    """The seeds' motions ``B_1i = T_i^-1 T_1`` for a stack ``(n, 4, 4)``.

    ``B_1i`` maps TCP-frame coordinates of view 1 to those of view *i*
    (section 3 of seed 000, ``Y_i = Y_1 B_1i^-1``); ``B_11`` is the identity.
    """
    return np.linalg.inv(T_base_tcp) @ T_base_tcp[0]


def complete_tracks(
    views: tuple[View, ...] | list[View], right: bool = False
) -> tuple[list[str], np.ndarray]:
    """Tracks seen in every view: their ids and their points, shape ``(n, k, 2)``."""
    maps = [(v.points_right or {}) if right else v.points for v in views]
    if not maps:
        return [], np.zeros((0, 0, 2))
    common = set(maps[0])
    for m in maps[1:]:
        common &= set(m)
    ids = sorted(common, key=_track_sort_key)
    pts = np.array([[m[t] for t in ids] for m in maps], dtype=float).reshape(len(maps), len(ids), 2)
    return ids, pts


# --------------------------------------------------------------------------- parsing


def parse_observations_json(text: str | bytes) -> Observations:
    """Parse JSON text; malformed JSON is refused as an :class:`ObservationError`."""
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ObservationError("(document)", f"not valid JSON: {exc}") from None
    return parse_observations(doc)


def parse_observations(doc: Any) -> Observations:
    """Validate a decoded document and return :class:`Observations`.

    Raises :class:`ObservationError` naming the first offending field.
    """
    if not isinstance(doc, dict):
        raise ObservationError("(document)", f"expected a JSON object, got {_kind(doc)}")
    if doc.get("format") != FORMAT:
        raise ObservationError("format", f"expected {FORMAT!r}, got {doc.get('format')!r}")
    rig = doc.get("rig")
    if rig not in RIGS:
        raise ObservationError("rig", f"expected one of {list(RIGS)}, got {rig!r}")
    image_size = _parse_image_size(doc.get("image_size"))
    raw_views = doc.get("views")
    if not isinstance(raw_views, list):
        raise ObservationError("views", f"expected a list of views, got {_kind(raw_views)}")
    if not raw_views:
        raise ObservationError("views", "expected at least one view, got none")
    views = tuple(_parse_view(raw, i, rig) for i, raw in enumerate(raw_views))
    priors = _parse_priors(doc.get("priors"))
    target = _parse_target(doc.get("target"))
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise ObservationError("meta", f"expected an object, got {_kind(meta)}")
    return Observations(rig, image_size, views, priors, target, dict(meta))


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(value), type(value).__name__
    )


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _finite_numbers(value: Any, count: int, where: str) -> tuple[float, ...]:
    what = f"expected {count} finite numbers"
    if not isinstance(value, list):
        raise ObservationError(where, f"{what}, got {_kind(value)}")
    if len(value) != count:
        raise ObservationError(where, f"{what}, got {len(value)}")
    for j, x in enumerate(value):
        if not _is_number(x) or not math.isfinite(x):
            raise ObservationError(where, f"{what}, got {x!r} at index {j}")
    return tuple(float(x) for x in value)


def _parse_image_size(value: Any) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in value)
    ):
        raise ObservationError(
            "image_size", f"expected [width, height] as 2 positive integers, got {value!r}"
        )
    return int(value[0]), int(value[1])


def _parse_points(value: Any, where: str) -> dict[str, tuple[float, float]]:
    if not isinstance(value, dict):
        raise ObservationError(
            where, f"expected an object of track id -> [u, v], got {_kind(value)}"
        )
    points: dict[str, tuple[float, float]] = {}
    for track_id, uv in value.items():
        if not track_id:
            raise ObservationError(where, "track ids must be non-empty strings")
        u, v = _finite_numbers(uv, 2, f'{where}["{track_id}"]')
        points[track_id] = (u, v)
    return points


def _parse_view(raw: Any, i: int, rig: str) -> View:
    where = f"views[{i}]"
    if not isinstance(raw, dict):
        raise ObservationError(where, f"expected an object, got {_kind(raw)}")
    pose_raw = raw.get("tcp_pose")
    if pose_raw is None and rig == "mono":
        raise ObservationError(f"{where}.tcp_pose", "required for a mono rig, missing")
    pose = None if pose_raw is None else _finite_numbers(pose_raw, 6, f"{where}.tcp_pose")
    if "points" not in raw:
        raise ObservationError(f"{where}.points", "missing")
    points = _parse_points(raw["points"], f"{where}.points")
    points_right = None
    if "points_right" in raw:
        if rig != "stereo":
            raise ObservationError(
                f"{where}.points_right", f"only allowed on a stereo rig, this rig is {rig!r}"
            )
        points_right = _parse_points(raw["points_right"], f"{where}.points_right")
        unmatched = sorted(set(points_right) - set(points), key=_track_sort_key)
        if unmatched:
            raise ObservationError(
                f"{where}.points_right", f"track ids without a left match: {unmatched[:5]}"
            )
    return View(pose, points, points_right)


def _positive_number(value: Any, where: str) -> float:
    if not _is_number(value) or not math.isfinite(value) or value <= 0:
        raise ObservationError(where, f"expected a finite positive number, got {value!r}")
    return float(value)


def _parse_priors(raw: Any) -> Priors:
    if raw is None:
        return Priors()
    if not isinstance(raw, dict):
        raise ObservationError("priors", f"expected an object, got {_kind(raw)}")
    known = {"aspect_ratio", "aspect_ratio_right", "zero_skew"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ObservationError(f"priors.{unknown[0]}", f"unknown prior (known: {sorted(known)})")
    ar = raw.get("aspect_ratio")
    ar_right = raw.get("aspect_ratio_right")
    zero_skew = raw.get("zero_skew", True)
    if not isinstance(zero_skew, bool):
        raise ObservationError("priors.zero_skew", f"expected true or false, got {zero_skew!r}")
    return Priors(
        None if ar is None else _positive_number(ar, "priors.aspect_ratio"),
        None if ar_right is None else _positive_number(ar_right, "priors.aspect_ratio_right"),
        zero_skew,
    )


def _parse_target(raw: Any) -> Target | None:
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ObservationError("target", f"expected an object, got {_kind(raw)}")
    name = raw.get("name", "")
    if not isinstance(name, str):
        raise ObservationError("target.name", f"expected a string, got {_kind(name)}")
    pts_raw = raw.get("points")
    if not isinstance(pts_raw, dict) or not pts_raw:
        raise ObservationError(
            "target.points",
            f"expected a non-empty object of track id -> [x, y, z], got {_kind(pts_raw)}",
        )
    points = {
        tid: _finite_numbers(xyz, 3, f'target.points["{tid}"]')  # type: ignore[misc]
        for tid, xyz in pts_raw.items()
    }
    return Target(name, points)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- writing


def observations_to_document(obs: Observations) -> dict[str, Any]:
    """The JSON-ready ``motioncal.observations/1`` document of ``obs``."""
    views = []
    for view in obs.views:
        entry: dict[str, Any] = {}
        if view.tcp_pose is not None:
            entry["tcp_pose"] = list(view.tcp_pose)
        entry["points"] = {k: list(v) for k, v in view.points.items()}
        if view.points_right is not None:
            entry["points_right"] = {k: list(v) for k, v in view.points_right.items()}
        views.append(entry)
    doc: dict[str, Any] = {
        "format": FORMAT,
        "rig": obs.rig,
        "image_size": list(obs.image_size),
        "views": views,
    }
    p = obs.priors
    if p != Priors():
        doc["priors"] = {
            k: v
            for k, v in (
                ("aspect_ratio", p.aspect_ratio),
                ("aspect_ratio_right", p.aspect_ratio_right),
                ("zero_skew", p.zero_skew),
            )
            if v is not None
        }
    if obs.target is not None:
        doc["target"] = {
            "name": obs.target.name,
            "points": {k: list(v) for k, v in obs.target.points.items()},
        }
    if obs.meta:
        doc["meta"] = obs.meta
    return doc
