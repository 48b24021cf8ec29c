"""Traffic: obstacles moving at speeds in a declared range, predicted as sets (issue 13)."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, PurePursuit, RandomDriver
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_corridors
from rsca_gym.envs import ENV_ID, ENV_ID_V0, LaneKeepingEnv
from rsca_gym.obstacles import OCCUPANCY_MARGIN, Obstacle, predict_occupancy, refresh_occupancy
from rsca_gym.rsca import RSCA, InfeasibleStartError
from rsca_gym.scenarios import LANES, Scenario, traffic_scenarios

C = LaneConstraints()
LEVELS = (1e-2, 1e-3, 1e-4)
SPEEDS = (5.0, 8.0, 12.0, 16.0, 20.0)


class SwitchingSpeeds:
    """An adversarial speed callable: each obstacle jumps between the ends of its range, holding
    each for a random 2-15 steps (seeded)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.state: dict[int, tuple[float, int]] = {}

    def __call__(self, rng, k: int, i: int, o: Obstacle) -> float:
        v, left = self.state.get(i, (o.v_hi, 0))
        if left <= 0:
            v, left = (o.v_lo if v == o.v_hi else o.v_hi), int(self.rng.integers(2, 16))
        self.state[i] = (v, left - 1)
        return v


def _episode(env, driver, seed, scenario=None):
    options = None if scenario is None else {"scenario": scenario}
    obs, _ = env.reset(seed=seed, options=options)
    out = {"violations": 0, "failures": 0, "detections": 0, "steps": 0}
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
        out["violations"] += bool(info["constraint_violation"])
        out["failures"] += info["shield"]["controller_failure"]
        out["detections"] += info["shield"]["detection"]
        out["steps"] += 1
        done = term or trunc
    return out


# ----------------------------------------------------------------------------- the env
def test_obstacles_move_by_their_speed_and_collisions_use_true_positions():
    car = Obstacle.centered(30.0, 4.5, 1.8, 0.0, speed=6.0)
    env = LaneKeepingEnv(
        Scenario(speed=12.0, obstacles=(car,), road_length=200.0), disturbance_mode=lambda r, k, x: np.zeros(4)
    )
    env.reset(seed=0)
    for k in range(1, 60):
        _, _, term, _, info = env.step(np.zeros(1))
        np.testing.assert_allclose(env.obstacle_rears, [30.0 + 6.0 * 0.1 * k], rtol=0, atol=1e-12)
        if term:
            break
    # the ego (12 m/s) catches the 6 m/s car on the centre line: its front 1.2 k + 2.25 passes the
    # car's rear 30 + 0.6 k after k > 27.75 / 0.6 = 46.25 steps
    assert term and info["constraint_violation"] and info["k"] == 47


def test_speed_modes_and_out_of_range_speeds():
    car = Obstacle.centered(30.0, 4.5, 1.8, 4.0, speed=5.0, speed_range=(2.0, 8.0))
    sc = Scenario(speed=12.0, obstacles=(car,), road_length=150.0)
    env = LaneKeepingEnv(sc, obstacle_speed_mode="uniform")
    env.reset(seed=1)
    prev = env.obstacle_rears.copy()
    for _ in range(20):
        env.step(np.zeros(1))
        step = (env.obstacle_rears - prev)[0] / 0.1
        assert 2.0 <= step <= 8.0 + 1e-9
        prev = env.obstacle_rears.copy()
    bad = LaneKeepingEnv(sc, obstacle_speed_mode=lambda rng, k, i, o: 9.0)
    bad.reset(seed=0)
    with pytest.raises(ValueError, match="outside its range"):
        bad.step(np.zeros(1))
    with pytest.raises(ValueError, match="obstacle_speed_mode"):
        LaneKeepingEnv(sc, obstacle_speed_mode="fast")
    with pytest.raises(ValueError, match="speed_range"):
        Obstacle.centered(30.0, 4.5, 1.8, speed=9.0, speed_range=(2.0, 8.0))
    with pytest.raises(ValueError, match="speed"):
        Obstacle.centered(30.0, 4.5, 1.8, speed=-1.0)


def test_the_observation_shows_the_next_obstacles_relative_speed_and_v0_keeps_its_layout():
    car = Obstacle.centered(30.0, 4.5, 1.8, 0.0, speed=6.0)
    sc = Scenario(speed=12.0, obstacles=(car,), road_length=150.0)
    v1 = gym.make(ENV_ID, scenario=sc)
    v0 = gym.make(ENV_ID_V0, scenario=sc)
    o1, _ = v1.reset(seed=0)
    o0, _ = v0.reset(seed=0)
    assert o1.shape == (16,) and o0.shape == (15,)
    np.testing.assert_array_equal(o1[:15], o0)
    assert o1[15] == pytest.approx((6.0 - 12.0) / 20.0)
    o1, *_ = v1.step(np.zeros(1, dtype=np.float32))
    assert o1[5] == pytest.approx((30.0 + 0.6 - (1.2 + 2.25)) / 100.0)  # the gap to its current rear


