"""UVC (USB video class) cameras, and anything else OpenCV's ``VideoCapture`` opens.

Behaviour contract: the image geometry is fixed for the whole routine or the
camera is refused (the resolution and frame rate are read back and a camera
that delivers another mode is an error; autofocus off, a requested focus
set; exposure set, or locked once the auto-exposure has settled); an
explicit setting the backend refuses is a :class:`UvcError` naming it, never
silently dropped; every frame :meth:`UvcCamera.grab` returns was exposed
after the call (the buffered frames are dropped first); a lost stream is a
:class:`UvcError`, never a stale frame.

Implements :class:`drivers.interfaces.Camera` for a webcam or industrial UVC
camera (``uvc://0``, ``uvc:///dev/video2``: V4L2 on Linux), and, through the
same code, a video file or an image sequence (``uvc:///path/to/views.avi``,
``uvc:///path/frame_%03d.png``), which is how it is tested and how recorded
sessions are replayed.

Calibration needs the geometry of the image fixed for the whole routine:
the resolution is set and read back (a camera that silently delivers another
mode is refused, the intrinsics would be those of another crop or scale),
autofocus is switched off where the camera has it and a requested focus is
set (a focus change changes the focal length), and exposure is either set to a
requested value or, after the auto-exposure has settled on the first frames,
locked at the value it reached. Explicit settings the backend refuses are
errors naming the setting; best-effort defaults (autofocus off, exposure
lock) that a fixed-focus camera or a file cannot take are recorded in
:attr:`UvcCamera.settings_report` instead.

Before each grab the driver drops the frames the driver's buffer holds (V4L2
queues about four), so the frame returned was exposed after the call, when
the arm had settled. ``layout=side_by_side`` splits a side-by-side stereo
frame into the left and right images of a stereo :class:`Frame`.

URL options: ``width``, ``height``, ``fps``, ``fourcc`` (e.g. ``MJPG``),
``exposure`` (the backend's unit: V4L2 ``exposure_time_absolute``, 100 us),
``focus`` (backend unit), ``layout`` (``mono`` | ``side_by_side``),
``flush`` (frames dropped before a grab).

Hardware check (not run by the test suite): ``MOTIONCAL_HARDWARE=uvc
MOTIONCAL_UVC_URL=uvc://0 pytest tests/test_uvc.py``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from drivers.interfaces import Frame
from drivers.url_options import split_device_url

DEVICE_FLUSH_FRAMES = 4
"""Frames dropped before a grab from a live device: V4L2's default capture
queue in OpenCV holds four buffers, all possibly exposed before the arm
settled."""

SETTLE_FRAMES = 15
"""Frames read before locking an automatic exposure: UVC cameras' auto
exposure converges in about half a second (15 frames at 30 fps)."""

FPS_TOLERANCE = 0.02
"""Relative difference between the requested and reported frame rate that is
still the same mode (drivers report 29.97 for 30)."""

V4L2_MANUAL_EXPOSURE = 1.0
"""``CAP_PROP_AUTO_EXPOSURE`` value for manual exposure on OpenCV's V4L2
backend (the V4L2 ``exposure_auto`` menu: 1 manual, 3 aperture priority)."""


class UvcError(RuntimeError):
    """A UVC camera could not be opened, configured or read; the message says why."""


@dataclass(frozen=True)
class UvcSettings:
    """What to ask of the camera; ``None`` leaves the camera's own value."""

    width: int | None = None
    height: int | None = None
    fps: float | None = None
    fourcc: str | None = None
    exposure: float | None = None
    focus: float | None = None
    lock_exposure: bool = True
    layout: str = "mono"
    flush_frames: int | None = None  # None: DEVICE_FLUSH_FRAMES for devices, 0 otherwise

    def __post_init__(self) -> None:
        if self.layout not in ("mono", "side_by_side"):
            raise ValueError(f"layout must be 'mono' or 'side_by_side', got {self.layout!r}")
        if (self.width is None) != (self.height is None):
            raise ValueError("give both width and height, or neither")
        if self.fourcc is not None and len(self.fourcc) != 4:
            raise ValueError(f"fourcc must have 4 characters, got {self.fourcc!r}")


def parse_uvc_url(url: str) -> tuple[int | str, UvcSettings]:
    """``uvc://INDEX`` / ``uvc:///dev/videoN`` / ``uvc:///path`` and options."""
    where, options = split_device_url(url, "uvc")
    if not where:
        raise ValueError(f"uvc URL {url!r} names no camera (uvc://0 or uvc:///dev/video0)")
    source: int | str = int(where) if where.isdigit() else where
    kwargs: dict[str, Any] = {}
    for key, field_name in (("width", "width"), ("height", "height"), ("flush", "flush_frames")):
        if key in options:
            kwargs[field_name] = options.pop_int(key)
    for key in ("fps", "exposure", "focus"):
        if key in options:
            kwargs[key] = options.pop_float(key)
    for key in ("fourcc", "layout"):
        if key in options:
            kwargs[key] = options.pop_str(key)
    if "lock_exposure" in options:
        kwargs["lock_exposure"] = options.pop_bool("lock_exposure")
    options.finish()
    try:
        return source, UvcSettings(**kwargs)
    except ValueError as exc:
        raise ValueError(f"uvc URL {url!r}: {exc}") from None


def _is_device(source: int | str) -> bool:
    return isinstance(source, int) or str(source).startswith("/dev/")


