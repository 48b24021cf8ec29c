"""Tube ingredients for any ``(A, B)``: LQR gain, the tube set Z, and robust terminal sets.

- ``lqr_gain``: ``K (m, n)`` with ``A + B K`` Schur and ``P`` from the DARE.
- ``tube_set``: a polytope Z with ``A_K Z ⊕ D ⊕ A_K D ⊆ Z`` (the paper's Corollary, two-step
  propagation): the maximal RPI set of ``e+ = A_K e + w``, ``w in W = D ⊕ A_K D``, inside a box
  slightly larger than the epsilon-mRPI bounding box (Raković 2005). It is exactly invariant (a
  maximal RPI set), not an approximation, and has a few dozen rows.
- ``terminal_set``: the maximal RPI set of ``q+ = A_K q + d~`` (``q = x - x_sr``) inside the
  (tightened) state set and the (tightened) input set under ``u = K q``, shifted back by x_sr.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from .sets import Box, EmptySetError, HPolytope, Zonotope, check_rpi, max_rpi, mrpi_box_bound
from .sets._lp import use_lp_backend

__all__ = ["TubeSet", "closed_loop", "lqr_gain", "mrpi_support", "terminal_set", "tube_set"]


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: ``K = -(R + B'PB)^{-1} B'PA`` (u = K x) and ``P`` (DARE)."""
    A, B, Q, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, Q, R))
    if np.any(np.linalg.eigvalsh(0.5 * (Q + Q.T)) < -1e-12):
        raise ValueError("Q must be positive semidefinite")
    if np.any(np.linalg.eigvalsh(0.5 * (R + R.T)) <= 0):
        raise ValueError("R must be positive definite")
    P = solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def closed_loop(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``A_K = A + B K``; raises ``ValueError`` naming the spectral radius if it is not Schur."""
    A_K = np.asarray(A, dtype=float) + np.asarray(B, dtype=float) @ np.asarray(K, dtype=float)
    rho = float(np.max(np.abs(np.linalg.eigvals(A_K))))
    if not rho < 1.0:
        raise ValueError(f"K does not stabilise the model: spectral radius of A + B K is {rho:.6g} (must be < 1)")
    return A_K


def mrpi_support(
    A: np.ndarray, W, directions: np.ndarray, rel_tol: float = 1e-10, max_terms: int = 10_000
) -> np.ndarray:
    """Support values of the minimal RPI set ``⊕_i A^i W`` (partial sums until the terms vanish)."""
    C = np.atleast_2d(np.asarray(directions, dtype=float))
    total = np.zeros(C.shape[0])
    Ci = C.copy()
    for _ in range(max_terms):
        term = W.support(Ci)
        total += term
        if np.all(np.abs(term) <= rel_tol * np.maximum(np.abs(total), 1e-300)):
            break
        Ci = Ci @ A
    return total


@dataclass(frozen=True)
class TubeSet:
    """The tube ``Z`` and its diagnostics.

    ``Z``: the invariant polytope. ``W``: the two-step disturbance set ``D ⊕ A_K D``.
    ``mrpi_box``: epsilon-tight bounding box of the minimal RPI set of ``(A_K, W)``.
    ``support_excess``: ``max_i h_Z(H_i) / h_mRPI(H_i) - 1`` over Z's facet normals, i.e. how
    much larger Z is than the minimal RPI set (the smallest possible such set).
    ``rpi_margin``: the LP certificate ``max_i [h_Z(A_K^T H_i) + h_W(H_i) - h_i]`` (< 0: strict).
    """

    Z: HPolytope
    W: Zonotope
    mrpi_box: Box
    support_excess: float
    rpi_margin: float


def _certified_max_rpi(A_K: np.ndarray, X: HPolytope, W_design, W_true, what: str) -> tuple[HPolytope, float]:
    """Maximal RPI set built with the fast LP backend, certified by HiGHS against ``W_true``.

    If the certificate fails (the fast backend misjudged a redundancy), the set is rebuilt with
    HiGHS throughout; if that also fails, ``RuntimeError``. Never returns an uncertified set.
    """
    S = max_rpi(A_K, X, W_design, what=what)
    with use_lp_backend("highs"):
        margin = check_rpi(A_K, S, W_true)
        if margin > 0:
            S = max_rpi(A_K, X, W_design, what=what)
            margin = check_rpi(A_K, S, W_true)
    if margin > 0:
        raise RuntimeError(f"{what} failed its invariance certificate (margin {margin:.3g})")
    return S, margin


def tube_set(
    A_K: np.ndarray, D: Box, box_margin: float = 0.05, inflate: float = 1e-6, min_slack: float = 1e-8
) -> TubeSet:
    """Z with ``A_K Z ⊕ D ⊕ A_K D ⊆ Z`` strictly (designed for D inflated by ``inflate``, relative).

    ``box_margin``: relative enlargement of the mRPI bounding box that Z is fitted inside; a
    larger margin gives fewer rows, a smaller one a Z closer to the minimal RPI set. The
    construction is homogeneous in D, so it runs on D scaled to unit size (well-conditioned LPs
    at every disturbance level) and the result is scaled back.

    ``min_slack`` (in the state's units) is the least absolute inflation: the MPCs pose their
    QPs a few 1e-9 inside every constraint, so the Theorem's candidate (``x_{k+1} ∈ x̄*_1 ⊕ Z``)
    must satisfy the tube rows with at least that much to spare at every disturbance level;
    ``rpi_margin`` reports the slack achieved (negative).
    """
    if not D.contains_origin():
        raise ValueError(f"the disturbance box must contain 0, got lb={D.lb}, ub={D.ub}")
    scale = float(np.max(np.abs(np.concatenate([D.lb, D.ub]))))
    if scale == 0.0:
        raise ValueError("the disturbance box is {0}: the tube would be a point; give a box with positive size")

    def two_step(box: Box) -> Zonotope:
        return Zonotope.from_box(box).minkowski_sum(Zonotope.from_box(box).linear_map(A_K))

    inflate = max(inflate, min_slack / scale)
    D_unit = Box(D.lb / scale, D.ub / scale)
    W_unit = two_step(D_unit)
    W_design = two_step(Box(D_unit.lb - inflate, D_unit.ub + inflate))
    bound = mrpi_box_bound(A_K, W_design)
    pad = box_margin * np.maximum(bound.ub - bound.lb, 1e-12)
    X = Box(bound.lb - pad, bound.ub + pad).to_hpolytope()
    Z_unit, margin = _certified_max_rpi(A_K, X, W_design, W_unit, "tube Z")
    h_mrpi = mrpi_support(A_K, W_unit, Z_unit.H)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(h_mrpi > 1e-300, Z_unit.h / h_mrpi, 1.0)
    Z = HPolytope(Z_unit.H, Z_unit.h * scale, normalize=False)
    mrpi = mrpi_box_bound(A_K, W_unit)
    return TubeSet(
        Z=Z,
        W=two_step(D),
        mrpi_box=Box(mrpi.lb * scale, mrpi.ub * scale),
        support_excess=float(np.max(ratio) - 1.0),
        rpi_margin=margin * scale,
    )


def terminal_set(
    A_K: np.ndarray,
    K: np.ndarray,
    x_sr: np.ndarray,
    state_set: Box,
    input_set: Box,
    D_tilde: Zonotope,
    *,
    inflate: float = 1e-6,
    what: str = "terminal set",
) -> HPolytope:
    """Maximal RPI set (in x coordinates) of ``q+ = A_K q + d~``, ``q = x - x_sr``, ``d~ in D_tilde``.

    Constraints: ``q + x_sr in state_set`` and ``K q in input_set``. Returns
    ``X_N = Omega ⊕ x_sr``. Raises ``EmptySetError`` naming ``what`` if no such set exists.
    """
    x_sr = np.asarray(x_sr, dtype=float)
    K = np.atleast_2d(np.asarray(K, dtype=float))
    Qx = state_set.to_hpolytope().translate(-x_sr)
    Qu = input_set.to_hpolytope().preimage(K)
    Qset = Qx.intersect(Qu)
    try:
        scale = max(float(np.max(np.abs(D_tilde.G).sum(axis=1))), 1e-300)
        D_design = D_tilde.minkowski_sum(Zonotope(np.zeros(D_tilde.dim), inflate * scale * np.eye(D_tilde.dim)))
        Omega, _ = _certified_max_rpi(A_K, Qset, D_design, D_tilde, what)
    except EmptySetError as exc:
        raise EmptySetError(f"{what}: no robust positively invariant set exists ({exc})") from exc
    return Omega.translate(x_sr)
