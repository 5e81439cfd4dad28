"""Seed 000, step 2b: ``(mu, x_1)`` from eq. (10), the ``2(n-1) x 4`` linear system.

Two forms, switchable so that a test can pin the misprint: ``paper``, eq. (10)
as printed (``mu N_1 X t_i + (N_1 - N_i) x_1 = n_i - n_1``), and
``substituted`` (docs/seed_notes.md), eq. (9) substituted into it so that only
``N_1``, ``X_1`` and the known motions appear, which keeps the sign of ``mu``
right on a perspective camera. Only ``mu`` fixes the sign of the solution.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Eq10Form = Literal["substituted", "paper"]


def eq10_system(
    N: np.ndarray,
    n: np.ndarray,
    X1_unit: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    form: Eq10Form = "substituted",
) -> tuple[np.ndarray, np.ndarray]:
    """The ``2(n-1) x 4`` system of eq. (10) and its right-hand side.

    ``form="paper"``: eq. (10) as printed,
    ``mu N_1 X t_i + (N_1 - N_i) x_1 = n_i - n_1``, unknowns ``(mu, x_1)``.

    ``form="substituted"`` (docs/seed_notes.md): with eq. (9) substituted,
    ``N_i x_1 = N_i X_1 c = N_1 X_1 R_i c`` where ``x_1 = X_1 c``, so
    ``mu N_1 X (t_i + (I - R_i) c) = n_i - n_1``, unknowns ``(mu, mu c)``:
    only ``N_1``, ``X_1`` and the known motions appear, which is what keeps the
    sign of ``mu`` right on a perspective camera.
    """
    NX = N[0] @ X1_unit
    first = (t[1:] @ NX.T)[:, :, None]  # N_1 X t_i, (m, 2, 1)
    if form == "paper":
        second = N[0][None] - N[1:]
    else:
        second = NX[None] - np.einsum("ab,ibc->iac", NX, R[1:])
    B = np.concatenate([first, second], axis=2).reshape(-1, 4)
    return B, (n[1:] - n[0]).reshape(-1)


def solve_eq10(
    N: np.ndarray,
    n: np.ndarray,
    X1_unit: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    form: Eq10Form = "substituted",
) -> tuple[float, np.ndarray, np.ndarray]:
    """``(mu, x_1)`` of eq. (10) by least squares; and the singular values of the
    system with its columns scaled to unit norm (for its condition number)."""
    B, b = eq10_system(N, n, X1_unit, R, t, form)
    col = np.linalg.norm(B, axis=0)
    col[col == 0] = 1.0
    sol_scaled, *_ = np.linalg.lstsq(B / col, b, rcond=None)
    sol = sol_scaled / col
    s = np.linalg.svd(B / col, compute_uv=False)
    mu = float(sol[0])
    # substituted form: sol[1:] = mu c, and x_1 = X_1 c = mu X1_unit c
    x1 = sol[1:] if form == "paper" else X1_unit @ sol[1:]
    return mu, x1, s
