"""Seed 000 (Horaud, Christy, Mohr): an uncalibrated affine camera on a robot hand.

From tracked image points and known robot motions to the affine intrinsics,
the hand-eye rotation and a Euclidean reconstruction, all linear:

1. affine shape and motion by factorization (section 5.1, eq. (21));
2. the Euclidean upgrade ``Y1`` from eq. (9) (the ``6(n-1) x 9`` homogeneous
   system, eq. (22)) and eq. (10) (the ``2(n-1) x 4`` system for ``(mu, x1)``);
3. ``P_j = Y1^-1 S_j`` (eq. (11)), ``M = M1 Y1`` (eq. (7)) and the
   decomposition ``N = A R_2x3`` (eq. (5); an LQ, see docs/seed_notes.md).

Frames: ``T_base_tcp`` of view *i* is ``T_i``; the motion ``B_1i = T_i^-1 T_1``
maps TCP-frame coordinates of view 1 to those of view *i*. The camera model in
the TCP frame is ``p = N x_tcp + n`` with ``N = A R_2x3``, so the rows of
``R_camera_tcp`` are ``r1, r2, r1 x r2``. Image ``v`` points down.

Pure functions of arrays, one module per step: :mod:`~solver.affine.factorization`
(step 1), :mod:`~solver.affine.eq9` and :mod:`~solver.affine.eq10` (step 2),
:mod:`~solver.affine.lq` (step 3), :mod:`~solver.affine.motions` (section 4's
conditions on the motions), :mod:`~solver.affine.method` (the method and its
verdict), :mod:`~solver.affine.thresholds` (the numbers behind the verdicts).
:func:`solve_affine` wraps them for parsed observations and returns a
``motioncal.result/1`` document.
"""

from solver.affine.eq9 import eq9_system, solve_eq9
from solver.affine.eq10 import Eq10Form, eq10_system, solve_eq10
from solver.affine.factorization import (
    AffineFactorization,
    affine_factorization,
    perspective_residual_ratio,
    robust_factorization,
    track_residuals,
)
from solver.affine.lq import lq_decomposition
from solver.affine.method import (
    AffineSolution,
    describe_intrinsics,
    solve_affine,
    solve_affine_arrays,
)
from solver.affine.motions import MotionAnalysis, analyse_motions

__all__ = [
    "AffineFactorization",
    "AffineSolution",
    "Eq10Form",
    "MotionAnalysis",
    "affine_factorization",
    "analyse_motions",
    "describe_intrinsics",
    "eq9_system",
    "eq10_system",
    "lq_decomposition",
    "perspective_residual_ratio",
    "robust_factorization",
    "solve_affine",
    "solve_affine_arrays",
    "solve_eq9",
    "solve_eq10",
    "track_residuals",
]