@dataclass
class UvcCamera:
    """A camera (or file) through ``cv2.VideoCapture``; see the module docstring."""

    source: int | str
    settings: UvcSettings = field(default_factory=UvcSettings)
    stereo: bool = field(init=False)
    image_size: tuple[int, int] = field(init=False)
    settings_report: dict[str, Any] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        device = _is_device(self.source)
        backend = cv2.CAP_V4L2 if device and sys.platform.startswith("linux") else cv2.CAP_ANY
        self._capture = cv2.VideoCapture(self.source, backend)
        if not self._capture.isOpened():
            hint = (
                "no such camera, or another program has it (v4l2-ctl --list-devices lists them)"
                if device
                else "no such file or stream, or no backend can read it"
            )
            raise UvcError(f"cannot open UVC camera {self.source!r}: {hint}")
        self._flush = (
            self.settings.flush_frames
            if self.settings.flush_frames is not None
            else (DEVICE_FLUSH_FRAMES if device else 0)
        )
        try:
            self._configure()
        except BaseException:
            self._capture.release()
            raise
        w = int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.stereo = self.settings.layout == "side_by_side"
        self.image_size = (w // 2, h) if self.stereo else (w, h)

    # ------------------------------------------------------------------ settings

    def _set(self, prop: int, value: float, name: str, required: bool) -> bool:
        ok = bool(self._capture.set(prop, value))
        if not ok and required:
            raise UvcError(
                f"UVC camera {self.source!r} ({self._capture.getBackendName()}) refused "
                f"{name}={value:g}"
            )
        return ok

    def _configure(self) -> None:
        self._configure_mode()
        self._configure_focus()
        self._configure_exposure()

    def _configure_mode(self) -> None:
        """Pixel format, resolution and frame rate, each read back: another mode is refused."""
        s, cap = self.settings, self._capture
        if s.fourcc is not None:
            self._set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*s.fourcc), "fourcc", True)
        if s.width is not None and s.height is not None:
            self._set(cv2.CAP_PROP_FRAME_WIDTH, s.width, "width", False)
            self._set(cv2.CAP_PROP_FRAME_HEIGHT, s.height, "height", False)
            actual = (
                int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            )
            if actual != (s.width, s.height):
                raise UvcError(
                    f"UVC camera {self.source!r} delivers {actual[0]}x{actual[1]}, not the "
                    f"requested {s.width}x{s.height} (v4l2-ctl --list-formats-ext lists its modes)"
                )
        if s.fps is not None:
            self._set(cv2.CAP_PROP_FPS, s.fps, "fps", False)
            actual_fps = float(cap.get(cv2.CAP_PROP_FPS))
            if abs(actual_fps - s.fps) > FPS_TOLERANCE * s.fps:
                raise UvcError(
                    f"UVC camera {self.source!r} runs at {actual_fps:g} fps, not the requested "
                    f"{s.fps:g}"
                )

    def _configure_focus(self) -> None:
        """Autofocus off where there is one; a requested focus must be taken."""
        report = self.settings_report
        report["autofocus_off"] = self._set(cv2.CAP_PROP_AUTOFOCUS, 0, "autofocus", False)
        if self.settings.focus is not None:
            self._set(cv2.CAP_PROP_FOCUS, self.settings.focus, "focus", True)
            report["focus"] = float(self._capture.get(cv2.CAP_PROP_FOCUS))

    def _configure_exposure(self) -> None:
        """A requested exposure, or the automatic one locked once settled (live devices)."""
        s, cap, report = self.settings, self._capture, self.settings_report
        if s.exposure is not None:
            self._set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_MANUAL_EXPOSURE, "manual exposure", True)
            self._set(cv2.CAP_PROP_EXPOSURE, s.exposure, "exposure", True)
            report["exposure"] = float(cap.get(cv2.CAP_PROP_EXPOSURE))
        elif s.lock_exposure and _is_device(self.source):
            for _ in range(SETTLE_FRAMES):
                cap.grab()
            settled = float(cap.get(cv2.CAP_PROP_EXPOSURE))
            locked = self._set(
                cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_MANUAL_EXPOSURE, "manual exposure", False
            ) and self._set(cv2.CAP_PROP_EXPOSURE, settled, "exposure", False)
            report["exposure_locked"] = locked
            report["exposure"] = settled if locked else None
        else:
            report["exposure_locked"] = False

    # ------------------------------------------------------------------ Camera

    def grab(self) -> Frame:
        """A frame exposed after this call (the queued ones are dropped first)."""
        for _ in range(self._flush):
            self._capture.grab()
        ok, image = self._capture.read()
        stamp = time.monotonic()
        if not ok or image is None:
            raise UvcError(
                f"no frame from UVC camera {self.source!r}: the stream ended or the camera "
                "was unplugged"
            )
        if self.stereo:
            half = image.shape[1] // 2
            return Frame(
                np.ascontiguousarray(image[:, :half]),
                stamp,
                np.ascontiguousarray(image[:, half : 2 * half]),
            )
        return Frame(image, stamp)

    def __enter__(self) -> UvcCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._capture.release()


def open_uvc(url: str) -> UvcCamera:
    """The registry's entry: ``uvc://INDEX[?width=..&height=..&...]`` or a path."""
    source, settings = parse_uvc_url(url)
    return UvcCamera(source, settings)
