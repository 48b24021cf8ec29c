"""Optional dependencies: the shield and the built-in env need numpy, scipy, daqp, piqp and
Gymnasium only; training, figures and highway-env come as extras, and a missing one says which
extra installs it (``pip install 'rsca-gym[train]'``)."""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "require"]

EXTRAS = {
    "stable_baselines3": "train",
    "torch": "train",
    "tensorboard": "train",
    "rich": "train",
    "matplotlib": "plots",
    "highway_env": "highway",
    "ray": "ray",
}


class MissingExtraError(ImportError, ValueError):
    """An optional dependency is not installed; the message names the extra to install. A
    ``ValueError`` too, so the CLIs report it as bad input: one line, exit code 2."""


def require(module: str, purpose: str) -> ModuleType:
    """Import ``module`` or raise ``MissingExtraError`` naming ``purpose`` and the extra."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        top = module.split(".")[0]
        extra = EXTRAS.get(top, "dev")
        raise MissingExtraError(
            f"{purpose} needs {top}, which is not installed: pip install 'rsca-gym[{extra}]'"
        ) from exc
