"""Load a policy saved by ``train.py`` (PPO + optional VecNormalize statistics) for evaluation."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np

from ..extras import require

__all__ = ["LoadedPolicy", "load_policy"]


class LoadedPolicy:
    """A trained PPO policy with the SB3 ``predict`` interface, normalising observations with the
    saved ``VecNormalize`` statistics when the run used them (deterministic by default)."""

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8, config: dict | None = None):
        self.model, self.obs_rms, self.clip_obs, self.epsilon = model, obs_rms, clip_obs, epsilon
        self.config = config or {}

    @property
    def obs_dim(self) -> int:
        """Length of the observation the policy was trained on (16: LaneKeeping-v1, 15: v0)."""
        return int(self.model.observation_space.shape[0])

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None:
            return obs
        return np.clip(
            (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon), -self.clip_obs, self.clip_obs
        )

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = self.normalize(np.asarray(observation, dtype=np.float32))
        return self.model.predict(
            obs.astype(np.float32), state=state, episode_start=episode_start, deterministic=deterministic
        )


def load_policy(path: str | Path, device: str = "cpu") -> LoadedPolicy:
    """Load ``path`` (a ``train.py`` output folder, or its ``model.zip``).

    Raises ``FileNotFoundError`` naming the missing file.
    """
    require("stable_baselines3", "loading a trained policy (ppo:PATH)")
    from stable_baselines3 import PPO

    p = Path(path)
    folder = p if p.is_dir() else p.parent
    model_file = folder / "model.zip" if p.is_dir() else p
    if not model_file.exists():
        raise FileNotFoundError(f"no trained policy at {model_file}")
    model = PPO.load(str(model_file), device=device)
    obs_rms, clip_obs, eps = None, 10.0, 1e-8
    norm = folder / "vecnormalize.pkl"
    if norm.exists():
        with open(norm, "rb") as f:
            vn = pickle.load(f)
        if vn.norm_obs:
            obs_rms, clip_obs, eps = vn.obs_rms, vn.clip_obs, vn.epsilon
    cfg_file = folder / "config.json"
    config = json.loads(cfg_file.read_text()) if cfg_file.exists() else {}
    return LoadedPolicy(model, obs_rms, clip_obs, eps, config)
