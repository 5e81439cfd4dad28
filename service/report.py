"""A calibration result as a page a person would rather look at than read.

``build_report(result, out_dir)`` writes ``index.html`` and its PNG plots
(matplotlib's Agg canvas, no pyplot state) for a ``motioncal.result/1``
document:

- the verdict, its reasons, its warnings and the diagnostics behind it;
- the parameters (:mod:`service.presentation`: each with its frame, unit,
  1-sigma and status; the hand-eye both ways round);
- residual histogram and per-view reprojection RMS;
- the residual vectors over the image;
- the reconstructed points and the camera poses in 3-D, from two sides;
- the robot motions' rotation axes (the plan as it was executed).

Everything shown is read from the result (``diagnostics.residuals``,
``diagnostics.tcp_poses``, ``diagnostics.camera_poses_base`` and the
estimates, decoded by :func:`solver.documents.result.decode_result`); nothing
is recomputed from observations. The numbers the page
shows are also embedded in it as JSON (``<script id="report-numbers">``) so
that they can be checked against the result.

Frames: the 3-D plot is drawn in the TCP frame of the first view (the frame of
``points_tcp``); cameras are placed by ``T_tcp1_camera = T_base_tcp1^-1
T_base_camera``. Motion axes are those of ``B_1i = T_i^-1 T_1`` in the TCP
frame (docs/seed_notes.md's convention).
"""

from __future__ import annotations

import html
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.spatial.transform import Rotation

from service.presentation import Presentation, format_sigma, format_value, present
from solver.documents.result import Estimates, ResultError, decode_result
from solver.poses import pose_to_matrix


class ReportError(ValueError):
    """The document is not a result this report can show."""


@dataclass
class Report:
    """What :func:`build_report` wrote."""

    html: Path
    images: dict[str, Path] = field(default_factory=dict)
    numbers: dict[str, Any] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)  # plot -> why it is not there


# --------------------------------------------------------------------------- numbers


def _decode(result: Any) -> Estimates:
    try:
        return decode_result(result)
    except ResultError as exc:
        raise ReportError(str(exc)) from None


def _parameters(result: dict[str, Any]) -> tuple[list[dict[str, Any]], Presentation]:
    """Rows ``{group, title, name, value, sigma, unit, status, note}`` of every estimate
    (:func:`service.presentation.present`), the fit left out (shown apart)."""
    presentation = present(result)
    rows = [
        {"group": s.key, "title": s.title, **asdict(r)}
        for s in presentation.sections
        if s.key != "fit"
        for r in s.rows
    ]
    return rows, presentation


def _residuals(result: dict[str, Any]) -> dict[str, Any] | None:
    res = (result.get("diagnostics") or {}).get("residuals")
    if not isinstance(res, dict) or not res.get("views"):
        return None
    uv, r, inl, view, cam = [], [], [], [], []
    for v in res["views"]:
        n = len(v["residual"])
        uv.extend(v["uv"])
        r.extend(v["residual"])
        inl.extend(v.get("inlier", [True] * n))
        view.extend([v["view"]] * n)
        cam.extend([v.get("camera", "left")] * n)
    if not r:
        return None
    return {
        "uv": np.array(uv, float).reshape(-1, 2),
        "residual": np.array(r, float).reshape(-1, 2),
        "inlier": np.array(inl, bool),
        "view": np.array(view, int),
        "camera": np.array(cam),
        "stride": int(res.get("stride", 1)),
    }


def motion_axes(tcp_poses: list[list[float]]) -> list[dict[str, Any]]:
    """Rotation angle, axis (TCP frame) and translation of each motion ``B_1i``; ``view``
    is the index of view ``i`` (the page shows views numbered from 1)."""
    if len(tcp_poses) < 2:
        return []
    T = np.stack([pose_to_matrix(p) for p in tcp_poses])
    B = np.linalg.inv(T) @ T[0]
    out = []
    for i in range(1, len(T)):
        rv = Rotation.from_matrix(B[i, :3, :3]).as_rotvec()
        angle = float(np.linalg.norm(rv))
        axis = (rv / angle).tolist() if angle > 0 else [0.0, 0.0, 0.0]
        out.append(
            {
                "view": i,
                "angle_deg": float(np.degrees(angle)),
                "axis_tcp": axis,
                "translation_mm": float(1000 * np.linalg.norm(B[i, :3, 3])),
            }
        )
    return out


