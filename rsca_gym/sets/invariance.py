"""Robust positively invariant (RPI) sets of ``x+ = A x + w``, ``w in W``.

- ``mrpi_box_bound``: a sound, epsilon-tight bounding box of the minimal RPI set
  ``F_inf = W ⊕ A W ⊕ A^2 W ⊕ ...`` (Raković et al. 2005, closed form for box directions).
- ``max_rpi``: the maximal RPI set inside a polytope (Kolmanovsky & Gilbert 1998), each new
  row pruned by LP as soon as it is generated, stopping at finite determination.
- ``check_rpi``: the LP certificate ``max_i [h_S(A^T H_i) + h_W(H_i) - h_i]`` (<= 0 iff RPI).
"""

from __future__ import annotations

import numpy as np

from ._lp import EmptySetError, maximize
from .box import Box
from .polytope import ConvexSet, HPolytope

__all__ = ["NotDeterminedError", "check_rpi", "max_rpi", "mrpi_box_bound"]


class NotDeterminedError(RuntimeError):
    """The maximal RPI iteration did not reach finite determination within ``max_iter``."""


def _spectral_radius(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def mrpi_box_bound(A: np.ndarray, W: ConvexSet, rel_tol: float = 1e-6, max_terms: int = 100_000) -> Box:
    """Bounding box of the minimal RPI set of ``x+ = A x + w`` (``A`` Schur, ``0 in W``).

    Sums the support values of ``A^i W`` in ``±e_j`` for ``i < s`` and bounds the tail
    ``A^s F_inf`` by ``|A^s| beta`` with ``beta = (I - |A^s|)^{-1} m_s`` (valid once the spectral
    radius of ``|A^s|`` is below one). Stops when the tail is below ``rel_tol`` of the sum, so the
    box is an outer bound that is tight to ``rel_tol``.
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    if _spectral_radius(A) >= 1.0:
        raise ValueError(f"A must be Schur stable, spectral radius is {_spectral_radius(A):.6g}")
    I = np.eye(n)
    upper = np.zeros(n)
    lower = np.zeros(n)
    Ai = I.copy()
    for _s in range(1, max_terms + 1):
        sup = W.support(np.vstack([Ai, -Ai]))
        upper += sup[:n]
        lower += sup[n:]
        Ai = Ai @ A
        absA = np.abs(Ai)
        if _spectral_radius(absA) < 0.5:
            m_s = np.maximum(upper, lower)
            beta = np.linalg.solve(I - absA, m_s)
            tail = absA @ beta
            if np.all(tail <= rel_tol * np.maximum(m_s, 1e-300)):
                return Box(-(lower + tail), upper + tail)
    raise NotDeterminedError(f"mRPI bound did not converge within {max_terms} terms")


def check_rpi(A: np.ndarray, S: HPolytope, W: ConvexSet) -> float:
    """Largest violation of ``A S ⊕ W ⊆ S`` over the facets of ``S`` (<= 0: RPI).

    Row ``i``: ``max_{x in S} H_i A x + h_W(H_i^T) - h_i`` with one LP per facet.
    """
    A = np.asarray(A, dtype=float)
    return float(np.max(S.support(S.H @ A) + W.support(S.H) - S.h))


def max_rpi(
    A: np.ndarray,
    X: HPolytope,
    W: ConvexSet,
    *,
    max_iter: int = 1000,
    tol: float = 1e-10,
    what: str = "maximal RPI set",
) -> HPolytope:
    """Maximal RPI set ``O_inf = {x : A^j x in X ⊖ (W ⊕ ... ⊕ A^{j-1} W), j >= 0}``.

    ``X`` must be bounded. Row ``j`` of the recursion is ``H A^j x <= h - sum_{i<j} h_W(A^{iT}
    H^T)``; each new row is kept only if an LP shows it cuts the current set by more than
    ``tol``. The iteration ends when a whole block of new rows is redundant (finite
    determination). Raises ``EmptySetError`` (naming ``what``) if the set is empty.
    """
    A = np.asarray(A, dtype=float)
    H0, h0 = X.H, X.h
    current = X.remove_redundancy()
    if current.is_empty():
        raise EmptySetError(f"{what}: the constraint set is empty")
    lb, ub = current.bounding_box()
    Ak = np.eye(A.shape[0])
    offset = np.zeros(H0.shape[0])
    for _ in range(max_iter):
        offset = offset + W.support(H0 @ Ak)
        Ak = Ak @ A
        Hj, hj = H0 @ Ak, h0 - offset
        norms = np.linalg.norm(Hj, axis=1)
        tiny = norms <= 1e-14
        if np.any(hj[tiny] < 0):
            raise EmptySetError(f"{what} is empty (the disturbance alone leaves the constraint set)")
        Hj, hj, norms = Hj[~tiny] / norms[~tiny, None], hj[~tiny] / norms[~tiny], norms[~tiny]
        box_sup = np.maximum(Hj * lb, Hj * ub).sum(axis=1)
        candidates = np.flatnonzero(box_sup > hj + tol)
        added_H, added_h = [], []
        for r in candidates:
            res = maximize(Hj[r], current.H, current.h)
            if res.status == "infeasible":
                raise EmptySetError(f"{what} is empty")
            if res.value > hj[r] + tol:
                added_H.append(Hj[r])
                added_h.append(hj[r])
                current = HPolytope(np.vstack([current.H, Hj[r]]), np.append(current.h, hj[r]), normalize=False)
        if not added_H:
            result = current.remove_redundancy()
            if result.is_empty():
                raise EmptySetError(f"{what} is empty")
            return result
        if current.is_empty():
            raise EmptySetError(f"{what} is empty")
    raise NotDeterminedError(f"{what}: no finite determination within {max_iter} iterations")
