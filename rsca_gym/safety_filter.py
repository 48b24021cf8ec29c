"""``SafetyFilter``: what every safety filter does at reset and at each step (template methods).

A filter is a Supervisor, a backup and a Controller over one bound schedule (``binding.py``) and
one set of problems (``roles.py``). ``reset(x0, schedule)`` finds a verified Controller plan from
x0 (the backup of step 0); ``certify(x_k, u_o, k)`` checks every input, then

1. ``_supervise``: the pre-check and the Supervisor's QPs from x̂_{k+1}; a verified plan certifies
   ``u_o``; none is a *detection* (``_detect``: the backup of the last plan) in operating mode;
2. ``_control`` (Controller mode): the Controller's QPs from x_k, the plan it follows first; no
   verified plan leaves ``_without_qp`` (the RSCA's Theorem candidate, ``plan_book.py``), and
   only then a Controller failure (``_fallback``).

Subclasses fill the hooks: ``_problem_data``, ``_tile_boxes`` / ``_tighten`` (how bounds are
tightened), ``_feedback`` (tube or open loop), ``_backup_index``, ``_controller_pairs`` and
``_without_qp``. ``RSCAFilter`` (``rsca.py``) is the tube filter of the paper; ``SCAFilter``
(``sca.py``) the non-robust baselines.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence

import numpy as np

from . import fast
from .between import BetweenSamples
from .binding import ScheduleBinding
from .decision import Decision, FilterStats
from .design import RSCADesign
from .mpc import CondensedMPC
from .plan_book import Plan, next_nominal
from .qp import QPBackend
from .reference_path import ReferencePath
from .refusals import why_infeasible, why_outside
from .roles import PlanningRoles
from .schedule import ConstraintSchedule, InfeasibleStartError, LazyText, as_alternatives
from .sets import Box

__all__ = ["SafetyFilter", "SolverSpec"]

SolverSpec = str | Callable[[str], QPBackend]


class SafetyFilter(ScheduleBinding, PlanningRoles):
    """Supervisor + backup + Controller. Use ``RSCA(design)``, ``SCA(design)`` or ``SCAx0(design)``.

    ``solver``: a backend name ("daqp", "piqp") or a factory ``role -> QPBackend`` called once
    per problem ("supervisor" or "controller"), e.g. to inject faults in tests. ``handback``:
    "never" (the paper) or "certified". ``input_policy``: "clip" or "reject" inputs outside U.
    ``time_budget_s``: a step's QPs past it are a time-out. ``controller_horizon``: L_ctl
    (default N - 1).
    """

    robust: bool = True  # a tube filter (the guarantees of rsca.py); False for the SCA baselines

    def __init__(
        self,
        design: RSCADesign,
        *,
        solver: SolverSpec = "daqp",
        handback: str = "never",
        input_policy: str = "clip",
        time_budget_s: float | None = None,
        controller_horizon: int | None = None,
    ) -> None:
        if handback not in ("never", "certified"):
            raise ValueError(f"handback must be 'never' or 'certified', got {handback!r}")
        if input_policy not in ("clip", "reject"):
            raise ValueError(f"input_policy must be 'clip' or 'reject', got {input_policy!r}")
        if time_budget_s is not None and not time_budget_s > 0:
            raise ValueError(f"time_budget_s must be > 0 seconds, got {time_budget_s!r}")
        N = design.horizon
        L_ctl = N - 1 if controller_horizon is None else int(controller_horizon)
        if not 2 <= L_ctl <= N:
            raise ValueError(f"controller_horizon must be in [2, N = {N}], got {controller_horizon!r}")
        if not (isinstance(solver, str) or callable(solver)):
            raise TypeError(f"solver must be a backend name or a factory role -> QPBackend, got {solver!r}")
        self.design, self.handback = design, handback
        self.input_policy, self.time_budget_s = input_policy, time_budget_s
        self.solver = solver
        self._L_ctl = L_ctl
        model = design.model
        self.A, self.B, self.E, self.K = model.A, model.B, model.E, design.K
        self.n, self.m, self.p = model.n, model.m, model.p
        self.N = N
        self.U: Box = design.U
        self._U_lb, self._U_ub = design.U.lb, design.U.ub
        self._kernels = fast.kernels()  # compiled checks (between samples, bind), or None: numpy
        self._u1 = (float(design.U.lb[0]), float(design.U.ub[0])) if self.m == 1 else None
        self.terminal_names: tuple[str | None, ...] = tuple(design.terminal_sets) if self._with_terminal else (None,)
        if self._with_terminal and not self.terminal_names:
            raise ValueError("the RSCA needs a design with at least one terminal set")
        self._sup_stages, self._ctl_stages = self._stage_windows()
        self._boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name in self.terminal_names:
            if name is not None:
                lb, ub = design.terminal_sets[name].bounding_box()
                self._boxes[name] = (lb, ub)
        self._sup: dict[str | None, CondensedMPC] = {}
        self._ctl: dict[str | None, CondensedMPC] = {}
        self._tile_cache: dict[int, dict[str, np.ndarray]] = {}
        self._psi_source: np.ndarray | None = None
        self.schedule: ConstraintSchedule | None = None
        self.alternatives: tuple[ConstraintSchedule, ...] = ()
        self.stats = FilterStats()
        self._source = None
        self._book: Plan | None = None  # the last verified plan: the Theorem's candidate (plan_book.py)
        self._between: BetweenSamples | None = None  # continuous-time checks of the bound schedule
        self._paths: dict[str, ReferencePath] = {}  # reference paths by alternative label (reference_path.py)
        self._no_path: dict[str, Callable[[], int]] = {}  # alternatives tried at reset without one

    # ------------------------------------------------------------ hooks
    _with_terminal: bool = True

    def _stage_windows(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """(first stage index, count) of the Supervisor's and the Controller's stage constraints."""
        return (0, self.N), (0, self._L_ctl)

    def _feedback(self, plan_u: np.ndarray, plan_x: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The input that follows a plan's step from the true state ``x``."""
        raise NotImplementedError

    def _backup_index(self, plan: Plan) -> int:
        """Which input of the last plan the backup applies (0: ``ū*_{0|k-1}``, the paper)."""
        return 0

    def _controller_pairs(self, combos, x_k: np.ndarray, k: int):
        """The pairs the Controller may try from ``x_k`` (all of them by default)."""
        return combos

    def _without_qp(self, book: Plan | None, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(ū, x̄)`` to follow when no Controller QP gave a verified plan (``None``: no such plan)."""
        return None

    def _plan_paths(self, x0: np.ndarray, everywhere: bool) -> bool:
        """Plan the reference paths of the bound alternatives at reset (the RSCA's; none by default):
        where they are needed, or (``everywhere``) in every alternative not tried yet. An
        alternative without one goes to ``_no_path`` (``{label: () -> first blocked step}``, computed
        only for a refusal). Returns whether anything new was tried."""
        return False

    # ---------------------------------------------------------------- episode
    def reset(self, x0: np.ndarray, schedule: ConstraintSchedule | Sequence[ConstraintSchedule]) -> None:
        """Start an episode from ``x0 (n,)`` under ``schedule`` (one schedule or alternatives).

        Raises ``InfeasibleStartError`` naming the reason if ``x0`` lies outside X_0 of every
        alternative or no alternative and admissible terminal set give a verified Controller plan
        from ``x0`` (then no safe continuation is verified, and no backup exists at k = 0).
        """
        x0 = self._check_state(x0)
        self.schedule = None  # no episode until this reset succeeds: certify refuses to run
        self._sup_plan: Plan | None = None
        self._ctl_plan: Plan | None = None
        self._book = None
        self._last_sup: tuple[str, str | None] | None = None
        self.stats = FilterStats()
        self.mode = "operating"
        self._paths.clear()  # a new episode's paths only (the law shares this dict)
        self._no_path.clear()
        self._bind(schedule)
        bound = self.schedule
        self.schedule = None
        inside = [i for i, a in enumerate(self._alts) if np.all(x0 >= a.raw_lb[0]) and np.all(x0 <= a.raw_ub[0])]
        if not inside:
            raise InfeasibleStartError(why_outside(self._alts, x0))
        self._plan_paths(x0, everywhere=False)
        combos = [c for c in self._combos(None) if c[0] in inside]
        plan, status, _ = self._try("controller", combos, x0, 0, [0.0, None])
        if plan is None:  # the paths skipped above may still give one (the fixed sets too far away)
            if self._plan_paths(x0, everywhere=True):
                combos = [c for c in self._combos(None) if c[0] in inside]
                plan, status, _ = self._try("controller", combos, x0, 0, [0.0, None])
        if plan is None:
            err = InfeasibleStartError(blocked_steps=dict(self._no_path))  # the blocked steps: bisected on first use
            alts, ts = list(self._alts), self.design.model.ts

            def why() -> str:
                return why_infeasible(alts, x0, status, ts, self._L_ctl, err.blocked_steps)

            err.args = (LazyText(why),)
            raise err
        self._ctl_plan = self._book = plan
        self.schedule = bound

    # ------------------------------------------------------------ sub-steps
    def _check_state(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ValueError(f"state must have shape ({self.n},), got {x.shape}")
        if not math.isfinite(sum(x.tolist())) and not np.isfinite(x).all():  # the sum: one cheap test first
            raise ValueError(f"state must be finite, got {x}")
        return x

    def _check_input(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        u = np.array(u, dtype=float)  # an owned copy: the caller cannot change it after the check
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

    def _precheck(self, x_k: np.ndarray, u_o: np.ndarray, k: int) -> tuple[np.ndarray, list[bool]]:
        """``x̂_{k+1} = A x_k + B u_o + E psi_k`` and, per alternative, whether x̂ ∈ X_{k+1} ⊖ D
        (``ARITHMETIC_MARGIN`` inside), in plain floats: a few comparisons per alternative are
        cheaper than numpy calls on arrays this small; NaN fails every comparison (outside)."""
        x_hat = self.A @ x_k + self.B @ u_o
        x_hat += self._Epsi[k]  # the same rounding as A x + B u + E psi, left to right
        xs = x_hat.tolist()
        le = operator.le  # map over C comparisons: cheaper than a generator per component
        inside = [all(map(le, lb, xs)) and all(map(le, xs, ub)) for lb, ub in self._pre_all[k + 1].tolist()]
        chk = self._between
        if chk is not None:  # the agent's own step [k, k + 1], between its samples
            psi = self._psi[k]
            for i, a in enumerate(self._alts):
                if inside[i]:
                    assert a.between_lb is not None and a.between_ub is not None
                    inside[i] = chk.step_ok(x_k, u_o, psi, a.between_lb[k], a.between_ub[k])
        return x_hat, inside

    # ------------------------------------------------------------------ step
    def certify(
        self,
        x_k: np.ndarray,
        u_o: np.ndarray,
        k: int,
        constraints: ConstraintSchedule | Sequence[ConstraintSchedule] | None = None,
    ) -> Decision:
        """Decide the input at step ``k`` from the true state ``x_k`` and the operating input ``u_o``.

        ``constraints``: the episode's schedule (or alternatives), indexed by the absolute step;
        by default the one given to ``reset``. A new schedule (an obstacle seen late, a refreshed
        prediction, a re-anchored preview) applies from this step on; the stored plans stay, so
        the guarantees hold as long as it does not shrink X_t for steps already planned (a
        refreshed alternative keeps its label).
        """
        if self.schedule is None:
            raise RuntimeError("call reset(x0, schedule) before certify (no episode is running)")
        new = None
        if constraints is not None and constraints is not self._source:
            new = as_alternatives(constraints)  # type and shape errors before anything changes
        T = self._T if new is None else new[0].T + self.N + 2
        if k < 0 or k + self.N + 2 > T:
            raise ValueError(f"step k = {k} is outside the schedule (T = {T - self.N - 2})")
        # every input is checked before anything is committed: a rejected call changes no state
        x_k = self._check_state(x_k)
        u_o, clipped = self._check_input(u_o)
        if new is not None:
            self._bind(constraints, start=k, alts=new)
        budget = [0.0, self.time_budget_s]
        solves = 0
        if self.mode == "operating" or self.handback == "certified":
            dec, solves = self._supervise(x_k, u_o, k, clipped, budget)
            if dec is not None:
                return self._record(dec)
        return self._record(self._control(x_k, u_o, k, clipped, budget, solves))

    def _supervise(
        self, x_k: np.ndarray, u_o: np.ndarray, k: int, clipped: bool, budget: list
    ) -> tuple[Decision | None, int]:
        """The Supervisor's attempt: the certified operating Decision, the detection's backup (in
        operating mode), or ``None`` (a failed hand-back attempt in Controller mode); and its QPs."""
        x_hat, inside = self._precheck(x_k, u_o, k)
        if self.mode == "operating":
            combos = self._combos(self._last_sup)
        else:  # hand-back attempts: the Controller's pair and the last certified pair only
            cp = self._ctl_plan
            combos = self._combos(self._last_sup, only=((cp.corridor, cp.terminal),) if cp else ())
        if not all(inside):
            combos = [c for c in combos if inside[c[0]]]
        plan, status, solves = self._try("supervisor", combos, x_hat, k, budget)
        if not any(inside):
            status = "precheck"
        if plan is not None:
            self._sup_plan = self._book = plan
            self._last_sup = (plan.corridor, plan.terminal)
            self.mode = "operating"
            return Decision.from_plan("operating", u_o, u_o.copy(), status, budget[0], plan, clipped, solves), solves
        if self.mode == "operating":
            return self._detect(x_k, u_o, k, status, budget[0], clipped, solves), solves
        return None, solves

    def _control(self, x_k: np.ndarray, u_o: np.ndarray, k: int, clipped: bool, budget: list, solves: int) -> Decision:
        """A Controller step: its QPs from ``x_k``, else the plan followed without a QP, else a failure."""
        # the Controller tries the pair of the plan it follows first: the backup plan's right after
        # a detection (the Theorem's candidate lives there), then its own last plan's
        book = self._book
        head = (book.corridor, book.terminal) if book is not None else self._last_sup
        combos = self._controller_pairs(self._combos(head), x_k, k)
        ctl_budget = [0.0, self.time_budget_s]
        plan, st, n = self._try("controller", combos, x_k, k, ctl_budget)
        if not combos:
            st = "infeasible"
        budget[0] += ctl_budget[0]
        solves += n
        if plan is not None:
            self._ctl_plan = self._book = plan
            u = self._feedback(plan.sol.u0, plan.sol.x0, x_k)
            return Decision.from_plan("controller", u_o, u, st, budget[0], plan, clipped, solves)
        got = self._without_qp(book, k)
        if got is not None:  # no verified QP answer: the Theorem's candidate, with no QP at all
            assert book is not None
            u = self._feedback(got[0], got[1], x_k)
            nominal = (got[1], got[0], next_nominal(book, k))
            return Decision.from_plan(
                "controller", u_o, u, st, budget[0], book, clipped, solves, candidate=True, nominal=nominal
            )
        u = self._fallback(x_k, k)
        return Decision(
            "controller", False, u_o, u, False, st, budget[0], None, clipped, controller_failure=True, qp_solves=solves
        )

    def _detect(
        self, x_k: np.ndarray, u_o: np.ndarray, k: int, status: str, t: float, clipped: bool, solves: int
    ) -> Decision:
        plan = self._sup_plan
        if plan is None or plan.k != k - 1:  # k = 0: the Controller plan computed at reset from x_0
            cp = self._ctl_plan
            if cp is None or cp.k != k:
                last = None if plan is None else plan.k
                raise RuntimeError(
                    f"no backup plan for step {k} (the last Supervisor plan is from step {last}): "
                    "call certify at consecutive steps k = 0, 1, 2, ... after reset()"
                )
            plan = cp
        j = self._backup_index(plan)
        u = self._feedback(plan.u_bar[j], plan.x_bar[j], x_k)
        nominal = (plan.x_bar[j], plan.u_bar[j], plan.x_bar[j + 1])
        self.mode = "controller"
        self.stats.detections += 1
        if self.stats.first_detection_step is None:
            self.stats.first_detection_step = k
        return Decision.from_plan("backup", u_o, u, status, t, plan, clipped, solves, detection=True, nominal=nominal)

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
        s.timeouts += dec.solver_status == "timeout"
        s.qp_solves += dec.qp_solves
        s.mode_steps[dec.mode] += 1
        return dec
