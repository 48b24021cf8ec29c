"""highway-env's ``lane-keeping-v0`` under the shield: state, model, measured D, and end-to-end runs."""

import gymnasium as gym
import highway_env  # noqa: F401  (registers lane-keeping-v0)
import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import (
    HighwayLaneKeepingAdapter,
    LaneTable,
    estimate_disturbance_box,
    highway_vehicle_params,
)
from rsca_gym.design import DesignEnvelopeError
from rsca_gym.sets import Zonotope, check_rpi
from rsca_gym.sets._lp import use_lp_backend

EPISODES = 20


@pytest.fixture(scope="module")
def env_ad():
    env = gym.make("lane-keeping-v0")
    return env, HighwayLaneKeepingAdapter(None)  # the rk4 model, D to be measured


@pytest.fixture(scope="module")
def measured_D(env_ad):
    """D measured as a user would: 10 exploration episodes, margin 1.5 (seeds 0-9)."""
    env, ad = env_ad
    return estimate_disturbance_box(env, ad, episodes=10, seed=0)


def _project_exact(lane, position):
    """Oracle for the foot point: Newton on highway's own lane functions (no table)."""
    p = np.asarray(position, dtype=float)
    s = float(lane.local_coordinates(p)[0])
    for _ in range(30):  # plain fixed-point steps: slower than Newton, but converge here (ratio ~0.1)
        c = np.asarray(lane.position(s, 0.0))
        h = float(lane.heading_at(s))
        dc = (np.asarray(lane.position(s + 1e-4, 0.0)) - np.asarray(lane.position(s - 1e-4, 0.0))) / 2e-4
        s += float((p - c) @ np.array([np.cos(h), np.sin(h)])) / float(np.hypot(*dc))
    c = np.asarray(lane.position(s, 0.0))
    h = float(lane.heading_at(s))
    return s, float((p - c) @ np.array([-np.sin(h), np.cos(h)]))


class _Centre:
    """A gentle centring driver on the adapter's true state (steering within ±0.1 rad)."""

    def __init__(self, ad, env):
        self.ad, self.env = ad, env

    def predict(self, obs, deterministic=True):
        x = self.ad.state(self.env)
        u = -0.3 * x[0] - 1.0 * x[2] - 0.05 * x[1]
        return np.array([np.clip(u, -0.1, 0.1) / (np.pi / 3)]), None


class _Adversary:
    """Full lock towards one road edge, switching sides at random (about every 50 steps)."""

    def __init__(self, rng):
        self.rng, self.side = rng, 1.0

    def __call__(self, obs):
        if self.rng.random() < 0.02:
            self.side = -self.side
        return np.array([self.side], dtype=np.float32)


