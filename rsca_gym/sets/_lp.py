"""Small LP helpers with every status checked.

Two backends: DAQP (dual active-set, ~20 µs for the small dense LPs of the set algorithms)
and scipy's HiGHS (``linprog(method="highs")``, ~1.5-3 ms a call, mostly set-up). The default
``"auto"`` tries DAQP and re-solves with HiGHS whenever DAQP does not report an optimum, so an
infeasible or unbounded verdict always comes from HiGHS. ``use_lp_backend("highs")`` forces
HiGHS everywhere (the tests use it as the independent oracle).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import daqp
import numpy as np
from scipy.optimize import linprog

__all__ = ["EmptySetError", "LPResult", "UnboundedSetError", "get_lp_backend", "maximize", "use_lp_backend"]

_BACKENDS = ("auto", "highs", "daqp")
_backend = "auto"
_DAQP_INF = 1e30


class EmptySetError(ValueError):
    """A set that must be non-empty is empty."""


class UnboundedSetError(ValueError):
    """A set that must be bounded is unbounded (a support value is +inf)."""


class LPResult:
    """Outcome of ``max c^T x s.t. A x <= b``: ``status`` in {"optimal", "infeasible", "unbounded"}."""

    __slots__ = ("status", "value", "x")

    def __init__(self, status: str, value: float, x: np.ndarray | None) -> None:
        self.status = status
        self.value = value
        self.x = x


def get_lp_backend() -> str:
    """The LP backend in use: "auto", "highs" or "daqp"."""
    return _backend


@contextlib.contextmanager
def use_lp_backend(name: str) -> Iterator[None]:
    """Context manager selecting the LP backend ("auto", "highs" or "daqp")."""
    global _backend
    if name not in _BACKENDS:
        raise ValueError(f"unknown LP backend {name!r}; choose one of {_BACKENDS}")
    old, _backend = _backend, name
    try:
        yield
    finally:
        _backend = old


def _maximize_highs(c: np.ndarray, A: np.ndarray, b: np.ndarray, bounds) -> LPResult:
    if bounds is None:
        bounds = [(None, None)] * c.size
    res = linprog(-c, A_ub=A, b_ub=b, bounds=bounds, method="highs")
    if res.status == 0:
        return LPResult("optimal", float(-res.fun), np.asarray(res.x))
    if res.status == 2:
        return LPResult("infeasible", -np.inf, None)
    if res.status == 3:
        return LPResult("unbounded", np.inf, None)
    raise RuntimeError(f"HiGHS LP failed with status {res.status}: {res.message}")


def _maximize_daqp(c: np.ndarray, A: np.ndarray, b: np.ndarray, bounds) -> LPResult | None:
    """DAQP's answer if it reports an optimum, else ``None`` (caller falls back)."""
    n = c.size
    if bounds is None:
        bu, bl = b, np.full(b.size, -_DAQP_INF)
    else:
        lo = np.array([-_DAQP_INF if lb is None else lb for lb, _ in bounds], dtype=float)
        hi = np.array([_DAQP_INF if ub is None else ub for _, ub in bounds], dtype=float)
        bu = np.concatenate([hi, b])
        bl = np.concatenate([lo, np.full(b.size, -_DAQP_INF)])
    sense = np.zeros(bu.size, dtype=np.int32)

    def w(a: np.ndarray) -> np.ndarray:
        return np.require(a, dtype=float, requirements=["C", "W"])

    x, _, flag, _ = daqp.solve(None, w(-c), w(A), w(bu), w(bl), sense)
    if flag != 1 or not np.all(np.isfinite(x)) or x.size != n:
        return None
    return LPResult("optimal", float(c @ x), np.asarray(x))


def maximize(c: np.ndarray, A: np.ndarray, b: np.ndarray, *, bounds: list | None = None) -> LPResult:
    """Solve ``max c^T x s.t. A x <= b`` (variables free unless ``bounds`` is given).

    Returns value ``+inf`` when unbounded and ``-inf`` when infeasible. Raises ``RuntimeError``
    on any other solver outcome, so a numerical failure is never read as an answer.
    """
    c = np.asarray(c, dtype=float)
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    if _backend != "highs":
        res = _maximize_daqp(c, A, b, bounds)
        if res is not None:
            return res
        if _backend == "daqp":
            raise RuntimeError("DAQP did not report an optimum for this LP")
    return _maximize_highs(c, A, b, bounds)