def report_numbers(result: dict[str, Any]) -> dict[str, Any]:
    """Every number the page shows, as plain JSON."""
    _decode(result)
    d = result.get("diagnostics") or {}
    res = _residuals(result)
    parameters, presentation = _parameters(result)
    fit = presentation.section("fit")
    numbers: dict[str, Any] = {
        "method": result.get("method"),
        "verdict": result.get("verdict"),
        "reasons": presentation.reasons,
        "warnings": [asdict(w) for w in presentation.warnings],
        "parameters": parameters,
        "fit": [asdict(r) for r in fit.rows] if fit else [],
        "reprojection_rms_px": d.get("reprojection_rms_px"),
        "per_view_rms_px": d.get("per_view_rms_px"),
        "per_view_rms_px_right": d.get("per_view_rms_px_right"),
        "robot_pose": d.get("robot_pose"),
        "motions": motion_axes(d.get("tcp_poses") or []),
        "points": len(result.get("points_tcp") or {}),
    }
    if res is not None:
        inl = res["inlier"]
        norms = np.linalg.norm(res["residual"], axis=1)
        numbers["residuals"] = {
            "shown": len(norms),
            "stride": res["stride"],
            "inliers": int(inl.sum()),
            "outliers": int((~inl).sum()),
            "rms_px": float(np.sqrt(np.mean(norms[inl] ** 2))) if inl.any() else None,
            "max_px": float(norms.max()),
        }
    return numbers


# --------------------------------------------------------------------------- plots


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def plot_residuals(result: dict[str, Any], path: Path) -> Path | None:
    """Histogram of the residual components and the per-view reprojection RMS."""
    res = _residuals(result)
    d = result.get("diagnostics") or {}
    if res is None or not d.get("per_view_rms_px"):
        return None
    fig = Figure(figsize=(11, 4))
    ax1, ax2 = fig.subplots(1, 2)
    inl = res["inlier"]
    comps = res["residual"][inl].ravel()
    ax1.hist(comps, bins=60, color="#4a7ab5", alpha=0.85, density=True, label="u, v residuals")
    sigma = d.get("residual_sigma_px")
    if sigma:
        x = np.linspace(comps.min(), comps.max(), 200)
        ax1.plot(
            x,
            np.exp(-0.5 * (x / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi)),
            "k-",
            lw=1.2,
            label=f"N(0, {sigma:.3g}^2)",
        )
    ax1.set_xlabel("residual (px)")
    ax1.set_ylabel("density")
    ax1.set_title(f"residuals of {int(inl.sum())} inlier observations")
    ax1.legend(fontsize=8)
    per_view = [np.nan if v is None else v for v in d["per_view_rms_px"]]
    idx = np.arange(1, len(per_view) + 1)  # views numbered from 1, as the operator sees them
    width = 0.4 if d.get("per_view_rms_px_right") else 0.8
    ax2.bar(idx, per_view, width, color="#4a7ab5", label="left" if width < 0.8 else None)
    if d.get("per_view_rms_px_right"):
        right = [np.nan if v is None else v for v in d["per_view_rms_px_right"]]
        ax2.bar(idx + width, right, width, color="#d08a3a", label="right")
        ax2.legend(fontsize=8)
    if d.get("reprojection_rms_px") is not None:
        ax2.axhline(d["reprojection_rms_px"], color="k", lw=1, ls="--", label="overall")
    ax2.set_xlabel("view")
    ax2.set_ylabel("reprojection RMS (px)")
    ax2.set_title("per-view reprojection RMS")
    fig.tight_layout()
    return _save(fig, path)


