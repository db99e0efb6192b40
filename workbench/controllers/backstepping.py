"""Backstepping control of the boom, equations (8)-(14) of the paper.

``e1 = x1 - x_d`` (8), virtual control ``alpha1 = -c1 e1`` (9),
``e2 = x2 - alpha1 - dx_d`` (10) and the law (14)

    Q = Hbar [-e1 - c2 e2 - c1 (x2 - dx_d) + ddx_d - g(x)],
    g(x) = -Hbar^-1 (Kbar x2^2 + Cbar x1 + Nbar)            (12)

with ``Hbar`` and ``g`` from the controller's own nominal model. With an exact model the
tracking error obeys ``e1'' + (c1 + c2) e1' + (1 + c1 c2) e1 = 0`` on every coordinate.

**Plant variants** (:mod:`.base`). With full actuation the law is (14) on all
``n = 2 + 2 modes`` coordinates of the nominal model (``"paper"`` or ``"lagrange"``).

**Cylinders** (``actuation="cylinders"``): two forces ``F``, entering as
``Q = B(q) F``, ``B = J^T``, ``J = dL/dq`` (``L`` the cylinder lengths). The modes cannot
be commanded, so the law assigns the acceleration of two outputs ``y`` with the modes as
internal dynamics (partial feedback linearization): with the nominal
``y'' = A(x) F + g(x)`` (:class:`.base.CollocatedModel`),

    F = A^-1 [v_y - g],     v_y = -e1 - c2 e2 - c1 (y' - y_d') + y_d''   (eq. 14 on y)

so that ``y'' = v_y`` for the model inverted: ``A^-1`` takes the place of ``Hbar``.
Two choices make four laws:

* ``output``: ``"lengths"`` (default), ``y = L(q)``, collocated with the forces; or
  ``"angles"``, ``y = theta``, the beams' chord angles (the platform's coordinates).
  The reference is ``y_d = L(x_d)`` (with its derivatives along ``x_d``) or
  ``theta_d``; the modal references are not used.
* ``inversion``: ``"rigid"`` (default), the rigid boom (the nominal model with the
  modes at zero: the slow model of a singular-perturbation reduction, the modes being
  fast next to the 20 rad/s loop); or ``"flexible"``, the full nominal model.

What they do on the ``"realistic"`` plant (:data:`workbench.SCENARIOS`), and why the
defaults:

* angles + flexible is the exact collocated partial feedback linearization suggested by
  eliminating the modal accelerations, ``S theta'' + c = B_s F`` with
  ``S = M - V H^-1 V^T``, ``c = b_theta - V H^-1 b_q``, ``B_s = B_theta - V H^-1 B_q``
  (:func:`.base.rigid_reduction`, :func:`.base.collocated_forces`): ``theta'' = v_theta``
  exactly, but the chord angle is not collocated with a cylinder that pushes 2 m along a
  pinned-pinned beam (``B_q`` is as large as ``B_theta``), and the zero dynamics (the
  modes with ``theta`` held) are unstable: real eigenvalues +657, +1350, +3333 1/s at
  (2 pi/3, 0). The loop blows up to the force limits in a fraction of a second.
* angles + rigid (computed torque of the rigid boom through ``B_theta``): the fast
  non-collocated feedback destabilizes the modes (``delta21`` grows to 0.15 m).
* lengths + flexible: exact linearization of a collocated output; its zero dynamics are
  the boom with both cylinders locked, stable (9.8 Hz at 0.26 % and 27.6 Hz at 0.6 %
  damping with 2 % modal damping), so it tracks; but ``A^-1 = (J Hbar^-1 J^T)^-1`` is
  the small local modal mass at the pins, which makes the loop soft against a model
  error (0.015 rad on theta2 with the unknown 200 kg load).
* lengths + rigid (default): collocated, with the rigid boom's inertia seen by the
  cylinders, ``A^-1 = (J_theta M^-1 J_theta^T)^-1``: 0.5 mrad with the exact model,
  7 mrad with the unknown load, and the smallest forces.

The reference ``y_d = L(x_d)`` has the modes at zero, but gravity deflects them
statically (about 3e-4 m), so tracking the lengths leaves the chord angles about 1e-4 rad
off even with an exact model. The zero dynamics are damped only by the structure: the
law tracks, it does not add damping to the boom's vibration. ``F`` is clipped to the
nominal cylinders' force limits (``FlexibleBoom.input_limits``).

Sampled-data operation of the collocated laws needs a fast rate: their rate gain
``A^-1 (c1 + c2)`` acts, at high frequency, on the small local modal mass at the pins,
a closed-loop pole of the order of -4000 1/s. On ``"realistic-exact"`` the sampled loop
tracks to 0.5 mrad at 0.2 ms and 0.1 ms, but not at 0.5 ms (11 mrad, forces at their
limits) or 1 ms (54 mrad); the fuzzy PID and NN backstepping on the lengths likewise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca

from ..model.linalg import solve2
from ..model.saturation import saturate
from ..model.variant import PlantVariant
from ..params import ConfigurationError, PlatformParams
from .base import (
    CYLINDER_OUTPUTS,
    INVERSIONS,
    CollocatedModel,
    Controller,
    ReferenceSignals,
    build_nominal_boom,
    coordinate_reference,
    project_state,
)
from .tunable import Tunable

__all__ = [
    "Backstepping",
    "backstepping_errors",
    "backstepping_acceleration",
    "rigid_acceleration",
    "collocated_model",
]


def _check_gain(owner: str, name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(value, bool) or not (v > 0 and v < float("inf")):
        raise ConfigurationError(
            f"{owner}.{name} must be finite and > 0, got {value!r}", name, value
        )
    return v


def _half(x) -> int:
    """Number of coordinates of a state ``[q; q']`` (CasADi or NumPy)."""
    return (int(x.numel()) if hasattr(x, "numel") else len(x)) // 2


def backstepping_errors(x, ref, c1):
    """Errors of eqs. (8)-(10): ``e1`` and ``e2`` on every coordinate of ``x = [x1; x2]``."""
    n = _half(x)
    x1, x2 = x[:n], x[n:]
    e1 = x1 - ref.xd
    alpha1 = -c1 * e1
    e2 = x2 - alpha1 - ref.dxd
    return e1, e2


def backstepping_acceleration(x, ref, c1, c2):
    """The commanded acceleration ``-e1 - c2 e2 - c1 (x2 - dx_d) + ddx_d`` of eq. (14)."""
    e1, e2 = backstepping_errors(x, ref, c1)
    n = _half(x)
    return -e1 - c2 * e2 - c1 * (x[n:] - ref.dxd) + ref.ddxd, e1, e2


def collocated_model(owner: str, ctrl, plant):
    """The controller's :class:`.base.CollocatedModel` (None with full actuation)."""
    if ctrl.output not in CYLINDER_OUTPUTS:
        raise ConfigurationError(
            f"{owner}.output must be one of {CYLINDER_OUTPUTS}, got {ctrl.output!r}",
            "output",
            ctrl.output,
        )
    if ctrl.inversion not in INVERSIONS:
        raise ConfigurationError(
            f"{owner}.inversion must be one of {INVERSIONS}, got {ctrl.inversion!r}",
            "inversion",
            ctrl.inversion,
        )
    if plant.actuation != "cylinders":
        return None
    return CollocatedModel(plant, ctrl.output, ctrl.inversion)


def rigid_acceleration(x, ref, c1, c2):
    """Eq. (14)'s acceleration ``v_theta`` on the two angles only, with ``e1``, ``e2`` (2 each).

    ``x`` is a full state ``[q; q']``, ``ref`` a reference on its coordinates.
    """
    n = _half(x)
    xt = ca.vertcat(x[0], x[1], x[n], x[n + 1])
    rt = ReferenceSignals(ref.xd[:2], ref.dxd[:2], ref.ddxd[:2])
    return backstepping_acceleration(xt, rt, c1, c2)


@dataclass(frozen=True, eq=False)
class Backstepping(Controller):
    """Exact-model backstepping, eq. (14); on the angles only with cylinders.

    Parameters
    ----------
    nominal : PlatformParams
        The controller's model of the plant (may differ from the true plant). Default:
        Table 1 with the 200 kg load (the exact model of the default plant).
    c1, c2 : float
        Positive design gains (paper: 20, 20).
    variant : PlantVariant
        The nominal plant variant (default the paper's). With ``actuation="full"``:
        eq. (14) on every coordinate of its model; with ``"cylinders"``: the collocated
        law of the module docstring, two cylinder forces clipped to its cylinders'
        force limits.
    output : {"lengths", "angles"}
        With cylinders: the output whose acceleration the law assigns (module docstring).
    inversion : {"rigid", "flexible"}
        With cylinders: the nominal model the law inverts (module docstring).
    """

    nominal: PlatformParams = field(default_factory=PlatformParams)
    c1: float = 20.0
    c2: float = 20.0
    variant: PlantVariant = field(default_factory=PlantVariant)
    output: str = "lengths"
    inversion: str = "rigid"
    name = "backstepping"
    #: tunable gains (:mod:`.tunable`): eq. (9)'s c1 and eq. (14)'s c2
    TUNABLES = (
        Tunable("c1", 1.0, 100.0, log=True, description="position gain, eq. (9)"),
        Tunable("c2", 1.0, 100.0, log=True, description="velocity-error gain, eq. (14)"),
    )

    def __post_init__(self) -> None:
        plant = build_nominal_boom("Backstepping", self.nominal, self.variant)
        object.__setattr__(self, "c1", _check_gain("Backstepping", "c1", self.c1))
        object.__setattr__(self, "c2", _check_gain("Backstepping", "c2", self.c2))
        object.__setattr__(self, "_plant", plant)
        object.__setattr__(self, "_collocated", collocated_model("Backstepping", self, plant))

    def _inputs(self, x, ref):
        plant = self._plant
        return project_state(x, plant.modes), coordinate_reference(ref, plant.modes)

    def law(self, t, x, z, ref):
        x, ref = self._inputs(x, ref)
        p = ca.DM(self.nominal.to_vector())
        if self.variant.actuation == "cylinders":
            model = self._collocated
            y, dy, A, g = model(x, p)
            v, _, _ = backstepping_acceleration(
                ca.vertcat(y, dy), model.reference(ref, p), self.c1, self.c2
            )
            F = solve2(A, v - g)
            return saturate(F, self._plant.input_limits), ca.SX.zeros(0)
        v, _, _ = backstepping_acceleration(x, ref, self.c1, self.c2)
        Hbar = self._plant.mass_matrix(x, p)
        # Q = Hbar (v - g) = Hbar v + bias: no inverse of the mass matrix needed
        return ca.mtimes(Hbar, v) + self._plant.bias(x, p), ca.SX.zeros(0)

    def monitors(self, t, x, z, ref):
        x, _ = self._inputs(x, ref)
        p = ca.DM(self.nominal.to_vector())
        out = {"g_nominal": self._plant.g(x, p)}
        if self.variant.actuation == "cylinders":
            out["g_output_nominal"] = self._collocated(x, p)[3]
        return out
