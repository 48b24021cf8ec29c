"""Reference paths: a terminal condition that follows the road instead of one fixed band (issue 24).

A fixed terminal set X_N^j must lie in ``X_τ ⊖ Z`` for *every* later step τ, so one narrow place
anywhere beyond the horizon (a slalom's next gate) excludes every band at a fixed lateral
position, even where the road is easy to drive. A reference path removes that: at reset the
filter plans, per alternative, one nominal trajectory over the whole (padded) episode,

    r_{t+1} = A r_t + B v_t + E psi_t,    r_t ⊕ Ω ⊆ X_t ⊖ Z,    v_t ⊕ K Ω ⊆ U ⊖ KZ ⊖ KD,

with the checks between samples of every state ``r_t ⊕ Ω`` under ``v_t + K (x - r_t)``
(``between.py``) posed as constraints. The padded schedule covers every plan end and candidate
step of the episode (its last certify plans up to step T + N), which is all the proofs use; the
path is not asked to end at rest (PIQP misjudged such long problems as infeasible where Clarabel
found them feasible). Ω is a positively invariant set of ``A_K`` around 0 (``path_shape``). A plan may then
end in the terminal condition ``x̄_L ∈ r_{t_L} ⊕ Ω`` (the terminal name ``PATH``), a polytope that
moves with the plan's end step, admissible at every step of its alternative.

Why the proofs hold with it (exact arithmetic; every candidate step is still verified at run time):

- Corollary: unchanged (it uses only the plan's first stage and Z).
- Theorem: the candidate is the plan shifted, and past its end the tracking law
  ``ū = v_t + K (x̄ - r_t)``: with ``q = x̄ - r_t``, ``q+ = A_K q`` (the path absorbs the
  preview exactly, so no bound Ψ is needed), hence ``q`` stays in Ω, the state ``x̄ = r_t + q`` in
  ``r_t ⊕ Ω ⊆ X_t ⊖ Z`` and the input in ``v_t ⊕ KΩ ⊆ U ⊖ KZ ⊖ KD``; between samples the posed
  rows hold for every q in Ω (support functions of Ω).
- Refreshed schedules (traffic) keep their labels and only grow, so a path planned at reset
  stays inside its alternative at every step (the subset property of ``obstacles.py``); a
  preview that changes invalidates the paths (they are dropped, never used stale).
- Hand-back: a certified step stores a fresh Supervisor plan ending in a path or a fixed set,
  the situation of normal operation.

Floating point: the path is solved by a sparse QP (PIQP) posed ``PATH_MARGIN`` inside every
constraint, then *rolled out* exactly (``r_{t+1} = A r_t + B v_t + E psi_t`` with
``v_t = v*_t + K (r_t - r*_t)``, so the QP's equality tolerance cannot accumulate) and verified
row by row with ``2 ARITHMETIC_MARGIN`` to spare. A path that fails is not used.

A refusal then means "no safe path exists for the tube" in that alternative: ``blocked_step``
finds, by bisection over the prefix length, the first step at which no path exists.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .model import LinearModel
from .mpc import ARITHMETIC_MARGIN
from .sets import HPolytope

__all__ = ["PATH", "PATH_MARGIN", "PathShape", "ReferencePath", "blocked_step", "path_shape", "plan_path"]

PATH = "path"  # the terminal name of an alternative's reference path
PATH_MARGIN = 1e-6  # how far inside every constraint the path QP is posed (state and input units)
PATH_STATE_SHARE = 0.015  # Ω's bounding box within this share of X's half-widths (0.11 m of e_y's ±7.1 m)


@dataclass(frozen=True)
class PathShape:
    """Ω (n-dim polytope around 0, PI for ``A_K``), its bounding box ``lb, ub (n,)`` and the range
    ``k_lb, k_ub (m,)`` of ``K q`` over it."""

    Omega: HPolytope
    lb: np.ndarray
    ub: np.ndarray
    k_lb: np.ndarray
    k_ub: np.ndarray

    _memo: dict = field(default_factory=dict, compare=False, repr=False)

    def support(self, V: np.ndarray) -> np.ndarray:
        """``h_Ω(v)`` per row of ``V (k, n)``, padded outwards by the LP's tolerance (memoised)."""
        key = V.tobytes()
        got = self._memo.get(key)
        if got is None:
            got = self._memo[key] = self.Omega.support(V) + 1e-9 * (1.0 + np.abs(V).sum(axis=1))
        return got


_SHAPES: dict[str, PathShape] = {}


