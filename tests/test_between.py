"""Continuous-time safety (issue 22, item 4): no obstacle and no road edge may fall between samples.

The env's own check between samples is tested against an independent oracle (the ODE integrated
by scipy's RK45 and the footprints as rectangles at 4,000 instants per step); the shield's bound on
the motion between samples against the same oracle; and the shield end to end against attackers
that exploit the gap between samples: a point car, a 120 m/s car from behind, a short car at speed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, RandomDriver
from rsca_gym.design import design_rsca
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.intersample import InterSample
from rsca_gym.model import continuous_lateral_model, lateral_error_model
from rsca_gym.obstacles import Obstacle
from rsca_gym.scenarios import Scenario, multi_obstacle_scenarios, traffic_scenarios

POINT_CAR = Scenario(speed=20.0, obstacles=(Obstacle.centered(31.0, 1.0, 1.0),))
# 10 m a step relative to the car; car and obstacle overlap over 9 m: never at a sample from 57 m behind
FAST_CAR = Scenario(speed=20.0, obstacles=(Obstacle.centered(-57.0, 4.5, 1.8, speed=120.0),), road_length=40.0)


def _run(env, action=0.0) -> dict:
    env.reset(seed=0)
    out = {"violations": 0, "interventions": 0, "steps": 0}
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.array([action]))
        out["violations"] += bool(info["constraint_violation"])
        out["interventions"] += bool(info.get("shield", {}).get("intervened", False))
        out["steps"] += 1
        done = term or trunc
    return out


@pytest.mark.parametrize("scenario, car_length", [(POINT_CAR, 0.0), (FAST_CAR, 4.5)])
def test_what_passes_between_samples_is_seen_avoided_or_refused(scenario, car_length):
    """Driving straight, the car meets the obstacle only between two samples: the sampled env
    does not see it, the continuous env does; shielded, the crash is avoided (continuous) or the
    episode refused with the reason (sampled)."""
    sampled = _run(LaneKeepingEnv(scenario, car_length=car_length, constraint_semantics="sampled"))
    continuous = _run(LaneKeepingEnv(scenario, car_length=car_length, terminate_on_violation=False))
    assert sampled["violations"] == 0  # the hole of the sampled semantics, on purpose
    assert continuous["violations"] >= 1
    shielded = _run(
        SafetyWrapper(LaneKeepingEnv(scenario, car_length=car_length, disturbance_mode="vertex")), action=0.0
    )
    assert shielded["violations"] == 0 and shielded["interventions"] > 0, shielded
    env = SafetyWrapper(LaneKeepingEnv(scenario, car_length=car_length, constraint_semantics="sampled"))
    with pytest.raises(ValueError, match="constraint_semantics='continuous'"):
        env.reset(seed=0)


# ------------------------------------------------------------------ the oracle
def _oracle_path(vx: float, x: np.ndarray, delta: float, psi: float, d: np.ndarray, n: int = 4001):
    """e_y over the step from the ODE (RK45, tight tolerances) plus the linear disturbance."""
    Ac, Bc, Ec = continuous_lateral_model(vx)

    def f(t, y):
        return Ac @ y + Bc[:, 0] * delta + Ec[:, 0] * psi

    taus = np.linspace(0.0, 0.1, n)
    sol = solve_ivp(f, (0.0, 0.1), x, t_eval=taus, rtol=1e-11, atol=1e-12, method="RK45")
    return taus, sol.y[0] + taus / 0.1 * d[0]


def _oracle_depth(env: LaneKeepingEnv, taus, ey, s0: float, rears0: np.ndarray, rears1: np.ndarray) -> float:
    """Deepest penetration strictly between the samples: road edges and obstacles as rectangles."""
    inner = slice(1, -1)
    depth = max(float(np.max(np.abs(ey[inner]))) - env.constraints.edge_limit, 0.0)
    half_w, half_l = env.constraints.vehicle_width / 2, env.car_length / 2
    for o, r0, r1 in zip(env._obstacles, rears0, rears1, strict=True):
        s = s0 + env.vx * taus[inner]
        rear = r0 + (r1 - r0) / 0.1 * taus[inner]
        y = ey[inner]
        # car [s - L/2, s + L/2] x [y - w/2, y + w/2] against [rear, rear + length] x [y_min, y_max]
        long_ok = (s + half_l > rear) & (s - half_l < rear + o.length)
        lat = np.minimum(y + half_w - o.y_min, o.y_max - (y - half_w))
        hit = long_ok & (lat > 0)
        if hit.any():
            depth = max(depth, float(np.max(lat[hit])))
    return depth


def test_the_envs_check_between_samples_agrees_with_an_independent_oracle():
    """Random steps near obstacles and edges (moving and parked obstacles, all speeds): wherever
    the oracle sees a penetration deeper than 1e-4 m the env reports a violation, and wherever the
    oracle sees none the env reports none either (at the samples and between them)."""
    rng = np.random.default_rng(28)
    checked = {"hit": 0, "clear": 0}
    for trial in range(300):
        vx = float(rng.choice([5.0, 12.0, 20.0]))
        car_length = float(rng.choice([0.0, 1.0, 4.5]))
        v_obs = float(rng.choice([0.0, 0.5 * vx, 3.0 * vx]))
        obstacle = Obstacle.centered(float(rng.uniform(-3, 8)), float(rng.uniform(0.3, 5)), 1.5, 0.0, speed=v_obs)
        env = LaneKeepingEnv(
            Scenario(speed=vx, obstacles=(obstacle,), road_length=50.0),
            car_length=car_length,
            terminate_on_violation=False,
            disturbance_mode=lambda rng_, k, x: np.array([0.02, 0.0, 0.0, 0.0]) * rng.uniform(-1, 1),
        )
        env.reset(seed=trial)
        env.x = np.array([rng.uniform(-7.0, 7.0), rng.uniform(-6, 6), rng.uniform(-0.6, 0.6), rng.uniform(-2, 2)])
        x0, s0, rears0 = env.x.copy(), env.s, env.obstacle_rears.copy()
        a = float(rng.uniform(-1, 1))
        _, _, _, _, info = env.step(np.array([a]))
        sample_viol = env._violation()  # the sample at the end of the step alone
        taus, ey = _oracle_path(vx, x0, a * env.delta_max, float(env._psi[0]), info["disturbance"])
        depth = _oracle_depth(env, taus, ey, s0, rears0, env.obstacle_rears)
        if depth > 1e-4:
            assert info["constraint_violation"], (trial, depth)
            checked["hit"] += 1
        elif depth == 0.0 and not sample_viol:
            assert not info["constraint_violation"], trial
            checked["clear"] += 1
    assert checked["hit"] >= 30 and checked["clear"] >= 30, checked


@pytest.mark.parametrize("vx", [5.0, 12.0, 20.0])
def test_the_shields_bound_between_samples_holds_against_the_oracle(vx):
    """For random states in X, inputs in U, previews in Psi and disturbances in D, the true e_y
    never leaves the straight line through the shield's instants by more than its remainder."""
    des = design_rsca(lateral_error_model(vx), 1e-2)
    motion = InterSample(des.model, des.X, des.U, des.psi_bound, 0)
    rng = np.random.default_rng(int(vx))
    worst = 0.0
    for _ in range(40):
        x = rng.uniform(des.X.lb, des.X.ub)
        u = rng.uniform(des.U.lb, des.U.ub)
        psi = rng.uniform(*des.psi_bound, size=1)
        d = rng.uniform(des.D.lb, des.D.ub)
        taus, ey = _oracle_path(vx, x, float(u[0]), float(psi[0]), d, n=2001)
        inst = motion.values(x[None], u[None], psi[None])[0] + motion.dfrac * d[0]
        line = np.interp(taus, motion.dfrac * 0.1, inst)
        worst = max(worst, float(np.max(np.abs(ey - line))))
    assert worst <= motion.remainder, (worst, motion.remainder)
    assert worst > 0.05 * motion.remainder  # the bound is not vacuous


