"""The safety filters: the robust RSCA (paper Sec. IV) and the non-robust SCA baseline (Nezami 2021).

Both work on numpy arrays for any state/input dimension. Per episode, ``reset(x0, schedule)``
takes the state constraints X_t (boxes, one per step), the preview psi_t and the terminal set
to use; per step, ``certify(x_k, u_o, k)`` returns a ``Decision`` with the input to apply.

RSCA, step k (operating mode):
1. ``x̂_{k+1} = A x_k + B u_o + E psi_k``; if ``x̂_{k+1} ∉ X_{k+1} ⊖ D``: detection.
2. Supervisor TMPC from ``x̂_{k+1}``; infeasible (or unverified, or a solver error, or over the time
   budget): detection. Feasible: apply ``u_o`` and store ``ū*_{0|k}``, ``x̄*_{0|k}``.
3. On detection: apply the backup ``ū*_{0|k-1} + K (x_k - x̄*_{0|k-1})`` (Corollary: it lies in U
   and keeps ``x_{k+1} ∈ X_{k+1}``) and switch to Controller mode.
4. Controller mode: the Controller TMPC (horizon N-1) from ``x_k``; apply
   ``ũ*_0 + K (x_k - x̃*_0)``. Its feasibility at k+1 and after follows from the Theorem.

Edge cases (each tested):
- Detection at k = 0 (no previous plan): ``reset`` solves the Controller TMPC from ``x_0`` and
  raises ``InfeasibleStartError`` if it is infeasible, so a detection at k = 0 applies that
  Controller input ``ũ*_0 + K (x_0 - x̃*_0)`` (safe by the tube argument).
- Controller infeasible (impossible in theory for RSCA): counted in ``controller_failures``; the
  applied input is the shifted previous Controller plan ``ũ*_{1|k-1} + K (x_k - x̃*_{1|k-1})``
  (the proof's candidate), or the previous step's backup plan, clipped to U. Never the raw input.
- Solver error / non-finite output: treated as infeasible (a detection in operating mode).
- Operating input NaN/inf or of the wrong shape: ``ValueError``. Outside U: clipped to U
  (``input_policy="clip"``, reported in ``Decision.clipped``) or ``ValueError`` ("reject").

Hand-back (``handback``): ``"never"`` (the paper) keeps the Controller until the episode ends.
``"certified"`` returns control to the operating controller as soon as the Supervisor certifies
its proposed input from the current state again. This keeps the guarantee: a certified step
stores a fresh Supervisor plan, which is exactly the situation of normal operation, so the
Corollary and the Theorem apply again from that step on (the backup at the next detection comes
from that plan).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .design import RSCADesign
from .mpc import ARITHMETIC_MARGIN, CondensedMPC, MPCSolution
from .qp import INF
from .sets import Box

__all__ = ["MODES", "RSCA", "SCA", "ConstraintSchedule", "Decision", "InfeasibleStartError", "SafetyFilter"]

MODES = ("operating", "backup", "controller")


class InfeasibleStartError(ValueError):
    """The initial state admits no safe continuation (the Controller TMPC is infeasible at k = 0)."""


@dataclass
class ConstraintSchedule:
    """Per-episode data over steps ``t = 0..T-1``.

    ``lb``, ``ub`` (T, n): the state box X_t; ``psi`` (T, p): the road's psi_dot_des (rad/s);
    ``terminal``: the name of the terminal set to use ("upper" or "lower" for the lane). Steps
    past T repeat the last bounds with zero preview (a straight road after the end).
    """

    lb: np.ndarray
    ub: np.ndarray
    psi: np.ndarray
    terminal: str

    def __post_init__(self) -> None:
        self.lb = np.atleast_2d(np.asarray(self.lb, dtype=float))
        self.ub = np.atleast_2d(np.asarray(self.ub, dtype=float))
        self.psi = np.asarray(self.psi, dtype=float)
        if self.psi.ndim == 1:
            self.psi = self.psi[:, None]
        if self.lb.shape != self.ub.shape or self.lb.shape[0] != self.psi.shape[0]:
            raise ValueError(f"schedule shapes differ: lb {self.lb.shape}, ub {self.ub.shape}, psi {self.psi.shape}")
        if np.any(np.isnan(self.lb)) or np.any(np.isnan(self.ub)) or not np.all(np.isfinite(self.psi)):
            raise ValueError("schedule contains NaN bounds or a non-finite preview")

    @property
    def T(self) -> int:
        return self.lb.shape[0]

    def padded(self, extra: int) -> ConstraintSchedule:
        """The schedule extended by ``extra`` steps (last bounds, zero preview)."""
        return ConstraintSchedule(
            np.vstack([self.lb, np.repeat(self.lb[-1:], extra, axis=0)]),
            np.vstack([self.ub, np.repeat(self.ub[-1:], extra, axis=0)]),
            np.vstack([self.psi, np.zeros((extra, self.psi.shape[1]))]),
            self.terminal,
        )


@dataclass(slots=True)
class Decision:
    """What the filter decided at one step (inputs in physical units, e.g. rad).

    ``mode``: "operating" (u_o certified and applied), "backup" (detection: the backup input),
    or "controller" (the Controller MPC drives). ``feasible``: the problem that produced
    ``u_applied`` was solved and verified. ``plan``: predicted nominal states (L+1, n) behind the
    applied input (the Supervisor plan if certified, the plan the backup comes from on a
    detection, the Controller plan in controller mode).
    """

    mode: str
    detection: bool
    u_operating: np.ndarray
    u_applied: np.ndarray
    feasible: bool
    solver_status: str
    solve_time_s: float
    solution: MPCSolution | None = None
    clipped: bool = False
    controller_failure: bool = False

    @property
    def intervened(self) -> bool:
        return self.mode != "operating"

    @property
    def plan(self) -> np.ndarray | None:
        """Predicted nominal states ``(L+1, n)`` of the plan behind this decision (or ``None``)."""
        return None if self.solution is None else self.solution.x_bar


@dataclass(slots=True)
class _Plan:
    """A verified plan made at step ``k`` (its x_bar/u_bar are computed only if needed)."""

    k: int
    sol: MPCSolution

    @property
    def x_bar(self) -> np.ndarray:
        return self.sol.x_bar

    @property
    def u_bar(self) -> np.ndarray:
        return self.sol.u_bar


@dataclass
class FilterStats:
    """Counters over the current episode."""

    steps: int = 0
    detections: int = 0
    controller_failures: int = 0
    mode_steps: dict = field(default_factory=lambda: {m: 0 for m in MODES})
    first_detection_step: int | None = None


class SafetyFilter:
    """Supervisor + backup + Controller. Use the ``RSCA`` or ``SCA`` constructors."""

    def __init__(
        self,
        design: RSCADesign,
        *,
        robust: bool,
        solver: str = "daqp",
        handback: str = "never",
        input_policy: str = "clip",
        time_budget_s: float | None = None,
    ) -> None:
        if handback not in ("never", "certified"):
            raise ValueError(f"handback must be 'never' or 'certified', got {handback!r}")
        if input_policy not in ("clip", "reject"):
            raise ValueError(f"input_policy must be 'clip' or 'reject', got {input_policy!r}")
        if time_budget_s is not None and not time_budget_s > 0:
            raise ValueError(f"time_budget_s must be > 0 seconds, got {time_budget_s!r}")
        self.design, self.robust, self.handback = design, robust, handback
        self.input_policy, self.time_budget_s = input_policy, time_budget_s
        self.solver = solver
        model = design.model
        self.A, self.B, self.E, self.K = model.A, model.B, model.E, design.K
        self.n, self.m, self.p = model.n, model.m, model.p
        self.N = design.horizon
        self.U: Box = design.U
        self._U_lb, self._U_ub = design.U.lb, design.U.ub
        self._u1 = (float(design.U.lb[0]), float(design.U.ub[0])) if self.m == 1 else None
        self._sup: dict[str, CondensedMPC] = {}
        self._ctl: dict[str, CondensedMPC] = {}
        self.schedule: ConstraintSchedule | None = None
        self.stats = FilterStats()

    # ------------------------------------------------------------- problems
    def _problems(self, terminal: str) -> tuple[CondensedMPC, CondensedMPC]:
        if terminal not in self._sup:
            d = self.design
            if self.robust:
                if terminal not in d.terminal_sets:
                    raise ValueError(f"unknown terminal set {terminal!r}; the design has {sorted(d.terminal_sets)}")
                T = d.terminal_sets[terminal]
                self._sup[terminal] = CondensedMPC(
                    d.model, self.N, d.Q, d.R, d.P, d.U_supervisor, initial_set=d.Z, terminal_set=T, solver=self.solver
                )
                self._ctl[terminal] = CondensedMPC(
                    d.model,
                    self.N - 1,
                    d.Q,
                    d.R,
                    d.P,
                    d.U_controller,
                    initial_set=d.Z,
                    terminal_set=T,
                    solver=self.solver,
                )
            else:  # Nezami 2021: nominal model, no tightening, no terminal set
                self._sup[terminal] = CondensedMPC(
                    d.model, self.N, d.Q, d.R, d.Q, d.U, initial_set=None, terminal_set=None, solver=self.solver
                )
                self._ctl[terminal] = CondensedMPC(
                    d.model, self.N - 1, d.Q, d.R, d.Q, d.U, initial_set=None, terminal_set=None, solver=self.solver
                )
        return self._sup[terminal], self._ctl[terminal]

    # ---------------------------------------------------------------- episode
    def reset(self, x0: np.ndarray, schedule: ConstraintSchedule) -> None:
        """Start an episode from ``x0 (n,)`` under ``schedule``.

        Raises ``InfeasibleStartError`` if ``x0 ∉ X_0`` or the Controller MPC is infeasible from
        ``x0`` (then no safe backup would exist at k = 0).
        """
        x0 = self._check_state(x0)
        self.schedule = None  # no episode until this reset succeeds: certify refuses to run
        self._sup_plan: _Plan | None = None
        self._ctl_plan: _Plan | None = None
        self.stats = FilterStats()
        self.mode = "operating"
        self._bind(schedule)
        sch = self.schedule
        self.schedule = None
        if np.any(x0 < sch.lb[0]) or np.any(x0 > sch.ub[0]):
            raise InfeasibleStartError(f"initial state {x0} is outside X_0 = [{sch.lb[0]}, {sch.ub[0]}]")
        sol = self._solve_controller(x0, 0)
        if not sol.feasible:
            raise InfeasibleStartError(
                f"the Controller MPC is infeasible from the initial state {x0} (status {sol.status}): "
                "no safe backup exists at k = 0"
            )
        self._ctl_plan = _Plan(0, sol)
        self.schedule = sch

    def _bind(self, schedule: ConstraintSchedule, start: int = 0, rows: int | None = None) -> None:
        """Precompute everything that depends on the schedule only (tightened bounds, MPC vectors).

        ``start``, ``rows``: bind only the problems of steps ``start .. start + rows - 1`` (all
        from ``start`` by default), for schedules that change every step.
        """
        if not isinstance(schedule, ConstraintSchedule):
            raise TypeError(f"constraints must be a ConstraintSchedule, got {type(schedule).__name__}")
        if schedule.lb.shape[1] != self.n:
            raise ValueError(f"schedule has state dimension {schedule.lb.shape[1]}, the model has n = {self.n}")
        self._source_schedule = schedule
        self._stale = False  # True once update_preview made the bound rows differ from the schedule
        padded = schedule.padded(self.N + 2)
        self._T = padded.T
        stop = padded.T if rows is None else min(padded.T, start + rows + self.N + 2)
        self._k0, self._k1 = start, stop - self.N - 1
        sch = ConstraintSchedule(
            np.clip(padded.lb[start:stop], -INF, INF),
            np.clip(padded.ub[start:stop], -INF, INF),
            padded.psi[start:stop],
            padded.terminal,
        )
        self.schedule = sch
        self._sup_mpc, self._ctl_mpc = self._problems(sch.terminal)
        d = self.design
        if self.robust:
            zb = d.Z_box
            stage_lb, stage_ub = sch.lb - zb.lb, sch.ub - zb.ub  # X_t ⊖ Z
            self._pre_lb = sch.lb - d.D.lb  # X_t ⊖ D
            self._pre_ub = sch.ub - d.D.ub
        else:
            stage_lb, stage_ub = sch.lb, sch.ub
            self._pre_lb, self._pre_ub = sch.lb, sch.ub
        # both MPCs share the solver margin; shrink the stage bounds once per episode
        margin = self._sup_mpc.margin
        self._stage_lb = np.minimum(stage_lb + margin, INF)
        self._stage_ub = np.maximum(stage_ub - margin, -INF)
        self._Epsi = sch.psi @ self.E.T  # (T, n): the preview's effect on x̂
        # Supervisor at step k: stages from X_{k+1} (tube: x̄_0..x̄_{N-1}) or X_{k+2} (SCA: x_1..x_N),
        # preview from psi_{k+1}; Controller: stages from X_k (tube) or X_{k+1} (SCA), preview psi_k
        off = 0 if self.robust else 1
        # the Supervisor gets x̂ = [A B] [x; u] + E psi_k and its pre-check x̂ ∈ X_{k+1} ⊖ D fused in,
        # shrunk by the arithmetic margin (the plant may round A x + B u + E psi + d differently)
        S = np.vstack([np.eye(self.n), -np.eye(self.n)])
        c = np.hstack([self._pre_ub[1:], -self._pre_lb[1:]]) - ARITHMETIC_MARGIN
        self._sup_mpc.bind(
            self._stage_lb,
            self._stage_ub,
            sch.psi,
            1 + off,
            1,
            shrunk=True,
            init_map=(np.hstack([self.A, self.B]), self._Epsi),
            checks=(S, c),
        )
        self._w = np.empty(self.n + self.m)
        self._ctl_mpc.bind(self._stage_lb, self._stage_ub, sch.psi, 0 + off, 0, shrunk=True)

    def _update_preview(self, schedule: ConstraintSchedule, k: int) -> None:
        """Re-bind step ``k`` to ``schedule``'s preview (same X_t arrays, same terminal set)."""
        n_win = self.N + 2
        psi = schedule.psi[k : k + n_win]
        if psi.shape[0] < n_win:  # past the schedule's end: zero preview, as in ``padded``
            psi = np.vstack([psi, np.zeros((n_win - psi.shape[0], psi.shape[1]))])
        if not np.all(np.isfinite(psi)):
            raise ValueError(f"the preview at step {k} is not finite")
        kb = k - self._k0
        # the Supervisor plans from x̂_{k+1} = A x_k + B u + E psi_k with the preview from psi_{k+1};
        # the Controller from x_k with the preview from psi_k
        self._sup_mpc.update_preview(kb, psi[1 : 1 + self._sup_mpc.L], gamma=self.E @ psi[0])
        self._ctl_mpc.update_preview(kb, psi[: self._ctl_mpc.L])
        self._source_schedule = schedule
        self._stale = True

    # ------------------------------------------------------------ sub-steps
    def _solve_controller(self, x: np.ndarray, k: int) -> MPCSolution:
        return self._ctl_mpc.solve_step(k - self._k0, x)

    def _feedback(self, plan_u: np.ndarray, plan_x: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``ū + K (x - x̄)`` for the tube filter, the open-loop ``ū`` for the SCA."""
        if self.robust:
            return plan_u + self.K @ (x - plan_x)
        return plan_u.copy()

    def _check_state(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ValueError(f"state must have shape ({self.n},), got {x.shape}")
        if not math.isfinite(x @ x) and not np.isfinite(x).all():  # x @ x: one cheap finiteness test
            raise ValueError(f"state must be finite, got {x}")
        return x

    def _check_input(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        u = np.asarray(u, dtype=float)
        if u.shape == (1,) and self.m == 1:  # fast path for the scalar steering input
            v = float(u[0])
            if self._u1 is not None and math.isfinite(v) and self._u1[0] <= v <= self._u1[1]:
                return u, False
        if u.ndim == 0 and self.m == 1:
            u = u.reshape(1)
        if u.shape != (self.m,):
            raise ValueError(f"operating input must have shape ({self.m},), got {np.shape(u)}")
        if not np.isfinite(u).all():
            raise ValueError(f"operating input must be finite, got {u}")
        if (u >= self._U_lb).all() and (u <= self._U_ub).all():
            return u, False
        if self.input_policy == "reject":
            raise ValueError(f"operating input {u} is outside U = [{self.U.lb}, {self.U.ub}]")
        return np.clip(u, self._U_lb, self._U_ub), True

    # ------------------------------------------------------------------ step
    def certify(
        self, x_k: np.ndarray, u_o: np.ndarray, k: int, constraints: ConstraintSchedule | None = None
    ) -> Decision:
        """Decide the input at step ``k`` from the true state ``x_k`` and the operating input ``u_o``.

        ``constraints``: the episode's ``ConstraintSchedule`` (X_t, psi_t, terminal set, indexed by
        the absolute step); by default the one given to ``reset``. Passing a new schedule (e.g. an
        obstacle seen late) re-binds the problems from this step on; the stored plans stay, so the
        guarantees hold as long as the new schedule does not shrink X_t for steps already planned.
        """
        if self.schedule is None:
            raise RuntimeError("call reset(x0, schedule) before certify (no episode is running)")
        if constraints is not None and not isinstance(constraints, ConstraintSchedule):
            raise TypeError(f"constraints must be a ConstraintSchedule, got {type(constraints).__name__}")
        T = self._T if constraints is None else constraints.T + self.N + 2
        if k < 0 or k + self.N + 2 > T:
            raise ValueError(f"step k = {k} is outside the schedule (T = {T - self.N - 2})")
        # every input is checked before anything is committed: a rejected call changes no state
        x_k = self._check_state(x_k)
        u_o, clipped = self._check_input(u_o)
        src = self._source_schedule
        if constraints is not None and constraints is not src:
            if (
                constraints.lb is src.lb
                and constraints.ub is src.ub
                and constraints.terminal == src.terminal
                and self._k0 <= k < self._k1
            ):
                self._update_preview(constraints, k)  # only the preview changed: this step's vectors
            else:
                self._bind(constraints, start=k, rows=1)  # a new schedule each step: bind this step only
        elif self._stale or not self._k0 <= k < self._k1:
            self._bind(src, start=k)
        kb = k - self._k0  # the step's row in the bound problems
        t_total = 0.0
        status = "not solved"
        if self.mode == "operating" or self.handback == "certified":
            w = self._w  # x̂_{k+1} = A x_k + B u_o + E psi_k and its pre-check run inside the MPC step
            w[: self.n] = x_k
            w[self.n :] = u_o
            sol = self._sup_mpc.solve_step_affine(kb, w)
            if sol.feasible and self.time_budget_s is not None and sol.solve_time_s > self.time_budget_s:
                sol = MPCSolution("timeout", sol.solve_time_s)
            t_total += sol.solve_time_s
            status = sol.status
            if sol.feasible:
                self._sup_plan = _Plan(k, sol)
                self.mode = "operating"
                return self._record(Decision("operating", False, u_o, u_o.copy(), True, status, t_total, sol, clipped))
            if self.mode == "operating":
                return self._record(self._detect(x_k, u_o, k, status, t_total, clipped))
        sol = self._solve_controller(x_k, k)
        t_total += sol.solve_time_s
        if sol.feasible:
            self._ctl_plan = _Plan(k, sol)
            u = self._feedback(sol.u0, sol.x0, x_k)
            return self._record(Decision("controller", False, u_o, u, True, sol.status, t_total, sol, clipped))
        u = self._fallback(x_k, k)
        return self._record(
            Decision("controller", False, u_o, u, False, sol.status, t_total, None, clipped, controller_failure=True)
        )

    def _detect(self, x_k: np.ndarray, u_o: np.ndarray, k: int, status: str, t: float, clipped: bool) -> Decision:
        plan = self._sup_plan
        if plan is not None and plan.k == k - 1:
            u = self._feedback(plan.sol.u0, plan.sol.x0, x_k)
            shown = plan.sol
        else:  # k = 0: the Controller plan computed at reset from x_0
            cp = self._ctl_plan
            if cp is None or cp.k != k:
                last = None if plan is None else plan.k
                raise RuntimeError(
                    f"no backup plan for step {k} (the last Supervisor plan is from step {last}): "
                    "call certify at consecutive steps k = 0, 1, 2, ... after reset()"
                )
            u = self._feedback(cp.sol.u0, cp.sol.x0, x_k)
            shown = cp.sol
        self.mode = "controller"
        self.stats.detections += 1
        if self.stats.first_detection_step is None:
            self.stats.first_detection_step = k
        return Decision("backup", True, u_o, u, True, status, t, shown, clipped)

    def _fallback(self, x_k: np.ndarray, k: int) -> np.ndarray:
        self.stats.controller_failures += 1
        # the most recent plan that still covers step k: a Controller plan made at step k_p
        # predicts step k at index k - k_p, a Supervisor plan at index k - k_p - 1
        candidates = []
        if self._ctl_plan is not None:
            candidates.append((k - self._ctl_plan.k, self._ctl_plan))
        if self._sup_plan is not None:
            candidates.append((k - self._sup_plan.k - 1, self._sup_plan))
        for j, plan in sorted(candidates, key=lambda c: c[0]):
            if 0 <= j < plan.u_bar.shape[0]:
                u = self._feedback(plan.u_bar[j], plan.x_bar[j], x_k)
                return np.clip(u, self.U.lb, self.U.ub)
        return np.clip(np.zeros(self.m), self.U.lb, self.U.ub)

    def _record(self, dec: Decision) -> Decision:
        s = self.stats
        s.steps += 1
        s.mode_steps[dec.mode] += 1
        return dec


def RSCA(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The robust safe control architecture: Supervisor TMPC, tube backup, Controller TMPC."""
    return SafetyFilter(design, robust=True, **kwargs)


def SCA(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The non-robust baseline of Nezami 2021: nominal MPCs, open-loop backup, no tightening."""
    return SafetyFilter(design, robust=False, **kwargs)
