import json

import numpy as np
import pytest

from rsca_gym.agents.loading import load_policy
from rsca_gym.cli import train as train_mod


def _args(tmp_path, *extra):
    return train_mod.build_parser().parse_args(
        ["--timesteps", "512", "--n-steps", "128", "--out", str(tmp_path), "--no-progress-bar", "--speed", "12", *extra]
    )


@pytest.mark.parametrize("n_envs", ["1", "2"])
def test_short_training_writes_artefacts_and_reloads(tmp_path, n_envs):
    summary, model = train_mod.train(_args(tmp_path, "--n-envs", n_envs, "--normalize"))
    for f in ("model.zip", "vecnormalize.pkl", "config.json", "training_log.csv", "training.png", "summary.json"):
        assert (tmp_path / f).exists(), f
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["n_envs"] == int(n_envs) and cfg["filter"] == "rsca"
    pol = load_policy(tmp_path)
    obs = np.linspace(-0.5, 0.5, pol.model.observation_space.shape[0]).astype(np.float32)
    a1, _ = pol.predict(obs)
    a2, _ = load_policy(tmp_path / "model.zip").predict(obs)
    a_mem, _ = model.predict(pol.normalize(obs).astype(np.float32), deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(a1, a_mem)
    assert summary["violations_total"] == 0
    # strict JSON: no NaN/Infinity tokens (a mean over no episode is null)
    json.loads((tmp_path / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in summary.json"))


def test_shield_prevents_violations_during_training(tmp_path):
    common = ["--n-envs", "1", "--disturbance-mode", "vertex", "--timesteps", "2048", "--disturbance", "1e-2"]
    shielded, _ = train_mod.train(_args(tmp_path / "rsca", *common))
    unshielded, _ = train_mod.train(_args(tmp_path / "none", *common, "--filter", "none"))
    assert shielded["violations_total"] == 0
    assert unshielded["violations_total"] > 0


def test_bad_flags(tmp_path):
    for argv in (["--speed", "fast"], ["--filter", "cbf"], ["--timesteps", "0"], ["--n-envs", "0"]):
        with pytest.raises(SystemExit) as exc:
            train_mod.build_parser().parse_args(argv)
        assert exc.value.code == 2
    with pytest.raises(FileNotFoundError, match="no trained policy"):
        load_policy(tmp_path / "missing")


AGENTS = __import__("pathlib").Path(__file__).resolve().parents[1] / "agents"


@pytest.mark.parametrize("name, scenarios", [("lane_keeping_paper", "paper"), ("lane_keeping_traffic", "traffic")])
def test_the_committed_agents_load_and_drive_shielded(name, scenarios):
    """``agents/NAME`` loads as ``rsca-evaluate --controllers ppo:agents/NAME`` loads it, and drives
    two episodes of its family under the shield with no violation."""
    import rsca_gym
    from rsca_gym.envs import LaneKeepingEnv
    from rsca_gym.scenarios import PaperScenarioSampler, traffic_scenarios

    pol = load_policy(AGENTS / name)
    scen = [PaperScenarioSampler()(np.random.default_rng(s)) for s in (1, 2)]
    if scenarios == "traffic":
        scen = list(traffic_scenarios(2, 3))
    env = rsca_gym.SafetyWrapper(LaneKeepingEnv(disturbance_mode="vertex"))
    for i, sc in enumerate(scen):
        obs, _ = env.reset(seed=i, options={"scenario": sc})
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
            assert not info["constraint_violation"]
            done = term or trunc


def test_the_committed_racetrack_agent_loads():
    from stable_baselines3 import PPO

    model = PPO.load(AGENTS / "racetrack" / "model.zip", device="cpu")
    assert model.policy.action_space.shape == (1,)
    summary = json.loads((AGENTS / "racetrack" / "summary.json").read_text())
    assert summary["crashes_while_learning"] == 0 and summary["off_road_steps_while_learning"] == 0
