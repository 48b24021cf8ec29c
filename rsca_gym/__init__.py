"""rsca-gym: a robust safe control architecture (tube MPC shield) for RL driving agents.

``import rsca_gym`` registers the Gymnasium environments and nothing heavier: every name below is
imported on first use (PEP 562), so the import costs Gymnasium's and not scipy's.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from . import envs  # registers rsca_gym/LaneKeeping-v1 and -v0 (the env module itself loads on first use)

__version__ = "0.1.0"

_LAZY = {
    "LaneConstraints": "constraints",
    "BlockedRoadError": "corridors",
    "DesignEnvelopeError": "design",
    "DesignVerificationError": "design",
    "RSCADesign": "design",
    "design_rsca": "design",
    "design_tube_mpc": "design",
    "LinearModel": "model",
    "VehicleParams": "model",
    "lateral_error_model": "model",
    "AssumptionBreachError": "monitor",
    "AssumptionMonitor": "monitor",
    "Obstacle": "obstacles",
    "RSCA": "rsca",
    "SCA": "rsca",
    "SCAx0": "rsca",
    "ConstraintSchedule": "rsca",
    "Decision": "rsca",
    "InfeasibleStartError": "rsca",
    "Scenario": "scenarios",
    "paper_scenarios": "scenarios",
    "showcase_scenario": "scenarios",
    "SafetyWrapper": "wrappers",
}

if TYPE_CHECKING:
    from .constraints import LaneConstraints
    from .corridors import BlockedRoadError
    from .design import DesignEnvelopeError, DesignVerificationError, RSCADesign, design_rsca, design_tube_mpc
    from .model import LinearModel, VehicleParams, lateral_error_model
    from .monitor import AssumptionBreachError, AssumptionMonitor
    from .obstacles import Obstacle
    from .rsca import RSCA, SCA, ConstraintSchedule, Decision, InfeasibleStartError, SCAx0
    from .scenarios import Scenario, paper_scenarios, showcase_scenario
    from .wrappers import SafetyWrapper


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'rsca_gym' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # once imported, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


__all__ = [
    "RSCA",
    "SCA",
    "AssumptionBreachError",
    "AssumptionMonitor",
    "BlockedRoadError",
    "ConstraintSchedule",
    "Decision",
    "DesignEnvelopeError",
    "DesignVerificationError",
    "InfeasibleStartError",
    "LaneConstraints",
    "LinearModel",
    "Obstacle",
    "RSCADesign",
    "SCAx0",
    "SafetyWrapper",
    "Scenario",
    "VehicleParams",
    "__version__",
    "design_rsca",
    "design_tube_mpc",
    "envs",
    "lateral_error_model",
    "paper_scenarios",
    "showcase_scenario",
]
