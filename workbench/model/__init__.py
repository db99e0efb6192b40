"""The plant: the flexible two-beam boom as CasADi functions of (x, u, p)."""

from .boom import (
    ACTUATIONS,
    COORDINATE_NAMES,
    INPUT_NAMES,
    MODELS,
    STATE_NAMES,
    Equilibrium,
    FlexibleBoom,
    coordinate_names,
)
from .cylinders import CylinderGeometry
from .variant import PlantVariant

__all__ = [
    "FlexibleBoom",
    "Equilibrium",
    "CylinderGeometry",
    "PlantVariant",
    "STATE_NAMES",
    "INPUT_NAMES",
    "COORDINATE_NAMES",
    "MODELS",
    "ACTUATIONS",
    "coordinate_names",
]