def plot_residual_vectors(result: dict[str, Any], path: Path) -> Path | None:
    """The residual of every shown observation as an arrow at its image point."""
    res = _residuals(result)
    if res is None:
        return None
    sizes = [c.image_size for c in _decode(result).cameras.values() if c.image_size]
    size = sizes[0] if sizes else (result.get("diagnostics") or {}).get("image_size")
    cams = sorted(set(res["camera"].tolist()))
    fig = Figure(figsize=(7 * len(cams), 5.5))
    axes = np.atleast_1d(fig.subplots(1, len(cams)))
    norms = np.linalg.norm(res["residual"], axis=1)
    ref = float(np.percentile(norms[res["inlier"]], 95)) if res["inlier"].any() else 1.0
    width = size[0] if size else float(np.ptp(res["uv"][:, 0]) or 1.0)
    scale = 0.03 * width / max(ref, 1e-12)  # the 95th percentile residual is 3 % of the width
    for ax, cam in zip(axes, cams, strict=True):
        sel = res["camera"] == cam
        for mask, color, label in (
            (res["inlier"], "#2c5d99", "inlier"),
            (~res["inlier"], "#c0392b", "excluded"),
        ):
            m = sel & mask
            if m.any():
                uv, r = res["uv"][m], res["residual"][m] * scale
                ax.quiver(
                    uv[:, 0],
                    uv[:, 1],
                    r[:, 0],
                    r[:, 1],
                    angles="xy",
                    scale_units="xy",
                    scale=1,
                    color=color,
                    width=0.002,
                    label=label,
                )
        if size:
            ax.set_xlim(0, size[0])
            ax.set_ylim(size[1], 0)
            ax.add_patch(_rect(size))
        else:
            ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        ax.set_title(f"{cam} camera: residuals x{scale:.0f} (95th percentile {ref:.2f} px)")
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return _save(fig, path)


def _rect(size: tuple[int, int] | list[int]):
    from matplotlib.patches import Rectangle

    return Rectangle((0, 0), size[0], size[1], fill=False, ec="0.5", lw=1)


def _camera_poses_tcp1(result: dict[str, Any]) -> np.ndarray | None:
    d = result.get("diagnostics") or {}
    tcp, cams = d.get("tcp_poses"), d.get("camera_poses_base")
    if not tcp or not cams:
        return None
    T_tcp1_base = np.linalg.inv(pose_to_matrix(tcp[0]))
    return np.stack([T_tcp1_base @ pose_to_matrix(p) for p in cams])


def plot_scene(result: dict[str, Any], path: Path) -> Path | None:
    """Reconstructed points and camera poses in the TCP frame of view 1, two views."""
    pts = result.get("points_tcp") or {}
    cams = _camera_poses_tcp1(result)
    if not pts and cams is None:
        return None
    P = np.array(list(pts.values()), float).reshape(-1, 3)
    fig = Figure(figsize=(12, 5.5))
    centres = cams[:, :3, 3] if cams is not None else np.zeros((0, 3))
    extent = np.vstack([P, centres]) if len(P) or len(centres) else np.zeros((1, 3))
    span = float(np.max(np.ptp(extent, axis=0))) or 0.1
    for k, (elev, azim) in enumerate(((25, -60), (85, -90))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        if len(P):
            ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=4, c="#2c5d99", label=f"{len(P)} points")
        if cams is not None:
            for i, T in enumerate(cams):
                c, R = T[:3, 3], T[:3, :3]
                for axis, color in zip(range(3), ("#c0392b", "#27ae60", "#2c3e50"), strict=True):
                    e = c + R[:, axis] * span * (0.25 if axis == 2 else 0.1)
                    ax.plot(*np.column_stack([c, e]), color=color, lw=1.5 if axis == 2 else 1)
                ax.text(*c, str(i + 1), fontsize=7)
        mid = extent.mean(axis=0)
        for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid, strict=True):
            setter(m - span * 0.6, m + span * 0.6)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(
            "TCP frame of view 1"
            + (": cameras (x red, y green, optical axis dark)" if k == 0 else ", from above")
        )
    fig.tight_layout()
    return _save(fig, path)


