"""The NMPC's hydraulic prediction model: chamber pressures and spools as states.

With ``NMPC(variant=<hydraulic>, prediction="hydraulic")`` the NMPC predicts with the
valve-driven boom itself (:mod:`workbench.model.hydraulics`) instead of the force-driven
boom under an inner force loop: its states are the mechanical state, the four chamber
pressures (MPa), the two spool positions and their rates; its inputs the spool commands,
bounded by ``|u| <= 1`` as hard input bounds; the pressures are held inside
``pressure_limits`` (below the port reliefs) as soft state bounds with the constrained
kernel's exact penalty (:mod:`.constraints`). The hydraulic boom's seven energy
quadratures are pure integrators that feed nothing back, so the prediction model drops
them: :class:`HydraulicPrediction` is the boom's dynamics on its first
``n_dynamic_states`` states, and a measured state is its first ``n_states`` entries.

Along the reference the model needs the hydraulic states and the spool command that
go with the mechanical reference (for the exponential scheme's ``Psi_k`` and the input
cost's ``u_ref``): :meth:`HydraulicPrediction.reference_columns` gives the quasi-steady
solution of the valve equations (flows matching the reference cylinder rates, the
nominal rigid boom's forces held by the pressures), blended smoothly between extending
and retracting. The formulation and the measured numbers are in
docs/design/nmpc_constraints.md.

>>> from workbench.scenarios import HYDRAULIC
>>> from workbench.model import FlexibleBoom
>>> pred = HydraulicPrediction(FlexibleBoom.from_variant(HYDRAULIC))
>>> pred.n_states, pred.n_full_states, pred.n_inputs, pred.state_names[12:16]
(20, 27, 2, ('pA1', 'pB1', 'pA2', 'pB2'))
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...model.boom import Equilibrium, FlexibleBoom
from ...model.hydraulics import PRESSURE_SCALE, smooth_orifice
from ...params import ConfigurationError
from ..base import CollocatedModel

__all__ = [
    "PREDICTIONS",
    "HydraulicPrediction",
    "PRESSURE_STATE_SCALE",
    "SPOOL_STATE_SCALE",
    "SPOOL_RATE_SCALE",
    "SPOOL_INPUT_SCALE",
    "default_pressure_limits",
    "default_hydraulic_state_scales",
    "check_prediction",
]

PREDICTIONS = ("mechanical", "hydraulic")
"""Prediction models of the NMPC: the controller variant's mechanical model (torques or
cylinder forces as inputs; under hydraulic actuation with the inner force loop), or the
hydraulic boom (spool commands as inputs, pressures and spools as states)."""

PRESSURE_STATE_SCALE = 10.0
"""Pressure error (MPa, i.e. 1e7 Pa) that costs as much as one input scale."""

SPOOL_STATE_SCALE = 1.0
"""Spool position error (full stroke) with unit cost."""

SPOOL_RATE_SCALE = 100.0
"""Spool rate error (1/s) with unit cost."""

SPOOL_INPUT_SCALE = 0.5
"""Spool command deviation from the quasi-steady feedforward with unit cost."""

_BLEND_SPEED = 1e-3
"""Cylinder speed (m/s) over which the quasi-steady reference blends from the
retracting to the extending valve solution."""


def default_pressure_limits(hp) -> tuple[float, float]:
    """Default soft pressure bounds (Pa): the tank pressure below, 1 MPa under the port
    reliefs' cracking pressure above (there the relief flow is ``G w e^-20``, below
    1e-13 m^3/s)."""
    return (float(hp.tank_pressure), float(hp.relief_pressure - 1.0e6))


def default_hydraulic_state_scales() -> tuple[float, ...]:
    """Default ``state_scales`` of the hydraulic states (after the mechanical ones):
    :data:`PRESSURE_STATE_SCALE` for the pressures (MPa), :data:`SPOOL_STATE_SCALE` for
    the spools, :data:`SPOOL_RATE_SCALE` for their rates."""
    return (PRESSURE_STATE_SCALE,) * 4 + (SPOOL_STATE_SCALE,) * 2 + (SPOOL_RATE_SCALE,) * 2


def check_prediction(ctrl, boom) -> bool:
    """Check an NMPC's ``prediction`` and ``pressure_limits``; True for the hydraulic one.

    ``prediction`` must be one of :data:`PREDICTIONS`; ``"hydraulic"`` needs the nominal
    NMPC (not a subclass, whose own state and kernels predict with the mechanical model),
    a hydraulic ``variant`` (``boom`` its nominal boom) and the modes ``"rti"`` or
    ``"sqp"`` (the constrained kernel imposes the pressure bounds). ``pressure_limits``
    (only with ``"hydraulic"``): None (:func:`default_pressure_limits`) or a pair
    ``(lower, upper)`` in Pa with ``lower < upper`` (``-inf``/``inf`` allowed),
    normalized to floats.

    Raises
    ------
    ConfigurationError
        Naming the field and the value.
    """
    own = type(ctrl).__name__
    pred = ctrl.prediction
    if not isinstance(pred, str) or pred not in PREDICTIONS:
        raise ConfigurationError(
            f"{own}.prediction must be one of {PREDICTIONS}, got {pred!r}", "prediction", pred
        )
    lim = ctrl.pressure_limits
    if pred != "hydraulic":
        if lim is not None:
            raise ConfigurationError(
                f"{own}.pressure_limits needs prediction 'hydraulic' (pressures are not states "
                f"of the {pred} model), got {lim!r}",
                "pressure_limits",
                lim,
            )
        return False
    if type(ctrl).discrete_step.__qualname__ != "NMPC.discrete_step":
        raise ConfigurationError(
            f"{own}.prediction 'hydraulic' is for the nominal NMPC only ({own} predicts with "
            "the mechanical model)",
            "prediction",
            pred,
        )
    actuation = getattr(boom, "actuation", None)
    if actuation != "hydraulic":
        raise ConfigurationError(
            f"{own}.prediction 'hydraulic' needs a hydraulic plant (variant actuation "
            f"'hydraulic', the hydraulic-* scenarios), got actuation {actuation!r}",
            "prediction",
            pred,
        )
    if ctrl.mode == "ipopt":
        raise ConfigurationError(
            f"{own}.prediction 'hydraulic' needs mode 'rti' or 'sqp' (the constrained kernel "
            "imposes its pressure bounds), not 'ipopt'",
            "prediction",
            pred,
        )
    if lim is None:
        lim = default_pressure_limits(boom.hydraulics)
    try:
        arr = np.asarray(lim, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (2,) or np.any(np.isnan(arr)) or not arr[0] < arr[1]:
        raise ConfigurationError(
            f"{own}.pressure_limits must be a pair (lower, upper) in Pa with lower < upper, "
            f"got {ctrl.pressure_limits!r}",
            "pressure_limits",
            ctrl.pressure_limits,
        )
    object.__setattr__(ctrl, "pressure_limits", (float(arr[0]), float(arr[1])))
    return True


class HydraulicPrediction:
    """The hydraulic boom without its energy quadratures, as the NMPC's prediction model.

    The attributes the NMPC and its kernels read of a
    :class:`~workbench.model.FlexibleBoom` (sizes, names, ``dynamics``, ``jacobians``,
    ``equilibrium``, ``input_limits``), on the states with dynamics.

    Parameters
    ----------
    boom : FlexibleBoom
        A boom with ``actuation="hydraulic"`` (the controller's nominal variant).

    Raises
    ------
    ConfigurationError
        ``boom`` is not hydraulic.
    """

    def __init__(self, boom: FlexibleBoom) -> None:
        if getattr(boom, "actuation", None) != "hydraulic":
            raise ConfigurationError(
                "HydraulicPrediction needs a boom with actuation 'hydraulic', got "
                f"{getattr(boom, 'actuation', boom)!r}",
                "actuation",
                getattr(boom, "actuation", None),
            )
        n = int(boom.n_dynamic_states)
        self.boom = boom
        self.hydraulics = boom.hydraulics
        self.variant = boom.variant
        self.params = boom.params
        self.modes = boom.modes
        self.actuation = "hydraulic"
        self.n_joints = boom.n_joints
        self.n_coordinates = boom.n_coordinates
        self.n_states = n
        self.n_full_states = int(boom.n_states)
        self.n_inputs = boom.n_inputs
        self.n_params = boom.n_params
        self.state_names = tuple(boom.state_names[:n])
        self.input_names = tuple(boom.input_names)
        self.coordinate_names = boom.coordinate_names
        nm = 2 * boom.n_coordinates
        #: indices of the pressures and spools in the prediction state
        self.pressure_index = tuple(range(nm, nm + 4))
        self.spool_index = (nm + 4, nm + 5)
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", self.n_inputs)
        p = ca.SX.sym("p", self.n_params)
        full = ca.vertcat(x, ca.SX.zeros(self.n_full_states - n))
        dx = boom.dynamics(full, u, p)[:n]
        self.dynamics = ca.Function("dynamics", [x, u, p], [dx], ["x", "u", "p"], ["dx"])
        self._jac = ca.Function("jacobians", [x, u, p], [ca.jacobian(dx, x), ca.jacobian(dx, u)])
        self.cylinder_force = ca.Function(
            "cylinder_force", [x, p], [boom.cylinder_force(full, p)], ["x", "p"], ["F"]
        )
        self._force_boom = FlexibleBoom.from_variant(boom.variant.force_variant)
        self._rigid = CollocatedModel(self._force_boom, "angles", "rigid")
        xs = ca.SX.sym("x", self._force_boom.n_states)
        rates = ca.mtimes(
            ca.jacobian(self._force_boom.cylinder_lengths(xs, p), xs),
            ca.vertcat(xs[boom.n_coordinates :], ca.SX.zeros(boom.n_coordinates)),
        )
        self._cylinder_rates = ca.Function("cylinder_rates", [xs, p], [rates])

    @property
    def input_limits(self) -> np.ndarray:
        """The spool commands' bounds ``|u| <= 1``."""
        return np.ones(self.n_inputs)

    def param_vector(self, params=None) -> np.ndarray:
        """The parameter vector (the boom's, or ``params``')."""
        return self.boom.param_vector(params)

    def measured(self, x):
        """The prediction state of a measured state: the first :attr:`n_states` entries of
        the hydraulic boom's state (with or without its quadratures)."""
        n = int(x.numel()) if hasattr(x, "numel") else int(np.size(x))
        if n not in (self.n_states, self.n_full_states):
            raise ValueError(
                f"a hydraulic boom's state has {self.n_full_states} entries ({self.n_states} "
                f"with dynamics), got {n}"
            )
        if isinstance(x, np.ndarray):
            return x.ravel()[: self.n_states]
        return x[: self.n_states]

    def jacobians(self, x, u, params=None):
        """``(A, B) = (df/dx, df/du)`` of the prediction model."""
        A, B = self._jac(np.asarray(x, dtype=float), np.asarray(u, dtype=float),
                         self.param_vector(params))  # fmt: skip
        return np.asarray(A), np.asarray(B)

    def equilibrium(self, *angles, params=None) -> Equilibrium:
        """The hydraulic boom's equilibrium (valves holding it at rest), without the
        quadratures."""
        eq = self.boom.equilibrium(*angles, params=params)
        return Equilibrium(x=np.asarray(eq.x)[: self.n_states].copy(), u=eq.u)

    # ------------------------------------------------------------------ reference
    def reference_columns(self, xd, dxd, ddxd, p):
        """The hydraulic states and the spool command along a mechanical reference.

        Parameters
        ----------
        xd, dxd, ddxd : casadi.SX
            The coordinates' reference and its derivatives (``n_coordinates`` each).
        p : casadi.DM or SX
            The nominal parameters.

        Returns
        -------
        (casadi.SX, casadi.SX)
            ``[pA1, pB1, pA2, pB2, xv1, xv2, 0, 0]`` (MPa, stroke, 1/s) and the spool
            commands ``u = xv``.

        Notes
        -----
        Per cylinder, with the rigid nominal boom's force ``F`` along the reference and
        the cylinder rate ``v = L'``: extending, the valve's flows ``K_v xv sqrt(p_s -
        pA) = A_A v`` and ``K_v xv sqrt(pB - p_t) = A_B v`` give ``(p_s - pA) = a^2 (pB -
        p_t)``, ``a = A_A / A_B``, and with ``A_A pA - A_B pB = F`` the pressures;
        retracting, ``(pA - p_t) = a^2 (p_s - pB)``. The two are blended by ``(1 +
        tanh(v / 1 mm/s)) / 2``, and ``xv = A_A v / (K_v phi(dp))`` on the metering edge
        that feeds the piston side (leakage and the underlap neglected).
        """
        hp = self.hydraulics
        nj = self.n_joints
        xm = ca.vertcat(xd, dxd)
        force = self._rigid.forces(xm, p, ddxd[:nj])
        dlengths = self._cylinder_rates(xm, p)
        ps, pt, kv = hp.supply_pressure, hp.tank_pressure, hp.flow_gain
        pressures, spools = [], []
        for i in range(2):
            aa, ab = hp.piston_area[i], hp.annulus_area[i]
            a2 = (aa / ab) ** 2
            F, v = force[i], dlengths[i]
            pb_out = (aa * ps + aa * a2 * pt - F) / (aa * a2 + ab)
            pa_out = ps - a2 * (pb_out - pt)
            pb_in = (aa * pt + aa * a2 * ps - F) / (aa * a2 + ab)
            pa_in = pt + a2 * (ps - pb_in)
            s = 0.5 * (1 + ca.tanh(v / _BLEND_SPEED))
            pa = s * pa_out + (1 - s) * pa_in
            pb = s * pb_out + (1 - s) * pb_in
            floor = 10 * hp.pressure_smoothing
            drop = s * ca.fmax(ps - pa, floor) + (1 - s) * ca.fmax(pa - pt, floor)
            xv = aa * v / (kv * smooth_orifice(drop, hp.pressure_smoothing))
            pressures += [pa / PRESSURE_SCALE, pb / PRESSURE_SCALE]
            spools.append(xv)
        return ca.vertcat(*pressures, *spools, 0, 0), ca.vertcat(*spools)
