"""``SafetyWrapper``: a drop-in Gymnasium shield that certifies every action with the RSCA.

    env = rsca_gym.SafetyWrapper(gymnasium.make("rsca_gym/LaneKeeping-v0"))

Action and observation spaces are unchanged. Each ``step(action)`` asks the filter whether the
agent's action is safe and applies what the filter decides: the action itself when certified,
the backup input on a detection, the Controller MPC's input afterwards (until the Supervisor
certifies the agent again, with ``handback="certified"``).

``info["shield"]`` every step (inputs in physical units, e.g. rad):

====================  ====================================================================
key                   meaning
====================  ====================================================================
mode                  "operating" | "backup" | "controller"
intervened            the applied input is not the agent's (mode != "operating")
detection             a detection event happened at this step
u_operating           the agent's input (m,), after clipping to U
u_applied             the input sent to the env (m,)
feasible              the problem behind ``u_applied`` was solved and verified
solver_status         "optimal", "infeasible", "precheck", "timeout", "unverified", "error:..."
solve_time_s          wall time of the QP solves this step (s)
clipped               the agent's input was outside U and was clipped
controller_failure    no verified Controller plan and no valid candidate (the fallback plan was applied)
assumption_breach     this step left what the guarantee assumes: the one-step model residual
                      outside D (against this step's preview, and on a backup or candidate
                      step against the preview of the plan it follows), an obstacle outside
                      its predicted occupancy, the preview outside Psi, or a state that
                      changed between the last step (or reset) and this one
                      (``monitor.AssumptionMonitor``; never on the built-in env)
preview_breach        the re-anchored preview left the design's Psi where a plan's tail
                      relies on it (one of the causes of ``assumption_breach``)
acceleration_clipped  a component of the action the shield does not certify was changed
                      to keep the adapter's assumptions (highway-v0's acceleration, clipped
                      to the speed band: ``finalize_action``); False for the other adapters
design_switched       the filter in force changed to another design at this step (highway-v0's
                      next speed band), whose Supervisor certified the agent's input (from
                      Controller mode: whose Controller plan from this state was verified)
guard                 only with an adapter's guard (highway-v0's traffic): its report, e.g.
                      the fail-safe shield's leaders, breaches and collisions by fault
resumed               only with a guard: the filter restarted at this step after a suspension
rsca_certified        only with a guard: the filter's certificate covers this step (every step
                      of its own; a "failsafe" step only where a restarted filter adopted it)
k                     step index within the episode
episode               only on the last step: steps, interventions, detections,
                      controller_failures, timeouts, assumption_breaches, mode_steps, design_switches,
                      first_detection_step, first_detection_distance_m, intervention_rate (with a
                      guard also guard_overrides and resumes)
====================  ====================================================================

With a guard, ``mode`` may also be "failsafe": the guard replaced the filter's action (which
suspends the filter), or the filter is suspended and the guard alone certified the step; the
filter restarts (``resumed``) once the adapter's ``resume_episode`` gives a design whose
Supervisor certifies the agent's input, or whose Controller plan from the state is verified, and
the guard keeps that action. Every action sent has passed the guard.

With ``filter="none"`` the wrapper passes every action through untouched (and reports
``mode="operating"``), so trajectories equal the raw env's.

The guarantee, stated precisely: no constraint violation on any step while no assumption breach
has been reported in the episode (the tests check exactly this on every env), between the samples
too where the schedule says so (the built-in env's default ``constraint_semantics="continuous"``),
and whatever the QP solver does (a time-out, an error or no answer leaves the Theorem's candidate,
``plan_book.py``). An exception after an action was certified ends the episode for the wrapper:
the next ``step()`` raises "call reset() first" naming it.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from . import fast
from .adapters.base import ShieldAdapter
from .adapters.lane_keeping import LaneKeepingAdapter
from .decision import Decision
from .guarding import GuardedSteps
from .monitor import AssumptionMonitor
from .rsca import MODES, RSCA, SCA, InfeasibleStartError, SafetyFilter, SCAx0

__all__ = ["FILTERS", "SafetyWrapper"]

FILTERS = ("rsca", "sca", "sca-x0", "none")


def preview_outside_psi(schedule, design, k: int) -> bool:
    """Whether a preview entry from step ``k + N - 1`` on (N the design's horizon: where the
    Controller's plan ends and its terminal law takes over) lies outside ``design.psi_bound``, in
    any alternative of ``schedule`` (a ``ConstraintSchedule`` or a sequence of them)."""
    lo, hi = design.psi_bound
    start = k + design.horizon - 1
    for sc in (schedule,) if hasattr(schedule, "psi") else schedule:
        w = sc.psi[start:]
        if w.size and (w.min() < lo or w.max() > hi):
            return True
    return False


class SafetyWrapper(GuardedSteps, gym.Wrapper):
    """Shield any env an adapter describes (default: the built-in lane keeping env).

    Args:
        env: the environment to shield.
        filter: "rsca" (robust, the paper), "sca" (the non-robust baseline, its Controller's first
            state free), "sca-x0" (the SCA read literally: its Controller starts from x_k ∈ X_k) or
            "none".
        handback: "certified" (give control back once the Supervisor certifies the agent again)
            or "never" (the paper: the Controller keeps control for the rest of the episode).
        adapter: a ``ShieldAdapter``; ``LaneKeepingAdapter()`` by default.
        solver: QP backend, "daqp" (default, fastest here) or "piqp".
        time_budget_s: if a Supervisor solve takes longer, the step uses the backup input.
        intervention_penalty: reward shaping, subtracted times ``|a_applied - a_operating|``
            (action units). ``intervention_step_penalty``: subtracted on every intervened step.
            Both 0 (off) by default.
        input_policy: agent inputs outside U are "clip"ped (default) or "reject"ed (ValueError).
        infeasible_start: when no safe backup exists from the initial state (``InfeasibleStartError``),
            "resample" draws a new episode (``env.reset()`` without a seed, at most 100 times;
            never when ``options["scenario"]`` was given) or "raise".
        monitor: the ``AssumptionMonitor`` run after every shielded step (default: one that warns
            once per kind of breach).
        filter_options: extra keyword arguments of the filter (e.g. the SCA readings of
            ``rsca.SafetyFilter``: ``controller_horizon``, ``backup_step``, ``nominal_terminal``).
        timing: report measured solve times in ``info["shield"]["solve_time_s"]`` (default). Wall
            times differ between runs; ``timing=False`` reports 0.0 so that infos are bit-for-bit
            reproducible for a seed (what Gymnasium's ``check_env`` demands).
    """

    def __init__(
        self,
        env: gym.Env,
        filter: str = "rsca",
        handback: str = "certified",
        adapter: ShieldAdapter | None = None,
        *,
        solver: str = "daqp",
        time_budget_s: float | None = None,
        intervention_penalty: float = 0.0,
        intervention_step_penalty: float = 0.0,
        input_policy: str = "clip",
        timing: bool = True,
        infeasible_start: str = "resample",
        filter_options: dict[str, Any] | None = None,
        monitor: AssumptionMonitor | None = None,
    ) -> None:
        super().__init__(env)
        self.timing = bool(timing)
        if infeasible_start not in ("resample", "raise"):
            raise ValueError(f"infeasible_start must be 'resample' or 'raise', got {infeasible_start!r}")
        self.infeasible_start = infeasible_start
        if filter not in FILTERS:
            raise ValueError(f"filter must be one of {FILTERS}, got {filter!r}")
        if handback not in ("never", "certified"):
            raise ValueError(f"handback must be 'never' or 'certified', got {handback!r}")
        for name, v in (
            ("intervention_penalty", intervention_penalty),
            ("intervention_step_penalty", intervention_step_penalty),
        ):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v!r}")
        self.filter_name, self.handback = filter, handback
        self.adapter = adapter if adapter is not None else LaneKeepingAdapter()
        # an adapter whose actions carry components the shield does not certify sets them per step
        self._finalizes = type(self.adapter).finalize_action is not ShieldAdapter.finalize_action
        self._switches = type(self.adapter).propose_episode is not ShieldAdapter.propose_episode
        self._guards = type(self.adapter).guard is not ShieldAdapter.guard  # a second shield in series
        self._suspended = False  # the guard replaced the filter's action: the filter's plans no longer hold
        self.solver, self.time_budget_s, self.input_policy = solver, time_budget_s, input_policy
        self.intervention_penalty = float(intervention_penalty)
        self.intervention_step_penalty = float(intervention_step_penalty)
        self.filter_options = dict(filter_options or {})
        self.monitor = monitor if monitor is not None else AssumptionMonitor()
        self._filters: dict[str, SafetyFilter] = {}  # by design fingerprint
        self.filter: SafetyFilter | None = None
        self.last_decision: Decision | None = None  # the filter's full Decision of the last step (plans)
        self._ep: dict[str, Any] = {}
        self._k = 0
        self._running = False
        self._broken: str | None = None  # why the episode ended for the wrapper (an exception mid-step)
        self._certified = False  # this step's action has been certified (exceptions after it end the episode)
        self._compiled = fast.enabled()  # its filters' checks: compiled or numpy, fixed when the wrapper is built

    def _make_filter(self, design) -> SafetyFilter:
        cls = {"rsca": RSCA, "sca": SCA, "sca-x0": SCAx0}[self.filter_name]
        options = dict(self.filter_options)
        if self.filter_name == "rsca" and self.adapter.reanchors_preview:
            options.setdefault("reference_paths", "never")  # a path holds for one preview only
        with contextlib.nullcontext() if self._compiled else fast.reference():
            return cls(
                design,
                solver=self.solver,
                handback=self.handback,
                time_budget_s=self.time_budget_s,
                input_policy=self.input_policy,
                **options,
            )

    def _filter_for(self, design) -> SafetyFilter:
        """The wrapper's filter of ``design``: one per design, keyed by its content (never by a shorter key)."""
        key = design.fingerprint
        if key not in self._filters:
            self._filters[key] = self._make_filter(design)
        return self._filters[key]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._running = False  # until this reset succeeds, step() refuses to run
        self._broken = None
        self.filter = None
        self._x_last: np.ndarray | None = None  # the state read after the last step (or at reset)
        obs, info = self.env.reset(seed=seed, options=options)
        obs, info = self.adapter.on_reset(self.env, obs, info)
        self._k = 0
        self._k0 = 0  # the step the filter in force started its schedule at (a design switch moves it)
        self._suspended = False
        self.monitor.reset()
        self._ep = {
            "interventions": 0,
            "detections": 0,
            "controller_failures": 0,
            "timeouts": 0,
            "assumption_breaches": 0,
            "mode_steps": dict.fromkeys(MODES + (("failsafe",) if self._guards else ()), 0),
            "design_switches": 0,
            "first_detection_step": None,
            "first_detection_distance_m": None,
        }
        if self._guards:
            self._ep.update(guard_overrides=0, resumes=0)
        if self.filter_name != "none":
            redraws = 0
            while True:
                try:
                    ep = self.adapter.episode(self.env)  # may refuse a blocked road (BlockedRoadError)
                    filt = self._filter_for(ep.design)
                    x0 = np.array(self.adapter.state(self.env), dtype=float)  # owned: the next step compares with it
                    filt.reset(x0, ep.schedule)
                    break
                except InfeasibleStartError as exc:
                    # the paper keeps only starts from which the MPC is feasible; an explicit
                    # scenario is never silently replaced
                    if self.infeasible_start == "raise" or (options and "scenario" in options) or redraws >= 100:
                        where = [
                            f"{label!r} at step {t}: {self.adapter.describe_step(self.env, t)}"
                            for label, t in exc.blocked_steps.items()
                        ]
                        if where:  # name what blocks the path there (the filter knows only steps)
                            raise type(exc)(f"{exc}; where the paths are blocked: " + "; ".join(where)) from exc
                        raise
                    redraws += 1
                    obs, info = self.env.reset()
                    obs, info = self.adapter.on_reset(self.env, obs, info)
            self.filter = filt
            info["shield_redraws"] = redraws
            self._x_last = x0  # the state the filter starts from
        self._running = True
        return obs, info

    def _snapshot(self, action) -> np.ndarray:
        """The action read exactly once, as a new float64 array of the action space's shape.

        Everything after this (certification and the env step) uses this snapshot, so an object
        that changes between reads cannot make the shield certify one action and apply another.
        Raises ``ValueError`` (before any state changes) for a wrong shape or non-finite entries.
        """
        try:
            a = np.array(action, dtype=np.float64)  # one read; always a new array
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be numeric, got {type(action).__name__}: {exc}") from None
        space = self.action_space
        if isinstance(space, gym.spaces.Box):
            if a.shape != space.shape:
                if not (a.ndim == 0 and space.shape == (1,)):
                    raise ValueError(f"action must have shape {space.shape}, got {a.shape}")
                a = a.reshape(space.shape)
        if not math.isfinite(a.sum()) and not np.isfinite(a).all():  # the sum: one cheap test first
            raise ValueError(f"action must be finite, got {a}")
        return a

    def step(self, action) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if not self._running:
            if self._broken is not None:
                raise RuntimeError(f"call reset() first: the episode ended when the last step raised {self._broken}")
            raise RuntimeError("call reset() before step() (no episode is running: the last reset() did not complete)")
        a = self._snapshot(action)  # a rejected action changes no state: the episode goes on
        self._certified = False
        try:
            return self._step(a, action)
        except Exception as exc:
            if not self._certified and isinstance(exc, ValueError | TypeError):
                raise  # the filter rejected the input before changing any state: the episode goes on
            # the env, the adapter, the filter or the monitor failed once the step was under way: the
            # shield's state (step index, plans, predictions) may be one step behind the env's, so
            # the episode ends here for the wrapper; certifying on would use stale constraints
            self._running = False
            self._broken = f"{type(exc).__name__}: {exc}"
            raise

    def _step(self, a: np.ndarray, action) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        k = self._k
        if self.filter_name == "none":
            obs, reward, term, trunc, info, shield = self._unshielded_step(a, action, k)
        else:
            obs, reward, term, trunc, info, shield = self._shielded_step(a, k)
        self._ep["mode_steps"][shield["mode"]] += 1
        self._k = k + 1
        if term or trunc:
            ep = dict(self._ep)
            ep["steps"] = self._k
            ep["intervention_rate"] = ep["interventions"] / max(self._k, 1)
            shield["episode"] = ep
        info["shield"] = shield
        return obs, reward, term, trunc, info

    def _unshielded_step(self, a: np.ndarray, action, k: int):
        """``filter="none"``: the action untouched, an info that says so."""
        self._certified = True  # nothing to certify: any exception comes from the env
        obs, reward, term, trunc, info = self.env.step(action)  # no shield: the action untouched
        u = self.adapter.to_input(a)
        shield = {
            "mode": "operating",
            "intervened": False,
            "detection": False,
            "u_operating": u,
            "u_applied": u,
            "feasible": True,
            "solver_status": "none",
            "solve_time_s": 0.0,
            "clipped": False,
            "controller_failure": False,
            "assumption_breach": False,
            "preview_breach": False,
            "acceleration_clipped": False,
            "design_switched": False,
            "k": k,
        }
        return obs, reward, term, trunc, info, shield

    def _switch(self, a: np.ndarray, x_k: np.ndarray, u_o: np.ndarray, k: int) -> Decision | None:
        """A design switch the adapter proposes at step ``k``: a filter of the new design reset at
        ``x_k`` (its schedule from this step) whose Supervisor certifies ``u_o`` becomes the filter
        in force and its Decision this step's; else ``None`` and nothing changed (the filter in
        force untouched). From Controller mode the new design's Controller may take over too: its
        plan from ``x_k``, verified by the reset (as at an episode's first step), restarts the
        Theorem's candidate exactly as a certified plan restarts the Supervisor's, so the switch is
        sound; it is reported as a Controller step, not as a new detection."""
        ep = self.adapter.propose_episode(self.env, k, a)
        if ep is None:
            return None
        filt = self._filter_for(ep.design)
        if filt is self.filter:
            return None
        found = self._restart(ep, x_k, u_o, getattr(self.filter, "mode", None) == "controller")
        if found is None:
            return None
        dec = found[1]
        self._take(ep, filt, k)
        self._ep["design_switches"] += 1
        return dec

    def _shielded_step(self, a: np.ndarray, k: int):
        """Certify the snapshot ``a``, apply exactly the certified action (or the filter's), monitor."""
        u_o = self.adapter.to_input(a)
        x_k = np.array(self.adapter.state(self.env), dtype=float)  # owned: read once, used after env.step
        # the plans and the tube assume the env did not move between the last reading and this one
        state_gap = self._x_last is not None and not np.array_equal(x_k, self._x_last)
        resumed = False
        if self._suspended:
            dec = self._resume(x_k, u_o, k)
            if dec is None:
                return self._failsafe_step(a, u_o, x_k, k, None, None, state_gap)
            resumed, switched, state_gap = True, False, False  # a fresh plan from x_k
        else:
            dec = self._switch(a, x_k, u_o, k) if self._switches else None
            switched = dec is not None
        kf = k - self._k0  # the step in the filter's own schedule
        refreshed = self.adapter.schedule(self.env, k)
        # an obstacle the per-step refresh found outside its prediction is a breach of this step
        refresh_breach = refreshed is not None and bool(np.any(getattr(self.adapter, "breach", False)))
        filt = self.filter
        assert filt is not None  # set by reset() for every shielded filter
        # a re-anchored preview outside the Psi the terminal sets are robust to, where a plan's tail
        # relies on it (from the end of the Controller's horizon on): also a breach of this step
        preview_breach = refreshed is not None and preview_outside_psi(refreshed, filt.design, kf)
        if dec is None:
            dec = filt.certify(x_k, u_o, kf, refreshed)
        self._certified = True
        self.last_decision = dec
        ep = self._ep
        if dec.detection and ep["first_detection_step"] is None:
            ep["first_detection_step"] = k  # distance measured at the state the detection came from
            d = self.adapter.obstacle_distance(self.env)
            ep["first_detection_distance_m"] = None if d is None else float(d)
        if dec.mode == "operating" and not dec.clipped:
            applied, u_sent = a, u_o  # exactly the snapshot that was certified
        else:
            applied = self.adapter.to_action(dec.u_applied)
            u_sent = self.adapter.to_input(applied)
            # the action must carry the filter's input (up to the rounding of the mapping, which
            # the arithmetic margin covers); anything else is a broken adapter, not a small error
            if not np.allclose(u_sent, dec.u_applied, rtol=1e-12, atol=1e-12):
                raise RuntimeError(
                    f"the adapter maps the shield's input {dec.u_applied} to an action that applies {u_sent}"
                )
        a_o = self.adapter.to_action(dec.u_operating) if dec.intervened else None
        acc_clipped = False
        if self._finalizes:  # an action with components the shield does not certify (highway-v0's acceleration)
            applied, acc_clipped = self.adapter.finalize_action(self.env, applied, a)
            if not np.array_equal(self.adapter.to_input(applied), u_sent):
                raise RuntimeError(f"the adapter's finalize_action changed the certified input {u_sent}")
            if a_o is not None:
                a_o = self.adapter.finalize_action(self.env, a_o, a)[0]
        g = self.adapter.guard(self.env, applied, True) if self._guards else None
        if g is not None:
            if not g.keeps_certificate:  # the guard's own action: the filter's plans no longer hold
                return self._failsafe_step(a, u_o, x_k, k, dec, g, state_gap)
            acc_clipped = self._kept(g, applied, u_sent) or acc_clipped
            applied = np.array(g.action, dtype=np.float64)
        obs, reward, term, trunc, info = self.env.step(applied)
        self._x_last = np.array(self.adapter.state(self.env), dtype=float)
        breach = self.monitor.check(
            filt.design,
            x_k,
            u_sent,
            filt.preview(kf),
            self._x_last,
            self.adapter.assumption_breach(self.env, k + 1) or refresh_breach,
            preview_breach,
            dec.nominal,
            state_gap=state_gap,
        )
        if a_o is not None:
            reward = float(reward) - self.intervention_step_penalty
            reward -= self.intervention_penalty * float(np.abs(np.asarray(applied) - a_o).sum())
        shield = {
            "mode": dec.mode,
            "intervened": dec.intervened,
            "detection": dec.detection,
            "u_operating": dec.u_operating,
            "u_applied": u_sent,
            "feasible": dec.feasible,
            "solver_status": dec.solver_status,
            "solve_time_s": dec.solve_time_s if self.timing else 0.0,
            "clipped": dec.clipped,
            "controller_failure": dec.controller_failure,
            "assumption_breach": breach,
            "preview_breach": preview_breach,
            "acceleration_clipped": bool(acc_clipped),
            "design_switched": switched,
            "k": k,
        }
        if g is not None:
            breach = breach or g.breach
            shield["assumption_breach"] = breach
            shield["guard"] = {**g.info, **self.adapter.guard_after_step(self.env)}
        if self._guards:
            shield["resumed"], shield["rsca_certified"] = resumed, True
            ep["resumes"] += resumed
        ep["assumption_breaches"] += breach
        ep["interventions"] += dec.intervened
        ep["detections"] += dec.detection
        ep["controller_failures"] += dec.controller_failure
        ep["timeouts"] += dec.solver_status == "timeout"
        return obs, reward, term, trunc, info, shield
