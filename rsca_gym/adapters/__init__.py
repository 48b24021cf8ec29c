"""Adapters that tell the SafetyWrapper how to read an environment."""

from .base import ShieldAdapter, ShieldEpisode
from .lane_keeping import LaneKeepingAdapter

__all__ = ["LaneKeepingAdapter", "ShieldAdapter", "ShieldEpisode"]
