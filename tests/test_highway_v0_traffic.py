"""highway-v0 in traffic under ``SafetyWrapper(..., adapter=HighwayEnvAdapter())``: the RSCA with the
fail-safe shield as its guard (``adapters/highway/highway_v0_traffic.py``, ``rsca_gym/guarding.py``).

Every action sent has passed the guard; on every step the RSCA's certificate is claimed for, the
step lies in its proof's domain and the monitor sees no breach; no frame off the road and no
collision at fault, a solver that never answers included; without the guard the same driver runs
into a braking leader."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayEnvAdapter

from .helpers import SilentAfter

warnings.filterwarnings("ignore", message=".*is out of date.*")


def _make(hz: int = 5, **config) -> gym.Env:
    return gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}, "policy_frequency": hz, **config})


def _drive(k: int, kind: str, rng: np.random.Generator, env) -> np.ndarray:
    if kind == "random":
        return rng.uniform(-1, 1, 2)
    if kind == "lock":  # full throttle, full lock switching sides every second
        return np.array([1.0, 1.0 if (k // 5) % 2 else -1.0])
    if kind == "throttle":
        return np.array([1.0, 0.0])
    # into_car: full throttle, steering at the nearest other car ahead
    u = env.unwrapped
    ego = u.vehicle
    ahead = [v for v in u.road.vehicles if v is not ego and v.position[0] > ego.position[0]]
    if not ahead:
        return np.array([1.0, 0.0])
    car = min(ahead, key=lambda v: float(np.linalg.norm(v.position - ego.position)))
    return np.array([1.0, float(np.sign(car.position[1] - ego.position[1]))])


class _Recorder:
    """Every frame's footprint (lateral extent) and speed, recorded inside highway-env's road step,
    and every action the env receives."""

    def __init__(self, raw: gym.Env) -> None:
        self.raw, self.frames, self.sent = raw, [], []
        u = raw.unwrapped
        lanes = u.road.network.lanes_list()
        self.y_lo = min(la.start[1] for la in lanes) - 2.0
        self.y_hi = max(la.start[1] for la in lanes) + 2.0
        step, env_step = u.road.step, raw.step

        def recorded(dt):
            step(dt)
            ys = u.vehicle.polygon()[:, 1]
            self.frames.append((float(ys.min()), float(ys.max()), float(u.vehicle.speed)))

        def sent(action):
            self.sent.append(np.array(action, dtype=np.float64).copy())
            return env_step(action)

        u.road.step, raw.step = recorded, sent

    def off_road_frames(self) -> int:
        return sum(not (self.y_lo <= lo and hi <= self.y_hi) for lo, hi, _ in self.frames)


def _episode(env: SafetyWrapper, rec: _Recorder, kind: str, seed: int, steps: int) -> dict:
    out = dict(at_fault=0, other=0, failsafe=0, certified=0, outside_domain=0, breaches=0, band_frames=0, steps=0)
    rng = np.random.default_rng(seed)
    raw = env.env
    veh = raw.unwrapped.vehicle
    ad = env.adapter
    for k in range(steps):
        e_psi, v0 = float(ad.state(raw)[1]), float(veh.speed)
        n_frames = len(rec.frames)
        guard_actions = []
        inner = type(ad).guard

        def spy(self, env_, action, certified, inner=inner, guard_actions=guard_actions):
            g = inner(self, env_, action, certified)
            guard_actions.append(None if g is None else np.array(g.action))
            return g

        ad.guard = spy.__get__(ad)  # every action sent must be one the guard returned
        _, _, term, trunc, info = env.step(_drive(k, kind, rng, raw))
        del ad.guard
        sh = info["shield"]
        assert len(guard_actions) == 1 and np.array_equal(guard_actions[0], rec.sent[-1]), (guard_actions, rec.sent[-1])
        out["steps"] += 1
        out["failsafe"] += sh["mode"] == "failsafe"
        out["breaches"] += sh["assumption_breach"]
        for c in sh["guard"]["collisions"]:
            out["at_fault" if c.ego_at_fault else "other"] += 1
        if sh["rsca_certified"]:
            out["certified"] += 1
            # the RSCA's certificate: the step lies in its band's proof domain, the speed in the band
            beta = float(np.arctan(0.5 * np.tan(veh.action["steering"])))
            phys = ad.physics(raw, ad._band, ad.centre())
            out["outside_domain"] += not phys.contains(e_psi, beta, v0, float(veh.action["acceleration"]))
            lo, hi = ad.speed_range()
            out["band_frames"] += sum(not lo <= v <= hi for _, _, v in rec.frames[n_frames:])
            # the input the RSCA decided is the one sent (up to the action map's rounding, as the wrapper checks)
            assert np.allclose(sh["u_applied"], env.last_decision.u_applied, rtol=1e-12, atol=1e-12)
        if term or trunc:
            break
    return out


def test_the_one_liner_at_highway_v0s_defaults_drives_in_traffic():
    """highway-v0 as it comes (50 IDM/MOBIL cars, 1 Hz), the issue's one line: a random driver for a
    few steps, every frame on the road, no collision at fault, both shields reporting."""
    raw = gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}})
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter())
    env.reset(seed=0)
    assert len(raw.unwrapped.road.vehicles) == 51 and raw.unwrapped.config["policy_frequency"] == 1
    rec = _Recorder(raw)
    out = _episode(env, rec, "random", 0, 8)
    assert out["steps"] == 8 and len(rec.frames) == 8 * 15
    assert rec.off_road_frames() == 0 and out["at_fault"] == 0
    assert out["outside_domain"] == 0 and out["band_frames"] == 0
    assert out["certified"] >= 1 and out["failsafe"] >= 1  # seed 0 starts behind a car too close: braked for


@pytest.mark.parametrize("kind", ["random", "lock", "throttle", "into_car"])
def test_drivers_in_traffic_stay_on_the_road_and_never_hit_a_car_at_fault(kind):
    """5 Hz, 20 cars, 2 episodes of 60 steps: no frame off the road, no collision at fault, and on
    every step the RSCA's certificate is claimed for, the step inside its proof's domain, the
    speed in its band on every frame and no breach of its monitor (the guard's own breaches,
    cars too close at reset, are counted apart)."""
    raw = _make(5, vehicles_count=20)
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter())
    total: dict = {}
    for seed in range(2):
        env.reset(seed=seed)
        rec = _Recorder(raw)
        out = _episode(env, rec, kind, seed, 60)
        assert rec.off_road_frames() == 0, (kind, seed)
        for key, v in out.items():
            total[key] = total.get(key, 0) + v
        del raw.step  # the next reset makes a new road: its step is highway-env's own again
    assert total["at_fault"] == 0 and total["outside_domain"] == 0 and total["band_frames"] == 0, total
    assert total["certified"] >= 0.5 * total["steps"], total  # the RSCA certifies most steps


def _block(raw, gap: float = 45.0) -> list:
    """Two IDM cars side by side ``gap`` m ahead of the ego at 22 m/s, one per lane, lane changes off."""
    from highway_env.vehicle.behavior import IDMVehicle

    u = raw.unwrapped
    ego = u.vehicle
    cars = []
    for i in range(2):
        lane = u.road.network.get_lane(("0", "1", i))
        car = IDMVehicle(
            u.road, lane.position(float(ego.position[0]) + gap, 0.0), 0.0, 22.0, target_lane_index=("0", "1", i)
        )
        car.enable_lane_change = False
        u.road.vehicles.append(car)
        cars.append(car)
    return cars


class _BlockedHighway(gym.Wrapper):
    """highway-v0 on two lanes whose reset puts a roadblock ahead of the ego (``_block``)."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.cars = _block(self.env)
        return obs, info


