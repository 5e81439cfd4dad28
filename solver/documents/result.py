"""The result document ``motioncal.result/1`` every method returns: its one definition.

One shape for all methods: ``format``, ``method``, ``verdict``, ``reasons``,
``warnings``, ``intrinsics``, ``hand_eye``, ``points_tcp`` and ``diagnostics`` (plus
``target_pose`` and ``baseline`` of the target method). A verdict other than
``ok`` carries ``null`` for every estimate (a solver never returns a number it
cannot stand behind), the diagnostics that show why, and ``reasons``: the same
in words an operator can act on (:mod:`solver.documents.reasons`).

This module holds the three things every user of the document shares:

- the schema, :class:`ResultDocument` (typed dictionaries: the document stays
  plain JSON; the HTTP API's OpenAPI description is generated from it);
- the builder, :func:`make_result` (with :func:`to_jsonable`), which every
  method calls and which checks what it builds against the schema;
- the decoder, :func:`decode_result`, which turns a document's ``intrinsics``
  and ``hand_eye`` into arrays (``K``, ``dist``, image size per camera,
  ``R``/``t`` per rigid transform) for the CLI summary, the report, the exports
  and the service. It is the only code that knows the intrinsics' shapes.

The shapes of ``intrinsics``:

- ``model: "pinhole"`` with ``K`` at the top level: the refinement's camera
  (``K``, ``dist``, ``fx``... with their 1-sigma in ``uncertainty``); on a
  stereo rig that is the left camera, and ``right`` holds the right one;
- ``model: "pinhole"`` with ``left`` and ``right``: seed 001's closed form,
  each camera's ``K`` and seed 001's parameters (eq. (3): ``alpha``, ``k``,
  ``u0``, ``v0``) with their spread over the motions;
- ``model: "affine"``: seed 000's affine camera (section 6: ``A'``, ``k``,
  aspect ratio, skew, weak perspective or paraperspective); no ``K``.

Frames: ``R_camera_tcp``, ``t_camera_tcp`` map TCP-frame coordinates to the
(left) camera's frame; ``R_right_left``, ``t_right_left`` left-camera
coordinates to the right camera's; ``R_base_target``, ``t_base_target``
target coordinates to the robot base's. With ``mount: "fixed"`` (a camera fixed in
the cell, docs/eye_to_hand.md) ``hand_eye`` is null and ``camera_base`` /
``base_camera`` hold ``T_camera_base`` and its inverse, ``points_tcp`` the scene
in the TCP frame that carries it, ``tcp_target`` a carried board. Translations in metres, ``K`` in
pixels, distortion in OpenCV's order (``k1, k2, p1, p2[, k3[, k4, k5, k6]]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, NotRequired

import numpy as np
from pydantic import ConfigDict, Field, TypeAdapter, ValidationError, with_config
from typing_extensions import TypedDict

from solver.documents.reasons import verdict_reasons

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

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tx", "ty")
"""OpenCV's distortion coefficients in its order (``cv2.calibrateCamera``'s 14)."""

DIST_SIZES = (4, 5, 8, 12, 14)
"""The distortion vector lengths OpenCV accepts."""

ROTATION_TOLERANCE = 1e-6
"""``|R R^T - I|`` of a rotation matrix read back from JSON (17 significant digits
keep it near 1e-15; 1e-6 catches a matrix that is not a rotation at all)."""

# --------------------------------------------------------------------------- the schema

Open = with_config(ConfigDict(extra="allow"))  # a part may carry more than it names
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Matrix3 = Annotated[list[Vector3], Field(min_length=3, max_length=3)]
Sigma = float | None  # a 1-sigma; null where it is not available
Verdict = Literal[VERDICTS]  # type: ignore[valid-type]


@Open
class CameraUncertainty(TypedDict, total=False):
    """1-sigma of the camera parameters (px), and of each distortion coefficient."""

    fx: Sigma
    fy: Sigma
    cx: Sigma
    cy: Sigma
    skew: Sigma
    dist: dict[str, Sigma]


@Open
class PinholeCamera(TypedDict):
    """A camera of the refinement (or the target method): OpenCV's ``K`` and distortion."""

    model: Literal["pinhole"]
    image_size: NotRequired[Annotated[list[int], Field(min_length=2, max_length=2)]]
    K: Matrix3
    dist: NotRequired[list[float]]
    fx: NotRequired[float]
    fy: NotRequired[float]
    cx: NotRequired[float]
    cy: NotRequired[float]
    skew: NotRequired[float]
    aspect_ratio: NotRequired[float]
    estimated: NotRequired[list[str]]
    prior: NotRequired[
        list[str]
    ]  # held by a prior (a factory calibration), solver/refine/factory.py
    uncertainty: NotRequired[CameraUncertainty]


