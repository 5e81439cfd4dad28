"""Open arms and cameras by URL: the one place that knows which driver serves which scheme.

``open_arm("sim:ur5e")``, ``open_arm("ur://192.168.1.10")``,
``open_camera("sim:stereo", arm)``, ``open_camera("oak://")``: the routine, the
CLI and the HTTP service name devices by URL and never import a driver
themselves (the contract is in docs/contracts.md, DEVICES). This is the
service layer's job because it is the only layer that knows both the real
drivers (``drivers``) and the simulated devices (``sim_backend``); neither of
those knows the other's openers.

:func:`connected` says which devices this process has open (a running job's), so
that their status is read without opening them again.

A driver adds its scheme with one line in :data:`ARM_SCHEMES` or
:data:`CAMERA_SCHEMES`; each opener reads its own URL options and raises
``ValueError`` naming the URL, which :func:`open_arm` / :func:`open_camera`
report as a :class:`DeviceUrlError`. A device that is named right but does not
answer (nothing at the address, no camera plugged in, the driver's library
missing) raises the driver's own error (``MotionError``, ``OakError``...);
:func:`device_errors` turns it into a :class:`DeviceError` for the operator:
one line naming the device and what to check (:data:`CHECKS`), never a
traceback. The OAK (depthai) and pan-tilt (pyserial)
drivers are imported inside their openers, so that opening the simulator never
needs depthai or a serial port.

- ``sim[:MODEL][?time_scale=S&pose_noise_m=M&pose_noise_rad=R&seed=N]``: a
  simulated UR arm (:func:`sim_backend.arm.open_sim_arm`);
- ``sim[:mono|:stereo][?noise=GREY&distortion=0&seed=N]``: a simulated camera
  mounted on the ``arm`` it is given (:func:`sim_backend.camera.open_sim_camera`);
  ``sim?mount=fixed``: one fixed in the cell watching a plate on the arm's tool
  (:func:`sim_backend.fixed_cell.open_sim_cell_camera`);
- ``ur://HOST``, ``ptu:///dev/ttyUSB0``, ``oak://[MXID]``, ``uvc://INDEX``: the
  real drivers (:func:`drivers.ur.open_ur_arm`, :func:`drivers.ptu.open_ptu_arm`,
  :func:`drivers.oak.open_oak`, :func:`drivers.uvc.open_uvc`).
"""

from __future__ import annotations

import os
import threading
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import cv2.utils.logging as cv2_logging

from drivers.interfaces import Arm, Camera
from drivers.ur import open_ur_arm
from drivers.ur.link import CallTimeoutError
from drivers.url_options import parse_device_url
from drivers.uvc import open_uvc
from planner.limits import MotionLimits
from sim_backend.arm import open_sim_arm
from sim_backend.fixed_cell import open_sim_cell_camera


class DeviceUrlError(ValueError):
    """A device URL no driver serves, or with options its driver refuses."""


class DeviceError(RuntimeError):
    """A device that could not be opened or read: ``kind`` (``arm``/``camera``), its
    ``url``, the driver's ``reason`` and what the operator should ``check``; ``str()``
    is one line naming all four."""

    def __init__(self, kind: str, url: str, reason: str, check: str | None = None) -> None:
        self.kind, self.url = kind, url
        self.reason = " ".join(str(reason).split())  # one line, whatever the driver wrote
        self.check = check if check is not None else check_for(url)
        text = f"{kind} {url}: {self.reason}"
        super().__init__(f"{text}; check: {self.check}" if self.check else text)


CHECKS: dict[str, str] = {
    "ur": "the controller is on and in remote control, HOST is its address (ping HOST), "
    "and RTDE (port 30004) and the dashboard (29999) are reachable from here",
    "oak": "the OAK is plugged in and powered (lsusb lists 03e7:), depthai is installed, "
    "and a container maps /dev/bus/usb",
    "uvc": "the camera's index or path (v4l2-ctl --list-devices), and that no other "
    "program holds it",
    "ptu": "the serial port and baud rate (ls /dev/ttyUSB*), and that the unit is powered",
}
"""What to check when a device of each URL scheme does not answer."""

DEVICE_FAILURES: tuple[type[BaseException], ...] = (
    RuntimeError,  # MotionError, OakError, UvcError, the drivers' own failures
    OSError,  # sockets, serial ports, device files (ConnectionError, TimeoutError)
    ImportError,  # depthai or pyserial not installed
    CallTimeoutError,  # a ur_rtde call that never returned
)
"""What a driver raises when its device does not answer (rather than a bad URL)."""


def check_for(url: str) -> str:
    """What to check for the device at ``url`` (empty when nothing is known)."""
    try:
        scheme = parse_device_url(url)[0]
    except ValueError:
        return ""
    return CHECKS.get(scheme, "")


