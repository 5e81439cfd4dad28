"""The Schur-complement solver gives today's answers: on the problems of
``engine_reference.py`` the default refine agrees with the stored answers of
scipy's ``least_squares`` (tests/data/refine_engine_reference.json) to 1e-6
relative in the parameters and the covariance, with the same distortion model,
the same stages (robust refit included) and the same inliers.

Relative: each parameter to 1e-6 of its size, with its 1-sigma as the floor of
that size (a coefficient that is zero within its noise has no digits to
agree on); each covariance entry to 1e-6 of ``sqrt(C_ii C_jj)``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("engine_reference", HERE / "engine_reference.py")
assert _spec is not None and _spec.loader is not None
engine_reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(engine_reference)

RELATIVE = 1e-6
COVARIANCE_RELATIVE = {"12x132 mismatches, distortion": 1e-5}
"""Where the stored answer itself is converged less tightly than 1e-6: on the
mismatched scene scipy's final lsmr fit stops ~8e-6 sigma (cy) short of the
minimum (the Schur solver at STEP_TOL = 1e-15 moves by 8e-7 sigma from its own
answer, scipy's is 8e-6 sigma from that), and the robot-pose prior's scale (the
median residual of the first fit) moves with it: the covariance agrees to 5.9e-6.
Measured 2026-12-18; the parameters still agree to 1e-6."""
CORRECTIONS_RELATIVE = 1e-5
"""The robot-pose corrections: their prior's pixel scale is the median residual
of the first (exact-pose) fit, first-order sensitive to how far that fit went,
and scipy's stops ~1e-5 sigma short (above): measured 2.4e-6 (mismatches) and
3.6e-6 (real set) of the largest correction or its sigma."""
_CORRECTION_AXES = ("rx", "ry", "rz", "tx", "ty", "tz")
STORED = json.loads(engine_reference.REFERENCE.read_text())["problems"]
PROBLEMS = engine_reference.problems()


@pytest.mark.parametrize("name", sorted(STORED))
def test_the_schur_solver_gives_the_stored_answers(name: str) -> None:
    doc, sigma = PROBLEMS[name]
    new, old = engine_reference.figures(doc, sigma), STORED[name]
    assert new["model"] == old["model"] and new["stages"] == old["stages"]
    assert new["inliers"] == old["inliers"] and new["names"] == old["names"]
    assert new["kept_points"] == old["kept_points"]
    C_old, C_new = np.array(old["covariance"]), np.array(new["covariance"])
    sd = np.sqrt(np.diag(C_old))
    tol = COVARIANCE_RELATIVE.get(name, RELATIVE)
    assert np.all(np.abs(C_new - C_old) <= tol * np.outer(sd, sd))
    sigma_of = dict(zip(old["names"], sd, strict=True))
    floors = {
        "K": [sigma_of.get(n, 0.0) for n in ("fx", "fy", "cx", "cy", "skew")],
        "dist": [sigma_of.get(n, 0.0) for n in ("k1", "k2", "p1", "p2", "k3")],
        "rotvec_camera_tcp": [sigma_of[f"hand_eye.w{a}"] for a in "xyz"],
        "t_camera_tcp": [sigma_of[f"hand_eye.t{a}"] for a in "xyz"],
    }
    for key, values in old["parameters"].items():
        a, b = np.array(new["parameters"][key]), np.array(values)
        floor = np.array(floors.get(key, 0.0))
        if key == "points_base":
            # the points the robust stage dropped keep its estimate, converged to
            # ROBUST_STEP_TOL by design: compared are the points of the final fit
            kept = np.array(old["kept_points"], dtype=int)
            a, b = a.reshape(-1, 3)[kept].ravel(), b.reshape(-1, 3)[kept].ravel()
        if key == "points_base":
            # per coordinate: the size of the scene (metres) as the scale
            floor = np.full(b.shape, np.abs(b).max() if b.size else 0.0)
        if key == "corrections" and b.size:
            names = [f"pose[{i}].{c}" for i in range(len(b) // 6) for c in _CORRECTION_AXES]
            floor = np.maximum(np.array([sigma_of[n] for n in names]), np.abs(b).max())
        scale = np.maximum(np.abs(b), floor)
        tol = CORRECTIONS_RELATIVE if key == "corrections" else RELATIVE
        assert np.all(np.abs(a - b) <= tol * scale), (key, np.max(np.abs(a - b) / scale))
