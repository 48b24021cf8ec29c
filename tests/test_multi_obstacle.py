"""Any static obstacle layout: the terminal-set family, per-step admissibility, sides per obstacle,
and refusals of what cannot be guaranteed (issue 12)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, PurePursuit, RandomDriver
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import BlockedRoadError, lane_corridors
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.obstacles import Obstacle
from rsca_gym.rsca import RSCA, InfeasibleStartError
from rsca_gym.scenarios import Scenario, multi_obstacle_scenarios

C = LaneConstraints()
LEVELS = (1e-2, 1e-3, 1e-4)
SPEEDS = (5.0, 8.0, 12.0, 16.0, 20.0)
TWO = (Obstacle.centered(42.1, 4.48, 2.30, -4.71), Obstacle.centered(123.4, 6.13, 2.19, 4.54))
SLALOM = (
    Obstacle.centered(40.0, 5.0, 2.0, -3.0),
    Obstacle.centered(75.0, 5.0, 2.0, 3.0),
    Obstacle.centered(110.0, 5.0, 2.0, -3.0),
)
EDGE_AND_CENTRE = (Obstacle.centered(50.0, 6.0, 1.5, 8.0 - 0.75), Obstacle.centered(52.0, 5.0, 2.0, 0.0))
BLOCKED = (Obstacle(60.0, 5.0, -8.0, -0.5), Obstacle(60.0, 5.0, -0.6, 8.0))


def _drivers(seed: int):
    return {
        "pure-pursuit": PurePursuit(),
        "adversarial+": AdversarialDriver(+1),
        "adversarial-": AdversarialDriver(-1),
        "bang-bang": RandomDriver(seed=seed, bang_bang=True),
    }


def _episode(env, driver, seed: int, scenario=None) -> dict:
    """One episode through the wrapper; violations are the env's own (true, non-convex) test."""
    options = None if scenario is None else {"scenario": scenario}
    obs, _ = env.reset(seed=seed, options=options)
    out = {"violations": 0, "failures": 0, "detections": 0, "detection_step_violations": 0, "steps": 0}
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
        sh = info["shield"]
        bad = bool(info["constraint_violation"])
        out["violations"] += bad
        out["failures"] += sh["controller_failure"]
        out["detections"] += sh["detection"]
        out["detection_step_violations"] += bad and sh["detection"]  # the Corollary's step
        out["steps"] += 1
        done = term or trunc
    return out


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("layout", ["two obstacles (issue 12)", "slalom", "edge-hugging beside a centred one"])
def test_layouts_are_accepted_and_safe(level, layout):
    obstacles = {"two obstacles (issue 12)": TWO, "slalom": SLALOM}.get(layout, EDGE_AND_CENTRE)
    speed = 11.0 if obstacles is TWO else 12.0
    sc = Scenario(speed=speed, disturbance_bound=level, obstacles=obstacles)
    for handback in ("never", "certified"):
        env = SafetyWrapper(
            LaneKeepingEnv(sc, disturbance_mode="vertex", terminate_on_violation=False), handback=handback
        )
        for name, drv in _drivers(seed=int(level * 1e5)).items():
            r = _episode(env, drv, seed=7)
            assert r["violations"] == 0 and r["failures"] == 0, (layout, level, handback, name, r)
            if name != "pure-pursuit":
                assert r["detections"] > 0  # the adversaries do make the shield act


def test_pure_pursuit_passes_the_two_obstacles_unshielded_and_shielded():
    sc = Scenario(speed=11.0, disturbance_bound=1e-2, obstacles=TWO)
    raw = _episode(SafetyWrapper(LaneKeepingEnv(sc, terminate_on_violation=False), filter="none"), PurePursuit(), 1)
    assert raw["violations"] == 0  # the gap between them is real
    shielded = _episode(SafetyWrapper(LaneKeepingEnv(sc, terminate_on_violation=False)), PurePursuit(), 1)
    assert shielded["violations"] == 0 and shielded["failures"] == 0


def test_a_road_blocked_edge_to_edge_is_refused_at_reset():
    sc = Scenario(speed=12.0, obstacles=BLOCKED)
    env = SafetyWrapper(LaneKeepingEnv(sc))
    with pytest.raises(BlockedRoadError, match=r"blocked at s = 5\d\.\d m .*obstacle\(s\) 0, 1"):
        env.reset(seed=0, options={"scenario": sc})
    with pytest.raises(InfeasibleStartError):  # also without the explicit scenario (resampling the same one)
        SafetyWrapper(LaneKeepingEnv(sc)).reset(seed=0)
    # unshielded, the same road is crashed into
    raw = _episode(SafetyWrapper(LaneKeepingEnv(sc, terminate_on_violation=False), filter="none"), PurePursuit(), 0)
    assert raw["violations"] > 0


def test_a_gap_narrower_than_the_tube_is_refused_with_its_reason():
    des = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    tube = float(des.Z_box.ub[0] - des.Z_box.lb[0])
    gap = 1.8 + 0.5 * tube  # the car fits, its tube does not
    obstacles = (Obstacle(60.0, 5.0, gap / 2, 8.0), Obstacle(60.0, 5.0, -8.0, -gap / 2))
    with pytest.raises(BlockedRoadError, match="no gap of"):
        lane_corridors(C, 0.1, 12.0, 150, obstacles, min_width=tube)
    assert len(lane_corridors(C, 0.1, 12.0, 150, obstacles)) == 1  # without the tube a corridor exists