def plot_motion_axes(result: dict[str, Any], path: Path) -> Path | None:
    """The rotation axes of the motions ``B_1i`` (TCP frame), scaled by their angle."""
    motions = motion_axes((result.get("diagnostics") or {}).get("tcp_poses") or [])
    if not motions:
        return None
    fig = Figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    top = max(m["angle_deg"] for m in motions) or 1.0
    for m in motions:
        v = np.array(m["axis_tcp"]) * m["angle_deg"] / top
        ax.plot([0, v[0]], [0, v[1]], [0, v[2]], lw=2)
        ax.plot([0, -v[0]], [0, -v[1]], [0, -v[2]], lw=0.6, color="0.7")
        ax.text(*v, str(m["view"] + 1), fontsize=7)
    for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        setter(-1, 1)
    ax.set_title(f"rotation axes of B_1i (TCP frame), length = angle / {top:.0f} deg")
    ax2 = fig.add_subplot(1, 2, 2)
    views = [m["view"] + 1 for m in motions]
    ax2.bar(np.array(views) - 0.2, [m["angle_deg"] for m in motions], 0.4, label="rotation (deg)")
    ax2.bar(
        np.array(views) + 0.2,
        [m["translation_mm"] / 10 for m in motions],
        0.4,
        label="translation (cm)",
    )
    ax2.set_xlabel("view i (motion from view 1)")
    ax2.legend(fontsize=8)
    ax2.set_title("size of each motion")
    fig.tight_layout()
    return _save(fig, path)


PLOTS = {
    "residuals": (plot_residuals, "Residuals and per-view reprojection RMS"),
    "residual_vectors": (plot_residual_vectors, "Residual vectors over the image"),
    "scene": (plot_scene, "Reconstructed points and camera poses"),
    "motions": (plot_motion_axes, "The robot motions (the plan as executed)"),
}


# --------------------------------------------------------------------------- the page


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return html.escape(str(v))


def _header(*names: str) -> str:
    return "<tr>" + "".join(f"<th>{html.escape(n)}</th>" for n in names) + "</tr>"


def _parameter_table(rows: list[dict[str, Any]]) -> str:
    """One table per frame, its title saying which; value and 1-sigma in the unit shown."""
    if not rows:
        return "<p>No estimates: the verdict is not <code>ok</code>.</p>"
    out, group = [], None
    for r in rows:
        if r["group"] != group:
            if group is not None:
                out.append("</table>")
            group = r["group"]
            out.append(
                f"<h3>{html.escape(r['title'])}</h3><table class=params data-group='{group}'>"
                + _header("parameter", "value", "1-sigma", "unit", "status")
            )
        unit = "" if r["unit"] == "-" else r["unit"]
        note = f" <span class=note>{html.escape(r['note'])}</span>" if r["note"] else ""
        out.append(
            f"<tr><td>{html.escape(r['name'])}</td>"
            f"<td class=num>{html.escape(format_value(r['value'], r['unit']))}</td>"
            f"<td class=num>{html.escape(format_sigma(r['sigma']))}</td>"
            f"<td>{html.escape(unit)}</td><td>{html.escape(r['status'])}{note}</td></tr>"
        )
    out.append("</table>")
    return "\n".join(out)


def _fit_table(rows: list[dict[str, Any]]) -> str:
    body = [
        f"<tr><td>{html.escape(r['name'])}</td>"
        f"<td class=num>{html.escape(format_value(r['value'], r['unit']))}</td>"
        f"<td>{'' if r['unit'] == '-' else html.escape(r['unit'])}</td></tr>"
        for r in rows
    ]
    return "<table class=small>" + "\n".join(body) + "</table>" if body else ""


