"""Our calibration against a device's factory one: each difference and its significance,
and the checks a calibration must pass before it may replace the device's.

The factory calibration (an OAK's EEPROM, read through depthai by
:mod:`service.oak_calibration`) arrives here as arrays: each camera's ``K`` at our
image size and its distortion, and ``T_right_left``. For every parameter the
difference ``ours - factory`` is divided by the combined 1-sigma
``sqrt(sigma_ours^2 + sigma_factory^2)``; a difference beyond
:data:`SIGNIFICANT_SIGMAS` is significant. depthai's EEPROM stores no uncertainty,
so the factory's 1-sigma is zero unless the caller knows one
(:class:`FactoryRig.sigma`): the significance is then against our 1-sigma alone, an
upper bound.

Compared: ``fx, fy, cx, cy`` (px) and the distortion coefficients of each camera,
the baseline ``|t_right_left|`` (mm, its 1-sigma propagated from the per-axis
1-sigma of ``t_right_left``), and the angle of ``R_ours^T R_factory`` (deg, against
the rotation's 1-sigma). Frames: ``T_right_left`` maps left-camera coordinates to
right-camera ones; ``K`` in OpenCV's convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from solver.documents.result import DIST_NAMES, Camera, Estimates

SIGNIFICANT_SIGMAS = 3.0
"""A difference beyond three combined standard deviations is significant (a Gaussian
error exceeds it 0.27 % of the time)."""

BASELINE_TOLERANCE = 0.05
"""A calibration is written to a device only with its baseline within 5 % of the
factory one (issue 15): an OAK-D's 75 mm pair is machined to a fraction of a
millimetre, so a 5 % (3.75 mm) difference means the solve went wrong, not the rig."""

MAX_EPIPOLAR_RMS_PX = 1.0
"""... and only when its own epipolar RMS over the job's stereo matches is below
1 px: a block matcher searches along rows of the rectified pair, and its disparity
degrades once the rows are a pixel apart; the simulated cell at 0.5 px of tracking
noise gives 0.3-0.6 px with the true calibration."""


@dataclass(frozen=True, eq=False)
class FactoryCamera:
    """One camera of the factory calibration, at our image size."""

    K: np.ndarray
    dist: np.ndarray


@dataclass(frozen=True, eq=False)
class FactoryRig:
    """The factory calibration: cameras by name (``left``, ``right``, or a mono
    result's ``left`` for the device camera it was compared with) and ``T_right_left``
    (metres) when it has one; ``sigma``: the factory's 1-sigma by row name, when known."""

    cameras: dict[str, FactoryCamera]
    T_right_left: np.ndarray | None = None
    sigma: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Difference:
    """One compared parameter: ``significance`` is ``difference / sigma`` (None when no
    1-sigma is known)."""

    name: str
    unit: str
    ours: float
    factory: float
    sigma: float | None  # combined 1-sigma

    @property
    def difference(self) -> float:
        return self.ours - self.factory

    @property
    def significance(self) -> float | None:
        if self.sigma is None or not self.sigma > 0:
            return None
        return self.difference / self.sigma

    @property
    def significant(self) -> bool:
        s = self.significance
        return s is not None and abs(s) > SIGNIFICANT_SIGMAS

    def to_document(self) -> dict[str, float | str | bool | None]:
        return {
            "name": self.name,
            "unit": self.unit,
            "ours": self.ours,
            "factory": self.factory,
            "difference": self.difference,
            "sigma": self.sigma,
            "significance": self.significance,
            "significant": self.significant,
        }


def _combined(ours: float | None, factory: float | None) -> float | None:
    if ours is None:
        return None
    return math.hypot(ours, factory or 0.0)


def camera_differences(
    side: str, ours: Camera, factory: FactoryCamera, rig: FactoryRig
) -> list[Difference]:
    """``fx, fy, cx, cy`` and the distortion coefficients of one camera."""
    rows = []
    for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
        key = f"{side}.{name}"
        sigma = _combined(ours.sigma.get(name), rig.sigma.get(key))
        rows.append(Difference(key, "px", float(ours.K[i, j]), float(factory.K[i, j]), sigma))
    dist = np.zeros(0) if ours.dist is None else ours.dist
    for k, name in enumerate(DIST_NAMES[: dist.size]):
        key = f"{side}.{name}"
        theirs = float(factory.dist[k]) if k < factory.dist.size else 0.0
        sigma = _combined(ours.dist_sigma.get(name), rig.sigma.get(key))
        rows.append(Difference(key, "", float(dist[k]), theirs, sigma))
    return rows


def baseline_sigma_m(t: np.ndarray, sigma_t: list[float | None] | None) -> float | None:
    """1-sigma of ``|t|`` from the per-axis 1-sigma of ``t`` (first order, axes
    independent): ``sqrt(sum((t_i / |t|)^2 sigma_i^2))``."""
    if sigma_t is None or any(s is None for s in sigma_t):
        return None
    u = t / np.linalg.norm(t)
    return float(np.sqrt(np.sum((u * np.asarray(sigma_t, dtype=float)) ** 2)))


def rig_differences(est: Estimates, rig: FactoryRig) -> list[Difference]:
    """Every compared parameter of the result ``est`` against the factory ``rig``."""
    rows: list[Difference] = []
    for side, factory in rig.cameras.items():
        if side in est.cameras:
            rows += camera_differences(side, est.cameras[side], factory, rig)
    rl = est.right_left
    if rl is not None and rl.t is not None and rig.T_right_left is not None:
        t_factory = rig.T_right_left[:3, 3]
        sigma_mm = baseline_sigma_m(rl.t, rl.sigma_t_m)
        rows.append(
            Difference(
                "baseline",
                "mm",
                1e3 * float(np.linalg.norm(rl.t)),
                1e3 * float(np.linalg.norm(t_factory)),
                _combined(None if sigma_mm is None else 1e3 * sigma_mm, rig.sigma.get("baseline")),
            )
        )
        angle = Rotation.from_matrix(rl.R.T @ rig.T_right_left[:3, :3]).magnitude()
        rows.append(
            Difference(
                "R_right_left angle",
                "deg",
                float(np.degrees(angle)),
                0.0,
                _combined(rl.sigma_rotation_deg, rig.sigma.get("R_right_left angle")),
            )
        )
    return rows


def baseline_agrees(ours_m: float, factory_m: float) -> bool:
    """Our baseline within :data:`BASELINE_TOLERANCE` of the factory one."""
    return abs(ours_m - factory_m) <= BASELINE_TOLERANCE * factory_m
