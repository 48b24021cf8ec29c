"""Fitting a linear model to data so that its *worst* residual is smallest (minimax, one LP per row).

A tube MPC's disturbance box D must contain every one-step residual ``x+ - (A x + B u + E psi)``,
so the model to design with is the one whose largest residual is smallest, not the least-squares
one: per state component i, ``min_{r, t} t`` subject to ``|y_j,i - f_j . r| <= t`` for every sample
j (features ``f_j = [x_j, u_j, psi_j]``, targets ``y_j = x+_j``). The fit is only a choice of
model: whatever bound is then claimed for its residual (measured on held-out data, or proven) is
checked separately.
"""

from __future__ import annotations

import numpy as np

__all__ = ["minimax_rows"]


def minimax_rows(features: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rows (n, q), worst (n,))``: per target column i the row r_i minimising
    ``max_j |targets[j, i] - features[j] . r_i|``, and that maximum (HiGHS, one LP per row).

    ``features (M, q)``, ``targets (M, n)``; raises ``ValueError`` on non-finite data or too few
    samples, ``RuntimeError`` if an LP fails."""
    from scipy.optimize import linprog

    F, T = np.asarray(features, float), np.asarray(targets, float)
    if F.ndim != 2 or T.ndim != 2 or F.shape[0] != T.shape[0]:
        raise ValueError(f"features (M, q) and targets (M, n) with the same M, got {F.shape} and {T.shape}")
    if F.shape[0] <= F.shape[1]:
        raise ValueError(f"{F.shape[0]} samples cannot fit {F.shape[1]} coefficients per row")
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(T))):
        raise ValueError("features and targets must be finite")
    q = F.shape[1]
    one = np.ones((F.shape[0], 1))
    A_ub = np.r_[np.c_[F, -one], np.c_[-F, -one]]
    rows, worst = np.zeros((T.shape[1], q)), np.zeros(T.shape[1])
    for i in range(T.shape[1]):
        res = linprog(
            np.r_[np.zeros(q), 1.0],
            A_ub=A_ub,
            b_ub=np.r_[T[:, i], -T[:, i]],
            bounds=[(None, None)] * (q + 1),
            method="highs",
        )
        if res.status != 0:
            raise RuntimeError(f"the minimax fit of row {i} failed: {res.message}")
        rows[i], worst[i] = res.x[:q], res.x[q]
    return rows, worst
