import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rsca_gym
from rsca_gym.agents import AdversarialDriver, PurePursuit, RandomDriver
from rsca_gym.envs import ENV_ID, LaneKeepingEnv
from rsca_gym.obstacles import Obstacle
from rsca_gym.scenarios import Scenario, paper_scenarios, showcase_scenario


def test_registered_and_passes_checkers():
    env = gym.make(ENV_ID)
    check_env(env.unwrapped)
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check(LaneKeepingEnv(showcase_scenario()), warn=True)
    assert not [str(w.message) for w in caught]


def test_open_loop_matches_model_exactly():
    sc = Scenario(speed=9.0, disturbance_bound=0.0, curvature=((10.0, 1 / 500),), road_length=100)
    env = LaneKeepingEnv(sc)
    _, info = env.reset(seed=1)
    m = rsca_gym.lateral_error_model(9.0)
    x = np.zeros(4)
    rng = np.random.default_rng(0)
    for k in range(50):
        a = rng.uniform(-0.05, 0.05)
        _, _, _term, _trunc, info = env.step(np.array([a], dtype=np.float32))
        kappa = 1 / 500 if 9.0 * 0.1 * k >= 10.0 else 0.0
        x = m.A @ x + m.B[:, 0] * (float(np.float32(a)) * env.delta_max) + m.E[:, 0] * 9.0 * kappa
        np.testing.assert_allclose(info["state"], x, rtol=0, atol=1e-12)
        assert info["steering"] == pytest.approx(float(np.float32(a)) * env.delta_max)


@pytest.mark.parametrize("mode", ["uniform", "vertex"])
def test_disturbance_samplers(mode):
    env = LaneKeepingEnv(Scenario(disturbance_bound=1e-2, road_length=500), disturbance_mode=mode)
    env.reset(seed=3)
    ds = np.array([env.step(np.zeros(1, dtype=np.float32))[4]["disturbance"] for _ in range(200)])
    if mode == "vertex":
        np.testing.assert_array_equal(np.abs(ds), 1e-2)
        assert (ds > 0).any() and (ds < 0).any()
    else:
        assert np.all(np.abs(ds) <= 1e-2) and np.abs(ds).max() > 5e-3 and len(np.unique(ds)) > 100


def test_callable_disturbance_and_bad_mode():
    env = LaneKeepingEnv(Scenario(disturbance_bound=1e-2), disturbance_mode=lambda rng, k, x: np.full(4, 1e-3))
    env.reset(seed=0)
    info = env.step(np.zeros(1, dtype=np.float32))[4]
    np.testing.assert_array_equal(info["disturbance"], 1e-3)
    with pytest.raises(ValueError, match="disturbance_mode"):
        LaneKeepingEnv(disturbance_mode="gaussian")


def _drive(env, x0, obstacles, s_steps=1):
    sc = Scenario(speed=10.0, disturbance_bound=0.0, obstacles=obstacles, x0=x0, road_length=200)
    _, info = env.reset(seed=0, options={"scenario": sc})
    return info


def test_violation_at_road_edges_both_sides():
    env = LaneKeepingEnv()
    assert not _drive(env, (7.09, 0, 0, 0), ())["constraint_violation"]
    assert _drive(env, (7.11, 0, 0, 0), ())["constraint_violation"]
    assert _drive(env, (-7.11, 0, 0, 0), ())["constraint_violation"]
    info = _drive(env, (-7.11, 0, 0, 0), ())
    assert info["cost"] == 1.0
    assert _drive(env, (0, 10.5, 0, 0), ())["constraint_violation"]  # |de_y| > 10 m/s


def test_violation_at_obstacle_entry_and_exit():
    env = LaneKeepingEnv()
    L = env.car_length
    for s_obs, hit in [
        (L / 2 - 1e-6, True),
        (L / 2 + 1e-6, False),
        (-4.0 - L / 2 + 1e-6, True),
        (-4.0 - L / 2 - 1e-6, False),
    ]:
        assert _drive(env, (0, 0, 0, 0), (Obstacle(s_obs, 4.0, -1, 1),))["constraint_violation"] == hit, s_obs
    # beside the obstacle, above and below
    assert not _drive(env, (1.91, 0, 0, 0), (Obstacle(-1.0, 4.0, -1, 1),))["constraint_violation"]
    assert _drive(env, (1.89, 0, 0, 0), (Obstacle(-1.0, 4.0, -1, 1),))["constraint_violation"]
    assert not _drive(env, (-1.91, 0, 0, 0), (Obstacle(-1.0, 4.0, -1, 1),))["constraint_violation"]


