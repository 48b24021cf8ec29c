"""Gymnasium environments; importing registers ``rsca_gym/LaneKeeping-v1`` (and ``-v0``, the old
observation layout). The env module (numpy, scipy) is imported on first use of its names or on
``gym.make``."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from gymnasium.envs.registration import register, registry

ENV_ID = "rsca_gym/LaneKeeping-v1"  # moving obstacles; the observation shows the next one's relative speed
ENV_ID_V0 = "rsca_gym/LaneKeeping-v0"  # the static-obstacle observation layout (10 + preview entries)

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="rsca_gym.envs.lane_keeping:LaneKeepingEnv")
if ENV_ID_V0 not in registry:
    register(
        id=ENV_ID_V0, entry_point="rsca_gym.envs.lane_keeping:LaneKeepingEnv", kwargs={"observe_obstacle_speed": False}
    )

if TYPE_CHECKING:
    from .lane_keeping import LaneEpisodeSpec, LaneKeepingEnv


def __getattr__(name: str) -> Any:
    if name in ("LaneEpisodeSpec", "LaneKeepingEnv"):
        value = getattr(importlib.import_module(".lane_keeping", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rsca_gym.envs' has no attribute {name!r}")


__all__ = ["ENV_ID", "ENV_ID_V0", "LaneEpisodeSpec", "LaneKeepingEnv"]
