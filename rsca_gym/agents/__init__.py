"""Operating controllers with the stable-baselines3 ``predict`` interface, and training helpers."""

from .baselines import AdversarialDriver, RandomDriver
from .pure_pursuit import PurePursuit

__all__ = ["AdversarialDriver", "LoadedPolicy", "PurePursuit", "RandomDriver", "ShieldStatsCallback", "load_policy"]


def __getattr__(name):  # the SB3-dependent helpers import torch: load them only when asked for
    if name == "ShieldStatsCallback":
        from .callbacks import ShieldStatsCallback

        return ShieldStatsCallback
    if name in ("LoadedPolicy", "load_policy"):
        from . import loading

        return getattr(loading, name)
    raise AttributeError(name)