def _verdict_block(numbers: dict[str, Any]) -> str:
    """The reasons of a refusal and every warning, each in a sentence."""
    parts = []
    if numbers["reasons"]:
        items = "".join(f"<li>{html.escape(r)}</li>" for r in numbers["reasons"])
        parts.append(f"<p><b>Why:</b></p><ul class=reasons>{items}</ul>")
    if numbers["warnings"]:
        items = "".join(
            f"<li><code>{html.escape(w['code'])}</code>: {html.escape(w['message'])}</li>"
            for w in numbers["warnings"]
        )
        parts.append(f"<p><b>Warnings:</b></p><ul class=warnings>{items}</ul>")
    return "\n".join(parts)


def _key_diagnostics(d: dict[str, Any]) -> str:
    rows = []
    for k, v in d.items():
        if isinstance(v, bool | int | float) or v is None:
            rows.append(f"<tr><td>{html.escape(k)}</td><td class=num>{_fmt(v)}</td></tr>")
        elif isinstance(v, dict) and k in ("weakest_direction", "robot_pose_measured"):
            rows.append(f"<tr><td>{html.escape(k)}</td><td>{html.escape(json.dumps(v))}</td></tr>")
    if isinstance(d.get("robot_pose"), dict) and d["robot_pose"].get("modelled"):
        p = d["robot_pose"]
        rows.append(
            "<tr><td>robot pose inconsistency</td><td>corrections RMS "
            f"{_fmt(p['correction_rms_deg'], 3)} deg, {_fmt(p['correction_rms_mm'], 3)} mm "
            f"(max {_fmt(p['correction_max_deg'], 3)} deg, {_fmt(p['correction_max_mm'], 3)} mm; "
            f"prior {_fmt(p['prior_sigma_deg'], 3)} deg, "
            f"{_fmt(p['prior_sigma_mm'], 3)} mm)</td></tr>"
        )
    return "<table>" + "\n".join(rows) + "</table>"


def _per_view_table(numbers: dict[str, Any]) -> str:
    pv = numbers.get("per_view_rms_px")
    if not pv:
        return ""
    right = numbers.get("per_view_rms_px_right")
    head = (
        "<tr><th>view</th><th>RMS left (px)</th>"
        + ("<th>RMS right (px)</th>" if right else "")
        + "</tr>"
    )
    rows = [head]
    for i, v in enumerate(pv):
        extra = f"<td class=num>{_fmt(right[i])}</td>" if right else ""
        rows.append(f"<tr><td>{i + 1}</td><td class=num>{_fmt(v)}</td>{extra}</tr>")
    return "<table class=small>" + "\n".join(rows) + "</table>"


def _motion_table(motions: list[dict[str, Any]]) -> str:
    if not motions:
        return ""
    rows = [_header("motion", "angle (deg)", "axis (TCP frame)", "translation (mm)")]
    for m in motions:
        axis = ", ".join(f"{a:+.3f}" for a in m["axis_tcp"])
        rows.append(
            f"<tr><td>1 &rarr; {m['view'] + 1}</td><td class=num>{_fmt(m['angle_deg'])}</td>"
            f"<td>{axis}</td><td class=num>{_fmt(m['translation_mm'])}</td></tr>"
        )
    return "<table class=small>" + "\n".join(rows) + "</table>"


def _baseline_table(result: dict[str, Any]) -> str:
    base = result.get("baseline")
    if not isinstance(base, dict) or not base.get("hand_eye"):
        return ""
    rows = [
        _header(
            "OpenCV method", "reprojection RMS through the robot poses (px)", "t_camera_tcp (mm)"
        )
    ]
    for name, h in base["hand_eye"].items():
        t = ", ".join(f"{1000 * v:.1f}" for v in h["t_camera_tcp"])
        rows.append(
            f"<tr><td>{html.escape(name)}</td><td class=num>{_fmt(h['reprojection_rms_px'])}</td>"
            f"<td>{t}</td></tr>"
        )
    cc = base.get("calibrate_camera") or {}
    note = ""
    if cc.get("K"):
        K = np.array(cc["K"])
        note = (
            f"<p>cv2.calibrateCamera: fx {K[0, 0]:.2f}, fy {K[1, 1]:.2f}, cx {K[0, 2]:.2f}, "
            f"cy {K[1, 2]:.2f} px, RMS {_fmt(cc.get('rms_px'))} px; the refinement started from "
            f"<b>{html.escape(str(base.get('start')))}</b>.</p>"
        )
    return "<h2>OpenCV's two-stage baseline</h2>" + note + "<table>" + "\n".join(rows) + "</table>"


CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { margin-bottom: 0.2em; }
.verdict { font-size: 1.4em; padding: 0.2em 0.6em; border-radius: 4px; }
.ok { background: #d4efdf; color: #1e6b3a; } .bad { background: #f6d5d1; color: #8e2a1e; }
table { border-collapse: collapse; margin: 0.6em 0; }
td, th { border: 1px solid #ccc; padding: 2px 8px; }
th { background: #f2f2f2; } td.num { text-align: right; font-family: monospace; }
.note { color: #666; font-size: 0.9em; } h3 { font-size: 1em; margin: 1em 0 0.2em; }
table.small { font-size: 0.85em; display: inline-table; vertical-align: top; margin-right: 2em; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.4em 0; } pre { font-size: 0.8em; }
"""


def build_report(result: dict[str, Any], out_dir: str | Path, title: str | None = None) -> Report:
    """Write ``index.html`` and its plots for ``result`` into ``out_dir``."""
    _decode(result)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = Report(out / "index.html", numbers=report_numbers(result))
    for name, (plot, _) in PLOTS.items():
        path = plot(result, out / f"{name}.png")
        if path is None:
            report.skipped[name] = "this result does not carry what the plot needs"
        else:
            report.images[name] = path
    d = result.get("diagnostics") or {}
    verdict = str(result.get("verdict"))
    warnings = ", ".join(html.escape(w) for w in result.get("warnings") or []) or "none"
    numbers = report.numbers
    parts = [
        "<!doctype html><html><head><meta charset=utf-8>",
        f"<title>{html.escape(title or 'motioncal report')}</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>{html.escape(title or 'motioncal calibration report')}</h1>",
        f"<p>method <b>{html.escape(str(result.get('method')))}</b> &nbsp; verdict "
        f"<span class='verdict {'ok' if verdict == 'ok' else 'bad'}'>{html.escape(verdict)}</span>"
        f" &nbsp; warnings: {warnings}</p>",
        _verdict_block(numbers),
        "<h2>Parameters and their uncertainty</h2>",
        _parameter_table(numbers["parameters"]),
        "<h2>Fit</h2>",
        _fit_table(numbers["fit"]),
        "<h2>Verdict and diagnostics</h2>",
        _key_diagnostics(d),
    ]
    for name, (_, caption) in PLOTS.items():
        parts.append(f"<h2>{html.escape(caption)}</h2>")
        if name in report.images:
            parts.append(f"<img src='{report.images[name].name}' alt='{html.escape(caption)}'>")
        else:
            parts.append(f"<p><i>Not shown: {report.skipped[name]}.</i></p>")
        if name == "residuals":
            parts.append(_per_view_table(report.numbers))
        if name == "motions":
            parts.append(_motion_table(report.numbers["motions"]))
    parts.append(_baseline_table(result))
    slim = {k: v for k, v in d.items() if k not in ("residuals", "point_sigma_m")}
    parts.append(
        "<h2>All diagnostics</h2><details><summary>the result's diagnostics (JSON; the "
        "residual vectors and per-point sigmas left out)</summary><pre>"
        + html.escape(json.dumps(slim, indent=1))
        + "</pre></details>"
    )
    numbers_json = json.dumps(report.numbers).replace("</", "<\\/")
    parts.append(f"<script type='application/json' id='report-numbers'>{numbers_json}</script>")
    parts.append("</body></html>")
    report.html.write_text("\n".join(parts), encoding="utf-8")
    return report
