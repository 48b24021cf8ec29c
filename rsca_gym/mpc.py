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
built once in ``__init__``; ``solve`` fills preallocated vectors. ``stages = (first, count)``
picks which predicted states carry the per-step state constraints (the literal SCA Controller
constrains x_1..x_{L-1} and leaves x_L free).

Each solve is *verified*: the QP is posed with every bound shrunk by ``solver_margin`` (2e-9),
and the returned ``z`` must satisfy every constraint with at least ``ARITHMETIC_MARGIN`` (1e-9)
to spare, computed in floating point; otherwise the answer is reported as ``"unverified"`` and
must be treated as infeasible.

The margin chain, with numbers. A verified plan satisfies every raw constraint with at least
``ARITHMETIC_MARGIN`` = 1e-9 to spare; the next QP is posed ``SOLVER_MARGIN`` = 2e-9 inside the
same constraints. So the Theorem's candidate (the plan shifted; the same states and inputs at the
same absolute steps, under a schedule that only grows) can lie up to 1e-9 outside the *posed*
feasible set, ten times DAQP's primal tolerance (1e-10): no finite pair of margins closes that
gap, because every posed margin must exceed the verified one (an answer on an active constraint
has slack = posed margin - solver tolerance, and must still pass verification). The chain is
closed instead by not needing the QP: the filter keeps the candidate itself (``plan_book.py``),
re-verifies it at ``ARITHMETIC_MARGIN`` against the current schedule, and applies it whenever the
Controller's QP is infeasible, unverified, raises or times out. Recursive feasibility is then a
property of the candidate, which exists at every step (the Theorem), not of the QP; the QP only
improves on it.

