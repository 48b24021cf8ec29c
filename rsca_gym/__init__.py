"""rsca-gym: a robust safe control architecture (tube MPC shield) for RL driving agents."""

__version__ = "0.1.0"

from .constraints import LaneConstraints
from .design import RSCADesign, design_rsca, design_tube_mpc
from .model import LinearModel, VehicleParams, lateral_error_model

__all__ = [
    "LaneConstraints",
    "LinearModel",
    "RSCADesign",
    "VehicleParams",
    "__version__",
    "design_rsca",
    "design_tube_mpc",
    "lateral_error_model",
]
