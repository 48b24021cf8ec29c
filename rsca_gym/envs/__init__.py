"""Gymnasium environments; importing registers ``rsca_gym/LaneKeeping-v0``."""

from gymnasium.envs.registration import register, registry

from .lane_keeping import LaneEpisodeSpec, LaneKeepingEnv

ENV_ID = "rsca_gym/LaneKeeping-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="rsca_gym.envs.lane_keeping:LaneKeepingEnv")

__all__ = ["ENV_ID", "LaneEpisodeSpec", "LaneKeepingEnv"]