@Open
class PinholeIntrinsics(PinholeCamera):
    """A mono camera, or a stereo rig's left camera with the right one in ``right``."""

    right: NotRequired[PinholeCamera]


@Open
class ClosedFormCamera(TypedDict):
    """One camera of seed 001's closed form: ``K`` and eq. (3)'s parameters, their
    median over the valid motions and its spread (1.4826 MAD)."""

    K: Matrix3
    alpha: NotRequired[float]
    k: NotRequired[float]
    u0: NotRequired[float]
    v0: NotRequired[float]
    motions_used: NotRequired[int]
    spread: NotRequired[dict[str, Sigma]]


@Open
class StereoPairIntrinsics(TypedDict):
    """Seed 001's closed form: both cameras of the rig."""

    model: Literal["pinhole"]
    left: ClosedFormCamera
    right: ClosedFormCamera


@Open
class AffineIntrinsics(TypedDict):
    """Seed 000's affine camera, ``N = k A' R`` with ``A' = [[a/c, 0], [b/c, 1]]``."""

    model: Literal["affine"]
    A: list[list[float]]
    k: float
    aspect_ratio: float
    skew: float
    projection: Literal["weak_perspective", "paraperspective"]
    A_px_per_m: list[list[float]]
    n_px: list[float]


Intrinsics = PinholeIntrinsics | StereoPairIntrinsics | AffineIntrinsics


@Open
class RigidUncertainty(TypedDict, total=False):
    """1-sigma of a rigid transform; the translation's per axis is ``<t name>_m``."""

    rotation_deg: Sigma
    rotation_axes_deg: list[Sigma]
    rotation_frame: str
    translation_m: Sigma
    centre_m: list[Sigma]  # of -R^T t (the camera centre in the TCP frame), per axis


@Open
class RightLeft(TypedDict):
    """``T_right_left`` of a stereo rig: left-camera coordinates to the right camera's."""

    R_right_left: Matrix3
    t_right_left: Vector3
    rotvec: NotRequired[Vector3]
    uncertainty: NotRequired[RigidUncertainty]


@Open
class HandEye(TypedDict):
    """``T_camera_tcp``: the rotation always, the translation when the method estimates it."""

    R_camera_tcp: Matrix3
    t_camera_tcp: NotRequired[Vector3]
    rotvec: NotRequired[Vector3]
    uncertainty: NotRequired[RigidUncertainty]
    right_left: NotRequired[RightLeft]


@Open
class TargetPose(TypedDict):
    """``T_base_target`` of the target method."""

    R_base_target: Matrix3
    t_base_target: Vector3
    rotvec: NotRequired[Vector3]
    uncertainty: NotRequired[RigidUncertainty]


@Open
class CameraBase(TypedDict):
    """``T_camera_base`` of a fixed camera (``mount: "fixed"``, docs/eye_to_hand.md)."""

    R_camera_base: Matrix3
    t_camera_base: NotRequired[Vector3]
    rotvec: NotRequired[Vector3]
    uncertainty: NotRequired[RigidUncertainty]
    right_left: NotRequired[RightLeft]