def _upper_blocked_late(vx: float = 12.0, T: int = 200):
    """An obstacle on the upper edge far beyond the first horizons: the upper band is admissible
    only for plans ending after the car has passed it."""
    o = Obstacle(float(vx * 0.1 * 150), 20.0, 4.0, 8.0)  # the car meets it around step 150
    alts = lane_corridors(C, 0.1, vx, T, [o])
    return o, alts


def test_a_band_blocked_after_the_horizon_is_not_used():
    des = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    o, alts = _upper_blocked_late()
    f = RSCA(des, handback="certified")
    x = np.zeros(4)
    f.reset(x, alts)
    t_upper = f.admissible_from("0:below", "upper")
    assert 150 < t_upper < math.inf  # admissible only once the obstacle is behind the car
    rng = np.random.default_rng(0)
    m, used = des.model, set()
    for k in range(170):
        dec = f.certify(x, np.array([des.U.ub[0]]), k)  # full lock towards the upper edge
        if dec.plan_role is not None:
            end = dec.plan_step + (1 if dec.plan_role == "supervisor" else 0) + dec.plan.shape[0] - 1
            assert end >= f.admissible_from(dec.corridor, dec.terminal), (k, dec.corridor, dec.terminal, end)
            used.add((dec.terminal, end >= t_upper))
        x = m.A @ x + m.B @ dec.u_applied + rng.choice([-1, 1], 4) * des.D.ub
        assert not (o.overlaps(12.0 * 0.1 * (k + 1), 4.5) and 4.0 - 0.9 < x[0] < 8.0 + 0.9)
    assert ("upper", False) not in used  # never ended in the blocked band before it was admissible
    assert len(used) >= 2  # plans did end in other sets meanwhile


def test_the_controller_keeps_the_pair_it_took_over_and_never_switches_to_an_inadmissible_one():
    rng = np.random.default_rng(3)
    for level in LEVELS:
        des = rg.design_rsca(rg.lateral_error_model(12.0), level)
        for obstacles in (TWO, SLALOM, EDGE_AND_CENTRE):
            alts = lane_corridors(C, 0.1, 12.0, 160, obstacles, min_width=float(des.Z_box.ub[0] - des.Z_box.lb[0]))
            f = RSCA(des, handback="never")
            x = np.zeros(4)
            f.reset(x, alts)
            sup_pair = None
            took_over = 0
            for k in range(150):
                u = np.array([rng.choice([-1.0, 1.0]) * des.U.ub[0]])
                dec = f.certify(x, u, k)
                if dec.mode == "operating":
                    sup_pair = (dec.corridor, dec.terminal)
                if dec.plan_role == "controller":
                    assert dec.plan_step + dec.plan.shape[0] - 1 >= f.admissible_from(dec.corridor, dec.terminal)
                    assert dec.plan.shape[0] == des.horizon  # N - 1 steps: N states
                    if took_over == 1 and sup_pair is not None:  # the first Controller step: the candidate
                        assert (dec.corridor, dec.terminal) == sup_pair
                if dec.mode != "operating":
                    took_over += 1
                x = des.model.A @ x + des.model.B @ dec.u_applied + rng.choice([-1, 1], 4) * des.D.ub
                assert not dec.controller_failure


def _campaign(level: float, n: int, seed: int) -> dict:
    scenarios = multi_obstacle_scenarios(n, seed=seed)
    rng = np.random.default_rng(seed)
    env = SafetyWrapper(LaneKeepingEnv(disturbance_mode="vertex", terminate_on_violation=False), handback="certified")
    drivers = list(_drivers(seed).values())[1:]  # the adversaries
    totals = {"episodes": 0, "refused": 0, "violations": 0, "failures": 0, "detection_step_violations": 0}
    for i, sc in enumerate(scenarios):
        sc = replace(sc, disturbance_bound=level, speed=float(rng.choice(SPEEDS)))
        try:
            r = _episode(env, drivers[i % len(drivers)], seed=seed + i, scenario=sc)
        except InfeasibleStartError:
            totals["refused"] += 1
            continue
        totals["episodes"] += 1
        for key in ("violations", "failures", "detection_step_violations"):
            totals[key] += r[key]
    return totals


@pytest.mark.parametrize("level", LEVELS)
def test_multi_obstacle_campaign_adversarial_vertex(level):
    t = _campaign(level, 60, seed=int(level * 1e6))
    print(f"multi-obstacle campaign at {level}: {t}")
    assert t["episodes"] >= 50 and t["violations"] == 0 and t["failures"] == 0, t
    assert t["detection_step_violations"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("level", LEVELS)
def test_multi_obstacle_campaign_long(level):
    t = _campaign(level, 2100, seed=77 + int(level * 1e6))
    rate = t["refused"] / (t["episodes"] + t["refused"])
    print(f"multi-obstacle campaign at {level}: {t}, refusal rate {100 * rate:.1f}%")
    assert t["episodes"] >= 2000 and t["violations"] == 0 and t["failures"] == 0, t
