"""Seed 000, step 3: the decomposition ``N = A R_2x3`` of eq. (5).

The paper calls it a QR decomposition; it is an LQ (``A`` lower triangular),
done as a QR of ``N^T`` (docs/seed_notes.md). Signs are fixed by flipping whole rows
of ``R_2x3``; the rows of ``R_camera_tcp`` are ``r1, r2, r1 x r2``.
"""

from __future__ import annotations

import numpy as np


def lq_decomposition(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``N = A R_2x3`` with ``A`` lower triangular, positive diagonal (eq. (5)).

    Seed 000 calls it a QR decomposition; it is an LQ, done as a QR of ``N^T``
    (docs/seed_notes.md). Signs are fixed by flipping whole rows of ``R_2x3``.
    Returns ``A`` (2x2) and the rotation ``[r1; r2; r1 x r2]`` (3x3).
    """
    Q, Rt = np.linalg.qr(N.T)
    A, R23 = Rt.T, Q.T
    signs = np.sign(np.diag(A))
    signs[signs == 0] = 1.0
    A = A * signs  # flips columns of A ...
    R23 = R23 * signs[:, None]  # ... and the matching rows of R
    (a1, a2, a3), (b1, b2, b3) = R23
    r3 = [a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1]  # np.cross's own products
    return A, np.vstack([R23, r3])  # (np.cross costs ~0.1 ms of set-up for 3 numbers)