@Open
class BaseCamera(TypedDict):
    """``T_base_camera``: the fixed camera's pose in the base frame (``T_camera_base^-1``)."""

    R_base_camera: Matrix3
    t_base_camera: NotRequired[Vector3]
    rotvec: NotRequired[Vector3]
    uncertainty: NotRequired[RigidUncertainty]


@Open
class TcpTarget(TypedDict):
    """``T_tcp_target``: a known board carried by the TCP (``mount: "fixed"``)."""

    R_tcp_target: Matrix3
    t_tcp_target: Vector3
    rotvec: NotRequired[Vector3]
    uncertainty: NotRequired[RigidUncertainty]


@Open
class ResultDocument(TypedDict):
    """``motioncal.result/1``: estimates are null unless ``verdict == "ok"``."""

    format: Literal["motioncal.result/1"]
    method: str
    verdict: Verdict  # type: ignore[valid-type]
    reasons: NotRequired[list[str]]  # why the verdict is not ok; empty for ok
    warnings: list[str]
    intrinsics: Intrinsics | None
    hand_eye: HandEye | None
    points_tcp: dict[str, list[float | None]] | None
    diagnostics: dict[str, Any]
    target_pose: NotRequired[TargetPose]
    baseline: NotRequired[dict[str, Any]]
    mount: NotRequired[Literal["hand", "fixed"]]  # absent: "hand"
    camera_base: NotRequired[CameraBase | None]  # mount "fixed"
    base_camera: NotRequired[BaseCamera | None]  # mount "fixed"
    tcp_target: NotRequired[TcpTarget]  # mount "fixed", the target method


RESULT_SCHEMA = TypeAdapter(ResultDocument)


class ResultError(ValueError):
    """The document is not a ``motioncal.result/1`` one; the message names the field."""


def check_result(doc: Any) -> None:
    """:class:`ResultError` (naming the field) unless ``doc`` follows the schema."""
    if not isinstance(doc, dict) or doc.get("format") != RESULT_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ResultError(f"format: expected {RESULT_FORMAT!r}, got {got!r}")
    try:
        RESULT_SCHEMA.validate_python(doc)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise ResultError(f"{where}: {err['msg']}") from None


# --------------------------------------------------------------------------- the builder


def make_result(
    method: str,
    verdict: str,
    warnings: list[str],
    diagnostics: dict[str, Any],
    intrinsics: dict[str, Any] | None = None,
    hand_eye: dict[str, Any] | None = None,
    points_tcp: dict[str, list[float]] | None = None,
    reasons: list[str] | None = None,
    tcp_poses: Any = None,
    **extra: Any,
) -> dict[str, Any]:
    """Assemble a JSON-ready result; estimates only when ``verdict == "ok"``.

    A refusal gets its ``reasons`` (:func:`solver.documents.reasons.verdict_reasons`):
    the method's own ``reasons`` first, then what the diagnostics show, what to do,
    and the unit hints the robot poses (``tcp_poses``, else ``diagnostics["tcp_poses"]``)
    call for."""
    if verdict not in VERDICTS:
        raise ValueError(f"unknown verdict {verdict!r}")
    ok = verdict == "ok"
    doc: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "method": method,
        "verdict": verdict,
        "reasons": verdict_reasons(verdict, diagnostics, reasons, tcp_poses),
        "warnings": list(warnings),
        "intrinsics": to_jsonable(intrinsics) if ok else None,
        "hand_eye": to_jsonable(hand_eye) if ok else None,
        "points_tcp": to_jsonable(points_tcp) if ok else None,
        "diagnostics": to_jsonable(diagnostics),
    }
    doc.update(to_jsonable(extra))
    check_result(doc)
    return doc


_PLAIN = frozenset((str, int, bool, type(None)))
"""Types that are already JSON as they are (floats too, when finite)."""
_PLAIN_OR_FLOAT = _PLAIN | {float}
_FLOAT = {float}