ArmOpener = Callable[[str, MotionLimits | None], Arm]
CameraOpener = Callable[[str, Arm | None], Camera]


def _open_ptu_arm(url: str, limits: MotionLimits | None) -> Arm:
    from drivers.ptu import open_ptu_arm  # pyserial: only when a pan-tilt unit is asked for

    return open_ptu_arm(url, limits)


def _open_oak(url: str, arm: Arm | None) -> Camera:
    # depthai's own log (its USB warnings) below errors unless the operator set it: a
    # device that is not there is told in one line by DeviceError
    os.environ.setdefault("DEPTHAI_LEVEL", "error")
    from drivers.oak import open_oak  # depthai: only when an OAK is asked for

    return open_oak(url)


def _open_uvc(url: str, arm: Arm | None) -> Camera:
    # OpenCV's V4L2 warnings (one per backend tried) kept off the operator's terminal
    # while the camera is looked for: a camera that is not there is a DeviceError
    level = cv2_logging.getLogLevel()
    cv2_logging.setLogLevel(cv2_logging.LOG_LEVEL_ERROR)
    try:
        return open_uvc(url)
    finally:
        cv2_logging.setLogLevel(level)


ARM_SCHEMES: dict[str, ArmOpener] = {
    "sim": open_sim_arm,
    "ptu": _open_ptu_arm,
    "ur": open_ur_arm,
}
"""Arm URL scheme -> opener ``(url, limits) -> Arm``."""

CAMERA_SCHEMES: dict[str, CameraOpener] = {
    "sim": open_sim_cell_camera,
    "oak": _open_oak,
    "uvc": _open_uvc,
}
"""Camera URL scheme -> opener ``(url, arm) -> Camera`` (``arm``: what it is mounted on)."""

_open_devices: dict[str, list[weakref.ref[Any]]] = {}
_open_lock = threading.Lock()


def _remember(url: str, device: Any) -> Any:
    """Keep a weak reference to ``device`` (opened at ``url``) until it is closed.

    The wrapped ``close`` holds the device weakly too: a strong reference (the bound
    method, or the device in the closure) would make a cycle through the device's own
    attribute, and a device dropped without ``close`` would stay reported as connected
    until the cyclic garbage collector happened to run."""
    ref = weakref.ref(device)
    close = type(device).close

    def close_and_forget() -> None:
        try:
            target = ref()
            if target is not None:
                close(target)
        finally:
            with _open_lock:
                refs = _open_devices.get(url, [])
                refs[:] = [r for r in refs if r() is not None and r is not ref]

    try:
        device.close = close_and_forget
    except AttributeError:  # a device with __slots__: not tracked
        return device
    with _open_lock:
        _open_devices.setdefault(url, []).append(ref)
    return device


def connected(url: str) -> Any | None:
    """The device this process has open at ``url`` (opened through this module and not
    closed), or ``None``: what ``GET /v1/devices`` reports without opening anything."""
    with _open_lock:
        for ref in _open_devices.get(url, []):
            device = ref()
            if device is not None:
                return device
    return None


def _opener(kind: str, schemes: dict[str, Callable[..., Any]], url: str) -> Callable[..., Any]:
    scheme, _, _ = parse_device_url(url)
    opener = schemes.get(scheme)
    if opener is None:
        raise DeviceUrlError(f"{url!r}: no {kind} driver for {scheme!r}; known: {sorted(schemes)}")
    return opener


def _open(opener: Callable[..., Any], url: str, extra: Any) -> Any:
    """``opener(url, extra)``; a driver's ``ValueError`` (a bad option) as a URL error."""
    try:
        return opener(url, extra)
    except DeviceUrlError:
        raise
    except ValueError as exc:
        raise DeviceUrlError(str(exc)) from None


@contextmanager
def device_errors(kind: str, url: str) -> Iterator[None]:
    """Within: a driver's failure (:data:`DEVICE_FAILURES`) of the ``kind`` device at
    ``url`` raised as a :class:`DeviceError`, the driver's exception chained."""
    try:
        yield
    except DEVICE_FAILURES as exc:
        raise DeviceError(kind, url, str(exc) or type(exc).__name__) from exc


def open_arm(url: str, limits: MotionLimits | None = None) -> Arm:
    """The arm at ``url`` (``sim``, ``sim:ur5e``, ``ur://HOST``, ...), its motions capped
    by ``limits`` (default: the driver's)."""
    return _remember(url, _open(_opener("arm", ARM_SCHEMES, url), url, limits))


def open_camera(url: str, arm: Arm | None = None) -> Camera:
    """The camera at ``url`` (``sim``, ``sim:stereo``, ``oak://[MXID]``, ``uvc://INDEX``,
    ...); ``arm`` is the arm it is mounted on (a simulated camera renders from it)."""
    return _remember(url, _open(_opener("camera", CAMERA_SCHEMES, url), url, arm))
