"""highway-v0 in traffic behind the RSCA: the fail-safe shield as the RSCA's guard (issue 26).

    env = SafetyWrapper(
        gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}}),  # 50 IDM cars, 1 Hz
        adapter=HighwayEnvAdapter(),
    )

**Two shields in series.** The RSCA (``HighwayEnvAdapter``: the lateral tube MPC of the speed band
in force, its D proven) certifies the steering and clips the acceleration to the band; then
every action about to be sent passes ``FollowingShield`` (``following.py``), which replays the
ego's frames exactly and certifies the step and the fail-safe manoeuvre after it (brake to
standstill, straighten) against the road's edges and the other cars' envelopes, lane changes and
the duty of the cars behind included. Per step (``TrafficGuard.check``):

1. the RSCA's action is clear: it is sent, and the RSCA's certificate covers the step;
2. only a smaller acceleration with the RSCA's steering is clear, and it keeps the speed in the
   band on every frame: it is sent, and the RSCA's certificate still covers the step, because
   the input the RSCA certifies (the slip beta) is the same and the proof of D holds for every
   acceleration that keeps the speed of every frame in the band (``highway_v0_proof``);
3. otherwise the fail-safe shield's own choice is sent (``mode="failsafe"``, a *guard override*):
   the RSCA's plans no longer hold, so the RSCA is suspended.

**While the RSCA is suspended** the fail-safe shield alone certifies the step, and the agent's
action is replaced by one towards the RSCA's domain (``TrafficGuard.recovering``): the agent's
acceleration moved so that the speed at the step's end lies in the ladder's range ``speeds``
(braking below it only where the fail-safe shield's search needs it for traffic), and the
steering of the terminal law ``u = K (x - x_sr)`` towards the nearest safe reference (a lane's,
of the ladder's band nearest the speed; clipped to U). At every
step the RSCA is restarted where it can be (``HighwayEnvAdapter.resume_episode``: the band of the
ladder that holds the speed; the wrapper resets its filter at the state and resumes if its
Supervisor certifies the agent's input or its Controller plan from the state is verified, as at an
episode's first step, and the guard keeps the result).

**The guarantee.** Every action sent has passed the fail-safe shield's check or is its own
fail-safe step, so the fail-safe shield's guarantee holds on every simulation frame, whatever
the RSCA does (a solver that never answers included): the footprint on the road, no collision
at fault, while the other cars keep their envelopes and no car cuts in closer than braking can
clear (both reported: ``info["shield"]["assumption_breach"]``, and ``info["shield"]["guard"]``'s
``breaches``, ``unsafe_cut_ins``, ``clear``, ``ego_breach``). On the steps of cases 1 and 2 the
RSCA's own guarantee holds as well (its tube, its proven D, the Theorem's candidate), monitored
as without traffic. Below the ladder (the RSCA has no band under ``speeds[0]``) and away from its
Controller's domain the fail-safe shield drives alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from ...failsafe import entry_for
from ..base import Guarded
from .following import FollowingShield

if TYPE_CHECKING:
    from .highway_v0 import HighwayEnvAdapter

__all__ = ["SPEED_MARGIN", "TrafficGuard"]

SPEED_MARGIN = 1e-6  # m/s: the recovery aims this far inside the ladder's range (the env's speed sums round)


class TrafficGuard:
    """The RSCA's guard in highway-v0's traffic (module docstring): ``adapter`` is the
    ``HighwayEnvAdapter`` it guards, ``shield`` the keyword arguments of its ``FollowingShield``
    (``brake``, ``follower_reaction``, ``lane_changes``, ...)."""

    def __init__(self, adapter: HighwayEnvAdapter, **shield) -> None:
        self.shield = FollowingShield(**shield)
        self.adapter = adapter

    def reset(self, env: gym.Env) -> None:
        """Predict the cars of the reset ``env`` (``FollowingShield.reset``)."""
        self.shield.reset(env)

    def check(self, env: gym.Env, action: np.ndarray, certified: bool) -> Guarded:
        """The action to send at this step: ``action`` is the RSCA's (``certified``) or, while the
        RSCA is suspended, the agent's (``recovering`` first); cases 1-3 of the module docstring."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        requested = a if certified else self.recovering(env, a)
        r = self.shield.certify(env, requested)
        sent = np.array(r.action, dtype=np.float64)
        same = r.action == (float(a[0]), float(a[1]))
        keeps = certified and (same or (r.action[1] == float(a[1]) and self.adapter.keeps_band(env, r.action[0])))
        breach = not r.clear or bool(r.breaches) or bool(r.unsafe_cut_ins) or r.ego_breach
        return Guarded(sent, bool(keeps), bool(breach), dict(r.__dict__))

    def after_step(self, env: gym.Env) -> dict:
        """``{"collisions": ...}``: the ego's collision in the step just taken, by fault."""
        return {"collisions": self.shield.account(env)}

    def recovering(self, env: gym.Env, a: np.ndarray) -> np.ndarray:
        """The entries the suspended RSCA asks the fail-safe shield for, to come back into its domain:
        the agent's acceleration moved to the nearest one whose speed at the step's end lies in
        ``speeds`` (``SPEED_MARGIN`` inside), and the steering of the terminal law of the ladder's
        band nearest the speed towards the nearest safe reference
        (``HighwayEnvAdapter.recovery_input``). A non-finite action is returned as it is (the
        fail-safe shield sends its own step)."""
        if not np.all(np.isfinite(a)):
            return a
        ad, u = self.adapter, env.unwrapped
        frames = self.shield.frames
        a0 = min(max(float(a[0]), -1.0), 1.0)
        if ad.speeds is not None:
            lo_v, hi_v = ad.speeds
            a0 = self._entry_reaching(
                a0, float(u.vehicle.speed), frames.frames * frames.dt, lo_v + SPEED_MARGIN, hi_v - SPEED_MARGIN
            )
        beta = ad.recovery_input(env)
        d0 = float(a[1]) if beta is None else float(ad.to_action(beta)[-1])
        return np.array([a0, min(max(d0, -1.0), 1.0)], dtype=np.float64)

    def _entry_reaching(self, a0: float, v: float, T: float, lo_v: float, hi_v: float) -> float:
        """The acceleration entry nearest ``a0`` whose speed after ``T`` s lies in ``[lo_v, hi_v]``
        (m/s), as far as the env's range allows."""
        acc = self.adapter.acceleration
        lo, hi = self.adapter._acc_range
        if v + acc(a0) * T > hi_v:
            a0 = min(a0, entry_for(min(max((hi_v - v) / T, lo), hi), lo, hi))
            for _ in range(64):  # the rounding of the map back (a step or two)
                if a0 <= -1.0 or v + acc(a0) * T <= hi_v:
                    break
                a0 = max(-1.0, a0 - 1e-12)
        elif v + acc(a0) * T < lo_v:
            a0 = max(a0, entry_for(min(max((lo_v - v) / T, lo), hi), lo, hi))
            for _ in range(64):
                if a0 >= 1.0 or v + acc(a0) * T >= lo_v:
                    break
                a0 = min(1.0, a0 + 1e-12)
        return a0