``ARITHMETIC_MARGIN`` is the inward margin that makes the guarantees hold in floating point, not
only in exact arithmetic: a plant that sums ``A x + B u + E psi + d`` in another order than the
shield, the rounding of the condensed predictions and of the backup feedback, and the LP
tolerance of the tube's bounding box each move a state by far less than it. Bounded in the tests
(``tests/test_margins.py``): the rounding of one plant step and of the shield's x̂ over
X x U x Psi x D is below 1e-13 for the paper's designs (a priori bound ``2 gamma_8 sum |terms|``),
the LP error of Z's bounding box below 1e-13 (against HiGHS); a boundary-riding input without
the margin lands one ulp (1.8e-15 m/s) outside X. The Supervisor's
pre-check uses the same margin (``x̂ ∈ (X ⊖ D)`` shrunk by it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .model import LinearModel
from .qp import INF, QPBackend, make_backend
from .sets import Box, HPolytope

__all__ = ["ARITHMETIC_MARGIN", "CondensedMPC", "MPCSolution"]

ARITHMETIC_MARGIN = 1e-9  # inward margin (state and input units) of every verified constraint
SOLVER_MARGIN = 2e-9  # how far inside the constraints the QP is posed (> ARITHMETIC_MARGIN)


class MPCSolution:
    """``status``: "optimal" | "infeasible" | "unverified" | "precheck" | "timeout" | "error:...".

    ``x_bar (L+1, n)`` and ``u_bar (L, m)``: the predicted nominal plan (``None`` unless
    feasible; computed on first access). ``x0``, ``u0``: its first state and input.
    ``solve_time_s``: wall time of the solver call alone.
    """

    __slots__ = ("_mpc", "_psi", "_x_bar", "_x_init", "solve_time_s", "status", "z")

    def __init__(
        self, status: str, solve_time_s: float, z: np.ndarray | None = None, mpc=None, x_init=None, psi=None
    ) -> None:
        self.status, self.solve_time_s = status, solve_time_s
        self.z: Any = z  # (nz,) read-only, or None unless feasible
        for a in (x_init, psi):
            if a is not None and a.flags.writeable:
                a.setflags(write=False)  # owned copies, shared read-only with the Decision
        self._mpc: Any = mpc
        self._x_init: Any = x_init
        self._psi: Any = psi
        self._x_bar: Any = None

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
            off = mpc._Sp[:, : mpc.n] @ self._x_init + mpc._Sp[:, mpc.n :] @ self._psi
            self._x_bar = (mpc._S @ self.z + off).reshape(mpc.L + 1, mpc.n)
            self._x_bar.setflags(write=False)
        return self._x_bar

    @property
    def u0(self) -> np.ndarray:
        return self.z[: self._mpc.m]

    @property
    def x0(self) -> np.ndarray:
        mpc = self._mpc
        if mpc.tube:
            return self.z[mpc.nu :]
        return self._x_init


_PREDICTIONS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # per (A, B, E, L), this process
_PREDICTIONS_MAX = 256


def _prediction_matrices(model: LinearModel, L: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Su ((L+1)n, Lm)``, ``Sx ((L+1)n, n)``, ``T ((L+1)n, Lp)`` with x_i = A^i x0 + ...

    Memoised by the exact bytes and shapes of A, B, E and by L (every filter of a design builds
    the same ones; an evaluation builds thousands of filters over a few dozen designs), read-only."""
    A, B, E = (np.ascontiguousarray(a, dtype=float) for a in (model.A, model.B, model.E))
    key = (*((a.shape, a.tobytes()) for a in (A, B, E)), int(L))
    got = _PREDICTIONS.get(key)
    if got is None:
        got = _compute_predictions(A, B, E, int(L))
        for a in got:
            a.setflags(write=False)
        if len(_PREDICTIONS) >= _PREDICTIONS_MAX:
            _PREDICTIONS.pop(next(iter(_PREDICTIONS)))  # the oldest entry
        _PREDICTIONS[key] = got
    return got


def _compute_predictions(
    A: np.ndarray, B: np.ndarray, E: np.ndarray, L: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n, m, p = A.shape[0], B.shape[1], E.shape[1]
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
        stages: tuple[int, int] | None = None,
        solver: str | QPBackend = "daqp",
        solver_margin: float = SOLVER_MARGIN,
        verify_margin: float = ARITHMETIC_MARGIN,
    ) -> None:
        n, m, p, L = model.n, model.m, model.p, int(horizon)
        if L < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if input_box.dim != m:
            raise ValueError(f"input box has dimension {input_box.dim}, the model has m = {m}")
        self.model, self.L, self.n, self.m, self.p = model, L, n, m, p
        self.tube = initial_set is not None
        self.margin = float(solver_margin)
        self.verify_margin = float(verify_margin)
        if not 0.0 <= self.verify_margin < self.margin:
            raise ValueError(
                f"verify_margin must be in [0, solver_margin), got {verify_margin!r} with solver_margin {solver_margin!r}"
            )
        self._slack_min = self.verify_margin - self.margin  # verified: G z inside the raw bounds by verify_margin
        nu, nz, H, Sx_param, T = self._build_cost(Q, R, P)
        self._build_rows(nu, nz, H, Sx_param, T, input_box, initial_set, terminal_set, stages)
        self.backend: QPBackend = make_backend(solver) if isinstance(solver, str) else solver
        self.backend.setup(self.H, self.G, self.nu)

    def _build_cost(self, Q: np.ndarray, R: np.ndarray, P: np.ndarray):
        """The condensed prediction ``S`` and cost ``H``, ``f = F_x x_init + F_psi psi``."""
        model, L, n, m = self.model, self.L, self.n, self.m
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

        return nu, nz, H, Sx_param, T

    def _build_rows(self, nu, nz, H, Sx_param, T, input_box, initial_set, terminal_set, stages) -> None:
        """The constraint rows (initial set, stages, terminal set), their bounds and the work arrays."""
        L, n, p, S = self.L, self.n, self.p, self._S
        # stage states: by default 0..L-1 for a tube problem, 1..L-1 for a nominal one, and x̄_L is a
        # stage state when there is no terminal set; ``stages = (first, count)`` overrides this
        if stages is None:
            first = 0 if self.tube else 1
            last = L if terminal_set is None else L - 1
            stages = (first, last - first + 1)
        first, count = int(stages[0]), int(stages[1])
        if not (0 <= first and count >= 0 and first + count <= L + (1 if terminal_set is None else 0)):
            raise ValueError(f"stages {stages} do not fit a horizon of {L} (terminal set: {terminal_set is not None})")
        if count == 0:
            raise ValueError("a problem needs at least one stage constraint")
        self.stage_indices = np.arange(first, first + count)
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
            self._HT = HT  # a moving terminal set H (x̄_L - r) <= h: ``solve(terminal_shift=r)``
        G = np.vstack(blocks)
        self.G, self.H, self.nz, self.nu = G, H, nz, nu
        # one matrix maps p to [row offsets of the simple bounds (0), of the rows, and the cost]
        # (the zero rows stay: BLAS rounds a product differently for another shape, and the
        # decisions must not change by one bit)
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
        self._term_slice = slice(self._stage_slice.stop, self._stage_slice.stop + self._rows_term)
        self._h_term = self._ub_raw[self._term_slice].copy()  # h shrunk by the margin
        # for verification of the simple bounds and the rows (transposed: z @ G_ext^T is faster)
        self._G_extT = np.ascontiguousarray(np.vstack([np.eye(nu, nz), G]).T)
        self._lo = np.empty(nu + nrow)
        self._up = np.empty(nu + nrow)
        self._slack = np.empty(2 * (nu + nrow))  # [G z - lo, up - G z]
        self._nb_rows = nu + nrow

    @property
    def n_constraints(self) -> int:
        return self.G.shape[0]

    def solve(
        self,
        x_init: np.ndarray,
        stage_lb: np.ndarray,
        stage_ub: np.ndarray,
        psi: np.ndarray,
        *,
        shrunk: bool = False,
        terminal_shift: np.ndarray | None = None,
    ) -> MPCSolution:
        """Solve from ``x_init (n,)`` with stage bounds ``(len(stage_indices), n)`` and preview ``psi (L, p)``.

        ``stage_lb[j]``, ``stage_ub[j]`` bound the state at stage ``stage_indices[j]`` (±1e30 for
        none). ``shrunk=True`` says the caller already moved them inwards by ``self.margin``
        (saves two vector operations per step). ``terminal_shift (n,)``: the terminal set is
        translated by it for this solve (``H (x̄_L - r) <= h``: a reference path's point,
        ``reference_path.py``); a problem used with a shift must be given one at every solve.
        Returns the verified plan or a non-feasible status.
        """
        n = self.n
        p_vec = self._p
        p_vec[:n] = x_init
        psi_flat = psi.reshape(-1)
        p_vec[n:] = psi_flat
        mp = self._M @ p_vec
        nr = self._nb_rows
        off_rows, f = mp[:nr], mp[nr:]
        st = self._stage_slice
        self._lb_raw[st] = stage_lb.reshape(-1)
        self._ub_raw[st] = stage_ub.reshape(-1)
        if not shrunk:
            self._lb_raw[st] += self.margin
            self._ub_raw[st] -= self.margin
        if terminal_shift is not None:
            np.add(self._h_term, self._HT @ terminal_shift, out=self._ub_raw[self._term_slice])
        np.subtract(self._lb_raw, off_rows, out=self._lo)
        np.subtract(self._ub_raw, off_rows, out=self._up)
        # the plan keeps x_init (a copy) and the preview: a copy unless it is a read-only array
        # (the filters' padded previews are: they are replaced, never edited)
        psi_own = psi_flat if not psi_flat.flags.writeable else psi_flat.copy()
        return self._finish(f, x_init.copy(), psi_own, self._lo, self._up)

    def _finish(self, f, x_init, psi_flat, lo, up) -> MPCSolution:
        """Solve with the assembled vectors and verify the answer (``x_init`` must be owned)."""
        try:
            res = self.backend.solve(f, lo, up)
        except Exception as exc:  # a crashing solver is a failed solve, never an uncertified input
            return MPCSolution(f"error:{type(exc).__name__}: {exc}", 0.0)
        if res.status != "optimal":
            return MPCSolution(res.status, res.solve_time_s)
        z = np.array(res.z, dtype=float)  # owned: the plan must not change with the backend's buffers
        if z.shape != (self.nz,):
            return MPCSolution(f"error:solver returned z of shape {z.shape}, expected ({self.nz},)", res.solve_time_s)
        # verification: every row inside its raw bound by ARITHMETIC_MARGIN; lo/up are the bounds
        # posed (shrunk by the solver margin), so G z - lo >= verify_margin - margin and alike
        Gz = z @ self._G_extT
        nb = self._nb_rows
        sl = self._slack
        np.subtract(Gz, lo, out=sl[:nb])
        np.subtract(up, Gz, out=sl[nb:])
        # the smallest slack (argmin: several times faster than min here, and it points at the first
        # NaN if there is one); NaN/inf in z fail the comparison (comparisons with NaN are False)
        if not sl[sl.argmin()] >= self._slack_min:
            return MPCSolution("unverified", res.solve_time_s)
        z.setflags(write=False)  # plans are shared with Decisions: read-only, so nobody can edit a stored plan
        return MPCSolution("optimal", res.solve_time_s, z, self, x_init, psi_flat)
