"""Luxonis OAK cameras through depthai v3: synchronised RGB and stereo frames and
the factory calibration.

Behaviour contract: a grab returns a complete, synchronised frame set whose
every frame was exposed after the grab was asked for (so the arm had
settled), or raises :class:`OakError` within ``grab_timeout_s``, never a
stale or partial set; the image geometry is fixed for the routine (focus
held, exposure locked); the factory calibration reported is the one of the
output actually delivered (the frames' own intrinsics win when they differ,
with a note); a missing device fails fast with an :class:`OakError` that says
where to look; closing stops the pipeline and releases the device.

:class:`OakCamera` implements :class:`drivers.interfaces.Camera`. On a device
(:func:`open_oak`, ``oak://[MXID or IP]``) it builds one depthai v3 pipeline:
``dai.node.Camera`` nodes on ``CAM_A`` (RGB) and ``CAM_B`` / ``CAM_C`` (the
left/right mono pair) built with ``.build(socket)``, an output of the chosen
size from each (``requestOutput``, default resize mode: crop to the aspect ratio),
all linked into a ``dai.node.Sync`` node, whose message groups are read from
a host output queue. A frame set is returned only when every stream is in it
and within the synchronisation threshold, and only when all were exposed after
the grab was asked for (the queue is drained first), so the arm has settled.

Calibration needs a fixed image geometry: autofocus is off and the lens held
at one position (a focus change changes the focal length; by default the
position the factory calibration was made at, ``getLensPosition``), and the
exposure is locked for the routine (a manual exposure if given, otherwise the
auto-exposure is left to settle for ``ae_settle_s`` and then locked, with the
white balance). The factory calibration is read from the device
(``Device.readCalibration``): for every stream its ``K`` at the requested
output size (``getCameraIntrinsics(socket, w, h)``; depthai scales the
principal point as ``c * s``, the pixel-corner convention, up to ``(1 - s) / 2``
px from the pixel-centre one, far below what a target-free method resolves;
for another aspect ratio it assumes the calibrated image is the centre of a
larger sensor area),
its distortion (OpenCV's rational model order ``k1, k2, p1, p2, k3, k4, k5, k6,
s1..s4, tx, ty``), and the extrinsics ``T_right_left`` (maps left-camera
coordinates to right-camera ones) and ``T_rgb_left``, converted from depthai's
centimetres to metres. The first frames' own transformations
(``ImgFrame.getTransformation().getIntrinsicMatrix()``, which know the sensor
crop actually used) are compared with these and win when they differ.

Writing a calibration (:func:`save_current_calibration`,
:func:`flash_user_calibration`): the device's current calibration is read and
saved before anything is written; only the user area is written
(``flashCalibration``), never the factory area (``flashFactoryCalibration`` is not
called anywhere), and what the device holds afterwards is read back and compared
with what was written. Whether a calibration may be written at all (its own
checks) is decided by the caller, :mod:`service.oak_calibration`. Both functions
take any :class:`CalibrationDevice` (a ``dai.Device``, or in tests
:class:`sim_backend.stereo_rig.SimOakEeprom`).

Device search: depthai waits ``DEPTHAI_SEARCH_TIMEOUT`` ms (default 10 s) for a
device; the driver sets it to :data:`DEFAULT_SEARCH_TIMEOUT_MS` unless the
environment already has a value, so a missing camera fails fast with a clear
:class:`OakError`. depthai reads the variable once per process, at its first
search.

Without a device (tests, replay) the same class runs on a host-only pipeline,
``dai.Pipeline(False)``, whose sources are host nodes and whose Sync node runs
on the host (:func:`link_synced` with ``run_on_host=True``).

Hardware check (not run by the test suite): ``MOTIONCAL_HARDWARE=oak
[MOTIONCAL_OAK_URL=oak://MXID] pytest tests/drivers/test_oak.py``.
"""

from __future__ import annotations

import datetime
import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import depthai as dai
import numpy as np

from drivers.interfaces import Frame
from drivers.url_options import split_device_url

CM_PER_M = 100.0
"""depthai gives extrinsic translations in centimetres."""

DEFAULT_SEARCH_TIMEOUT_MS = 2000
"""Device search time: an OAK already enumerated on USB is found in under
0.5 s and a PoE one answers the discovery broadcast within about a second;
2 s covers both, against depthai's own 10 s default (measured here without a
device: 2.6 s to fail instead of 11 s)."""