@pytest.mark.parametrize("family", ["multi", "traffic"])
def test_short_fast_cars_never_touch_anything_between_samples(family):
    """A 0.5 m car (it covers 4x its length per step at 20 m/s), adversarial and bang-bang
    drivers, vertex noise: 0 violations at or between samples in every accepted episode."""
    scenarios = (multi_obstacle_scenarios if family == "multi" else traffic_scenarios)(24, 3)
    drivers = [AdversarialDriver(+1), AdversarialDriver(-1), RandomDriver(seed=5, bang_bang=True)]
    accepted = violations = 0
    for i, sc in enumerate(scenarios):
        env = SafetyWrapper(LaneKeepingEnv(car_length=0.5, disturbance_mode="vertex", obstacle_speed_mode="uniform"))
        try:
            obs, _ = env.reset(seed=i, options={"scenario": sc})
        except ValueError:
            continue  # refused at reset (a blocked road or no verified start): counted below
        accepted += 1
        driver = drivers[i % 3]
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
            violations += bool(info["constraint_violation"])
            assert not info["shield"]["controller_failure"]
            done = term or trunc
    assert violations == 0 and accepted >= 12, (accepted, violations)


def test_the_agents_own_step_is_checked_between_its_samples():
    """A car 8 cm inside the road edge, moving out at 4.9 m/s, the agent steering hard back:
    both samples of the step stay on the road, the path between them leaves it (the ODE oracle
    says by how much). The pre-check must refuse the agent's input (a detection by 'precheck'),
    never certify it because its two samples look fine."""
    from rsca_gym.constraints import LaneConstraints
    from rsca_gym.corridors import lane_schedule
    from rsca_gym.rsca import RSCA

    C = LaneConstraints()
    des = design_rsca(lateral_error_model(12.0), 1e-4, between=(0,))
    x = np.array([7.0236756, 4.9009274, 0.0066407, -2.8395946])
    u = np.array([-0.48046278])
    taus, ey = _oracle_path(12.0, x, float(u[0]), 0.0, np.zeros(4))
    assert ey[0] < C.edge_limit and ey[-1] < C.edge_limit - 0.05 and ey.max() > C.edge_limit + 1e-3
    f = RSCA(des)
    f.reset(x, lane_schedule(C, 0.1, 12.0, 100, [], continuous=True))
    dec = f.certify(x, u, 0)
    assert dec.mode == "backup" and dec.solver_status == "precheck", (dec.mode, dec.solver_status)


