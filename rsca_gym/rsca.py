"""The safety filters: the robust RSCA (paper Sec. IV) and the non-robust SCA baselines (Nezami 2021).

All work on numpy arrays for any state/input dimension. Per episode, ``reset(x0, schedule)``
takes the state constraints X_t (boxes, one per step), the preview psi_t and the terminal sets
allowed, as one ``ConstraintSchedule`` or a family of alternatives (one per way of passing the
obstacles); per step, ``certify(x_k, u_o, k)`` returns a ``Decision`` with the input to apply.

RSCA, step k (operating mode):
1. ``x̂_{k+1} = A x_k + B u_o + E psi_k``; if ``x̂_{k+1} ∉ X_{k+1} ⊖ D``: detection.
2. Supervisor TMPC from ``x̂_{k+1}``; infeasible (or unverified, or a solver error, or over the time
   budget): detection. Feasible: apply ``u_o`` and store ``ū*_{0|k}``, ``x̄*_{0|k}``.
3. On detection: apply the backup ``ū*_{0|k-1} + K (x_k - x̄*_{0|k-1})`` (Corollary: it lies in U
   and keeps ``x_{k+1} ∈ X_{k+1}``) and switch to Controller mode.
4. Controller mode: the Controller TMPC (horizon N-1) from ``x_k``; apply
   ``ũ*_0 + K (x_k - x̃*_0)``. Its feasibility at k+1 and after follows from the Theorem.

Several terminal sets, chosen per step (issue 12). The design holds a family of terminal sets
(the paper's two edge bands, a centre band, ...). A terminal set X_N^j may end a plan whose last
state is at step t only if it is *admissible at t*: ``X_N^j ⊆ X_τ ⊖ Z`` for every τ ≥ t of the
(padded) schedule; admissibility is monotone in t (once admissible, admissible for every later
plan end). The Supervisor certifies ``u_o`` if *some* alternative and admissible terminal set give
a feasible, verified plan (the last successful pair is tried first, so the usual cost is one QP);
the plan records both. Why the proofs still hold with a per-step choice:

- Corollary (safety at the detection): it uses only ``ū*_{0|k-1}``, ``x̄*_{0|k-1}``, Z and the stage
  constraint on ``x̄*_{1|k-1}``, i.e. the alternative of that plan, whose X_{k+1} lies inside the
  free road. Nothing depends on which terminal set the plan ended in.
- Theorem (recursive feasibility): the candidate for the Controller at k+1 is the Supervisor plan
  of k-1 shifted, in the *same* alternative and ending in the *same* terminal set at the same
  absolute step k+N (admissible there, since the Supervisor checked it). Shifting a Controller
  plan again keeps its last state x̃_{N-1} ∈ X_N^j as a stage state at step t (in X_t ⊖ Z because
  X_N^j is admissible at t) and appends ``K (x - x_sr)`` (+ ``F psi``), which keeps the new last
  state in X_N^j (robust positive invariance under D ⊕ E Psi) at step t + 1, where X_N^j is still
  admissible (monotonicity). So the Controller keeps the alternative and terminal set of the plan
  it took over and tries those first; it may switch to another pair only if that pair is
  admissible and gives a verified plan, which is then a valid candidate for the next step by the
  same argument.
- Alternatives: each alternative's X_t is a box inside the free (non-convex) road at every step,
  so any of them is safe; refreshed alternatives (moving obstacles predicted again) keep their
  labels and may only grow, so a stored plan stays feasible in its alternative.

Safety with no QP at all (``plan_book.py``). The filter keeps the Theorem's candidate as data:
the last verified plan (the Supervisor's, or the Controller's, or the one found at reset), with
its alternative and terminal set. Whenever the Controller's QP gives no verified plan (infeasible,
unverified, a solver error, a time-out) the filter applies the candidate shifted to the current
step, ``ū_j + K (x_k - x̄_j)``, and past the plan's end the terminal law of its terminal set; each
candidate step is verified against the current schedule before it is used. A solver that never
answers therefore keeps the car safe for the whole episode; ``controller_failure`` means that no
valid candidate exists either (impossible in exact arithmetic for the RSCA). The SCA baselines
have no tube and no terminal set, hence no such candidate: their Controller failures keep the
paper's meaning. Time-outs are reported as ``solver_status == "timeout"`` and counted apart.

Between samples (``between.py``). With a schedule whose ``between`` names e_y, each row bounds
e_y over the whole step ``[t, t + ts]`` (obstacles swept over it, ``corridors.py``), the sample
bounds are the intersection of the two rows a sample belongs to, and every step the filter
applies or plans is checked between its samples as well: the agent's step in the pre-check, each
stage of each verified plan (with the tube's reach), each candidate step. The proofs above hold
unchanged for the sample constraints; the checks between samples are verified, plan by plan, so
the Corollary's backup step (stage 0 of the Supervisor plan, checked with Z ⊕ D) and the
candidate's steps (checked with Z) inherit them. Terminal sets are placed inside the room the QPs
keep for the motion between samples (``design_tube_mpc(between=...)``).

How a step flows, from ``SafetyWrapper.step`` to the QP and back: the wrapper reads the action
once, maps it to ``u_o`` and reads ``x_k``; the adapter may refresh the schedule (traffic), and
``certify(x_k, u_o, k, schedule)`` binds it (``_bind``: stacked bounds per alternative), runs the
pre-check (``_precheck``: x̂_{k+1} ∈ X_{k+1} ⊖ D and the step between its samples), then the
Supervisor QPs over (alternative, terminal) pairs (``_try`` -> ``CondensedMPC.solve``, which
verifies each answer; ``_plan_between_ok``). A verified plan certifies ``u_o`` and becomes the
plan book's candidate; otherwise ``_detect`` applies the backup and the mode turns to
"controller", where each step tries the Controller QPs from the candidate's pair first and falls
back on the candidate itself (``_candidate``). The ``Decision`` goes back to the wrapper, which
sends exactly the certified action (or the filter's input) to the env and runs the monitor.

Edge cases (each tested):
- Detection at k = 0 (no previous plan): ``reset`` solves the Controller TMPC from ``x_0`` and
  raises ``InfeasibleStartError`` if no alternative and admissible terminal set make it feasible,
  so a detection at k = 0 applies that Controller input ``ũ*_0 + K (x_0 - x̃*_0)``.
- Controller QP without a verified answer: the RSCA applies the candidate (above). No valid
  candidate either (impossible in theory; a schedule that shrinks X_t for planned steps breaks
  the assumption on purpose in the tests): counted in ``controller_failures``, and the most
  recent plan covering step k is applied, clipped to U. Never the raw input.
- Solver error / exception / non-finite output: treated as infeasible (a detection in operating mode).
- Operating input NaN/inf or of the wrong shape: ``ValueError`` before any state changes. Outside
  U: clipped to U (``input_policy="clip"``, reported in ``Decision.clipped``) or ``ValueError``.

Hand-back (``handback``): ``"never"`` (the paper) keeps the Controller until the episode ends.
``"certified"`` returns control to the operating controller as soon as the Supervisor certifies
its proposed input from the current state again. This keeps the guarantee: a certified step
stores a fresh Supervisor plan, which is exactly the situation of normal operation, so the
Corollary and the Theorem apply again from that step on (the backup at the next detection comes
from that plan). In Controller mode the Supervisor is tried only with the Controller's pair and
the last certified one (at most two QPs a step).

The SCA baselines (``SCA``, ``SCAx0``) use the nominal model, no tube, no terminal set, and the
open-loop backup ``ū*_{0|k-1}``; see their constructors for how their Controllers differ.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence

import numpy as np

from .alternatives import BoundAlternative, TerminalSteps
from .between import BetweenSamples
from .decision import MODES, Decision, FilterStats
from .design import RSCADesign, ensure_verified
from .mpc import ARITHMETIC_MARGIN, SOLVER_MARGIN, CondensedMPC, MPCSolution
from .plan_book import Plan, TerminalLaw, candidate_step
from .qp import INF, QPBackend
from .schedule import ConstraintSchedule, InfeasibleStartError, as_alternatives
from .sets import Box

__all__ = [
    "MODES",
    "RSCA",
    "SCA",
    "ConstraintSchedule",
    "Decision",
    "InfeasibleStartError",
    "SCAx0",
    "SafetyFilter",
]


SolverSpec = str | Callable[[str], QPBackend]


class SafetyFilter:
    """Supervisor + backup + Controller. Use the ``RSCA``, ``SCA`` or ``SCAx0`` constructors.

    ``solver``: a backend name ("daqp", "piqp") or a factory ``role -> QPBackend`` called once
    per problem ("supervisor" or "controller"), e.g. to inject faults in tests.

    Readings of the SCA, for the reproduction experiments (``scripts/sca_readings.py``; the
    defaults are the paper's): ``controller_x0`` "free" (``x_0 = x_k`` unconstrained) or "fixed"
    (``x_k ∈ X_k`` required, ``SCAx0``); ``controller_horizon`` (default N - 1); ``backup_step``:
    the backup applies input ``backup_step`` of the last Supervisor plan (0: ``ū*_{0|k-1}``, 1: the
    off-by-one reading ``ū*_{1|k-1}``); ``nominal_terminal``: the SCA's plans end in the
    design's terminal sets too.
    """

    _mpc_class: type[CondensedMPC] = CondensedMPC  # the problems' class (a seam for tests)

    def __init__(
        self,
        design: RSCADesign,
        *,
        robust: bool,
        solver: SolverSpec = "daqp",
        handback: str = "never",
        input_policy: str = "clip",
        time_budget_s: float | None = None,
        controller_x0: str = "free",
        controller_horizon: int | None = None,
        backup_step: int = 0,
        nominal_terminal: bool = False,
    ) -> None:
        if handback not in ("never", "certified"):
            raise ValueError(f"handback must be 'never' or 'certified', got {handback!r}")
        if input_policy not in ("clip", "reject"):
            raise ValueError(f"input_policy must be 'clip' or 'reject', got {input_policy!r}")
        if time_budget_s is not None and not time_budget_s > 0:
            raise ValueError(f"time_budget_s must be > 0 seconds, got {time_budget_s!r}")
        if controller_x0 not in ("free", "fixed"):
            raise ValueError(f"controller_x0 must be 'free' or 'fixed', got {controller_x0!r}")
        if robust and (controller_x0 != "free" or backup_step != 0 or nominal_terminal):
            raise ValueError("controller_x0, backup_step and nominal_terminal are readings of the SCA only")
        N = design.horizon
        L_ctl = N - 1 if controller_horizon is None else int(controller_horizon)
        if not 2 <= L_ctl <= N:
            raise ValueError(f"controller_horizon must be in [2, N = {N}], got {controller_horizon!r}")
        if backup_step not in (0, 1):
            raise ValueError(f"backup_step must be 0 (the paper) or 1, got {backup_step!r}")
        if not (isinstance(solver, str) or callable(solver)):
            raise TypeError(f"solver must be a backend name or a factory role -> QPBackend, got {solver!r}")
        if robust:
            ensure_verified(design)  # every design, fresh or loaded or built by hand, before any use
        self.design, self.robust, self.handback = design, robust, handback
        self.input_policy, self.time_budget_s = input_policy, time_budget_s
        self.solver = solver
        self.controller_x0, self.backup_step, self.nominal_terminal = controller_x0, backup_step, nominal_terminal
        self._L_ctl = L_ctl
        model = design.model
        self.A, self.B, self.E, self.K = model.A, model.B, model.E, design.K
        self.n, self.m, self.p = model.n, model.m, model.p
        self.N = design.horizon
        self.U: Box = design.U
        self._U_lb, self._U_ub = design.U.lb, design.U.ub
        self._u1 = (float(design.U.lb[0]), float(design.U.ub[0])) if self.m == 1 else None
        with_terminal = robust or nominal_terminal
        self.terminal_names: tuple[str | None, ...] = tuple(design.terminal_sets) if with_terminal else (None,)
        if with_terminal and not self.terminal_names:
            raise ValueError("the RSCA needs a design with at least one terminal set")
        # stage windows of the four problems (first stage index, count) and the step of stage 0
        if robust:
            self._sup_stages, self._ctl_stages = (0, N), (0, L_ctl)
        else:
            end = 1 if nominal_terminal else 0  # with a terminal set the last state is not a stage
            self._sup_stages = (1, N - end)
            self._ctl_stages = (1, L_ctl - end) if controller_x0 == "free" else (1, L_ctl - 1 - end)
        self._boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name in self.terminal_names:
            if name is not None:
                lb, ub = design.terminal_sets[name].bounding_box()
                self._boxes[name] = (lb, ub)
        self._sup: dict[str | None, CondensedMPC] = {}
        self._tile_cache: dict[int, dict[str, np.ndarray]] = {}
        self._psi_source: np.ndarray | None = None
        self._ctl: dict[str | None, CondensedMPC] = {}
        self.schedule: ConstraintSchedule | None = None
        self.alternatives: tuple[ConstraintSchedule, ...] = ()
        self.stats = FilterStats()
        self._source = None
        self._book: Plan | None = None  # the last verified plan: the Theorem's candidate (plan_book.py)
        self._between: BetweenSamples | None = None  # continuous-time checks of the bound schedule
        self._between_checks: dict[int, BetweenSamples] = {}
        self._law = TerminalLaw(self.A, self.B, self.E, self.K, design.F, design.safe_references) if robust else None

    # ------------------------------------------------------------- problems
    def _backend(self, role: str) -> str | QPBackend:
        return self.solver if isinstance(self.solver, str) else self.solver(role)

    def _problems(self, terminal: str | None) -> tuple[CondensedMPC, CondensedMPC]:
        if terminal not in self._sup:
            d = self.design
            if self.robust:
                T = d.terminal_sets[terminal]
                common = dict(initial_set=d.Z, terminal_set=T)
                u_sup, u_ctl, P = d.U_supervisor, d.U_controller, d.P
            else:  # Nezami 2021: nominal model, no tightening, no terminal set (unless read so)
                T = None if terminal is None else d.terminal_sets[terminal]
                common = dict(initial_set=None, terminal_set=T)
                u_sup = u_ctl = d.U
                P = d.Q if T is None else d.P
            self._sup[terminal] = self._mpc_class(
                d.model,
                self.N,
                d.Q,
                d.R,
                P,
                u_sup,
                **common,
                stages=self._sup_stages,
                solver=self._backend("supervisor"),
            )
            self._ctl[terminal] = self._mpc_class(
                d.model,
                self._L_ctl,
                d.Q,
                d.R,
                P,
                u_ctl,
                **common,
                stages=self._ctl_stages,
                solver=self._backend("controller"),
            )
        return self._sup[terminal], self._ctl[terminal]

    # ------------------------------------------------------------ schedules
    def _tiles(self, T_pad: int) -> dict[str, np.ndarray]:
        """The box bounds of Z and D tiled over ``T_pad`` steps (flat ``(T_pad * n,)``), cached."""
        t = self._tile_cache.get(T_pad)
        if t is None:
            d = self.design
            boxes = {"Z": d.Z_box, "D": d.D} if self.robust else {}
            t = {f"{k}_{side}": np.tile(getattr(b, side), T_pad) for k, b in boxes.items() for side in ("lb", "ub")}
            self._tile_cache[T_pad] = t
        return t

    def _bind(self, schedule, start: int = 0, alts: tuple[ConstraintSchedule, ...] | None = None) -> None:
        """Prepare the alternatives' bounds and the admissibility of every terminal set.

        All alternatives at once, as stacked arrays ``(n_alt, T_pad, n)`` (a refreshed traffic
        schedule is bound every step, so this is on the hot path): the same elementwise
        operations per entry as one alternative at a time, hence the same bits.
        """
        alts = as_alternatives(schedule) if alts is None else alts
        n = self.n
        if alts[0].lb.shape[1] != n:
            raise ValueError(f"schedule has state dimension {alts[0].lb.shape[1]}, the model has n = {n}")
        d = self.design
        pad = self.N + 2
        with_terminal = self.robust or self.nominal_terminal
        names_of = []
        for a in alts:
            allowed = a.terminals
            if with_terminal and allowed is not None:
                unknown = [t for t in allowed if t not in d.terminal_sets]
                if unknown:
                    raise ValueError(f"unknown terminal set {unknown[0]!r}; the design has {sorted(d.terminal_sets)}")
            names_of.append(
                tuple(t for t in self.terminal_names if allowed is None or t in allowed) if with_terminal else (None,)
            )
        T0 = alts[0].T
        T_pad, n_alt = T0 + pad, len(alts)
        raw_lb, raw_ub = np.empty((n_alt, T_pad, n)), np.empty((n_alt, T_pad, n))
        for i, a in enumerate(alts):  # padded: the last bounds repeat
            raw_lb[i, :T0], raw_lb[i, T0:] = a.lb, a.lb[-1]
            raw_ub[i, :T0], raw_ub[i, T0:] = a.ub, a.ub[-1]
        for r in (raw_lb, raw_ub):  # ±inf -> ±INF (what the solvers read as none)
            np.minimum(r, INF, out=r)
            np.maximum(r, -INF, out=r)
        between = self._between_bounds(alts, raw_lb, raw_ub)
        # elementwise work on flat (n_alt, T_pad * n) views with tiled vectors: the same operations
        # per entry as broadcasting an (n,) vector, several times faster for a short last axis
        tile = self._tiles(T_pad)
        rl, ru = raw_lb.reshape(n_alt, -1), raw_ub.reshape(n_alt, -1)
        if self.robust:
            tl = (rl - tile["Z_lb"]).reshape(n_alt, T_pad, n)  # X_t ⊖ Z
            tu = (ru - tile["Z_ub"]).reshape(n_alt, T_pad, n)
            pu, pl = ru - tile["D_ub"], rl - tile["D_lb"]  # X_t ⊖ D
        else:
            tl, tu = raw_lb, raw_ub
            pu, pl = ru.copy(), rl.copy()
        pu -= ARITHMETIC_MARGIN
        pl += ARITHMETIC_MARGIN
        if between is not None:  # room for the plans' motion between samples (between.py)
            self._make_room(tl, tu)
        # the pre-check boxes [lb; ub] per step, (T_pad, n_alt, 2, n): one step's block is contiguous
        pre = np.empty((T_pad, n_alt, 2, n))
        pre[:, :, 0] = pl.reshape(n_alt, T_pad, n).transpose(1, 0, 2)
        pre[:, :, 1] = pu.reshape(n_alt, T_pad, n).transpose(1, 0, 2)
        # the first step (from ``start``) whose stage box is empty, per alternative
        crossed = (tl[:, start:] > tu[:, start:]).reshape(n_alt, -1)  # (n_alt, (T_pad - start) n)
        has_blocked = crossed.any(axis=1)
        first_blocked = crossed.argmax(axis=1) // n + start
        stage_lb = np.minimum(tl + SOLVER_MARGIN, INF)
        stage_ub = np.maximum(tu - SOLVER_MARGIN, -INF)
        prepared = []
        for i, a in enumerate(alts):
            prepared.append(
                BoundAlternative(
                    label=a.label,
                    terminals=names_of[i],
                    raw_lb=raw_lb[i],
                    raw_ub=raw_ub[i],
                    stage_lb=stage_lb[i],
                    stage_ub=stage_ub[i],
                    tight_lb=tl[i],
                    tight_ub=tu[i],
                    t_min=TerminalSteps(names_of[i], tl[i], tu[i], self._boxes, tile),
                    empty_at=int(first_blocked[i]) if has_blocked[i] else None,
                    between_lb=None if between is None else between[0][i],
                    between_ub=None if between is None else between[1][i],
                )
            )
        self._alts = prepared
        self._by_label = {a.label: i for i, a in enumerate(prepared)}
        # every live (alternative, terminal) pair in the default order
        self._pairs = [(i, t) for i, a in enumerate(prepared) if a.empty_at is None for t in a.terminals]
        self._pre_all = pre
        self._combo_cache: dict = {}
        self._n_alt = n_alt
        psi = alts[0].psi
        last = self._psi_source
        # a refreshed schedule usually keeps the preview: reuse the padded one if the values are
        # equal (compared with our own copy, so an array edited in place is never stale)
        if last is None or psi.shape != last.shape or not np.array_equal(psi, last):
            self._psi = np.vstack([psi, np.zeros((pad, psi.shape[1]))])  # padded: a straight road
            self._psi.setflags(write=False)  # plans keep views of it (never edited, only replaced)
            self._Epsi = self._psi @ self.E.T  # (T_pad, n): the preview's effect on x̂
            self._psi_source = psi.copy()
        self._T = T0 + pad
        self._source = schedule
        self.alternatives = alts
        self.schedule = alts[0]

    def _between_bounds(self, alts, raw_lb: np.ndarray, raw_ub: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Continuous time (``between.py``): the interval bounds ``I_t`` (..., T_pad) of the schedule's
        ``between`` component, whose rows bound it over ``[t, t + ts]``; the raw bounds of that
        component become the sample bounds ``I_{t-1} ∩ I_t`` (in place). ``None``: sampled only."""
        between = alts[0].between if self.robust else ()  # the SCAs keep the paper's sampled semantics
        if not between:
            self._between = None
            return None
        if len(between) != 1:
            raise ValueError(f"between-sample bounds are supported on one state component, got {between}")
        c = between[0]
        chk = self._between_checks.get(c)
        if chk is None:
            chk = self._between_checks[c] = BetweenSamples(self.design, c)
        self._between = chk
        ilb, iub = raw_lb[..., c].copy(), raw_ub[..., c].copy()
        np.maximum(ilb[..., :-1], ilb[..., 1:], out=raw_lb[..., 1:, c])
        np.minimum(iub[..., :-1], iub[..., 1:], out=raw_ub[..., 1:, c])
        return ilb, iub

    def _make_room(self, tl: np.ndarray, tu: np.ndarray) -> None:
        """Move the stage bounds (X_t ⊖ Z) of the between component in by the plans' room (in place)."""
        chk = self._between
        tl[..., chk.c] += chk.room_down
        tu[..., chk.c] -= chk.room_up

    def _plan_between_ok(self, role: str, i: int, sol: MPCSolution, k: int) -> bool:
        """A verified plan of ``role`` at step k in alternative i also holds between its samples."""
        a = self._alts[i]
        base = k + 1 if role == "supervisor" else k
        L = sol.u_bar.shape[0]
        return self._between.plan_ok(
            sol.x_bar[:L],
            sol.u_bar,
            self._psi[base : base + L],
            a.between_lb[base : base + L],
            a.between_ub[base : base + L],
            from_backup=role == "supervisor",
        )

    def _pair(self, labelled: tuple[str, str | None] | None) -> tuple[int, str | None] | None:
        """The live (alternative index, terminal) pair of a (label, terminal) pair, if any."""
        if labelled is None:
            return None
        i = self._by_label.get(labelled[0])
        if i is None or self._alts[i].empty_at is not None or labelled[1] not in self._alts[i].t_min:
            return None
        return (i, labelled[1])

    def _combos(self, first: tuple[str, str | None] | None, only: tuple | None = None):
        """(alternative index, terminal) pairs in the order to try: ``first`` (if still known),
        then every other live pair (or only those in ``only``); dead alternatives are skipped.
        Cached per bound schedule (a tuple, never edited)."""
        key = (first, only)
        got = self._combo_cache.get(key)
        if got is not None:
            return got
        head = []
        for c in (first, *(only or ())):
            pair = self._pair(c)
            if pair is not None and pair not in head:
                head.append(pair)
        got = tuple(head) if only is not None else tuple(head + [c for c in self._pairs if c not in head])
        self._combo_cache[key] = got
        return got

    def preview(self, k: int) -> np.ndarray:
        """psi_k (p,): the preview of step k in the bound schedule (what x̂_{k+1} was predicted with)."""
        if self.schedule is None:
            raise RuntimeError("call reset(x0, schedule) first")
        return self._psi[k]

    def admissible_from(self, corridor: str, terminal: str | None) -> float:
        """The first plan-end step at which ``terminal`` is admissible in the alternative labelled
        ``corridor`` of the bound schedule (``inf``: never; 0 for the SCA, which has no terminal set)."""
        i = self._by_label.get(corridor)
        if i is None:
            raise KeyError(f"no alternative labelled {corridor!r}; the schedule has {sorted(self._by_label)}")
        return self._alts[i].t_min[terminal]

    # ---------------------------------------------------------------- solves
    def _solve(
        self, role: str, i: int, terminal: str | None, x_init: np.ndarray, k: int
    ) -> tuple[MPCSolution | None, str]:
        """One attempt of ``role`` at step k in alternative i with ``terminal``; ``None`` if the
        pair is not admissible (no QP solved)."""
        a = self._alts[i]
        sup = role == "supervisor"
        mpc = self._problems(terminal)[0 if sup else 1]
        first, count = self._sup_stages if sup else self._ctl_stages
        base = k + 1 if sup else k  # the step of the plan's state 0
        end = base + mpc.L  # the step of the plan's last state
        if end < a.t_min[terminal]:
            return None, "inadmissible"
        s0 = base + first
        lb = a.stage_lb[s0 : s0 + count]
        ub = a.stage_ub[s0 : s0 + count]
        psi = self._psi[base : base + mpc.L]
        return mpc.solve(x_init, lb, ub, psi, shrunk=True), ""

    def _try(self, role: str, combos, x_init: np.ndarray, k: int, budget: list) -> tuple[Plan | None, str, int]:
        """The first verified plan over ``combos``; returns (plan, last status, QPs solved)."""
        status, solves = "inadmissible", 0
        for i, term in combos:
            if budget[1] is not None and budget[0] > budget[1]:
                return None, "timeout", solves
            sol, why = self._solve(role, i, term, x_init, k)
            if sol is None:
                continue
            solves += 1
            budget[0] += sol.solve_time_s
            status = sol.status
            if sol.feasible and self._between is not None and not self._plan_between_ok(role, i, sol, k):
                status = "unverified"  # it would leave the corridor between two samples
                continue
            if sol.feasible:
                if budget[1] is not None and budget[0] > budget[1]:
                    return None, "timeout", solves
                return Plan(k, sol, role, self._alts[i].label, term), status, solves
        return None, status, solves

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
        self._bind(schedule)
        bound = self.schedule
        self.schedule = None
        inside = [i for i, a in enumerate(self._alts) if np.all(x0 >= a.raw_lb[0]) and np.all(x0 <= a.raw_ub[0])]
        if not inside:
            raise InfeasibleStartError(self._why_outside(x0))
        combos = [c for c in self._combos(None) if c[0] in inside]
        plan, status, _ = self._try("controller", combos, x0, 0, [0.0, None])
        if plan is None:
            raise InfeasibleStartError(self._why_infeasible(x0, status))
        self._ctl_plan = self._book = plan
        self.schedule = bound

    def _why_outside(self, x0: np.ndarray) -> str:
        """Why ``x0`` lies outside X_0 of every alternative: the components it violates, per alternative."""
        parts = []
        for a in self._alts:
            name = f"corridor {a.label!r}" if a.label else "the schedule"
            bad = [
                f"x0[{i}] = {x0[i]:.6g} not in [{a.raw_lb[0][i]:.6g}, {a.raw_ub[0][i]:.6g}]"
                for i in range(self.n)
                if not a.raw_lb[0][i] <= x0[i] <= a.raw_ub[0][i]
            ]
            parts.append(f"{name}: " + ", ".join(bad))
        return f"initial state {x0} is outside X_0 of every alternative: " + "; ".join(parts)

    def _why_infeasible(self, x0: np.ndarray, status: str) -> str:
        """A one-paragraph reason naming the blocking step of every alternative."""
        ts = self.design.model.ts
        parts = []
        for a in self._alts:
            name = f"corridor {a.label!r}" if a.label else "the schedule"
            if a.empty_at is not None:
                parts.append(f"{name} is narrower than the tube at step {a.empty_at} (t = {a.empty_at * ts:.1f} s)")
                continue
            finite = [t for t in a.t_min.values() if t != math.inf]
            if not finite:
                parts.append(f"{name}: no terminal set is admissible at any step (the road ends blocked)")
            elif min(finite) > self._L_ctl:
                t = min(finite)
                parts.append(
                    f"{name}: no terminal set is admissible before step {t} (t = {t * ts:.1f} s), beyond "
                    f"the Controller's horizon of {self._L_ctl} steps"
                )
            else:
                parts.append(f"{name}: the Controller MPC is infeasible from x0")
        return f"no verified safe continuation from the initial state {x0} (last solver status {status}): " + "; ".join(
            parts
        )

    # ------------------------------------------------------------ sub-steps
    def _feedback(self, plan_u: np.ndarray, plan_x: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``ū + K (x - x̄)`` for the tube filter, the open-loop ``ū`` for the SCA."""
        if self.robust:
            return plan_u + self.K @ (x - plan_x)
        return plan_u.copy()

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
        status = "not solved"
        if self.mode == "operating" or self.handback == "certified":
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
                return self._record(
                    Decision(
                        "operating",
                        False,
                        u_o,
                        u_o.copy(),
                        True,
                        status,
                        budget[0],
                        plan.sol,
                        clipped,
                        plan_role="supervisor",
                        plan_step=k,
                        terminal=plan.terminal,
                        corridor=plan.corridor,
                        qp_solves=solves,
                    )
                )
            if self.mode == "operating":
                return self._record(self._detect(x_k, u_o, k, status, budget[0], clipped, solves))
        # the Controller tries the pair of the plan it follows first: the backup plan's right after
        # a detection (the Theorem's candidate lives there), then its own last plan's
        book = self._book
        head = (book.corridor, book.terminal) if book is not None else self._last_sup
        combos = self._combos(head)
        if self.controller_x0 == "fixed":  # the literal SCA Controller: x̃_0 = x_k must lie in X_k
            a = self._alts
            combos = [c for c in combos if np.all(x_k >= a[c[0]].raw_lb[k]) and np.all(x_k <= a[c[0]].raw_ub[k])]
        ctl_budget = [0.0, self.time_budget_s]
        plan, st, n = self._try("controller", combos, x_k, k, ctl_budget)
        if not combos:
            st = "infeasible"
        budget[0] += ctl_budget[0]
        solves += n
        if plan is not None:
            self._ctl_plan = self._book = plan
            u = self._feedback(plan.sol.u0, plan.sol.x0, x_k)
            return self._record(
                Decision(
                    "controller",
                    False,
                    u_o,
                    u,
                    True,
                    st,
                    budget[0],
                    plan.sol,
                    clipped,
                    plan_role="controller",
                    plan_step=k,
                    terminal=plan.terminal,
                    corridor=plan.corridor,
                    qp_solves=solves,
                )
            )
        if self.robust and book is not None:
            got = self._candidate(book, k)
            if got is not None:  # no verified QP answer: the Theorem's candidate, with no QP at all
                u_bar, x_bar = got
                return self._record(
                    Decision(
                        "controller",
                        False,
                        u_o,
                        self._feedback(u_bar, x_bar, x_k),
                        True,
                        st,
                        budget[0],
                        book.sol,
                        clipped,
                        plan_role=book.role,
                        plan_step=book.k,
                        terminal=book.terminal,
                        corridor=book.corridor,
                        qp_solves=solves,
                        candidate=True,
                    )
                )
        u = self._fallback(x_k, k)
        return self._record(
            Decision(
                "controller",
                False,
                u_o,
                u,
                False,
                st,
                budget[0],
                None,
                clipped,
                controller_failure=True,
                qp_solves=solves,
            )
        )

    def _candidate(self, plan: Plan, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The Theorem's candidate ``(ū, x̄)`` at step k from ``plan``, verified (``plan_book.py``)."""
        i = self._by_label.get(plan.corridor)
        if i is None:
            return None
        d = self.design
        U = d.U_controller
        a, chk, psi = self._alts[i], self._between, self._psi
        between = None
        if chk is not None:

            def between(x: np.ndarray, u: np.ndarray, t: int, from_backup: bool) -> bool:
                lo, hi = a.between_lb[t : t + 1], a.between_ub[t : t + 1]
                return chk.plan_ok(x[None], u[None], psi[t : t + 1], lo, hi, from_backup)

        return candidate_step(plan, k, a, self._law, psi, d.psi_bound, U.lb, U.ub, between)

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
        j = self.backup_step if plan.role == "supervisor" else 0
        u = self._feedback(plan.u_bar[j], plan.x_bar[j], x_k)
        self.mode = "controller"
        self.stats.detections += 1
        if self.stats.first_detection_step is None:
            self.stats.first_detection_step = k
        return Decision(
            "backup",
            True,
            u_o,
            u,
            True,
            status,
            t,
            plan.sol,
            clipped,
            plan_role=plan.role,
            plan_step=plan.k,
            terminal=plan.terminal,
            corridor=plan.corridor,
            qp_solves=solves,
        )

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


def RSCA(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The robust safe control architecture: Supervisor TMPC, tube backup, Controller TMPC."""
    return SafetyFilter(design, robust=True, **kwargs)


def SCA(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The non-robust baseline of Nezami 2021 as we read it by default (``filter="sca"``): nominal
    MPCs, open-loop backup ``ū*_{0|k-1}``, no tightening, no terminal set. Supervisor: ``x_0 = x̂``,
    ``x_i ∈ X_{k+1+i}`` for i = 1..N. Controller (horizon N-1): ``x_0 = x_k`` *free of constraints*
    and ``x_i ∈ X_{k+i}`` for i = 1..N-1, so it plans a way back even from a state that grazes X_k."""
    return SafetyFilter(design, robust=False, **kwargs)


def SCAx0(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The SCA read literally (``filter="sca-x0"``): the paper's Controller (CMPC) with Z = D = {0},
    i.e. ``x̃_0 = x_k`` and ``x̃_i ∈ X_{k+i}`` for i = 0..N-2 (so a state outside X_k makes the
    Controller infeasible, the paper's measure of failure); Supervisor and backup as ``SCA``."""
    return SafetyFilter(design, robust=False, controller_x0="fixed", **kwargs)
