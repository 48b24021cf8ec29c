"""rsca-gym: a robust safe control architecture (tube MPC shield) for RL driving agents."""

__version__ = "0.1.0"

from . import envs  # registers rsca_gym/LaneKeeping-v0
from .constraints import LaneConstraints
from .corridors import BlockedRoadError
from .design import DesignEnvelopeError, DesignVerificationError, RSCADesign, design_rsca, design_tube_mpc
from .model import LinearModel, VehicleParams, lateral_error_model
from .monitor import AssumptionBreachError, AssumptionMonitor
from .obstacles import Obstacle
from .rsca import RSCA, SCA, ConstraintSchedule, Decision, InfeasibleStartError, SCAx0
from .scenarios import Scenario, paper_scenarios, showcase_scenario
from .wrappers import SafetyWrapper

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
