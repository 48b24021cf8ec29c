"""H-polytopes ``{x : H x <= h}`` with LP-based operations (scipy HiGHS).

No vertex enumeration anywhere: every operation is a support-function or LP computation,
so the cost grows with the number of rows, never with the number of vertices.
"""

from __future__ import annotations

import itertools
from typing import Protocol, runtime_checkable

import numpy as np

from ._lp import EmptySetError, UnboundedSetError, maximize

__all__ = ["DEFAULT_TOL", "ConvexSet", "HPolytope"]

DEFAULT_TOL = 1e-9


@runtime_checkable
class ConvexSet(Protocol):
    """What the set algorithms need of a compact convex set in R^n."""

    @property
    def dim(self) -> int: ...

    def support(self, directions: np.ndarray) -> np.ndarray:
        """Support values ``max_{x in S} c^T x`` for each row ``c`` of ``directions (k, n)``."""
        ...


def _as_directions(directions: np.ndarray, n: int) -> np.ndarray:
    C = np.atleast_2d(np.asarray(directions, dtype=float))
    if C.shape[1] != n:
        raise ValueError(f"directions must have {n} columns, got shape {C.shape}")
    return C


class HPolytope:
    """The polytope ``{x in R^n : H x <= h}``; ``H (k, n)``, ``h (k,)``.

    Rows are normalised to unit Euclidean norm on construction (zero rows with ``h >= 0`` are
    dropped; a zero row with ``h < 0`` makes the set empty and raises ``EmptySetError``).
    """

    def __init__(self, H: np.ndarray, h: np.ndarray, *, normalize: bool = True) -> None:
        H = np.atleast_2d(np.asarray(H, dtype=float))
        h = np.asarray(h, dtype=float).reshape(-1)
        if H.shape[0] != h.shape[0]:
            raise ValueError(f"H has {H.shape[0]} rows but h has {h.shape[0]} entries")
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(h))):
            raise ValueError("H and h must be finite")
        if normalize:
            norms = np.linalg.norm(H, axis=1)
            zero = norms <= 1e-14
            if np.any(h[zero] < 0):
                raise EmptySetError(
                    f"a zero row with negative right-hand side {h[zero].min()} makes the polytope empty"
                )
            H, h, norms = H[~zero], h[~zero], norms[~zero]
            H = H / norms[:, None]
            h = h / norms
        self.H = H
        self.h = h
        self.H.setflags(write=False)
        self.h.setflags(write=False)

    # ------------------------------------------------------------------ basics
    @property
    def dim(self) -> int:
        """Dimension n of the ambient space."""
        return self.H.shape[1]

    @property
    def n_constraints(self) -> int:
        """Number of rows of the H-representation."""
        return self.H.shape[0]

    def __repr__(self) -> str:
        return f"HPolytope(dim={self.dim}, rows={self.n_constraints})"

    def contains(self, x: np.ndarray, tol: float = DEFAULT_TOL) -> bool | np.ndarray:
        """``H x <= h + tol`` for a point ``(n,)`` (bool) or each row of ``(M, n)`` (bool array)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.dim:
            raise ValueError(f"point(s) must have {self.dim} components, got shape {x.shape}")
        viol = x @ self.H.T - self.h
        ok = np.all(viol <= tol, axis=-1)
        return bool(ok) if x.ndim == 1 else ok

    def max_violation(self, x: np.ndarray) -> float:
        """``max_i (H x - h)_i`` for a point ``(n,)``: <= 0 inside."""
        return float(np.max(self.H @ np.asarray(x, dtype=float) - self.h))

    def support(self, directions: np.ndarray) -> np.ndarray:
        """Support values by LP; raises ``EmptySetError`` / returns ``inf`` if unbounded.

        A direction far from unit length is solved as the unit one and scaled back (``h(c) = |c|
        h(c / |c|)``): the solvers' tolerances are absolute, so a direction of norm 1e-8 would
        otherwise make every vertex look optimal."""
        C = _as_directions(directions, self.dim)
        out = np.empty(C.shape[0])
        for i, c in enumerate(C):
            norm = float(np.linalg.norm(c))
            if norm == 0.0:
                if self.is_empty():
                    raise EmptySetError("support function of an empty polytope")
                out[i] = 0.0
                continue
            scale = 1.0 if 0.5 <= norm <= 2.0 else norm  # (unit-like directions keep their bits)
            res = maximize(c / scale, self.H, self.h)
            if res.status == "infeasible":
                raise EmptySetError("support function of an empty polytope")
            out[i] = scale * res.value
        return out

    # ---------------------------------------------------------- set operations
    def translate(self, v: np.ndarray) -> HPolytope:
        """``{x + v : x in P}``."""
        v = np.asarray(v, dtype=float).reshape(self.dim)
        return HPolytope(self.H, self.h + self.H @ v, normalize=False)

    def linear_map(self, M: np.ndarray) -> HPolytope:
        """Image ``{M x : x in P}`` for an invertible square ``M (n, n)``.

        The image under a singular or non-square map is not closed-form in H-representation
        (it needs a projection); this raises ``ValueError`` for such ``M``.
        """
        M = np.asarray(M, dtype=float)
        if M.shape != (self.dim, self.dim):
            raise ValueError(f"linear_map needs a square ({self.dim}, {self.dim}) matrix, got {M.shape}")
        if np.linalg.cond(M) > 1e12:
            raise ValueError("linear_map needs an invertible matrix (condition number > 1e12)")
        return HPolytope(self.H @ np.linalg.inv(M), self.h)

    def preimage(self, M: np.ndarray) -> HPolytope:
        """``{x : M x in P}`` for any ``M (n, q)``: rows ``H M``."""
        M = np.asarray(M, dtype=float)
        if M.shape[0] != self.dim:
            raise ValueError(f"preimage needs a matrix with {self.dim} rows, got {M.shape}")
        return HPolytope(self.H @ M, self.h)

    def intersect(self, other: HPolytope) -> HPolytope:
        """``P ∩ Q`` (rows stacked; call ``remove_redundancy`` to prune)."""
        if other.dim != self.dim:
            raise ValueError(f"dimension mismatch: {self.dim} vs {other.dim}")
        return HPolytope(np.vstack([self.H, other.H]), np.concatenate([self.h, other.h]), normalize=False)

    def pontryagin_difference(self, other: ConvexSet) -> HPolytope:
        """``P ⊖ S = {x : x + s in P for all s in S}``: rows ``H``, offsets ``h - h_S(H)``."""
        if other.dim != self.dim:
            raise ValueError(f"dimension mismatch: {self.dim} vs {other.dim}")
        return HPolytope(self.H, self.h - other.support(self.H), normalize=False)

    # ---------------------------------------------------------------- queries
    def chebyshev(self) -> tuple[np.ndarray, float]:
        """Centre and radius of the largest inscribed ball; radius < 0 means empty."""
        norms = np.linalg.norm(self.H, axis=1)
        A = np.hstack([self.H, norms[:, None]])
        c = np.zeros(self.dim + 1)
        c[-1] = 1.0
        bounds = [(None, None)] * self.dim + [(None, 1e6)]
        res = maximize(c, A, self.h, bounds=bounds)
        if res.status != "optimal":
            return np.full(self.dim, np.nan), -np.inf
        x = res.x
        assert x is not None  # optimal
        return x[:-1], float(x[-1])

    def is_empty(self, tol: float = 0.0) -> bool:
        """No point satisfies ``H x <= h + tol`` (LP feasibility)."""
        res = maximize(np.zeros(self.dim), self.H, self.h + tol)
        return res.status == "infeasible"

    def is_bounded(self) -> bool:
        """Finite support in all ``±e_i`` directions (raises ``EmptySetError`` if empty)."""
        I = np.eye(self.dim)
        return bool(np.all(np.isfinite(self.support(np.vstack([I, -I])))))

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Tightest box ``(lb, ub)``; raises ``UnboundedSetError`` if unbounded."""
        I = np.eye(self.dim)
        s = self.support(np.vstack([I, -I]))
        if not np.all(np.isfinite(s)):
            raise UnboundedSetError("polytope is unbounded")
        return -s[self.dim :], s[: self.dim]

    def vertices(self, tol: float = 1e-9) -> np.ndarray:
        """The vertices ``(V, n)`` of a bounded polytope of dimension ``n <= 3``: every point where
        ``n`` rows meet with a nonsingular system and the others hold within ``tol`` (duplicates
        merged). ``ValueError`` for ``n > 3`` (the enumeration is exhaustive) or an unbounded set."""
        n = self.dim
        if n > 3:
            raise ValueError(f"vertices() enumerates row combinations: dimension {n} > 3 is not supported")
        if not self.is_bounded():
            raise UnboundedSetError("an unbounded polytope has no vertex description")
        found = []
        for rows in itertools.combinations(range(self.H.shape[0]), n):
            M = self.H[list(rows)]
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            x = np.linalg.solve(M, self.h[list(rows)])
            if np.all(self.H @ x <= self.h + tol):
                found.append(x)
        if not found:
            raise EmptySetError("the polytope is empty: no vertex")
        V = np.array(found)
        keep = [0]
        for i in range(1, len(V)):  # merge vertices met by several row combinations
            if np.min(np.max(np.abs(V[keep] - V[i]), axis=1)) > 1e-12 * (1.0 + np.max(np.abs(V[i]))):
                keep.append(i)
        return V[keep]

    def remove_redundancy(self, tol: float = 1e-9, box: tuple[np.ndarray, np.ndarray] | None = None) -> HPolytope:
        """Drop rows implied by the others (one LP per row; exact up to ``tol``).

        ``box`` is an optional known bounding box used as a free pre-filter: a row whose right-hand
        side exceeds its support over the box is redundant without an LP.
        """
        keep = np.ones(self.n_constraints, dtype=bool)
        H, h = self.H, self.h
        # duplicates first (rows are unit-norm): keep the tightest of parallel equal rows
        order = np.lexsort((h, *tuple(np.round(H[:, j], 12) for j in range(self.dim - 1, -1, -1))))
        for a, b in itertools.pairwise(order):
            if np.allclose(H[a], H[b], atol=1e-12, rtol=0.0):
                keep[b] = False  # h[a] <= h[b] by the sort
        if box is not None:
            lb, ub = box
            box_support = np.maximum(H * lb, H * ub).sum(axis=1)
            keep &= ~(box_support <= h - tol)
        for i in np.flatnonzero(keep):
            keep[i] = False
            Hi, hi = H[keep], h[keep]
            A = np.vstack([Hi, H[i]])
            b = np.concatenate([hi, [h[i] + 1.0]])
            res = maximize(H[i], A, b)
            if res.status == "infeasible":
                raise EmptySetError("polytope is empty")
            keep[i] = not (res.value <= h[i] + tol)
        return HPolytope(H[keep], h[keep], normalize=False)

    def require_nonempty(self, what: str = "polytope") -> HPolytope:
        """Return self, or raise ``EmptySetError`` naming ``what`` if empty."""
        if self.is_empty():
            raise EmptySetError(f"{what} is empty")
        return self
