"""The runtime assumption monitor: silent on the built-in env, loud when the world leaves the model."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, RandomDriver
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.monitor import AssumptionBreachError, AssumptionMonitor
from rsca_gym.obstacles import Obstacle
from rsca_gym.scenarios import PaperScenarioSampler, Scenario, showcase_scenario

from .helpers import SilentAfter


def test_the_built_in_env_never_breaches():
    """Its D is exact (vertex disturbances included, up to rounding) and its obstacles keep their
    declared speeds, so the guarantee's assumptions hold on every step: no violation, no breach."""
    car = Obstacle.centered(30.0, 4.5, 1.8, 0.0, speed=6.0, speed_range=(2.0, 10.0))
    envs = [
        LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(speeds=(8.0, 16.0)), disturbance_mode="vertex"),
        LaneKeepingEnv(
            Scenario(speed=12.0, obstacles=(car,), road_length=200.0),
            disturbance_mode="vertex",
            obstacle_speed_mode="uniform",
        ),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the monitor would warn on a breach
        for base in envs:
            env = SafetyWrapper(base)
            for ep, drv in enumerate(
                [AdversarialDriver(+1), AdversarialDriver(-1), RandomDriver(seed=0, bang_bang=True)] * 3
            ):
                obs, _ = env.reset(seed=ep)
                done = False
                while not done:
                    obs, _, term, trunc, info = env.step(drv.predict(obs)[0])
                    assert not info["shield"]["assumption_breach"]
                    assert not info["constraint_violation"]
                    done = term or trunc
                assert info["shield"]["episode"]["assumption_breaches"] == 0


def _kick(at_step: int, factor: float):
    """A disturbance callable: vertex noise, and one step outside D (``factor`` x the bound)."""

    def d(rng, k, x):
        v = 1e-2 * (2.0 * rng.integers(0, 2, 4) - 1.0)
        return factor * v if k == at_step else v

    return d


def test_a_disturbance_outside_D_is_reported_on_its_step():
    env = SafetyWrapper(LaneKeepingEnv(showcase_scenario(1e-2), disturbance_mode=_kick(10, 1.5)))
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="assumption breach: the one-step model residual"):
        flags = [env.step(np.zeros(1))[4]["shield"]["assumption_breach"] for _ in range(30)]
    assert flags.index(True) == 10 and sum(flags) == 1
    # the later steps are back inside D up to rounding (a vertex of the env's D, recomputed, can
    # exceed it by an ulp: why the monitor tolerates ARITHMETIC_MARGIN)
    assert np.max(env.monitor.last_excess) < 1e-15
    strict = SafetyWrapper(
        LaneKeepingEnv(showcase_scenario(1e-2), disturbance_mode=_kick(3, 1.01)),
        monitor=AssumptionMonitor(raise_on_breach=True),
    )
    strict.reset(seed=0)
    for _ in range(3):
        strict.step(np.zeros(1))
    with pytest.raises(AssumptionBreachError, match="left D by"):
        strict.step(np.zeros(1))
    # a caller that catches the error and steps on gets "call reset() first" naming it (issue 22):
    # the env has moved on, so certifying the next step would use the previous step's constraints
    with pytest.raises(RuntimeError, match=r"call reset\(\) first.*AssumptionBreachError"):
        strict.step(np.zeros(1))
    strict.reset(seed=0)  # a reset starts a clean episode
    strict.step(np.zeros(1))


class _Teleport(gym.Wrapper):
    """Moves the first obstacle 5 m ahead after step ``at`` (it leaves its declared speed range)."""

    def __init__(self, env, at: int):
        super().__init__(env)
        self.at = at

    def step(self, action):
        out = self.env.step(action)
        if self.env.unwrapped.k == self.at:
            self.env.unwrapped.obstacle_rears = self.env.unwrapped.obstacle_rears + np.array([5.0])
        return out


def test_an_obstacle_outside_its_prediction_is_reported():
    car = Obstacle.centered(40.0, 4.5, 1.8, 4.0, speed=6.0, speed_range=(5.0, 7.0))
    base = LaneKeepingEnv(Scenario(speed=12.0, obstacles=(car,), road_length=200.0), obstacle_speed_mode="uniform")
    env = SafetyWrapper(_Teleport(base, at=8))
    env.reset(seed=1)
    with pytest.warns(UserWarning, match="obstacle left its predicted occupancy"):
        flags = [env.step(np.zeros(1))[4]["shield"]["assumption_breach"] for _ in range(12)]
    assert flags[7] and not any(flags[:7])  # the step whose outcome put it outside (k = 7 -> 8)


