"""Seed 000, step 2a: ``X_1`` up to scale from eq. (9), ``N_1 X_1 R_i = N_i X_1``.

The ``6(n-1) x 9`` homogeneous system (the paper's eq. (22)) vectorised
column-major, ``(R_i^T kron N_1 - I_3 kron N_i) vec(X_1) = 0`` (docs/seed_notes.md);
its null vector by SVD. ``R_i`` are the rotations of the known motions
``B_1i = T_i^-1 T_1``, ``R_1 = I``.
"""

from __future__ import annotations

import numpy as np


def eq9_system(N: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The stacked ``6(n-1) x 9`` matrix of eq. (9) (the paper's eq. (22) system).

    ``N_1 X_1 R_i = N_i X_1`` vectorised column-major:
    ``(R_i^T kron N_1 - I_3 kron N_i) vec(X_1) = 0`` (docs/seed_notes.md).
    ``N`` is ``(n, 2, 3)``, ``R`` the motions' rotations ``(n, 3, 3)`` with
    ``R[0] = I``.
    """
    # kron(R^T, N1)[2a+b, 3c+d] = R[c, a] N1[b, d];  kron(I, Ni)[2a+b, 3c+d] = I[a, c] Ni[b, d]
    m = len(N) - 1
    first = np.einsum("ica,bd->iabcd", R[1:], N[0])
    second = np.einsum("ac,ibd->iabcd", np.eye(3), N[1:])
    return (first - second).reshape(6 * m, 9)


def solve_eq9(N: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``X_1`` up to scale (unit Frobenius norm) from eq. (9) by SVD; and the
    system's singular values (descending)."""
    A = eq9_system(N, R)
    # the thin SVD has the same s and Vt when A has 9 rows or more, and is ~40x faster
    # (a full U is 6(n-1) x 6(n-1); multithreaded OpenBLAS takes ~9 ms for it at 20 views)
    _, s, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])
    return Vt[-1].reshape(3, 3, order="F"), s