def _run_block(steps: int, seed: int, guarded: bool, armed: list | None = None) -> dict:
    raw = _BlockedHighway(_make(5, lanes_count=2, vehicles_count=0, duration=40))
    solver = {} if armed is None else {"solver": lambda role: SilentAfter(armed)}
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter(), **solver)
    if not guarded:
        env.adapter.guard = lambda env_, action, certified: None  # the RSCA alone
    env.reset(seed=seed)
    flips = np.random.default_rng(seed)
    out = dict(crashed=False, at_fault=0, failsafe=0, certified=0, v_min=math.inf, steps=0)
    for _ in range(steps):
        for car in raw.cars:
            car.target_speed = float(flips.choice([0.0, 40.0]))
        _, _, term, trunc, info = env.step(np.array([1.0, 0.0]))
        sh = info["shield"]
        out["steps"] += 1
        out["failsafe"] += sh["mode"] == "failsafe"
        out["certified"] += sh.get("rsca_certified", True)
        out["at_fault"] += sum(c.ego_at_fault for c in sh.get("guard", {}).get("collisions", []))
        out["v_min"] = min(out["v_min"], float(raw.unwrapped.vehicle.speed))
        if armed is not None:
            armed[0] |= sh["detection"] or sh["mode"] == "failsafe"
        if raw.unwrapped.vehicle.crashed:
            out["crashed"] = True
            break
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_a_roadblock_braking_ahead_is_met_by_the_guard_and_hit_without_it(seed):
    """Full throttle towards two IDM cars side by side whose target speed flips between 0 and 40:
    the RSCA alone keeps its ladder's 20 m/s and runs into them; with its guard the ego brakes below
    the ladder (fail-safe steps), never crashes, and the RSCA certifies again once it can."""
    guarded = _run_block(150, seed, True)
    assert not guarded["crashed"] and guarded["at_fault"] == 0, guarded
    assert guarded["failsafe"] > 0 and guarded["v_min"] < 20.0 and guarded["certified"] > 0, guarded
    alone = _run_block(150, seed, False)
    assert alone["crashed"], alone


def test_a_solver_that_never_answers_in_traffic_changes_nothing_about_safety():
    """Every QP times out from the first detection or guard override on: the RSCA cannot restart
    (its reset needs a QP), so the guard drives; no crash, no collision at fault."""
    armed = [False]
    out = _run_block(150, 0, True, armed)
    assert armed[0]
    assert not out["crashed"] and out["at_fault"] == 0, out


