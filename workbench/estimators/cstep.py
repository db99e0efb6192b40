"""The estimator's step as generated C, and the measured step of the compiled loop.

:func:`estimator_c_step` generates C (CasADi's code generator) of a bound estimator's
update, one per set of reporting channels, and prediction, in one signature for the
EKF (plain, iterated, load-augmented; ``compiled_steps`` and RK4) and the kf::

    update_i(xa, P, y_i, u_prev, p, M_i) -> (xa+, P+)   # M_i: R of the channels, or K
    predict(xa, P, u, p, Q) -> (xa+, P+)

They are the functions the Python path calls (:func:`workbench.estimators.ekf.step_functions`).
:func:`unsupported` says why an estimator has none (the UKF: NumPy algebra around
mapped sigma-point calls).

:func:`measured_step_source` is the C step of the compiled sampled loop that calls them
(``wb_of_step``, the signature of :class:`workbench.controllers.base.CompiledStep`): one
small generic library, given at run time the sizes, the schedule (:func:`step_layout`)
and the addresses of the functions in the libraries the Python path compiles
(:func:`step_libraries`: the same machine code). Each sample: the readings
``quantize(h(x, u_prev, p) + bias + noise_k)`` with a noise table drawn before the run
(:meth:`workbench.sensors.SensorSet.noise_table`), the update with the channels that
report, the inner controller's C step on the estimate (every ``hold``-th sample), the
input clipped to the run's limits, the prediction, in the state layout of
:class:`workbench.controllers.output_feedback.OutputFeedback`. :mod:`workbench.simulate`
runs it; the Python loop stays the reference (docs/design/output_feedback.md).

>>> from workbench.estimators import UnscentedKalmanFilter
>>> "unscented" in unsupported_config(UnscentedKalmanFilter())
True
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = [
    "EstimatorCStep",
    "estimator_c_step",
    "unsupported",
    "unsupported_config",
    "channel_patterns",
    "measured_step_source",
    "MeasuredStepLibrary",
    "matrix_block",
    "packed_matrices",
    "step_layout",
    "step_libraries",
    "ESTIMATOR_FAILED",
    "INPUT_NOT_FINITE",
]

ESTIMATOR_FAILED = -1001
"""Return code of ``wb_of_step``: the estimate or its covariance is no longer finite."""

INPUT_NOT_FINITE = -1002
"""Return code of ``wb_of_step`` (minus the inner step's code): the input is not finite."""


def unsupported_config(config) -> str | None:
    """Why the estimator configuration ``config`` has no C step (None: it has one)."""
    from .ekf import ExtendedKalmanFilter
    from .kalman import SteadyStateKalman
    from .ukf import UnscentedKalmanFilter

    if isinstance(config, UnscentedKalmanFilter):
        return (
            "the unscented filter's steps are NumPy algebra (Cholesky factor, weighted "
            "sums) around mapped sigma-point calls, not one CasADi function"
        )
    if isinstance(config, ExtendedKalmanFilter):
        if not config.compiled_steps:
            return "compiled_steps=False asks for the NumPy/SciPy steps"
        if config.discretization != "rk4":
            return f"the {config.discretization!r} discretization runs SciPy's expm"
        return None
    if isinstance(config, SteadyStateKalman):
        if config.discretization != "rk4":
            return f"the {config.discretization!r} discretization runs SciPy's expm"
        return None
    return f"{type(config).__name__} has no generated C step"


def unsupported(bound) -> str | None:
    """Why the bound estimator ``bound`` has no C step (None: it has one)."""
    return unsupported_config(bound.config)


def channel_patterns(sensors) -> tuple[tuple[int, ...], tuple[tuple[int, ...], ...]]:
    """``(pattern_of, patterns)``: the sets of channels that report, and for every
    sample ``k`` modulo the period of the schedule (the least common multiple of the
    sensors' dividers) the index of its set (:meth:`SensorSet.available`)."""
    div = [int(d) for d in sensors.dividers()]
    period = math.lcm(*div) if div else 1
    patterns: list[tuple[int, ...]] = []
    pattern_of = []
    for k in range(period):
        idx = tuple(int(i) for i in sensors.available(k))
        if idx not in patterns:
            patterns.append(idx)
        pattern_of.append(patterns.index(idx))
    return tuple(pattern_of), tuple(patterns)


@dataclass(frozen=True)
class EstimatorCStep:
    """The C of one bound estimator's steps (:func:`estimator_c_step`).

    Attributes
    ----------
    source : str
        C source (no header): the functions ``update`` (one per pattern; None where no
        channel reports) and ``predict`` with CasADi's calling convention
        (``name(arg, res, iw, w, mem)`` and ``name_work``).
    update : tuple
        C names of the updates, one per entry of ``patterns`` (None: no update).
    predict : str
    patterns : tuple of tuple of int
        The reporting channels of each update.
    matrices : tuple of numpy.ndarray
        ``M_i`` of each update (``R`` of its channels, or the kf's gain ``K``).
    Q : numpy.ndarray
        The prediction's process noise.
    p : numpy.ndarray
        The nominal parameter vector (the ``p`` argument of every function).
    n : int
        Size of the estimator's state.
    functions : tuple
        The CasADi functions, in the order of ``update`` (non-None) and ``predict``.
    """

    source: str
    update: tuple
    predict: str
    patterns: tuple
    matrices: tuple
    Q: np.ndarray
    p: np.ndarray
    n: int
    functions: tuple


def _renamed(fn: ca.Function, name: str) -> ca.Function:
    args = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
    return ca.Function(name, args, fn.call(args))


def _kf_functions(bound) -> list:
    """``[update, predict]`` of the steady-state filter in the common signature: the
    Python path's ``xa + K (y - h(xa, u_prev))`` and the RK4 step of the estimate
    (the covariance unchanged)."""
    model = bound.model
    _, rk4, meas = model.raw_functions
    n, nu, n_p, m = model.n, model.plant.n_inputs, model.plant.n_params, bound.sensors.n_outputs
    x, P = ca.MX.sym("xa", n), ca.MX.sym("P", n, n)
    y, u, p = ca.MX.sym("y", m), ca.MX.sym("u", nu), ca.MX.sym("p", n_p)
    K, Q = ca.MX.sym("K", n, m), ca.MX.sym("Q", n, n)
    yh, _ = meas(x, u, p)
    update = ca.Function("kf_update", [x, P, y, u, p, K], [x + ca.mtimes(K, y - yh), P])
    xn, _ = rk4(x, u, p)
    predict = ca.Function("kf_predict", [x, P, u, p, Q], [xn, P])
    return [update, predict]


def estimator_c_step(
    bound, patterns=None, prefix: str = "wb_est", with_source: bool = True
) -> EstimatorCStep:
    """The C of ``bound``'s update (one per channel set) and prediction.

    Parameters
    ----------
    bound : BoundEstimator
        An estimator bound to its model (``Estimator.bind``).
    patterns : sequence of tuple of int, optional
        The channel sets that report (default: those of the sensors' schedule,
        :func:`channel_patterns`).
    prefix : str
        Prefix of the C names (``{prefix}_update_{i}``, ``{prefix}_predict``).
    with_source : bool
        Generate the C (False: only the names, matrices and functions).

    Raises
    ------
    ValueError
        The estimator has no C step (:func:`unsupported` says why).
    """
    why = unsupported(bound)
    if why is not None:
        raise ValueError(f"{bound.config.name}: no C step: {why}")
    from .ekf import ExtendedKalmanFilter, step_functions

    if patterns is None:
        _, patterns = channel_patterns(bound.sensors)
    patterns = tuple(tuple(int(i) for i in idx) for idx in patterns)
    gen = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
    names, mats, fns = [], [], []
    ekf = isinstance(bound.config, ExtendedKalmanFilter)
    predict = None
    for i, idx in enumerate(patterns):
        if not idx:
            names.append(None)
            mats.append(np.zeros((0, 0)))
            continue
        if ekf:
            upd, predict = step_functions(bound, idx)
            mats.append(np.ascontiguousarray(bound.R[np.ix_(idx, idx)]))
        else:
            if len(idx) != bound.sensors.n_outputs:
                raise ValueError(f"{bound.config.name}: the constant gain needs every channel")
            upd, predict = _kf_functions(bound)
            mats.append(np.ascontiguousarray(bound.K))
        name = f"{prefix}_update_{i}"
        fn = _renamed(upd, name)
        gen.add(fn)
        names.append(name)
        fns.append(fn)
    if predict is None:
        full = tuple(range(bound.sensors.n_outputs))
        predict = (step_functions(bound, full) if ekf else _kf_functions(bound))[1]
    pname = f"{prefix}_predict"
    pfn = _renamed(predict, pname)
    gen.add(pfn)
    fns.append(pfn)
    return EstimatorCStep(
        gen.dump() if with_source else "", tuple(names), pname, patterns, tuple(mats),
        np.ascontiguousarray(bound.Q), np.asarray(bound.model.p, float).copy(), bound.n,
        tuple(fns),
    )  # fmt: skip


_WRAPPER = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* CasADi's calling convention (casadi_real double, casadi_int long long int) */
typedef long long int wb_int;
typedef int (*wb_ctrl_fn)(void*, double, const double*, const double*, double*, double*);
typedef int (*wb_casadi_fn)(const double**, double**, wb_int*, double*, int);
typedef int (*wb_work_fn)(wb_int*, wb_int*, wb_int*, wb_int*);

#define ESTIMATOR_FAILED (@ESTIMATOR_FAILED@)
#define INPUT_NOT_FINITE (@INPUT_NOT_FINITE@)

typedef struct {
  /* sizes: plant inputs, channels, estimator states, inner states, samples per inner
     step, channel sets, schedule length, doubles per matrix block */
  long nu, ny, na, nzi, hold, npat, patlen, mblk;
  const long *pat_of, *pat_n, *pat_idx; /* schedule; channels per set; their indices */
  wb_casadi_fn h, pred, *upd;
  const double *p_true, *p_new, *noise, *bias, *quantum, *M, *Q, *p_nom, *lim;
  double *Y, *u_prev;
  double t_change;
  int has_change;
  long k, k0, n_rows;
  wb_ctrl_fn inner;
  void* inner_ctx;
  long* ints;
  const double** arg;
  double** res;
  wb_int* iw;
  double *w, *y, *ys, *xa, *P;
} wb_of_ctx;

static void wb_of_grow(wb_work_fn f, wb_int* a, wb_int* r, wb_int* i, wb_int* w) {
  wb_int sa, sr, si, sw;
  f(&sa, &sr, &si, &sw);
  if (sa > *a) *a = sa;
  if (sr > *r) *r = sr;
  if (si > *i) *i = si;
  if (sw > *w) *w = sw;
}

void wb_of_free(void* vc) {
  wb_of_ctx* c = vc;
  if (!c) return;
  free(c->ints); free(c->upd); free(c->arg); free(c->res); free(c->iw); free(c->w);
  free(c->y); free(c->ys); free(c->xa); free(c->P); free(c);
}

/* ints: nu, ny, na, nzi, hold, npat, patlen, mblk, then pat_of (patlen), pat_n (npat),
   pat_idx (npat x ny). fns: h, h_work, predict, predict_work, then update_i and
   update_i_work per channel set (NULL: no update). ptrs: p_true, p_new, noise (n_rows x
   ny), bias, quantum, M (npat blocks of mblk doubles, column-major), Q, p_nom, lim (or
   NULL), u_prev (nu, the input before the start), Y (n_rows x ny, written), inner
   step, inner context. scal: t_change, has_change, n_rows, k0 (the first sample). */
void* wb_of_new(const long* ints, void** fns, void** ptrs, const double* scal) {
  wb_of_ctx* c = calloc(1, sizeof(wb_of_ctx));
  if (!c) return 0;
  c->nu = ints[0]; c->ny = ints[1]; c->na = ints[2]; c->nzi = ints[3]; c->hold = ints[4];
  c->npat = ints[5]; c->patlen = ints[6]; c->mblk = ints[7];
  long n_ints = 8 + c->patlen + c->npat + c->npat * c->ny;
  c->ints = malloc(sizeof(long) * n_ints);
  c->upd = calloc(c->npat > 0 ? c->npat : 1, sizeof(wb_casadi_fn));
  if (!c->ints || !c->upd) { wb_of_free(c); return 0; }
  memcpy(c->ints, ints, sizeof(long) * n_ints);
  c->pat_of = c->ints + 8;
  c->pat_n = c->pat_of + c->patlen;
  c->pat_idx = c->pat_n + c->npat;
  wb_int a = 6, r = 2, i = 1, w = 1;
  long j;
  c->h = (wb_casadi_fn)fns[0];
  wb_of_grow((wb_work_fn)fns[1], &a, &r, &i, &w);
  c->pred = (wb_casadi_fn)fns[2];
  wb_of_grow((wb_work_fn)fns[3], &a, &r, &i, &w);
  for (j = 0; j < c->npat; j++) {
    c->upd[j] = (wb_casadi_fn)fns[4 + 2 * j];
    if (fns[5 + 2 * j]) wb_of_grow((wb_work_fn)fns[5 + 2 * j], &a, &r, &i, &w);
  }
  c->p_true = ptrs[0]; c->p_new = ptrs[1]; c->noise = ptrs[2]; c->bias = ptrs[3];
  c->quantum = ptrs[4]; c->M = ptrs[5]; c->Q = ptrs[6]; c->p_nom = ptrs[7];
  c->lim = ptrs[8]; c->u_prev = ptrs[9]; c->Y = ptrs[10];
  c->inner = (wb_ctrl_fn)ptrs[11]; c->inner_ctx = ptrs[12];
  c->t_change = scal[0]; c->has_change = scal[1] != 0.0;
  c->n_rows = (long)scal[2]; c->k0 = (long)scal[3]; c->k = 0;
  c->arg = malloc(sizeof(double*) * a);
  c->res = malloc(sizeof(double*) * r);
  c->iw = malloc(sizeof(wb_int) * i);
  c->w = malloc(sizeof(double) * w);
  c->y = malloc(sizeof(double) * (c->ny + 1));
  c->ys = malloc(sizeof(double) * (c->ny + 1));
  c->xa = malloc(sizeof(double) * c->na);
  c->P = malloc(sizeof(double) * c->na * c->na);
  if (!c->arg || !c->res || !c->iw || !c->w || !c->y || !c->ys || !c->xa || !c->P) {
    wb_of_free(c);
    return 0;
  }
  return c;
}

long wb_of_rows(void* vc) { return ((wb_of_ctx*)vc)->k; }

int wb_of_step(void* vc, double t, const double* x, const double* z, double* u, double* zn) {
  wb_of_ctx* c = vc;
  const long k = c->k, nu = c->nu, ny = c->ny, na = c->na, nzi = c->nzi;
  long i;
  int code = 0;
  if (k >= c->n_rows) return -1;
  const double* p = (c->has_change && t >= c->t_change) ? c->p_new : c->p_true;
  /* the readings: h on the true plant with the input held over the last period */
  c->arg[0] = x; c->arg[1] = c->u_prev; c->arg[2] = p; c->res[0] = c->y;
  if (c->h(c->arg, c->res, c->iw, c->w, 0)) return -1;
  const double* nk = c->noise + (size_t)k * ny;
  for (i = 0; i < ny; i++) {
    double yi = (c->y[i] + c->bias[i]) + nk[i];
    double q = c->quantum[i];
    c->y[i] = q > 0 ? nearbyint(yi / q) * q : yi;
  }
  memcpy(c->Y + (size_t)k * ny, c->y, sizeof(double) * ny);
  c->k = k + 1;
  /* the update with the channels that report at sample k0 + k */
  const double* xa = z + nzi;
  const double* P = xa + na;
  const double kz = z[nzi + na + na * na + nu];
  const long pat = c->pat_of[(c->k0 + k) % c->patlen];
  if (c->upd[pat]) {
    const long m = c->pat_n[pat];
    const long* idx = c->pat_idx + pat * ny;
    for (i = 0; i < m; i++) c->ys[i] = c->y[idx[i]];
    c->arg[0] = xa; c->arg[1] = P; c->arg[2] = c->ys; c->arg[3] = c->u_prev;
    c->arg[4] = c->p_nom; c->arg[5] = c->M + (size_t)pat * c->mblk;
    c->res[0] = c->xa; c->res[1] = c->P;
    if (c->upd[pat](c->arg, c->res, c->iw, c->w, 0)) return ESTIMATOR_FAILED;
  } else {
    memcpy(c->xa, xa, sizeof(double) * na);
    memcpy(c->P, P, sizeof(double) * na * na);
  }
  for (i = 0; i < na; i++) if (!isfinite(c->xa[i])) return ESTIMATOR_FAILED;
  for (i = 0; i < na * na; i++) if (!isfinite(c->P[i])) return ESTIMATOR_FAILED;
  /* the inner law on the estimate (every hold-th sample; the held input otherwise) */
  const long kk = lround(kz);
  if (c->hold == 1 || kk % c->hold == 0) {
    code = c->inner(c->inner_ctx, t, c->xa, z, u, zn);
    if (code < 0) return code;
  } else {
    memcpy(u, c->u_prev, sizeof(double) * nu);
    if (nzi) memcpy(zn, z, sizeof(double) * nzi);
  }
  for (i = 0; i < nu; i++) if (!isfinite(u[i])) return INPUT_NOT_FINITE - code;
  if (c->lim)
    for (i = 0; i < nu; i++) u[i] = fmin(fmax(u[i], -c->lim[i]), c->lim[i]);
  /* the prediction with the input the plant receives */
  c->arg[0] = c->xa; c->arg[1] = c->P; c->arg[2] = u; c->arg[3] = c->p_nom;
  c->arg[4] = c->Q;
  c->res[0] = zn + nzi; c->res[1] = zn + nzi + na;
  if (c->pred(c->arg, c->res, c->iw, c->w, 0)) return ESTIMATOR_FAILED;
  memcpy(zn + nzi + na + na * na, u, sizeof(double) * nu);
  zn[nzi + na + na * na + nu] = kz + 1.0;
  memcpy(c->u_prev, u, sizeof(double) * nu);
  return code;
}
""".replace("@ESTIMATOR_FAILED@", str(ESTIMATOR_FAILED)).replace(
    "@INPUT_NOT_FINITE@", str(INPUT_NOT_FINITE)
)


def matrix_block(est: EstimatorCStep) -> int:
    """Doubles per matrix ``M_i`` in the packed array of :func:`packed_matrices`."""
    return max([1] + [m.size for m in est.matrices])


def packed_matrices(est: EstimatorCStep) -> np.ndarray:
    """The matrices ``M_i`` of ``est``, each column-major (CasADi's order) in a block of
    :func:`matrix_block` doubles."""
    blk = matrix_block(est)
    out = np.zeros(len(est.matrices) * blk)
    for i, m in enumerate(est.matrices):
        out[i * blk : i * blk + m.size] = np.asarray(m, dtype=float).ravel(order="F")
    return out


def step_layout(est: EstimatorCStep, pattern_of, *, nu, ny, nz_inner, hold) -> np.ndarray:
    """The ``ints`` of ``wb_of_new``: the sizes, the schedule ``pattern_of`` (the channel
    set of each sample modulo its length) and the channels of every set."""
    idx = np.zeros((len(est.patterns), ny), dtype=np.int64)
    for i, p in enumerate(est.patterns):
        idx[i, : len(p)] = p
    head = [nu, ny, est.n, nz_inner, hold, len(est.patterns), len(pattern_of), matrix_block(est)]
    return np.concatenate(
        [head, list(pattern_of), [len(p) for p in est.patterns], idx.ravel()]
    ).astype(np.int64)


def measured_step_source() -> str:
    """The C source of ``wb_of_step`` (module docstring): one library for every
    configuration, the sizes, the schedule and the functions it calls given to
    ``wb_of_new`` at run time."""
    return _WRAPPER


class _Functions:
    """CasADi functions compiled as :func:`~workbench.integrators.cache.compiled_functions`
    compiles them (the same source and library name: the Python path's library, from
    the cache), loaded by ``ctypes``: the C addresses of each function and its ``_work``."""

    def __init__(self, functions, name: str, announce: str | None = None) -> None:
        from ..integrators.cache import functions_source, load_library

        src, lib_name, notice = functions_source(functions, name, announce)
        # the notice is said only when the compiler runs
        self.lib = load_library(src, lib_name, ctypes.CDLL, announce=notice)
        if self.lib is None:
            raise OSError(f"the library of {[f.name() for f in functions]} did not compile")

    def address(self, symbol: str) -> int:
        return int(ctypes.cast(getattr(self.lib, symbol), ctypes.c_void_p).value)


def step_libraries(bound, h: ca.Function, patterns) -> tuple[list, list]:
    """``(addresses, keepalive)``: the C addresses ``wb_of_new`` takes as ``fns`` (``h``,
    the prediction and one update per channel set, each with its ``_work``), from the
    libraries the Python path compiles (:func:`workbench.estimators.ekf._compiled_steps`,
    :meth:`workbench.sensors.SensorSet.compiled_measurement`), so that both run the same
    machine code."""
    from .ekf import ExtendedKalmanFilter, step_functions

    ekf = isinstance(bound.config, ExtendedKalmanFilter)
    full = tuple(range(bound.sensors.n_outputs))
    libs = {}

    def lib(idx):
        if idx not in libs:
            if ekf:
                libs[idx] = _Functions(step_functions(bound, idx), "ekf_steps", "the EKF's steps")
            else:
                libs[idx] = _Functions(_kf_functions(bound), "kf_steps", "the kf's steps")
        return libs[idx]

    hl = _Functions([h], "sensors")
    name = "ekf" if ekf else "kf"
    addresses = [hl.address(h.name()), hl.address(f"{h.name()}_work")]
    addresses += [lib(full).address(f"{name}_predict"), lib(full).address(f"{name}_predict_work")]
    for idx in patterns:
        if idx:
            lb = lib(tuple(idx) if ekf else full)
            addresses += [lb.address(f"{name}_update"), lb.address(f"{name}_update_work")]
        else:
            addresses += [0, 0]
    return addresses, (hl, *libs.values())


class MeasuredStepLibrary:
    """The loaded library of :func:`measured_step_source`: :attr:`address` of
    ``wb_of_step`` and :meth:`new_context` for one run."""

    def __init__(self, path: str) -> None:
        from ..integrators.cache import verify_library

        why = verify_library(path)
        if why is not None:  # never load an unverified library (its code would run)
            raise OSError(f"compiled library {path} {why}")
        lib = ctypes.CDLL(path)
        lib.wb_of_new.restype = ctypes.c_void_p
        lib.wb_of_new.argtypes = [ctypes.c_void_p] * 4
        lib.wb_of_free.argtypes = [ctypes.c_void_p]
        lib.wb_of_free.restype = None
        lib.wb_of_rows.argtypes = [ctypes.c_void_p]
        lib.wb_of_rows.restype = ctypes.c_long
        self.path, self._lib = str(path), lib
        self.address = int(ctypes.cast(lib.wb_of_step, ctypes.c_void_p).value)

    def new_context(self, layout, functions, arrays: dict, inner, scal) -> MeasuredStepContext:
        """The context of one run (``wb_of_new`` of :func:`measured_step_source`):
        ``layout`` its ``ints`` (:func:`step_layout`), ``functions`` its ``fns``
        (:func:`step_libraries`), ``arrays`` the data by name, ``inner`` the inner
        controller's :class:`~workbench.controllers.base.CompiledStep`, ``scal``."""
        return MeasuredStepContext(self._lib, layout, functions, arrays, inner, scal)


_ORDER = ("p_true", "p_new", "noise", "bias", "quantum", "M", "Q", "p_nom", "lim", "u_prev", "Y")


class MeasuredStepContext:
    """One run's context of ``wb_of_step``: keeps its arrays alive; :attr:`Y` holds the
    readings of the samples stepped (:attr:`rows`)."""

    def __init__(self, lib, layout, functions, arrays: dict, inner, scal) -> None:
        self._arrays = {
            k: None if v is None else np.ascontiguousarray(v, dtype=float)
            for k, v in arrays.items()
        }
        self._inner = inner  # a CompiledStep: its libraries stay loaded
        ptrs = (ctypes.c_void_p * 13)()
        for i, key in enumerate(_ORDER):
            a = self._arrays[key]
            ptrs[i] = None if a is None else a.ctypes.data
        ptrs[11] = inner.address
        ptrs[12] = inner.context or None
        self._scal = np.ascontiguousarray(scal, dtype=float)
        self._ints = np.ascontiguousarray(layout, dtype=np.int64)
        fns = (ctypes.c_void_p * len(functions))(*[f or None for f in functions])
        ctx = lib.wb_of_new(self._ints.ctypes.data, fns, ptrs, self._scal.ctypes.data)
        if not ctx:
            raise MemoryError("cannot allocate the workspace of the compiled measured step")
        self._lib, self.address = lib, int(ctx)

    @property
    def Y(self) -> np.ndarray:
        """The readings of the samples stepped so far (rows)."""
        return self._arrays["Y"][: self.rows]

    @property
    def rows(self) -> int:
        return int(self._lib.wb_of_rows(self.address)) if self.address else 0

    def __del__(self):
        ctx, self.address = getattr(self, "address", 0), 0
        if ctx:
            self._lib.wb_of_free(ctx)
