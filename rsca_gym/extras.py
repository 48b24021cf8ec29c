"""Optional dependencies: the shield and the built-in env need numpy, scipy, daqp, piqp and
Gymnasium only; training, figures and highway-env come as extras, and a missing one says which
extra installs it (``pip install 'rsca-gym[train]'``)."""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "ensure_installed", "require"]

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


def _missing(module: str, purpose: str) -> MissingExtraError:
    top = module.split(".")[0]
    extra = EXTRAS.get(top, "dev")
    return MissingExtraError(f"{purpose} needs {top}, which is not installed: pip install 'rsca-gym[{extra}]'")


def ensure_installed(modules: tuple[str, ...], purpose: str) -> None:
    """Raise ``MissingExtraError`` for the first of ``modules`` that is not installed, without
    importing any (``importlib.util.find_spec``: instant, where importing torch takes seconds)."""
    for module in modules:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):  # a parent package missing, or a module set to None
            found = False
        if not found:
            raise _missing(module, purpose)


def require(module: str, purpose: str) -> ModuleType:
    """Import ``module`` or raise ``MissingExtraError`` naming ``purpose`` and the extra."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise _missing(module, purpose) from exc