def path_shape(design) -> PathShape:
    """Ω of ``design``: the tube Z scaled by ``α`` so that its bounding box lies within
    ``PATH_STATE_SHARE`` of X's half-widths. Z is robust positively invariant (``A_K Z ⊕ D ⊆ Z``,
    checked by ``verify_design``), so ``A_K (αZ) ⊆ α (Z ⊖ D)``: αZ is positively invariant with
    ``αD`` to spare. Ω is how far a plan may end from the path: a larger one gives the agent more
    room, a smaller one fits narrower corridors. Memoised by the design's fingerprint."""
    key = design.fingerprint
    got = _SHAPES.get(key)
    if got is None:
        Z, zb, K = design.Z, design.Z_box, design.K
        alpha = float(np.min(PATH_STATE_SHARE * design.X.half_widths / np.maximum(zb.ub - zb.lb, 1e-300) * 2.0))
        Omega = HPolytope(Z.H, alpha * Z.h, normalize=False)
        pad = 1e-9 * (1.0 + np.abs(zb.lb) + np.abs(zb.ub))
        k_hi = alpha * Z.support(K) + 1e-9
        k_lo = -alpha * Z.support(-K) - 1e-9
        got = _SHAPES[key] = PathShape(Omega, alpha * zb.lb - pad, alpha * zb.ub + pad, k_lo, k_hi)
    return got


@dataclass(frozen=True)
class ReferencePath:
    """A verified path: states ``r (T, n)`` and inputs ``v (T, m)`` by absolute step, and the
    preview ``psi (T, p)`` it was planned with (the filter's read-only padded array itself: a path
    is valid only while the filter binds that very array, ``binding.py``)."""

    r: np.ndarray
    v: np.ndarray
    psi: np.ndarray


@dataclass
class PathProblem:
    """What one alternative's path must satisfy, by absolute step ``t = 0..T-1`` (SI units).

    ``lb, ub (T, n)``: X_t ⊖ Z (room between samples included); ``u_lb, u_ub (m,)``: U ⊖ KZ ⊖ KD;
    ``psi (T, p)``; ``between``: ``(chk, lo (T,), hi (T,))`` of ``between.py`` or ``None``.
    """

    model: LinearModel
    K: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    shape: PathShape
    lb: np.ndarray
    ub: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    psi: np.ndarray
    between: tuple | None = None
    x0: np.ndarray | None = None  # the path starts here (the state at reset), if given

    def bounds(self, margin: float) -> tuple[np.ndarray, ...]:
        """``(r_lb, r_ub, v_lb, v_ub)``: the box each r_t and v_t must lie in, ``margin`` inside."""
        s = self.shape
        r_lb = self.lb - s.lb + margin
        r_ub = self.ub - s.ub - margin
        v_lb = self.u_lb - s.k_lb + margin
        v_ub = self.u_ub - s.k_ub - margin
        return r_lb, r_ub, v_lb, v_ub

    _rows: dict = field(default_factory=dict, compare=False, repr=False)

    def between_rows(self, margin: float):
        """``(Cx, Cu, lo (T, J), hi (T, J))``: per step the rows ``Cx r_t + Cu v_t`` and their bounds
        (the preview's share moved to the bounds); ``None`` without between-sample checks."""
        if self.between is None:
            return None
        got = self._rows.get(margin)
        if got is None:
            got = self._rows[margin] = self._between_rows(margin)
        return got

    def _between_rows(self, margin: float):
        assert self.between is not None
        chk, blo, bhi = self.between
        mo = chk.motion
        n, m = self.K.shape[1], self.K.shape[0]
        Cx, Cu, Cp = mo.C[:, :n], mo.C[:, n : n + m], mo.C[:, n + m :]
        V = Cx + Cu @ self.K
        up = chk.up_z + self.shape.support(V) + margin
        down = chk.down_z + self.shape.support(-V) + margin
        pv = self.psi @ Cp.T  # (T, J)
        hi = bhi[:, None] - up[None, :] - pv
        lo = blo[:, None] + down[None, :] - pv
        return Cx, Cu, lo, hi


def _finite(a: np.ndarray, sign: float) -> np.ndarray:
    """``a`` with entries beyond ±1e29 (the solvers' "none") as ±inf."""
    out = a.astype(float, copy=True)
    out[np.abs(out) >= 1e29] = sign * np.inf
    return out


_STRUCTURE: dict[tuple, tuple] = {}  # the QP's fixed matrices per (model, weights, length)


