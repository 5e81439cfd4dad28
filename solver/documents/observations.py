"""The observation exchange format ``motioncal.observations/1``: its one schema.

The format is described in ``docs/observations.md``. This module is the
boundary: :class:`ObservationsDocument` (pydantic) holds every bound and every
plausibility check of the format, FastAPI's OpenAPI of ``POST /v1/solve`` is
generated from it, and the CLI, the routine and the HTTP service all parse
through :func:`parse_observations` / :func:`parse_observations_json`. Every
refusal is an :class:`ObservationError` whose message names the field and the
view, e.g. ``views[3].tcp_pose: expected 6 finite numbers, got 5``. Inside the
solver the parsed :class:`Observations` (plain frozen dataclasses) are trusted.

Frames and conventions:
- ``views[i].tcp_pose`` is ``T_base_tcp`` of view *i* in UR's
  ``[x, y, z, rx, ry, rz]`` form (metres, rotation vector in radians;
  :mod:`solver.poses`).
- Pixels: origin at the centre of the top-left pixel, ``u`` right, ``v`` down.
- The seeds' motion between views 1 and *i* is ``B_1i = T_i^-1 T_1``
  (:func:`solver.poses.motion_tcp1_to_tcpi`).
- ``mount`` (``hand``, the default, or ``fixed``) says where the camera is; with
  ``fixed`` the camera is still and the scene moves with the TCP
  (:mod:`solver.eye_to_hand`).

No file I/O here: callers read the JSON text and hand it to
:func:`parse_observations_json` or :func:`parse_observations`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from itertools import chain
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    Strict,
    ValidationError,
    model_validator,
)

from solver.poses import POSITION_LIMIT_M, ROTATION_LIMIT_RAD, pose_problem, pose_to_matrix

FORMAT = "motioncal.observations/1"
RIGS = ("mono", "stereo")
MOUNTS = ("hand", "fixed")
"""Where the camera is: ``hand`` on the robot's tool (eye-in-hand), ``fixed`` in the
cell, watching a scene the TCP carries (eye-to-hand, docs/eye_to_hand.md)."""
KNOWN_PRIORS = ("aspect_ratio", "aspect_ratio_right", "zero_skew")

IMAGE_MARGIN = 1.0
"""Image points may lie up to this many image widths/heights outside the image
(undistorted coordinates can leave it a little; anything farther is not a
measurement but a unit or sign error, and only makes the solvers' arithmetic
overflow)."""


class ObservationError(ValueError):
    """A malformed observation document; ``field`` is the offending field path."""

    def __init__(self, field_path: str, message: str) -> None:
        super().__init__(f"{field_path}: {message}")
        self.field = field_path
        self.reason = message


# --------------------------------------------------------------------------- parsed value


@dataclass(frozen=True)
class View:
    """One robot position: the TCP pose and the image points seen there."""

    tcp_pose: tuple[float, ...] | None
    points: dict[str, tuple[float, float]]
    points_right: dict[str, tuple[float, float]] | None = None
    uv: np.ndarray | None = field(default=None, init=False, compare=False, repr=False)
    """``points``' values as a read-only ``(m, 2)`` array in their order, where the parse
    made one (:meth:`ObservationsDocument.to_observations`), for :func:`complete_tracks`.
    Not an argument: a view made from another (``dataclasses.replace``) has none."""

    def _with_uv(self, uv: np.ndarray | None) -> View:
        object.__setattr__(self, "uv", uv)  # frozen: set once, by the parse
        return self

    @property
    def T_base_tcp(self) -> np.ndarray:
        """4x4 transform mapping TCP-frame coordinates to base-frame ones."""
        if self.tcp_pose is None:
            raise ValueError("this view has no tcp_pose")
        return pose_to_matrix(self.tcp_pose)


@dataclass(frozen=True)
class Priors:
    """What the user knows of the camera (docs/observations.md, ``priors``)."""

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
    mount: str = "hand"  # one of MOUNTS

    @property
    def track_ids(self) -> list[str]:
        """Every track id seen in any view, in a stable (numeric-aware) order."""
        ids: set[str] = set()
        for view in self.views:
            ids.update(view.points)
        return sorted(ids, key=_track_sort_key)

    def T_base_tcp_all(self) -> np.ndarray:
        """Stack of the views' ``T_base_tcp``, shape ``(n, 4, 4)`` (one conversion of
        every pose at once)."""
        poses = [view.tcp_pose for view in self.views]
        if any(pose is None for pose in poses):
            raise ValueError("this view has no tcp_pose")
        if not poses:
            return np.zeros((0, 4, 4))
        return pose_to_matrix(np.array(poses, dtype=float))


def _track_sort_key(track_id: str) -> tuple[int, int | str]:
    return (0, int(track_id)) if track_id.isdigit() else (1, track_id)


def complete_tracks(
    views: tuple[View, ...] | list[View], right: bool = False
) -> tuple[list[str], np.ndarray]:
    """Tracks seen in every view: their ids and their points, shape ``(n, k, 2)``."""
    maps = [(v.points_right or {}) if right else v.points for v in views]
    if not maps:
        return [], np.zeros((0, 0, 2))
    keys = list(maps[0])
    if all(list(m) == keys for m in maps[1:]):  # every view the same ids in the same order
        order = sorted(range(len(keys)), key=list(map(_track_sort_key, keys)).__getitem__)
        arrays = [None if right else v.uv for v in views]
        if all(a is not None and len(a) == len(keys) for a in arrays):  # the parse's arrays
            pts = np.stack(arrays)  # type: ignore[arg-type]
        else:
            flat = chain.from_iterable(chain.from_iterable(m.values() for m in maps))
            pts = np.fromiter(flat, dtype=float, count=2 * len(maps) * len(keys))
        uv = np.ascontiguousarray(pts.reshape(len(maps), len(keys), 2)[:, order])
        return [keys[j] for j in order], uv
    common = set(maps[0])
    for m in maps[1:]:
        common &= set(m)
    ids = sorted(common, key=_track_sort_key)
    flat = chain.from_iterable(m[t] for m in maps for t in ids)  # x, y of each
    pts = np.fromiter(flat, dtype=float, count=2 * len(maps) * len(ids))
    return ids, pts.reshape(len(maps), len(ids), 2)


# --------------------------------------------------------------------------- the schema

Number = Annotated[float, Strict(), Field(allow_inf_nan=False)]
TrackId = Annotated[str, Field(min_length=1, description="names one scene point in every view")]


def _vector(count: int, what: str) -> Any:
    return Annotated[
        tuple[Number, ...], Field(min_length=count, max_length=count, description=what)
    ]


Pixel = _vector(2, "[u, v] in pixels, origin at the centre of the top-left pixel, v down")
TcpPose = _vector(6, "T_base_tcp as UR's [x, y, z, rx, ry, rz] (m, rotation vector in rad)")
TargetPoint = _vector(3, "[x, y, z] in the target frame, m")
PositiveNumber = Annotated[float, Strict(), Field(gt=0, allow_inf_nan=False)]
Side = Annotated[int, Strict(), Field(gt=0)]


class ObservationView(BaseModel):
    """``views[i]``: one robot position and the image points seen there."""

    tcp_pose: TcpPose | None = Field(None, description="required for a mono rig")
    points: dict[TrackId, Pixel] = Field(description="the (left) camera's points by track id")
    points_right: dict[TrackId, Pixel] | None = Field(
        None, description="stereo only: right-camera points, same track ids as the left"
    )


class PriorsDocument(BaseModel):
    """``priors``: what the user knows of the camera."""

    model_config = ConfigDict(extra="forbid")

    aspect_ratio: PositiveNumber | None = Field(None, description="k = fy/fx (seed 001 eq. (3))")
    aspect_ratio_right: PositiveNumber | None = None
    zero_skew: Annotated[bool, Strict()] = True


class TargetDocument(BaseModel):
    """``target``: a known calibration target, for target-based methods only."""

    name: Annotated[str, Strict()] = ""
    points: Annotated[dict[TrackId, TargetPoint], Field(min_length=1)]


class ObservationsDocument(BaseModel):
    """``motioncal.observations/1`` (docs/observations.md): the one schema of the format."""

    format: Literal["motioncal.observations/1"]
    rig: Literal["mono", "stereo"] = Field(
        description="mono: every view needs its tcp_pose; stereo: tcp_pose optional, "
        "points_right allowed"
    )
    image_size: Annotated[tuple[Side, ...], Field(min_length=2, max_length=2)]
    mount: Literal["hand", "fixed"] = Field(
        "hand",
        description="hand: the camera is on the tool and the scene is still; fixed: the "
        "camera is still in the cell and the scene is carried by the TCP (eye-to-hand)",
    )
    views: Annotated[list[ObservationView], Field(min_length=1)]
    priors: PriorsDocument | None = None
    target: TargetDocument | None = None
    meta: dict[str, Any] = Field(default_factory=dict, description="free")

    _uv: list[np.ndarray] | None = PrivateAttr(None)
    """Every view's ``points`` as an array (:func:`_flat_points`, made by the limits check)."""

    @model_validator(mode="after")
    def _consistent_and_plausible(self) -> ObservationsDocument:
        _check_rig(self)
        _check_plausible(self)
        return self

    def to_observations(self) -> Observations:
        """The solvers' value of this (validated) document."""
        uv = self._uv or [None] * len(self.views)
        views = tuple(
            View(v.tcp_pose, v.points, v.points_right)._with_uv(a)
            for v, a in zip(self.views, uv, strict=True)
        )
        p, t = self.priors, self.target
        priors = (
            Priors() if p is None else Priors(p.aspect_ratio, p.aspect_ratio_right, p.zero_skew)
        )
        target = None if t is None else Target(t.name, t.points)  # type: ignore[arg-type]
        return Observations(
            self.rig,
            self.image_size,  # type: ignore[arg-type]
            views,
            priors,
            target,
            self.meta,
            self.mount,
        )


