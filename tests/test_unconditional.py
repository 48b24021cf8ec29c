"""Safety that no solver delay, exception or bad input can break (issue 22), tried as an attacker would.

- A QP backend that goes silent (always "timeout") or crashes (always raises) at a random step of
  the episode: the shield must keep the car safe with no QP at all, for the rest of the episode
  (the Theorem's candidate: the last verified plan shifted, then its terminal law).
- After a detection the Controller starts from the backup plan's (alternative, terminal) pair.
- An exception after an action was certified ends the episode for the wrapper.
- A breach found by the per-step refresh is reported.
- Bad scenario fields fail at construction; deepcopy/pickle of a wrapped env work; every design
  passes ``verify_design`` before a filter uses it.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

import rsca_gym.design as design_module
from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, PurePursuit, RandomDriver
from rsca_gym.design import DesignVerificationError, design_rsca
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.model import lateral_error_model
from rsca_gym.obstacles import Obstacle
from rsca_gym.qp import DAQPBackend, QPResult
from rsca_gym.rsca import RSCA, InfeasibleStartError
from rsca_gym.scenarios import (
    PaperScenarioSampler,
    Scenario,
    multi_obstacle_scenarios,
    showcase_scenario,
    traffic_scenarios,
)

LEVELS = (1e-2, 1e-3, 1e-4)


class _Switch:
    """Shared by every backend of one filter: ``armed`` turns them all into the attacker."""

    def __init__(self, kind: str) -> None:
        self.kind, self.armed, self.calls = kind, False, 0


class _Attacker:
    """DAQP until armed; then a solver that never answers in time ("timeout") or always raises."""

    def __init__(self, switch: _Switch) -> None:
        self.switch, self.inner = switch, DAQPBackend()

    def setup(self, H, G, n_bounded) -> None:
        self.inner.setup(H, G, n_bounded)

    def solve(self, f, lower, upper) -> QPResult:
        if not self.switch.armed:
            return self.inner.solve(f, lower, upper)
        self.switch.calls += 1
        if self.switch.kind == "raise":
            raise RuntimeError("the solver crashed")
        return QPResult("timeout", None, 10.0)


class _Sleeper:
    """Drives straight (action 0) until step ``wake``, then full lock to one side for good."""

    def __init__(self, wake: int, side: float) -> None:
        self.wake, self.side, self.t = wake, side, 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.t += 1
        return np.array([0.0 if self.t <= self.wake else self.side], dtype=np.float32), state


def _families(level: float, seed: int):
    """A paper scenario, a multi-obstacle layout and a traffic scene at ``level``."""
    rng = np.random.default_rng(seed)
    paper = PaperScenarioSampler(level=level)(rng)
    multi = [s for s in multi_obstacle_scenarios(30, seed) if s.disturbance_bound == level]
    traffic = [s for s in traffic_scenarios(30, seed) if s.disturbance_bound == level]
    return {"paper": paper, "multi": multi[0], "traffic": traffic[0]}


def _attacked_episode(scenario: Scenario, kind: str, driver, arm_at: int, seed: int) -> dict:
    switch = _Switch(kind)
    base = LaneKeepingEnv(disturbance_mode="vertex", obstacle_speed_mode="uniform")
    env = SafetyWrapper(base, solver=lambda role: _Attacker(switch), handback="certified")
    try:
        obs, _ = env.reset(seed=seed, options={"scenario": scenario})
    except InfeasibleStartError:
        return {}
    out = {"steps": 0, "violations": 0, "failures": 0, "candidate_steps": 0, "status": set(), "timeout_steps": 0}
    out["nominal_outside"] = 0
    design = env.filter.design
    X_lo, X_hi = design.X.lb - design.D.lb, design.X.ub - design.D.ub  # X ⊖ D
    done = False
    while not done:
        if out["steps"] == arm_at:
            switch.armed = True
        obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
        sh = info["shield"]
        # every applied input, whichever role gave it, has its nominal next state in X ⊖ D (what the
        # proofs of D over the steps the shield takes rely on, highway_v0_proof.py)
        nominal = env.adapter.state(env.env) - env.monitor.last_residual
        out["nominal_outside"] += not bool(np.all((X_lo - 1e-9 <= nominal) & (nominal <= X_hi + 1e-9)))
        out["steps"] += 1
        out["violations"] += bool(info["constraint_violation"])
        out["failures"] += sh["controller_failure"]
        out["candidate_steps"] += bool(env.last_decision.candidate)
        if switch.armed:
            assert sh["intervened"], "an unverified agent action was applied while the solver was silent"
            out["status"].add(sh["solver_status"].split(":")[0])
        out["timeout_steps"] += sh["solver_status"] == "timeout"
        done = term or trunc
    out["timeouts"] = sh["episode"]["timeouts"]
    out["solver_calls"] = switch.calls
    return out


@pytest.mark.parametrize("kind", ["timeout", "raise"])
def test_a_solver_that_goes_silent_never_makes_the_car_unsafe(kind):
    """Paper, multi-obstacle and traffic scenes at every level, adversarial, bang-bang and sleeper
    drivers, vertex disturbances; the backend goes silent at a random step: 0 violations, 0
    Controller failures, no agent action applied after that, and every applied input's nominal
    next state in X ⊖ D (agent, backup, Controller and candidate steps alike)."""
    rng = np.random.default_rng(22)
    total = {"steps": 0, "after": 0, "violations": 0, "failures": 0, "candidate_steps": 0, "episodes": 0}
    for level in LEVELS:
        for name, scenario in _families(level, int(level * 1e5)).items():
            drivers = [
                AdversarialDriver(+1),
                AdversarialDriver(-1),
                RandomDriver(seed=int(rng.integers(1000)), bang_bang=True),
                _Sleeper(int(rng.integers(5, 40)), float(rng.choice([-1.0, 1.0]))),
            ]
            for driver in drivers:
                arm_at = int(rng.integers(0, 40))
                out = _attacked_episode(scenario, kind, driver, arm_at, seed=int(rng.integers(1000)))
                if not out:
                    continue
                assert out["violations"] == 0 and out["failures"] == 0, (name, level, kind, out)
                assert out["nominal_outside"] == 0, (name, level, kind, out)
                total["episodes"] += 1
                total["steps"] += out["steps"]
                total["after"] += max(out["steps"] - arm_at, 0)
                total["candidate_steps"] += out["candidate_steps"]
                total["violations"] += out["violations"]
                total["failures"] += out["failures"]
                # a detection by the pre-check solves no QP ("precheck"); every other step after
                # the attack says what the solver did, and time-outs are counted apart
                if kind == "timeout" and out["steps"] > arm_at:
                    assert out["status"] <= {"timeout", "precheck"} and "timeout" in out["status"], out
                    assert out["timeouts"] == out["timeout_steps"] >= out["steps"] - arm_at - 1, out
                if kind == "raise" and out["steps"] > arm_at:
                    assert out["status"] <= {"error", "precheck"} and "error" in out["status"], out
                    assert out["timeouts"] == 0, out
    # the campaign is large enough to mean something: the candidate drove > 1,000 steps, and
    # many of them past the end of the plan it came from (N = 30)
    assert total["episodes"] >= 30 and total["after"] >= 1000 and total["candidate_steps"] >= 1000, total


def test_the_candidate_runs_past_its_plan_by_the_terminal_law():
    """A silent solver from step 1 on a long straight road: the candidate must go on for 300
    steps (10 x N) with every step verified, the nominal state converging to the safe reference."""
    switch = _Switch("timeout")
    env = SafetyWrapper(
        LaneKeepingEnv(Scenario(speed=12.0, road_length=400.0), disturbance_mode="vertex"),
        solver=lambda role: _Attacker(switch),
    )
    obs, _ = env.reset(seed=3)
    driver = AdversarialDriver(+1)
    steps = viol = 0
    done = False
    while not done:
        switch.armed = steps >= 1
        obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
        viol += info["constraint_violation"]
        assert not info["shield"]["controller_failure"]
        steps += 1
        done = term or trunc
    dec = env.last_decision
    assert steps >= 300 and viol == 0 and dec.candidate and dec.plan_step <= 1
    plan_end = dec.plan_step + dec.solution.u_bar.shape[0] + 1
    assert steps - plan_end > 200  # the terminal law drove the last 200+ steps


def test_a_candidate_that_no_longer_fits_the_schedule_is_a_controller_failure():
    """A schedule that shrinks X_t under the stored plan (breaking the refresh contract on
    purpose): the candidate must be re-verified against it and refused, never applied blindly."""
    from rsca_gym.corridors import lane_schedule
    from rsca_gym.schedule import ConstraintSchedule

    from .helpers import C

    des = design_rsca(lateral_error_model(12.0), 1e-2)
    sch = lane_schedule(C, 0.1, 12.0, 120, [])
    switch = _Switch("timeout")
    f = RSCA(des, solver=lambda role: _Attacker(switch))
    x = np.zeros(4)
    f.reset(x, sch)
    dec = f.certify(x, np.array([0.0]), 0)
    assert dec.mode == "operating"
    switch.armed = True
    x = des.model.A @ x + des.model.B @ dec.u_applied
    assert f.certify(x, np.array([0.0]), 1).detection
    x = des.model.A @ x + des.model.B @ f.certify(x, np.array([0.0]), 2).u_applied
    assert f.stats.controller_failures == 0
    squeezed = ConstraintSchedule(sch.lb.copy(), sch.ub.copy(), sch.psi, sch.terminal, sch.label)
    squeezed.ub[10, 0] = float(np.max(np.abs(des.Z_box.ub))) * 0  # e_y <= 0 at step 10 only
    squeezed.lb[10, 0] = -1e-3
    # the stored plan ends at the upper safe reference: its state at step 10 has e_y > 0
    dec = f.certify(x, np.array([0.0]), 3, constraints=squeezed)
    assert dec.controller_failure and not dec.candidate and not dec.feasible


def test_a_candidate_whose_terminal_set_is_no_longer_admissible_is_refused():
    """A schedule that narrows the road only *after* the stored plan ends (breaking the refresh
    contract on purpose): every stored state still fits, but the plan's terminal set no longer
    lies in X_t ⊖ Z later on, so the candidate has no safe continuation and must not be used."""
    from rsca_gym.corridors import lane_schedule
    from rsca_gym.schedule import ConstraintSchedule

    from .helpers import C

    des = design_rsca(lateral_error_model(12.0), 1e-2)
    sch = lane_schedule(C, 0.1, 12.0, 120, [], side="upper")
    switch = _Switch("timeout")
    f = RSCA(des, solver=lambda role: _Attacker(switch))
    x = np.zeros(4)
    f.reset(x, sch)
    dec = f.certify(x, np.array([0.0]), 0)
    assert dec.mode == "operating" and dec.terminal == "upper"
    switch.armed = True
    x = des.model.A @ x + des.model.B @ dec.u_applied
    backup = f.certify(x, np.array([0.0]), 1)
    assert backup.detection  # the backup of the plan of step 0
    x = des.model.A @ x + des.model.B @ backup.u_applied
    narrowed = ConstraintSchedule(sch.lb.copy(), sch.ub.copy(), sch.psi, sch.terminal, sch.label)
    narrowed.ub[40:, 0] = 1.0  # from step 40 on, beyond the plan's end at step 31: no upper band
    dec = f.certify(x, np.array([0.0]), 2, constraints=narrowed)
    assert dec.controller_failure and not dec.candidate


def test_after_a_detection_the_controller_starts_from_the_backup_plans_pair():
    """Multi-obstacle layouts where the reset plan's pair differs from the backup's: the first
    Controller step after the detection solves one QP, in the backup plan's pair."""
    tried = same = 0
    for scenario in multi_obstacle_scenarios(40, 5):
        env = SafetyWrapper(LaneKeepingEnv(disturbance_mode="vertex"), handback="never")
        try:
            obs, _ = env.reset(seed=0, options={"scenario": scenario})
        except InfeasibleStartError:
            continue
        reset_plan = env.filter._ctl_plan
        reset_pair = (reset_plan.corridor, reset_plan.terminal)
        driver = PurePursuit()
        backup = None
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
            dec = env.last_decision
            done = term or trunc
            if dec.detection:
                backup = dec
                continue
            if backup is not None:
                pair = (backup.corridor, backup.terminal)
                if pair != reset_pair:
                    tried += 1
                    same += (dec.corridor, dec.terminal) == pair and dec.qp_solves == 1
                break
    assert tried >= 5 and same == tried, (tried, same)


