"""An OAK's own calibration beside ours: read it (a device or a depthai JSON file),
compare ours with its factory values, and write ours to the device's user area.

Reading: ``oak://[MXID or IP]`` reads the device's factory calibration through
depthai (``readFactoryCalibration``; the current one when it has no separate
factory area); any other name is a depthai JSON file (``eepromToJson`` /
``eepromToJsonFile``, what ``dai.CalibrationHandler(path)`` loads). The factory
``K`` is taken at our image size (:func:`drivers.oak.calibration_from_handler`).

Starting from it: :func:`factory_start` gives the refinement its factory values
(:class:`solver.factory_prior.FactoryRig`) and, for the parameters
:func:`parse_prior` names, their prior 1-sigma (:mod:`solver.refine.factory`).

Comparing: :func:`factory_comparison` lists each parameter with its difference and
significance (:mod:`solver.factory_prior`); :func:`comparison_text` prints it.

Writing (:func:`write_to_oak`), in this order: the device's current calibration is
read and saved to the job directory (:data:`BEFORE_FILE`); ours is exported over it
(:func:`service.exports.to_depthai_json`: the device's identity and factory data
kept); it is refused unless it passes its own checks (:func:`write_checks`: a
stereo rig with ``T_right_left``, its epipolar RMS over the job's stereo matches
below :data:`solver.factory_prior.MAX_EPIPOLAR_RMS_PX`, its baseline within
:data:`solver.factory_prior.BASELINE_TOLERANCE` of the factory one); then it is
written to the user area only (:func:`drivers.oak.flash_user_calibration`, read back
and compared) and saved beside the old one (:data:`WRITTEN_FILE`). The factory area
is never written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import depthai as dai
import numpy as np

from drivers.oak import (
    SOCKETS,
    CalibrationDevice,
    OakCalibration,
    calibration_document,
    calibration_from_handler,
    flash_user_calibration,
    open_device,
    parse_oak_url,
    read_factory_calibration,
    save_current_calibration,
)
from service.exports import stereo_pair, to_depthai_json
from solver.documents.observations import Observations
from solver.documents.result import ResultError, decode_result
from solver.factory_prior import (
    BASELINE_TOLERANCE,
    MAX_EPIPOLAR_RMS_PX,
    SIGNIFICANT_SIGMAS,
    Difference,
    FactoryCamera,
    FactoryRig,
    baseline_agrees,
    rig_differences,
)
from solver.stereo import stereo_matches

BEFORE_FILE = "oak_calibration_before.json"
"""The device's calibration as it was before motioncal wrote to it (job directory)."""

WRITTEN_FILE = "oak_calibration_written.json"
"""The calibration written to the device, as read back from it."""

MONO_STREAMS = {"CAM_A": "rgb", "CAM_B": "left", "CAM_C": "right"}
"""The driver's stream of each depthai socket a mono result can be compared with."""


class OakCalibrationError(ValueError):
    """A calibration could not be read, compared or written; the message says why."""


class WriteRefusedError(OakCalibrationError):
    """The new calibration failed its own checks: nothing was written."""

    def __init__(self, reasons: list[str]) -> None:
        super().__init__("not written to the device: " + "; ".join(reasons))
        self.reasons = reasons


# --------------------------------------------------------------------------- reading