GRAB_TIMEOUT_S = 5.0
"""Longest wait for a synchronised frame set: dozens of frame periods at the
default 10 fps; past it a stream has stalled or the device is gone."""

SYNC_THRESHOLD_PERIODS = 0.5
"""Frames of different streams are one set when their timestamps differ by
less than half a frame period: the mono pair is hardware-synchronised (a few
microseconds apart), the RGB sensor free-runs at the same rate, so its
nearest frame is never more than half a period away."""

AE_SETTLE_S = 1.0
"""Time the auto-exposure is given to converge before it is locked (about 30
frames at the sensors' internal rate)."""

INTRINSICS_AGREEMENT_PX = 0.5
"""The frame's own intrinsics and the ones computed from the calibration at the
requested size are taken as the same within this (focal lengths and principal
point, pixels); beyond it the sensor crop is not what was assumed."""

SOCKETS: dict[str, dai.CameraBoardSocket] = {
    "rgb": dai.CameraBoardSocket.CAM_A,
    "left": dai.CameraBoardSocket.CAM_B,
    "right": dai.CameraBoardSocket.CAM_C,
}
FRAME_TYPES: dict[str, dai.ImgFrame.Type] = {
    "rgb": dai.ImgFrame.Type.BGR888i,
    "left": dai.ImgFrame.Type.GRAY8,
    "right": dai.ImgFrame.Type.GRAY8,
}
MODES: dict[str, tuple[str, ...]] = {"stereo": ("left", "right"), "rgb": ("rgb",)}


class OakError(RuntimeError):
    """An OAK camera could not be found, configured or read; the message says why."""


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class OakSettings:
    """What to ask of the camera. ``mode`` decides what :meth:`OakCamera.grab`
    returns: the left/right pair (``stereo``) or the RGB image (``rgb``); the
    pipeline carries every stream the device has, synchronised."""

    mode: str = "stereo"
    rgb_size: tuple[int, int] = (1920, 1080)
    mono_size: tuple[int, int] = (1280, 800)
    fps: float = 10.0
    focus: int | None = None  # RGB lens position 0..255; None: the calibration's
    exposure_us: int | None = None  # manual exposure (with iso); None: auto, then locked
    iso: int = 400
    grab_timeout_s: float = GRAB_TIMEOUT_S
    ae_settle_s: float = AE_SETTLE_S

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {self.mode!r}")
        if self.fps <= 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if self.focus is not None and not 0 <= self.focus <= 255:
            raise ValueError(f"focus (lens position) must be in 0..255, got {self.focus}")

    @property
    def sync_threshold_s(self) -> float:
        return SYNC_THRESHOLD_PERIODS / self.fps

    def size_of(self, stream: str) -> tuple[int, int]:
        return self.rgb_size if stream == "rgb" else self.mono_size


def parse_oak_url(url: str) -> tuple[str | None, OakSettings]:
    """``oak://`` (first device), ``oak://MXID`` or ``oak://IP``, with options
    ``mode``, ``rgb=WxH``, ``mono=WxH``, ``fps``, ``focus``, ``exposure_us``,
    ``iso``, ``timeout`` (grab timeout, s)."""
    where, options = split_device_url(url, "oak")
    kwargs: dict[str, Any] = {}
    if "mode" in options:
        kwargs["mode"] = options.pop_str("mode")
    for key, field_name in (("rgb", "rgb_size"), ("mono", "mono_size")):
        if key in options:
            kwargs[field_name] = options.pop_size(key)
    for key, field_name in (("fps", "fps"), ("timeout", "grab_timeout_s")):
        if key in options:
            kwargs[field_name] = options.pop_float(key)
    for key in ("focus", "exposure_us", "iso"):
        if key in options:
            kwargs[key] = options.pop_int(key)
    options.finish()
    try:
        return where.strip("/") or None, OakSettings(**kwargs)
    except ValueError as exc:
        raise ValueError(f"oak URL {url!r}: {exc}") from None


# --------------------------------------------------------------------------- calibration


@dataclass(frozen=True, eq=False)
class StreamCalibration:
    """One camera's factory intrinsics at the output size (OpenCV conventions)."""

    socket: str
    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    model: str

    def to_document(self) -> dict[str, Any]:
        return {
            "socket": self.socket,
            "image_size": list(self.image_size),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "model": self.model,
        }


