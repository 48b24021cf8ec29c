"""The steps of ``SafetyWrapper`` that involve an adapter's guard (a second shield in series after
the filter, ``ShieldAdapter.guard``: highway-v0's traffic).

- The guard replaces the filter's action (``keeps_certificate=False``): the step is sent as the
  guard's (``mode="failsafe"``). Before it is sent the filter tries to *adopt* it: a filter of the
  design the adapter names for that action (``resume_episode(env, k, action)``) is reset at the
  state, and if its Supervisor certifies the guard's input exactly, the filter's certificate covers
  the step too (``rsca_certified``), as at an episode's first step; else the filter is suspended.
- While suspended, the filter is restarted at each step where it can be (``_resume``: its
  Supervisor certifies the agent's input, or its Controller plan from the state is verified), and
  the guard checks whatever is about to be sent; where it cannot, the guard alone certifies the
  agent's action (its own reading of it: ``guard(env, a, certified=False)``).

Every action sent has passed the guard. The filter's monitor runs on every step its certificate
covers; the guard's breaches are reported on every step.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from .adapters.base import Guarded, ShieldAdapter, ShieldEpisode
from .decision import Decision
from .rsca import InfeasibleStartError, SafetyFilter

__all__ = ["GuardedSteps"]


class GuardedSteps:
    """Mixed into ``SafetyWrapper``: the guard's steps (module docstring). Uses the wrapper's
    ``env``, ``adapter``, ``filter``, ``monitor``, ``_ep``, ``_filter_for`` and step bookkeeping."""

    env: gym.Env
    adapter: ShieldAdapter
    filter: SafetyFilter | None
    action_space: Any
    _ep: dict[str, Any]
    _x_last: np.ndarray | None

    def _restart(
        self, ep: ShieldEpisode, x_k: np.ndarray, u: np.ndarray, controller: bool
    ) -> tuple[SafetyFilter, Decision] | None:
        """A filter of ``ep``'s design reset at ``x_k`` (its schedule from this step) and its decision
        for ``u`` at its step 0: the Supervisor certifies ``u``, or (``controller``) the reset's
        Controller plan, verified, takes over (applied by the new filter's detection at its step 0,
        reported as a Controller step); ``None`` where neither. Changes nothing else (design
        switches, restarts and adoptions all start a filter so)."""
        filt = self._filter_for(ep.design)  # type: ignore[attr-defined]
        try:
            filt.reset(x_k, ep.schedule)
        except InfeasibleStartError:
            return None
        dec = filt.certify(x_k, u, 0)
        if dec.mode != "operating":
            if not (controller and dec.mode == "backup" and dec.feasible and not dec.controller_failure):
                return None
            dec = dataclasses.replace(dec, mode="controller", detection=False)
        return filt, dec

    def _take(self, ep: ShieldEpisode, filt: SafetyFilter, k: int) -> None:
        self.adapter.accept_episode(ep)
        self.filter, self._k0, self._suspended = filt, k, False

    def _resume(self, x_k: np.ndarray, u_o: np.ndarray, k: int) -> Decision | None:
        """Restart the suspended filter at step ``k`` for the agent's input ``u_o`` (``_restart``,
        the Controller allowed); it becomes the filter in force (the guard may still suspend it).
        ``None``: nothing changed, the filter stays suspended."""
        ep = self.adapter.resume_episode(self.env, k)
        found = None if ep is None else self._restart(ep, x_k, u_o, True)
        if found is None:
            return None
        self._take(ep, found[0], k)  # type: ignore[arg-type]
        return found[1]

    def _adopt(self, x_k: np.ndarray, g: Guarded, k: int) -> Decision | None:
        """A filter whose Supervisor certifies the guard's own input exactly, from ``x_k``, with the
        guard's whole action inside its design's assumptions (``resume_episode(env, k, action)``):
        it becomes the filter in force and its certificate covers the step; else ``None``."""
        ep = self.adapter.resume_episode(self.env, k, g.action)
        u = self.adapter.to_input(g.action)
        found = None if ep is None else self._restart(ep, x_k, u, False)
        if found is None or found[1].clipped or not np.array_equal(found[1].u_applied, u):
            return None
        self._take(ep, found[0], k)  # type: ignore[arg-type]
        return found[1]

    def _failsafe_step(
        self,
        a: np.ndarray,
        u_o: np.ndarray,
        x_k: np.ndarray,
        k: int,
        dec: Decision | None,
        g: Guarded | None,
        state_gap: bool,
    ):
        """A step sent as the guard's action: its replacement ``g`` of the filter's decision ``dec``,
        or (both None, the filter suspended) its check of the agent's snapshot ``a``; adopted by a
        restarted filter where one certifies it, else the filter is (or stays) suspended."""
        if g is None:
            g = self.adapter.guard(self.env, a, False)
            if g is None:
                raise RuntimeError("the filter is suspended but the adapter has no guard for this episode")
        self._certified = True
        adopted = self._adopt(x_k, g, k)
        self._suspended = adopted is None
        self.last_decision = adopted if adopted is not None else dec
        sent = np.array(g.action, dtype=np.float64)
        u_sent = self.adapter.to_input(sent)
        obs, reward, term, trunc, info = self.env.step(sent)
        self._x_last = np.array(self.adapter.state(self.env), dtype=float)
        breach = bool(g.breach)
        if adopted is not None:  # the restarted filter's certificate covers the step: monitored
            filt = self.filter
            assert filt is not None
            breach = (
                self.monitor.check(  # type: ignore[attr-defined]
                    filt.design,
                    x_k,
                    u_sent,
                    filt.preview(0),
                    self._x_last,
                    self.adapter.assumption_breach(self.env, k + 1),
                    False,
                    adopted.nominal,
                    state_gap=state_gap,
                )
                or breach
            )
        space = self.action_space
        want = np.clip(a, space.low, space.high) if isinstance(space, gym.spaces.Box) else a
        intervened = not np.array_equal(sent, want)
        if intervened:
            reward = float(reward) - self.intervention_step_penalty  # type: ignore[attr-defined]
            reward -= self.intervention_penalty * float(np.abs(sent - want).sum())  # type: ignore[attr-defined]
        detection = bool(dec is not None and dec.detection)
        ep = self._ep
        ep["guard_overrides"] += dec is not None
        ep["interventions"] += intervened
        ep["assumption_breaches"] += breach
        ep["detections"] += detection
        shield = {
            "mode": "failsafe",
            "intervened": intervened,
            "detection": detection,
            "u_operating": u_o,
            "u_applied": u_sent,
            "feasible": not g.breach,
            "solver_status": "suspended" if dec is None else dec.solver_status,
            "solve_time_s": dec.solve_time_s if dec is not None and self.timing else 0.0,  # type: ignore[attr-defined]
            "clipped": bool(dec is not None and dec.clipped),
            "controller_failure": False,
            "assumption_breach": breach,
            "preview_breach": False,
            "acceleration_clipped": False,  # the guard's whole action: ``intervened`` says if it differs
            "design_switched": False,
            "guard": {**g.info, **self.adapter.guard_after_step(self.env)},
            "resumed": False,
            "rsca_certified": adopted is not None,
            "k": k,
        }
        return obs, reward, term, trunc, info, shield

    def _kept(self, g: Guarded, applied: np.ndarray, u_sent: np.ndarray) -> bool:
        """Whether a guard that keeps the certificate changed a component the filter does not
        certify; it must not change the certified input (checked bit for bit)."""
        if not np.array_equal(self.adapter.to_input(g.action), u_sent):
            raise RuntimeError(f"the adapter's guard changed the certified input {u_sent} and kept the certificate")
        return not np.array_equal(g.action, applied)
