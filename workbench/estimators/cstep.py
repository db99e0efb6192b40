"""The estimator's step as generated C, and the measured step of the compiled loop.

:func:`estimator_c_step` generates C (CasADi's code generator) of a bound estimator's
measurement update, one function per set of reporting channels, and of its prediction,
with one signature for every estimator that has them (the EKF, the iterated and the
load-augmented EKF with ``compiled_steps`` and the RK4 discretization, and the
steady-state Kalman filter)::

    update_i(xa, P, y_i, u_prev, p, M_i) -> (xa+, P+)   # M_i: R of the channels (EKF)
                                                         #      or the gain K (kf)
    predict(xa, P, u, p, Q) -> (xa+, P+)

They are the functions the Python path calls (:func:`workbench.estimators.ekf.step_functions`),
so the C gives the same numbers. :func:`unsupported` says why an estimator has none (the
UKF: its update and prediction are NumPy algebra around mapped sigma-point calls).

:func:`measured_step_source` wraps them, with the sensors' ``h`` on the true plant, into
the C step of the compiled sampled loop (``wb_of_step``, the signature of
:class:`workbench.controllers.base.CompiledStep`): at each sample the readings
``quantize(h(x, u_prev, p) + bias + noise_k)`` from a noise table pre-generated with the
sensors' own seeded generator (:meth:`workbench.sensors.SensorSet.noise_table`), the
update with the channels that report, the inner controller's C step on the estimate
(every ``hold``-th sample), the input clipped to the run's limits and the prediction,
in the controller-state layout of
:class:`workbench.controllers.output_feedback.OutputFeedback`. The simulator
(:mod:`workbench.simulate`) builds and runs it; the Python loop stays the reference.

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
    "ESTIMATOR_FAILED",
    "INPUT_NOT_FINITE",
    "FLAGS",
]

FLAGS = ("-O3", "-fno-semantic-interposition")
"""gcc flags of the measured step's library: -O3 runs the ``ekf-load`` step on the paper's
boom in 38 us instead of 46 us at the cache's -O1 (median per sample in the compiled loop,
benchmarks/README.md); no flag that reassociates floating point, so the same bits as the
Python path's -O1 functions (tests/test_output_feedback_compiled.py)."""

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


def estimator_c_step(bound, patterns=None, prefix: str = "wb_est") -> EstimatorCStep:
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
        gen.dump(), tuple(names), pname, patterns, tuple(mats),
        np.ascontiguousarray(bound.Q), np.asarray(bound.model.p, float).copy(), bound.n,
        tuple(fns),
    )  # fmt: skip


_WRAPPER = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef int (*wb_ctrl_fn)(void*, double, const double*, const double*, double*, double*);
typedef int (*wb_casadi_fn)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*wb_work_fn)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);

/* NX plant states, NU inputs, NY channels, NA estimator states, NZI inner controller
   states, NXN nominal states, HOLD samples per inner step, NPAT channel sets, PATLEN
   length of the schedule; WB_UPD, WB_UPD_WORK, WB_PAT_OF, WB_PAT_N, WB_PAT_IDX below */

typedef struct {
  const double *p_true, *p_new, *noise, *bias, *quantum, *M, *Q, *p_nom, *lim;
  double *Y, *u_prev;
  double t_change;
  int has_change;
  long k, k0, n_rows;
  wb_ctrl_fn inner;
  void* inner_ctx;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  double *y, *ys, *xa, *P;
} wb_of_ctx;

static void wb_of_work(wb_work_fn f, casadi_int* a, casadi_int* r, casadi_int* i,
                       casadi_int* w) {
  casadi_int sa, sr, si, sw;
  f(&sa, &sr, &si, &sw);
  if (sa > *a) *a = sa;
  if (sr > *r) *r = sr;
  if (si > *i) *i = si;
  if (sw > *w) *w = sw;
}

/* ptrs: p_true, p_new, noise (n_rows x NY), bias, quantum, M (NPAT blocks of MBLK
   doubles, column-major), Q, p_nom, lim (or NULL), u_prev (NU, the input before the start), Y
   (n_rows x NY, written), inner step, inner context. scal: t_change, has_change,
   n_rows, k0 (the first sample's index). */
