"""Two hydraulic cylinders as the boom's actuators: geometry and generalized forces.

The paper treats all generalized forces ``Q`` as inputs (fully actuated). On the machine
two double-acting cylinders move the boom, one per beam. Their forces ``F = [F1, F2]``
(N, positive pushes the cylinder longer) enter every generalized-force component through
the virtual work ``delta W = F1 delta L1 + F2 delta L2``:

.. math:: Q = J_c(q)^T F, \\qquad J_c = \\partial L / \\partial q,

with ``L = [L1, L2]`` the cylinder lengths as functions of the generalized coordinates.
The lengths are written symbolically (CasADi) and differentiated by CasADi, including the
mode shapes at the attachment points: a pin at distance ``a`` along beam ``i`` with a
bracket offset ``c`` normal to the beam sits at

.. math:: r = O_i + a\\, e_i + w_i(a)\\, n_i + c\\,(\\cos\\psi\\, n_i - \\sin\\psi\\, e_i),
          \\qquad w_i(a) = \\sum_k \\delta_{ik}\\varphi_{ik}(a), \\quad
          \\psi = w_i'(a),

where ``O_1`` is the beam-1 pivot (origin), ``O_2 = d1 e1`` the knuckle, and
``phi_ik(a) = sin(k pi (d_i - a)/d_i) = (-1)^(k+1) sin(k pi a/d_i)`` the assumed modes in
the paper's sign convention (:mod:`workbench.model.lagrange`). The bracket turns with the
beam's section (slope ``psi``); with ``c = 0`` the pin moves by the deflection ``w_i(a)``
normal to the beam only.

Default geometry (in the paper's frame, where beam 1 leans back over the turntable at
``theta1 = 2 pi/3`` and beam 2 folds forward at ``theta2 = 0``):

* lift cylinder 1 from the turntable point ``(-1.0, -0.6)`` m (1 m behind and 0.6 m below
  the beam-1 pivot) to a pin 2.0 m along beam 1 on a 0.3 m bracket on the cylinder's side:
  moment arm ``|dL1/dtheta1|`` 1.06 m at ``theta1 = 2 pi/3``, above 0.29 m for ``theta1``
  from 45 to 190 deg; its line passes through the pivot only at 22.5 and 202.5 deg;
  length 0.9-3.2 m over 30-190 deg;
* knuckle cylinder 2 from a pin 5.5 m along beam 1 (2 m before the knuckle) to a pin
  1.0 m along beam 2, both on 0.4 m brackets on the outside of the fold: moment arm about
  the knuckle 0.93 m at the paper's configuration and above 0.32 m for a fold angle
  ``theta2 - theta1`` from -60 deg to -180 deg (fully folded); length 1.3-3.0 m;
* force limits 5e5 N per cylinder (double-acting; the same limit pushing and pulling).

Holding forces at ``theta1 = 2 pi/3`` (200 kg load): ``theta2 = 0``: F1 = -57 N (the
boom's centre of mass is almost above the pivot, and the knuckle cylinder's reaction
carries beam 1's moment), F2 = 42.6 kN; over ``theta2`` in [-1, 1] rad: F1 up to 17 kN,
F2 22-60 kN, far inside the limits.

Cylinder stroke limits and the cylinders' own mass are not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from ..params import ConfigurationError
from .lagrange import mode_shape

__all__ = ["CylinderGeometry", "cylinder_lengths", "cylinder_forces"]


@dataclass(frozen=True)
class CylinderGeometry:
    """Attachment points and force limits of the two hydraulic cylinders.

    Lengths in m, forces in N. Positions along a beam are measured from its root (the
    pivot of beam 1, the knuckle of beam 2); offsets are normal to the beam, positive along
    ``n_i = (-sin theta_i, cos theta_i)``. Validated on construction; the positions are
    checked against the beam lengths when a plant is built.

    Parameters
    ----------
    base_x, base_y : float
        Cylinder 1's base pin on the turntable, fixed coordinates from the beam-1 pivot
        (default -1.0, -0.6: behind and below the pivot).
    rod1_position : float
        Cylinder 1's rod pin: distance ``a1`` along beam 1 (default 2.0).
    rod1_offset : float
        Its bracket offset normal to beam 1 (default 0.3).
    base2_position : float
        Cylinder 2's base pin: distance ``b1`` along beam 1 (default 5.5).
    base2_offset : float
        Its bracket offset normal to beam 1 (default 0.4, outside the fold).
    rod2_position : float
        Cylinder 2's rod pin: distance ``a2`` along beam 2 (default 1.0).
    rod2_offset : float
        Its bracket offset normal to beam 2 (default 0.4, outside the fold).
    force_limits : tuple of float
        ``(F1_max, F2_max)``: ``|F_i| <= F_i_max`` (default 5e5 N each).

    Examples
    --------
    >>> CylinderGeometry().force_limits
    (500000.0, 500000.0)
    >>> try:
    ...     CylinderGeometry(rod1_position=-1.0)
    ... except ValueError as err:  # a ConfigurationError
    ...     print(err.field, "|", err)
    rod1_position | CylinderGeometry.rod1_position must be finite and >= 0, got -1.0
    """

    base_x: float = -1.0
    base_y: float = -0.6
    rod1_position: float = 2.0
    rod1_offset: float = 0.3
    base2_position: float = 5.5
    base2_offset: float = 0.4
    rod2_position: float = 1.0
    rod2_offset: float = 0.4
    force_limits: tuple[float, float] = (5.0e5, 5.0e5)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "force_limits":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.floating, np.integer)
            ):
                raise ConfigurationError(
                    f"CylinderGeometry.{f.name} must be a real number, got {value!r}",
                    f.name,
                    value,
                )
            value = float(value)
            if not math.isfinite(value):
                raise ConfigurationError(
                    f"CylinderGeometry.{f.name} must be finite, got {value!r}", f.name, value
                )
            if f.name.endswith("_position") and value < 0:
                raise ConfigurationError(
                    f"CylinderGeometry.{f.name} must be finite and >= 0, got {value!r}",
                    f.name,
                    value,
                )
            object.__setattr__(self, f.name, value)
        if math.hypot(self.base_x, self.base_y) == 0.0:
            raise ConfigurationError(
                "CylinderGeometry.base_x, base_y: the base point must not be the beam-1 pivot",
                "base_x",
                self.base_x,
            )
        limits = self.force_limits
        try:
            limits = tuple(float(v) for v in limits)
        except (TypeError, ValueError):
            raise ConfigurationError(
                f"CylinderGeometry.force_limits must be two positive numbers, got {limits!r}",
                "force_limits",
                limits,
            ) from None
        if len(limits) != 2 or not all(math.isfinite(v) and v > 0 for v in limits):
            raise ConfigurationError(
                f"CylinderGeometry.force_limits must be two positive numbers, got {limits!r}",
                "force_limits",
                limits,
            )
        object.__setattr__(self, "force_limits", limits)

    def check_beams(self, beam1_length: float, beam2_length: float) -> None:
        """Raise ConfigurationError if a pin lies beyond the end of its beam."""
        for name, value, length in (
            ("rod1_position", self.rod1_position, beam1_length),
            ("base2_position", self.base2_position, beam1_length),
            ("rod2_position", self.rod2_position, beam2_length),
        ):
            if value > length:
                raise ConfigurationError(
                    f"CylinderGeometry.{name} = {value:g} m lies beyond the beam "
                    f"(length {length:g} m)",
                    name,
                    value,
                )


def _beam_point(origin, theta, deflections, length, position, offset):
    """Pin at ``position`` along a beam with a bracket ``offset``, moving with the modes."""
    e = ca.vertcat(ca.cos(theta), ca.sin(theta))
    n = ca.vertcat(-ca.sin(theta), ca.cos(theta))
    w = 0
    slope = 0
    for k, delta in enumerate(deflections, start=1):
        w = w + delta * mode_shape(k, position, length)
        slope = slope + delta * mode_shape(k, position, length, derivative=1)
    point = origin + position * e + w * n
    if offset:
        point = point + offset * (ca.cos(slope) * n - ca.sin(slope) * e)
    return point


def cylinder_lengths(x1, p, modes: int, geometry: CylinderGeometry):
    """Cylinder lengths ``[L1, L2]`` in m as CasADi expressions of the coordinates.

    Parameters
    ----------
    x1 : casadi.SX
        Generalized coordinates ``[theta1, theta2, delta_1k.., delta_2k..]`` (``2+2n``).
    p : casadi.SX
        Parameter vector (:data:`workbench.params.PARAM_NAMES`).
    modes : int
        Modes per beam ``n``.
    geometry : CylinderGeometry
    """
    d1, d2 = p[0], p[1]
    th1, th2 = x1[0], x1[1]
    dl1 = [x1[2 + k] for k in range(modes)]
    dl2 = [x1[2 + modes + k] for k in range(modes)]
    g = geometry
    base1 = ca.vertcat(g.base_x, g.base_y)
    origin = ca.vertcat(0, 0)
    rod1 = _beam_point(origin, th1, dl1, d1, g.rod1_position, g.rod1_offset)
    knuckle = d1 * ca.vertcat(ca.cos(th1), ca.sin(th1))
    base2 = _beam_point(origin, th1, dl1, d1, g.base2_position, g.base2_offset)
    rod2 = _beam_point(knuckle, th2, dl2, d2, g.rod2_position, g.rod2_offset)
    return ca.vertcat(ca.norm_2(rod1 - base1), ca.norm_2(rod2 - base2))


def cylinder_forces(x1, u, p, modes: int, geometry: CylinderGeometry):
    """Generalized forces ``Q = J_c(q)^T F`` of the cylinder forces ``F = u`` (virtual work).

    Returns
    -------
    Q : casadi.SX
        ``(2+2n,)``.
    J : casadi.SX
        ``J_c = d[L1, L2]/dq``, ``2 x (2+2n)``.
    """
    lengths = cylinder_lengths(x1, p, modes, geometry)
    J = ca.jacobian(lengths, x1)
    return ca.mtimes(J.T, u), J
