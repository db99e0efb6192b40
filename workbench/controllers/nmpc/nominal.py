"""Nonlinear model predictive control of the boom: a real-time NMPC baseline at 100 Hz.

Not in the paper: a baseline beside its backstepping controllers. At every sample
``t_k`` the controller solves, from the measured state ``x(t_k)``, the tracking problem
over ``N`` samples of length ``Ts``::

    min  1/2 sum_{k=1..N} w_k |(x_k - x_ref,k) / x_scale|^2
       + 1/2 sum_{k=0..N-1} |(u_k - u_ref,k) / u_scale|^2
    s.t. x_{k+1} = Phi(x_k, u_k),   x_0 = x(t_k),   |u_k| <= input_limits

and applies ``u_0`` with a zero-order hold. ``u_ref`` is the nominal inverse dynamics
along the reference (eq. 5), so effort is penalized relative to the gravity-holding
input. ``Phi`` is one step of the nominal model (``FlexibleBoom.dynamics``) by the
``"exponential"`` scheme (exponential Euler with the Jacobian frozen along the
reference, which keeps the 60-300 Hz modes' true phase; implicit rules are options).
The solver is a Gauss-Newton SQP on the lifted problem, each sample one call of a C
kernel: without limits a Riccati recursion (:mod:`.kernel`), with input, rate or angle
limits a condensed QP solved by DAQP (:mod:`.constraints`); ``qp_solver`` a CasADi conic
solves it from Python instead (:mod:`.build`). ``mode`` is ``"rti"`` (default, one
iteration per sample), ``"sqp"`` or ``"ipopt"``. The controller state is the shifted
plan; a failed step applies the previous plan and reports ``StepInfo(success=False)``.

The choice of scheme (with the measured prediction errors), the solver, the weights
and the cylinder variant's numbers are in docs/design/controllers.md.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ...model.variant import PlantVariant
from ...params import BoomParams, ConfigurationError, PlatformParams
from ..base import (
    CollocatedModel,
    CompiledStep,
    Controller,
    ReferenceSignals,
    StepInfo,
    build_nominal_boom,
    coordinate_reference,
    design_pose,
    plant_modes,
    project_state,
    same_period,
)
from ..tunable import Tunable
from . import build
from . import constraints as c_constraints
from . import hydraulic as c_hydraulic
from . import kernel as c_kernel
from . import strokes as c_strokes

__all__ = [
    "NMPC",
    "NMPCSolver",
    "MODES",
    "QP_SOLVERS",
    "PREDICTIONS",
    "DEFAULT_INPUT_SCALES",
    "default_state_scales",
    "default_input_scales",
]

MODES = ("rti", "sqp", "ipopt")
"""Solution modes: real-time iteration, SQP to convergence, IPOPT to convergence."""

QP_SOLVERS = ("auto", "riccati", "daqp", "qpoases", "osqp", "qrqp", "proxqp", "kernel")
"""Solvers of the Gauss-Newton subproblem: a Riccati recursion (no input limits), a
dense QP solver of ``casadi.conic``, or ``"kernel"``: the constrained C kernel
(:mod:`.constraints`, DAQP built from its sources). ``"auto"`` picks Riccati without
limits, the constrained kernel with them (the CasADi DAQP path if it cannot be built)."""

PREDICTIONS = c_hydraulic.PREDICTIONS
"""Prediction models (``NMPC.prediction``): ``"mechanical"`` (the variant's mechanical
model) or ``"hydraulic"`` (the valve-driven boom, :mod:`~workbench.controllers.nmpc.hydraulic`)."""

ANGLE_SCALE = 1e-3
"""Default angle error scale (rad): the cost of 1 mrad equals that of one input scale."""

RATE_SCALE = 0.3
"""Default angular rate error scale (rad/s)."""


def default_state_scales(params, modes=2) -> tuple[float, ...]:
    """Default ``state_scales``: angles in rad, modal coordinates scaled by beam length.

    ``modes`` per beam (the state has ``2 (2 + 2 modes)`` entries; 12 by default), or
    for a boom of sections (``params`` a :class:`~workbench.params.BoomParams`) a tuple
    of modes per section: the same rule on every section, ``(a,) * N``, then section
    ``i``'s ``n_i`` deflections at ``d_i a``, and the same for the rates.

    The deflection of beam ``i`` costs like the tip displacement ``d_i theta`` of an
    angle error: scale ``d_i * ANGLE_SCALE`` (7.5 and 8.5 mm) for deflections and
    ``d_i * RATE_SCALE`` for their rates. Weighting the modes much harder (deflection
    scales of 1e-4 m, or modal rate scales of 0.1 m/s) makes the loop act strongly on
    the 60-300 Hz modes through a model whose modal frequencies move with the load
    (97 Hz against 72 Hz for delta21 at 0 and 200 kg), and the "paper" scenario then
    diverges. A sweep of these scales is in ``benchmarks/README.md``: every deflection
    scale of 1e-3 or 1e-2 m with rate scales of 1 or 10 m/s was stable on both
    scenarios for 10 s, whatever the angular rate scale (0.03-0.3 rad/s).
    """
    a, r = ANGLE_SCALE, RATE_SCALE
    if isinstance(modes, (tuple, list)) or isinstance(params, BoomParams):
        lengths = params.to_boom().lengths if isinstance(params, PlatformParams) else params.lengths
        per = tuple(modes) if isinstance(modes, (tuple, list)) else (int(modes),) * len(lengths)
        if len(per) != len(lengths):
            raise ValueError(
                f"default_state_scales: {len(per)} sections of modes for {len(lengths)} lengths"
            )
        q = (a,) * len(per) + tuple(
            d * a for d, n in zip(lengths, per, strict=True) for _ in range(n)
        )
        dq = (r,) * len(per) + tuple(
            d * r for d, n in zip(lengths, per, strict=True) for _ in range(n)
        )
        return q + dq
    d1, d2 = params.beam1_length, params.beam2_length
    m = int(modes)
    return (a, a) + (d1 * a,) * m + (d2 * a,) * m + (r, r) + (d1 * r,) * m + (d2 * r,) * m


def default_input_scales(
    n_inputs: int = 6, actuation: str = "full", joints: int = 2
) -> tuple[float, ...]:
    """Default ``input_scales``: 5e4 N m on the ``joints`` joint torques and 1e4 N on the
    modal forces (:data:`DEFAULT_INPUT_SCALES` for the paper's six inputs); 5e4 N on each
    cylinder force (the holding forces are up to 60 kN, the moment arms about 1 m)."""
    if actuation == "cylinders":
        return (5e4,) * n_inputs
    return (5e4,) * int(joints) + (1e4,) * (n_inputs - int(joints))


DEFAULT_INPUT_SCALES: tuple[float, ...] = (5e4, 5e4, 1e4, 1e4, 1e4, 1e4)
"""Typical joint torques (N m) and modal forces (N) of the paper's plant."""

_INF = float("inf")

_BUILD_LOCK = threading.RLock()
"""Held while a controller builds its solver: threads that share one controller build it
once (re-entrant: a multi-stage NMPC builds its branches inside its own build)."""


@dataclass(eq=False)
class NMPCSolver:
    """The built solver of an :class:`NMPC`: compiled functions, QP solver, C kernel.

    :meth:`NMPC.build` makes it on first use and the controller keeps it; the
    configuration itself holds nothing compiled.

    Attributes
    ----------
    fns : dict of casadi.Function
        The per-sample functions of :mod:`.build` (``riccati``, or ``prepare`` and
        ``expand``; ``psi`` with the exponential scheme), compiled or on CasADi's virtual
        machine. Empty when the kernel runs the samples.
    qp : casadi.Function or None
        The dense box-QP solver of the condensed subproblem; None for the Riccati step.
    qp_solver : str
        The subproblem's solver: ``"riccati"`` or a ``casadi.conic`` plugin.
    kernel : Kernel or None
        The loaded C kernel (:mod:`.kernel`), or None.
    squarings : int
        Doublings of the exponential scheme's scaling and squaring.
    balance : numpy.ndarray
        Diagonal balancing of the model's Jacobian for the exponential scheme.
    compiled : bool
        Whether the per-sample functions run as compiled C.
    scratch : numpy.ndarray or None
        A kernel context for :meth:`.Kernel.gn_step` and :meth:`.Kernel.psi`.
    setup_time_s : float
        Wall time of building (and compiling or loading) and warming up.
    """

    fns: dict
    qp: object
    qp_solver: str
    kernel: object
    squarings: int
    balance: np.ndarray
    compiled: bool
    scratch: np.ndarray | None = None
    setup_time_s: float = float("nan")

    @property
    def kernel_active(self) -> bool:
        """Whether the samples run through the C kernel."""
        return self.kernel is not None


def dense_box_qp(name: str, solver: str, n: int):
    """A ``casadi.conic`` for ``min 1/2 v' H v + g' v, lbx <= v <= ubx`` (dense ``H``, ``n``
    variables, no other constraints), with the NMPC's quiet options for ``solver``."""
    opts: dict = {"error_on_fail": False}
    if solver == "qpoases":
        opts.update(printLevel="none", sparse=False)
    elif solver == "osqp":
        opts.update(
            osqp={
                "verbose": False,
                "eps_abs": 1e-9,
                "eps_rel": 1e-9,
                "polish": True,
                "max_iter": 10000,
            }
        )
    elif solver == "qrqp":
        opts.update(print_iter=False, print_header=False)
    return ca.conic(name, solver, {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity(0, n)}, opts)


def _number(owner: str, name: str, value, integer: bool = False):
    if isinstance(value, bool):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}") from None
    if integer and (not math.isfinite(v) or v != int(v)):
        raise ValueError(f"{owner}.{name} must be an integer, got {value!r}")
    if not (math.isfinite(v) and v > 0) or (integer and v < 1):
        bound = ">= 1" if integer else "finite and > 0"
        raise ValueError(f"{owner}.{name} must be {bound}, got {value!r}")
    return int(v) if integer else v