void* wb_of_new(void** ptrs, const double* scal) {
  wb_of_ctx* c = calloc(1, sizeof(wb_of_ctx));
  if (!c) return 0;
  c->p_true = ptrs[0]; c->p_new = ptrs[1]; c->noise = ptrs[2]; c->bias = ptrs[3];
  c->quantum = ptrs[4]; c->M = ptrs[5]; c->Q = ptrs[6]; c->p_nom = ptrs[7];
  c->lim = ptrs[8]; c->u_prev = ptrs[9]; c->Y = ptrs[10];
  c->inner = (wb_ctrl_fn)ptrs[11]; c->inner_ctx = ptrs[12];
  c->t_change = scal[0]; c->has_change = scal[1] != 0.0;
  c->n_rows = (long)scal[2]; c->k0 = (long)scal[3]; c->k = 0;
  casadi_int a = 6, r = 2, i = 1, w = 1;
  int j;
  wb_of_work(wb_h_work, &a, &r, &i, &w);
  wb_of_work(WB_PREDICT_WORK, &a, &r, &i, &w);
  for (j = 0; j < NPAT; j++) if (WB_UPD_WORK[j]) wb_of_work(WB_UPD_WORK[j], &a, &r, &i, &w);
  c->arg = malloc(sizeof(casadi_real*) * a);
  c->res = malloc(sizeof(casadi_real*) * r);
  c->iw = malloc(sizeof(casadi_int) * i);
  c->w = malloc(sizeof(casadi_real) * w);
  c->y = malloc(sizeof(double) * (NY + 1));
  c->ys = malloc(sizeof(double) * (NY + 1));
  c->xa = malloc(sizeof(double) * NA);
  c->P = malloc(sizeof(double) * NA * NA);
  if (!c->arg || !c->res || !c->iw || !c->w || !c->y || !c->ys || !c->xa || !c->P) {
    free(c->arg); free(c->res); free(c->iw); free(c->w); free(c->y); free(c->ys);
    free(c->xa); free(c->P); free(c);
    return 0;
  }
  return c;
}

void wb_of_free(void* vc) {
  wb_of_ctx* c = vc;
  if (!c) return;
  free(c->arg); free(c->res); free(c->iw); free(c->w); free(c->y); free(c->ys);
  free(c->xa); free(c->P); free(c);
}

long wb_of_rows(void* vc) { return ((wb_of_ctx*)vc)->k; }

