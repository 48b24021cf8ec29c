"""Zonotopes ``{c + G xi : |xi|_inf <= 1}`` with closed-form support, map and sum."""

from __future__ import annotations

import numpy as np

from ._lp import maximize
from .box import Box
from .polytope import DEFAULT_TOL, _as_directions

__all__ = ["Zonotope"]


class Zonotope:
    """Centre ``c (n,)`` and generators ``G (n, g)``."""

    def __init__(self, c: np.ndarray, G: np.ndarray) -> None:
        c = np.asarray(c, dtype=float).reshape(-1)
        G = np.asarray(G, dtype=float)
        if G.ndim == 1:
            G = G.reshape(-1, 1)
        if G.shape[0] != c.shape[0]:
            raise ValueError(f"G must have {c.shape[0]} rows, got shape {G.shape}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(G))):
            raise ValueError("zonotope centre and generators must be finite")
        self.c, self.G = c, G

    @classmethod
    def from_box(cls, box: Box) -> Zonotope:
        return cls(box.center, np.diag(box.half_widths))

    @property
    def dim(self) -> int:
        return self.c.shape[0]

    @property
    def n_generators(self) -> int:
        return self.G.shape[1]

    def __repr__(self) -> str:
        return f"Zonotope(dim={self.dim}, generators={self.n_generators})"

    def support(self, directions: np.ndarray) -> np.ndarray:
        """Closed form ``c^T d + ||G^T d||_1`` for each row ``d``."""
        C = _as_directions(directions, self.dim)
        return C @ self.c + np.abs(C @ self.G).sum(axis=1)

    def linear_map(self, M: np.ndarray) -> Zonotope:
        """``{M x}`` for any ``M (q, n)``."""
        M = np.asarray(M, dtype=float)
        return Zonotope(M @ self.c, M @ self.G)

    def minkowski_sum(self, other: Zonotope | Box) -> Zonotope:
        if isinstance(other, Box):
            other = Zonotope.from_box(other)
        if other.dim != self.dim:
            raise ValueError(f"dimension mismatch: {self.dim} vs {other.dim}")
        return Zonotope(self.c + other.c, np.hstack([self.G, other.G]))

    def translate(self, v: np.ndarray) -> Zonotope:
        return Zonotope(self.c + np.asarray(v, dtype=float), self.G)

    def bounding_box(self) -> Box:
        r = np.abs(self.G).sum(axis=1)
        return Box(self.c - r, self.c + r)

    def contains(self, x: np.ndarray, tol: float = DEFAULT_TOL) -> bool:
        """LP: ``exists xi, |xi| <= 1 + tol, G xi = x - c`` (as two inequalities per row)."""
        x = np.asarray(x, dtype=float).reshape(self.dim)
        g = self.n_generators
        A = np.vstack([self.G, -self.G])
        b = np.concatenate([x - self.c + tol, -(x - self.c) + tol])
        res = maximize(np.zeros(g), A, b, bounds=[(-1 - tol, 1 + tol)] * g)
        return res.status == "optimal"