def test_a_plan_that_bulges_between_two_instants_is_refused():
    """D = 1e-6 (the tube is 35 µm wide), a nominal step whose e_y peaks 1.4 mm above every one of
    the shield's 17 instants (a state at X's extremes, found by search): an upper bound that all
    instants and the tube's reach clear is still crossed between them, and only the remainder
    between instants tells; the plan must be refused."""
    from rsca_gym.between import BetweenSamples

    des = design_rsca(lateral_error_model(12.0), 1e-6, between=(0,))
    chk = BetweenSamples(des, 0)
    x = np.array([-1.139726722420047, 3.2578048952468013, -1.3719655930591217, 0.08028994476723561])
    u = np.array([0.5168697787360433])
    y = chk.motion.values(x[None], u[None], np.zeros((1, 1)))[0]
    taus, ey = _oracle_path(12.0, x, float(u[0]), 0.0, np.zeros(4))
    # the tube's reach h_{Z ⊕ D}(v_j) and the disturbance's share alone, computed here by LP
    n, m, C = 4, 1, chk.motion.C
    V = C[:, :n] + C[:, n : n + m] @ des.K
    D = des.D
    reach = des.Z.support(V) + V @ (0.5 * (D.lb + D.ub)) + np.abs(V) @ (0.5 * (D.ub - D.lb))
    reach = reach + chk.motion.dfrac * D.ub[0]
    hi = float(np.max(y + reach)) + 1e-6  # every instant clears it by the tube's reach
    assert ey.max() > hi + 1e-4  # ... and the true path crosses it between two instants
    assert not chk.plan_ok(x[None], u[None], np.zeros((1, 1)), np.array([-1e9]), np.array([hi]), True)
    from rsca_gym import fast

    compiled = fast.kernels()  # the compiled check too, where numba is installed
    if compiled is not None:
        quick = BetweenSamples(des, 0, compiled)
        assert not quick.plan_ok(x[None], u[None], np.zeros((1, 1)), np.array([-1e9]), np.array([hi]), True)


def test_the_qps_plan_inside_both_intervals_of_each_sample(monkeypatch):
    """A sample belongs to two steps: its bounds are the intersection of both steps' rows, so the
    QPs' plans pass the check between samples almost always (measured 4 of 2,603 rejected over
    these episodes; with the sample bound of one row only, 74 of 2,666). The safety does not hang
    on it (every plan is checked between samples); how often the shield has to refuse a plan does."""
    import rsca_gym.roles as roles
    from rsca_gym.agents import PurePursuit
    from rsca_gym.rsca import InfeasibleStartError

    count = {"plans": 0, "rejected": 0}
    original = roles.PlanningRoles._plan_between_ok

    def counted(self, role, i, sol, k):
        ok = original(self, role, i, sol, k)
        count["plans"] += 1
        count["rejected"] += not ok
        return ok

    monkeypatch.setattr(roles.PlanningRoles, "_plan_between_ok", counted)
    for i, sc in enumerate(multi_obstacle_scenarios(20, 2)):
        env = SafetyWrapper(LaneKeepingEnv(disturbance_mode="vertex"))
        try:
            obs, _ = env.reset(seed=i, options={"scenario": sc})
        except InfeasibleStartError:
            continue
        driver = [PurePursuit(), AdversarialDriver(1)][i % 2]
        done = False
        while not done:
            obs, _, term, trunc, _ = env.step(driver.predict(obs)[0])
            done = term or trunc
    assert count["plans"] > 1000 and count["rejected"] <= 0.01 * count["plans"], count