@dataclass(frozen=True, eq=False)
class OakCalibration:
    """The factory calibration of the streams in use; translations in metres."""

    streams: dict[str, StreamCalibration]
    T_right_left: np.ndarray | None = None  # left-camera coordinates -> right-camera ones
    T_rgb_left: np.ndarray | None = None  # left-camera coordinates -> RGB-camera ones
    rgb_lens_position: int | None = None
    product: str = ""

    def to_document(self) -> dict[str, Any]:
        return {
            "streams": {k: v.to_document() for k, v in self.streams.items()},
            "T_right_left": None if self.T_right_left is None else self.T_right_left.tolist(),
            "T_rgb_left": None if self.T_rgb_left is None else self.T_rgb_left.tolist(),
            "rgb_lens_position": self.rgb_lens_position,
            "product": self.product,
        }


def extrinsics_m(
    handler: dai.CalibrationHandler, src: dai.CameraBoardSocket, dst: dai.CameraBoardSocket
) -> np.ndarray:
    """``T_dst_src`` (maps ``src``-camera coordinates to ``dst``-camera ones) in metres.

    ``getCameraExtrinsics(src, dst)`` is depthai's stored ``[R | t]`` from
    ``src`` to ``dst`` (chained and inverted as needed), ``t`` in centimetres.
    """
    T = np.array(
        handler.getCameraExtrinsics(src, dst, False, dai.LengthUnit.CENTIMETER), dtype=float
    )
    T[:3, 3] /= CM_PER_M
    return T


def calibration_from_handler(
    handler: dai.CalibrationHandler, sizes: Mapping[str, tuple[int, int]]
) -> OakCalibration:
    """The factory calibration for streams ``{"rgb"|"left"|"right": (w, h)}``."""
    streams: dict[str, StreamCalibration] = {}
    for name, (w, h) in sizes.items():
        socket = SOCKETS[name]
        if not handler.hasCameraCalibration(socket):
            raise OakError(
                f"the device's calibration has no data for the {name} camera ({socket.name})"
            )
        K = np.array(handler.getCameraIntrinsics(socket, w, h), dtype=float)
        dist = np.array(handler.getDistortionCoefficients(socket), dtype=float)
        model = handler.getDistortionModel(socket).name
        streams[name] = StreamCalibration(socket.name, (w, h), K, dist, model)

    def link(src: str, dst: str) -> np.ndarray | None:
        if src not in sizes or dst not in sizes:
            return None
        try:
            return extrinsics_m(handler, SOCKETS[src], SOCKETS[dst])
        except RuntimeError as exc:
            raise OakError(
                f"the device's calibration has no {src}-to-{dst} extrinsics: {exc}"
            ) from None

    lens = handler.getLensPosition(SOCKETS["rgb"]) if "rgb" in sizes else None
    product = handler.getEepromData().productName
    return OakCalibration(streams, link("left", "right"), link("left", "rgb"), lens, product)


class CalibrationDevice(Protocol):
    """What reading and writing a calibration needs of a device. ``dai.Device`` has it;
    without a device, tests give an object holding ``dai.CalibrationHandler`` objects.
    ``flashCalibration`` writes the user area of the EEPROM; the factory area
    (``flashFactoryCalibration``) is never written by motioncal."""

    def readCalibration(self) -> dai.CalibrationHandler: ...

    def readFactoryCalibration(self) -> dai.CalibrationHandler: ...

    def flashCalibration(self, calibration: dai.CalibrationHandler) -> None: ...


def calibration_document(handler: dai.CalibrationHandler) -> dict[str, Any]:
    """``handler.eepromToJson()`` with ``cameraData`` in socket order (depthai lists it
    in no fixed order), so two calibrations compare as documents."""
    doc = handler.eepromToJson()
    doc["cameraData"] = sorted(doc["cameraData"], key=lambda item: item[0])
    return doc


def read_factory_calibration(device: CalibrationDevice) -> dai.CalibrationHandler:
    """The factory area's calibration; the current one when the device has no separate
    factory area (depthai raises then)."""
    try:
        return device.readFactoryCalibration()
    except RuntimeError:
        return device.readCalibration()


def save_current_calibration(device: CalibrationDevice, path: Path) -> dai.CalibrationHandler:
    """Read the device's current calibration and save it to ``path`` (depthai JSON, what
    ``dai.CalibrationHandler(path)`` loads) before anything is written."""
    try:
        current = device.readCalibration()
    except RuntimeError as exc:
        raise OakError(f"cannot read the device's calibration: {exc}") from exc
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(calibration_document(current), indent=2) + "\n", encoding="utf-8")
    return current


