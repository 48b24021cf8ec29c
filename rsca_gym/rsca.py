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

Terminal conditions that follow the road (``reference_path.py``, issue 24). A fixed terminal set
must fit every later X_τ, so one narrow place beyond the horizon (a slalom's next gate) excludes
every band. Where no fixed set is admissible at the end of the Controller's first plan
(``reference_paths="auto"``, the default; ``"always"``, ``"never"``), ``reset`` plans per
alternative a *reference path* r_t over the whole padded episode, a nominal trajectory with
``r_t ⊕ Ω ⊆ X_t ⊖ Z``, ``v_t ⊕ KΩ ⊆ U ⊖ KZ ⊖ KD`` and the between-sample rows posed;
the terminal ``"path"`` (``PATH``) then asks ``x̄_L ∈ r_{t_L} ⊕ Ω`` and is admissible at every step
of its alternative. The proofs above hold with it: the Corollary does not look at the terminal
condition; in the Theorem the appended candidate input is the tracking law ``v_t + K (x̄ - r_t)``,
under which ``x̄ - r_t`` evolves by ``A_K`` and stays in the positively invariant Ω, so the
candidate's states stay in ``r_t ⊕ Ω ⊆ X_t ⊖ Z`` and its inputs in U ⊖ KZ ⊖ KD for as long as the
episode runs (the path absorbs the preview exactly: no bound Ψ is needed); refreshed corridors
keep their labels and only grow, so a path stays valid, and a changed preview drops the paths
(never used stale); the hand-back argument is unchanged. A refusal then says that *no safe path
exists for the tube* in any alternative and names the first blocked step (bisection over the
prefix length; the wrapper's adapter names the obstacles there).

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

The SCA baselines (``SCA``, ``SCAx0``, ``sca.py``) use the nominal model, no tube, no terminal
set, and the open-loop backup ``ū*_{0|k-1}``; see their constructors for how their Controllers
differ. Where the code lives: ``safety_filter.py`` (the template every filter follows),
``binding.py`` (the schedule), ``roles.py`` (the Supervisor's and the Controller's problems),
``plan_book.py`` (the candidate), ``between.py`` (between samples); this module is the tube
filter's hooks.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np

from .decision import MODES, Decision
from .design import RSCADesign, ensure_verified
from .plan_book import Plan, TerminalLaw, candidate_step
from .reference_path import PATH, PathProblem, blocked_step, path_shape, plan_path
from .safety_filter import SafetyFilter
from .sca import SCAFilter
from .schedule import ConstraintSchedule, InfeasibleStartError

__all__ = [
    "MODES",
    "REFERENCE_PATHS",
    "RSCA",
    "SCA",
    "ConstraintSchedule",
    "Decision",
    "InfeasibleStartError",
    "RSCAFilter",
    "SCAFilter",
    "SCAx0",
    "SafetyFilter",
]


REFERENCE_PATHS = ("auto", "always", "never")  # when the RSCA plans reference paths at reset


class RSCAFilter(SafetyFilter):
    """The robust safe control architecture: tube Supervisor, tube backup, tube Controller and the
    Theorem's candidate when no QP answers (module docstring). Keyword arguments: ``SafetyFilter``'s."""

    robust = True
    _holds_between = True  # a schedule's ``between`` bounds are checked (continuous time)

    def __init__(self, design: RSCADesign, *, reference_paths: str = "auto", **kwargs) -> None:
        if reference_paths not in REFERENCE_PATHS:
            raise ValueError(f"reference_paths must be one of {REFERENCE_PATHS}, got {reference_paths!r}")
        ensure_verified(design)  # every design, fresh or loaded or built by hand, before any use
        super().__init__(design, **kwargs)
        self.reference_paths = reference_paths
        self._law = TerminalLaw(self.A, self.B, self.E, self.K, design.F, design.safe_references, self._paths)

    def _problem_data(self, terminal: str | None):
        d = self.design
        assert terminal is not None  # every tube plan ends in a terminal set
        T = path_shape(d).Omega if terminal == PATH else d.terminal_sets[terminal]
        common = dict(initial_set=d.Z, terminal_set=T)
        return common, d.U_supervisor, d.U_controller, d.P

    def _plan_paths(self, x0: np.ndarray, everywhere: bool) -> bool:
        """A reference path per live alternative (``reference_path.py``), from x0 where one exists
        (it is then itself a Controller plan at reset). ``"auto"``: first one path, in the first
        alternative (the widest corridor) where no fixed terminal set is admissible at the end of
        the Controller's first plan; then (``everywhere``, when that gave no plan from x0) in all
        the others; ``"always"``: everywhere at once (more room for the agent, a dearer reset)."""
        if self.reference_paths == "never" or (everywhere and self.reference_paths == "always"):
            return False
        d = self.design
        shape = path_shape(d)
        chk = self._between
        U = d.U_supervisor
        planned = False
        for a in self._alts:
            if a.empty_at is not None or a.label in self._paths or a.label in self._no_path:
                continue  # (each alternative is tried once per reset)
            if self.reference_paths == "auto" and not everywhere:
                fixed = [a.t_min[t] for t in a.terminals if t != PATH]
                if fixed and min(fixed) <= self._L_ctl:
                    continue
            between = None if chk is None else (chk, a.between_lb, a.between_ub)
            prob = PathProblem(
                d.model, d.K, d.Q, d.R, shape, a.tight_lb, a.tight_ub, U.lb, U.ub, self._psi, between, x0
            )
            planned = True
            path = plan_path(prob)  # from x0: then it is itself a Controller plan at reset
            if path is None:  # from anywhere (a start outside the path's box at step 0)
                path = plan_path(replace(prob, x0=None))
            if path is None:
                self._no_path[a.label] = partial(blocked_step, prob)  # bisected only if the episode is refused
            else:
                self._paths[a.label] = path
                if self.reference_paths == "auto" and not everywhere:
                    break  # one path (in the widest corridor that needs one) keeps resets cheap
        if planned:
            self._attach_paths()
        return planned

    _compiled_bind = True  # ``_kernels.bind_bounds`` replicates ``_tighten`` below, entry by entry

    def _tile_boxes(self) -> dict:
        return {"Z": self.design.Z_box, "D": self.design.D}

    def _tighten(self, raw_lb, raw_ub, rl, ru, tile):
        n_alt, T_pad, n = raw_lb.shape
        tl = (rl - tile["Z_lb"]).reshape(n_alt, T_pad, n)  # X_t ⊖ Z
        tu = (ru - tile["Z_ub"]).reshape(n_alt, T_pad, n)
        pu, pl = ru - tile["D_ub"], rl - tile["D_lb"]  # X_t ⊖ D
        return tl, tu, pl, pu

    def _feedback(self, plan_u: np.ndarray, plan_x: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``ū + K (x - x̄)``: the tube's feedback around the plan."""
        return plan_u + self.K @ (x - plan_x)

    def _without_qp(self, book: Plan | None, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        return None if book is None else self._candidate(book, k)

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
            lb, ub = a.between_lb, a.between_ub
            assert lb is not None and ub is not None

            def between(x: np.ndarray, u: np.ndarray, t: int, from_backup: bool) -> bool:
                lo, hi = lb[t : t + 1], ub[t : t + 1]
                return chk.plan_ok(x[None], u[None], psi[t : t + 1], lo, hi, from_backup)

        return candidate_step(plan, k, a, self._law, psi, d.psi_bound, U.lb, U.ub, between)


def RSCA(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The robust safe control architecture: Supervisor TMPC, tube backup, Controller TMPC."""
    return RSCAFilter(design, **kwargs)


def SCA(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The non-robust baseline of Nezami 2021 as we read it by default (``filter="sca"``): nominal
    MPCs, open-loop backup ``ū*_{0|k-1}``, no tightening, no terminal set. Supervisor: ``x_0 = x̂``,
    ``x_i ∈ X_{k+1+i}`` for i = 1..N. Controller (horizon N-1): ``x_0 = x_k`` *free of constraints*
    and ``x_i ∈ X_{k+i}`` for i = 1..N-1, so it plans a way back even from a state that grazes X_k."""
    return SCAFilter(design, **kwargs)


def SCAx0(design: RSCADesign, **kwargs) -> SafetyFilter:
    """The SCA read literally (``filter="sca-x0"``): the paper's Controller (CMPC) with Z = D = {0},
    i.e. ``x̃_0 = x_k`` and ``x̃_i ∈ X_{k+i}`` for i = 0..N-2 (so a state outside X_k makes the
    Controller infeasible, the paper's measure of failure); Supervisor and backup as ``SCA``."""
    return SCAFilter(design, controller_x0="fixed", **kwargs)