def _vector(owner: str, name: str, value, size: int):
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be numbers, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(
            f"{owner}.{name} must be one or {size} finite positive numbers, got {value!r}"
        )
    return tuple(float(v) for v in arr)


@dataclass(frozen=True, eq=False)
class NMPC(Controller):
    """Real-time nonlinear MPC on the nominal flexible model (docs/design/controllers.md).

    Parameters
    ----------
    nominal : PlatformParams
        The controller's model of the plant (its predictions use
        ``FlexibleBoom(nominal).dynamics``). Default: Table 1 with the 200 kg load.
    horizon : int
        Number of samples ``N`` of the prediction horizon (default 20, i.e. 0.2 s).
    sample_period : float
        Sample period ``Ts`` in s, also the step of the prediction model (0.01).
    mode : {"rti", "sqp", "ipopt"}
        One Gauss-Newton iteration per sample (real-time iteration), Gauss-Newton
        SQP to convergence, or IPOPT to convergence.
    scheme : {"exponential", "midpoint", "trapezoidal", "backward-euler"}
        One-step scheme of the prediction model. Only ``"exponential"`` (the
        default) gives a stable closed loop with the flexible plant at 100 Hz (see
        docs/design/controllers.md). The implicit rules are there for comparison.
    input_limits : float or sequence of n_inputs floats or None
        Actuator limits ``|u_i| <= limit_i`` (N m, N) imposed in the optimization.
        None: unbounded with full actuation, the nominal cylinders' force limits with
        cylinders.
    state_scales : float or sequence of n_states floats or None
        State error that costs as much as one input scale (rad, m, rad/s, m/s). The
        weight of state ``i`` is ``1 / state_scales[i]**2``. None (default):
        :func:`default_state_scales` of the nominal model.
    input_scales : float or sequence of n_inputs floats or None
        Deviation from the feedforward input with unit cost (N m, N). None (default):
        :func:`default_input_scales`.
    terminal_weight : float
        Multiplier of the state cost at the end of the horizon (default 10).
    max_iterations : int
        Iteration limit of the ``"sqp"`` and ``"ipopt"`` modes and of the first
        (initializing) sample of ``"rti"`` (default 20).
    tolerance : float
        ``"sqp"``: convergence when the largest scaled input step and the largest
        scaled defect are both below it. ``"ipopt"``: IPOPT's ``tol`` (1e-6).
    qp_solver : str
        One of :data:`QP_SOLVERS`.
    compile : bool
        Generate C for the per-sample functions and compile it with gcc (cached,
        default True). False: CasADi's virtual machine (slower).
    kernel : bool
        With ``compile``, the Riccati solver and the exponential scheme: run each sample
        through the fixed-size C kernel (:mod:`.kernel`, default True). False: the
        CasADi-generated Riccati function of :mod:`.build` (the same iterate to
        round-off, slower; kept as the reference implementation).
    cache_dir : str or None
        Directory of the compiled libraries (default
        :func:`workbench.controllers.nmpc.build.default_cache_dir`).
    rate_limits : float or sequence of n_inputs floats or None
        Largest rate of change of each input (N m/s, N/s; ``inf``: none), hard, imposed
        by the constrained kernel (:mod:`.constraints`); the state then carries the
        applied input (``u_prev_*``).
    angle_limits : sequence of (lower, upper) per joint or None
        Soft bounds on the predicted joint angles (rad), with the exact penalty
        ``soft_weight``; constrained kernel only.
    stroke_limits : sequence of (lower, upper) per cylinder or None
        Pin-to-pin lengths (m) of a plant's cylinders, mapped exactly on the rigid
        geometry to joint-angle intervals and intersected with ``angle_limits``, which
        then holds the result (:mod:`.strokes`); only a cylinder whose length depends
        on one joint can be limited (``(-inf, inf)`` leaves a cylinder free).
    soft_weight : float
        Exact (L1) penalty per unit of a soft bound's violation (rad of an angle bound,
        MPa of a pressure bound; default 1e7).
    prediction : {"mechanical", "hydraulic"}
        The prediction model (:data:`PREDICTIONS`). ``"mechanical"`` (default): the
        variant's mechanical model (under hydraulic actuation
        :func:`~workbench.controllers.make_controller` puts the force-driven NMPC under
        the inner force loop). ``"hydraulic"``: a hydraulic ``variant``'s valve-driven
        boom itself (:mod:`~workbench.controllers.nmpc.hydraulic`): pressures and spools are
        states, the spool commands the inputs with ``|u| <= 1`` as hard bounds,
        ``pressure_limits`` soft bounds; the nominal NMPC only, in the constrained kernel.
    pressure_limits : (float, float) or None
        ``prediction="hydraulic"``: soft bounds ``(lower, upper)`` on the four chamber
        pressures in Pa (default :func:`.hydraulic.default_pressure_limits`: the tank
        pressure, 1 MPa under the reliefs' cracking pressure); ``(-inf, inf)``: none.
    variant : PlantVariant
        The nominal plant variant, which is also the prediction model (default the
        paper's plant, :mod:`workbench.controllers.base`). With cylinders the
        predictions have the two cylinder forces as inputs, and the feedforward
        ``u_ref`` is the rigid boom's inverse dynamics through the cylinders,
        ``B_theta^-1 (M theta_d'' + b_theta)`` at the reference (modes at zero). The
        modal references are 0 (the paper's), so
        the modes' static gravity deflection costs a little: with the default scales
        (7.5-8.5 mm) it is negligible.

    Attributes
    ----------
    solver : NMPCSolver
        The compiled functions, QP solver and C kernel, built on first use
        (:meth:`build`): constructing the configuration only validates it.
    setup_time_s : float
        Wall time of building (and compiling or loading) the solver.
    compiled : bool
        Whether the per-sample functions run as compiled C.
    kernel_active : bool
        Whether the samples run through the C kernel (:mod:`.kernel`).

    Examples
    --------
    >>> from workbench import get_scenario
    >>> sc = get_scenario("paper-exact")
    >>> nmpc = NMPC(sc.nominal)                             # doctest: +SKIP
    >>> res = wb.run_scenario(sc, nmpc, t_final=1.0)                # doctest: +SKIP
    >>> res.stats["failed_steps"], res.stats["solve_time_median_s"] < 3e-3  # doctest: +SKIP
    (0, True)
    """

    nominal: PlatformParams = field(default_factory=PlatformParams)
    horizon: int = 20
    sample_period: float = 0.01
    mode: str = "rti"
    scheme: str = "exponential"
    input_limits: float | tuple | None = None
    state_scales: float | tuple | None = None
    input_scales: float | tuple | None = None
    terminal_weight: float = 10.0
    max_iterations: int = 20
    tolerance: float = 1e-6
    qp_solver: str = "auto"
    compile: bool = True
    kernel: bool = True
    cache_dir: str | None = None
    variant: PlantVariant = field(default_factory=PlantVariant)
    rate_limits: float | tuple | None = None
    angle_limits: tuple | None = None
    soft_weight: float = 1e7
    prediction: str = "mechanical"
    pressure_limits: tuple | None = None
    stroke_limits: tuple | None = None
    name = "nmpc"
    #: tunable parameters (:mod:`.tunable`): the horizon and the weights
    TUNABLES = (
        Tunable("horizon", 5, 40, integer=True, description="prediction samples N"),
        Tunable("terminal_weight", 1.0, 100.0, log=True, description="terminal cost factor"),
        Tunable(
            "input_weight",
            0.01,
            100.0,
            log=True,
            description="factor on the input cost (input scales / sqrt(w))",
            apply=lambda v, c: {"input_scales": tuple(s / math.sqrt(v) for s in c.input_scales)},
        ),
    )

    # ------------------------------------------------------------------ configuration
    def __post_init__(self) -> None:
        own = type(self).__name__
        if not isinstance(self.nominal, (PlatformParams, BoomParams)):
            raise TypeError(
                f"{own}.nominal must be PlatformParams (or BoomParams for a boom of "
                f"sections), got {self.nominal!r}"
            )
        set_ = object.__setattr__
        set_(self, "horizon", _number(own, "horizon", self.horizon, integer=True))
        set_(self, "sample_period", _number(own, "sample_period", self.sample_period))
        if self.mode not in MODES:
            raise ValueError(f"{own}.mode must be one of {MODES}, got {self.mode!r}")
        if self.scheme not in build.SCHEMES:
            raise ValueError(f"{own}.scheme must be one of {build.SCHEMES}, got {self.scheme!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"{own}.qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}")
        plant = build_nominal_boom(own, self.nominal, self.variant)
        mechanical = plant
        hydraulic = c_hydraulic.check_prediction(self, plant)
        if hydraulic:
            plant = c_hydraulic.HydraulicPrediction(plant)
        nx, nu = plant.n_states, plant.n_inputs
        if self.input_limits is None and plant.input_limits is not None:
            set_(self, "input_limits", tuple(plant.input_limits))
        if self.input_limits is not None:
            set_(self, "input_limits", _vector(own, "input_limits", self.input_limits, nu))
        if self.state_scales is None:
            scales = default_state_scales(self.nominal, plant_modes(plant))
            if hydraulic:
                scales += c_hydraulic.default_hydraulic_state_scales()
            set_(self, "state_scales", scales)
        set_(self, "state_scales", _vector(own, "state_scales", self.state_scales, nx))
        if self.input_scales is None and hydraulic:
            set_(self, "input_scales", (c_hydraulic.SPOOL_INPUT_SCALE,) * nu)
        if self.input_scales is None:
            set_(self, "input_scales", default_input_scales(nu, plant.actuation, plant.n_joints))
        set_(self, "input_scales", _vector(own, "input_scales", self.input_scales, nu))
        c_constraints.validate_options(self, plant)
        c_strokes.apply_stroke_limits(self, mechanical)
        set_(self, "terminal_weight", _number(own, "terminal_weight", self.terminal_weight))
        set_(self, "max_iterations", _number(own, "max_iterations", self.max_iterations, True))
        set_(self, "tolerance", _number(own, "tolerance", self.tolerance))
        for flag in ("compile", "kernel"):
            value = getattr(self, flag)
            if not isinstance(value, (bool, np.bool_)):
                raise ConfigurationError(f"{own}.{flag} must be a bool, got {value!r}", flag, value)
            set_(self, flag, bool(value))
        if self.qp_solver == "riccati" and self.input_limits is not None:
            raise ValueError(
                f"{own}.qp_solver 'riccati' cannot impose input_limits; use 'auto' or 'daqp'"
            )
        if self.qp_solver not in ("auto", "riccati", "kernel") and not ca.has_conic(self.qp_solver):
            raise ValueError(f"{own}.qp_solver {self.qp_solver!r} is not available in CasADi")
        set_(self, "_plant", plant)
        rigid = (
            CollocatedModel(plant, "angles", "rigid") if plant.actuation == "cylinders" else None
        )
        set_(self, "_rigid", rigid)
        lim = np.asarray(self.input_limits) if self.input_limits is not None else np.full(nu, _INF)
        self.__dict__.update(
            _p=self.nominal.to_vector(),
            _wx=1.0 / np.asarray(self.state_scales),
            _us=np.asarray(self.input_scales),
            _lbu=-lim,
            _ubu=lim,
            _ref_cache={},
            _psi_cache=OrderedDict(),
            _runs={},
        )

    # ------------------------------------------------------------------ the solver
    def build(self) -> NMPCSolver:
        """Build the solver now (compile or load the libraries, warm up) and return it.

        Idempotent: the first call builds, later ones return the same
        :class:`NMPCSolver`. :meth:`discrete_step` and :meth:`compiled_step` call it, so
        a run builds on its first use; call it to build ahead (before timing, or to keep
        the build out of a run's first sample).
        """
        with _BUILD_LOCK:
            built = self.__dict__.get("_built")
            if built is None:
                try:
                    built = self._build()
                finally:
                    self.__dict__.pop("_built", None)  # a partial build is not kept
                self.__dict__["_built"] = built
        return built

    @property
    def solver(self) -> NMPCSolver:
        """The built solver (:meth:`build` on first use)."""
        built = self.__dict__.get("_built")
        return built if built is not None else self.build()

    @property
    def compiled(self) -> bool:
        """Whether the per-sample functions run as compiled C (builds the solver)."""
        return self.solver.compiled

    @property
    def kernel_active(self) -> bool:
        """Whether the samples run through the C kernel (builds the solver)."""
        return self.solver.kernel_active

    @property
    def setup_time_s(self) -> float:
        """Wall time of building the solver (builds it)."""
        return self.solver.setup_time_s

    def _build(self) -> NMPCSolver:
        """Build, compile (or load from the cache) and warm up the functions once."""
        t0 = time.perf_counter()
        N, npar = self.horizon, self._plant.n_params
        nx, nu = self._plant.n_states, self._plant.n_inputs
        h = self.sample_period
        solver = self.qp_solver
        constrained = c_constraints.has_constraints(self)
        if solver == "auto":
            solver = "riccati" if not constrained else "kernel"
        ckernel = None
        if solver == "kernel":
            ckernel = c_constraints.kernel_for(self)
            if ckernel is None:
                c_strokes.require_kernel(self)
                c_constraints.require_kernel(self)  # raises for what only the kernel imposes
                solver = "daqp"
        only_kernel = (self.rate_limits, self.angle_limits, self.pressure_limits)
        if solver != "kernel" and self.stroke_limits is not None:
            c_strokes.require_kernel(self)
        if solver != "kernel" and any(v is not None for v in only_kernel):
            c_constraints.require_kernel(self)

        # balancing and number of squarings of the exponential scheme, from the Jacobian
        # at the rest position of the paper (the stiffness sets the norm, not the pose)
        eq = self._plant.equilibrium(*design_pose(self._plant.n_joints))
        A, _ = self._plant.jacobians(eq.x, eq.u)
        import scipy.linalg  # setup only

        _, (bal, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
        Ab = A * bal[None, :] / bal[:, None]
        norm = float(np.max(np.sum(np.abs(Ab), axis=1))) * h
        squarings = max(0, int(math.ceil(math.log2(max(norm, 1e-300) / 0.5)))) + 1

        kernel = ckernel
        if self.kernel and self.compile and solver == "riccati" and self.scheme == "exponential":
            folder = self.cache_dir
            if folder is None:
                folder = build.default_cache_dir()
            kernel = c_kernel.load_kernel(self._plant, N, folder)
        fns = {}
        compiled = None
        if kernel is None:
            stage = build.stage_function(self._plant.dynamics, self.scheme, nx, nu, npar)
            if solver == "riccati":
                fns["riccati"] = build.riccati_function(stage, N, nx, nu, npar)
            else:
                fns["prepare"] = build.prepare_function(stage, N, nx, nu, npar)
                fns["expand"] = build.expand_function(N, nx, nu)
            if self.scheme == "exponential":
                fns["psi"] = build.psi_function(self._plant.dynamics, nx, nu, npar, squarings)
            if self.compile:
                tag = f"nmpc_{self.scheme.replace('-', '_')}_{solver}_N{N}"
                compiled = build.compile_functions(list(fns.values()), tag, self.cache_dir)
            if compiled is not None:
                fns = dict(zip(fns, compiled, strict=True))

        qp = None
        if solver not in ("riccati", "kernel"):
            qp = dense_box_qp("nmpc_qp", solver, nu * N)
        built = NMPCSolver(
            fns=fns,
            qp=qp,
            qp_solver=solver,
            kernel=kernel,
            squarings=squarings,
            balance=bal,
            compiled=compiled is not None or kernel is not None,
        )
        # the warm-up below steps through self.solver: visible from here (build() keeps
        # it only if this returns)
        self.__dict__["_built"] = built
        if kernel is not None:
            built.scratch = self._kernel_context(None)
        # warm up: the first call of a loaded library or QP solver allocates memory
        x0 = eq.x
        X = np.tile(x0[:, None], (1, N + 1))
        U = np.tile(eq.u[:, None], (1, N))
        psi = np.zeros((nx, nx * N))
        if self.scheme == "exponential":
            psi = np.tile(self._psi_block(x0, x0, eq.u), (1, N))
        self._gn_step(x0, X, U, X, U, psi)
        built.setup_time_s = time.perf_counter() - t0
        return built

    # ------------------------------------------------------------------ state
    @property
    def state_names(self) -> tuple[str, ...]:
        """``initialized`` flag, then the plan: states ``plan_x{k}_{name}`` (k = 0..N)
        and inputs ``plan_u{k}_{name}`` (k = 0..N-1), starting at the next sample."""
        names = ["initialized"]
        for k in range(self.horizon + 1):
            names += [f"plan_x{k}_{n}" for n in self._plant.state_names]
        for k in range(self.horizon):
            names += [f"plan_u{k}_{n}" for n in self._plant.input_names]
        if self.rate_limits is not None:  # the rate bound of the first input is against it
            names += [f"u_prev_{n}" for n in self._plant.input_names]
        return tuple(names)

    @property
    def n_states(self) -> int:
        nx, nu = self._plant.n_states, self._plant.n_inputs
        extra = nu if self.rate_limits is not None else 0
        return 1 + nx * (self.horizon + 1) + nu * self.horizon + extra

    def _inverse_dynamics(self, x, ddq, p):
        """Input that gives the nominal model the acceleration ``ddq`` at ``x`` (CasADi):
        ``Hbar ddq + bias`` with full actuation; the rigid boom's through the cylinders,
        ``B_theta^-1 (M ddtheta + b_theta)`` (modes at zero), with cylinders."""
        if self._rigid is None:
            return ca.mtimes(self._plant.mass_matrix(x, p), ddq) + self._plant.bias(x, p)
        return self._rigid.forces(x, p, ddq[: self._plant.n_joints])

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """An uninitialized plan: ``x0`` held, with the nominal holding input.

        The first :meth:`discrete_step` iterates from it to convergence.
        """
        x0 = self._measured(x0)
        nc = self._plant.n_coordinates
        if self.prediction == "hydraulic":  # the spools' positions hold the boom
            u_hold = x0[list(self._plant.spool_index)].copy()
        else:
            rest = x0.copy()
            rest[nc:] = 0.0
            ddq = ca.DM.zeros(nc)
            u_hold = np.asarray(self._inverse_dynamics(ca.DM(rest), ddq, ca.DM(self._p)))
            u_hold = u_hold.ravel()
        X = np.tile(x0[:, None], (1, self.horizon + 1))
        U = np.tile(u_hold[:, None], (1, self.horizon))
        z = self._pack(X, U, initialized=False)
        if self.rate_limits is not None:
            z = np.concatenate([z, np.clip(u_hold, self._lbu, self._ubu)])
        return z

    def _measured(self, x) -> np.ndarray:
        """A measured plant state in the prediction model's coordinates
        (:func:`.base.project_state`; the first states of a hydraulic boom)."""
        x = np.asarray(x, dtype=float).ravel()
        if self.prediction == "hydraulic":
            return self._plant.measured(x)
        return project_state(x, plant_modes(self._plant))

    @staticmethod
    def _pack(X, U, initialized: bool) -> np.ndarray:
        flag = [1.0 if initialized else 0.0]
        return np.concatenate([flag, X.ravel(order="F"), U.ravel(order="F")])

    def _unpack(self, z):
        N = self.horizon
        nx, nu = self._plant.n_states, self._plant.n_inputs
        z = np.asarray(z, dtype=float).ravel()
        n_plan = NMPC.n_states.fget(self)
        if z.shape != (n_plan,):
            raise ValueError(f"NMPC state must have {n_plan} entries, got {z.shape}")
        nX = nx * (N + 1)
        X = z[1 : 1 + nX].reshape((nx, N + 1), order="F")
        U = z[1 + nX : 1 + nX + nu * N].reshape((nu, N), order="F")
        return bool(z[0] > 0.5), X, U

    @staticmethod
    def _shift(X, U):
        """The plan one sample later: drop the first node, repeat the last."""
        return (
            np.concatenate([X[:, 1:], X[:, -1:]], axis=1),
            np.concatenate([U[:, 1:], U[:, -1:]], axis=1),
        )

    # ------------------------------------------------------------------ reference
    def _reference_fn(self, reference):
        """``ref(t) -> (Xref[nx x N+1], Uref[nu x N])`` for a reference, cached."""
        cache = self.__dict__["_ref_cache"]
        fn = cache.get(reference)
        if fn is None:
            N, h = self.horizon, self.sample_period
            t = ca.SX.sym("t")
            p = ca.DM(self._p)
            cols_x, cols_u = [], []
            modes = plant_modes(self._plant)

            def signals(tk):
                r = coordinate_reference(ReferenceSignals(*reference.signals(tk)), modes)
                return r.xd, r.dxd, r.ddxd

            hydraulic = self.prediction == "hydraulic"
            for k in range(N + 1):
                xd, dxd, ddxd = signals(t + k * h)
                if hydraulic:  # the quasi-steady valve states along the reference
                    xh, _ = self._plant.reference_columns(xd, dxd, ddxd, p)
                    cols_x.append(ca.vertcat(xd, dxd, xh))
                    continue
                cols_x.append(ca.vertcat(xd, dxd))
            for k in range(N):
                # feedforward of the held input: inverse dynamics at mid-sample
                xd, dxd, ddxd = signals(t + (k + 0.5) * h)
                if hydraulic:
                    cols_u.append(self._plant.reference_columns(xd, dxd, ddxd, p)[1])
                    continue
                cols_u.append(self._inverse_dynamics(ca.vertcat(xd, dxd), ddxd, p))
            fn = ca.Function("nmpc_reference", [t], [ca.horzcat(*cols_x), ca.horzcat(*cols_u)])
            cache[reference] = fn
        return fn

    def _psi(self, reference, t: float, Xref, Uref):
        """``Psi_k`` of the exponential scheme over the horizon, memoized by node time."""
        N, h = self.horizon, self.sample_period
        if self.scheme != "exponential":
            nx = self._plant.n_states
            return np.zeros((nx, nx * N))
        cache = self.__dict__["_psi_cache"]
        blocks = []
        for k in range(N):
            key = (reference, round((t + k * h) / h, 6))
            P = cache.get(key)
            if P is None:
                P = self._psi_block(Xref[:, k], Xref[:, k + 1], Uref[:, k])
                cache[key] = P
                if len(cache) > 4 * N:
                    cache.popitem(last=False)
            blocks.append(P)
        return np.hstack(blocks)

    def _psi_block(self, xa, xb, u) -> np.ndarray:
        """``Psi`` of one step (:func:`.build.psi_function`): the kernel's, or the
        CasADi function's."""
        built = self.solver
        if built.kernel is not None:
            return built.kernel.psi(built.scratch, xa, xb, u)
        fn = built.fns["psi"]
        return np.asarray(fn(xa, xb, u, self._p, self.sample_period, built.balance))

    # ------------------------------------------------------------------ C kernel
    def _kernel_context(self, ref_lib):
        """A new kernel context with this controller's weights and settings."""
        built = self.solver
        return built.kernel.context(
            self._p,
            self._wx,
            self.terminal_weight,
            self._us,
            self.sample_period,
            built.balance,
            self.tolerance,
            self.max_iterations,
            self.mode == "sqp",
            built.squarings,
            ref_lib,
        )

    def _reference_library(self, reference):
        """The compiled reference function of ``reference`` (:func:`.kernel.load_reference`),
        or None."""
        libs = self.__dict__.setdefault("_ref_libs", {})
        if reference not in libs:
            folder = self.cache_dir
            if folder is None:
                folder = build.default_cache_dir()
            libs[reference] = c_kernel.load_reference(self._reference_fn(reference), folder)
        return libs[reference]

    def _kernel_usable(self) -> bool:
        built = self.solver
        return built.kernel is not None and built.qp is None and self.mode in ("rti", "sqp")

    def _kernel_run(self, reference):
        """The per-reference context and buffers of :meth:`discrete_step`, or None."""
        runs = self.__dict__["_runs"]
        run = runs.get(reference)
        if run is None and reference not in runs:
            lib = self._reference_library(reference)
            run = None if lib is None else _KernelRun(self, lib)
            runs[reference] = run
        return run

    def compiled_step(self, reference, period: float, n_x: int):
        """The sample as one C function (:class:`~workbench.controllers.base.CompiledStep`).

        ``nmpc_step`` of :mod:`.kernel` with a new context of its own (its ``Psi``
        memo starts empty): the same numbers as :meth:`discrete_step`, which calls it.
        None for the IPOPT mode, input limits (the DAQP path), a scheme other than the
        exponential one, a measured state of another size than the model's, a subclass
        with its own step, ``kernel=False`` or when nothing can be compiled. Return codes
        (:data:`.kernel.STATUS_OK` ...): 0 ``"ok"``, 1 and 2 the two fallbacks, with
        the status texts of :meth:`discrete_step`.

        Builds the solver (:meth:`build`) in any case: the simulator asks for the step
        while it sets up a run, so the build counts in the run's build time, not in its
        first sample.

        Raises
        ------
        ValueError
            ``period`` is not :attr:`sample_period`.
        """
        self._check_period(period)
        self.build()
        if type(self).discrete_step is not NMPC.discrete_step or not self._kernel_usable():
            return None
        # the kernel reads the first n_states entries of x: a hydraulic boom's state
        # (its quadratures last) as it is
        sizes = (self._plant.n_states, getattr(self._plant, "n_full_states", -1))
        if int(n_x) not in sizes[: 2 if self.prediction == "hydraulic" else 1]:
            return None
        if self._emergency_stop() is not None:  # the valve drivers' stop: in Python
            return None
        lib = self._reference_library(reference)
        if lib is None:
            return None
        ctx = self._kernel_context(lib)
        return CompiledStep(
            address=self.solver.kernel.step_address,
            context=ctx.ctypes.data,
            status_text=self._status_text(),
            keepalive=(self.solver.kernel, lib, ctx),
        )

    def _status_text(self) -> tuple:
        fallback = "fallback to the shifted previous plan: "
        return (
            (c_kernel.STATUS_OK, "ok"),
            (
                c_kernel.STATUS_NOT_CONVERGED,
                f"{fallback}not converged in {self.max_iterations} iterations",
            ),
            (c_kernel.STATUS_NON_FINITE, f"{fallback}riccati failed: non-finite step"),
        ) + tuple(
            (code, f"{fallback}{text}")
            for code, text in getattr(self.solver.kernel, "extra_status", ())
        )

    # ------------------------------------------------------------------ one iteration
    def _step_args(self, x0, X, U, Xref, Uref, psi, lbu=None, ubu=None) -> tuple:
        """Arguments of the ``prepare`` and ``riccati`` functions (:data:`.build.INPUT_NAMES`).

        ``lbu, ubu`` default to the configured limits; a subclass that solves in shifted
        inputs (:mod:`.offset_free`) passes its own.
        """
        return (
            x0,
            X,
            U,
            Xref,
            Uref,
            self._p,
            self.sample_period,
            self._wx,
            self.terminal_weight,
            self._us,
            self._lbu if lbu is None else lbu,
            self._ubu if ubu is None else ubu,
            psi,
        )

    def _gn_step(self, x0, X, U, Xref, Uref, psi, lbu=None, ubu=None):
        """One Gauss-Newton iteration: ``(X_new, U_new, step, defect, ok, status)``."""
        args = self._step_args(x0, X, U, Xref, Uref, psi, lbu, ubu)
        lbu, ubu = args[10], args[11]
        built = self.solver
        fns, qp, kernel = built.fns, built.qp, built.kernel
        if qp is None and kernel is not None:
            if getattr(kernel, "constrained", False):
                out = kernel.gn_step(built.scratch, x0, X, U, Xref, Uref, psi, lbu, ubu)
            else:
                out = kernel.gn_step(built.scratch, x0, X, U, Xref, Uref, psi)
            Xn, Un, step, defect, code = out
            if code:
                texts = dict(self._status_text())
                return X, U, _INF, defect, False, texts[code].split(": ", 1)[1]
            return Xn, Un, step, defect, True, "ok"
        if qp is None:
            Xn, Un, step, defect = fns["riccati"](*args)
            Xn, Un = np.asarray(Xn), np.asarray(Un)
            step, defect = float(step), float(defect)
            if not (math.isfinite(step) and np.all(np.isfinite(Un)) and np.all(np.isfinite(Xn))):
                return X, U, _INF, defect, False, "riccati failed: non-finite step"
            return Xn, Un, step, defect, True, "ok"
        H, g, lbv, ubv, Phi, Gam, c, defect = fns["prepare"](*args)
        sol = qp(h=H, g=g, lbx=lbv, ubx=ubv)
        st = qp.stats()
        dv = sol["x"]
        dvn = np.asarray(dv).ravel()
        if not st.get("success", False):
            status = st.get("return_status", st.get("unified_return_status", "unknown"))
            return X, U, _INF, float(defect), False, f"qp failed: {built.qp_solver} {status}"
        if not np.all(np.isfinite(dvn)):
            return X, U, _INF, float(defect), False, "qp failed: non-finite step"
        Xn, Un = fns["expand"](x0, X, U, Phi, Gam, c, dv, self._us)
        # a QP solver's tolerance may leave the bounds violated by rounding: clip
        Un = np.clip(np.asarray(Un), lbu[:, None], ubu[:, None])
        return np.asarray(Xn), Un, float(np.max(np.abs(dvn))), float(defect), True, "ok"

    def _iterate(self, x0, X, U, Xref, Uref, psi, initialized, step=None):
        """The solve of one sample: one real-time iteration, or SQP to convergence.

        ``step(x0, X, U)`` is the Gauss-Newton iteration (default :meth:`_gn_step` on
        this reference); returns ``(X_new, U_new, ok, status)``.
        """
        if step is None:

            def step(x0, X, U):
                return self._gn_step(x0, X, U, Xref, Uref, psi)

        rti = self.mode == "rti" and initialized
        n_iter = 1 if rti else self.max_iterations
        Xn, Un, ok, status = X, U, False, f"not converged in {n_iter} iterations"
        for it in range(n_iter):
            Xn, Un, dv, defect, qp_ok, qp_status = step(x0, Xn, Un)
            if not qp_ok:
                status = qp_status
                break
            if rti:
                ok, status = True, "ok (real-time iteration)"
                break
            if dv <= self.tolerance and defect <= self.tolerance:
                ok, status = True, f"converged in {it + 1} iterations"
                break
        return Xn, Un, ok, status

    def _check_period(self, period) -> None:
        if not same_period(period, self.sample_period):
            raise ValueError(
                f"{type(self).__name__}.sample_period is {self.sample_period:g} s but the "
                f"simulation samples every {period:g} s; run it with its own sample_period"
            )

    # ------------------------------------------------------------------ the step
    def discrete_step(self, t, x, z, reference, period):
        """One sample: solve (or iterate) the NMPC problem.

        Parameters
        ----------
        t : float
            Sample instant.
        x : numpy.ndarray
            Measured plant state (``n_states`` of the nominal plant, or of a plant with
            another number of modes: projected, :func:`.base.project_state`).
        z : numpy.ndarray
            Controller state (plan and flag, :attr:`state_names`).
        reference : workbench.reference.Reference
        period : float
            Must equal :attr:`sample_period` (the prediction model's step).

        Returns
        -------
        u : numpy.ndarray
            Input to hold until the next sample (``n_inputs``).
        z_next : numpy.ndarray
            The new plan, shifted to start at the next sample.
        info : StepInfo
            ``success`` False on a fallback; ``solve_time_s`` is the wall time of the
            step (reference, linearization, solve, shift), excluding one-off builds.
        """
        self._check_period(period)
        self.build()  # on the first sample: not part of its solve time
        stop = self._emergency_stop()
        if stop is not None and float(t) >= stop:
            # the valve drivers have lost power: the spools are commanded to centre and
            # nothing is solved (the plan is kept, shifted)
            start = time.perf_counter()
            initialized, X, U = self._unpack(z)
            z_next = np.zeros(NMPC.n_states.fget(self))  # u_prev (rate limits): zero
            plan = self._pack(*self._shift(X, U), initialized)
            z_next[: plan.size] = plan
            elapsed = time.perf_counter() - start
            info = StepInfo(success=True, solve_time_s=elapsed, status="emergency stop")
            return np.zeros(self._plant.n_inputs), z_next, info
        if self._kernel_usable():
            run = self._kernel_run(reference)
            if run is not None:
                return run(t, x, z)
        ref_fn = self._reference_fn(reference)
        if self.mode == "ipopt" and "_ipopt" not in self.__dict__:
            self.__dict__["_ipopt"] = self._build_ipopt()
        start = time.perf_counter()
        t = float(t)
        x0 = self._measured(x)
        initialized, X, U = self._unpack(z)
        Xr, Ur = ref_fn(t)
        Xref, Uref = np.asarray(Xr), np.asarray(Ur)
        psi = self._psi(reference, t, Xref, Uref)
        if self.mode == "ipopt":
            Xn, Un, ok, status = self._solve_ipopt(x0, X, U, Xref, Uref, psi)
        else:
            Xn, Un, ok, status = self._iterate(x0, X, U, Xref, Uref, psi, initialized)
        if ok:
            u = Un[:, 0].copy()
            z_next = self._pack(*self._shift(Xn, Un), initialized=True)
        else:
            # fallback: the previous plan, shifted (its first input is the one planned
            # for this sample); an uninitialized plan holds the nominal holding input
            u = U[:, 0].copy()
            z_next = self._pack(*self._shift(X, U), initialized=initialized)
            status = f"fallback to the shifted previous plan: {status}"
        elapsed = time.perf_counter() - start
        return u, z_next, StepInfo(success=ok, solve_time_s=elapsed, status=status)

    @property
    def soft_state_bounds(self) -> tuple:
        """Soft bounds on predicted states other than the joint angles, ``(index, lower,
        upper)`` in the prediction state's units: the chamber pressures (MPa) with
        ``prediction="hydraulic"``; empty otherwise (:func:`.constraints.bounds_of`)."""
        if self.prediction != "hydraulic" or not np.any(np.isfinite(self.pressure_limits)):
            return ()  # (-inf, inf): no rows
        lo, hi = (v / c_hydraulic.PRESSURE_SCALE for v in self.pressure_limits)
        return tuple((i, lo, hi) for i in self._plant.pressure_index)

    def _emergency_stop(self):
        """The time of the valve drivers' emergency stop (hydraulic prediction), or None."""
        if self.prediction != "hydraulic":
            return None
        return self._plant.hydraulics.emergency_stop

    # ------------------------------------------------------------------ IPOPT mode
    def _solve_ipopt(self, x0, X, U, Xref, Uref, psi):
        solver = self.__dict__["_ipopt"]
        N = self.horizon
        nx, nu = self._plant.n_states, self._plant.n_inputs
        nX = nx * (N + 1)
        w0 = np.concatenate([X.ravel(order="F"), U.ravel(order="F")])
        w0[:nx] = x0
        lbw = np.full(w0.size, -_INF)
        ubw = np.full(w0.size, _INF)
        lbw[nX:] = np.tile(self._lbu, N)
        ubw[nX:] = np.tile(self._ubu, N)
        par = np.concatenate(
            [x0, Xref.ravel(order="F"), Uref.ravel(order="F"), psi.ravel(order="F")]
        )
        sol = solver(x0=w0, p=par, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        st = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        Xn = w[:nX].reshape((nx, N + 1), order="F")
        Un = w[nX:].reshape((nu, N), order="F")
        ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(w)))
        return Xn, Un, ok, f"ipopt: {st.get('return_status', 'unknown')}"

    def _build_ipopt(self):
        """The same discretized NLP for IPOPT, in scaled variables."""
        N, h = self.horizon, self.sample_period
        nx, nu = self._plant.n_states, self._plant.n_inputs
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        x0 = ca.SX.sym("x0", nx)
        Xref = ca.SX.sym("Xref", nx, N + 1)
        Uref = ca.SX.sym("Uref", nu, N)
        Psi = ca.SX.sym("Psi", nx, nx * N)
        p = ca.DM(self._p)
        wx = ca.DM(self._wx)
        us = ca.DM(self._us)
        J = 0
        g = [(X[:, 0] - x0) * wx]
        for k in range(N):
            res = build.step_residual(
                self._plant.dynamics,
                self.scheme,
                X[:, k],
                X[:, k + 1],
                U[:, k],
                p,
                h,
                Psi[:, nx * k : nx * (k + 1)],
            )
            g.append(res * wx)  # defects in the cost's units: balanced constraints
            wk = self.terminal_weight if k == N - 1 else 1.0
            J += 0.5 * wk * ca.sumsqr(wx * (X[:, k + 1] - Xref[:, k + 1]))
            J += 0.5 * ca.sumsqr((U[:, k] - Uref[:, k]) / us)
        nlp = {
            "x": ca.vertcat(ca.vec(X), ca.vec(U)),
            "f": J,
            "g": ca.vertcat(*g),
            "p": ca.vertcat(x0, ca.vec(Xref), ca.vec(Uref), ca.vec(Psi)),
        }
        scale_x = np.concatenate([np.tile(self.state_scales, N + 1), np.tile(self._us, N)])
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(self.max_iterations),
            "ipopt.tol": float(self.tolerance),
            "ipopt.warm_start_init_point": "yes",
            "ipopt.nlp_scaling_method": "none",
            "error_on_fail": False,
        }
        # solve in scaled variables w = scale * w~ so that IPOPT sees O(1) numbers
        ws = ca.SX.sym("ws", nlp["x"].numel())
        sub = ca.Function("sub", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
        f_s, g_s = sub(ws * ca.DM(scale_x), nlp["p"])
        raw = ca.nlpsol("nmpc_ipopt", "ipopt", {"x": ws, "p": nlp["p"], "f": f_s, "g": g_s}, opts)
        return _ScaledNLP(raw, scale_x)

    def reset(self) -> None:
        """Forget the cached reference functions, ``Psi_k`` and the IPOPT solver."""
        super().reset()
        self.__dict__["_ref_cache"] = {}
        self.__dict__["_psi_cache"] = OrderedDict()
        self.__dict__["_runs"] = {}
        self.__dict__.pop("_ref_libs", None)
        self.__dict__.pop("_ipopt", None)


class _KernelRun:
    """:meth:`NMPC.discrete_step` through the kernel: one context and preallocated
    buffers per reference; a call copies ``x`` and ``z`` in, calls ``nmpc_step`` once and
    copies ``u`` and ``z_next`` out."""

    def __init__(self, nmpc: NMPC, ref_lib):
        plant = nmpc._plant
        self.nmpc = nmpc
        self.ref_lib = ref_lib
        self.ctx = nmpc._kernel_context(ref_lib)
        self.measured = nmpc._measured
        self.nz = NMPC.n_states.fget(nmpc)
        self.x = np.zeros(plant.n_states)
        self.z = np.zeros(self.nz)
        self.u = np.zeros(plant.n_inputs)
        self.zn = np.zeros(self.nz)
        self.kernel = nmpc.solver.kernel
        self.fn = self.kernel._step
        self.addr = [a.ctypes.data for a in (self.ctx, self.x, self.z, self.u, self.zn)]
        self.rti = nmpc.mode == "rti"
        self.texts = dict(nmpc._status_text())

    def __call__(self, t, x, z):
        start = time.perf_counter()
        x0 = self.measured(x)
        z = np.asarray(z, dtype=float).ravel()
        if z.shape != (self.nz,):
            raise ValueError(f"NMPC state must have {self.nz} entries, got {z.shape}")
        self.x[:] = x0
        self.z[:] = z
        ctx, xa, za, ua, zna = self.addr
        code = self.fn(ctx, float(t), xa, za, ua, zna)
        u = self.u.copy()
        z_next = self.zn.copy()
        if code == c_kernel.STATUS_OK:
            if self.rti and z[0] > 0.5:
                status = "ok (real-time iteration)"
            else:
                status = f"converged in {self.kernel.iterations(self.ctx)} iterations"
        else:
            status = self.texts[code]
        elapsed = time.perf_counter() - start
        return u, z_next, StepInfo(success=code == 0, solve_time_s=elapsed, status=status)


class _ScaledNLP:
    """IPOPT on ``w = scale * w~``: the call and stats of an ``nlpsol`` in ``w``."""

    def __init__(self, solver, scale):
        self.solver = solver
        self.scale = np.asarray(scale, dtype=float)

    def __call__(self, x0, p, lbx, ubx, lbg, ubg):
        s = self.scale
        sol = self.solver(x0=x0 / s, p=p, lbx=lbx / s, ubx=ubx / s, lbg=lbg, ubg=ubg)
        return {"x": np.asarray(sol["x"]).ravel() * s}

    def stats(self):
        return self.solver.stats()