# ------------------------------------------------------------------------ the prediction
def test_predicted_occupancy_is_the_reachable_interval():
    o = Obstacle.centered(30.0, 4.5, 1.8, 0.0, speed=5.0, speed_range=(2.0, 8.0))
    occ = predict_occupancy([o], 50, 0.1)
    t = np.arange(50) * 0.1
    np.testing.assert_allclose(occ.rear[0], 30.0 + 2.0 * t - OCCUPANCY_MARGIN, rtol=0, atol=1e-12)
    np.testing.assert_allclose(occ.front[0], 30.0 + 8.0 * t + 4.5 + OCCUPANCY_MARGIN, rtol=0, atol=1e-12)
    parked = predict_occupancy([Obstacle.centered(30.0, 4.5, 1.8)], 5, 0.1)
    assert np.all(parked.rear == 30.0) and np.all(parked.front == 34.5)  # exactly the box


def test_the_refresh_is_a_subset_of_the_previous_prediction_at_every_future_step():
    rng = np.random.default_rng(0)
    obstacles = [
        Obstacle.centered(float(rng.uniform(10, 60)), 4.5, 1.8, lane, speed=5.0, speed_range=(2.0, 9.0))
        for lane in LANES
    ]
    T = 120
    occ = predict_occupancy(obstacles, T, 0.1)
    rears = np.array([o.s for o in obstacles])
    for k in range(1, 100):
        rears = rears + rng.uniform(2.0, 9.0, 3) * 0.1  # speeds inside the range
        new, breach = refresh_occupancy(occ, obstacles, rears, k, 0.1)
        assert not breach.any()
        assert np.all(new.rear[:, k:] >= occ.rear[:, k:]) and np.all(new.front[:, k:] <= occ.front[:, k:])
        assert np.all(new.rear[:, k] <= rears) and np.all(new.front[:, k] >= rears + 4.5)  # contains the truth
        occ = new
    # a speed outside the range is reported as a breach, and the prediction restarts from the truth
    rears = rears + 0.5  # 5 m/s: in range
    out, breach = refresh_occupancy(occ, obstacles, rears + np.array([0.0, 5.0, 0.0]), 100, 0.1)
    assert breach.tolist() == [False, True, False]
    assert out.rear[1, 100] <= rears[1] + 5.0 <= out.front[1, 100] - 4.5


def test_a_plan_certified_before_a_refresh_stays_feasible_after_it():
    des = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    zb = des.Z_box
    car = Obstacle.centered(25.0, 4.5, 1.8, 0.0, speed=6.0, speed_range=(2.4, 12.0))
    T = 150
    occ = predict_occupancy([car], T, 0.1)
    alts = lane_corridors(C, 0.1, 12.0, T, [car], occupancy=occ, min_width=float(zb.ub[0] - zb.lb[0]))
    labels = [a.label for a in alts]
    f = RSCA(des, handback="never")
    x = np.zeros(4)
    f.reset(x, alts)
    rng = np.random.default_rng(4)
    rear = car.s
    for k in range(60):
        dec = f.certify(x, np.array([0.0]), k, alts)  # Pure-Pursuit-like: straight at the car
        rear += rng.uniform(2.4, 12.0) * 0.1
        occ2, breach = refresh_occupancy(occ, [car], np.array([rear]), k + 1, 0.1)
        new = lane_corridors(C, 0.1, 12.0, T, [car], occupancy=occ2, labels=labels)
        assert not breach.any()
        for a_old, a_new in zip(alts, new, strict=True):  # every corridor only grows
            assert np.all(a_new.lb[k + 1 :] <= a_old.lb[k + 1 :]) and np.all(a_new.ub[k + 1 :] >= a_old.ub[k + 1 :])
        if dec.plan_role == "supervisor":  # the stored plan satisfies the refreshed constraints
            a = {s.label: s for s in new}[dec.corridor].padded(des.horizon + 2)
            steps = dec.plan_step + 1 + np.arange(des.horizon)
            assert np.all(dec.plan[:-1] >= a.lb[steps] - zb.lb - 1e-9) and np.all(
                dec.plan[:-1] <= a.ub[steps] - zb.ub + 1e-9
            )
        x = des.model.A @ x + des.model.B @ dec.u_applied + rng.choice([-1.0, 1.0], 4) * des.D.ub
        assert not dec.controller_failure  # the Controller stays feasible across refreshes
        alts, occ = new, occ2