def flash_user_calibration(
    device: CalibrationDevice, calibration: dai.CalibrationHandler
) -> dai.CalibrationHandler:
    """Write ``calibration`` to the user area (``flashCalibration``), read it back and
    check the device holds exactly what was written; :class:`OakError` otherwise. The
    caller saves the current calibration first (:func:`save_current_calibration`) and
    decides whether the new one may be written at all."""
    try:
        device.flashCalibration(calibration)
        written = device.readCalibration()
    except RuntimeError as exc:
        raise OakError(f"writing the calibration to the device failed: {exc}") from exc
    if calibration_document(written) != calibration_document(calibration):
        raise OakError(
            "the device's calibration read back differs from the one written; restore the "
            "saved one (dai.Device.flashCalibration(dai.CalibrationHandler(saved_path)))"
        )
    return written


def frame_intrinsics(frame: dai.ImgFrame) -> np.ndarray | None:
    """``K`` of a frame as depthai computed it for the crop and scale actually
    applied, or None when the frame carries no transformation."""
    transformation = frame.getTransformation()
    if tuple(transformation.getSize()) != (frame.getWidth(), frame.getHeight()):
        return None
    return np.array(transformation.getIntrinsicMatrix(), dtype=float)


def reconcile_intrinsics(
    cal: OakCalibration, group: dai.MessageGroup, streams: tuple[str, ...]
) -> tuple[OakCalibration, list[str]]:
    """The calibration with each stream's ``K`` replaced by its frame's own where they
    differ by more than :data:`INTRINSICS_AGREEMENT_PX`, and a note for each."""
    notes: list[str] = []
    reconciled = dict(cal.streams)
    for name, sc in cal.streams.items():
        if name not in streams:
            continue
        K_frame = frame_intrinsics(group[name])
        if K_frame is None:
            continue
        diff = float(np.abs(K_frame[:2] - sc.K[:2]).max())
        if diff > INTRINSICS_AGREEMENT_PX:
            notes.append(
                f"{name}: the frames' intrinsics differ from readCalibration's at "
                f"{sc.image_size[0]}x{sc.image_size[1]} by {diff:.2f} px; using the frames'"
            )
            reconciled[name] = StreamCalibration(
                sc.socket, sc.image_size, K_frame, sc.dist, sc.model
            )
    calibration = OakCalibration(
        reconciled, cal.T_right_left, cal.T_rgb_left, cal.rgb_lens_position, cal.product
    )
    return calibration, notes


# --------------------------------------------------------------------------- pipeline pieces


def apply_camera_settings(
    control: dai.CameraControl, settings: OakSettings, lens_position: int | None, lock: bool
) -> dai.CameraControl:
    """Focus and exposure commands on ``control`` (an ``initialControl`` or a message).

    ``lens_position``: autofocus off, lens held there. A manual exposure when the
    settings have one; otherwise, if ``lock``, lock the auto-exposure and white
    balance where they are.
    """
    if lens_position is not None:
        control.setAutoFocusMode(dai.CameraControl.AutoFocusMode.OFF)
        control.setManualFocus(lens_position)
    if settings.exposure_us is not None:
        control.setManualExposure(settings.exposure_us, settings.iso)
    elif lock:
        control.setAutoExposureLock(True)
        control.setAutoWhiteBalanceLock(True)
    return control


def link_synced(
    pipeline: dai.Pipeline,
    outputs: Mapping[str, dai.Node.Output],
    threshold_s: float,
    run_on_host: bool = False,
) -> dai.MessageQueue:
    """Link ``outputs`` into one Sync node; its host queue of message groups."""
    sync = pipeline.create(dai.node.Sync)
    sync.setSyncThreshold(datetime.timedelta(seconds=threshold_s))
    if run_on_host:
        sync.setRunOnHost(True)
    for name, output in outputs.items():
        output.link(sync.inputs[name])
    return sync.out.createOutputQueue(maxSize=4, blocking=False)


@dataclass(frozen=True)
class OakFrameSet:
    """One synchronised set: images by stream, their exposure-start times (s,
    host monotonic clock) and sensor metadata."""

    images: dict[str, np.ndarray]
    timestamps: dict[str, float]
    sequence: int
    metadata: dict[str, dict[str, float]] = field(default_factory=dict)


