"""Seed 001 (Csurka, Demirdjian, Ruf, Horaud): self-calibration of a stereo rig from its motions.

Both cameras' ``K`` of a rigid stereo pair from its rigid motions, in closed
form (eq. (22), or eq. (25) with a known aspect ratio). The modules:

- :mod:`~solver.stereo.epipolar`: ``F`` (robust eight-point, Sampson distance)
  and the canonical projective frame ``P = [I|0]``, ``P' = [[e']x F | e']``;
- :mod:`~solver.stereo.collineation`: the collineation ``H12`` of a motion
  (section 3), its Jordan factorization (section 4.2) and the closed forms
  eq. (22) and eq. (25);
- :mod:`~solver.stereo.motion`: one motion, from its collineation to ``K``, with
  the per-motion checks of section 7;
- :mod:`~solver.stereo.method`: the method, :func:`solve_stereo`, step by step
  (its docstring lists the steps);
- :mod:`~solver.stereo.thresholds`: the numbers behind the verdicts.

Frames: each camera's ``K`` in OpenCV's convention (pixels, origin at the
centre of the top-left pixel, ``v`` down). ``x_right^T F x_left = 0``.
"""

from solver.stereo.epipolar import robust_fundamental
from solver.stereo.method import (
    CAMERAS,
    FORMULAS,
    METHOD_NAMES,
    PAIRS,
    StereoMatches,
    combine,
    solve_stereo,
    stereo_matches,
    view_pairs,
)
from solver.stereo.motion import (
    PARAMETERS,
    MotionEstimate,
    MotionGeometry,
    check_collineation,
    closed_form_estimate,
    describe_K,
    motion_geometry,
    motion_type,
)

__all__ = [
    "CAMERAS",
    "FORMULAS",
    "METHOD_NAMES",
    "PAIRS",
    "PARAMETERS",
    "MotionEstimate",
    "MotionGeometry",
    "StereoMatches",
    "check_collineation",
    "closed_form_estimate",
    "combine",
    "describe_K",
    "motion_geometry",
    "motion_type",
    "robust_fundamental",
    "solve_stereo",
    "stereo_matches",
    "view_pairs",
]