def _run(D, policy: str, filt: str, episodes: int = EPISODES, seed: int = 100):
    """Roll ``policy`` through the wrapper; per step: |e_y|, highway's own on-lane test, the one-step
    residual of the shield's model (with the preview the shield used) and the shield's info."""
    wenv = SafetyWrapper(gym.make("lane-keeping-v0"), filter=filt, adapter=HighwayLaneKeepingAdapter(D), timing=False)
    ad = wenv.adapter
    rng = np.random.default_rng(seed)
    act = _Adversary(rng) if policy == "adversarial" else (lambda obs: rng.uniform(-1, 1, size=1).astype(np.float32))
    out = {"ey": [], "on_lane": [], "res": [], "controller_failures": 0, "detections": 0, "steps": 0, "off_episodes": 0}
    out["breaches"] = 0
    out["preview_change"], out["preview_change_bound"] = 0.0, np.inf
    shielded = filt != "none"  # unshielded, the car may leave the lane and its preview's end
    for ep in range(episodes):
        obs, _ = wenv.reset(seed=seed + ep)
        model = ad.model(wenv)
        x = ad.state(wenv)
        off = False
        if shielded:
            out["preview_change_bound"] = ad.preview_change_bound(wenv)
        window = ad.preview(wenv, ad.horizon + 2)
        for _ in range(200):
            psi_k = window[0]
            obs, _, term, trunc, info = wenv.step(act(obs))
            x1 = ad.state(wenv)
            if shielded:
                u = np.asarray(info["shield"]["u_applied"], dtype=float)
                out["res"].append(x1 - (model.A @ x + model.B @ u + model.E[:, 0] * psi_k))
            out["ey"].append(abs(x1[0]))
            out["on_lane"].append(wenv.unwrapped.lane.on_lane(wenv.unwrapped.vehicle.position))
            out["controller_failures"] += info["shield"]["controller_failure"]
            out["detections"] += info["shield"]["detection"]
            out["breaches"] += bool(info["shield"].get("assumption_breach", False))
            out["steps"] += 1
            if shielded and not (term or trunc):  # how much the re-anchored preview moved the entries already planned
                new = ad.preview(wenv, ad.horizon + 2)
                out["preview_change"] = max(out["preview_change"], float(np.abs(new[:-1] - window[1:]).max()))
                window = new
            off |= abs(x1[0]) > ad.constraints(wenv).edge_limit
            x = x1
            if term or trunc:
                break
        out["off_episodes"] += off
    out["ey"], out["res"] = np.array(out["ey"]), np.abs(np.array(out["res"]).reshape(-1, 4))
    return out, ad.constraints(wenv).edge_limit


def test_vehicle_params_from_highway():
    from highway_env.vehicle.dynamics import BicycleVehicle

    p = highway_vehicle_params(BicycleVehicle)
    assert (p.C_af, p.m, p.l_f, p.w) == (15.0, 1.0, 2.5, 2.0)


def test_reset_puts_the_car_on_the_sine_lane_centre(env_ad):
    env, ad = env_ad
    starts = []
    for seed in (0, 1, 0):
        obs, info = env.reset(seed=seed)
        obs, info = ad.on_reset(env, obs, info)
        x = ad.state(env)
        np.testing.assert_allclose(x, 0.0, atol=1e-6)
        assert type(env.unwrapped.lane).__name__ == "SineLane" and not env.unwrapped.lanes
        starts.append(_project_exact(env.unwrapped.lane, env.unwrapped.vehicle.position)[0])
    assert starts[0] == pytest.approx(starts[2]) and starts[0] != pytest.approx(starts[1])  # seeded start
    assert all(0.0 <= s <= 100.0 for s in starts)
    assert np.max(np.abs(ad.preview(env, 150))) > 0.1  # the sine lane curves (|kappa| up to ~1/50 1/m)


def test_lane_table_matches_the_sine_lane(env_ad):
    """Curvature and preview from the table against the closed form of highway's SineLane."""
    env, ad = env_ad
    env.reset(seed=0)
    lane = env.unwrapped.lanes[-1]
    table = LaneTable(lane)
    A, w = lane.amplitude, lane.pulsation
    s = np.linspace(5.0, 300.0, 60)
    yp, ypp = A * w * np.cos(w * s + lane.phase), -A * w**2 * np.sin(w * s + lane.phase)
    kappa = ypp / (1 + yp**2) ** 1.5  # the centre line is (s, A sin(w s + phase)) in the lane's frame
    np.testing.assert_allclose([table.curvature(si) for si in s], kappa, atol=2e-5)
    # psi_dot_des of one step = the heading change over the arc v ts, over ts
    v, ts = 8.3, 0.1
    psi = table.preview(50.0, v, ts, 3)
    assert psi[0] == pytest.approx(v * np.mean(np.interp(np.linspace(50.0, 50.0 + 0.8, 50), s, kappa)), rel=0.02)
    with pytest.raises(ValueError, match="end of the lane"):
        table.preview(490.0, v, ts, 100)
    # the foot point from the table equals the exact Newton projection on highway's lane
    rng = np.random.default_rng(0)
    for _ in range(50):
        si, lat = rng.uniform(5.0, 300.0), rng.uniform(-5.0, 5.0)
        h = lane.heading_at(si)
        p = np.asarray(lane.position(si, 0.0)) + lat * np.array([-np.sin(h), np.cos(h)])
        s_exact, lat_exact = _project_exact(lane, p)
        s_tab, lat_tab, h_tab = table.project(p, float(lane.local_coordinates(p)[0]))
        assert s_tab == pytest.approx(s_exact, abs=1e-9)  # polished on the lane itself
        assert lat_tab == pytest.approx(lat_exact, abs=1e-8)  # exact lane functions at the foot point
        assert h_tab == pytest.approx(lane.heading_at(s_exact), abs=1e-9)
        assert lat_exact == pytest.approx(lat, abs=1e-6)