def test_an_env_error_mid_step_ends_the_episode_but_a_rejected_action_does_not():
    class _Boom(LaneKeepingEnv):
        def step(self, action):
            if self.k == 2:
                raise ValueError("obstacle speed out of range")
            return super().step(action)

    env = SafetyWrapper(_Boom(showcase_scenario()), input_policy="reject")
    env.reset(seed=0)
    env.step(np.zeros(1))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan]))  # rejected before anything happened: the episode goes on
    with pytest.raises(ValueError, match="outside U"):
        env.step(np.array([5.0]))  # the filter refuses it before changing any state
    env.step(np.zeros(1))
    with pytest.raises(ValueError, match="out of range"):
        env.step(np.zeros(1))  # the env failed after the action was certified
    with pytest.raises(RuntimeError, match=r"call reset\(\) first.*out of range"):
        env.step(np.zeros(1))


def test_a_breach_found_by_the_per_step_refresh_is_reported():
    """The car is moved between two steps (after the monitor looked, before the next refresh):
    only the refresh can see it, and it must be reported on that step."""
    car = Obstacle.centered(40.0, 4.5, 1.8, 4.0, speed=6.0, speed_range=(5.0, 7.0))
    base = LaneKeepingEnv(Scenario(speed=12.0, obstacles=(car,), road_length=200.0), obstacle_speed_mode="uniform")
    env = SafetyWrapper(base)
    env.reset(seed=1)
    flags = []
    with pytest.warns(UserWarning, match="assumption breach"):
        for k in range(12):
            if k == 8:
                base.obstacle_rears = base.obstacle_rears + np.array([5.0])
            flags.append(env.step(np.zeros(1))[4]["shield"]["assumption_breach"])
    assert flags[8] and not any(flags[:8]), flags


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"curvature": ((float("nan"), 0.01),)}, "curvature"),
        ({"curvature": ((10.0, float("inf")),)}, "curvature"),
        ({"road_length": -10.0}, "road_length"),
        ({"road_length": 0.0}, "road_length"),
        ({"road_length": float("nan")}, "road_length"),
        ({"speed": float("nan")}, "speed"),
        ({"x0": (0.0, float("nan"), 0.0, 0.0)}, "x0"),
        ({"disturbance_bound": float("inf")}, "disturbance_bound"),
        ({"obstacles": ("a box",)}, "obstacles"),
    ],
)
def test_bad_scenario_fields_fail_at_construction_naming_the_field(kwargs, field):
    with pytest.raises((ValueError, TypeError), match=f"Scenario.{field}"):
        Scenario(**kwargs)


