"""One presentation of a ``motioncal.result/1``: what the CLI summary, the report and
the operator's page show, each in its own form, from the same rows.

For every estimate a row: its name, value, unit (mm, deg, px; ``-`` for a pure
number), 1-sigma in the same unit, and its status:

- ``estimated``: free in the fit (its 1-sigma is the fit's, or seed 001's
  spread over the motions for the stereo closed form);
- ``fixed``: held at the value shown (zero skew, the distortion terms the model
  selection left out, a known camera);
- ``prior``: follows from a prior the observations gave (``fy`` from a known
  aspect ratio);
- ``unobservable``: the method cannot estimate it from such data (an affine
  camera has no centre, so no hand-eye translation; the stereo closed form uses
  no robot poses, so no hand-eye at all).

Frames are labelled in every section's title, both ways round for the hand-eye:

- ``T_camera_tcp`` (camera <- TCP) maps TCP-frame coordinates to camera-frame
  ones, ``x_camera = R_camera_tcp x_tcp + t_camera_tcp``: the result's own form;
- ``T_tcp_camera`` (the camera's pose in the TCP frame) is its inverse, what a
  URDF joint, easy_handeye and a bracket drawing give: the camera's position on
  the tool (mm) and its orientation as URDF's fixed-axis roll, pitch, yaw
  (``R = Rz(yaw) Ry(pitch) Rx(roll)``, degrees; :func:`service.exports.joint_origin`).

Its 1-sigma is propagated from the result's per-axis 1-sigma of the rotation
perturbation ``exp([w]x) R`` and of the translation, taken as independent (the
result does not carry their correlations), by a numerical Jacobian.

Warnings, besides the solver's: features covering a small part of the image
(:data:`COVERAGE_MIN_AREA_FRACTION`), a distortion no lens has
(:data:`DISTORTION_MAX_CORNER_SHIFT`, a radial mapping that folds back), and a
hand-eye 1-sigma too large to use (:data:`LARGE_SIGMA_MM`, :data:`LARGE_SIGMA_DEG`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from planner.kinematics import get_model
from service.exports import joint_origin
from solver.board_check import DISAGREEMENT_WARNING, disagreement_text
from solver.documents.result import Camera, Estimates, Rigid, decode_result

COVERAGE_MIN_AREA_FRACTION = 0.25
"""Warning ``poor_image_coverage`` when the convex hull of a camera's features covers
less than this fraction of its image. Distortion grows with the radius (``k1 r^2``,
``k2 r^4``): fitted inside a small disc it is extrapolated to the corners, and the
focal length and principal point trade off against each other. OpenCV's and ROS's
calibration guides ask for features over the whole image; a quarter of the image
is the least that still reaches half-way to every edge. The simulated demo's 8-view
set covers 5 %."""

DISTORTION_MAX_CORNER_SHIFT = 0.35
"""Warning ``implausible_distortion`` when the radial distortion moves the image
corner by more than this fraction of its distance from the principal point: a
rectilinear lens wide enough for that (over about 120 degrees across) needs a
fisheye model, which motioncal does not fit. Also when the radial mapping folds
back (``d r_distorted / d r <= 0``) inside the image, which no lens does."""

LARGE_SIGMA_MM = 10.0
"""Warning ``large_uncertainty`` above this hand-eye translation 1-sigma (per axis):
a centimetre misplaces a grasp by more than a typical gripper's tolerance."""

LARGE_SIGMA_DEG = 1.0
"""Warning ``large_uncertainty`` above this hand-eye rotation 1-sigma: 1 degree moves
a point 0.5 m away by 9 mm."""

WARNING_TEXT = {
    "perspective_effects": "the affine model carries a bias of a few degrees on this "
    "perspective camera: prefer method refine",
    "weak_motion_conditioning": "the motions are only weakly different: the result is "
    "sensitive to noise; plan motions about more different axes",
    "robot_poses_inconsistent": "the robot poses disagree with the images by more than "
    "three times their prior: check the TCP offset and the pose units",
    "mismatches_excluded": "mismatched observations were found and excluded",
    "uncertainty_unavailable": "the 1-sigma could not be computed",
}
"""Sentences for the solver warnings an operator most often needs explained."""