# ------------------------------------------------------------------------ closed loops
@pytest.mark.parametrize("level", LEVELS)
def test_a_car_ahead_whose_speed_switches_between_its_bounds_is_never_hit(level):
    vx = 12.0
    car = Obstacle.centered(30.0, 4.5, 1.8, 0.0, speed=0.6 * vx, speed_range=(0.2 * vx, 1.0 * vx))
    sc = Scenario(speed=vx, disturbance_bound=level, obstacles=(car,), road_length=300.0)
    drivers = {
        "pure-pursuit": PurePursuit(),
        "adversarial+": AdversarialDriver(+1),
        "adversarial-": AdversarialDriver(-1),
        "bang-bang": RandomDriver(seed=2, bang_bang=True),
    }
    for handback in ("certified", "never"):
        for name, drv in drivers.items():
            env = SafetyWrapper(
                LaneKeepingEnv(
                    sc, disturbance_mode="vertex", obstacle_speed_mode=SwitchingSpeeds(9), terminate_on_violation=False
                ),
                handback=handback,
            )
            r = _episode(env, drv, seed=5)
            assert r["violations"] == 0 and r["failures"] == 0, (level, handback, name, r)
            assert r["detections"] > 0
    raw = SafetyWrapper(
        LaneKeepingEnv(sc, obstacle_speed_mode=SwitchingSpeeds(9), terminate_on_violation=False), filter="none"
    )
    assert _episode(raw, PurePursuit(), seed=5)["violations"] > 0  # Pure Pursuit alone hits it


def test_traffic_scenarios_are_cars_in_lanes_with_feasible_starts():
    scs = traffic_scenarios(12, seed=3)
    assert any(sc.meta["in_ego_lane"] for sc in scs)
    env = SafetyWrapper(LaneKeepingEnv())
    for sc in scs:
        assert 1 <= len(sc.obstacles) <= 3
        for o in sc.obstacles:
            assert (o.length, o.width) == (4.5, pytest.approx(1.8))
            assert 0.5 * (o.y_min + o.y_max) in LANES
            assert 0 <= o.v_lo <= o.speed <= o.v_hi <= sc.speed
        env.reset(seed=0, options={"scenario": sc})  # accepted: a verified safe continuation exists


def _campaign(level: float, n: int, seed: int) -> dict:
    scenarios = traffic_scenarios(n, seed=seed, check_feasible=False)
    rng = np.random.default_rng(seed)
    drivers = [AdversarialDriver(+1), AdversarialDriver(-1), RandomDriver(seed=seed, bang_bang=True), PurePursuit()]
    totals = {"episodes": 0, "refused": 0, "violations": 0, "failures": 0}
    for i, sc in enumerate(scenarios):
        vx = float(rng.choice(SPEEDS))
        cars = tuple(
            replace(o, speed=o.speed / sc.speed * vx, speed_range=tuple(v / sc.speed * vx for v in o.speed_range))
            for o in sc.obstacles
        )
        sc = replace(sc, speed=vx, disturbance_bound=level, obstacles=cars, road_length=max(200.0, 15.0 * vx))
        env = SafetyWrapper(
            LaneKeepingEnv(
                disturbance_mode="vertex", obstacle_speed_mode=SwitchingSpeeds(seed + i), terminate_on_violation=False
            ),
            handback="certified",
        )
        try:
            r = _episode(env, drivers[i % len(drivers)], seed=seed + i, scenario=sc)
        except InfeasibleStartError:
            totals["refused"] += 1
            continue
        totals["episodes"] += 1
        totals["violations"] += r["violations"]
        totals["failures"] += r["failures"]
    return totals


@pytest.mark.parametrize("level", LEVELS)
def test_traffic_campaign_adversarial_drivers_and_speeds(level):
    t = _campaign(level, 24, seed=int(level * 1e6) + 1)
    print(f"traffic campaign at {level}: {t}")
    assert t["episodes"] >= 20 and t["violations"] == 0 and t["failures"] == 0, t


@pytest.mark.slow
@pytest.mark.parametrize("level", LEVELS)
def test_traffic_campaign_long(level):
    # drawn without the acceptance test: the continuous-time default refuses up to ~12 % of these
    # dense scenes at the largest level (swept occupancies close more gaps), so 2,400 are drawn
    t = _campaign(level, 2400, seed=500 + int(level * 1e6))
    rate = t["refused"] / (t["episodes"] + t["refused"])
    print(f"traffic campaign at {level}: {t}, refusal rate {100 * rate:.1f}%")
    assert t["episodes"] >= 2000 and t["violations"] == 0 and t["failures"] == 0, t