def read_factory(source: str) -> dai.CalibrationHandler:
    """The factory calibration of a device (``oak://...``) or of a depthai JSON file."""
    if source.startswith("oak:"):
        device_id, _ = parse_oak_url(source)
        device = open_device(device_id)
        try:
            return read_factory_calibration(device)
        finally:
            device.close()
    try:
        doc = json.loads(Path(source).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OakCalibrationError(f"{source}: cannot read a depthai calibration: {exc}") from None
    return handler_from_json(doc, source)


def handler_from_json(doc: Any, where: str = "calibration") -> dai.CalibrationHandler:
    if not isinstance(doc, dict) or not isinstance(doc.get("cameraData"), list):
        raise OakCalibrationError(f"{where}: not a depthai calibration (no cameraData list)")
    try:
        return dai.CalibrationHandler.fromJson(doc)
    except RuntimeError as exc:
        raise OakCalibrationError(f"{where}: depthai does not load it: {exc}") from None


def factory_rig(
    handler: dai.CalibrationHandler, image_size: tuple[int, int], stereo: bool, socket: str
) -> FactoryRig:
    """The factory values at our image size: both mono cameras and ``T_right_left`` of a
    stereo rig, or the one camera of ``socket`` as a mono result's ``left``."""
    streams = ("left", "right") if stereo else (MONO_STREAMS.get(socket, ""),)
    if "" in streams:
        raise OakCalibrationError(f"socket {socket}: no factory camera to compare with")
    try:
        cal: OakCalibration = calibration_from_handler(handler, dict.fromkeys(streams, image_size))
    except RuntimeError as exc:  # OakError, or depthai's own on a partial calibration
        raise OakCalibrationError(f"factory calibration: {exc}") from None
    cameras = {
        ("left" if not stereo else name): FactoryCamera(sc.K, sc.dist)
        for name, sc in cal.streams.items()
    }
    return FactoryRig(cameras, cal.T_right_left)


PRIOR_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
"""The intrinsics a factory prior may hold (solver/refine/factory.py)."""


def parse_prior(text: str | None, stereo: bool) -> dict[str, float]:
    """``fx=0.5,cx=2,right.k1=0.01`` as 1-sigma by ``side.name`` (px; distortion terms
    unitless; 0 holds the parameter at the factory value). A name without a side is
    for every camera; ``all=S`` is ``S`` for each of ``fx, fy, cx, cy``."""
    sides = ("left", "right") if stereo else ("left",)
    out: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in (text or "").split(","))):
        name, _, value = item.partition("=")
        try:
            sigma = float(value)
        except ValueError:
            raise OakCalibrationError(f"prior {item!r}: expected NAME=SIGMA") from None
        if not (sigma >= 0 and np.isfinite(sigma)):
            raise OakCalibrationError(f"prior {item!r}: the 1-sigma must be >= 0")
        side, _, term = name.rpartition(".")
        names = ("fx", "fy", "cx", "cy") if term == "all" else (term,)
        if (term != "all" and term not in PRIOR_NAMES) or side not in ("", *sides):
            raise OakCalibrationError(
                f"prior {item!r}: expected [left.|right.]NAME with NAME one of "
                f"{', '.join(PRIOR_NAMES)} or all"
            )
        for s in (side,) if side else sides:
            out.update({f"{s}.{n}": sigma for n in names})
    return out


def factory_start(
    handler: dai.CalibrationHandler,
    image_size: tuple[int, int],
    stereo: bool,
    socket: str = "CAM_A",
    prior: dict[str, float] | None = None,
) -> FactoryRig:
    """The refinement's start (and ``prior``: 1-sigma by ``side.name``) from a device's
    calibration at our image size: both mono cameras and ``T_right_left`` of a stereo
    rig, or the camera of ``socket``."""
    rig = factory_rig(handler, image_size, stereo, socket)
    return FactoryRig(rig.cameras, rig.T_right_left, dict(prior or {}))


def observations_socket(obs: Observations) -> str:
    """The OAK socket the observations' camera was (``meta.devices.camera.socket``), else
    ``CAM_A``."""
    camera = ((obs.meta.get("devices") or {}) if isinstance(obs.meta, dict) else {}).get("camera")
    socket = camera.get("socket") if isinstance(camera, dict) else None
    return socket if isinstance(socket, str) else "CAM_A"


def factory_for(
    handler: dai.CalibrationHandler, obs: Observations, prior_text: str | None = None
) -> FactoryRig:
    """:func:`factory_start` for the rig, image size and camera socket of ``obs``."""
    stereo = obs.rig == "stereo"
    try:
        prior = parse_prior(prior_text, stereo)
    except OakCalibrationError as exc:
        raise OakCalibrationError(f"factory_prior: {exc}") from None
    return factory_start(handler, obs.image_size, stereo, observations_socket(obs), prior)


# --------------------------------------------------------------------------- comparing


def factory_comparison(
    result: dict[str, Any],
    handler: dai.CalibrationHandler,
    image_size: tuple[int, int],
    socket: str = "CAM_A",
) -> list[Difference]:
    """Each parameter of ``result`` against the factory calibration in ``handler``."""
    try:
        est = decode_result(result)
    except ResultError as exc:
        raise OakCalibrationError(f"not a usable motioncal.result/1 document: {exc}") from None
    if est.verdict != "ok":
        raise OakCalibrationError(f"the result's verdict is {est.verdict!r}: nothing to compare")
    return rig_differences(est, factory_rig(handler, image_size, est.stereo, socket))


