"""Condensed (tube) MPC problems with fixed matrices and per-step vectors.

One class, ``CondensedMPC``, covers the four problems of the paper:

=================  =========  =================  ================  ============
problem            horizon L  initial condition  stage states      terminal
=================  =========  =================  ================  ============
Supervisor TMPC    N          x̂ ∈ x̄_0 ⊕ Z        x̄_0..x̄_{N-1}     x̄_N ∈ X_N
Controller TMPC    N - 1      x_k ∈ x̃_0 ⊕ Z      x̃_0..x̃_{N-2}     x̃_{N-1} ∈ X_N
SCA Supervisor     N          x_0 = x̂ (fixed)    x_1..x_N          none
SCA Controller     N - 1      x_0 = x_k (fixed)  x_1..x_{N-1}      none
=================  =========  =================  ================  ============

Decision vector ``z = [u_0, ..., u_{L-1}, x̄_0]`` (``x̄_0`` only for the tube problems), so the
inputs carry simple bounds. The predicted states are ``x̄ = S z + S_x x_init + T psi`` with
``psi (L, p)`` the known preview. Everything but the right-hand sides and the linear cost is
built once in ``__init__``; ``solve`` fills preallocated vectors.

Each solve is *verified*: the QP is posed with every bound shrunk by ``solver_margin``, and the
returned ``z`` must satisfy the unshrunk constraints exactly in floating point; otherwise the
answer is reported as ``"unverified"`` and must be treated as infeasible.
"""

from __future__ import annotations

import numpy as np

from .model import LinearModel
from .qp import INF, QPBackend, make_backend
from .sets import Box, HPolytope

__all__ = ["CondensedMPC", "MPCSolution"]


class MPCSolution:
    """``status``: "optimal" | "infeasible" | "unverified" | "precheck" | "timeout" | "error:...".

    ``x_bar (L+1, n)`` and ``u_bar (L, m)``: the predicted nominal plan (``None`` unless
    feasible; computed on first access). ``x0``, ``u0``: its first state and input.
    ``solve_time_s``: wall time of the solver call alone.
    """

    __slots__ = ("_mpc", "_p", "_x_bar", "solve_time_s", "status", "z")

    def __init__(self, status: str, solve_time_s: float, z: np.ndarray | None = None, mpc=None, p=None) -> None:
        self.status, self.solve_time_s, self.z = status, solve_time_s, z
        self._mpc, self._p, self._x_bar = mpc, p, None

    @property
    def feasible(self) -> bool:
        return self.status == "optimal"

    @property
    def u_bar(self) -> np.ndarray | None:
        if self.z is None:
            return None
        return self.z[: self._mpc.nu].reshape(self._mpc.L, self._mpc.m)

    @property
    def x_bar(self) -> np.ndarray | None:
        if self.z is None:
            return None
        if self._x_bar is None:
            mpc = self._mpc
            self._x_bar = (mpc._S @ self.z + mpc._Sp @ self._p).reshape(mpc.L + 1, mpc.n)
        return self._x_bar

    @property
    def u0(self) -> np.ndarray:
        return self.z[: self._mpc.m]

    @property
    def x0(self) -> np.ndarray:
        mpc = self._mpc
        if mpc.tube:
            return self.z[mpc.nu :]
        return self._p[: mpc.n]