int wb_of_step(void* vc, double t, const double* x, const double* z, double* u, double* zn) {
  wb_of_ctx* c = vc;
  const long k = c->k;
  int i, code = 0;
  if (k >= c->n_rows) return -1;
  const double* p = (c->has_change && t >= c->t_change) ? c->p_new : c->p_true;
  /* the readings: h on the true plant with the input held over the last period */
  c->arg[0] = x; c->arg[1] = c->u_prev; c->arg[2] = p; c->res[0] = c->y;
  if (wb_h(c->arg, c->res, c->iw, c->w, 0)) return -1;
  const double* nk = c->noise + (size_t)k * NY;
  for (i = 0; i < NY; i++) {
    double yi = (c->y[i] + c->bias[i]) + nk[i];
    double q = c->quantum[i];
    c->y[i] = q > 0 ? nearbyint(yi / q) * q : yi;
  }
  memcpy(c->Y + (size_t)k * NY, c->y, sizeof(double) * NY);
  c->k = k + 1;
  /* the update with the channels that report at sample k0 + k */
  const double* xa = z + NZI;
  const double* P = xa + NA;
  const double kz = z[NZI + NA + NA * NA + NU];
  const int pat = WB_PAT_OF[(c->k0 + k) % PATLEN];
  if (WB_UPD[pat]) {
    const int m = WB_PAT_N[pat];
    for (i = 0; i < m; i++) c->ys[i] = c->y[WB_PAT_IDX[pat][i]];
    c->arg[0] = xa; c->arg[1] = P; c->arg[2] = c->ys; c->arg[3] = c->u_prev;
    c->arg[4] = c->p_nom; c->arg[5] = c->M + (size_t)pat * MBLK;
    c->res[0] = c->xa; c->res[1] = c->P;
    if (WB_UPD[pat](c->arg, c->res, c->iw, c->w, 0)) return ESTIMATOR_FAILED;
  } else {
    memcpy(c->xa, xa, sizeof(double) * NA);
    memcpy(c->P, P, sizeof(double) * NA * NA);
  }
  for (i = 0; i < NA; i++) if (!isfinite(c->xa[i])) return ESTIMATOR_FAILED;
  for (i = 0; i < NA * NA; i++) if (!isfinite(c->P[i])) return ESTIMATOR_FAILED;
  /* the inner law on the estimate (every HOLD-th sample; the held input otherwise) */
  const long kk = lround(kz);
  if (HOLD == 1 || kk % HOLD == 0) {
    code = c->inner(c->inner_ctx, t, c->xa, z, u, zn);
    if (code < 0) return code;
  } else {
    memcpy(u, c->u_prev, sizeof(double) * NU);
    if (NZI) memcpy(zn, z, sizeof(double) * NZI);
  }
  for (i = 0; i < NU; i++) if (!isfinite(u[i])) return INPUT_NOT_FINITE - code;
  if (c->lim)
    for (i = 0; i < NU; i++) u[i] = fmin(fmax(u[i], -c->lim[i]), c->lim[i]);
  /* the prediction with the input the plant receives */
  c->arg[0] = c->xa; c->arg[1] = c->P; c->arg[2] = u; c->arg[3] = c->p_nom;
  c->arg[4] = c->Q;
  c->res[0] = zn + NZI; c->res[1] = zn + NZI + NA;
  if (WB_PREDICT(c->arg, c->res, c->iw, c->w, 0)) return ESTIMATOR_FAILED;
  memcpy(zn + NZI + NA + NA * NA, u, sizeof(double) * NU);
  zn[NZI + NA + NA * NA + NU] = kz + 1.0;
  memcpy(c->u_prev, u, sizeof(double) * NU);
  return code;
}
"""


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


def measured_step_source(
    est: EstimatorCStep, h: ca.Function, pattern_of, *, nx, nu, nz_inner, nx_nominal, hold
) -> str:
    """The C source of ``wb_of_step`` (module docstring) for the estimator's C ``est``,
    the sensors' ``h(x, u, p)`` on the true plant, the schedule ``pattern_of`` (pattern
    index of each sample modulo its length), the plant's ``nx`` states and ``nu``
    inputs, the inner controller's ``nz_inner`` states and ``nx_nominal`` measured
    states, and ``hold`` samples per inner step."""
    ny = h.size1_out(0)
    gen = ca.CodeGenerator("wb_of.c", {"with_header": False})
    for fn in est.functions:
        gen.add(fn)
    gen.add(_renamed(h, "wb_h"))
    npat = len(est.patterns)
    upd = ", ".join(n if n else "0" for n in est.update)
    work = ", ".join(f"{n}_work" if n else "0" for n in est.update)
    idx = ", ".join(
        "{" + ", ".join(str(i) for i in (p or (0,))) + (", 0" * (ny - len(p or (0,)))) + "}"
        for p in est.patterns
    )
    defs = "\n".join(
        [
            f"#define NX {int(nx)}",
            f"#define NU {int(nu)}",
            f"#define NY {int(ny)}",
            f"#define NA {int(est.n)}",
            f"#define NZI {int(nz_inner)}",
            f"#define NXN {int(nx_nominal)}",
            f"#define HOLD {int(hold)}",
            f"#define NPAT {npat}",
            f"#define PATLEN {len(pattern_of)}",
            f"#define MBLK {matrix_block(est)}",
            f"#define ESTIMATOR_FAILED ({ESTIMATOR_FAILED})",
            f"#define INPUT_NOT_FINITE ({INPUT_NOT_FINITE})",
            f"#define WB_PREDICT {est.predict}",
            f"#define WB_PREDICT_WORK {est.predict}_work",
            f"static const wb_casadi_fn WB_UPD[NPAT] = {{{upd}}};",
            f"static const wb_work_fn WB_UPD_WORK[NPAT] = {{{work}}};",
            "static const int WB_PAT_OF[PATLEN] = {" + ", ".join(map(str, pattern_of)) + "};",
            "static const int WB_PAT_N[NPAT] = {"
            + ", ".join(str(len(p)) for p in est.patterns)
            + "};",
            f"static const int WB_PAT_IDX[NPAT][NY] = {{{idx}}};",
        ]
    )
    head, body = _WRAPPER.split("/* NX plant states", 1)
    return gen.dump() + "\n" + head + defs + "\n/* NX plant states" + body


class MeasuredStepLibrary:
    """A loaded library of :func:`measured_step_source`: :attr:`address` of
    ``wb_of_step`` and :meth:`new_context` for one run."""

    def __init__(self, path: str) -> None:
        from ..integrators.cache import verify_library

        why = verify_library(path)
        if why is not None:  # never load an unverified library (its code would run)
            raise OSError(f"compiled library {path} {why}")
        lib = ctypes.CDLL(path)
        lib.wb_of_new.restype = ctypes.c_void_p
        lib.wb_of_new.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.wb_of_free.argtypes = [ctypes.c_void_p]
        lib.wb_of_free.restype = None
        lib.wb_of_rows.argtypes = [ctypes.c_void_p]
        lib.wb_of_rows.restype = ctypes.c_long
        self.path, self._lib = str(path), lib
        self.address = int(ctypes.cast(lib.wb_of_step, ctypes.c_void_p).value)

    def new_context(self, arrays: dict, inner, scal) -> MeasuredStepContext:
        """The context of one run (module docstring of the C: ``wb_of_new``)."""
        return MeasuredStepContext(self._lib, arrays, inner, scal)


_ORDER = ("p_true", "p_new", "noise", "bias", "quantum", "M", "Q", "p_nom", "lim", "u_prev", "Y")


class MeasuredStepContext:
    """One run's context of ``wb_of_step``: keeps its arrays alive; :attr:`Y` holds the
    readings of the samples stepped (:attr:`rows`)."""

    def __init__(self, lib, arrays: dict, inner, scal) -> None:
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
        ctx = lib.wb_of_new(ptrs, self._scal.ctypes.data)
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