def _structure(prob: PathProblem, T: int, anchored: bool):
    """``(P, Qbar, Aeq)`` of the path QP over T steps (cached: only the vectors change per episode)."""
    A, B = prob.model.A, prob.model.B
    key = (A.tobytes(), B.tobytes(), prob.Q.tobytes(), prob.R.tobytes(), T, anchored)
    got = _STRUCTURE.get(key)
    if got is None:
        n, m = B.shape
        Qbar = sp.kron(sp.eye(T), 2.0 * prob.Q, format="csr")
        P = sp.block_diag([Qbar, sp.kron(sp.eye(T), 2.0 * prob.R)], format="csc")
        # dynamics: r_{t+1} - A r_t - B v_t = E psi_t
        Aeq = sp.hstack(
            [sp.kron(sp.eye(T - 1, T, k=1), sp.eye(n)) - sp.kron(sp.eye(T - 1, T), A), -sp.kron(sp.eye(T - 1, T), B)]
        )
        if anchored:  # r_0 = x0
            Aeq = sp.vstack([Aeq, sp.hstack([sp.eye(n, T * n), sp.csr_matrix((n, T * m))])])
        got = _STRUCTURE[key] = (P, Qbar, sp.csc_matrix(Aeq))
        if len(_STRUCTURE) > 64:
            _STRUCTURE.pop(next(iter(_STRUCTURE)))
    return got


def _solve(prob: PathProblem, T: int, rows_at: np.ndarray):
    """The path QP over steps 0..T-1 with the between-sample rows of the steps ``rows_at`` only
    (sparse, PIQP): ``(r*, v*)`` or ``None`` if infeasible (then so is every superset of rows)."""
    import piqp

    E = prob.model.E
    n, m = prob.model.B.shape
    r_lb, r_ub, v_lb, v_ub = prob.bounds(PATH_MARGIN)
    r_lb, r_ub = r_lb[:T], r_ub[:T]
    if np.any(r_lb > r_ub) or np.any(v_lb > v_ub):
        return None
    x_l = np.concatenate([_finite(r_lb, -1).reshape(-1), np.tile(_finite(v_lb, -1), T)])
    x_u = np.concatenate([_finite(r_ub, 1).reshape(-1), np.tile(_finite(v_ub, 1), T)])
    P, Qbar, Aeq = _structure(prob, T, prob.x0 is not None)
    # cost: (r - c)' Q (r - c) + v' R v, c the middle of r's box where it is finite (else 0)
    lo_r, hi_r = x_l[: T * n], x_u[: T * n]
    mid = np.where(np.isfinite(lo_r) & np.isfinite(hi_r), 0.5 * (lo_r + hi_r), 0.0)
    c = np.concatenate([-(Qbar @ mid), np.zeros(T * m)])
    beq = (prob.psi[: T - 1] @ E.T).reshape(-1)
    if prob.x0 is not None:
        beq = np.concatenate([beq, prob.x0])
    G = h_l = h_u = None
    rows = prob.between_rows(PATH_MARGIN)
    if rows is not None and rows_at.size:
        Cx, Cu, lo, hi = rows
        sel = sp.csr_matrix((np.ones(rows_at.size), (np.arange(rows_at.size), rows_at)), shape=(rows_at.size, T))
        G = sp.hstack([sp.kron(sel, Cx), sp.kron(sel, Cu)], format="csc")
        h_l = _finite(lo[rows_at].reshape(-1), -1)
        h_u = _finite(hi[rows_at].reshape(-1), 1)
        if np.any(h_l > h_u):
            return None
    solver = piqp.SparseSolver()
    solver.settings.verbose = False
    solver.settings.eps_abs = 1e-9
    solver.settings.eps_rel = 1e-10
    solver.setup(P, c, Aeq, beq, G, h_l, h_u, x_l, x_u)
    status = solver.solve()
    # PIQP misjudges some long problems as infeasible: then HiGHS decides (an LP, no cost)
    y = np.asarray(solver.result.x) if status == piqp.PIQP_SOLVED else _feasible_point(Aeq, beq, G, h_l, h_u, x_l, x_u)
    if y is None:
        return None
    return y[: T * n].reshape(T, n), y[T * n :].reshape(T, m)


def _feasible_point(Aeq, beq, G, h_l, h_u, x_l, x_u) -> np.ndarray | None:
    """A point of the path QP's feasible set by HiGHS's LP (its tolerance, 1e-7, is below
    ``PATH_MARGIN``, so the verified rollout keeps every margin), or ``None`` if it is empty."""
    from scipy.optimize import linprog

    A_ub = b_ub = None
    if G is not None:
        A_ub = sp.vstack([G, -G], format="csr")
        b_ub = np.concatenate([h_u, -h_l])
        keep = np.isfinite(b_ub)
        A_ub, b_ub = A_ub[keep], b_ub[keep]
    bounds = np.column_stack([np.where(np.isfinite(x_l), x_l, -np.inf), np.where(np.isfinite(x_u), x_u, np.inf)])
    res = linprog(np.zeros(Aeq.shape[1]), A_ub=A_ub, b_ub=b_ub, A_eq=Aeq, b_eq=beq, bounds=bounds, method="highs")
    return np.asarray(res.x) if res.status == 0 and res.x is not None else None


