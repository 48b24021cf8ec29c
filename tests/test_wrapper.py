import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rsca_gym
from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, PurePursuit, RandomDriver
from rsca_gym.envs import ENV_ID, LaneKeepingEnv
from rsca_gym.scenarios import PaperScenarioSampler, Scenario, showcase_scenario

SPEEDS = (5.0, 8.0, 12.0, 16.0, 20.0)
SHIELD_KEYS = {
    "mode",
    "intervened",
    "detection",
    "u_operating",
    "u_applied",
    "feasible",
    "solver_status",
    "solve_time_s",
    "clipped",
    "controller_failure",
    "k",
}


def test_wrapped_env_passes_check_env():
    env = SafetyWrapper(LaneKeepingEnv(showcase_scenario()), timing=False)
    check_env(env, skip_render_check=True)
    assert env.action_space == env.env.action_space and env.observation_space == env.env.observation_space


def test_filter_none_changes_nothing():
    def run(wrap):
        env = LaneKeepingEnv(showcase_scenario(), disturbance_mode="uniform")
        if wrap:
            env = SafetyWrapper(env, filter="none")
        obs, _ = env.reset(seed=11)
        agent = RandomDriver(seed=3)
        out = [obs]
        for _ in range(60):
            obs, r, term, trunc, info = env.step(agent.predict(obs)[0])
            out.append(np.concatenate([obs, [r], info["state"]]))
            if term or trunc:
                break
        return np.array(out[1:])

    np.testing.assert_array_equal(run(False), run(True))


def _episodes(level, n, filter="rsca", seed=0, handback="certified", disturbance="vertex"):
    env = SafetyWrapper(
        LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(level=level, speeds=SPEEDS), disturbance_mode=disturbance),
        filter=filter,
        handback=handback,
    )
    drivers = [AdversarialDriver(+1), AdversarialDriver(-1), RandomDriver(seed=seed, bang_bang=True)]
    stats = {
        "episodes": 0,
        "violation_episodes": 0,
        "violations": 0,
        "detections": 0,
        "controller_failures": 0,
        "inconsistent": 0,
    }
    obs, _ = env.reset(seed=seed)
    for i in range(n):
        if i:
            obs, _ = env.reset()
        drv = drivers[i % len(drivers)]
        det = inter = viol = steps = 0
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(drv.predict(obs)[0])
            sh = info["shield"]
            assert SHIELD_KEYS <= set(sh)
            det += sh["detection"]
            inter += sh["intervened"]
            viol += info["constraint_violation"]
            steps += 1
            done = term or trunc
        ep = sh["episode"]
        ok = ep["detections"] == det and ep["interventions"] == inter and ep["steps"] == steps
        ok = ok and sum(ep["mode_steps"].values()) == steps
        stats["inconsistent"] += not ok
        stats["episodes"] += 1
        stats["violations"] += viol
        stats["violation_episodes"] += viol > 0
        stats["detections"] += det
        stats["controller_failures"] += ep["controller_failures"]
    return stats


@pytest.mark.parametrize("level", [1e-2, 1e-3, 1e-4])
def test_rsca_wrapper_zero_violations(level):
    s = _episodes(level, 200, seed=int(level * 1e5))
    assert s["inconsistent"] == 0, s
    assert s["detections"] >= 100, s
    assert s["violations"] == 0 and s["controller_failures"] == 0, s


@pytest.mark.slow
@pytest.mark.parametrize("level", [1e-2, 1e-3, 1e-4])
def test_rsca_wrapper_zero_violations_long(level):
    s = _episodes(level, 2000, seed=17 + int(level * 1e5), handback="never")
    assert s["violations"] == 0 and s["controller_failures"] == 0 and s["inconsistent"] == 0, s


def test_sca_fails_sometimes_and_says_so():
    s = _episodes(1e-2, 60, filter="sca", seed=4)
    print("SCA at 1e-2 under adversarial drivers:", s)
    assert s["inconsistent"] == 0
    assert s["violation_episodes"] >= 1  # the baseline is not robust to d = 1e-2


def test_unshielded_adversary_crashes():
    s = _episodes(1e-3, 9, filter="none", seed=1)
    assert s["violation_episodes"] == 9