def test_model_predicts_the_simulator_closely(env_ad, caplog):
    """One-step residuals of the RK4-consistent error model while driving gently are small."""
    env, ad = env_ad
    with caplog.at_level("INFO", logger="rsca_gym.adapters.highway"):
        D = estimate_disturbance_box(env, ad, _Centre(ad, env), episodes=3, margin=1.0, floor=0.0)
    assert np.all(D.ub < [0.002, 0.02, 0.002, 0.01]), D.ub  # exact expm instead of RK4: 0.05 in de_psi
    assert "600 residuals from 3 episodes" in caplog.text  # the bound found is reported


def test_estimate_rejects_bad_arguments(env_ad):
    env, ad = env_ad
    with pytest.raises(ValueError, match="margin"):
        estimate_disturbance_box(env, ad, margin=0.5)
    with pytest.raises(ValueError, match="episodes"):
        estimate_disturbance_box(env, ad, episodes=0)
    with pytest.raises(ValueError, match="start_s"):
        HighwayLaneKeepingAdapter(start_s=(10.0, 5.0))


def test_episode_needs_a_disturbance_bound(env_ad):
    env, ad = env_ad
    obs, info = env.reset(seed=0)
    ad.on_reset(env, obs, info)
    with pytest.raises(ValueError, match="estimate_disturbance_box"):
        ad.episode(env)


def test_measured_design_is_certified(env_ad, measured_D):
    """The measured D gives a design; its tube and the centre terminal set are RPI (HiGHS LPs)."""
    env, _ = env_ad
    ad = HighwayLaneKeepingAdapter(measured_D)
    obs, info = env.reset(seed=0)
    ad.on_reset(env, obs, info)
    des = ad.episode(env).design
    assert set(des.terminal_sets) == {"centre"} and des.F is not None
    assert np.all(measured_D.ub > 0) and np.all(measured_D.ub < [0.005, 0.05, 0.005, 0.05]), measured_D.ub
    lo, hi = des.psi_bound
    assert hi >= 0.16  # the lane's |psi_dot_des| reaches 0.164 rad/s at 8.3 m/s
    A_K = des.A_K
    Dz = Zonotope.from_box(des.D)
    E_eff = des.model.E + des.model.B @ des.F
    D_tilde = Dz.minkowski_sum(Zonotope(np.zeros(4), E_eff * 0.5 * (hi - lo)))
    with use_lp_backend("highs"):
        assert check_rpi(A_K, des.Z, Dz.minkowski_sum(Dz.linear_map(A_K))) <= 1e-12
        assert check_rpi(A_K, des.terminal_sets["centre"], D_tilde) <= 1e-12
    # a D ten times larger has no terminal set: a clear error, not a silent wrong shield
    big = HighwayLaneKeepingAdapter(10 * measured_D.ub)
    big.on_reset(env, *env.reset(seed=0))
    with pytest.raises(DesignEnvelopeError, match=r"8\.3 m/s"):
        big.episode(env)