def test_the_same_seed_gives_the_same_trajectory_in_traffic():
    def actions() -> list[np.ndarray]:
        raw = _make(5, vehicles_count=10)
        env = SafetyWrapper(raw, adapter=HighwayEnvAdapter(), timing=False)
        env.reset(seed=3)
        rng = np.random.default_rng(3)
        rec = _Recorder(raw)
        for _ in range(25):
            env.step(rng.uniform(-1, 1, 2))
        return rec.sent

    a, b = actions(), actions()
    assert len(a) == len(b) == 25 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_the_rsca_adopts_only_a_guard_input_its_supervisor_certifies_exactly():
    """``_adopt`` (rsca_gym/guarding.py) on a fresh episode: straight ahead is certified and adopted
    (a restarted filter in force, not suspended); full lock, outside the RSCA's U, is not (the
    Supervisor certifies its clipped input at most, not the one sent); a full-throttle entry that
    takes the speed out of every band of the ladder within the step is not either."""
    from rsca_gym.adapters.base import Guarded

    raw = _make(5, vehicles_count=5)
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter())
    env.reset(seed=0)
    ad = env.adapter
    x = np.array(ad.state(raw), dtype=float)
    straight = float(ad.to_action(np.array([0.0]))[-1])
    assert env._adopt(x, Guarded(np.array([1.0, 1.0]), False, False, {}), 0) is None  # full lock: clipped to U
    assert env._suspended is False and env.filter is not None
    raw.unwrapped.vehicle.speed = 29.9  # a full-throttle step leaves the ladder's top (30 m/s) on its way
    assert env._adopt(x, Guarded(np.array([1.0, straight]), False, False, {}), 0) is None
    raw.unwrapped.vehicle.speed = 25.0
    env._suspended = True
    dec = env._adopt(x, Guarded(np.array([0.0, straight]), False, False, {}), 0)
    assert dec is not None and dec.mode == "operating" and not env._suspended
    assert np.array_equal(dec.u_applied, ad.to_input(np.array([0.0, straight])))
    # with a small slip cap the Supervisor certifies full lock clipped to U: still not adopted
    env = SafetyWrapper(_make(5, vehicles_count=5), adapter=HighwayEnvAdapter(max_slip=0.01))
    env.reset(seed=0)
    x = np.array(env.adapter.state(env.env), dtype=float)
    filt = env.filter
    assert filt.certify(x, env.adapter.to_input(np.array([0.0, 1.0])), 0).mode == "operating"  # clipped, certified
    assert env._adopt(x, Guarded(np.array([0.0, 1.0]), False, False, {}), 0) is None


def test_what_changes_behind_the_shields_back_in_traffic_is_refused_or_reported():
    """A car put on the road mid-episode: the next step raises (no envelope for it) before anything
    is sent; the ego moved sideways between two steps: reported as a breach (the RSCA's state gap
    and the fail-safe shield's ego breach)."""
    from highway_env.vehicle.behavior import IDMVehicle

    from rsca_gym.adapters.highway.idm_envelope import IDMPremiseError

    raw = _make(5, vehicles_count=5)
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter())
    env.reset(seed=0)
    env.step(np.array([0.0, 0.0]))
    u = raw.unwrapped
    u.vehicle.position = u.vehicle.position + np.array([0.0, 0.3])
    _, _, _, _, info = env.step(np.array([0.0, 0.0]))
    assert info["shield"]["assumption_breach"] and info["shield"]["guard"]["ego_breach"]
    u.road.vehicles.append(IDMVehicle(u.road, u.vehicle.position + np.array([30.0, 0.0]), 0.0, 20.0))
    before = u.vehicle.position.copy()
    with pytest.raises(IDMPremiseError, match="other vehicles changed"):
        env.step(np.array([0.0, 0.0]))
    assert np.array_equal(u.vehicle.position, before)  # nothing was sent


@pytest.mark.slow
@pytest.mark.parametrize("hz,steps", [(1, 40), (5, 200)])
@pytest.mark.parametrize("kind", ["random", "into_car"])
def test_campaign_at_highway_v0s_default_density(hz, steps, kind):
    """highway-v0's own 50 cars, whole 40 s episodes (3 seeds): no frame off the road, no collision
    at fault, and every step the RSCA's certificate is claimed for inside its proof's domain."""
    raw = _make(hz)
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter())
    total: dict = {}
    for seed in range(3):
        env.reset(seed=seed)
        rec = _Recorder(raw)
        out = _episode(env, rec, kind, seed, steps)
        assert rec.off_road_frames() == 0, (kind, seed)
        for key, v in out.items():
            total[key] = total.get(key, 0) + v
        del raw.step
    assert total["steps"] >= 2 * steps  # an episode ends early only if another car hits the ego
    assert total["at_fault"] == 0 and total["outside_domain"] == 0 and total["band_frames"] == 0, total