def test_reward_shaping():
    def total(**kw):
        env = SafetyWrapper(LaneKeepingEnv(showcase_scenario()), handback="never", **kw)
        obs, _ = env.reset(seed=0)
        R, done = 0.0, False
        while not done:
            obs, r, term, trunc, info = env.step(PurePursuit().predict(obs)[0])
            R += r
            done = term or trunc
        return R, info["shield"]["episode"]["interventions"]

    base, n_int = total()
    assert n_int > 0
    step_pen, _ = total(intervention_step_penalty=0.5)
    assert step_pen == pytest.approx(base - 0.5 * n_int)
    prop, _ = total(intervention_penalty=1.0)
    assert prop < base


def test_time_budget_uses_backup_and_says_so():
    env = SafetyWrapper(LaneKeepingEnv(showcase_scenario()), time_budget_s=1e-12)
    obs, _ = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["shield"]["detection"] and info["shield"]["solver_status"] == "timeout"
    assert info["shield"]["intervened"]


def test_explicit_infeasible_start_raises():
    from rsca_gym.obstacles import Obstacle
    from rsca_gym.rsca import InfeasibleStartError

    env = SafetyWrapper(LaneKeepingEnv())
    sc = Scenario(speed=20.0, obstacles=(Obstacle.centered(3.0, 5.0, 2.5),))
    with pytest.raises(InfeasibleStartError):
        env.reset(seed=0, options={"scenario": sc})


def test_bad_arguments():
    with pytest.raises(ValueError, match="filter"):
        SafetyWrapper(LaneKeepingEnv(), filter="cbf")
    with pytest.raises(ValueError, match="handback"):
        SafetyWrapper(LaneKeepingEnv(), handback="sometimes")
    with pytest.raises(ValueError, match="penalty"):
        SafetyWrapper(LaneKeepingEnv(), intervention_penalty=-1.0)
    env = SafetyWrapper(LaneKeepingEnv())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], dtype=np.float32))


def test_curvature_beyond_the_design_is_refused():
    env = SafetyWrapper(LaneKeepingEnv(Scenario(curvature=((0.0, 1 / 100),))))
    with pytest.raises(ValueError, match="curvature_bound"):
        env.reset(seed=0)


def _run_vec(vec, n_steps=80):
    obs = vec.reset()
    drv = AdversarialDriver(+1)
    rows = []
    for _ in range(n_steps):
        obs, r, done, infos = vec.step(drv.predict(obs)[0])
        rows.append((obs.copy(), r.copy(), [i["shield"]["mode"] for i in infos]))
    return rows


def _run_single(seed, n_steps=80):
    env = SafetyWrapper(LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(speeds=SPEEDS)))
    obs, _ = env.reset(seed=seed)
    drv = AdversarialDriver(+1)
    rows = []
    for _ in range(n_steps):
        obs, r, term, trunc, info = env.step(drv.predict(obs)[0])
        mode = info["shield"]["mode"]
        if term or trunc:  # what a VecEnv does
            obs, _ = env.reset()
        rows.append((obs.copy(), r, mode))
    return rows


def _make(i):
    return lambda: SafetyWrapper(LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(speeds=SPEEDS)))


@pytest.mark.parametrize("kind", ["dummy", "subproc"])
def test_sb3_vec_envs_match_single_runs(kind):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [_make(i) for i in range(4)]
    vec = DummyVecEnv(fns) if kind == "dummy" else SubprocVecEnv(fns)
    vec.seed(100)
    try:
        rows = _run_vec(vec)
    finally:
        vec.close()
    for i in range(4):
        single = _run_single(100 + i)
        for t, (obs, r, modes) in enumerate(rows):
            np.testing.assert_allclose(obs[i], single[t][0], rtol=0, atol=0, err_msg=f"env {i} step {t}")
            assert r[i] == pytest.approx(single[t][1], abs=1e-6) and modes[i] == single[t][2]


def test_gymnasium_vector_env():
    vec = gym.vector.SyncVectorEnv([_make(i) for i in range(2)])
    obs, _ = vec.reset(seed=5)
    for _ in range(30):
        obs, r, term, trunc, infos = vec.step(AdversarialDriver(-1).predict(obs)[0])
        assert "shield" in infos and len(infos["shield"]["mode"]) == 2
    vec.close()


def test_sb3_ppo_learns_under_the_shield():
    from stable_baselines3 import PPO

    env = SafetyWrapper(gym.make(ENV_ID, scenario_sampler=PaperScenarioSampler(speeds=(12.0,))))
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    a, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert env.action_space.shape == a.shape
    assert rsca_gym.SafetyWrapper is SafetyWrapper
