"""The adapter protocol: what a shield must know about an environment.

An adapter turns one Gymnasium env into the numpy world of the RSCA core:

- ``episode(env)``, called after every ``reset``: the ``RSCADesign`` for this episode (linear
  model (A, B, E), disturbance box D, state and input constraints, tube, terminal sets) and the
  ``ConstraintSchedule`` (the state box X_t and the preview psi_t over the episode's horizon,
  and which terminal set to use);
- ``state(env)``: the true state x_k (n,) in the model's coordinates;
- ``to_input(action)`` / ``to_action(u)``: the agent's action to the physical input u (m,) and
  back;
- optionally ``finalize_action(env, action, requested)`` for actions with components the shield
  does not certify (highway-v0's acceleration: taken from the agent's action, clipped to the
  adapter's assumptions), ``propose_episode(env, k, action)`` / ``accept_episode(episode)`` for a
  design switched to during an episode (highway-v0's speed bands), ``on_reset(env, obs, info)`` to
  adjust a fresh episode,
  ``schedule(env, k)`` to refine the schedule during the episode (e.g. a preview re-anchored at
  the vehicle's real position, or moving obstacles predicted again), ``assumption_breach(env, k)``
  (an obstacle seen outside its prediction) and ``obstacle_distance(env)`` (m) for the episode
  statistics;
- optionally a *guard*, a second shield in series after the filter (highway-v0's traffic):
  ``guard(env, action, certified)`` checks every action before it is sent and may replace it
  with its own certified one (``Guarded``); the filter then adopts it or is suspended, and
  ``resume_episode(env, k, action)`` names the design it may restart from (``rsca_gym.guarding``);
  ``guard_after_step(env)`` reports after the env stepped (e.g. collisions by fault).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from ..design import RSCADesign
from ..schedule import ConstraintSchedule

__all__ = ["Guarded", "ShieldAdapter", "ShieldEpisode"]


@dataclass(frozen=True)
class ShieldEpisode:
    """The shield's view of one episode: its design and constraint schedule (or the alternatives
    of one: a schedule per way of passing the obstacles, see ``schedule.py``).

    ``key`` is informational (the adapter's own memo key, if any): the wrapper keys its filters by
    ``design.fingerprint``, the hash of everything the design holds, never by a shorter key.
    """

    design: RSCADesign
    schedule: ConstraintSchedule | tuple[ConstraintSchedule, ...]
    key: object = None


@dataclass(frozen=True)
class Guarded:
    """What the guard (``ShieldAdapter.guard``) lets the wrapper send at one step.

    ``action``: the action to send (a new float64 array). ``keeps_certificate``: the filter's
    certificate covers it (the input the filter certified, every other component within the
    adapter's assumptions); if False the action is the guard's own and the filter is suspended
    from this step. ``breach``: the guard's own assumptions did not hold at this step (reported
    as an assumption breach). ``info``: the guard's report, ``info["shield"]["guard"]``.
    """

    action: np.ndarray
    keeps_certificate: bool
    breach: bool
    info: dict


class ShieldAdapter(ABC):
    """Base class of the adapters (see the module docstring for the contract).

    ``reanchors_preview``: the schedules it refreshes carry a new preview each step (the
    racetrack's re-anchored track); the RSCA then plans no reference paths (a path holds for the
    preview it was planned with only, ``reference_path.py``) unless the user asks for them.
    """

    reanchors_preview: bool = False

    @abstractmethod
    def episode(self, env: gym.Env) -> ShieldEpisode:
        """Design and constraint schedule of the episode that ``env`` has just been reset to."""

    @abstractmethod
    def state(self, env: gym.Env) -> np.ndarray:
        """The true state x_k, shape (n,), in SI units: a function of the env's state only (the
        wrapper compares the reading at a step with the one after the last step, bit for bit, and
        reports a difference as an assumption breach: the env moved between two steps)."""

    @abstractmethod
    def to_input(self, action: np.ndarray) -> np.ndarray:
        """The agent's action to the physical input u, shape (m,)."""

    @abstractmethod
    def to_action(self, u: np.ndarray) -> np.ndarray:
        """A physical input u (m,) to an action the env accepts."""

    def finalize_action(self, env: gym.Env, action: np.ndarray, requested: np.ndarray) -> tuple[np.ndarray, bool]:
        """``(action to send, changed)``: ``action`` (it carries the certified input) with every
        component the shield does not certify set from ``requested`` (the agent's action) within
        the adapter's assumptions, and whether such a component differs from the agent's. It must
        not change the certified input: the wrapper checks ``to_input`` of the result against it
        bit for bit. Called before the env steps. Default: ``action`` unchanged."""
        return action, False

    def propose_episode(self, env: gym.Env, k: int, action: np.ndarray) -> ShieldEpisode | None:
        """Another design to continue the episode with from step ``k`` (e.g. highway-v0's next speed
        band when the agent asks to leave the one in force), or ``None`` (default: never). Must not
        change the adapter: the wrapper resets a filter of the proposed design at the current state
        (its schedule indexed from that step) and switches only if that filter's Supervisor
        certifies the agent's input (from Controller mode: or its Controller plan from that state,
        verified by the reset, takes over), then calls ``accept_episode``."""
        return None

    def accept_episode(self, episode: ShieldEpisode) -> None:
        """The wrapper switched to ``episode`` (one ``propose_episode`` returned) at this step."""
        raise NotImplementedError(f"{type(self).__name__} proposes no episodes")

    def guard(self, env: gym.Env, action: np.ndarray, certified: bool) -> Guarded | None:
        """A second shield in series after the filter, called once per step with the action about to
        be sent: the filter's (``certified``; after ``finalize_action``) or, while the filter is
        suspended, the agent's. ``None`` (default): no guard this episode, the action is sent. A
        guard that replaces a certified action must say so (``keeps_certificate=False``): the
        wrapper then reports the step as ``mode="failsafe"`` and suspends the filter."""
        return None

    def guard_after_step(self, env: gym.Env) -> dict:
        """The guard's report after the env stepped (merged into ``info["shield"]["guard"]``)."""
        return {}

    def resume_episode(self, env: gym.Env, k: int, action: np.ndarray | None = None) -> ShieldEpisode | None:
        """The design to restart a suspended filter with at step ``k`` (a guard replaced its action),
        its schedule indexed from that step, or ``None`` (stay suspended). ``action``: the guard's
        action about to be sent, for the filter to adopt: the design must then hold its components
        the filter does not certify (highway-v0: a band that holds the speed on every frame under
        its acceleration); ``None``: the agent's, to which ``finalize_action`` is applied. The wrapper
        resets a filter of it at the current state; if that filter's Supervisor certifies the input
        (for the agent's: or its Controller plan from the state is verified), it calls
        ``accept_episode`` (before ``finalize_action``, which may depend on it) and resumes (for the
        agent's: unless the guard replaces the result, which suspends the filter again). Must not
        change the adapter."""
        return None

    def on_reset(self, env: gym.Env, obs, info: dict):
        """Hook after ``env.reset``; returns ``(obs, info)`` (default: unchanged)."""
        return obs, info

    def schedule(self, env: gym.Env, k: int) -> ConstraintSchedule | None:
        """The schedule to certify step ``k`` with, if the adapter refines it during the episode
        (default ``None``: the one ``episode`` returned). A new schedule may change the preview
        and X_t from step ``k`` on; the mismatch this causes to plans already made must be inside
        the design's disturbance box D. An adapter that predicts obstacles again here sets
        ``self.breach`` (bool array, one per obstacle) to those it found outside their previous
        prediction; the wrapper reports any such step as an assumption breach."""
        return None

    def assumption_breach(self, env: gym.Env, k: int) -> bool:
        """True if, at step ``k``, an obstacle the shield predicts lies outside its predicted occupancy
        (default: the env has none). The wrapper's ``AssumptionMonitor`` adds the model residual."""
        return False

    def obstacle_distance(self, env: gym.Env) -> float | None:
        """Distance (m) from the vehicle's front to the next obstacle, if the env has obstacles."""
        return None

    def describe_step(self, env: gym.Env, k: int) -> str:
        """What constrains the vehicle at step ``k`` of the episode (for a refusal's message:
        e.g. the obstacles beside it); "" if the adapter cannot say."""
        return ""
