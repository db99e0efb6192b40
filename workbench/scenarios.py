"""Scenarios: what the plant does and what the controller knows.

A :class:`Scenario` bundles the true plant parameters, the controller's nominal
parameters, the reference, the initial state and the horizon. :func:`get_scenario`
returns the named scenarios of the library; :func:`make_controller` builds a named
controller with the scenario's nominal model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .params import PlatformParams
from .reference import PaperReference, Reference

__all__ = ["Scenario", "get_scenario", "SCENARIOS", "paper_initial_state"]


def paper_initial_state() -> np.ndarray:
    """Table 1: theta1 = 2 pi/3, theta2 = 0, dtheta1 = 0, dtheta2 = 1 rad/s, modes at 0."""
    x0 = np.zeros(12)
    x0[0], x0[7] = 2 * math.pi / 3, 1.0
    return x0


@dataclass(frozen=True)
class Scenario:
    """One simulation case.

    Parameters
    ----------
    name : str
    description : str
        What the plant does and what the controller knows.
    plant : PlatformParams
        The true plant.
    nominal : PlatformParams
        The controller's model of the plant.
    reference : Reference
    x0 : tuple of float
        Initial plant state (12).
    t_final, dt : float
        Horizon and output step in s.
    input_limits : tuple of float or None
        Actuator limits applied to the controller's output.
    disturbance : callable or None
        ``disturbance(t)`` generalized forces added at the plant input.
    """

    name: str
    description: str
    plant: PlatformParams = field(default_factory=PlatformParams)
    nominal: PlatformParams = field(default_factory=PlatformParams)
    reference: Reference = field(default_factory=PaperReference)
    x0: tuple = field(default_factory=lambda: tuple(paper_initial_state()))
    t_final: float = 10.0
    dt: float = 0.01
    input_limits: tuple | None = None
    disturbance: Callable | None = None

    def __post_init__(self) -> None:
        x0 = np.asarray(self.x0, dtype=float)
        if x0.shape != (12,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"Scenario.x0 must be 12 finite numbers, got {self.x0!r}")
        object.__setattr__(self, "x0", tuple(float(v) for v in x0))
        for name in ("t_final", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Scenario.{name} must be finite and > 0, got {v!r}")

    def simulate(self, controller=None, **kwargs):
        """Run ``controller`` on this scenario (see :func:`workbench.simulate`)."""
        from .model.boom import FlexibleBoom
        from .simulate import simulate

        plant = kwargs.pop("plant", None) or FlexibleBoom(self.plant)
        opts = dict(
            t_final=self.t_final,
            dt=self.dt,
            x0=np.array(self.x0),
            reference=self.reference,
            params=self.plant,
            input_limits=self.input_limits,
            disturbance=self.disturbance,
        )
        opts.update(kwargs)
        return simulate(plant, controller, **opts)


SCENARIOS: dict[str, Scenario] = {
    "paper": Scenario(
        name="paper",
        description=(
            "The paper's Section 4: reference [2 pi/3, sin t, 0, 0, 0, 0], Table 1 initial "
            "state, 10 s. The plant carries a 200 kg load that the controller's model does "
            "not know (nominal 0 kg)."
        ),
        plant=PlatformParams(load_mass=200.0),
        nominal=PlatformParams(load_mass=0.0),
    ),
    "paper-exact": Scenario(
        name="paper-exact",
        description=(
            "As 'paper', but the controller's model equals the plant (200 kg load known)."
        ),
        plant=PlatformParams(load_mass=200.0),
        nominal=PlatformParams(load_mass=200.0),
    ),
}


def get_scenario(name: str) -> Scenario:
    """A scenario of the library by name."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose from {sorted(SCENARIOS)}") from None