def to_jsonable(value: Any) -> Any:
    """numpy scalars and arrays to plain Python; non-finite floats to ``None``."""
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            kind = type(v)
            if kind in _PLAIN:
                out[str(k)] = v  # as it is (no call per entry: dicts of 100s of floats)
            elif kind is float:
                out[str(k)] = v if math.isfinite(v) else None
            else:
                out[str(k)] = to_jsonable(v)
        return out
    if isinstance(value, list | tuple):
        kinds = set(map(type, value))
        if kinds <= _PLAIN:
            return list(value)  # strings, ints, booleans (a list of track ids): as they are
        if kinds == _FLOAT and math.isfinite(sum(value)):  # one pass in C
            return list(value)  # finite Python floats (a point, a matrix row): as they are
        if kinds <= _PLAIN_OR_FLOAT and math.isfinite(sum(v for v in value if type(v) is float)):
            return list(value)  # the same, with strings, ints, booleans among them
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            finite = np.isfinite(value)
            if finite.all():
                return value.tolist()  # one pass in C, Python floats
            out = value.astype(object)  # None where not finite
            out[~finite] = None
            return out.tolist()
        if value.dtype.kind in "biu":
            return value.tolist()
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if np.isfinite(f) else None
    return value


# --------------------------------------------------------------------------- the decoder


@dataclass(frozen=True)
class Camera:
    """A pinhole camera of a result: OpenCV's ``K`` (px) and distortion."""

    K: np.ndarray
    dist: np.ndarray | None  # None: the method estimates no distortion
    image_size: tuple[int, int] | None
    sigma: dict[str, float | None] = field(default_factory=dict)  # fx, fy, cx, cy, skew (px)
    dist_sigma: dict[str, float | None] = field(default_factory=dict)  # by DIST_NAMES
    motions_used: int | None = None  # seed 001's closed form: the motions combined

    fx = property(lambda self: float(self.K[0, 0]), doc="focal length in x (px)")
    fy = property(lambda self: float(self.K[1, 1]), doc="focal length in y (px)")
    cx = property(lambda self: float(self.K[0, 2]), doc="principal point u (px)")
    cy = property(lambda self: float(self.K[1, 2]), doc="principal point v (px)")
    skew = property(lambda self: float(self.K[0, 1]), doc="K[0, 1] (px)")

    def dist_terms(self) -> list[tuple[str, float]]:
        """``(name, value)`` of each distortion coefficient, in OpenCV's order."""
        return list(zip(DIST_NAMES, [] if self.dist is None else self.dist.tolist(), strict=False))


@dataclass(frozen=True)
class Rigid:
    """A rigid transform of a result (``R`` maps into the frame named first) and its 1-sigma."""

    R: np.ndarray
    t: np.ndarray | None  # None: the method estimates no translation (m)
    sigma_rotation_deg: float | None = None  # sqrt of the trace of its covariance
    sigma_axes_deg: list[float | None] | None = None
    sigma_translation_m: float | None = None  # sqrt of the trace of its covariance
    sigma_t_m: list[float | None] | None = None  # per axis


@dataclass(frozen=True)
class AffineCamera:
    """Seed 000's affine camera: ``k`` (px/m), ``fy/fx``, skew ``b/c``, its projection class."""

    k: float
    aspect_ratio: float
    skew: float
    projection: str


@dataclass(frozen=True)
class Estimates:
    """What a result estimates, decoded; empty (but for ``method`` and ``verdict``)
    unless the verdict is ``ok``."""

    method: str
    verdict: str
    model: str | None  # the intrinsics' model: "pinhole", "affine", or None
    cameras: dict[str, Camera]  # "left" (a mono rig's only camera) and "right"
    affine: AffineCamera | None
    hand_eye: Rigid | None  # T_camera_tcp of the (left) camera
    right_left: Rigid | None  # T_right_left of a stereo rig
    target_pose: Rigid | None  # T_base_target of the target method
    mount: str = "hand"  # "fixed": an eye-to-hand result (docs/eye_to_hand.md)
    camera_base: Rigid | None = None  # T_camera_base of a fixed camera
    base_camera: Rigid | None = None  # T_base_camera of a fixed camera
    tcp_target: Rigid | None = None  # T_tcp_target: a known board on the tool

    @property
    def stereo(self) -> bool:
        return "right" in self.cameras