STATUSES = ("estimated", "fixed", "prior", "unobservable", "measured")
"""``measured``: a row of the fit (RMS, counts), not an estimate."""


@dataclass
class Row:
    """One estimate: value and 1-sigma in ``unit``."""

    name: str
    value: float | list[float] | str | None
    unit: str
    sigma: float | None = None
    status: str = "estimated"
    note: str = ""


@dataclass
class Section:
    """A group of rows in one frame: ``key`` for code, ``title`` says the frame."""

    key: str
    title: str
    rows: list[Row] = field(default_factory=list)
    note: str = ""


@dataclass
class WarningLine:
    code: str
    message: str


@dataclass
class Presentation:
    method: str
    verdict: str
    reasons: list[str]
    warnings: list[WarningLine]
    sections: list[Section]

    def as_json(self) -> dict[str, Any]:
        return asdict(self)

    def section(self, key: str) -> Section | None:
        return next((s for s in self.sections if s.key == key), None)


# --------------------------------------------------------------------------- cameras


def _intrinsic_status(name: str, estimated: list[str] | None, sigma: float | None) -> str:
    if estimated is None:
        return "estimated"
    if name in estimated:
        return "estimated"
    if name == "fy" and "fx" in estimated:
        return "prior"  # fy = aspect_ratio * fx, the aspect ratio known
    return "fixed"


def _camera_section(key: str, title: str, cam: Camera, raw: dict[str, Any]) -> Section:
    estimated = raw.get("estimated")
    size = f"{cam.image_size[0]}x{cam.image_size[1]} " if cam.image_size else ""
    section = Section(key, f"{title}: K and distortion (pixels of the {size}image)")
    if cam.motions_used is not None:  # seed 001's closed form, eq. (3)
        spread = raw.get("spread") or {}
        section.note = (
            f"seed 001, eq. (3): alpha={cam.fx:.2f} k={cam.fy / cam.fx:.4f} u0={cam.cx:.2f} "
            f"v0={cam.cy:.2f} px; 1-sigma: the spread over the {cam.motions_used} motions"
        )
        for name, value, unit in (
            ("alpha (fx)", cam.fx, "px"),
            ("k (fy/fx)", cam.fy / cam.fx, "-"),
            ("u0 (cx)", cam.cx, "px"),
            ("v0 (cy)", cam.cy, "px"),
        ):
            section.rows.append(Row(name, value, unit, spread.get(name.split()[0])))
        section.rows.append(Row("distortion", "none", "-", None, "fixed", "not modelled"))
        return section
    for name in ("fx", "fy", "cx", "cy", "skew"):
        sigma = cam.sigma.get(name)
        status = (
            "prior" if name in raw.get("prior", ()) else _intrinsic_status(name, estimated, sigma)
        )
        section.rows.append(Row(name, getattr(cam, name), "px", sigma, status))
    if cam.dist is None:
        section.rows.append(Row("distortion", "none", "-", None, "fixed", "not modelled"))
        return section
    for name, value in cam.dist_terms():
        status = (
            "prior" if name in raw.get("prior", ()) else _intrinsic_status(name, estimated, None)
        )
        note = "not estimated" if status == "fixed" else ""
        section.rows.append(Row(name, value, "-", cam.dist_sigma.get(name), status, note))
    return section


def _affine_section(est: Estimates) -> Section:
    a = est.affine
    assert a is not None
    return Section(
        "affine_camera",
        f"affine camera (seed 000, {a.projection.replace('_', ' ')})",
        [
            Row("k (scale)", a.k, "px/m"),
            Row("aspect ratio (fy/fx)", a.aspect_ratio, "-"),
            Row("skew (b/c)", a.skew, "-"),
            Row("focal length", "none", "px", None, "unobservable", "an affine camera has none"),
        ],
    )


# --------------------------------------------------------------------------- transforms


def _sigma_t_mm(rigid: Rigid) -> list[float | None]:
    s = rigid.sigma_t_m or [None] * 3
    return [None if v is None else 1000 * v for v in s]


def _translation_rows(t_m: np.ndarray | None, sigma_mm: list[float | None], what: str) -> list[Row]:
    if t_m is None:
        note = "an affine camera has no centre" if what else ""
        return [Row(f"{a}", None, "mm", None, "unobservable", note) for a in "xyz"]
    return [Row(a, 1000 * float(v), "mm", s) for a, v, s in zip("xyz", t_m, sigma_mm, strict=True)]