@pytest.mark.parametrize("policy", ["random", "adversarial"])
def test_shield_keeps_the_agent_on_the_road(measured_D, policy):
    """20 episodes of 200 steps: every step on the road, the Controller never infeasible, and every
    one-step residual inside the measured D (the assumption the guarantee rests on)."""
    out, edge = _run(measured_D, policy, "rsca")
    assert out["steps"] == EPISODES * 200
    assert out["ey"].max() <= edge, out["ey"].max()
    assert all(out["on_lane"])
    assert out["off_episodes"] == 0 and out["controller_failures"] == 0
    assert out["detections"] > 0  # the agent was stopped, not merely harmless
    assert np.all(out["res"] <= measured_D.ub), (out["res"].max(axis=0), measured_D.ub)
    assert 0 < out["preview_change"] <= out["preview_change_bound"]  # the bound added to D holds


@pytest.mark.parametrize("policy", ["random", "adversarial"])
def test_the_default_proven_D_shields_with_no_breach(policy, shipped_only):
    """The default adapter (the shipped proven D and its minimax model), 5 episodes of 200 steps:
    every step on the road, the Controller never infeasible, the monitor reports no breach, and
    every one-step residual lies inside the proven bound (a theorem here, checked anyway)."""
    out, edge = _run("proven", policy, "rsca", episodes=5, seed=300)
    env = gym.make("lane-keeping-v0")
    ad = HighwayLaneKeepingAdapter()
    ad.on_reset(env, *env.reset(seed=0))
    bound = ad.certificate(env, progress=False).bound
    assert out["steps"] == 5 * 200
    assert out["ey"].max() <= edge and all(out["on_lane"])
    assert out["off_episodes"] == 0 and out["controller_failures"] == 0 and out["breaches"] == 0
    assert out["detections"] > 0
    assert np.all(out["res"] <= bound), (out["res"].max(axis=0), bound)


def test_unshielded_adversary_leaves_the_road(measured_D):
    out, edge = _run(measured_D, "adversarial", "none")
    assert out["off_episodes"] == EPISODES
    assert out["ey"].max() > edge


def test_same_seed_same_trajectory(measured_D):
    a, _ = _run(measured_D, "random", "rsca", episodes=2, seed=7)
    b, _ = _run(measured_D, "random", "rsca", episodes=2, seed=7)
    np.testing.assert_array_equal(a["ey"], b["ey"])


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["random", "adversarial"])
def test_shield_keeps_the_agent_on_the_road_long(measured_D, policy):
    """The same as above over 200 episodes per agent (40,000 steps)."""
    out, edge = _run(measured_D, policy, "rsca", episodes=200, seed=1000)
    assert out["ey"].max() <= edge and all(out["on_lane"])
    assert out["off_episodes"] == 0 and out["controller_failures"] == 0
    assert np.all(out["res"] <= measured_D.ub), (out["res"].max(axis=0), measured_D.ub)
    assert out["preview_change"] <= out["preview_change_bound"]


def test_ppo_learns_under_the_shield_on_highway(measured_D):
    """stable-baselines3 PPO (Dict observations of highway-env) through the wrapper in a
    DummyVecEnv of 2: every step of the learning run stays on the road."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    class OnRoad(BaseCallback):
        worst, steps, interventions = 0.0, 0, 0

        def _on_step(self) -> bool:
            for env, info in zip(self.training_env.envs, self.locals["infos"], strict=True):
                self.worst = max(self.worst, abs(env.adapter.state(env)[0]))
                self.interventions += info["shield"]["intervened"]
                self.steps += 1
            return True

    def make():
        return SafetyWrapper(gym.make("lane-keeping-v0"), adapter=HighwayLaneKeepingAdapter(measured_D))

    venv = DummyVecEnv([make, make])
    cb = OnRoad()
    PPO("MultiInputPolicy", venv, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu").learn(512, callback=cb)
    edge = venv.envs[0].adapter.constraints(venv.envs[0]).edge_limit
    assert cb.steps >= 512 and cb.worst <= edge and cb.interventions > 0
