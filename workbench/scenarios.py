"""Scenarios: what the plant does and what the controller knows.

A :class:`Scenario` bundles the true plant parameters, the controller's nominal
parameters, the reference, the initial state and the horizon. :func:`get_scenario`
returns the named scenarios of the library; :func:`make_controller` builds a named
controller with the scenario's nominal model.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .params import PlatformParams
from .reference import PaperReference, PointToPointReference, Reference

__all__ = [
    "Scenario",
    "get_scenario",
    "SCENARIOS",
    "paper_initial_state",
    "PlatformGust",
    "BandLimitedNoise",
]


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
        ``disturbance(t, x, p)`` generalized forces added at the plant input.
    measurement_noise : callable or None
        ``measurement_noise(t)`` added to the state the controller measures.
    param_change : (float, PlatformParams) or None
        The plant's parameters switch at that time (payload change in mid-motion).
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
    measurement_noise: Callable | None = None
    param_change: tuple | None = None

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
        from .simulate import simulate

        plant = kwargs.pop("plant", None) or _default_plant()
        opts = dict(
            t_final=self.t_final,
            dt=self.dt,
            x0=np.array(self.x0),
            reference=self.reference,
            params=self.plant,
            input_limits=self.input_limits,
            disturbance=self.disturbance,
            measurement_noise=self.measurement_noise,
            param_change=self.param_change,
        )
        opts.update(kwargs)
        return simulate(plant, controller, **opts)

    def with_plant(self, **changes: float) -> Scenario:
        """A copy whose true plant has some parameters changed (a Monte Carlo sample)."""
        return dataclasses.replace(self, plant=self.plant.replace(**changes))


_PLANT = None


def _default_plant():
    """One paper-model plant per process: its functions take the parameters as input."""
    global _PLANT
    if _PLANT is None:
        from .model.boom import FlexibleBoom

        _PLANT = FlexibleBoom()
    return _PLANT


@dataclass(frozen=True)
class PlatformGust:
    """A wind gust on the work platform: a horizontal force with a (1 - cos) profile.

    ``F_x(t) = peak/2 (1 - cos(2 pi (t - t_start)/duration))`` on ``[t_start, t_start +
    duration]``, mapped into the generalized forces through the platform Jacobian,
    ``Q = J_p(x)^T [F_x, 0]`` (the sine modes vanish at the beam tips, so only Q1, Q2).

    Parameters
    ----------
    peak : float
        Peak force in N (default 1 kN: a 20 m/s gust on about 2 m^2 of basket and people).
    t_start, duration : float
        Start and duration of the gust in s.
    """

    peak: float = 1000.0
    t_start: float = 4.0
    duration: float = 2.0

    def force(self, t):
        tau = (t - self.t_start) / self.duration
        inside = ca.logic_and(tau > 0, tau < 1)
        return ca.if_else(inside, 0.5 * self.peak * (1 - ca.cos(2 * ca.pi * tau)), 0)

    def __call__(self, t, x, p):
        d1, d2 = p[0], p[1]
        fx = self.force(t)
        q1 = -d1 * ca.sin(x[0]) * fx
        q2 = -d2 * ca.sin(x[1]) * fx
        return ca.vertcat(q1, q2, ca.DM.zeros(x.numel() // 2 - 2))


@dataclass(frozen=True)
class BandLimitedNoise:
    """Seeded band-limited sensor noise as a sum of sines (smooth, reproducible).

    Each measured state ``i`` gets ``sum_k a_i sin(2 pi f_k t + phi_ik)`` with ``n_sines``
    frequencies drawn uniformly in ``[f_min, f_max]`` Hz and random phases from
    ``numpy.random.default_rng(seed)``; ``a_i = std_i sqrt(2 / n_sines)`` gives the RMS
    ``std_i``. A sum of sines keeps the ODE smooth for the adaptive integrators.

    Parameters
    ----------
    std : tuple of 12 float
        RMS noise per state (rad, m, rad/s, m/s).
    """

    std: tuple = (1e-3, 1e-3, 1e-6, 1e-6, 1e-6, 1e-6, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3, 1e-3)
    f_min: float = 1.0
    f_max: float = 50.0
    n_sines: int = 8
    seed: int = 7

    def __post_init__(self) -> None:
        std = np.asarray(self.std, dtype=float)
        if std.ndim != 1 or not np.all(np.isfinite(std) & (std >= 0)):
            raise ValueError(f"BandLimitedNoise.std must be finite and >= 0, got {self.std!r}")
        if not (0 < self.f_min < self.f_max):
            raise ValueError(
                f"BandLimitedNoise needs 0 < f_min < f_max, got {self.f_min!r}, {self.f_max!r}"
            )
        if int(self.n_sines) < 1:
            raise ValueError(f"BandLimitedNoise.n_sines must be >= 1, got {self.n_sines!r}")

    def __call__(self, t):
        rng = np.random.default_rng(self.seed)
        f = rng.uniform(self.f_min, self.f_max, self.n_sines)
        std = np.asarray(self.std, dtype=float)
        phases = rng.uniform(0, 2 * np.pi, (std.size, self.n_sines))
        a = std * np.sqrt(2.0 / self.n_sines)
        out = []
        for i in range(std.size):
            if a[i] == 0:
                out.append(ca.DM(0))
                continue
            out.append(
                a[i] * sum(ca.sin(2 * np.pi * f[k] * t + phases[i, k]) for k in range(self.n_sines))
            )
        return ca.vertcat(*out)


_UNKNOWN_LOAD = PlatformParams(load_mass=0.0)
_TABLE1 = PlatformParams()
SATURATION_LIMITS = (80e3, 60e3, 5e3, 5e3, 5e3, 5e3)
"""Actuator limits of the saturation scenario: joint torques in N m, modal forces in N."""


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
    "mismatch-corner": Scenario(
        name="mismatch-corner",
        description=(
            "The corner of the uncertainty box: the plant carries 300 kg, its beams are 30 % "
            "softer (EI x 0.7) and 10 % heavier than the controller's model (Table 1, 0 kg "
            "load). Paper reference and initial state."
        ),
        plant=_TABLE1.replace(
            load_mass=300.0,
            beam1_EI=0.7 * 6e8,
            beam2_EI=0.7 * 5e8,
            beam1_mass=1.1 * 650.0,
            beam2_mass=1.1 * 550.0,
        ),
        nominal=_UNKNOWN_LOAD,
    ),
    "wind-gust": Scenario(
        name="wind-gust",
        description=(
            "As 'paper', plus a horizontal 1 kN (1 - cos) gust on the platform from 4 s to "
            "6 s. The controller does not know the gust (nor the 200 kg load)."
        ),
        plant=_TABLE1,
        nominal=_UNKNOWN_LOAD,
        disturbance=PlatformGust(),
    ),
    "sensor-noise": Scenario(
        name="sensor-noise",
        description=(
            "As 'paper', but the controller measures the state with band-limited noise "
            "(1-50 Hz; RMS 1 mrad on the angles, 10 mrad/s on their rates, 1 um on the "
            "deflections, 1 mm/s on their rates). The plant is unaffected."
        ),
        plant=_TABLE1,
        nominal=_UNKNOWN_LOAD,
        measurement_noise=BandLimitedNoise(),
    ),
    "saturation": Scenario(
        name="saturation",
        description=(
            "As 'paper', with actuator limits |Q1| <= 80 kN m, |Q2| <= 60 kN m (the nominal motion "
            "needs about 45 and 50 kN m) and |Q3..Q6| <= 5 kN. The "
            "controller's output is clipped; it knows the limits only if it says so."
        ),
        plant=_TABLE1,
        nominal=_UNKNOWN_LOAD,
        input_limits=SATURATION_LIMITS,
    ),
    "payload-change": Scenario(
        name="payload-change",
        description=(
            "As 'paper', but at t = 5 s half the 200 kg payload leaves the platform (the "
            "plant's load drops to 100 kg). The controller's model has 0 kg throughout."
        ),
        plant=_TABLE1,
        nominal=_UNKNOWN_LOAD,
        param_change=(5.0, _TABLE1.replace(load_mass=100.0)),
    ),
    "point-to-point": Scenario(
        name="point-to-point",
        description=(
            "A rest-to-rest move of the platform: (theta1, theta2) from (2 pi/3, 0) to "
            "(pi/2, 0.6) rad in 4 s with a minimum-jerk profile starting at 1 s; initial "
            "state at rest at the start. 200 kg load unknown to the controller."
        ),
        plant=_TABLE1,
        nominal=_UNKNOWN_LOAD,
        reference=PointToPointReference(),
        x0=tuple(np.r_[2 * math.pi / 3, 0.0, np.zeros(10)]),
    ),
}


def get_scenario(name: str) -> Scenario:
    """A scenario of the library by name."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose from {sorted(SCENARIOS)}") from None