def comparison_text(rows: list[Difference]) -> str:
    """The comparison as a table; ``*`` marks a difference beyond the significance bound."""
    lines = [
        "against the factory calibration (significance: difference / combined 1-sigma; "
        "the EEPROM stores no factory 1-sigma, so it is ours alone)",
        f"  {'parameter':<20} {'ours':>12} {'factory':>12} {'difference':>12} {'sigmas':>8}",
    ]
    for r in rows:
        s = r.significance
        sig = "n/a" if s is None else f"{s:+.1f}"
        mark = " *" if r.significant else ""
        unit = f" {r.unit}" if r.unit else ""
        lines.append(
            f"  {r.name + unit:<20} {r.ours:>12.6g} {r.factory:>12.6g} "
            f"{r.difference:>+12.4g} {sig:>8}{mark}"
        )
    if any(r.significant for r in rows):
        lines.append(f"  * beyond {SIGNIFICANT_SIGMAS:g} sigma")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- writing


def write_checks(
    result: dict[str, Any],
    observations: Observations,
    factory: dai.CalibrationHandler,
    image_size: tuple[int, int],
) -> tuple[list[str], dict[str, float]]:
    """Why the result may not replace the device's calibration (empty: it may), and the
    measured epipolar RMS (px) and baselines (mm)."""
    pair = stereo_pair(result, image_size)
    if pair is None:
        return ["the result is not a stereo rig with T_right_left (solve with 'refine')"], {}
    reasons: list[str] = []
    matches = stereo_matches(observations)
    if len(matches.track) == 0:
        return ["the observations have no stereo matches to check its epipolar error on"], {}
    rms = pair.epipolar_rms_px(matches.x_left, matches.x_right)
    measured = {"epipolar_rms_px": rms}
    if not rms <= MAX_EPIPOLAR_RMS_PX:
        reasons.append(
            f"its epipolar RMS over the job's {len(matches.x_left)} stereo matches is "
            f"{rms:.3f} px > {MAX_EPIPOLAR_RMS_PX:g} px"
        )
    T_factory = factory_rig(factory, image_size, True, "CAM_B").T_right_left
    factory_m = float(np.linalg.norm(T_factory[:3, 3])) if T_factory is not None else 0.0
    measured["baseline_mm"], measured["factory_baseline_mm"] = (
        1e3 * pair.baseline_m,
        1e3 * factory_m,
    )
    if not factory_m > 0:
        reasons.append("the factory calibration has no left-to-right baseline to check against")
    elif not baseline_agrees(pair.baseline_m, factory_m):
        reasons.append(
            f"its baseline {1e3 * pair.baseline_m:.2f} mm is not within "
            f"{100 * BASELINE_TOLERANCE:g} % of the factory {1e3 * factory_m:.2f} mm"
        )
    return reasons, measured


def write_to_oak(
    device: CalibrationDevice,
    result: dict[str, Any],
    observations: Observations,
    job_dir: Path,
) -> dict[str, Any]:
    """Write ``result`` to the device's user area (see the module docstring); returns
    what was measured and where the calibrations were saved. :class:`WriteRefusedError`
    when a check fails (nothing is written)."""
    size = observations.image_size
    current = save_current_calibration(device, job_dir / BEFORE_FILE)
    factory = read_factory_calibration(device)
    reasons, measured = write_checks(result, observations, factory, size)
    if reasons:
        raise WriteRefusedError(reasons)
    doc = json.loads(to_depthai_json(result, size, base=calibration_document(current)))
    written = flash_user_calibration(device, handler_from_json(doc))
    (job_dir / WRITTEN_FILE).write_text(
        json.dumps(calibration_document(written), indent=2) + "\n", encoding="utf-8"
    )
    return {
        "measured": measured,
        "before": str(job_dir / BEFORE_FILE),
        "written": str(job_dir / WRITTEN_FILE),
        "sockets": [SOCKETS["left"].name, SOCKETS["right"].name],
    }


def open_calibration_device(url: str) -> CalibrationDevice:
    """The OAK of ``oak://[MXID or IP]``, connected (the caller closes it)."""
    if not url.startswith("oak:"):
        raise OakCalibrationError(f"{url}: not an OAK (oak://[MXID])")
    device_id, _ = parse_oak_url(url)
    return open_device(device_id)


def flash_device(
    device: CalibrationDevice, result: dict[str, Any], observations: Observations, job_dir: Path
) -> dict[str, Any]:
    """:func:`write_to_oak` on an opened device (:func:`open_calibration_device`), which
    is closed after."""
    try:
        return write_to_oak(device, result, observations, job_dir)
    finally:
        close = getattr(device, "close", None)
        if close is not None:
            close()
