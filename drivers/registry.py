"""Open arms and cameras by URL: the one place that knows which driver serves which scheme.

``open_arm("sim:ur5e")``, ``open_arm("ur://192.168.1.10")``,
``open_camera("sim:stereo", arm)``, ``open_camera("oak://")``: the routine, the
CLI and the HTTP service name devices by URL and never import a driver
themselves (the contract is in notes/contracts.md, DEVICES). A driver adds its
scheme with one line in :data:`ARM_SCHEMES` or :data:`CAMERA_SCHEMES`; an
entry imports its driver only when used, so that opening the simulator never
needs depthai or a serial port.

Simulated devices (``sim_backend``):

- ``sim[:MODEL][?time_scale=S&pose_noise_m=M&pose_noise_rad=R&seed=N]``: a
  :class:`~sim_backend.arm.SimArm` (UR3e/5e/10e/16e, default UR5e) at its
  default start pose; ``time_scale`` real seconds per simulated second (0:
  instantaneous, the default);
- ``sim[:mono|:stereo][?noise=GREY&distortion=0&seed=N]``: a
  :class:`~sim_backend.camera.SimCamera` mounted on the ``arm`` it is given
  (any arm: the simulated one or an emulated UR), rendering its scene.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qs

import numpy as np

from drivers.interfaces import Arm, Camera
from drivers.url_options import UrlOptions
from planner.limits import MotionLimits


class DeviceUrlError(ValueError):
    """A device URL no driver serves, or with options its driver refuses."""


ArmOpener = Callable[[str, MotionLimits | None], Arm]
CameraOpener = Callable[[str, Arm | None], Camera]


def _split(url: str) -> tuple[str, str, UrlOptions]:
    """``scheme``, what follows it (``sim:ur5e`` -> ``ur5e``, ``ur://host`` -> ``host``)
    and the query options."""
    head, _, query = url.partition("?")
    if "://" in head:
        scheme, rest = head.split("://", 1)
    else:
        scheme, _, rest = head.partition(":")
    options = {key: values[-1] for key, values in parse_qs(query).items()}
    return scheme.lower(), rest, UrlOptions(url, options)


def _open_sim_arm(url: str, limits: MotionLimits | None) -> Arm:
    from sim_backend.arm import PoseNoise, SimArm

    _, model, options = _split(url)
    noise = PoseNoise(
        options.pop_float("pose_noise_m") if "pose_noise_m" in options else 0.0,
        options.pop_float("pose_noise_rad") if "pose_noise_rad" in options else 0.0,
    )
    time_scale = options.pop_float("time_scale") if "time_scale" in options else 0.0
    seed = options.pop_int("seed") if "seed" in options else 0
    options.finish()
    try:
        return SimArm(model or "ur5e", limits, pose_noise=noise, time_scale=time_scale, seed=seed)
    except KeyError as exc:
        raise DeviceUrlError(f"{url!r}: {exc.args[0]}") from None


def _open_sim_camera(url: str, arm: Arm | None) -> Camera:
    from sim_backend.camera import NOISE_GREY, SimCamera

    _, kind, options = _split(url)
    if kind not in ("", "mono", "stereo"):
        raise DeviceUrlError(f"{url!r}: a simulated camera is 'sim', 'sim:mono' or 'sim:stereo'")
    if arm is None:
        raise DeviceUrlError(f"{url!r}: a simulated camera renders from an arm; none was given")
    noise = options.pop_float("noise") if "noise" in options else NOISE_GREY
    seed = options.pop_int("seed") if "seed" in options else 0
    distortion = options.pop_bool("distortion") if "distortion" in options else True
    options.finish()
    zero = None if distortion else np.zeros(5)
    return SimCamera(
        arm, stereo=kind == "stereo", noise_grey=noise, seed=seed, dist=zero, dist_right=zero
    )


ARM_SCHEMES: dict[str, ArmOpener] = {
    "sim": _open_sim_arm,
    "ptu": lambda url, limits: importlib.import_module("drivers.ptu").open_ptu_arm(url, limits),
    "ur": lambda url, limits: importlib.import_module("drivers.ur").open_ur_arm(url, limits),
}
"""Arm URL scheme -> opener ``(url, limits) -> Arm``."""

CAMERA_SCHEMES: dict[str, CameraOpener] = {
    "sim": _open_sim_camera,
    "oak": lambda url, arm: importlib.import_module("drivers.oak").open_oak(url),
    "uvc": lambda url, arm: importlib.import_module("drivers.uvc").open_uvc(url),
}
"""Camera URL scheme -> opener ``(url, arm) -> Camera`` (``arm``: what it is mounted on)."""


def _opener(kind: str, schemes: dict[str, Callable[..., Any]], url: str) -> Callable[..., Any]:
    scheme, _, _ = _split(url)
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
    return _open(_opener("arm", ARM_SCHEMES, url), url, limits)


def open_camera(url: str, arm: Arm | None = None) -> Camera:
    """The camera at ``url`` (``sim``, ``sim:stereo``, ``oak://[MXID]``, ``uvc://INDEX``,
    ...); ``arm`` is the arm it is mounted on (a simulated camera renders from it)."""
    return _open(_opener("camera", CAMERA_SCHEMES, url), url, arm)
