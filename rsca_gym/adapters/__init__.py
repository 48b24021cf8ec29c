"""Adapters that tell the SafetyWrapper how to read an environment."""

from .base import Guarded, ShieldAdapter, ShieldEpisode
from .lane_keeping import LaneKeepingAdapter

__all__ = ["Guarded", "LaneKeepingAdapter", "ShieldAdapter", "ShieldEpisode"]