def test_violation_terminates_with_penalty():
    env = LaneKeepingEnv(Scenario(x0=(7.0, 5.0, 0, 0), disturbance_bound=0.0))
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
    assert term and not trunc and info["constraint_violation"] and r < -50


def test_pure_pursuit_keeps_the_centre_on_a_curve():
    sc = Scenario(speed=15.0, disturbance_bound=1e-3, curvature=((20.0, 1 / 500), (120.0, -1 / 500)), road_length=250)
    env = LaneKeepingEnv(sc)
    obs, _ = env.reset(seed=0)
    pp = PurePursuit(lookahead_time=0.5)
    worst, done = 0.0, False
    while not done:
        a, _ = pp.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        worst = max(worst, abs(info["state"][0]))
        done = term or trunc
    assert trunc and not term and worst < 0.2


def test_pure_pursuit_hits_a_centre_obstacle_unshielded():
    env = LaneKeepingEnv(showcase_scenario())
    obs, _ = env.reset(seed=0)
    pp = PurePursuit()
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(pp.predict(obs)[0])
        done = term or trunc
    assert term and info["constraint_violation"] and 40 < info["s"] < 56


def test_predict_interface_batches():
    obs = np.zeros((3, 15), dtype=np.float32)
    obs[:, 4] = 0.6
    for agent in (PurePursuit(), RandomDriver(seed=0), AdversarialDriver()):
        a, st = agent.predict(obs)
        assert a.shape == (3, 1) and st is None and np.all(np.abs(a) <= 1)
        a1, _ = agent.predict(obs[0])
        assert a1.shape == (1,)


def test_bad_actions():
    env = LaneKeepingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.inf]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.array([0.1, 0.2]))
    info = env.step(np.array([3.0]))[4]
    assert info["action_clipped"] and info["steering"] == pytest.approx(env.delta_max)


def test_rendering_changes_as_the_car_moves():
    env = LaneKeepingEnv(showcase_scenario(), render_mode="rgb_array")
    env.reset(seed=0)
    f0 = env.render()
    assert f0.shape == (160, 480, 3) and f0.dtype == np.uint8
    for _ in range(10):
        env.step(np.array([0.05], dtype=np.float32))
    f1 = env.render()
    assert (f0 != f1).any(axis=2).sum() > 100
    # the obstacle (red) is visible when close
    assert ((f1[:, :, 0] > 150) & (f1[:, :, 1] < 80)).sum() > 50


def test_same_seed_same_trajectory():
    def run(seed):
        env = LaneKeepingEnv(showcase_scenario(), disturbance_mode="uniform")
        env.reset(seed=seed)
        return np.array([env.step(np.array([0.01], dtype=np.float32))[4]["state"] for _ in range(30)])

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_observation_layout():
    env = LaneKeepingEnv(showcase_scenario())
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs[4] == pytest.approx(12.0 / 20.0)
    assert obs[5] == pytest.approx((50.0 - env.car_length / 2) / 100.0)
    assert obs[6] == pytest.approx(-1.0 / 8.0) and obs[7] == pytest.approx(1.0 / 8.0) and obs[9] == 1.0


def test_shield_spec():
    env = LaneKeepingEnv(showcase_scenario())
    with pytest.raises(RuntimeError):
        env.shield_spec()
    env.reset(seed=0)
    spec = env.shield_spec()
    assert spec.speed == 12.0 and spec.psi.shape == (spec.max_steps + 1,) and len(spec.obstacles) == 1


def test_paper_scenarios_distribution_and_feasibility():
    scs = paper_scenarios(n=12, seed=1)
    levels = [s.disturbance_bound for s in scs]
    assert levels == [1e-2] * 4 + [1e-3] * 4 + [1e-4] * 4
    for s in scs:
        o = s.obstacles[0]
        assert 5.0 <= s.speed <= 20.0 and 0.1 <= o.width <= 2.5 and 1.0 <= o.length <= 10.0
    assert paper_scenarios(n=12, seed=1) == scs  # deterministic
    env = LaneKeepingEnv()
    env.reset(seed=0, options={"scenario": scs[3]})
    assert env.shield_spec().disturbance_bound == 1e-2 and env.vx == scs[3].speed
    with pytest.raises(ValueError, match="positive integer"):
        paper_scenarios(n=0)


def test_human_render_mode_draws_without_a_display():
    import matplotlib

    matplotlib.use("Agg")
    env = LaneKeepingEnv(showcase_scenario(), render_mode="human")
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    assert env._renderer is not None and env._renderer._fig is not None
    env.close()
    assert env._renderer is None