def decode_result(doc: Any) -> Estimates:
    """The estimates of a ``motioncal.result/1`` document as arrays; :class:`ResultError`
    names the field when the document does not follow the schema."""
    check_result(doc)
    intr = doc["intrinsics"] or {}
    he = doc["hand_eye"] or {}
    right_left, target = he.get("right_left"), doc.get("target_pose")
    cb, bc, tt = doc.get("camera_base"), doc.get("base_camera"), doc.get("tcp_target")
    if cb is not None and cb.get("right_left"):
        right_left = cb["right_left"]
    return Estimates(
        method=doc["method"],
        verdict=doc["verdict"],
        model=intr.get("model"),
        cameras=_cameras(intr),
        affine=_affine(intr) if intr.get("model") == "affine" else None,
        hand_eye=_rigid(he, "camera_tcp", "hand_eye") if he else None,
        right_left=_rigid(right_left, "right_left", "hand_eye.right_left") if right_left else None,
        target_pose=_rigid(target, "base_target", "target_pose") if target else None,
        mount=doc.get("mount", "hand"),
        camera_base=_rigid(cb, "camera_base", "camera_base") if cb else None,
        base_camera=_rigid(bc, "base_camera", "base_camera") if bc else None,
        tcp_target=_rigid(tt, "tcp_target", "tcp_target") if tt else None,
    )


def _cameras(intr: dict[str, Any]) -> dict[str, Camera]:
    """The only place that knows where each camera is: ``left``/``right`` (seed 001's
    closed form), or the (left) camera at the top level with ``right`` nested."""
    if "left" in intr:
        return {cam: _camera(intr[cam], f"intrinsics.{cam}") for cam in ("left", "right")}
    if "K" not in intr:
        return {}
    cameras = {"left": _camera(intr, "intrinsics")}
    if "right" in intr:
        cameras["right"] = _camera(intr["right"], "intrinsics.right")
    return cameras


def _camera(d: dict[str, Any], where: str) -> Camera:
    K = np.asarray(d["K"], dtype=float)
    if not np.all(np.isfinite(K)):
        raise ResultError(f"{where}.K: not finite")
    dist = None if d.get("dist") is None else np.asarray(d["dist"], dtype=float)
    if dist is not None and dist.size not in DIST_SIZES:
        raise ResultError(f"{where}.dist: expected {DIST_SIZES} coefficients, got {dist.size}")
    u = d.get("uncertainty") or {}
    size = d.get("image_size")
    return Camera(
        K,
        dist,
        None if size is None else (int(size[0]), int(size[1])),
        {n: u[n] for n in ("fx", "fy", "cx", "cy", "skew") if n in u},
        dict(u.get("dist") or {}),
        d.get("motions_used"),
    )


def _rigid(d: dict[str, Any], frames: str, where: str) -> Rigid:
    R_key, t_key = f"R_{frames}", f"t_{frames}"
    R = np.asarray(d[R_key], dtype=float)
    if not np.allclose(R @ R.T, np.eye(3), atol=ROTATION_TOLERANCE):
        raise ResultError(f"{where}.{R_key}: not a rotation matrix")
    t = d.get(t_key)
    u = d.get("uncertainty") or {}
    return Rigid(
        R,
        None if t is None else np.asarray(t, dtype=float),
        u.get("rotation_deg"),
        u.get("rotation_axes_deg"),
        u.get("translation_m"),
        u.get(f"{t_key}_m"),
    )


def _affine(intr: dict[str, Any]) -> AffineCamera:
    return AffineCamera(intr["k"], intr["aspect_ratio"], intr["skew"], intr["projection"])
