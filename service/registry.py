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
report as a :class:`DeviceUrlError`. The OAK (depthai) and pan-tilt (pyserial)
drivers are imported inside their openers, so that opening the simulator never
needs depthai or a serial port.

- ``sim[:MODEL][?time_scale=S&pose_noise_m=M&pose_noise_rad=R&seed=N]``: a
  simulated UR arm (:func:`sim_backend.arm.open_sim_arm`);
- ``sim[:mono|:stereo][?noise=GREY&distortion=0&seed=N]``: a simulated camera
  mounted on the ``arm`` it is given (:func:`sim_backend.camera.open_sim_camera`);
- ``ur://HOST``, ``ptu:///dev/ttyUSB0``, ``oak://[MXID]``, ``uvc://INDEX``: the
  real drivers (:func:`drivers.ur.open_ur_arm`, :func:`drivers.ptu.open_ptu_arm`,
  :func:`drivers.oak.open_oak`, :func:`drivers.uvc.open_uvc`).
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable
from typing import Any

from drivers.interfaces import Arm, Camera
from drivers.ur import open_ur_arm
from drivers.url_options import parse_device_url
from drivers.uvc import open_uvc
from planner.limits import MotionLimits
from sim_backend.arm import open_sim_arm
from sim_backend.camera import open_sim_camera


class DeviceUrlError(ValueError):
    """A device URL no driver serves, or with options its driver refuses."""


ArmOpener = Callable[[str, MotionLimits | None], Arm]
CameraOpener = Callable[[str, Arm | None], Camera]


def _open_ptu_arm(url: str, limits: MotionLimits | None) -> Arm:
    from drivers.ptu import open_ptu_arm  # pyserial: only when a pan-tilt unit is asked for

    return open_ptu_arm(url, limits)


def _open_oak(url: str, arm: Arm | None) -> Camera:
    from drivers.oak import open_oak  # depthai: only when an OAK is asked for

    return open_oak(url)


def _open_uvc(url: str, arm: Arm | None) -> Camera:
    return open_uvc(url)


ARM_SCHEMES: dict[str, ArmOpener] = {
    "sim": open_sim_arm,
    "ptu": _open_ptu_arm,
    "ur": open_ur_arm,
}
"""Arm URL scheme -> opener ``(url, limits) -> Arm``."""

CAMERA_SCHEMES: dict[str, CameraOpener] = {
    "sim": open_sim_camera,
    "oak": _open_oak,
    "uvc": _open_uvc,
}
"""Camera URL scheme -> opener ``(url, arm) -> Camera`` (``arm``: what it is mounted on)."""

_open_devices: dict[str, list[weakref.ref[Any]]] = {}
_open_lock = threading.Lock()


def _remember(url: str, device: Any) -> Any:
    """Keep a weak reference to ``device`` (opened at ``url``) until it is closed."""
    close = device.close

    def close_and_forget() -> None:
        try:
            close()
        finally:
            with _open_lock:
                refs = _open_devices.get(url, [])
                refs[:] = [r for r in refs if r() is not None and r() is not device]

    try:
        device.close = close_and_forget
    except AttributeError:  # a device with __slots__: not tracked
        return device
    with _open_lock:
        _open_devices.setdefault(url, []).append(weakref.ref(device))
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


def open_arm(url: str, limits: MotionLimits | None = None) -> Arm:
    """The arm at ``url`` (``sim``, ``sim:ur5e``, ``ur://HOST``, ...), its motions capped
    by ``limits`` (default: the driver's)."""
    return _remember(url, _open(_opener("arm", ARM_SCHEMES, url), url, limits))


def open_camera(url: str, arm: Arm | None = None) -> Camera:
    """The camera at ``url`` (``sim``, ``sim:stereo``, ``oak://[MXID]``, ``uvc://INDEX``,
    ...); ``arm`` is the arm it is mounted on (a simulated camera renders from it)."""
    return _remember(url, _open(_opener("camera", CAMERA_SCHEMES, url), url, arm))
