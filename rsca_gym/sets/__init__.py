"""Polytopic sets: H-polytopes, boxes, zonotopes, and invariant-set algorithms."""

from ._lp import EmptySetError, UnboundedSetError
from .box import Box
from .invariance import (
    check_rpi,
    max_rpi,
    mrpi_box_bound,
)
from .polytope import DEFAULT_TOL, ConvexSet, HPolytope
from .zonotope import Zonotope

__all__ = [
    "DEFAULT_TOL",
    "Box",
    "ConvexSet",
    "EmptySetError",
    "HPolytope",
    "UnboundedSetError",
    "Zonotope",
    "check_rpi",
    "max_rpi",
    "mrpi_box_bound",
]
