"""The controller interface shared by every controller of the workbench.

A controller is configuration (gains, its own nominal model); its state (NN weights,
integrators, an NMPC's warm start) is passed in and returned, never hidden on the
object. Two kinds exist:

* a **continuous** controller writes its law with CasADi operations in
  :meth:`Controller.law`; :func:`workbench.simulate` builds one closed-loop ODE over
  ``[x; z]`` (plant and controller states). The same law runs sampled-data (zero-order
  hold on ``u``, forward Euler on ``z``) through :meth:`Controller.discrete_step`.
* a natively **sampled** controller (NMPC) sets ``sample_period`` and overrides
  :meth:`Controller.discrete_step`; the plant is integrated between its samples.

A controller reads the plant state unless it sets :attr:`Controller.sensors` (a
:class:`~workbench.sensors.SensorSet`): then it is sampled and the simulator reads the
sensors on the true plant, ``y = h(x, u, p_true)`` with the run's parameters, noise,
bias and quantization, and passes a :class:`~workbench.sensors.Measurement` to
:meth:`Controller.discrete_step` in place of the state (output feedback,
:mod:`.output_feedback`).

Every controller carries its nominal plant variant, ``variant`` (a
:class:`~workbench.model.PlantVariant`, default the paper's plant), and builds its
nominal boom from it (:func:`build_nominal_boom`, :attr:`Controller.nominal_boom`).
The helpers here make one law work with any variant: :func:`coordinate_reference` maps
the 6-entry reference to the controller's coordinates, :func:`project_state` projects a
plant's state with another number of modes, and :class:`CollocatedModel` is the
two-output model ``y'' = A(x) F + g(x)`` that the laws invert when two cylinders drive
the boom. The conventions and their reasons are in docs/design/controllers.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.boom import FlexibleBoom
from ..model.linalg import block_solve, modal_solve, solve2
from ..model.variant import PlantVariant
from ..params import ConfigurationError, PlatformParams

__all__ = [
    "CompiledStep",
    "Controller",
    "ReferenceSignals",
    "StepInfo",
    "build_nominal_boom",
    "coordinate_reference",
    "project_state",
    "rigid_reduction",
    "collocated_forces",
    "length_output",
    "length_reference",
    "CollocatedModel",
    "CYLINDER_OUTPUTS",
    "INVERSIONS",
    "PERIOD_RTOL",
    "same_period",
]

PERIOD_RTOL = 1e-9
"""Relative tolerance within which two sample periods are one (:func:`same_period`)."""


def same_period(period, own) -> bool:
    """True if ``period`` is the period ``own`` (within :data:`PERIOD_RTOL` of it): the
    one test of a sampled law's period (a period computed as ``1 / rate`` may differ from
    ``own`` in its last bits)."""
    return abs(float(period) - float(own)) <= PERIOD_RTOL * abs(float(own))


def build_nominal_boom(owner: str, nominal, variant):
    """The controller's nominal :class:`~workbench.model.FlexibleBoom` (validated).

    Parameters
    ----------
    owner : str
        The controller's class name, for error messages.
    nominal : PlatformParams
        The controller's parameters.
    variant : PlantVariant
        The controller's nominal plant variant.

    Raises
    ------
    ConfigurationError
        ``nominal`` or ``variant`` of the wrong type (``"Backstepping.variant must be a
        PlantVariant, ..."``), or a cylinder pin beyond the nominal beams.
    """
    if not isinstance(nominal, PlatformParams):
        raise ConfigurationError(
            f"{owner}.nominal must be PlatformParams, got {nominal!r}", "nominal", nominal
        )
    if not isinstance(variant, PlantVariant):
        raise ConfigurationError(
            f"{owner}.variant must be a PlantVariant, got {variant!r}", "variant", variant
        )
    return FlexibleBoom.from_variant(variant, nominal)


def _modes_of(n_states: int) -> int:
    if n_states % 4 or n_states < 8:
        raise ValueError(
            f"a boom state has 2 (2 + 2 modes) entries (8, 12, 16 or 20), got {n_states}"
        )
    return n_states // 4 - 1


def _modal_rows(modes_from: int, modes_to: int) -> list:
    """Index map of coordinates ``modes_to`` from ``modes_from`` (None: absent, zero)."""
    rows: list = [0, 1]
    for beam in range(2):
        for k in range(modes_to):
            rows.append(2 + beam * modes_from + k if k < modes_from else None)
    return rows


def _pick(v, rows, zero):
    """``v[rows]`` with None rows replaced by zeros (CasADi or NumPy)."""
    if isinstance(v, np.ndarray):
        return np.array([v[r] if r is not None else 0.0 for r in rows])
    return ca.vertcat(*[v[r] if r is not None else zero for r in rows])


def project_state(x, modes: int):
    """A measured plant state in the coordinates of a controller with ``modes`` modes.

    ``x`` (CasADi column or NumPy vector) has ``2 (2 + 2 m)`` entries; the result has
    ``2 (2 + 2 modes)``: the angles and rates, and per beam the first ``min(m, modes)``
    modal coordinates and rates (zeros for modes the plant does not have). The identity
    when ``m == modes``.
    """
    n = int(x.numel()) if hasattr(x, "numel") else int(np.size(x))
    m = _modes_of(n)
    if m == modes:
        return x
    if isinstance(x, np.ndarray):
        x = x.ravel()
    nc = 2 + 2 * m
    rows = _modal_rows(m, modes)
    q = _pick(x[:nc], rows, 0)
    dq = _pick(x[nc:], rows, 0)
    return np.concatenate([q, dq]) if isinstance(x, np.ndarray) else ca.vertcat(q, dq)


def coordinate_reference(ref: ReferenceSignals, modes: int) -> ReferenceSignals:
    """The 6-entry reference mapped to ``2 + 2 modes`` coordinates (docs/design/controllers.md).

    The identity for ``modes = 2`` and for a reference that already has ``2 + 2 modes``
    entries.
    """
    nc = 2 + 2 * modes
    xd = ref.xd
    size = int(xd.numel()) if hasattr(xd, "numel") else int(np.size(xd))
    if size == nc:
        return ref
    if size != 6:
        raise ValueError(f"a reference has 6 entries (or one per coordinate, {nc}), got {size}")
    rows = _modal_rows(2, modes)
    return ReferenceSignals(*[_pick(v, rows, 0) for v in (ref.xd, ref.dxd, ref.ddxd)])


def rigid_reduction(plant, x, p):
    """The rigid-coordinate dynamics with the modes eliminated (collocated form).

    From ``Hbar x2' + bias = B(q) u`` with ``Hbar = [[M, V], [V^T, H]]``,
    ``bias = [b_theta; b_q]`` and ``B = [B_theta; B_q]``, eliminating the modal
    accelerations ``q'' = H^-1 (B_q u - b_q - V^T theta'')`` gives

        S theta'' + c = B_s u,   S = M - V H^-1 V^T,   c = b_theta - V H^-1 b_q,
                                 B_s = B_theta - V H^-1 B_q.

    Parameters
    ----------
    plant : FlexibleBoom
        The (nominal) model.
    x : casadi.SX
        State of ``plant``.
    p : casadi.DM or SX
        Parameter vector.

    Returns
    -------
    S, c, Bs : casadi.SX
        2x2, 2x1 and 2 x ``n_inputs``.
    """
    Hbar = plant.mass_matrix(x, p)
    bias = plant.bias(x, p)
    B = plant.input_matrix(x, p)
    M, V, H = Hbar[:2, :2], Hbar[:2, 2:], Hbar[2:, 2:]
    nu = B.shape[1]
    # one product V H^-1 [V^T, b_q, B_q]
    VHi = ca.mtimes(V, modal_solve(H, ca.horzcat(V.T, bias[2:], B[2:, :])))
    S = M - VHi[:, :2]
    c = bias[:2] - VHi[:, 2]
    Bs = B[:2, :] - VHi[:, 3 : 3 + nu]
    return S, c, Bs


def collocated_forces(plant, x, p, a_theta):
    """Inputs that give the beam angles the acceleration ``a_theta`` (nominal model).

    ``u = B_s^-1 (S a_theta + c)`` (:func:`rigid_reduction`): with the nominal model
    equal to the plant, ``theta'' = a_theta`` exactly, whatever the modes do (partial
    feedback linearization of the angles). Needs two inputs (cylinders). On the cylinder
    boom the angles are not collocated with the forces and the zero dynamics of this
    map are unstable (:mod:`.backstepping`), so the controllers use the cylinder
    lengths by default (:class:`CollocatedModel`).
    """
    S, c, Bs = rigid_reduction(plant, x, p)
    if Bs.shape[1] != 2:
        raise ValueError(f"collocated_forces needs a 2-input plant, got {Bs.shape[1]} inputs")
    return solve2(Bs, ca.mtimes(S, a_theta) + c)


def length_output(plant) -> ca.Function:
    """The cylinder lengths as the collocated output of a cylinder-actuated plant.

    With ``y = L(q)`` and ``Q = J^T F``, ``J = dL/dq`` (:mod:`workbench.model.cylinders`),

        y'' = J q'' + J' q' = Lambda^-1 F + g_y,   Lambda^-1 = J Hbar^-1 J^T,
                                                  g_y = J' q' - J Hbar^-1 bias,

    so ``F = Lambda (v_y - g_y)`` gives ``y'' = v_y`` for the model. ``Lambda^-1`` is
    positive definite wherever ``J`` has full rank, and the zero dynamics (the motion
    with both lengths held) are those of a passive structure: undamped or damped by the
    modal damping, never unstable.

    Returns
    -------
    casadi.Function
        ``length_output(x, p) -> (y, dy, Lambda_inv, g_y, J, Jdot_dq)``.
    """
    if plant.actuation != "cylinders":
        raise ValueError("length_output needs a plant with actuation='cylinders'")
    nc = plant.n_coordinates
    xs = ca.SX.sym("x", plant.n_states)
    ps = ca.SX.sym("p", plant.n_params)
    q, dq = xs[:nc], xs[nc:]
    JT = plant.input_matrix(xs, ps)
    J = JT.T
    y = plant.cylinder_lengths(xs, ps)
    sol = block_solve(plant.mass_matrix(xs, ps), ca.horzcat(JT, plant.bias(xs, ps)))
    dy = ca.mtimes(J, dq)
    jdot_dq = ca.jtimes(dy, q, dq)
    lam_inv = ca.mtimes(J, sol[:, :2])
    g_y = jdot_dq - ca.mtimes(J, sol[:, 2])
    return ca.Function(
        "length_output",
        [xs, ps],
        [y, dy, lam_inv, g_y, J, jdot_dq],
        ["x", "p"],
        ["y", "dy", "Lambda_inv", "g_y", "J", "Jdot_dq"],
    )


def length_reference(yfn: ca.Function, ref: ReferenceSignals, p) -> ReferenceSignals:
    """The reference of the cylinder lengths: ``y_d = L(x_d)``, ``y_d' = J x_d'``,
    ``y_d'' = J x_d'' + J' x_d'`` at the reference configuration (``ref`` on the
    plant's coordinates; the paper's modal references are zero)."""
    yd, dyd, _, _, J, jdot = yfn(ca.vertcat(ref.xd, ref.dxd), p)
    return ReferenceSignals(yd, dyd, ca.mtimes(J, ref.ddxd) + jdot)


CYLINDER_OUTPUTS = ("lengths", "angles")
"""Outputs of the cylinder laws: the cylinder lengths (collocated) or the beam angles."""

INVERSIONS = ("rigid", "flexible")
"""Models the cylinder laws invert: the rigid boom (modes quasi-static) or the full model."""


def _rigid_state(x, nc: int):
    """``x`` with the modal coordinates and rates set to zero (the rigid boom's state)."""
    z = ca.SX.zeros(nc - 2)
    return ca.vertcat(x[:2], z, x[nc : nc + 2], z)


class CollocatedModel:
    """A cylinder-actuated plant seen from two outputs: ``y'' = A(x) F + g(x)``.

    The form of the collocated laws of :mod:`.backstepping` and :mod:`.nn_backstepping`:
    with it, ``F = A^-1 (v - g)`` gives ``y'' = v`` for the model inverted, and the
    paper's laws (14) and (18) apply to ``y`` with ``A^-1`` in the place of ``Hbar``.

    Parameters
    ----------
    plant : FlexibleBoom
        The nominal plant (``actuation="cylinders"``).
    output : {"lengths", "angles"}
        ``y = L(q)``, the cylinder lengths, collocated with the forces
        (:func:`length_output`); or ``y = theta``, the chord angles of the beams
        (:func:`rigid_reduction`).
    inversion : {"rigid", "flexible"}
        ``"flexible"``: ``A``, ``g`` of the full nominal model (exact input-output
        linearization: ``y'' = v`` exactly for it). ``"rigid"``: of the rigid boom,
        the nominal model with its modes and modal rates at zero, ``M theta'' + b_theta
        = B_theta F`` (the slow model of a singular-perturbation reduction: the modes
        are fast and stiff next to a 20 rad/s loop): ``A = J_theta M^-1 J_theta^T``,
        ``g = J_theta' theta' - J_theta M^-1 b_theta`` on the lengths, ``A = M^-1
        B_theta``, ``g = -M^-1 b_theta`` on the angles. The measured ``y`` is the same.

    Attributes
    ----------
    function : casadi.Function
        ``(x, p) -> (y, dy, A, g)``.
    reference_function : casadi.Function
        ``(x_d, dx_d, ddx_d, p) -> (y_d, dy_d, ddy_d)``: ``y`` along the reference
        (with the coordinates' references, the modal ones zero in the paper's case).
    """

    def __init__(self, plant, output: str = "lengths", inversion: str = "rigid") -> None:
        if plant.actuation != "cylinders":
            raise ValueError("CollocatedModel needs a plant with actuation='cylinders'")
        if output not in CYLINDER_OUTPUTS:
            raise ValueError(f"output must be one of {CYLINDER_OUTPUTS}, got {output!r}")
        if inversion not in INVERSIONS:
            raise ValueError(f"inversion must be one of {INVERSIONS}, got {inversion!r}")
        self.plant, self.output, self.inversion = plant, output, inversion
        nc = plant.n_coordinates
        xs = ca.SX.sym("x", plant.n_states)
        ps = ca.SX.sym("p", plant.n_params)
        yfn = length_output(plant)
        y, dy, lam_inv, g_y, _, _ = yfn(xs, ps)
        if output == "angles":
            y, dy = xs[:2], xs[nc : nc + 2]
        if inversion == "flexible":
            if output == "lengths":
                A, g = lam_inv, g_y
            else:
                S, c, Bs = rigid_reduction(plant, xs, ps)
                A, g = solve2(S, Bs), -solve2(S, c)
        else:
            xr = _rigid_state(xs, nc)
            M = plant.mass_matrix(xr, ps)[:2, :2]
            b = plant.bias(xr, ps)[:2]
            Bt = plant.input_matrix(xr, ps)[:2, :]
            if output == "lengths":
                _, _, _, _, J, jdot = yfn(xr, ps)
                Jt = J[:, :2]
                MiJt = solve2(M, ca.horzcat(Jt.T, b))
                A = ca.mtimes(Jt, MiJt[:, :2])
                g = jdot - ca.mtimes(Jt, MiJt[:, 2])
            else:
                A, g = solve2(M, Bt), -solve2(M, b)
        self.function = ca.Function(
            "collocated", [xs, ps], [y, dy, A, g], ["x", "p"], ["y", "dy", "A", "g"]
        )
        xd = ca.SX.sym("xd", nc)
        dxd = ca.SX.sym("dxd", nc)
        ddxd = ca.SX.sym("ddxd", nc)
        if output == "lengths":
            r = length_reference(yfn, ReferenceSignals(xd, dxd, ddxd), ps)
        else:
            r = ReferenceSignals(xd[:2], dxd[:2], ddxd[:2])
        self.reference_function = ca.Function(
            "collocated_reference", [xd, dxd, ddxd, ps], [r.xd, r.dxd, r.ddxd]
        )

    def __call__(self, x, p):
        """``(y, dy, A, g)`` at the state ``x``."""
        return self.function(x, p)

    def reference(self, ref: ReferenceSignals, p) -> ReferenceSignals:
        """The output's reference for a reference on the plant's coordinates."""
        return ReferenceSignals(*self.reference_function(ref.xd, ref.dxd, ref.ddxd, p))

    def forces(self, x, p, v):
        """``F = A^-1 (v - g)``: the inputs that give ``y'' = v`` for the model."""
        _, _, A, g = self.function(x, p)
        return solve2(A, v - g)


@dataclass(frozen=True)
class ReferenceSignals:
    """Reference ``x_d`` and its derivatives at one instant (CasADi or numeric)."""

    xd: object
    dxd: object
    ddxd: object


@dataclass(frozen=True)
class StepInfo:
    """What a sampled controller reports about one step (NMPC solves, fallbacks)."""

    success: bool = True
    solve_time_s: float = 0.0
    status: str = "ok"


@dataclass(frozen=True)
class CompiledStep:
    """A sampled controller's step as a C function, for the compiled sampled-data loop.

    The function has the signature::

        int step(void *context, double t, const double *x, const double *z,
                 double *u, double *z_next)

    It writes the input to hold over the next period and the next controller state, and
    returns 0 on success, a positive code for a step that fell back (``StepInfo.success``
    False; :attr:`status_text` names it) and a negative code for an error that ends the run.
    The caller keeps this object alive while it uses the pointers.

    Attributes
    ----------
    address : int
        Address of the C function.
    context : int
        Address passed as ``context`` (0 if unused).
    status_text : dict
        Status text of each return code.
    keepalive : tuple
        Objects (libraries, buffers) the pointers live in.
    """

    address: int
    context: int = 0
    status_text: tuple = ((0, "ok"),)
    keepalive: tuple = ()

    def status(self, code: int) -> str:
        """The status text of return code ``code``."""
        return dict(self.status_text).get(int(code), f"controller step returned {int(code)}")


class Controller:
    """Base class of all controllers.

    Subclasses set :attr:`name`, and either implement :meth:`law` (continuous, in
    CasADi) or set :attr:`sample_period` and implement :meth:`discrete_step`.
    """

    #: short name used by the CLI and in tables
    name: str = "controller"
    #: None for a continuous controller; the period in s of a natively sampled one
    sample_period: float | None = None
    #: None: the controller reads the plant state; a SensorSet: the simulator reads these
    #: sensors and passes a Measurement to discrete_step instead (module docstring)
    sensors = None
    #: whether the law tracks the reference it is handed (False: it ignores it, and a
    #: result's figures draw no reference line)
    tracks_reference: bool = True

    @property
    def reads_sensors(self) -> bool:
        """True if the simulator hands this controller measurements, not the state."""
        return self.sensors is not None and not self.sensors.is_full_state

    def run_period(self, sample_period: float | None = None) -> float | None:
        """The period a run samples this controller at, checked once for the run.

        A controller with its own :attr:`sample_period` runs at it (a given
        ``sample_period`` must be the same, :func:`same_period`); a continuous law runs
        sampled-data at the given ``sample_period``, or continuously (None).

        Raises
        ------
        ConfigurationError
            ``field="sample_period"``: another period than the controller's own, or a
            period that is not finite and > 0.
        """
        own = self.sample_period
        if sample_period is None and own is None and self.is_continuous:
            return None
        if own is not None and sample_period is not None and not same_period(sample_period, own):
            raise ConfigurationError(
                f"{type(self).__name__}.sample_period is {own:g} s but the run samples every "
                f"{sample_period:g} s; run it with its own sample_period",
                "sample_period",
                sample_period,
            )
        if sample_period is None and self.is_continuous:
            return None  # a continuous law with a period of its own runs continuously
        period = own if own is not None else sample_period
        if period is None or not (np.isfinite(period) and period > 0):
            raise ConfigurationError(
                f"sample_period must be finite and > 0, got {period!r}", "sample_period", period
            )
        return float(period)

    def initial_input(self, x0: np.ndarray):
        """The input that held the plant before the start (the first readings of a
        controller with sensors depend on it); None: zero."""
        return None

    # ------------------------------------------------------------------ state
    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the controller's own states ``z`` (empty if it has none)."""
        return ()

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """Initial controller state for plant state ``x0`` (zeros by default)."""
        return np.zeros(self.n_states)

    # ------------------------------------------------------------------ laws
    @property
    def is_continuous(self) -> bool:
        """True if the controller has a continuous law in CasADi."""
        return type(self).law is not Controller.law

    def law(self, t, x, z, ref: ReferenceSignals):
        """Continuous control law in CasADi operations.

        Parameters
        ----------
        t : casadi.SX
            Time.
        x : casadi.SX
            Measured plant state (12 for the paper's plant; ``2 (2 + 2 modes)``).
        z : casadi.SX
            Controller state.
        ref : ReferenceSignals
            Reference and its derivatives at ``t`` (6 entries, mapped to the
            coordinates by :func:`coordinate_reference`).

        Returns
        -------
        u : casadi.SX
            Generalized forces (6; ``2 + 2 modes`` with full actuation) or the two
            cylinder forces.
        dz : casadi.SX
            Controller state derivative (same size as ``z``).
        """
        raise NotImplementedError(f"{type(self).__name__} has no continuous law")

    def monitors(self, t, x, z, ref: ReferenceSignals) -> dict:
        """Extra named signals to record (CasADi expressions), e.g. the NN output."""
        return {}

    def discrete_step(self, t: float, x: np.ndarray, z: np.ndarray, reference, period: float):
        """One sampled-data step: ``(u_k, z_{k+1}, StepInfo)``.

        Parameters
        ----------
        t : float
            Sample instant.
        x : numpy.ndarray or Measurement
            Measured plant state at ``t`` (a :class:`~workbench.sensors.Measurement`
            for a controller with :attr:`sensors`).
        z : numpy.ndarray
            Controller state at ``t``.
        reference : workbench.reference.Reference
        period : float
            Sample period in s.

        The default holds the continuous law's ``u`` over the period and advances the
        controller state by forward Euler (a digital implementation of :meth:`law`).
        """
        x = np.asarray(x, dtype=float).ravel()
        u, zn = self._discrete_fn(reference, period, x.size)(t, x, z)
        return np.asarray(u).ravel(), np.asarray(zn).ravel(), StepInfo()

    def step_function(self, reference, period: float, n_x: int | None = None):
        """The sampled step ``(t, x, z) -> (u, z_next)`` as a CasADi function, or None.

        The compiled sampled-data loop (:func:`workbench.simulate`) generates C for it
        beside the plant. The default is the sampled continuous law of
        :meth:`discrete_step` for a controller that does not override that method, and
        None otherwise (then :meth:`compiled_step` or the Python loop is used).
        """
        if not self.is_continuous or type(self).discrete_step is not Controller.discrete_step:
            return None
        return self._discrete_fn(reference, period, n_x)

    def compiled_step(self, reference, period: float, n_x: int):
        """The sampled step as a C function (:class:`CompiledStep`), or None (default).

        A controller whose step is more than one CasADi function (an NMPC's iterations)
        returns its own compiled step here so that the sampled-data loop runs without a
        Python call per sample. It must give the same ``u`` and ``z_next`` as
        :meth:`discrete_step` for a measured state of ``n_x`` entries.
        """
        return None

    @property
    def nominal_boom(self):
        """The controller's nominal :class:`~workbench.model.FlexibleBoom` (or None), built
        from its ``nominal`` parameters and ``variant`` (:func:`build_nominal_boom`)."""
        return self.__dict__.get("_plant")

    @property
    def n_plant_states(self) -> int:
        """Size of the plant state the controller measures by default (its nominal
        plant's; 12 for a controller without one)."""
        plant = self.nominal_boom
        return 12 if plant is None else plant.n_states

    def _discrete_fn(self, reference, period: float, n_x: int | None = None):
        """The sampled law ``(t, x, z) -> (u, z + period dz)``, compiled once per
        reference, period and measured-state size ``n_x`` (default
        :attr:`n_plant_states`; another size is projected, :func:`project_state`)."""
        n_x = self.n_plant_states if n_x is None else int(n_x)
        cache = self.__dict__.setdefault("_discrete_cache", {})
        key = (reference, float(period), n_x)
        if key not in cache:
            if not self.is_continuous:
                raise NotImplementedError(f"{type(self).__name__} must define discrete_step")
            ts = ca.SX.sym("t")
            xs = ca.SX.sym("x", n_x)
            zs = ca.SX.sym("z", self.n_states)
            u, dz = self.law(ts, xs, zs, ReferenceSignals(*reference.signals(ts)))
            cache[key] = ca.Function("discrete_step", [ts, xs, zs], [u, zs + period * dz])
        return cache[key]

    def reset(self) -> None:
        """Forget any cached compiled functions (configuration is unchanged)."""
        self.__dict__.pop("_discrete_cache", None)
