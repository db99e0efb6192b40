"""Backstepping control of the boom, equations (8)-(14) of the paper.

``e1 = x1 - x_d`` (8), virtual control ``alpha1 = -c1 e1`` (9),
``e2 = x2 - alpha1 - dx_d`` (10) and the law (14)

    Q = Hbar [-e1 - c2 e2 - c1 (x2 - dx_d) + ddx_d - g(x)],
    g(x) = -Hbar^-1 (Kbar x2^2 + Cbar x1 + Nbar)            (12)

with ``Hbar`` and ``g`` from the controller's own nominal model. With an exact model the
tracking error obeys ``e1'' + (c1 + c2) e1' + (1 + c1 c2) e1 = 0`` on every coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca

from ..model.boom import FlexibleBoom
from ..params import PlatformParams
from .base import Controller

__all__ = ["Backstepping", "backstepping_errors"]


def _check_gain(owner: str, name: str, value: float) -> float:
    v = float(value)
    if not (v > 0 and v < float("inf")):
        raise ValueError(f"{owner}.{name} must be finite and > 0, got {value!r}")
    return v


def backstepping_errors(x, ref, c1):
    """Errors of eqs. (8)-(10): ``e1``, ``e2`` and ``v = -e1 - c2 e2 ...`` building blocks."""
    x1, x2 = x[:6], x[6:]
    e1 = x1 - ref.xd
    alpha1 = -c1 * e1
    e2 = x2 - alpha1 - ref.dxd
    return e1, e2


def backstepping_acceleration(x, ref, c1, c2):
    """The commanded acceleration ``-e1 - c2 e2 - c1 (x2 - dx_d) + ddx_d`` of eq. (14)."""
    e1, e2 = backstepping_errors(x, ref, c1)
    return -e1 - c2 * e2 - c1 * (x[6:] - ref.dxd) + ref.ddxd, e1, e2


@dataclass(frozen=True, eq=False)
class Backstepping(Controller):
    """Exact-model backstepping, eq. (14).

    Parameters
    ----------
    nominal : PlatformParams
        The controller's model of the plant (may differ from the true plant). Default:
        Table 1 with the 200 kg load (the exact model of the default plant).
    c1, c2 : float
        Positive design gains (paper: 20, 20).
    model : str
        Model variant of the nominal model (``"paper"``).
    """

    nominal: PlatformParams = field(default_factory=PlatformParams)
    c1: float = 20.0
    c2: float = 20.0
    model: str = "paper"
    name = "backstepping"

    def __post_init__(self) -> None:
        if not isinstance(self.nominal, PlatformParams):
            raise TypeError(f"Backstepping.nominal must be PlatformParams, got {self.nominal!r}")
        object.__setattr__(self, "c1", _check_gain("Backstepping", "c1", self.c1))
        object.__setattr__(self, "c2", _check_gain("Backstepping", "c2", self.c2))
        object.__setattr__(self, "_plant", FlexibleBoom(self.nominal, model=self.model))

    def law(self, t, x, z, ref):
        p = ca.DM(self.nominal.to_vector())
        v, _, _ = backstepping_acceleration(x, ref, self.c1, self.c2)
        Hbar = self._plant.mass_matrix(x, p)
        # Q = Hbar (v - g) = Hbar v + bias: no inverse of the mass matrix needed
        return ca.mtimes(Hbar, v) + self._plant.bias(x, p), ca.SX.zeros(0)

    def monitors(self, t, x, z, ref):
        return {"g_nominal": self._plant.g(x, ca.DM(self.nominal.to_vector()))}
