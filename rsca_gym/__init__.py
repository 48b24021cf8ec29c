"""rsca-gym: a robust safe control architecture (tube MPC shield) for RL driving agents."""

__version__ = "0.1.0"

from . import envs  # registers rsca_gym/LaneKeeping-v0
from .constraints import LaneConstraints
from .design import RSCADesign, design_rsca, design_tube_mpc
from .model import LinearModel, VehicleParams, lateral_error_model
from .obstacles import Obstacle
from .rsca import RSCA, SCA, ConstraintSchedule, Decision
from .scenarios import Scenario, paper_scenarios, showcase_scenario
from .wrappers import SafetyWrapper

__all__ = [
    "RSCA",
    "SCA",
    "ConstraintSchedule",
    "Decision",
    "LaneConstraints",
    "LinearModel",
    "Obstacle",
    "RSCADesign",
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
