"""Simulation of the boom, open loop or in closed loop with a controller.

:func:`simulate` assembles the ODE and integrates it on an output time grid with the method
of :class:`SolverOptions` (:mod:`workbench.integrators`). A continuous controller's law
(CasADi) joins the plant in one closed-loop ODE over ``[x; z]``; a sampled controller is
stepped once per period with a zero-order hold while the plant is integrated in between,
the whole loop in C where the controller's step compiles (``compiled_loop``). A controller
with sensors (``controller.sensors``, output feedback) is handed a
:class:`~workbench.sensors.Measurement` at each sample instead of the state: the
simulator reads the sensors on the plant, ``h(x, u_prev, p)`` with the run's true
parameters at that instant (after a ``param_change`` the new ones) and the set's seeded
noise, bias and quantization, and records the readings (signal ``"measurement"``); where
the estimator and the inner law have C steps this too runs in the compiled loop
(:mod:`workbench.estimators.cstep`), with the same readings and estimates.
:class:`ProcessNoise` adds seeded random accelerations to the true plant at each sample
(a plant no model captures exactly, for testing a filter's consistency). The
run's outputs are evaluated by one compiled call. :func:`simulate_batch` runs many true
parameter sets of one configuration from one build. An integrator failure or a diverging
state never raises out of :func:`simulate`: the result says so, with the time reached and
the trajectory up to there.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .controllers.base import CompiledStep, Controller, ReferenceSignals
from .estimators.cstep import ESTIMATOR_FAILED, INPUT_NOT_FINITE
from .integrators import OdeProblem, SolverOptions, make_integrator, pointwise, steps
from .integrators.dopri import DopriIntegrator, SampledResult
from .io import check_memory
from .model.boom import FlexibleBoom, _check_vector
from .model.operating_point import PAPER_JOINTS
from .model.saturation import saturate
from .params import BoomParams, ConfigurationError, PlatformParams
from .reference import PaperReference, Reference
from .result import SimResult, Status

__all__ = ["simulate", "simulate_batch", "SolverOptions", "ProcessNoise"]


def _time_grid(t) -> np.ndarray:
    t = np.asarray(t, dtype=float).ravel()
    if t.size < 2:
        raise ValueError(f"t must hold at least two output times, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t must be finite")
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise ValueError(
            f"t must be strictly increasing, got t[{k}]={t[k]} >= t[{k + 1}]={t[k + 1]}"
        )
    return t


def _input_expression(u, t_sym, n_inputs: int):
    """Open-loop input as a CasADi expression of time."""
    if u is None:
        return ca.DM.zeros(n_inputs)
    if callable(u):
        expr = ca.reshape(ca.vertcat(u(t_sym)), -1, 1)
        if expr.shape != (n_inputs, 1):
            raise ValueError(f"u(t) must return {n_inputs} values, got shape {expr.shape}")
        return expr
    return ca.DM(_check_vector("u", u, n_inputs))


def _has_bool_or_str(value) -> bool:
    if isinstance(value, (bool, np.bool_, str, bytes)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool_or_str(v) for v in value)
    return False


def _check_real(name: str, value) -> None:
    """Reject what NumPy would quietly turn into numbers: booleans, complex, strings."""
    arr = None if _has_bool_or_str(value) else np.asarray(value)
    if arr is None or arr.dtype.kind not in "iuf":
        shown = repr(value)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        raise ConfigurationError(
            f"{name} must be real numbers (not booleans, complex numbers or strings), got {shown}",
            name,
            value,
        )


def _check_scalar(name: str, value) -> float:
    _check_real(name, value)
    if np.ndim(value) != 0:
        raise ConfigurationError(f"{name} must be one number, got {value!r}", name, value)
    return float(value)


def _check_limits(limits, n: int):
    if limits is None:
        return None
    _check_real("input_limits", limits)
    lim = np.asarray(limits, dtype=float)
    if lim.ndim == 0:
        lim = np.full(n, float(lim))
    if lim.shape != (n,) or not np.all(lim > 0):
        raise ValueError(f"input_limits must be {n} positive values (or one), got {limits!r}")
    return lim


_ROW_BYTES = 32
"""Bytes per output time and stored column a run takes at its peak (float64 arrays, held
about four times over as they are integrated, checked and packed into the result)."""


def simulate(
    plant: FlexibleBoom,
    controller: Controller | None = None,
    *,
    t=None,
    t_final: float = 10.0,
    dt: float = 0.01,
    x0=None,
    u=None,
    reference: Reference | None = None,
    params: PlatformParams | None = None,
    solver: SolverOptions | None = None,
    sample_period: float | None = None,
    input_limits=None,
    disturbance: Callable | None = None,
    measurement_noise: Callable | None = None,
    param_change: tuple | None = None,
    compiled_loop: bool | None = None,
    process_noise: ProcessNoise | None = None,
) -> SimResult:
    """Simulate the boom open loop or in closed loop.

    Parameters
    ----------
    plant : FlexibleBoom
        The plant (its parameters are the truth unless ``params`` is given).
    controller : Controller, optional
        None for open loop.
    t : array_like, optional
        Output time grid (strictly increasing). Default ``arange(0, t_final + dt/2, dt)``.
    t_final, dt : float
        Used when ``t`` is not given.
    x0 : array_like (12,), optional
        Initial plant state. Default: the paper's (Table 1: theta1 = 2 pi/3,
        theta2 = 0, dtheta2 = 1 rad/s, everything else 0).
    u : array_like (6,) or callable, optional
        Open-loop input: a constant vector, or ``u(t)`` returning 6 CasADi-compatible
        expressions of the symbolic time. Ignored in closed loop. Default zero.
    reference : Reference, optional
        Reference for the controller (default: :class:`PaperReference`).
    params : PlatformParams, optional
        True plant parameters (default ``plant.params``).
    solver : SolverOptions, optional
    sample_period : float, optional
        Run a continuous controller sampled-data with this period (zero-order hold).
        A natively sampled controller uses its own ``sample_period``.
    input_limits : float or array_like (6,), optional
        Actuator saturation ``|u_i| <= limit_i`` applied to the controller's output.
    disturbance : callable, optional
        ``disturbance(t, x, p)`` returning the generalized forces (CasADi expressions of
        the time, the true state and the plant parameters) added to the plant input, for
        example a wind force on the platform mapped through the platform Jacobian.
    measurement_noise : callable, optional
        ``measurement_noise(t)`` returning one value per state, added to the state the controller
        measures (CasADi expressions of time; for example seeded band-limited noise); for
        a controller with sensors, to the state its sensors read.
    param_change : (float, PlatformParams), optional
        The plant's parameters switch to the given ones at the given time (a payload
        change in mid-motion).
    process_noise : ProcessNoise, optional
        Seeded random accelerations on every coordinate of the true plant, added at each
        sample of a sampled loop (:class:`ProcessNoise`; the Python loop runs). Default
        None: the plant is deterministic.
    compiled_loop : bool or None
        Sampled-data runs only. None (default): the whole loop (controller step,
        zero-order hold, integration between samples) runs in C when the integrator is
        DOPRI5 or RODAS3, the controller's step compiles (:meth:`Controller.step_function` or
        :meth:`Controller.compiled_step`), there is no measurement noise and no process
        noise; a controller with sensors (output feedback) runs in C when its estimator
        has a C step and its inner controller's step compiles (the sensors' readings with
        a pre-generated seeded noise table, the estimator's update and prediction and the
        inner step as one C step per sample, :mod:`workbench.estimators.cstep`; not the
        UKF). Otherwise the controller is called from Python once
        per sample. False: always the Python
        loop. True: the compiled loop or a ``ConfigurationError`` saying why not. Both
        loops give the same result (``stats["compiled_loop"]`` tells which ran).

    Returns
    -------
    SimResult
    """
    spec = _run_spec(
        plant, controller, t, t_final, dt, x0, u, reference, params, solver, sample_period,
        input_limits, disturbance, measurement_noise, param_change, process_noise,
    )  # fmt: skip
    return _dispatch(plant, controller, spec, spec.p_true, compiled_loop)


@dataclass(frozen=True)
class ProcessNoise:
    """Random accelerations on the true plant: what a model never captures.

    At each sample ``k`` of a sampled loop the plant's state jumps by ``w_k ~ N(0, Q)``,
    ``Q`` the discrete white-acceleration covariance of one period
    (:func:`workbench.estimators.process_noise`: ``sigma^2 [[T^3/3, T^2/2], [T^2/2, T]]``
    per coordinate, ``accel_std[0]`` on the beam angles, ``accel_std[1]`` on the modal
    coordinates), drawn from ``numpy.random.default_rng([seed, k, 1])`` (a resumed run
    draws the same; a stream apart from the sensors' ``[seed, k]``).

    Parameters
    ----------
    accel_std : (float, float)
        rad/s^2/sqrt(Hz) on the angles, m/s^2/sqrt(Hz) on the modal coordinates (>= 0).
    seed : int
    """

    accel_std: tuple = (0.05, 0.02)
    seed: int = 0

    def __post_init__(self) -> None:
        v = np.asarray(self.accel_std, dtype=float)
        if v.shape != (2,) or not np.all(np.isfinite(v) & (v >= 0)):
            raise ConfigurationError(
                f"ProcessNoise.accel_std must be 2 finite numbers >= 0, got {self.accel_std!r}",
                "process_noise",
                self.accel_std,
            )
        if not isinstance(self.seed, int | np.integer) or isinstance(self.seed, bool):
            raise ConfigurationError(
                f"ProcessNoise.seed must be an integer, got {self.seed!r}", "seed", self.seed
            )
        object.__setattr__(self, "accel_std", tuple(float(a) for a in v))

    def factor(self, n_coordinates: int, n_states: int, period: float) -> np.ndarray:
        """``L`` (``n_states`` square) with ``L L^T = Q`` of one period on the coordinates
        and their rates (block Cholesky per coordinate); zero on any other state (the
        pressures of a hydraulic plant)."""
        from .estimators.base import process_noise

        nc = n_coordinates
        sig = np.r_[np.full(2, self.accel_std[0]), np.full(nc - 2, self.accel_std[1])]
        Q = process_noise(nc, sig, period)
        L = np.zeros((n_states, n_states))
        for i in range(nc):  # each (coordinate, rate) block is [[T^3/3, T^2/2], [T^2/2, T]]
            j = [i, nc + i]
            if sig[i] > 0:
                L[np.ix_(j, j)] = np.linalg.cholesky(Q[np.ix_(j, j)])
        return L

    def sample(self, L: np.ndarray, k: int) -> np.ndarray:
        """The jump of sample ``k`` (``L`` from :meth:`factor`)."""
        rng = np.random.default_rng([int(self.seed), int(k), 1])
        return L @ rng.standard_normal(L.shape[1])


@dataclass(frozen=True)
class _RunSpec:
    """The validated arguments of one run (shared by the samples of a batch): what every
    stage below :func:`simulate` reads, passed as this one object.

    ``p_true`` is the first sample's parameters; the stages take the true parameters of
    the run they integrate as their own argument. ``period`` is None for a continuous
    loop, else the sampled law's period.
    """

    tgrid: np.ndarray
    x0: np.ndarray
    u: object
    reference: Reference
    p_true: np.ndarray
    solver: SolverOptions
    limits: object
    extras: object
    period: float | None


def _run_spec(
    plant, controller, t, t_final, dt, x0, u, reference, params, solver, sample_period,
    input_limits, disturbance, measurement_noise, param_change, process_noise=None,
) -> _RunSpec:  # fmt: skip
    """Check every argument of :func:`simulate` and normalize it."""
    if not isinstance(plant, FlexibleBoom):
        raise TypeError(f"plant must be a FlexibleBoom, got {type(plant).__name__}")
    if controller is not None and not isinstance(controller, Controller):
        raise TypeError(f"controller must be a Controller, got {type(controller).__name__}")
    for name, value, kind in (
        ("reference", reference, Reference),
        ("solver", solver, SolverOptions),
        ("params", params, PlatformParams),
    ):
        if name == "params" and isinstance(value, BoomParams):
            continue  # a boom of sections' (its size is checked by param_vector)
        if value is not None and not isinstance(value, kind):
            raise TypeError(
                f"{name} must be a {kind.__name__} (or None), got {type(value).__name__}"
            )
    solver = solver or SolverOptions()
    if t is None:
        t_final, dt = _check_scalar("t_final", t_final), _check_scalar("dt", dt)
        if not (np.isfinite(t_final) and t_final > 0):
            raise ConfigurationError(f"t_final must be finite and > 0, got {t_final!r}", "t_final")
        if not (np.isfinite(dt) and 0 < dt <= t_final):
            raise ConfigurationError(f"dt must be in (0, t_final], got {dt!r}", "dt")
        n_times = round(t_final / dt) + 1.0
        # the output arrays (states, inputs, platform, reference) of every output time
        check_memory(
            "t_final/dt",
            f"{t_final:g}/{dt:g}",
            n_times * _ROW_BYTES * (plant.n_states + plant.n_inputs + 16),
            f"output arrays of {n_times:.3g} times",
        )
        n = int(n_times) - 1
        t = np.linspace(0.0, n * dt, n + 1)
    else:
        _check_real("t", t)
    if x0 is not None:
        _check_real("x0", x0)
    if u is not None and not callable(u):
        _check_real("u", u)
    if sample_period is not None:
        sample_period = _check_scalar("sample_period", sample_period)
    tgrid = _time_grid(t)
    if x0 is None:
        x0 = np.zeros(plant.n_states)
        x0[0], x0[plant.n_coordinates + 1] = PAPER_JOINTS[0], 1.0
    x0 = _check_vector("x0", x0, plant.n_states)
    p_true = plant.param_vector(params)
    limits = _check_limits(input_limits, plant.n_inputs)
    reference = reference or PaperReference()

    if param_change is not None:
        t_c, new_params = param_change
        if not isinstance(new_params, (PlatformParams, BoomParams)) or not np.isfinite(t_c):
            raise ValueError(
                f"param_change must be (finite time, PlatformParams), got {param_change!r}"
            )
    if process_noise is not None and not isinstance(process_noise, ProcessNoise):
        raise ConfigurationError(
            f"process_noise must be a ProcessNoise (or None), got {process_noise!r}",
            "process_noise",
            process_noise,
        )
    extras = _Extras(disturbance, measurement_noise, param_change, process_noise)
    if controller is not None and controller.reads_sensors and controller.is_continuous:
        raise ConfigurationError(
            f"{controller.name}: a controller with sensors must be sampled (it is handed "
            "measurements, not the state), but it has a continuous law",
            "controller",
            controller,
        )
    period = None if controller is None else controller.run_period(sample_period)
    if process_noise is not None and period is None:
        raise ConfigurationError(
            "process_noise is added at the samples of a sampled loop; this run is continuous "
            "(give sample_period or a sampled controller)",
            "process_noise",
            process_noise,
        )
    return _RunSpec(tgrid, x0, u, reference, p_true, solver, limits, extras, period)


def _dispatch(plant, controller, spec: _RunSpec, p_true, compiled_loop):
    if spec.period is not None:
        return _simulate_sampled(plant, controller, spec, p_true, compiled_loop)
    return _simulate_continuous(plant, controller, spec, p_true)


_DEFAULTS = {
    "t": None,
    "t_final": 10.0,
    "dt": 0.01,
    "x0": None,
    "u": None,
    "reference": None,
    "solver": None,
    "sample_period": None,
    "input_limits": None,
    "disturbance": None,
    "measurement_noise": None,
    "param_change": None,
    "process_noise": None,
}


def simulate_batch(
    plant: FlexibleBoom,
    controller: Controller | None = None,
    *,
    params,
    compiled_loop: bool | None = None,
    **kwargs,
) -> list[SimResult]:
    """Simulate one configuration for several sets of true plant parameters.

    Result ``i`` is what ``simulate(plant, controller, params=params[i], **kwargs)``
    gives (the same arrays, status and message; only the timings differ): the closed
    loop is built once and all samples are integrated by one compiled call (DOPRI5; the
    sampled-data loops of all samples in C where :func:`simulate` would run one in C).
    Otherwise the samples run one after the other.

    Parameters
    ----------
    plant, controller, compiled_loop
        As in :func:`simulate`.
    params : sequence of PlatformParams
        True plant parameters, one per sample (at least one).
    **kwargs
        Any other argument of :func:`simulate`, shared by all samples.

    Returns
    -------
    list of SimResult
        One per sample, in order. ``wall_time_s`` is the sample's share of the batch.
    """
    if isinstance(params, (PlatformParams, str)) or not hasattr(params, "__len__"):
        raise ConfigurationError(
            f"params must be a sequence of PlatformParams, got {type(params).__name__}", "params"
        )
    params = list(params)
    if not params:
        raise ConfigurationError("params must hold at least one PlatformParams, got none", "params")
    for i, prm in enumerate(params):
        if not isinstance(prm, (PlatformParams, BoomParams)):
            raise ConfigurationError(
                f"params[{i}] must be PlatformParams, got {type(prm).__name__}", "params"
            )
    unknown = sorted(set(kwargs) - set(_DEFAULTS))
    if unknown:
        raise TypeError(f"simulate_batch got unexpected keyword arguments {unknown}")
    args = {n: kwargs.get(n, v) for n, v in _DEFAULTS.items()}
    spec = _run_spec(plant, controller, params=params[0], **args)
    p_all = [plant.param_vector(prm) for prm in params]
    if spec.period is None and controller is not None:
        return _continuous_batch(plant, controller, spec, p_all)
    if spec.period is not None:
        return _sampled_batch(plant, controller, spec, p_all, compiled_loop)
    return [_dispatch(plant, controller, spec, p, compiled_loop) for p in p_all]


# ---------------------------------------------------------------------- continuous
_BUILD_CACHE: dict = {}
_BUILD_CACHE_SIZE = 32


def _build_key(*parts):
    """A key for the cache of built closed loops, or None if a part is unhashable.

    The key holds the objects themselves: frozen dataclasses (references, solver options,
    gusts, noise) compare by value, controllers and callables by identity, and holding
    them keeps their identity from being reused while the entry lives.
    """
    key = tuple(parts)
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _continuous_params(spec: _RunSpec, p_true) -> np.ndarray:
    """The closed loop's ODE parameters of a run: ``[p_true; t0; extras]``."""
    return np.concatenate([p_true, [spec.tgrid[0]], spec.extras.param_values(p_true)])


def _simulate_continuous(plant, controller, spec: _RunSpec, p_true):
    build_start = time.perf_counter()
    built, w0 = _continuous_setup(plant, controller, spec)
    pnum = _continuous_params(spec, p_true)
    build_time = time.perf_counter() - build_start
    wall_start = time.perf_counter()
    run = built[0].integrate(w0, pnum)
    wall = time.perf_counter() - wall_start
    return _continuous_result(plant, controller, built, spec, run, pnum, p_true, wall, build_time)


def _continuous_batch(plant, controller, spec: _RunSpec, p_all):
    """:func:`simulate_batch` of a continuous closed loop: one DOPRI5 call for all samples."""
    build_start = time.perf_counter()
    built, w0 = _continuous_setup(plant, controller, spec)
    P = np.array([_continuous_params(spec, p) for p in p_all])
    build_time = time.perf_counter() - build_start
    integrator = built[0]
    wall_start = time.perf_counter()
    if isinstance(integrator, DopriIntegrator):
        runs = integrator.integrate_batch(np.tile(w0, (len(p_all), 1)), P)
    else:
        runs = [integrator.integrate(w0, pn) for pn in P]
    wall = (time.perf_counter() - wall_start) / len(p_all)
    return [
        _continuous_result(plant, controller, built, spec, run, pn, p, wall, build_time)
        for run, pn, p in zip(runs, P, p_all, strict=True)
    ]


def _continuous_setup(plant, controller, spec: _RunSpec):
    """The built closed loop (cached) and the initial state ``[x0; z0]``."""
    s = spec
    nz = controller.n_states if controller is not None else 0
    rel = s.tgrid - s.tgrid[0]
    key = None
    if controller is not None and not callable(s.u):
        key = _build_key(
            plant.variant,
            controller,
            s.reference,
            s.solver,
            None if s.limits is None else tuple(s.limits),
            s.extras.key(),
            rel.tobytes(),
        )
    cached = _BUILD_CACHE.get(key) if key is not None else None
    if cached is None:
        built = _build_continuous(plant, controller, spec)
        if key is not None:
            if len(_BUILD_CACHE) >= _BUILD_CACHE_SIZE:
                _BUILD_CACHE.pop(next(iter(_BUILD_CACHE)))
            _BUILD_CACHE[key] = built
    else:
        built = cached
    if controller is None:
        z0 = np.zeros(0)
    else:
        z0 = np.asarray(controller.initial_state(s.x0), dtype=float).ravel()
        if z0.shape != (nz,):
            raise ValueError(f"{controller.name}: initial_state must have {nz} entries")
    return built, np.concatenate([s.x0, z0])


def _continuous_result(plant, controller, built, spec: _RunSpec, run, pnum, p_true, wall,
                       build_time):  # fmt: skip
    """Pack one integration of the continuous closed loop as a SimResult."""
    integrator, out_fn, out_names, points = built
    nx = plant.n_states
    tgrid = spec.tgrid
    rel = tgrid - tgrid[0]
    W, status, message = _check_divergence(
        run.x.T, tgrid, Status(run.status.value), run.message, spec.solver.divergence_bound
    )
    n_ok = W.shape[1]
    tg = tgrid[:n_ok]
    if points is not None:
        vals = points(rel[:n_ok], W.T, pnum)
        outs = dict(zip(out_names + ["reference_platform"], vals, strict=False))
    else:
        outs = out_fn(
            np.concatenate([rel[:n_ok], np.zeros(len(tgrid) - n_ok)]).reshape(1, -1),
            np.hstack([W, np.zeros((W.shape[0], len(tgrid) - n_ok))]),
            pnum,
        )
        if not isinstance(outs, (list, tuple)):
            outs = [outs]
        outs = {name: np.asarray(o)[:, :n_ok].T for name, o in zip(out_names, outs, strict=True)}
    return _make_result(
        plant=plant,
        controller=controller,
        t=tg,
        x=W[:nx].T,
        z=W[nx:].T,
        outputs=outs,
        status=status,
        message=message,
        wall_time_s=wall,
        build_time_s=build_time,
        stats=run.stats,
        integrator=integrator.name,
        p_true=p_true,
    )


def _build_continuous(plant, controller, spec: _RunSpec):
    """Build the closed-loop ODE, its integrator and the output function."""
    rel = spec.tgrid - spec.tgrid[0]
    u, reference, solver, limits, extras = (
        spec.u, spec.reference, spec.solver, spec.limits, spec.extras
    )  # fmt: skip
    nx = plant.n_states
    nz = controller.n_states if controller is not None else 0
    xs = ca.SX.sym("x", nx)
    zs = ca.SX.sym("z", nz)
    ts = ca.SX.sym("t")
    ps = ca.SX.sym("p", plant.n_params)
    t_off = ca.SX.sym("t_off")
    pe = ca.SX.sym("p_extra", extras.n_params(plant.n_params))
    tt = ts + t_off
    p_plant = extras.plant_params(tt, ps, pe)
    monitors: dict = {}
    if controller is None:
        u_expr = _input_expression(u, tt, plant.n_inputs)
        dz = ca.SX.zeros(0)
        ref_expr = None
    else:
        ref = ReferenceSignals(*reference.signals(tt))
        x_meas = extras.measured(tt, xs)
        u_ctrl, dz = controller.law(tt, x_meas, zs, ref)
        u_expr = saturate(ca.reshape(u_ctrl, -1, 1), limits)
        monitors = controller.monitors(tt, x_meas, zs, ref)
        ref_expr = ref.xd
    dx = _plant_ode(plant, xs, u_expr, p_plant, extras.disturbance_forces(tt, xs, p_plant, plant))
    w = ca.vertcat(xs, zs)
    pw = ca.vertcat(ps, t_off, pe)
    problem = OdeProblem(
        ts, w, pw, ca.vertcat(dx, dz), name="closed_loop", time_offset_index=plant.n_params
    )
    integrator = make_integrator(problem, solver, rel)
    out_list = [u_expr, plant.platform(xs, p_plant)]
    out_names = ["u", "platform"]
    if ref_expr is not None:
        out_list.append(ref_expr)
        out_names.append("reference")
    for k, v in monitors.items():
        out_list.append(ca.reshape(v, -1, 1))
        out_names.append(k)
    out_fn = ca.Function("outputs", [ts, w, pw], out_list).map(len(rel))
    points = None
    if solver.compiled:
        extra = []
        if ref_expr is not None:
            extra.append(plant.platform(_reference_state(plant, ref_expr), ps))
        points = pointwise.compile_pointwise(
            ca.Function("outputs", [ts, w, pw], out_list + extra), "closed_loop"
        )
    return integrator, out_fn, out_names, points


def _reference_state(plant, ref_xd):
    """The plant state of the reference coordinates (rates and missing modes zero), as in
    :func:`_make_result`'s reference platform."""
    nref = min(int(ref_xd.numel()), plant.n_coordinates)
    return ca.vertcat(ref_xd[:nref], ca.SX.zeros(plant.n_states - nref))


@dataclass(frozen=True)
class _Extras:
    """Disturbances, measurement noise and a parameter change, as ODE terms."""

    disturbance: Callable | None = None
    measurement_noise: Callable | None = None
    param_change: tuple | None = None  # (t_change, PlatformParams)
    process_noise: ProcessNoise | None = None  # jumps of the Python loop, not in the ODE

    def key(self):
        # the change time and parameters are numeric inputs of the built ODE: only whether
        # there is a change shapes it
        key = (self.disturbance, self.measurement_noise, self.param_change is not None)
        return key if self.process_noise is None else (*key, self.process_noise)

    def n_params(self, n_plant: int) -> int:
        return 0 if self.param_change is None else n_plant + 1

    def param_values(self, p_true) -> np.ndarray:
        if self.param_change is None:
            return np.zeros(0)
        t_c, new = self.param_change
        return np.concatenate([new.to_vector(), [float(t_c)]])

    def plant_params(self, t, ps, pe):
        if self.param_change is None:
            return ps
        n = ps.numel()
        return ca.if_else(t >= pe[n], pe[:n], ps)

    def measured(self, t, x):
        if self.measurement_noise is None:
            return x
        return x + ca.reshape(ca.vertcat(self.measurement_noise(t)), -1, 1)

    def disturbance_forces(self, t, x, p, plant):
        """Generalized forces of the disturbance (one per coordinate), or None."""
        if self.disturbance is None:
            return None
        q = ca.reshape(ca.vertcat(self.disturbance(t, x, p)), -1, 1)
        if q.shape[0] != plant.n_coordinates:
            raise ValueError(
                f"disturbance(t, x, p) must return {plant.n_coordinates} generalized forces, "
                f"got {q.shape[0]}"
            )
        return q


def _plant_ode(plant, x, u, p, q_dist):
    """``dx/dt`` of the plant with input ``u`` and generalized disturbance forces."""
    if q_dist is None:
        return plant.dynamics(x, u, p)
    if plant.actuation == "full":  # Q = u: the disturbance adds to the input
        return plant.dynamics(x, u + q_dist, p)
    dx = plant.dynamics(x, u, p)
    nc = plant.n_coordinates
    return dx + ca.vertcat(ca.DM.zeros(nc), ca.solve(plant.mass_matrix(x, p), q_dist))


def _check_divergence(W, tgrid, status, message, bound):
    bad = ~np.all(np.isfinite(W) & (np.abs(W) <= bound), axis=0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        W = W[:, :k]
        t_last = tgrid[k - 1] if k > 0 else tgrid[0]
        status = Status.DIVERGED
        message = (
            f"state left the divergence bound {bound:g} (or became non-finite) at "
            f"t = {tgrid[k]:g} s; data kept up to t = {t_last:g} s"
        )
    return W, status, message


def _chamber_problem(plant, t, x, p_true) -> str | None:
    """Where a hydraulic run's chamber volumes stop being positive, or None."""
    from .model.hydraulics import chamber_volume_problem

    X = np.asarray(x, dtype=float).reshape(len(t), -1)
    lengths = np.asarray(plant.cylinder_lengths.map(len(t))(X.T, p_true)).T
    return chamber_volume_problem(plant.hydraulics, lengths, t)


def _make_result(
    *,
    plant,
    controller,
    t,
    x,
    z,
    outputs,
    status,
    message,
    wall_time_s,
    build_time_s,
    stats,
    integrator,
    p_true,
) -> SimResult:
    """Pack a run into a :class:`SimResult`.

    ``t``, ``x``, ``z`` are the output times reached and the plant and controller states
    there; ``outputs`` maps ``"u"``, ``"platform"``, optionally ``"reference"``, and the
    controller's monitors to arrays with one row per output time. A hydraulic run whose
    piston leaves its cylinder (a chamber volume not positive: the pressures it computed
    are not physical) has status ``failed`` with the time and cylinder in its message.
    """
    if getattr(plant, "hydraulics", None) is not None and status is Status.OK and len(t):
        problem = _chamber_problem(plant, t, x, p_true)
        if problem is not None:
            status, message = Status.FAILED, problem
    nz = z.shape[1] if z.ndim == 2 else 0
    ref = outputs.get("reference")
    ref_platform = outputs.get("reference_platform")
    if ref is not None and ref_platform is None:
        xr = np.zeros((ref.shape[0], plant.n_states))
        nref = min(ref.shape[1], plant.n_coordinates)
        xr[:, :nref] = ref[:, :nref]
        ref_platform = plant.platform_position(xr, p_true) if len(xr) else np.zeros((0, 2))
    fixed = ("u", "platform", "reference", "reference_platform")
    signals = {k: v for k, v in outputs.items() if k not in fixed}
    t_reached = float(t[-1]) if len(t) else float("nan")
    return SimResult(
        t=t,
        x=x,
        u=outputs["u"],
        z=z if nz else np.zeros((len(t), 0)),
        platform=outputs["platform"],
        state_names=plant.state_names,
        input_names=plant.input_names,
        controller_state_names=controller.state_names if controller is not None else (),
        reference=ref,
        reference_platform=ref_platform,
        reference_tracked=ref is not None
        and controller is not None
        and controller.tracks_reference,
        signals=signals,
        status=status,
        message=message,
        t_reached=t_reached,
        wall_time_s=wall_time_s,
        build_time_s=build_time_s,
        stats=stats,
        controller=controller.name if controller is not None else "open-loop",
        integrator=integrator,
        params=dict(zip(plant.param_names, map(float, p_true), strict=True)),
    )


# ---------------------------------------------------------------------- sampled-data
def _simulate_sampled(plant, controller, spec: _RunSpec, p_true, compiled_loop=None):
    build_start = time.perf_counter()
    setup = _sampled_setup(plant, controller, spec, compiled_loop)
    build_time = time.perf_counter() - build_start
    return _sampled_run(plant, controller, setup, spec, p_true, build_time)


def _sampled_batch(plant, controller, spec: _RunSpec, p_all, compiled_loop):
    """:func:`simulate_batch` of a sampled loop: built once, each sample's loop one C call."""
    build_start = time.perf_counter()
    setup = _sampled_setup(plant, controller, spec, compiled_loop)
    build_time = time.perf_counter() - build_start
    return [_sampled_run(plant, controller, setup, spec, p, build_time) for p in p_all]


@dataclass(frozen=True)
class _SampledSetup:
    """What a sampled run builds from its :class:`_RunSpec` but ``x0`` and the true
    parameters (cached; shared by the runs of a batch)."""

    integrator: object
    noise_fn: object
    mon_fn: object
    mon_names: list
    idx_out: np.ndarray
    n_samples: int
    native: object
    points: object = None
    measurement: object = None  # the sensors' compiled h(x, u, p), or None
    process_factor: object = None  # L of the process noise's jumps (ProcessNoise.factor)
    measured: object = None  # the compiled measured step (_MeasuredBuild), or None


@dataclass(frozen=True)
class _LoopRun:
    """What a sampled loop (:func:`_python_loop`, :func:`_run_native`) returns: the
    plant and controller states of every sample reached (``X``, ``Z``), the inputs
    applied (``U``, one row per step taken), the step solve times, the status and its
    message, the loop's statistics, and the sensors' readings (``Y``, one row per row of
    ``X``; None without sensors)."""

    X: np.ndarray
    Z: np.ndarray
    U: np.ndarray
    solve_times: object
    status: Status
    message: str
    stats: dict
    Y: np.ndarray | None = None


_SAMPLED_CACHE: dict = {}


def _sampled_setup(plant, controller, spec: _RunSpec, compiled_loop):
    """Everything of a sampled run that does not depend on ``x0`` and the true parameters."""
    tgrid, reference, solver, period, limits, extras = (
        spec.tgrid, spec.reference, spec.solver, spec.period, spec.limits, spec.extras
    )  # fmt: skip
    nx, nu = plant.n_states, plant.n_inputs
    ratio = (tgrid - tgrid[0]) / period
    if np.any(np.abs(ratio - np.round(ratio)) > 1e-6):
        raise ValueError(
            f"with sample_period={period:g} every output time must be a sample instant "
            f"(t - t[0] a multiple of the period)"
        )
    key = _build_key(
        plant.variant, controller, reference, solver, period,
        None if limits is None else tuple(limits), extras.key(), (tgrid - tgrid[0]).tobytes(),
        compiled_loop,
    )  # fmt: skip
    cached = _SAMPLED_CACHE.get(key) if key is not None else None
    if cached is not None:
        return cached
    idx_out = np.round(ratio).astype(int)
    n_samples = int(idx_out[-1])
    xs = ca.SX.sym("x", nx)
    ts = ca.SX.sym("t")
    ps = ca.SX.sym("p", plant.n_params)
    us = ca.SX.sym("u", nu)
    t_off = ca.SX.sym("t_off")
    pe = ca.SX.sym("p_extra", extras.n_params(plant.n_params))
    p_plant = extras.plant_params(ts + t_off, ps, pe)
    ode = _plant_ode(
        plant, xs, us, p_plant, extras.disturbance_forces(ts + t_off, xs, p_plant, plant)
    )
    pz = ca.vertcat(ps, t_off, us, pe)
    problem = OdeProblem(ts, xs, pz, ode, name="plant_zoh", time_offset_index=plant.n_params)
    integrator = make_integrator(problem, solver, [0.0, period])
    noise_fn = None
    if extras.measurement_noise is not None:
        tn = ca.SX.sym("t")
        noise_fn = ca.Function(
            "noise", [tn], [ca.reshape(ca.vertcat(extras.measurement_noise(tn)), -1, 1)]
        )
    ts2, zs2 = ca.SX.sym("t"), ca.SX.sym("z", controller.n_states)
    ref_sig = ReferenceSignals(*reference.signals(ts2))
    mons = controller.monitors(ts2, xs, zs2, ref_sig) if controller.is_continuous else {}
    mon_names = list(mons)
    mon_fn = ca.Function(
        "monitors",
        [ts2, xs, zs2],
        [ca.vec(ca.vertcat(ref_sig.xd))] + [ca.reshape(v, -1, 1) for v in mons.values()],
    )
    measurement = None
    if controller.reads_sensors:
        measurement = controller.sensors.compiled_measurement(plant)
        if tgrid[0] < 0:
            raise ConfigurationError(
                f"t[0] must be >= 0 with sensors (sample k = t / period draws the noise of "
                f"sample k), got {tgrid[0]!r}",
                "t",
                tgrid[0],
            )
    native = measured = None
    if compiled_loop is not False:
        why = None
        if not isinstance(integrator, DopriIntegrator):
            why = f"the integrator is {integrator.name!r}, not a compiled DOPRI5 or RODAS3"
        elif extras.process_noise is not None:
            why = "the process noise is added by the Python loop only"
        elif measurement is not None:
            if noise_fn is not None:
                why = "measurement noise on the state beside sensors is added by the Python loop"
            elif n_samples > 0:
                measured, why = _measured_build(plant, controller, reference, period)
        elif n_samples > 0:
            native = _native_step(controller, reference, period, nx, noise_fn)
            if native is None:
                why = f"the step of {controller.name!r} does not compile"
                if noise_fn is not None:
                    why += " with measurement noise"
        if why is not None and compiled_loop:
            raise ConfigurationError(f"compiled_loop=True is not possible: {why}", "compiled_loop")
    points = None
    if solver.compiled:
        outs = [plant.platform(xs, ps), ca.vec(ca.vertcat(ref_sig.xd))]
        outs += [ca.reshape(v, -1, 1) for v in mons.values()]
        outs.append(plant.platform(_reference_state(plant, outs[1]), ps))
        fn = ca.Function("sampled_outputs", [ts2, ca.vertcat(xs, zs2), ps], outs)
        points = pointwise.compile_pointwise(fn, "sampled")
    process_factor = None
    if extras.process_noise is not None:
        process_factor = extras.process_noise.factor(plant.n_coordinates, nx, period)
    setup = _SampledSetup(
        integrator, noise_fn, mon_fn, mon_names, idx_out, n_samples, native, points,
        measurement, process_factor, measured,
    )  # fmt: skip
    if key is not None:
        if len(_SAMPLED_CACHE) >= _BUILD_CACHE_SIZE:
            _SAMPLED_CACHE.pop(next(iter(_SAMPLED_CACHE)))
        _SAMPLED_CACHE[key] = setup
    return setup


def _sampled_run(plant, controller, setup: _SampledSetup, spec: _RunSpec, p_true, build_time):
    """One sampled run of ``spec`` with the true parameters ``p_true``."""
    s = setup
    z = np.asarray(controller.initial_state(spec.x0), dtype=float).ravel()
    wall_start = time.perf_counter()
    native = s.native
    if s.measured is not None:
        run = _run_measured(setup, controller, spec, z, p_true)
        wall = time.perf_counter() - wall_start
        return _sampled_result(plant, controller, setup, spec, run, p_true, wall, build_time)
    if native is not None and s.n_samples > 0:
        # a fresh step (its own workspace and memo) for every run, so that runs in
        # several threads never share one; the setup's step proved that it compiles
        fresh = _native_step(controller, spec.reference, spec.period, plant.n_states, s.noise_fn)
        native = fresh if fresh is not None else native
    if native is not None:
        run = _run_native(setup, native, controller, spec, z, p_true)
    else:
        run = _python_loop(setup, controller, spec, z, p_true)
    wall = time.perf_counter() - wall_start
    return _sampled_result(plant, controller, setup, spec, run, p_true, wall, build_time)


_STEP_CACHE: dict = {}


def _native_step(controller, reference, period: float, nx: int, noise_fn=None):
    """The controller's step as C (a :class:`CompiledStep`), or None: the Python loop.

    With measurement noise only a CasADi step function compiles: the noise is composed
    into it, ``step(t, x + noise(t), z)``, as the Python loop adds it.
    """
    if noise_fn is None:
        step = controller.compiled_step(reference, period, nx)
        if step is not None:
            return step
    fn = controller.step_function(reference, period, nx)
    if fn is None:
        return None
    base = fn
    if noise_fn is not None:
        ts, xs, zs = ca.SX.sym("t"), ca.SX.sym("x", nx), ca.SX.sym("z", controller.n_states)
        fn = ca.Function("noisy_step", [ts, xs, zs], base(ts, xs + noise_fn(ts), zs))
    key = (id(base), id(noise_fn))
    entry = _STEP_CACHE.get(key)
    if entry is None or entry[0] is not base or entry[1] is not noise_fn:
        native = steps.compile_step(fn, f"{controller.name.replace('-', '_')}")
        if len(_STEP_CACHE) >= _BUILD_CACHE_SIZE:
            _STEP_CACHE.pop(next(iter(_STEP_CACHE)))
        entry = _STEP_CACHE[key] = (base, noise_fn, native)
    native = entry[2]
    if native is None:
        return None
    ctx = native.new_context()
    return CompiledStep(native.address, ctx.address, keepalive=(native, ctx))


@dataclass(frozen=True)
class _MeasuredBuild:
    """The compiled measured step of an output-feedback controller (:mod:`.estimators.cstep`):
    the step's library, the estimator's matrices, the layout and C functions ``wb_of_new``
    takes (and the libraries they live in), how the inner controller's step is built."""

    library: object
    estimator: object
    layout: np.ndarray
    functions: tuple
    keepalive: tuple
    inner_period: float
    nx_nominal: int


_MEASURED_CACHE: dict = {}


def _measured_build(plant, controller, reference, period):
    """``(build, None)``: the sensors, the estimator and the inner controller's step as one
    C step of the compiled loop; ``(None, why)`` where that is not possible."""
    from .controllers.output_feedback import OutputFeedback
    from .estimators import cstep
    from .integrators.cache import load_library

    if not isinstance(controller, OutputFeedback):
        return None, f"{controller.name!r} reads sensors, which only the Python loop evaluates"
    why = cstep.unsupported(controller.bound)
    if why is not None:
        return None, f"the estimator {controller.estimator.name!r} has no C step: {why}"
    inner = controller.inner
    inner_period = inner.sample_period or period
    nxn = controller.nominal_boom.n_states
    if plant.n_inputs != controller.nominal_boom.n_inputs:
        return None, "the plant and the controller's model have different inputs"
    key = _build_key(plant.variant, controller, reference, float(period))
    build = _MEASURED_CACHE.get(key) if key is not None else None
    if build is not None:  # its inner step compiled when it was built
        return build, None
    if _native_step(inner, reference, inner_period, nxn) is None:
        return None, f"the step of {inner.name!r} does not compile"
    lib = load_library(cstep.measured_step_source(), "measured_step", cstep.MeasuredStepLibrary)
    if lib is None:
        return None, "the measured step does not compile (no C compiler)"
    pattern_of, patterns = cstep.channel_patterns(controller.sensors)
    est = cstep.estimator_c_step(controller.bound, patterns, with_source=False)
    h = controller.sensors.measurement_function(plant)
    try:  # the libraries of the Python path's functions: the same machine code
        functions, keepalive = cstep.step_libraries(controller.bound, h, patterns)
    except OSError as err:
        return None, str(err)
    layout = cstep.step_layout(
        est, pattern_of, nu=plant.n_inputs, ny=controller.sensors.n_outputs,
        nz_inner=inner.n_states, hold=controller.hold,
    )  # fmt: skip
    build = _MeasuredBuild(lib, est, layout, tuple(functions), keepalive, inner_period, nxn)
    if key is not None:
        if len(_MEASURED_CACHE) >= _BUILD_CACHE_SIZE:
            _MEASURED_CACHE.pop(next(iter(_MEASURED_CACHE)))
        _MEASURED_CACHE[key] = build
    return build, None


def _run_measured(setup: _SampledSetup, controller, spec: _RunSpec, z0, p_true) -> _LoopRun:
    """The output-feedback loop in C (:func:`_measured_build`): the same arrays, readings,
    statuses and messages as :func:`_python_loop`."""
    from .estimators import cstep

    m = setup.measured
    sensors, period, n = controller.sensors, spec.period, setup.n_samples
    k0 = int(round(spec.tgrid[0] / period))
    p_extra = spec.extras.param_values(p_true)
    nt = p_true.size
    limits = spec.limits
    u_prev = _initial_input(controller, spec.x0, setup.integrator.problem, p_true, p_extra, limits)
    # a fresh inner step (its own workspace) for every run, as for the full-state loop
    inner = _native_step(controller.inner, spec.reference, m.inner_period, m.nx_nominal)
    arrays = {
        "p_true": p_true,
        "p_new": p_extra[:nt] if p_extra.size else p_true,
        "noise": sensors.noise_table(k0, n),
        "bias": sensors.bias,
        "quantum": sensors.quantum,
        "M": cstep.packed_matrices(m.estimator),
        "Q": np.asarray(m.estimator.Q).ravel(order="F"),
        "p_nom": m.estimator.p,
        "lim": None if limits is None else np.asarray(limits, dtype=float),
        "u_prev": u_prev,
        "Y": np.zeros((n, sensors.n_outputs)),
    }
    t_change = float(p_extra[nt]) if p_extra.size else float("inf")
    scal = [t_change, float(p_extra.size > 0), n, k0]
    ctx = m.library.new_context(m.layout, m.functions, arrays, inner, scal)
    step = CompiledStep(
        m.library.address, ctx.address, inner.status_text, keepalive=(m, ctx, inner)
    )
    run = _run_native(setup, step, controller, spec, z0, p_true, measured=ctx)
    Y = list(ctx.Y[: len(run.X)])
    if len(Y) < len(run.X):  # the readings of the last state reached
        k = len(run.X) - 1
        tk = spec.tgrid[0] + k * period
        u_last = run.U[-1] if len(run.U) else u_prev
        obs = _read(sensors, setup.measurement, run.X[-1], u_last, tk, k0 + k, p_true, p_extra,
                    limits)  # fmt: skip
        Y.append(obs.y)
    return dataclasses.replace(run, Y=np.array(Y).reshape(len(run.X), -1))


def _run_native(
    setup: _SampledSetup, native, controller, spec: _RunSpec, z0, p_true, measured=None
) -> _LoopRun:
    """The sampled loop in C: the same arrays, statuses and messages as :func:`_python_loop`.

    ``measured``: the context of an output-feedback step (:func:`_run_measured`), whose
    failure codes end the run as the Python loop ends it (a diverged estimate or a
    non-finite input)."""
    integrator, solver, period = setup.integrator, spec.solver, spec.period
    t0 = spec.tgrid[0]
    p_extra = spec.extras.param_values(p_true)
    nu = integrator.problem.n_params - p_true.size - 1 - p_extra.size
    pz = np.concatenate([p_true, [0.0], np.zeros(nu), p_extra])
    r = integrator.lib.run_sampled(
        pz, p_true.size, nu, t0, period, setup.n_samples, spec.x0, z0, native.address,
        native.context, spec.limits, rtol=solver.rtol, atol=solver.atol,
        max_step=solver.max_step, max_steps=int(solver.max_num_steps),
        bound=solver.divergence_bound, carry_step=solver.carry_step,
    )  # fmt: skip
    n_done, calls, result = r["n_done"], int(r["counts"][4]), r["result"]
    status, message = Status.OK, "integrated to the final time"
    n_inputs = calls
    code = int(r["codes"][calls - 1]) if calls else 0
    if (
        result == SampledResult.CONTROLLER_ERROR
        and measured is not None
        and (code == ESTIMATOR_FAILED or code <= INPUT_NOT_FINITE)
    ):
        # as the Python loop: no input for this sample, the run stops and says why
        tk = t0 + (calls - 1) * period
        why = (
            "estimator failed: the estimate or its covariance is no longer finite"
            if code == ESTIMATOR_FAILED
            else native.status(INPUT_NOT_FINITE - code)
        )
        status = Status.DIVERGED
        message = f"controller output not finite at t = {tk:g} s ({why})"
        n_inputs = calls - 1
    elif result == SampledResult.CONTROLLER_ERROR:
        k = calls - 1
        raise RuntimeError(
            f"{controller.name}: the compiled controller step failed at t = {t0 + k * period:g}"
            f" s: {native.status(r['codes'][k])}"
        )
    if result == SampledResult.INTEGRATOR_FAILED:
        # the failing integration once more, for the integrator's own status and reason
        k = calls - 1
        tk = t0 + k * period
        u = r["U"][k]
        step = integrator.integrate(
            r["X"][k], np.concatenate([p_true, [tk], u, p_extra]), h0=r["h_start"] or None
        )
        status = Status(step.status.value) if not step.success else Status.FAILED
        message = (
            f"integrator {'diverged' if status is Status.DIVERGED else 'failed'} between "
            f"samples at t = {tk:g} s: {step.reason}. The loop may be diverging; check the "
            "gains, period and input limits."
        )
    elif result == SampledResult.LEFT_BOUND:
        status = Status.DIVERGED
        tk = t0 + (calls - 1) * period
        bound = solver.divergence_bound
        message = f"state left the divergence bound {bound:g} at t = {tk + period:g} s"
    counts = r["counts"]
    stats = {  # the order of the Python loop's statistics
        "nsteps": int(counts[1]),
        "nfevals": int(counts[2]),
        "samples": int(counts[0]),
        "failed_steps": int(counts[3]),
    }
    return _LoopRun(
        r["X"][:n_done], r["Z"][:n_done], r["U"][:n_inputs], r["solve_times"][:n_inputs],
        status, message, stats,
    )  # fmt: skip


def _python_loop(setup: _SampledSetup, controller, spec: _RunSpec, z, p_true) -> _LoopRun:
    """The sampled loop with one Python call of the controller per sample.

    A controller with sensors is handed the readings of the plant at each sample
    (``setup.measurement``, :func:`_read`); they are returned as ``Y``.
    """
    integrator, noise_fn, measurement = setup.integrator, setup.noise_fn, setup.measurement
    n_samples, reference, limits, solver = setup.n_samples, spec.reference, spec.limits, spec.solver
    t0, period, x0 = spec.tgrid[0], spec.period, spec.x0
    p_extra = spec.extras.param_values(p_true)
    stats = {"nsteps": 0, "nfevals": 0, "samples": 0, "failed_steps": 0}
    X = [x0.copy()]
    Z = [z.copy()]
    U = []
    infos = []
    x = x0.copy()
    status, message = Status.OK, "integrated to the final time"
    # carry the step-size control across samples where the method can (as wb_sampled)
    carry = solver.carry_step and getattr(integrator, "carries_step", False)
    h = None
    Y = None
    k0 = int(round(t0 / period))
    w_noise = spec.extras.process_noise
    L_w = setup.process_factor
    if measurement is not None:
        Y = []
        u_prev = _initial_input(controller, x0, integrator.problem, p_true, p_extra, limits)
    for k in range(n_samples):
        tk = t0 + k * period
        x_meas = x if noise_fn is None else x + np.asarray(noise_fn(tk)).ravel()
        if Y is not None:
            obs = _read(controller.sensors, measurement, x_meas, u_prev, tk, k0 + k, p_true,
                        p_extra, limits)  # fmt: skip
            Y.append(obs.y)
            x_meas = obs
        uk, zn, info = controller.discrete_step(tk, x_meas, z, reference, period)
        uk = np.asarray(uk, dtype=float).ravel()
        if not np.all(np.isfinite(uk)):
            # a controller that cannot go on (a diverged estimate): stop and say why
            status = Status.DIVERGED
            message = f"controller output not finite at t = {tk:g} s ({info.status})"
            break
        if limits is not None:
            uk = saturate(uk, limits)
        infos.append(info)
        if not info.success:
            stats["failed_steps"] += 1
        U.append(uk)
        if Y is not None:
            u_prev = uk
        p = np.concatenate([p_true, [tk], uk, p_extra])
        step = integrator.integrate(x, p, h0=h) if carry else integrator.integrate(x, p)
        h = step.h_next
        if not step.success:
            status = Status(step.status.value)
            message = (
                f"integrator {'diverged' if status is Status.DIVERGED else 'failed'} between "
                f"samples at t = {tk:g} s: {step.reason}. The loop may be diverging; check the "
                "gains, period and input limits."
            )
            break
        x = step.x[-1]
        if w_noise is not None:
            x = x + w_noise.sample(L_w, k0 + k)
        for key, v in step.stats.items():
            if key in stats:
                stats[key] += v
        z = zn
        X.append(x.copy())
        Z.append(np.asarray(z, dtype=float).copy())
        stats["samples"] += 1
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > solver.divergence_bound:
            status = Status.DIVERGED
            bound = solver.divergence_bound
            message = f"state left the divergence bound {bound:g} at t = {tk + period:g} s"
            X.pop()
            Z.pop()
            break
    if Y is not None and len(Y) < len(X):  # the readings of the last state reached
        k = len(X) - 1
        tk = t0 + k * period
        x_meas = X[-1] if noise_fn is None else X[-1] + np.asarray(noise_fn(tk)).ravel()
        obs = _read(controller.sensors, measurement, x_meas, u_prev, tk, k0 + k, p_true,
                    p_extra, limits)  # fmt: skip
        Y.append(obs.y)
    Y = Y if Y is None else np.array(Y[: len(X)])
    solve_times = [i.solve_time_s for i in infos]
    Uarr = np.array(U) if U else np.zeros((0, 0))
    X, Z = np.array(X), np.array(Z).reshape(len(X), -1)
    return _LoopRun(X, Z, Uarr, solve_times, status, message, stats, Y)


def _params_at(t, p_true, p_extra):
    """The plant's parameters at time ``t`` (``p_extra``: a ``param_change``'s new
    parameters and time, as :meth:`_Extras.param_values` packs them; empty: none)."""
    n = p_true.size
    if p_extra.size and t >= p_extra[n]:
        return p_extra[:n]
    return p_true


def _read(sensors, h, x, u_prev, t, k, p_true, p_extra, limits):
    """The :class:`~workbench.sensors.Measurement` of sample ``k`` at ``t``: the sensors
    on the plant with the true parameters of that instant."""
    return sensors.read(h, x, u_prev, _params_at(t, p_true, p_extra), k, limits)


def _initial_input(controller, x0, problem, p_true, p_extra, limits):
    """The input before the start (:meth:`Controller.initial_input`, zero if None),
    clipped to the input limits."""
    nu = problem.n_params - p_true.size - 1 - p_extra.size
    u0 = controller.initial_input(x0)
    u0 = np.zeros(nu) if u0 is None else np.asarray(u0, dtype=float).ravel()
    if u0.shape != (nu,) or not np.all(np.isfinite(u0)):
        raise ValueError(
            f"{controller.name}: initial_input must be {nu} finite numbers, got {u0!r}"
        )
    return saturate(u0, limits)


def _sampled_result(plant, controller, setup: _SampledSetup, spec: _RunSpec, run: _LoopRun,
                    p_true, wall, build_time):  # fmt: skip
    """The run's states at the output times, its outputs, monitors (and the sensors'
    readings, signal ``"measurement"``) and timing statistics, packed as a SimResult."""
    nu = plant.n_inputs
    n_done = len(run.X)
    U = run.U
    if len(U):
        U = np.vstack([np.asarray(U, dtype=float).reshape(len(U), nu), U[-1:]])
    else:
        U = np.zeros((1, nu))
    keep = setup.idx_out[setup.idx_out < n_done]
    Xa = np.asarray(run.X)[keep]
    Za = np.asarray(run.Z)[keep].reshape(len(keep), -1)
    Ua = np.asarray(U)[keep]
    tg = spec.tgrid[: len(keep)]
    stats = dict(run.stats)
    stats["compiled_loop"] = int(setup.native is not None or setup.measured is not None)
    points, mon_fn, mon_names = setup.points, setup.mon_fn, setup.mon_names
    solve_times = run.solve_times
    if points is not None and len(tg):
        vals = points(tg, np.hstack([Xa, Za]), p_true)
        outs = {"u": Ua, "platform": vals[0], "reference": vals[1]}
        outs.update(zip(mon_names, vals[2:-1], strict=True))
        outs["reference_platform"] = vals[-1]
    else:
        outs = {
            "u": Ua,
            "platform": plant.platform_position(Xa, p_true) if len(Xa) else np.zeros((0, 2)),
        }
        if len(keep):
            mres = mon_fn.map(len(keep))(tg.reshape(1, -1), Xa.T, Za.T)
            if not isinstance(mres, (list, tuple)):
                mres = [mres]
            outs["reference"] = np.asarray(mres[0]).T
            for name, v in zip(mon_names, mres[1:], strict=True):
                outs[name] = np.asarray(v).T
    if run.Y is not None:
        outs["measurement"] = np.asarray(run.Y).reshape(n_done, -1)[keep]
    if len(solve_times):
        stats["solve_time_median_s"] = float(np.median(solve_times))
        stats["solve_time_max_s"] = float(np.max(solve_times))
    stats["sample_period"] = spec.period
    return _make_result(
        plant=plant,
        controller=controller,
        t=tg,
        x=Xa,
        z=Za,
        outputs=outs,
        status=run.status,
        message=run.message,
        wall_time_s=wall,
        build_time_s=build_time,
        stats=stats,
        integrator=setup.integrator.name,
        p_true=p_true,
    )
