"""The plant: the flexible two-beam boom as CasADi functions of (x, u, p)."""

from .boom import COORDINATE_NAMES, INPUT_NAMES, STATE_NAMES, Equilibrium, FlexibleBoom

__all__ = ["FlexibleBoom", "Equilibrium", "STATE_NAMES", "INPUT_NAMES", "COORDINATE_NAMES"]