def frame_set_from_group(group: dai.MessageGroup, names: tuple[str, ...]) -> OakFrameSet:
    """Decode a Sync node's message group (BGR for RGB, ``H x W`` uint8 for mono)."""
    missing = [n for n in names if n not in group.getMessageNames()]
    if missing:
        raise OakError(f"synchronised set lacks the {', '.join(missing)} stream(s)")
    images, stamps, meta = {}, {}, {}
    for name in names:
        frame = group[name]
        image = frame.getCvFrame()
        if name != "rgb" and image.ndim == 3:
            image = (
                image[..., 0] if image.shape[2] == 1 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            )
        images[name] = image
        stamps[name] = frame.getTimestamp(dai.CameraExposureOffset.START).total_seconds()
        meta[name] = {
            "exposure_us": frame.getExposureTime().total_seconds() * 1e6,
            "iso": float(frame.getSensitivity()),
            "lens_position": float(frame.getLensPosition()),
        }
    return OakFrameSet(images, stamps, int(group.getSequenceNum()), meta)


# --------------------------------------------------------------------------- the camera


class OakCamera:
    """Synchronised frames from a depthai pipeline; see the module docstring.

    Build it with :func:`open_oak` for a device; a pipeline built elsewhere
    (host-only, for tests) is given its Sync queue, stream names and the
    control queues of its cameras, and is started here.
    """

    def __init__(
        self,
        pipeline: dai.Pipeline,
        queue: dai.MessageQueue,
        streams: tuple[str, ...],
        settings: OakSettings,
        calibration: OakCalibration | None,
        controls: Mapping[str, dai.InputQueue] | None = None,
        lens_position: int | None = None,
        device: dai.Device | None = None,
        label: str = "OAK",
    ) -> None:
        missing = [n for n in MODES[settings.mode] if n not in streams]
        if missing:
            raise OakError(f"{label} has no {', '.join(missing)} stream for mode {settings.mode!r}")
        self.settings = settings
        self.stereo = settings.mode == "stereo"
        self.image_size = settings.size_of(MODES[settings.mode][0])
        self.factory_calibration = calibration
        self.calibration_notes: list[str] = []
        self.label = label
        self._pipeline = pipeline
        self._queue = queue
        self._streams = streams
        self._controls = dict(controls or {})
        self._lens_position = lens_position
        self._device = device
        self._checked_intrinsics = False
        self._pipeline.start()
        try:
            self._lock_exposure()
        except BaseException:
            self.close()
            raise

    def _lock_exposure(self) -> None:
        """Send focus and the exposure lock to every camera once AE has settled."""
        if not self._controls:
            return
        if self.settings.exposure_us is None:
            deadline = time.monotonic() + self.settings.ae_settle_s
            while time.monotonic() < deadline:  # let the queue flow while AE converges
                self._queue.tryGetAll()
                time.sleep(0.01)
        for name, control_queue in self._controls.items():
            lens = self._lens_position if name == "rgb" else None
            control_queue.send(
                apply_camera_settings(dai.CameraControl(), self.settings, lens, True)
            )

    def _check_intrinsics(self, group: dai.MessageGroup) -> None:
        """Compare the frames' own intrinsics with the calibration's, once."""
        self._checked_intrinsics = True
        if self.factory_calibration is None:
            return
        self.factory_calibration, notes = reconcile_intrinsics(
            self.factory_calibration, group, self._streams
        )
        self.calibration_notes.extend(notes)

    def grab_set(self) -> OakFrameSet:
        """The next synchronised set of every stream, all exposed after this call."""
        if self._queue is None:
            raise OakError(f"{self.label} is closed")
        timeout = self.settings.grab_timeout_s
        try:
            self._queue.tryGetAll()  # drop what was exposed before the call
            asked = dai.Clock.now().total_seconds()
            deadline = time.monotonic() + timeout
            while True:
                remaining = deadline - time.monotonic()
                wait = datetime.timedelta(seconds=remaining)
                group = self._queue.get(wait) if remaining > 0 else None
                if group is None:
                    raise OakError(
                        f"no synchronised frame set from {self.label} within {timeout:g} s "
                        f"(streams {', '.join(self._streams)}): a stream stalled or the device "
                        "was disconnected"
                    )
                frames = frame_set_from_group(group, self._streams)
                if min(frames.timestamps.values()) >= asked:
                    break
        except dai.MessageQueue.QueueException as exc:
            raise OakError(f"{self.label} disconnected: {exc}") from exc
        if not self._checked_intrinsics:
            self._check_intrinsics(group)
        return frames

    def grab(self) -> Frame:
        """The left/right pair (stereo mode) or the RGB image, as a :class:`Frame`."""
        frames = self.grab_set()
        if self.stereo:
            return Frame(frames.images["left"], frames.timestamps["left"], frames.images["right"])
        return Frame(frames.images["rgb"], frames.timestamps["rgb"])

    def metadata(self) -> dict[str, Any]:
        """JSON-ready description for an observation document's ``meta``."""
        return {
            "camera": self.label,
            "mode": self.settings.mode,
            "streams": list(self._streams),
            "lens_position": self._lens_position,
            "exposure_us": self.settings.exposure_us,
            "factory_calibration": (
                None if self.factory_calibration is None else self.factory_calibration.to_document()
            ),
            "calibration_notes": list(self.calibration_notes),
        }

    def __enter__(self) -> OakCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the pipeline and release the device (idempotent)."""
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            pipeline.stop()
            pipeline.wait()
        self._queue = None
        self._controls = {}
        device, self._device = self._device, None
        if device is not None and not device.isClosed():
            device.close()


# --------------------------------------------------------------------------- devices


def open_device(device_id: str | None = None) -> dai.Device:
    """Connect to the device with this MXID or IP address, or to the first found."""
    os.environ.setdefault("DEPTHAI_SEARCH_TIMEOUT", str(DEFAULT_SEARCH_TIMEOUT_MS))
    timeout_ms = os.environ["DEPTHAI_SEARCH_TIMEOUT"]
    try:
        return dai.Device(dai.DeviceInfo(device_id)) if device_id else dai.Device()
    except RuntimeError as exc:
        what = f"OAK device {device_id!r}" if device_id else "any OAK device"
        seen = (
            [i.getDeviceId() or i.name for i in dai.Device.getAllAvailableDevices()]
            if device_id
            else []
        )
        also = f"; devices seen: {', '.join(seen)}" if seen else ""
        raise OakError(
            f"cannot find {what} (searched {timeout_ms} ms, DEPTHAI_SEARCH_TIMEOUT): is it "
            f"plugged in and powered, and in a container is /dev/bus/usb mapped? ({exc}){also}"
        ) from exc


def build_device_pipeline(
    device: dai.Device, streams: tuple[str, ...], s: OakSettings, lens: int | None
) -> tuple[dai.Pipeline, dai.MessageQueue, dict[str, dai.InputQueue]]:
    """One camera node per stream at its output size, all into a Sync node: the pipeline,
    its host queue of frame sets and each camera's control queue (``lens``: RGB focus)."""
    pipeline = dai.Pipeline(device)
    outputs, controls = {}, {}
    for name in streams:
        node = pipeline.create(dai.node.Camera).build(SOCKETS[name])
        outputs[name] = node.requestOutput(s.size_of(name), FRAME_TYPES[name], fps=s.fps)
        apply_camera_settings(node.initialControl, s, lens if name == "rgb" else None, False)
        controls[name] = node.inputControl.createInputQueue()
    queue = link_synced(pipeline, outputs, s.sync_threshold_s)
    return pipeline, queue, controls


def open_oak(url: str = "oak://", settings: OakSettings | None = None) -> OakCamera:
    """Open an OAK by URL (see :func:`parse_oak_url`); ``settings`` override the URL's."""
    device_id, url_settings = parse_oak_url(url)
    s = settings or url_settings
    device = open_device(device_id)
    label = f"OAK {device.getDeviceId()}"
    try:
        connected = set(device.getConnectedCameras())
        streams = tuple(n for n in ("rgb", "left", "right") if SOCKETS[n] in connected)
        autofocus = any(
            f.socket == SOCKETS["rgb"] and f.hasAutofocus
            for f in device.getConnectedCameraFeatures()
        )
        calibration = calibration_from_handler(
            device.readCalibration(), {n: s.size_of(n) for n in streams}
        )
        lens = (
            (s.focus if s.focus is not None else calibration.rgb_lens_position)
            if autofocus
            else None
        )
        pipeline, queue, controls = build_device_pipeline(device, streams, s, lens)
        return OakCamera(pipeline, queue, streams, s, calibration, controls, lens, device, label)
    except BaseException as exc:
        device.close()
        if isinstance(exc, RuntimeError) and not isinstance(exc, OakError):
            raise OakError(f"{label}: {exc}") from exc
        raise