def _rollout(prob: PathProblem, r_star: np.ndarray, v_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact path near the QP's: ``v_t = v*_t + K (r_t - r*_t)``, ``r_{t+1} = A r_t + B v_t + E psi_t``."""
    A, B, E, K = prob.model.A, prob.model.B, prob.model.E, prob.K
    T = r_star.shape[0]
    r, v = np.empty_like(r_star), np.empty_like(v_star)
    r[0] = r_star[0] if prob.x0 is None else prob.x0
    Epsi = prob.psi[:T] @ E.T
    for t in range(T):
        v[t] = v_star[t] + K @ (r[t] - r_star[t])
        if t + 1 < T:
            r[t + 1] = A @ r[t] + B @ v[t] + Epsi[t]
    return r, v


def _bad_steps(prob: PathProblem, r: np.ndarray, v: np.ndarray, margin: float) -> np.ndarray:
    """The steps whose between-sample rows fail by ``margin`` (NaN fails)."""
    rows = prob.between_rows(margin)
    if rows is None:
        return np.zeros(0, dtype=int)
    Cx, Cu, lo, hi = rows
    T = r.shape[0]
    y = r @ Cx.T + v @ Cu.T
    ok = (y >= lo[:T]) & (y <= hi[:T])
    return np.flatnonzero(~ok.all(axis=1))


def _in_boxes(prob: PathProblem, r: np.ndarray, v: np.ndarray) -> bool:
    """Every r_t and v_t inside its box with ``2 ARITHMETIC_MARGIN`` to spare (NaN fails); the rows
    between samples are checked by ``_bad_steps``."""
    r_lb, r_ub, v_lb, v_ub = prob.bounds(2.0 * ARITHMETIC_MARGIN)
    T = r.shape[0]
    return bool(np.all(r >= r_lb[:T]) and np.all(r <= r_ub[:T]) and np.all(v >= v_lb) and np.all(v <= v_ub))


def _path(prob: PathProblem, T: int) -> tuple[np.ndarray, np.ndarray] | None:
    """A rolled-out path over steps 0..T-1 that every constraint verifies with ``2 ARITHMETIC_MARGIN``
    to spare, or ``None``. The between-sample rows are added where the last answer breaks them
    (constraint generation: a central path rarely touches them), and the last round poses them
    all; the boxes are posed in every round, so a rollout outside them ends the search."""
    rows_at = np.zeros(0, dtype=int)
    for rnd in range(_ROUNDS + 1):
        got = _solve(prob, T, rows_at)
        if got is None:
            return None  # infeasible with a subset of the rows: infeasible with all of them
        r, v = _rollout(prob, *got)
        bad = _bad_steps(prob, r, v, 2.0 * ARITHMETIC_MARGIN)
        if bad.size == 0:
            return (r, v) if _in_boxes(prob, r, v) else None
        if rnd == _ROUNDS - 1:
            rows_at = np.arange(T)
        else:  # the failing steps and their neighbours
            near = (bad[:, None] + np.arange(-2, 3)[None, :]).reshape(-1)
            rows_at = np.union1d(rows_at, near[(near >= 0) & (near < T)])
    return None


_ROUNDS = 3  # rounds of constraint generation before all between-sample rows are posed


def plan_path(prob: PathProblem) -> ReferencePath | None:
    """The alternative's verified reference path over all its steps, or ``None`` if none exists."""
    got = _path(prob, prob.lb.shape[0])
    if got is None:
        return None
    r, v = got
    for a in (r, v):
        a.setflags(write=False)
    return ReferencePath(r, v, prob.psi)


def blocked_step(prob: PathProblem) -> int:
    """The first step ``t`` such that no path satisfies the constraints of steps 0..t (bisection
    over the prefix length with ``plan_path``'s own test; feasibility only shrinks as steps are added)."""
    T = prob.lb.shape[0]
    if _path(prob, 1) is None:
        return 0
    lo, hi = 1, T  # a prefix of lo steps has a path, one of hi steps has none (the caller found none)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _path(prob, mid) is None:
            hi = mid
        else:
            lo = mid
    return hi - 1