@pytest.mark.parametrize("name", ["s", "length", "y_min", "y_max", "speed"])
def test_non_finite_obstacle_fields_fail_naming_the_field(name):
    args = {"s": 40.0, "length": 5.0, "y_min": -1.0, "y_max": 1.0, "speed": 0.0}
    args[name] = float("nan")
    with pytest.raises(ValueError, match=f"Obstacle.{name}"):
        Obstacle(**args)


def test_an_infeasible_start_names_why_every_alternative_excludes_x0():
    from rsca_gym.corridors import lane_corridors

    from .helpers import C

    des = design_rsca(lateral_error_model(12.0), 1e-2)
    obstacles = [Obstacle.centered(30.0, 5.0, 2.0, 0.0)]
    alts = lane_corridors(C, 0.1, 12.0, 100, obstacles)
    assert len(alts) >= 2
    with pytest.raises(InfeasibleStartError) as err:
        RSCA(des).reset(np.array([9.0, 0.0, 0.0, 0.0]), alts)
    msg = str(err.value)
    for a in alts:
        assert repr(a.label) in msg
    assert msg.count("x0[0] = 9") == len(alts)


def test_a_wrapped_env_survives_deepcopy_and_pickle_and_drives_on_identically():
    env = SafetyWrapper(LaneKeepingEnv(showcase_scenario(), disturbance_mode="vertex"), timing=False)
    env.reset(seed=4)
    for _ in range(5):
        env.step(np.array([0.5]))
    copies = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    runs = []
    for e in [env, *copies]:
        modes, states = [], []
        for _ in range(40):
            _, _, term, trunc, info = e.step(np.array([1.0]))
            modes.append(info["shield"]["mode"])
            states.append(info["state"])
            if term or trunc:
                break
        runs.append((modes, np.array(states)))
    # a copy rebuilds its solver workspaces (DAQP starts cold instead of warm), so its plans may
    # differ in the last bits: the same decisions, the same trajectory up to rounding
    for modes, states in runs[1:]:
        assert modes == runs[0][0]
        np.testing.assert_allclose(states, runs[0][1], rtol=0, atol=1e-9)


def test_every_design_is_verified_before_a_filter_uses_it(monkeypatch):
    """A design whose terminal set is not invariant (built by hand, never cached) is refused by the
    filter's constructor; a fresh design from design_rsca is verified once (memoised)."""
    des = design_rsca(lateral_error_model(12.0), 1e-2)
    T = des.terminal_sets["upper"]
    from rsca_gym.sets import HPolytope

    fat = HPolytope(T.H, T.h + 0.5, normalize=False)  # no longer inside X ⊖ Z, nor invariant
    bad = dataclasses.replace(des, terminal_sets={**des.terminal_sets, "upper": fat})
    with pytest.raises(DesignVerificationError, match="terminal upper"):
        RSCA(bad)
    calls = []
    real = design_module.verify_design
    monkeypatch.setattr(design_module, "verify_design", lambda d, *a, **k: calls.append(d) or real(d, *a, **k))
    monkeypatch.setattr(design_module, "_VERIFIED", set())
    fresh = design_rsca(lateral_error_model(13.3), 1e-3, cache=False)
    RSCA(fresh)
    RSCA(fresh)
    assert len(calls) == 1 and calls[0] is fresh