def _prediction_matrices(model: LinearModel, L: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Su ((L+1)n, Lm)``, ``Sx ((L+1)n, n)``, ``T ((L+1)n, Lp)`` with x_i = A^i x0 + ..."""
    A, B, E = model.A, model.B, model.E
    n, m, p = model.n, model.m, model.p
    Su = np.zeros(((L + 1) * n, L * m))
    Sx = np.zeros(((L + 1) * n, n))
    T = np.zeros(((L + 1) * n, L * p))
    Ai = np.eye(n)
    powers = [Ai]
    for _ in range(L):
        powers.append(powers[-1] @ A)
    for i in range(L + 1):
        Sx[i * n : (i + 1) * n] = powers[i]
        for j in range(i):
            Su[i * n : (i + 1) * n, j * m : (j + 1) * m] = powers[i - 1 - j] @ B
            T[i * n : (i + 1) * n, j * p : (j + 1) * p] = powers[i - 1 - j] @ E
    return Su, Sx, T


class CondensedMPC:
    """A condensed MPC of horizon ``L`` (see the module docstring for the four instances).

    ``initial_set``: Z for a tube problem (``x_init ∈ x̄_0 ⊕ Z``), ``None`` for ``x̄_0 = x_init``.
    ``input_box``: bounds on every ``u_i``. ``terminal_set``: polytope on ``x̄_L`` or ``None``
    (then ``x̄_L`` is a stage state). ``Q``, ``R`` stage weights and ``P`` terminal weight.
    """

    def __init__(
        self,
        model: LinearModel,
        horizon: int,
        Q: np.ndarray,
        R: np.ndarray,
        P: np.ndarray,
        input_box: Box,
        *,
        initial_set: HPolytope | None,
        terminal_set: HPolytope | None,
        solver: str | QPBackend = "daqp",
        solver_margin: float = 1e-9,
    ) -> None:
        n, m, p, L = model.n, model.m, model.p, int(horizon)
        if L < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if input_box.dim != m:
            raise ValueError(f"input box has dimension {input_box.dim}, the model has m = {m}")
        self.model, self.L, self.n, self.m, self.p = model, L, n, m, p
        self.tube = initial_set is not None
        self.margin = float(solver_margin)
        Su, Sx, T = _prediction_matrices(model, L)
        nu = L * m
        nz = nu + (n if self.tube else 0)
        S = np.zeros(((L + 1) * n, nz))
        S[:, :nu] = Su
        if self.tube:
            S[:, nu:] = Sx  # x̄_0 is a decision variable
            Sx_param = np.zeros_like(Sx)
        else:
            Sx_param = Sx
        Qbar = np.zeros(((L + 1) * n, (L + 1) * n))
        for i in range(L):
            Qbar[i * n : (i + 1) * n, i * n : (i + 1) * n] = Q
        Qbar[L * n :, L * n :] = P
        Rbar = np.kron(np.eye(L), np.atleast_2d(R))
        H = 2.0 * (S.T @ Qbar @ S)
        H[:nu, :nu] += 2.0 * Rbar
        H = 0.5 * (H + H.T)
        self._F_x = 2.0 * S.T @ Qbar @ Sx_param  # f = F_x x_init + F_psi psi
        self._F_psi = 2.0 * S.T @ Qbar @ T
        self._S = S

        # stage states: 0..L-1 for a tube problem, 1..L-1 for a nominal one; x̄_L is a stage
        # state when there is no terminal set
        first = 0 if self.tube else 1
        last = L if terminal_set is None else L - 1
        self.stage_indices = np.arange(first, last + 1)
        blocks = []
        lb_raw, ub_raw, offs = [], [], []  # row i: lb_raw_i - off_i(p) <= G_i z <= ub_raw_i - off_i(p)
        Sp = np.hstack([Sx_param, T])  # predicted-state offsets as a map of p = [x_init, psi]
        self._Sp = Sp
        self._rows_init = 0
        if self.tube:
            Z = initial_set
            Gi = np.zeros((Z.n_constraints, nz))
            Gi[:, nu:] = Z.H
            blocks.append(Gi)
            # H_Z x̄_0 >= H_Z x_init - h_Z  <=>  lower = -h_Z - (-H_Z x_init)
            offs.append(np.hstack([-Z.H, np.zeros((Z.n_constraints, L * p))]))
            lb_raw.append(-Z.h)
            ub_raw.append(np.full(Z.n_constraints, INF))
            self._rows_init = Z.n_constraints
        stage_rows = np.concatenate([np.arange(i * n, (i + 1) * n) for i in self.stage_indices])
        blocks.append(S[stage_rows])
        offs.append(Sp[stage_rows])
        lb_raw.append(np.full(stage_rows.size, -INF))  # filled per step
        ub_raw.append(np.full(stage_rows.size, INF))
        self._rows_stage = stage_rows.size
        self._rows_term = 0
        if terminal_set is not None:
            HT = terminal_set.H
            blocks.append(HT @ S[L * n :])
            offs.append(HT @ Sp[L * n :])
            lb_raw.append(np.full(terminal_set.n_constraints, -INF))
            ub_raw.append(terminal_set.h.copy())
            self._rows_term = terminal_set.n_constraints
        G = np.vstack(blocks)
        self.G, self.H, self.nz, self.nu = G, H, nz, nu
        # one matrix maps p to [row offsets of the simple bounds (0), of the rows, and the cost]
        nrow = G.shape[0]
        M = np.zeros((nu + nrow + nz, n + L * p))
        M[nu : nu + nrow] = np.vstack(offs)
        M[nu + nrow :, :n] = self._F_x
        M[nu + nrow :, n:] = self._F_psi
        self._M = M
        self._p = np.zeros(n + L * p)
        # raw bounds in DAQP's layout [simple bounds of u; rows], shrunk by the margin once here
        self._lb_raw = np.concatenate([np.tile(input_box.lb, L), *lb_raw]) + self.margin
        self._ub_raw = np.concatenate([np.tile(input_box.ub, L), *ub_raw]) - self.margin
        self._stage_slice = slice(nu + self._rows_init, nu + self._rows_init + self._rows_stage)
        self._G_ext = np.vstack([np.eye(nu, nz), G])  # for verification of simple bounds and rows
        self._lo = np.empty(nu + nrow)
        self._up = np.empty(nu + nrow)
        self._tmp = np.empty(nu + nrow)
        self._nb_rows = nu + nrow
        self.backend: QPBackend = make_backend(solver) if isinstance(solver, str) else solver
        self.backend.setup(H, G, nu)

    @property
    def n_constraints(self) -> int:
        return self.G.shape[0]

    def solve(
        self, x_init: np.ndarray, stage_lb: np.ndarray, stage_ub: np.ndarray, psi: np.ndarray, *, shrunk: bool = False
    ) -> MPCSolution:
        """Solve from ``x_init (n,)`` with stage bounds ``(len(stage_indices), n)`` and preview ``psi (L, p)``.

        ``stage_lb[j]``, ``stage_ub[j]`` bound the state at stage ``stage_indices[j]`` (±1e30 for
        none). ``shrunk=True`` says the caller already moved them inwards by ``self.margin``
        (saves two vector operations per step). Returns the verified plan or a non-feasible status.
        """
        n = self.n
        p_vec = self._p
        p_vec[:n] = x_init
        p_vec[n:] = psi.reshape(-1)
        mp = self._M @ p_vec
        nr = self._nb_rows
        off_rows, f = mp[:nr], mp[nr:]
        st = self._stage_slice
        self._lb_raw[st] = stage_lb.reshape(-1)
        self._ub_raw[st] = stage_ub.reshape(-1)
        if not shrunk:
            self._lb_raw[st] += self.margin
            self._ub_raw[st] -= self.margin
        lo, up = self._lo, self._up
        np.subtract(self._lb_raw, off_rows, out=lo)
        np.subtract(self._ub_raw, off_rows, out=up)
        res = self.backend.solve(f, lo, up)
        if res.status != "optimal":
            return MPCSolution(res.status, res.solve_time_s)
        z = res.z
        # verification against the unshrunk bounds: G z - lo >= -margin and up - G z >= -margin
        Gz = self._G_ext @ z
        tmp = self._tmp
        np.subtract(Gz, lo, out=tmp)
        ok = tmp.min() >= -self.margin
        np.subtract(up, Gz, out=tmp)
        ok = ok and tmp.min() >= -self.margin
        if not ok:  # also catches NaN/inf in z (comparisons with NaN are False)
            return MPCSolution("unverified", res.solve_time_s)
        return MPCSolution("optimal", res.solve_time_s, z, self, p_vec.copy())