def _check_rig(doc: ObservationsDocument) -> None:
    """What depends on the rig: a mono view needs its pose, right points need a stereo
    rig and a left match."""
    for i, view in enumerate(doc.views):
        where = f"views[{i}]"
        if view.tcp_pose is None and doc.rig == "mono":
            raise ObservationError(f"{where}.tcp_pose", "required for a mono rig, missing")
        if view.points_right is None:
            continue
        if doc.rig != "stereo":
            raise ObservationError(
                f"{where}.points_right", f"only allowed on a stereo rig, this rig is {doc.rig!r}"
            )
        unmatched = sorted(set(view.points_right) - set(view.points), key=_track_sort_key)
        if unmatched:
            raise ObservationError(
                f"{where}.points_right", f"track ids without a left match: {unmatched[:5]}"
            )


def _image_bounds(image_size: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    size = np.array(image_size, dtype=float)
    return -IMAGE_MARGIN * size, (1 + IMAGE_MARGIN) * size


def _flat_points(doc: ObservationsDocument) -> np.ndarray:
    """Every image point of the document, ``(m, 2)``: each view's ``points`` in order, then
    each view's ``points_right``. The left ones are kept, a read-only array per view
    (``doc._uv``, then :attr:`View.uv`)."""
    maps = [v.points for v in doc.views] + [v.points_right for v in doc.views if v.points_right]
    sizes = list(map(len, maps))
    flat = chain.from_iterable(chain.from_iterable(map(dict.values, maps)))  # u, v of each
    uv = np.fromiter(flat, dtype=float, count=2 * sum(sizes)).reshape(-1, 2)
    uv.setflags(write=False)
    ends = np.cumsum(sizes[: len(doc.views)]).tolist()
    doc._uv = [uv[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]
    return uv


def _plausible(doc: ObservationsDocument) -> bool:
    """Every number within the limits (one vectorised pass; the common case)."""
    lo, hi = _image_bounds(doc.image_size)
    poses = np.array([v.tcp_pose for v in doc.views if v.tcp_pose is not None]).reshape(-1, 6)
    uv = _flat_points(doc)
    return bool(
        np.all(np.abs(poses[:, :3]) <= POSITION_LIMIT_M)
        and np.all(np.linalg.norm(poses[:, 3:], axis=1) <= ROTATION_LIMIT_RAD)
        and np.all((uv >= lo) & (uv <= hi))
    )


def _check_plausible(doc: ObservationsDocument) -> None:
    """Refuse numbers no camera or robot produces, naming the field."""
    if _plausible(doc):
        return
    lo, hi = _image_bounds(doc.image_size)
    w, h = doc.image_size
    for i, view in enumerate(doc.views):
        problem = None if view.tcp_pose is None else pose_problem(view.tcp_pose)
        if problem is not None:
            raise ObservationError(f"views[{i}].tcp_pose", problem)
        for name, points in (("points", view.points), ("points_right", view.points_right)):
            for track, uv in (points or {}).items():
                if np.any(np.asarray(uv) < lo) or np.any(np.asarray(uv) > hi):
                    raise ObservationError(
                        f'views[{i}].{name}["{track}"]',
                        f"{list(uv)} is far outside the {w}x{h} image",
                    )


# --------------------------------------------------------------------------- parsing


def parse_observations_json(text: str | bytes) -> Observations:
    """Parse JSON text; malformed JSON is refused as an :class:`ObservationError`."""
    try:
        return ObservationsDocument.model_validate_json(text).to_observations()
    except ValidationError as exc:
        try:
            doc = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as bad:
            raise ObservationError("(document)", f"not valid JSON: {bad}") from None
        raise _observation_error(exc, doc) from None


def parse_observations(doc: Any) -> Observations:
    """Validate a decoded document and return :class:`Observations`.

    Raises :class:`ObservationError` naming the first offending field.
    """
    try:
        return ObservationsDocument.model_validate(doc).to_observations()
    except ValidationError as exc:
        raise _observation_error(exc, doc) from None


# --------------------------------------------------------------------------- messages
# pydantic finds the first offending field; these say what it should have been, in
# the words of docs/observations.md, and name it as a path (views[3].points["17"]).

_EXPECTED = {
    ("views",): "a list of views",
    ("priors",): "an object",
    ("target",): "an object",
    ("meta",): "an object",
    ("views", "*"): "an object",
    ("views", "*", "points"): "an object of track id -> [u, v]",
    ("views", "*", "points_right"): "an object of track id -> [u, v]",
    ("target", "points"): "a non-empty object of track id -> [x, y, z]",
    ("target", "name"): "a string",
    ("priors", "zero_skew"): "true or false",
    ("priors", "aspect_ratio"): "a finite positive number",
    ("priors", "aspect_ratio_right"): "a finite positive number",
}


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(value), type(value).__name__
    )


def _path(loc: tuple[Any, ...]) -> str:
    out = ""
    for key in loc:
        if isinstance(key, int):
            out += f"[{key}]"
        elif out.endswith(("points", "points_right")) and not out.endswith("."):
            out += f'["{key}"]'
        else:
            out += f".{key}" if out else str(key)
    return out


def _at(doc: Any, loc: tuple[Any, ...]) -> Any:
    for key in loc:
        doc = doc[key]
    return doc


def _vector_message(value: Any, count: int) -> str:
    what = f"expected {count} finite numbers"
    if not isinstance(value, list | tuple):
        return f"{what}, got {_kind(value)}"
    if len(value) != count:
        return f"{what}, got {len(value)}"
    for j, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            return f"{what}, got {x!r} at index {j}"
    return what


def _observation_error(exc: ValidationError, doc: Any) -> ObservationError:
    """The first of pydantic's errors as an :class:`ObservationError`."""
    error = exc.errors()[0]
    cause = (error.get("ctx") or {}).get("error")
    if isinstance(cause, ObservationError):
        return cause
    loc = tuple(error["loc"])
    if not loc:
        return ObservationError("(document)", f"expected a JSON object, got {_kind(doc)}")
    head = loc[0]
    if head == "format":
        return ObservationError("format", f"expected {FORMAT!r}, got {doc.get(head)!r}")
    if head == "rig":
        return ObservationError("rig", f"expected one of {list(RIGS)}, got {doc.get(head)!r}")
    if head == "mount":
        return ObservationError("mount", f"expected one of {list(MOUNTS)}, got {doc.get(head)!r}")
    if head == "image_size":
        return ObservationError(
            "image_size", f"expected [width, height] as 2 positive integers, got {doc.get(head)!r}"
        )
    if head == "priors" and error["type"] == "extra_forbidden":
        return ObservationError(_path(loc), f"unknown prior (known: {sorted(KNOWN_PRIORS)})")
    return _field_error(error, loc, doc)


def _vector_on(loc: tuple[Any, ...]) -> tuple[int, int] | None:
    """Where the vector on ``loc`` ends (``tcp_pose``, ``points["17"]``) and its length."""
    for k, key in enumerate(loc):
        if key == "tcp_pose":
            return k + 1, 6
        if key in ("points", "points_right") and len(loc) > k + 1:
            return k + 2, 3 if loc[0] == "target" else 2
    return None


def _field_error(error: Any, loc: tuple[Any, ...], doc: Any) -> ObservationError:
    """Errors inside ``views`` and ``target``: a vector, a missing or a mistyped field."""
    if "[key]" in loc:
        where = _path(loc[: loc.index("[key]") - 1])
        return ObservationError(where, "track ids must be non-empty strings")
    vector = _vector_on(loc)
    if vector is not None:
        end, count = vector
        return ObservationError(_path(loc[:end]), _vector_message(_at(doc, loc[:end]), count))
    if error["type"] == "missing":
        return ObservationError(_path(loc), "missing")
    if loc == ("views",) and error["type"] == "too_short":
        return ObservationError("views", "expected at least one view, got none")
    pattern = tuple("*" if isinstance(k, int) else k for k in loc)
    expected = _EXPECTED.get(pattern)
    if expected is None:
        return ObservationError(_path(loc), error["msg"])
    value = _at(doc, loc)
    got = repr(value) if pattern[0] == "priors" and len(pattern) > 1 else _kind(value)
    return ObservationError(_path(loc), f"expected {expected}, got {got}")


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
    if obs.mount != "hand":
        doc["mount"] = obs.mount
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