def _forward_section(key: str, title: str, rigid: Rigid, what: str) -> Section:
    """A transform as the result holds it: t (mm), the rotation vector (deg)."""
    section = Section(key, title)
    section.rows += _translation_rows(rigid.t, _sigma_t_mm(rigid), what)
    rv = np.degrees(Rotation.from_matrix(rigid.R).as_rotvec())
    axes = rigid.sigma_axes_deg or [None] * 3
    section.rows += [
        Row(f"rotation vector {a}", float(v), "deg", s)
        for a, v, s in zip("xyz", rv, axes, strict=True)
    ]
    section.rows.append(
        Row("rotation angle", float(np.linalg.norm(rv)), "deg", rigid.sigma_rotation_deg)
    )
    return section


def _inverse(w: np.ndarray, dt: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``[xyz (m), rpy (rad)]`` of ``T_tcp_camera`` after perturbing ``T_camera_tcp``."""
    R_p = Rotation.from_rotvec(w).as_matrix() @ R
    xyz, rpy = joint_origin(R_p, t + dt)
    return np.concatenate([xyz, rpy])


def inverse_sigma(rigid: Rigid) -> tuple[list[float | None], list[float | None]]:
    """1-sigma of ``T_tcp_camera``'s ``xyz`` (mm) and ``rpy`` (deg), propagated from
    ``T_camera_tcp``'s per-axis 1-sigma (taken as independent)."""
    if rigid.t is None or not rigid.sigma_axes_deg or not rigid.sigma_t_m:
        return [None] * 3, [None] * 3
    if any(s is None for s in [*rigid.sigma_axes_deg, *rigid.sigma_t_m]):
        return [None] * 3, [None] * 3
    sd = np.concatenate([np.radians(rigid.sigma_axes_deg), rigid.sigma_t_m])
    eps = 1e-7
    J = np.empty((6, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        plus = _inverse(d[:3], d[3:], rigid.R, rigid.t)
        minus = _inverse(-d[:3], -d[3:], rigid.R, rigid.t)
        diff = plus - minus
        diff[3:] = (diff[3:] + np.pi) % (2 * np.pi) - np.pi  # rpy wrap
        J[:, k] = diff / (2 * eps)
    sigma = np.sqrt((J**2) @ (sd**2))
    return (1000 * sigma[:3]).tolist(), np.degrees(sigma[3:]).tolist()


def _camera_in_tcp_section(rigid: Rigid) -> Section:
    xyz, rpy = joint_origin(rigid.R, rigid.t)
    s_xyz, s_rpy = inverse_sigma(rigid)
    section = Section(
        "tcp_camera",
        "the camera's pose in the TCP frame (T_tcp_camera = T_camera_tcp^-1): "
        "what a URDF joint, easy_handeye and a bracket drawing show",
        note="position of the camera's optical centre on the tool; orientation as URDF "
        "roll, pitch, yaw (fixed axes x, y, z)",
    )
    if xyz is None:
        section.rows += _translation_rows(None, [None] * 3, "affine")
    else:
        section.rows += [
            Row(a, 1000 * float(v), "mm", s) for a, v, s in zip("xyz", xyz, s_xyz, strict=True)
        ]
    section.rows += [
        Row(n, float(np.degrees(v)), "deg", s)
        for n, v, s in zip(("roll", "pitch", "yaw"), rpy, s_rpy, strict=True)
    ]
    return section


def _right_left_section(rigid: Rigid) -> Section:
    section = _forward_section(
        "right_left",
        "right camera <- left camera (T_right_left: maps left-camera coordinates to "
        "right-camera ones)",
        rigid,
        "",
    )
    if rigid.t is not None:
        base = 1000 * float(np.linalg.norm(rigid.t))
        s = _sigma_t_mm(rigid)
        sigma = None
        if all(v is not None for v in s) and base > 0:  # the norm's 1-sigma, to first order
            unit = 1000 * rigid.t / base  # d|t| / dt
            sigma = float(np.sqrt(sum((u * v) ** 2 for u, v in zip(unit, s, strict=True))))
        section.rows.insert(0, Row("baseline |t|", base, "mm", sigma))
    return section


def _hand_eye_sections(est: Estimates) -> list[Section]:
    if est.hand_eye is None:
        if est.stereo and est.model is not None:
            return [
                Section(
                    "camera_tcp",
                    "hand-eye (camera <- TCP)",
                    [Row("T_camera_tcp", None, "-", None, "unobservable", "no robot poses used")],
                )
            ]
        return []
    left = " of the left camera" if est.stereo else ""
    forward = _forward_section(
        "camera_tcp",
        f"hand-eye{left}: camera <- TCP (T_camera_tcp: maps TCP-frame coordinates to "
        "camera-frame ones, the result's own form)",
        est.hand_eye,
        "affine",
    )
    return [forward, _camera_in_tcp_section(est.hand_eye)]


def _fixed_camera_sections(est: Estimates) -> list[Section]:
    """A camera fixed in the cell (``mount: "fixed"``, docs/eye_to_hand.md): where it is
    in the base frame, and the result's forward form; each with its own 1-sigma (the
    result propagates it through the inverse with the correlations)."""
    if est.base_camera is None or est.camera_base is None:
        return []
    where = _forward_section(
        "base_camera",
        "camera in base frame (T_base_camera: the fixed camera's pose, maps camera-frame "
        "coordinates to base-frame ones; what a URDF joint base_link -> camera gives)",
        est.base_camera,
        "affine",
    )
    forward = _forward_section(
        "camera_base",
        "base in camera frame (T_camera_base = T_base_camera^-1: maps base-frame "
        "coordinates to camera-frame ones)",
        est.camera_base,
        "affine",
    )
    return [where, forward]


def _target_section(rigid: Rigid) -> Section:
    return _forward_section(
        "base_target",
        "the board in the base frame (T_base_target: maps target coordinates to base ones)",
        rigid,
        "",
    )


# --------------------------------------------------------------------------- fit


def _measured(name: str, value: Any, unit: str, note: str = "") -> Row:
    """A row of the fit: a measurement of how well the result explains the data."""
    return Row(name, value, unit, None, "measured", note)


def _fit_section(result: dict[str, Any], epipolar_px: float | None) -> Section:
    d = result.get("diagnostics") or {}
    rows = []
    if d.get("views") is not None:
        rows.append(_measured("views", d["views"], "-"))
    for key, name in (("reprojection_rms_px", "reprojection RMS"), ("affine_rms_px", "affine RMS")):
        if d.get(key) is not None:
            rows.append(_measured(name, d[key], "px"))
    F = d.get("F") if isinstance(d.get("F"), dict) else {}
    if F.get("rms_sampson_px") is not None:
        rows.append(
            _measured("epipolar RMS", F["rms_sampson_px"], "px", "Sampson, the estimated F")
        )
    elif epipolar_px is not None:
        rows.append(_measured("epipolar RMS", epipolar_px, "px", "Sampson, F of the result"))
    if d.get("inlier_observations") is not None:
        rows.append(_measured("inlier observations", d["inlier_observations"], "-"))
    if result.get("points_tcp"):
        rows.append(_measured("points reconstructed", len(result["points_tcp"]), "-"))
    pose = d.get("robot_pose") or {}
    if pose.get("modelled"):
        note = (
            f"{pose['correction_rms_deg']:.3g} deg; prior {pose['prior_sigma_mm']:.3g} mm, "
            f"{pose['prior_sigma_deg']:.3g} deg"
        )
        rows.append(_measured("robot pose corrections RMS", pose["correction_rms_mm"], "mm", note))
    return Section("fit", "fit (how well the result explains the images)", rows)


def _residual_views(result: dict[str, Any]) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """``(points, points_right)`` per view from the residual sample a refined result
    carries (each observation with its view and track)."""
    res = (result.get("diagnostics") or {}).get("residuals") or {}
    views: dict[int, tuple[dict[str, Any], dict[str, Any]]] = {}
    for v in res.get("views") or []:
        pair = views.setdefault(v["view"], ({}, {}))
        side = pair[1] if v.get("camera") == "right" else pair[0]
        side.update(zip(v.get("tracks") or [], v.get("uv") or [], strict=False))
    return list(views.values())


def epipolar_rms(est: Estimates, result: dict[str, Any], observations: Any) -> float | None:
    """Sampson RMS (px) of the stereo matches (those of ``observations``, else of the
    result's residual sample) against the fundamental matrix of a refined rig,
    ``F = K_r^-T [t]x R K_l^-1`` (points undistorted first); ``None`` without a
    refined rig."""
    rl, cams = est.right_left, est.cameras
    if rl is None or rl.t is None or not est.stereo:
        return None
    left, right = [], []
    for points, pr in _views(observations) or _residual_views(result):
        for track, uv in points.items():
            if track in pr:
                left.append(uv)
                right.append(pr[track])
    if len(left) < 8:
        return None
    x = [_undistorted(cams[c], np.asarray(p, float)) for c, p in (("left", left), ("right", right))]
    t = rl.t
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ rl.R
    F = np.linalg.inv(cams["right"].K).T @ E @ np.linalg.inv(cams["left"].K)
    xl = np.column_stack([x[0], np.ones(len(left))])
    xr = np.column_stack([x[1], np.ones(len(right))])
    Fx, Ftx = xl @ F.T, xr @ F
    num = np.einsum("ij,ij->i", xr, Fx)
    den = Fx[:, 0] ** 2 + Fx[:, 1] ** 2 + Ftx[:, 0] ** 2 + Ftx[:, 1] ** 2
    return float(np.sqrt(np.mean(num**2 / den)))


def _undistorted(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """Image points with the camera's distortion removed, still in pixels."""
    if cam.dist is None or not np.any(cam.dist):
        return uv
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, P=cam.K).reshape(-1, 2)


# --------------------------------------------------------------------------- warnings


def _views(observations: Any) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """``(points, points_right)`` of each view of an observations document (a dict)
    or of parsed :class:`~solver.documents.observations.Observations`."""
    if observations is None:
        return []
    if isinstance(observations, dict):
        views = observations.get("views") or []
        return [(v.get("points") or {}, v.get("points_right") or {}) for v in views]
    return [(v.points, v.points_right or {}) for v in observations.views]


def _image_size(observations: Any) -> tuple[int, int] | None:
    if isinstance(observations, dict):
        return observations.get("image_size")
    return getattr(observations, "image_size", None)


def image_points(result: dict[str, Any], observations: Any = None) -> dict[str, np.ndarray]:
    """Each camera's image points (px): from an observations document (dict) if given,
    else the residual sample the result carries (refine, target)."""
    out: dict[str, list] = {}
    views = _views(observations)
    if views:
        for points, points_right in views:
            out.setdefault("left", []).extend(points.values())
            out.setdefault("right", []).extend(points_right.values())
    else:
        res = (result.get("diagnostics") or {}).get("residuals") or {}
        for v in res.get("views") or []:
            out.setdefault(v.get("camera", "left"), []).extend(v.get("uv") or [])
    return {cam: np.asarray(uv, float).reshape(-1, 2) for cam, uv in out.items() if uv}


def coverage(uv: np.ndarray, image_size: tuple[int, int]) -> float:
    """The fraction of the image the convex hull of ``uv`` covers."""
    if len(uv) < 3:
        return 0.0
    try:
        hull = ConvexHull(uv)
    except QhullError:
        return 0.0
    return float(hull.volume / (image_size[0] * image_size[1]))


def _coverage_warnings(est: Estimates, points: dict[str, np.ndarray], size) -> list[WarningLine]:
    out = []
    for cam, uv in points.items():
        camera = est.cameras.get(cam)
        image = (camera.image_size if camera else None) or size
        if image is None:
            continue
        frac = coverage(uv, image)
        if frac < COVERAGE_MIN_AREA_FRACTION:
            lo, hi = uv.min(axis=0), uv.max(axis=0)
            out.append(
                WarningLine(
                    "poor_image_coverage",
                    f"{cam} camera: the features cover {100 * frac:.0f} % of the "
                    f"{image[0]}x{image[1]} image (u {lo[0]:.0f}-{hi[0]:.0f}, v "
                    f"{lo[1]:.0f}-{hi[1]:.0f} px): distortion and the principal point are "
                    "extrapolated; add views that put features near the edges and corners",
                )
            )
    return out


def radial_mapping(dist: np.ndarray, r: np.ndarray) -> np.ndarray:
    """OpenCV's radial model: the distorted radius of normalised radius ``r``."""
    k = np.zeros(8)
    n = min(len(dist), 8)
    k[:n] = dist[:n]
    r2 = r * r
    num = 1 + k[0] * r2 + k[1] * r2**2 + k[4] * r2**3
    den = 1 + k[5] * r2 + k[6] * r2**2 + k[7] * r2**3
    return r * num / den


def distortion_problem(cam: Camera) -> str | None:
    """Why ``cam``'s distortion is no lens's (folds back, or moves the corner too
    far), or ``None``."""
    if cam.dist is None or cam.image_size is None or not np.any(cam.dist):
        return None
    w, h = cam.image_size
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], float)
    r_corner = float(
        np.max(np.hypot((corners[:, 0] - cam.cx) / cam.fx, (corners[:, 1] - cam.cy) / cam.fy))
    )
    r = np.linspace(0, r_corner, 400)
    rd = radial_mapping(cam.dist, r)
    if np.any(np.diff(rd) <= 0):
        fold = float(r[1:][np.diff(rd) <= 0][0])
        return (
            f"the radial distortion folds back at {100 * fold / r_corner:.0f} % of the way to "
            "the image corner (no lens does that)"
        )
    shift = abs(rd[-1] - r_corner) / r_corner
    if shift > DISTORTION_MAX_CORNER_SHIFT:
        return f"the distortion moves the image corner by {100 * shift:.0f} % of its radius"
    return None


def _distortion_warnings(est: Estimates) -> list[WarningLine]:
    out = []
    for name, cam in est.cameras.items():
        problem = distortion_problem(cam)
        if problem:
            terms = ", ".join(f"{n} = {v:.3g}" for n, v in cam.dist_terms() if v)
            out.append(
                WarningLine(
                    "implausible_distortion",
                    f"{name} camera: {problem} ({terms}): likely fitted where there are no "
                    "features; cover the image better or fix the distortion",
                )
            )
    return out


def _uncertainty_warnings(est: Estimates) -> list[WarningLine]:
    he = est.hand_eye
    if he is None:
        return []
    out = []
    big = [
        f"{a} {s:.3g} mm" for a, s in zip("xyz", _sigma_t_mm(he), strict=True)
        if s is not None and s > LARGE_SIGMA_MM
    ]  # fmt: skip
    if big:
        out.append(
            WarningLine(
                "large_uncertainty",
                f"hand-eye translation 1-sigma {', '.join(big)} (camera frame, over "
                f"{LARGE_SIGMA_MM:g} mm): the motions hardly constrain it; plan more views "
                "with larger rotations",
            )
        )
    if he.sigma_rotation_deg is not None and he.sigma_rotation_deg > LARGE_SIGMA_DEG:
        out.append(
            WarningLine(
                "large_uncertainty",
                f"hand-eye rotation 1-sigma {he.sigma_rotation_deg:.3g} deg (over "
                f"{LARGE_SIGMA_DEG:g} deg)",
            )
        )
    return out


# --------------------------------------------------------------------------- the whole


def present(result: dict[str, Any], observations: Any = None) -> Presentation:
    """The presentation of ``result`` (a ``motioncal.result/1``); ``observations`` (the
    document the result was solved from, a dict or parsed; optional) gives the image
    coverage of every method and a refined rig's epipolar RMS."""
    est = decode_result(result)
    intr = result.get("intrinsics") or {}
    sections: list[Section] = []
    raw_cams = {"left": intr.get("left", intr), "right": intr.get("right", {})}
    for name, cam in est.cameras.items():
        title = f"{name} camera" if est.stereo else "camera"
        key = f"{name}_camera" if est.stereo else "camera"
        sections.append(_camera_section(key, title, cam, raw_cams[name]))
    if est.affine is not None:
        sections.append(_affine_section(est))
    sections += _hand_eye_sections(est)
    sections += _fixed_camera_sections(est)
    if est.right_left is not None:
        sections.append(_right_left_section(est.right_left))
    if est.target_pose is not None:
        sections.append(_target_section(est.target_pose))
    sections.append(_fit_section(result, epipolar_rms(est, result, observations)))
    check = (result.get("diagnostics") or {}).get("board_check") or {}
    warnings = [
        WarningLine(w, disagreement_text(check) if w == DISAGREEMENT_WARNING else
                    WARNING_TEXT.get(w, w.replace("_", " ")))
        for w in result["warnings"]
    ]  # fmt: skip
    if result["verdict"] == "ok":
        size = _image_size(observations)
        warnings += _coverage_warnings(est, image_points(result, observations), size)
        warnings += _distortion_warnings(est)
        warnings += _uncertainty_warnings(est)
    return Presentation(
        result["method"], result["verdict"], list(result.get("reasons") or []), warnings, sections
    )


def format_value(value: Any, unit: str) -> str:
    """A value as the CLI and the report print it: digits by unit."""
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, int):
        return str(value)
    digits = {"mm": 2, "deg": 3, "px": 2}.get(unit)
    if digits is None:
        return f"{value:.5g}"
    return f"{value:.{digits}f}"