def test_the_residual_against_the_followed_plan_is_checked_on_backup_and_candidate_steps():
    """On the built-in env the preview never changes, so on every backup and candidate step the
    residual against the followed plan's preview equals the step's own (a wrong nominal step,
    e.g. x̄ of the wrong index or the input's feedback left out, breaks the equality), and it is
    ``None`` on a step with a plan of its own."""
    armed = [False]
    env = SafetyWrapper(
        LaneKeepingEnv(showcase_scenario(1e-2), disturbance_mode="vertex"), solver=lambda role: SilentAfter(armed)
    )
    seen = {"backup": 0, "candidate": 0, "own": 0}
    for seed, drv in enumerate([AdversarialDriver(+1), AdversarialDriver(-1)]):
        armed[0] = False
        obs, _ = env.reset(seed=seed)
        done, t = False, 0
        while not done:
            armed[0] = t >= 60  # the solver goes silent some steps after the first detection
            obs, _, term, trunc, info = env.step(drv.predict(obs)[0])
            dec, mon = env.last_decision, env.monitor
            follows = dec.mode == "backup" or dec.candidate
            if follows:
                assert mon.last_plan_residual is not None
                np.testing.assert_allclose(mon.last_plan_residual, mon.last_residual, rtol=0, atol=1e-9)
                seen["candidate" if dec.candidate else "backup"] += 1
            else:
                assert mon.last_plan_residual is None
                seen["own"] += 1
            assert not info["shield"]["assumption_breach"] and not info["constraint_violation"]
            done, t = term or trunc, t + 1
    assert seen["backup"] >= 2 and seen["candidate"] >= 20 and seen["own"] >= 50, seen


def test_a_plan_residual_outside_D_is_a_breach_even_when_the_step_residual_is_inside():
    """Where the preview is re-anchored, a backup's plan was made with another preview entry than
    the step's: its residual can leave D while the step's stays inside. Reported, with its kind."""
    env = SafetyWrapper(LaneKeepingEnv(showcase_scenario(1e-2)))
    env.reset(seed=0)
    design = env.filter.design
    m = design.model
    rng = np.random.default_rng(3)
    x, u, psi = rng.normal(size=m.n) * 0.1, np.array([0.01]), np.array([0.02])
    x1 = m.A @ x + m.B @ u + m.E @ psi  # the step's residual is 0
    xb, ub = x + 0.01, u - 0.002
    consistent = (xb, ub, m.A @ xb + m.B @ ub + m.E @ psi)  # the plan made with the same preview
    mon = AssumptionMonitor(warn=False)
    assert not mon.check(design, x, u, psi, x1, nominal=consistent)
    np.testing.assert_allclose(mon.last_plan_residual, 0.0, atol=1e-12)
    shifted = (xb, ub, consistent[2] + 2.0 * design.D.ub)  # made with a preview 2 D away
    mon = AssumptionMonitor(raise_on_breach=True)
    with pytest.raises(AssumptionBreachError, match="against the preview of the plan this step follows"):
        mon.check(design, x, u, psi, x1, nominal=shifted)
    np.testing.assert_allclose(mon.last_residual, 0.0, atol=1e-12)


def test_a_state_moved_between_two_steps_is_a_breach_of_the_next_step():
    """The env moved behind the shield's back (its state edited between steps, or between reset
    and the first step): reported on that step, once per edit, never without one; the tube and the
    plans a backup or candidate step relies on assume the state read after a step is the next one's."""
    env = SafetyWrapper(LaneKeepingEnv(showcase_scenario()))
    pp = AdversarialDriver(+1)
    obs, _ = env.reset(seed=0)
    env.unwrapped.x = env.unwrapped.x + np.array([0.05, 0.0, 0.0, 0.0])  # before the first step
    with pytest.warns(UserWarning, match="the state changed between the last step and this one"):
        obs, _, _, _, info = env.step(pp.predict(obs)[0])
    assert info["shield"]["assumption_breach"]
    flagged = []
    for k in range(1, 40):
        if k in (10, 25):
            env.unwrapped.x = env.unwrapped.x.copy()  # the same state again: not a move
        if k == 30:
            env.unwrapped.x = env.unwrapped.x + np.array([0.0, 0.0, 1e-12, 0.0])  # one tiny edit counts
        obs, _, term, trunc, info = env.step(pp.predict(obs)[0])
        if info["shield"]["assumption_breach"]:
            flagged.append(k)
        if term or trunc:
            break
    assert flagged == [30]
