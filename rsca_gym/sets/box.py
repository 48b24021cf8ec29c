"""Axis-aligned boxes ``{x : lb <= x <= ub}`` with closed-form operations."""

from __future__ import annotations

import numpy as np

from ._lp import EmptySetError
from .polytope import DEFAULT_TOL, HPolytope, _as_directions

__all__ = ["Box"]


class Box:
    """The box ``{x in R^n : lb <= x <= ub}``; ``lb``, ``ub`` shape ``(n,)``, finite."""

    def __init__(self, lb: np.ndarray, ub: np.ndarray) -> None:
        lb = np.asarray(lb, dtype=float).reshape(-1)
        ub = np.asarray(ub, dtype=float).reshape(-1)
        if lb.shape != ub.shape:
            raise ValueError(f"lb and ub must have the same shape, got {lb.shape} and {ub.shape}")
        if not (np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))):
            raise ValueError(f"box bounds must be finite, got lb={lb}, ub={ub}")
        if np.any(lb > ub):
            i = int(np.argmax(lb > ub))
            raise EmptySetError(f"empty box: lb[{i}]={lb[i]} > ub[{i}]={ub[i]}")
        self.lb, self.ub = lb, ub
        self.lb.setflags(write=False)
        self.ub.setflags(write=False)

    @classmethod
    def symmetric(cls, half_widths: np.ndarray | float, n: int | None = None) -> Box:
        """The box ``|x_i| <= r_i``; a scalar ``r`` needs ``n``."""
        r = np.asarray(half_widths, dtype=float)
        if r.ndim == 0:
            if n is None:
                raise ValueError("a scalar half-width needs the dimension n")
            r = np.full(n, float(r))
        if np.any(r < 0):
            raise ValueError(f"half-widths must be >= 0, got {r}")
        return cls(-r, r)

    @property
    def dim(self) -> int:
        return self.lb.shape[0]

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lb + self.ub)

    @property
    def half_widths(self) -> np.ndarray:
        return 0.5 * (self.ub - self.lb)

    def __repr__(self) -> str:
        return f"Box(lb={self.lb}, ub={self.ub})"

    def contains(self, x: np.ndarray, tol: float = DEFAULT_TOL) -> bool | np.ndarray:
        """Membership of a point ``(n,)`` or each row of ``(M, n)``, with tolerance ``tol``."""
        x = np.asarray(x, dtype=float)
        ok = np.all((x >= self.lb - tol) & (x <= self.ub + tol), axis=-1)
        return bool(ok) if x.ndim == 1 else ok

    def support(self, directions: np.ndarray) -> np.ndarray:
        """Closed form ``sum_i max(c_i lb_i, c_i ub_i)``."""
        C = _as_directions(directions, self.dim)
        return np.maximum(C * self.lb, C * self.ub).sum(axis=1)

    def vertices(self) -> np.ndarray:
        """All ``2^n`` vertices ``(2^n, n)`` (for small n: tests and worst-case sampling)."""
        if self.dim > 16:
            raise ValueError(f"refusing to enumerate 2^{self.dim} vertices")
        signs = ((np.arange(2**self.dim)[:, None] >> np.arange(self.dim)) & 1).astype(bool)
        return np.where(signs, self.ub, self.lb)

    def to_hpolytope(self) -> HPolytope:
        I = np.eye(self.dim)
        return HPolytope(np.vstack([I, -I]), np.concatenate([self.ub, -self.lb]), normalize=False)

    def pontryagin_difference(self, other) -> Box:
        """``self ⊖ S`` for any set with a support function (closed form: a box again)."""
        I = np.eye(self.dim)
        s = other.support(np.vstack([I, -I]))
        return Box(self.lb + s[self.dim :], self.ub - s[: self.dim])

    def minkowski_sum(self, other: Box) -> Box:
        return Box(self.lb + other.lb, self.ub + other.ub)

    def contains_origin(self) -> bool:
        return bool(np.all(self.lb <= 0) and np.all(self.ub >= 0))
