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
