"""Operating controllers with the stable-baselines3 ``predict`` interface."""

from .baselines import AdversarialDriver, RandomDriver
from .pure_pursuit import PurePursuit

__all__ = ["AdversarialDriver", "PurePursuit", "RandomDriver"]