def format_sigma(sigma: float | None) -> str:
    return "" if sigma is None else f"{sigma:#.2g}".rstrip(".")


__all__ = [
    "STATUSES",
    "Presentation",
    "Row",
    "Section",
    "WarningLine",
    "format_sigma",
    "format_value",
    "present",
]


# --------------------------------------------------------------------------- a plan


def present_plan(plan: dict[str, Any], robot_model: str | None = None) -> dict[str, Any]:
    """A plan document (``poses``, ``verdict``, ``reasons``, ``predicted``) in the terms
    an operator decides on: the predicted accuracy, the motion time, and how close
    the poses come to the arm's reach and joint limits (``robot_model``'s,
    :mod:`planner.kinematics`). The solver internals stay in ``predicted``."""
    p = plan.get("predicted") or {}
    rows = [Row("views", len(plan.get("poses") or []), "-", None, "measured")]
    for key, name in (
        ("rotation_error_deg", "predicted hand-eye rotation error (median)"),
        ("rotation_error_p90_deg", "predicted hand-eye rotation error (90 %)"),
        ("perspective_bias_deg", "predicted affine bias (perspective)"),
    ):
        if p.get(key) is not None:
            rows.append(Row(name, p[key], "deg"))
    if p.get("noise_px") is not None:
        rows.append(Row("for a pixel noise of", p["noise_px"], "px", None, "fixed"))
    if p.get("motion_time_s") is not None:
        rows.append(Row("motion time", p["motion_time_s"], "s", None, "estimated"))
    if p.get("travel_m") is not None:
        rows.append(Row("travel", 1000 * p["travel_m"], "mm", None, "estimated"))
    rows += _reach_rows(plan, robot_model)
    section = Section("plan", "the plan in operator terms", rows)
    return {
        "verdict": plan.get("verdict"),
        "reasons": list(plan.get("reasons") or []),
        "sections": [asdict(section)],
    }


