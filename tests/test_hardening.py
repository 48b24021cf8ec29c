"""Attacks on the shield: every way found to make it certify one thing and apply another.

Each test here failed before the fix it guards (issue 11); the comment says what it attacks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym import SafetyWrapper
from rsca_gym.adapters import LaneKeepingAdapter
from rsca_gym.agents import AdversarialDriver, RandomDriver
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_schedule
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.model import VehicleParams
from rsca_gym.mpc import ARITHMETIC_MARGIN
from rsca_gym.obstacles import Obstacle, passing_bounds
from rsca_gym.rsca import RSCA, InfeasibleStartError
from rsca_gym.scenarios import PaperScenarioSampler, Scenario, showcase_scenario

C = LaneConstraints()


class _TwoFacedAction:
    """An action whose ``__array__`` returns 0.0 on odd reads and full left lock on even reads."""

    def __init__(self) -> None:
        self.reads = 0

    def __array__(self, dtype=None, copy=None):
        self.reads += 1
        return np.array([0.0 if self.reads % 2 else 1.0], dtype=np.float32)


def test_an_action_is_read_once_and_what_was_certified_is_applied():
    # before: certified the first read (0.0), applied the second (1.0): lateral speed > 10 m/s
    # within 4 steps with 0 detections
    env = SafetyWrapper(LaneKeepingEnv(Scenario(speed=12.0)), timing=False)
    env.reset(seed=0)
    a = _TwoFacedAction()
    for k in range(40):
        _, _, term, trunc, info = env.step(a)
        assert a.reads == k + 1  # one read per step
        assert not info["constraint_violation"]
        assert info["shield"]["u_applied"][0] == info["steering"]  # applied = certified, bit for bit
        if info["shield"]["mode"] == "operating":  # the value of this step's only read
            assert info["steering"] == (0.0 if a.reads % 2 else C.max_steering)
        if term or trunc:
            break


def test_a_rejected_action_changes_no_state():
    # before: a (1, 1) action was certified (filter.stats counted the step) and then rejected by the env
    env = SafetyWrapper(LaneKeepingEnv(showcase_scenario()), timing=False)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(1, dtype=np.float32))
    steps, k_env = env.filter.stats.steps, env.unwrapped.k
    for bad in (np.zeros((1, 1)), np.zeros(2), np.array([np.nan]), "left", [[0.1]]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
        assert env.filter.stats.steps == steps and env.unwrapped.k == k_env
    _, _, _, _, info = env.step(np.zeros(1))
    assert info["shield"]["k"] == 5 and env.filter.stats.steps == steps + 1


def _boundary_riders(des, rng, n: int):
    """States and the last certified input found by bisection: x̂ rides the pre-check bound."""
    m = des.model
    sch = lane_schedule(C, m.ts, m.vx, 200, ())
    g = RSCA(des)
    X = C.state_box(m.ts)
    found = []
    while len(found) < n:
        x0 = rng.uniform(X.lb, X.ub) * rng.uniform(0.3, 1.0)
        try:
            g.reset(x0, sch)
        except InfeasibleStartError:
            continue

        def certified(a: float, x0=x0) -> bool:
            g.reset(x0, sch)
            return g.certify(x0, np.array([a * C.max_steering]), 0).mode == "operating"

        ok_hi, ok_lo = certified(1.0), certified(-1.0)
        if ok_hi == ok_lo:
            continue
        good, bad = (1.0, -1.0) if ok_hi else (-1.0, 1.0)
        for _ in range(64):
            mid = 0.5 * (good + bad)
            if certified(mid):
                good = mid
            else:
                bad = mid
        found.append((x0, good))
    return found


def test_boundary_riding_inputs_with_vertex_disturbances_stay_inside_X():
    # before: the pre-check x̂ ∈ X ⊖ D had no margin and the env sums A x + B u + E psi + d in
    # another order: 22 of 903 such riders at 20 m/s landed one ulp (1.8e-15 m/s) outside X
    des = rg.design_rsca(rg.lateral_error_model(20.0), 1e-3)
    m, dbar = des.model, 1e-3
    rng = np.random.default_rng(7)
    worst_slack = np.inf
    for x0, a in _boundary_riders(des, rng, 250):
        xhat = m.A @ x0 + m.B[:, 0] * (a * C.max_steering)  # the env's order
        pre = des.X_minus_D
        worst_slack = min(worst_slack, float(np.min(np.minimum(pre.ub - xhat, xhat - pre.lb))))
        vertex = np.where(xhat >= 0, dbar, -dbar)  # the worst vertex: every component outwards

        def push(rng_, k, x, v=vertex):
            return v

        env = LaneKeepingEnv(Scenario(speed=20.0, disturbance_bound=dbar, x0=tuple(x0)), disturbance_mode=push)
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.array([a]))
        assert not info["constraint_violation"], (x0, a, info["state"])
    # the certified x̂ keeps the documented margin (covers the env's different rounding)
    assert worst_slack >= ARITHMETIC_MARGIN - 1e-13, worst_slack
    assert worst_slack < 1e-6  # and these really are boundary riders


def test_env_and_shield_share_one_closed_obstacle_set():
    # before: the env flagged a collision with the car exactly on the shield's own bound
    o = Obstacle(-1.0, 5.0, -2.0, 0.06)  # alongside the car at k = 0
    below, above = passing_bounds(o, C.vehicle_width)
    half_w = C.vehicle_width / 2
    assert above - half_w < o.y_max  # the trap: recomputing the edge from e_y rounds into the obstacle
    for e_y, collides in ((above, False), (np.nextafter(above, -np.inf), True), (below, False)):
        env = LaneKeepingEnv(Scenario(obstacles=(o,), x0=(float(e_y), 0.0, 0.0, 0.0)))
        _, info = env.reset(seed=0)
        assert info["constraint_violation"] is collides, e_y
    sch = lane_schedule(C, 0.1, 12.0, 40, [o], side="upper")
    assert sch.lb[0, 0] == above  # the very same float bounds the shield's X_0


def test_plans_in_decisions_are_read_only():
    # before: zeroing Decision.solution.z in place changed the next backup input
    des = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    f = RSCA(des)
    sch = lane_schedule(C, 0.1, 12.0, 150, ())
    f.reset(np.zeros(4), sch)
    dec = f.certify(np.zeros(4), np.array([0.05]), 0)
    for arr in (dec.solution.z, dec.plan, dec.solution.u_bar, dec.solution.x0):
        with pytest.raises(ValueError, match="read-only"):
            arr[...] = 0.0
    with pytest.raises(TypeError, match="read-only"):
        des.terminal_sets["upper"] = des.terminal_sets["lower"]
    with pytest.raises(ValueError, match="read-only"):
        des.K[0, 0] = 0.0


def test_step_after_a_failed_reset_says_reset_first():
    # before: RuntimeError("no backup plan at step 0")
    env = SafetyWrapper(LaneKeepingEnv(), infeasible_start="raise")
    env.reset(seed=0)
    blocked = Scenario(speed=20.0, obstacles=(Obstacle.centered(3.0, 5.0, 2.5),))
    with pytest.raises(InfeasibleStartError):
        env.reset(seed=0, options={"scenario": blocked})
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(np.zeros(1))
    f = RSCA(rg.design_rsca(rg.lateral_error_model(20.0), 1e-2))
    with pytest.raises(InfeasibleStartError):
        f.reset(np.zeros(4), lane_schedule(C, 0.1, 20.0, 60, list(blocked.obstacles)))
    with pytest.raises(RuntimeError, match="reset"):
        f.certify(np.zeros(4), np.zeros(1), 0)


def _adversarial_violations(env, episodes: int, seed: int) -> tuple[int, int]:
    drivers = [AdversarialDriver(+1), AdversarialDriver(-1), RandomDriver(seed=seed, bang_bang=True)]
    violations = failures = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        drv = drivers[ep % len(drivers)]
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(drv.predict(obs)[0])
            violations += bool(info["constraint_violation"])
            failures += bool(info["shield"]["controller_failure"])
            done = term or trunc
    return violations, failures


def test_one_adapter_shared_by_differently_configured_envs():
    # before: the adapter memoised designs by (speed, level, ts): the 20-degree env got the
    # 34-degree design (8 of 8 episodes violated, 7 Controller failures); a heavier car likewise
    adapter = LaneKeepingAdapter()
    sampler = PaperScenarioSampler(level=1e-2, speeds=(12.0,))
    base = SafetyWrapper(LaneKeepingEnv(scenario_sampler=sampler, disturbance_mode="vertex"), adapter=adapter)
    narrow = SafetyWrapper(
        LaneKeepingEnv(
            scenario_sampler=sampler,
            disturbance_mode="vertex",
            constraints=LaneConstraints(max_steering=math.radians(20)),
        ),
        adapter=adapter,
    )
    heavy = SafetyWrapper(
        LaneKeepingEnv(scenario_sampler=sampler, disturbance_mode="vertex", params=VehicleParams(m=3500.0)),
        adapter=adapter,
    )
    designs = []
    for env in (base, narrow, heavy):
        env.reset(seed=0)
        designs.append(env.filter.design)
    assert designs[1].U.ub[0] == pytest.approx(math.radians(20))
    assert not np.array_equal(designs[2].model.B, designs[0].model.B)
    assert len({d.fingerprint for d in designs}) == 3
    for env in (narrow, heavy):
        assert _adversarial_violations(env, 8, seed=40) == (0, 0)