def _reach_rows(plan: dict[str, Any], robot_model: str | None) -> list[Row]:
    """The smallest margin to the arm's reach (mm) and to a joint limit (deg)."""
    try:
        model = get_model(robot_model or "")
    except KeyError:
        return []
    rows = []
    poses = np.asarray(plan.get("poses") or [], float).reshape(-1, 6)
    if len(poses):
        shoulder = np.array([0.0, 0.0, model.d[0]])
        margin = model.reach - np.linalg.norm(poses[:, :3] - shoulder, axis=1)
        i = int(np.argmin(margin))
        rows.append(
            Row("closest to the arm's reach", 1000 * float(margin[i]), "mm", None, "estimated",
                f"view {i + 1}, {model.name} reach {1000 * model.reach:.0f} mm")
        )  # fmt: skip
    joints = (plan.get("predicted") or {}).get("joint_positions")
    if joints:
        q = np.asarray(joints, float)
        to_limit = np.minimum(q - np.array(model.q_min), np.array(model.q_max) - q)
        i, j = np.unravel_index(int(np.argmin(to_limit)), to_limit.shape)
        rows.append(
            Row("closest to a joint limit", float(np.degrees(to_limit[i, j])), "deg", None,
                "estimated", f"view {i + 1}, joint {j + 1}")
        )  # fmt: skip
    return rows
