"""Fixed-size C kernel of the nominal NMPC's Gauss-Newton step (the exponential scheme).

:class:`workbench.controllers.nmpc.NMPC` with the Riccati solver (no input limits) runs
one sample through one C function built here, ``nmpc_step(ctx, t, x, z, u, z_next)``:
the reference at ``t`` (a small library per reference, :func:`load_reference`), the
``Psi_k`` blocks of the exponential scheme (memoized in ``ctx`` by node time), the
stage linearizations ``Phi_k = I + Psi_k A_k``, ``Gam_k = Psi_k B_k diag(us)``, the
Riccati recursion and the forward sweep, the iteration of the uninitialized first
sample, the finiteness checks, the fallback and the shift. It is the same iterate as
:func:`workbench.controllers.nmpc.build.riccati_function` and
:func:`workbench.controllers.nmpc.build.psi_function` (equal to round-off): CasADi
generates only the model's ``f, df/dx, df/du``; the matrix algebra is hand-written C
with the sizes as compile-time constants, compiled with ``-O3`` through the verified
cache (:func:`workbench.integrators.cache.load_library`).

:class:`Kernel` is the loaded library: :meth:`Kernel.context` allocates and fills a
context (weights, parameters, solver settings, the reference function's address),
:meth:`Kernel.step`, :meth:`Kernel.gn_step` and :meth:`Kernel.psi` call it. The
context layout and the measured times are in docs/design/controllers.md.
"""

from __future__ import annotations

import ctypes
import hashlib

import casadi as ca
import numpy as np

from ...integrators import cache as codegen

__all__ = [
    "FLAGS",
    "STATUS_OK",
    "STATUS_NOT_CONVERGED",
    "STATUS_NON_FINITE",
    "Kernel",
    "model_function",
    "kernel_source",
    "reference_source",
    "load_kernel",
    "load_reference",
    "ConstantReferenceBlocks",
    "constant_reference",
]

FLAGS = ("-O3", "-ffp-contract=off")
"""gcc flags of the kernel and reference libraries (no fused multiply-add contraction,
so a machine with FMA computes the same products as the CasADi functions)."""

STATUS_OK = 0
"""Return code of a successful step."""

STATUS_NOT_CONVERGED = 1
"""Return code of a fallback: the iterations did not converge."""

STATUS_NON_FINITE = 2
"""Return code of a fallback: the Riccati step was not finite."""

_C_KERNEL = r"""
/* ---------------------------------------------------------------- NMPC kernel */
#include <math.h>
#include <string.h>
#include <stddef.h>

typedef int (*nmpc_ref_t)(double t, double *Xref, double *Uref);

typedef struct {
  double p[NP], wx[NX], q2[NX], us[NU], D[NX];
  double h, wN, tol;
  int max_iter, sqp, squarings, have_psi, iterations, const_ref;
  double t_prev;
  nmpc_ref_t ref;
  const casadi_real *marg[MODEL_SZ_ARG];
  casadi_real *mres[MODEL_SZ_RES];
  casadi_int miw[MODEL_SZ_IW + 1];
  casadi_real mw[MODEL_SZ_W + 1];
  double f[NX], A[NX * NX], B[NX * NU];
  double Psi[NH * NX * NX];
  double Xref[NX * (NH + 1)], Uref[NU * NH];
  double X0[NX * (NH + 1)], U0[NU * NH];
  double Xa[NX * (NH + 1)], Ua[NU * NH], Xb[NX * (NH + 1)], Ub[NU * NH];
  double Phi[NH * NX * NX], Gam[NH * NX * NU], c[NH * NX];
  double K[NH * NU * NX], kff[NH * NU];
} nmpc_ctx;

CASADI_SYMBOL_EXPORT size_t nmpc_ctx_size(void) { return sizeof(nmpc_ctx); }

CASADI_SYMBOL_EXPORT void nmpc_ctx_init(void *vctx, const double *p, const double *wx,
    double wN, const double *us, double h, const double *D, double tol, int max_iter,
    int sqp, int squarings, void *ref) {
  nmpc_ctx *c = (nmpc_ctx *)vctx;
  int i;
  memset(c, 0, sizeof(nmpc_ctx));
  for (i = 0; i < NP; ++i) c->p[i] = p[i];
  for (i = 0; i < NX; ++i) { c->wx[i] = wx[i]; c->q2[i] = wx[i] * wx[i]; c->D[i] = D[i]; }
  for (i = 0; i < NU; ++i) c->us[i] = us[i];
  c->h = h; c->wN = wN; c->tol = tol;
  c->max_iter = max_iter; c->sqp = sqp; c->squarings = squarings;
  c->ref = (nmpc_ref_t)ref;
  c->have_psi = 0;
}

/* a reference that does not depend on time: its blocks, held in the context */
CASADI_SYMBOL_EXPORT void nmpc_ctx_set_reference(void *vctx, const double *Xref,
                                                 const double *Uref) {
  nmpc_ctx *c = (nmpc_ctx *)vctx;
  memcpy(c->Xref, Xref, sizeof c->Xref);
  memcpy(c->Uref, Uref, sizeof c->Uref);
  c->const_ref = 1;
}

CASADI_SYMBOL_EXPORT int nmpc_iterations(const void *vctx) {
  return ((const nmpc_ctx *)vctx)->iterations;
}

/* f, A = df/dx, B = df/du at (x, u): dense, column-major */
static void model(nmpc_ctx *c, const double *x, const double *u) {
  c->marg[0] = x; c->marg[1] = u; c->marg[2] = c->p;
  c->mres[0] = c->f; c->mres[1] = c->A; c->mres[2] = c->B;
  nmpc_model(c->marg, c->mres, c->miw, c->mw, 0);
}

/* C = A B (m x k times k x n), column-major; sizes are constants after inlining */
static inline void mm(double *restrict C, const double *restrict A,
                      const double *restrict B, int m, int k, int n) {
  int i, j, l;
  for (j = 0; j < n; ++j) {
    double *cj = C + j * m;
    for (i = 0; i < m; ++i) cj[i] = 0;
    for (l = 0; l < k; ++l) {
      const double b = B[l + j * k];
      const double *al = A + l * m;
      for (i = 0; i < m; ++i) cj[i] += al[i] * b;
    }
  }
}

/* C = A' B with A k x m, B k x n (dot products of columns) */
static inline void mtm(double *restrict C, const double *restrict A,
                       const double *restrict B, int m, int k, int n) {
  int i, j, l;
  for (j = 0; j < n; ++j)
    for (i = 0; i < m; ++i) {
      double s = 0;
      for (l = 0; l < k; ++l) s += A[l + i * k] * B[l + j * k];
      C[i + j * m] = s;
    }
}

/* y = A x (m x n) */
static inline void mv(double *restrict y, const double *restrict A,
                      const double *restrict x, int m, int n) {
  int i, j;
  for (i = 0; i < m; ++i) y[i] = 0;
  for (j = 0; j < n; ++j)
    for (i = 0; i < m; ++i) y[i] += A[i + j * m] * x[j];
}

/* y = A' x (A m x n) */
static inline void mtv(double *restrict y, const double *restrict A,
                       const double *restrict x, int m, int n) {
  int i, j;
  for (j = 0; j < n; ++j) {
    double s = 0;
    for (i = 0; i < m; ++i) s += A[i + j * m] * x[i];
    y[j] = s;
  }
}

/* Psi = int_0^h exp(A s) ds at the mid-point of (xa, xb) and u (build.psi_function) */
static void psi_block(nmpc_ctx *c, const double *xa, const double *xb, const double *u,
                      double *restrict Psi) {
  double xm[NX], At[NX * NX], E[NX * NX], S[NX * NX], T[NX * NX], P[NX * NX];
  double tau = c->h;
  int i, j, s;
  for (i = 0; i < NX; ++i) xm[i] = 0.5 * (xa[i] + xb[i]);
  model(c, xm, u);
  for (s = 0; s < c->squarings; ++s) tau /= 2.0;
  for (j = 0; j < NX; ++j)
    for (i = 0; i < NX; ++i) At[i + j * NX] = c->A[i + j * NX] * c->D[j] / c->D[i] * tau;
  memset(E, 0, sizeof E);
  for (i = 0; i < NX; ++i) E[i * (NX + 1)] = 1.0;
  memcpy(S, E, sizeof E);
  for (j = 12; j > 0; --j) {  /* Horner: E = sum At^j/j!, S = sum At^j/(j+1)! */
    mm(T, At, E, NX, NX, NX);
    for (i = 0; i < NX * NX; ++i) E[i] = T[i] / j;
    for (i = 0; i < NX; ++i) E[i * (NX + 1)] += 1.0;
    mm(T, At, S, NX, NX, NX);
    for (i = 0; i < NX * NX; ++i) S[i] = T[i] / (j + 1);
    for (i = 0; i < NX; ++i) S[i * (NX + 1)] += 1.0;
  }
  for (i = 0; i < NX * NX; ++i) P[i] = S[i] * tau;
  for (s = 0; s < c->squarings; ++s) {
    mm(T, E, P, NX, NX, NX);
    for (i = 0; i < NX * NX; ++i) P[i] += T[i];
    mm(T, E, E, NX, NX, NX);
    memcpy(E, T, sizeof T);
  }
  for (j = 0; j < NX; ++j)
    for (i = 0; i < NX; ++i) Psi[i + j * NX] = P[i + j * NX] * c->D[i] / c->D[j];
}

CASADI_SYMBOL_EXPORT void nmpc_psi(void *vctx, const double *xa, const double *xb,
                                   const double *u, double *Psi) {
  psi_block((nmpc_ctx *)vctx, xa, xb, u, Psi);
}

/* the N blocks for the reference in c->Xref, c->Uref at t: shift the memo by one node
   when t is the previous t + h, keep it at the same t, recompute it otherwise */
static void update_psi(nmpc_ctx *c, double t) {
  int k, first = 0;
  if (c->have_psi && t == c->t_prev) first = NH;
  else if (c->have_psi && fabs(t - (c->t_prev + c->h)) <= 1e-6 * c->h) {
    memmove(c->Psi, c->Psi + NX * NX, sizeof(double) * NX * NX * (NH - 1));
    first = NH - 1;
  }
  for (k = first; k < NH; ++k)
    psi_block(c, c->Xref + k * NX, c->Xref + (k + 1) * NX, c->Uref + k * NU,
              c->Psi + k * NX * NX);
  c->have_psi = 1;
  c->t_prev = t;
}

/* dense LDL' of the SPD NU x NU matrix G (in place: L below the diagonal, D on it) */
static void ldl(double *G) {
  int i, j, l;
  for (j = 0; j < NU; ++j) {
    double d = G[j + j * NU];
    for (l = 0; l < j; ++l) d -= G[j + l * NU] * G[j + l * NU] * G[l + l * NU];
    G[j + j * NU] = d;
    for (i = j + 1; i < NU; ++i) {
      double s = G[i + j * NU];
      for (l = 0; l < j; ++l) s -= G[i + l * NU] * G[j + l * NU] * G[l + l * NU];
      G[i + j * NU] = s / d;
    }
  }
}

/* B <- -G^-1 B for n right-hand sides (B NU x n), G factored by ldl */
static void ldl_solve_neg(const double *G, double *B, int n) {
  int i, j, l;
  for (j = 0; j < n; ++j) {
    double *b = B + j * NU;
    for (i = 0; i < NU; ++i)
      for (l = 0; l < i; ++l) b[i] -= G[i + l * NU] * b[l];
    for (i = 0; i < NU; ++i) b[i] /= G[i + i * NU];
    for (i = NU - 1; i >= 0; --i)
      for (l = i + 1; l < NU; ++l) b[i] -= G[l + i * NU] * b[l];
    for (i = 0; i < NU; ++i) b[i] = -b[i];
  }
}

/* one Gauss-Newton step by the Riccati recursion (build.riccati_function);
   returns 0, or STATUS_NON_FINITE with Xn, Un unspecified */
static int gn(nmpc_ctx *c, const double *x0, const double *X, const double *U,
              const double *Xref, const double *Uref, const double *Psi,
              double *Xn, double *Un, double *step_out, double *defect_out) {
  double P[NX * NX], T[NX * NX], pk[NX], s[NX], PG[NX * NU];
  double G[NU * NU], R[NU * (NX + 1)], dx[NX], dxn[NX], dv[NU], tmp[NX];
  double defect = -INFINITY, step = -INFINITY;
  int i, j, k, ok = 1;
  for (k = 0; k < NH; ++k) {  /* stage linearizations */
    const double *xk = X + k * NX, *xk1 = X + (k + 1) * NX, *Pk = Psi + k * NX * NX;
    double *Phik = c->Phi + k * NX * NX, *Gamk = c->Gam + k * NX * NU, *ck = c->c + k * NX;
    model(c, xk, U + k * NU);
    mv(tmp, Pk, c->f, NX, NX);
    for (i = 0; i < NX; ++i) {
      double F = xk1[i] - xk[i] - tmp[i];
      ck[i] = -F;
      defect = fmax(defect, fabs(F * c->wx[i]));
    }
    mm(Phik, Pk, c->A, NX, NX, NX);
    for (i = 0; i < NX; ++i) Phik[i * (NX + 1)] += 1.0;
    mm(Gamk, Pk, c->B, NX, NX, NU);
    for (j = 0; j < NU; ++j)
      for (i = 0; i < NX; ++i) Gamk[i + j * NX] *= c->us[j];
  }
  /* backward sweep */
  memset(P, 0, sizeof P);
  for (i = 0; i < NX; ++i) {
    P[i * (NX + 1)] = c->wN * c->q2[i];
    pk[i] = c->wN * c->q2[i] * (X[i + NH * NX] - Xref[i + NH * NX]);
  }
  for (k = NH - 1; k >= 0; --k) {
    const double *Phik = c->Phi + k * NX * NX, *Gamk = c->Gam + k * NX * NU;
    const double *ck = c->c + k * NX;
    double *Kk = c->K + k * NU * NX, *kk = c->kff + k * NU;
    mm(PG, P, Gamk, NX, NX, NU);
    mtm(G, Gamk, PG, NU, NX, NU);
    for (i = 0; i < NU; ++i) G[i * (NU + 1)] += 1.0;
    mtm(R, PG, Phik, NU, NX, NX);                     /* Gux */
    mv(s, P, ck, NX, NX);
    for (i = 0; i < NX; ++i) s[i] += pk[i];
    mtv(R + NU * NX, Gamk, s, NX, NU);
    for (i = 0; i < NU; ++i)
      R[i + NU * NX] += (U[i + k * NU] - Uref[i + k * NU]) / c->us[i];
    ldl(G);
    memcpy(Kk, R, sizeof(double) * NU * NX);          /* keep Gux for the update */
    memcpy(kk, R + NU * NX, sizeof(double) * NU);
    ldl_solve_neg(G, Kk, NX);
    ldl_solve_neg(G, kk, 1);
    if (k > 0) {
      mm(T, P, Phik, NX, NX, NX);
      mtm(P, Phik, T, NX, NX, NX);
      for (i = 0; i < NX; ++i) P[i * (NX + 1)] += c->q2[i];
      mtm(T, R, Kk, NX, NU, NX);                       /* Gux' K */
      for (j = 0; j < NX; ++j)
        for (i = 0; i < NX; ++i) P[i + j * NX] += T[i + j * NX];
      for (j = 0; j < NX; ++j)
        for (i = 0; i < j; ++i) {
          double v = 0.5 * (P[i + j * NX] + P[j + i * NX]);
          P[i + j * NX] = v;
          P[j + i * NX] = v;
        }
      mtv(tmp, Phik, s, NX, NX);
      mtv(dx, R, kk, NU, NX);                          /* Gux' kff */
      for (i = 0; i < NX; ++i)
        pk[i] = c->q2[i] * (X[i + k * NX] - Xref[i + k * NX]) + tmp[i] + dx[i];
    }
  }
  /* forward sweep */
  for (i = 0; i < NX; ++i) { dx[i] = x0[i] - X[i]; Xn[i] = x0[i]; }
  for (k = 0; k < NH; ++k) {
    const double *Phik = c->Phi + k * NX * NX, *Gamk = c->Gam + k * NX * NU;
    mv(dv, c->K + k * NU * NX, dx, NU, NX);
    for (i = 0; i < NU; ++i) {
      dv[i] += c->kff[i + k * NU];
      step = fmax(step, fabs(dv[i]));
      Un[i + k * NU] = U[i + k * NU] + c->us[i] * dv[i];
      if (!isfinite(Un[i + k * NU])) ok = 0;
    }
    mv(dxn, Phik, dx, NX, NX);
    mv(tmp, Gamk, dv, NX, NU);
    for (i = 0; i < NX; ++i) {
      dx[i] = dxn[i] + tmp[i] + c->c[i + k * NX];
      Xn[i + (k + 1) * NX] = X[i + (k + 1) * NX] + dx[i];
      if (!isfinite(Xn[i + (k + 1) * NX])) ok = 0;
    }
  }
  for (i = 0; i < NX; ++i) if (!isfinite(Xn[i])) ok = 0;
  if (!isfinite(step)) ok = 0;
  *step_out = step;
  *defect_out = defect;
  return ok ? 0 : STATUS_NON_FINITE;
}

CASADI_SYMBOL_EXPORT int nmpc_gn(void *vctx, const double *x0, const double *X,
    const double *U, const double *Xref, const double *Uref, const double *Psi,
    double *Xn, double *Un, double *step_defect) {
  return gn((nmpc_ctx *)vctx, x0, X, U, Xref, Uref, Psi, Xn, Un, step_defect,
            step_defect + 1);
}

/* z = [flag; X(:); U(:)] with X NX x (NH+1), U NU x NH; z_next the plan shifted */
static void pack_shifted(double *z, const double *X, const double *U, double flag) {
  double *Xz = z + 1, *Uz = z + 1 + NX * (NH + 1);
  z[0] = flag;
  memcpy(Xz, X + NX, sizeof(double) * NX * NH);
  memcpy(Xz + NX * NH, X + NX * NH, sizeof(double) * NX);
  memcpy(Uz, U + NU, sizeof(double) * NU * (NH - 1));
  memcpy(Uz + NU * (NH - 1), U + NU * (NH - 1), sizeof(double) * NU);
}

/* one sample of NMPC.discrete_step (modes "rti" and "sqp") */
CASADI_SYMBOL_EXPORT int nmpc_step(void *vctx, double t, const double *x, const double *z,
                                   double *u, double *z_next) {
  nmpc_ctx *c = (nmpc_ctx *)vctx;
  double x0[NX], sd[2];
  double *Xc, *Uc, *Xw, *Uw, *sw;
  int i, it, n_iter, rti, initialized, status = STATUS_NOT_CONVERGED;
  initialized = z[0] > 0.5;
  for (i = 0; i < NX; ++i) x0[i] = x[i];
  memcpy(c->X0, z + 1, sizeof c->X0);
  memcpy(c->U0, z + 1 + NX * (NH + 1), sizeof c->U0);
  if (c->ref) {
    if (c->ref(t, c->Xref, c->Uref)) status = STATUS_NON_FINITE;
  } else if (!c->const_ref) {
    status = STATUS_NON_FINITE;
  }
  update_psi(c, t);
  rti = !c->sqp && initialized;
  n_iter = rti ? 1 : c->max_iter;
  Xc = c->X0; Uc = c->U0; Xw = c->Xa; Uw = c->Ua;
  c->iterations = 0;
  for (it = 0; it < n_iter && status != STATUS_NON_FINITE; ++it) {
    if (gn(c, x0, Xc, Uc, c->Xref, c->Uref, c->Psi, Xw, Uw, sd, sd + 1)) {
      status = STATUS_NON_FINITE;
      break;
    }
    c->iterations = it + 1;
    sw = Xc; Xc = Xw; Xw = (sw == c->X0) ? c->Xb : sw;
    sw = Uc; Uc = Uw; Uw = (sw == c->U0) ? c->Ub : sw;
    if (rti || (sd[0] <= c->tol && sd[1] <= c->tol)) { status = STATUS_OK; break; }
  }
  if (status == STATUS_OK) {
    for (i = 0; i < NU; ++i) u[i] = Uc[i];
    pack_shifted(z_next, Xc, Uc, 1.0);
  } else {
    for (i = 0; i < NU; ++i) u[i] = c->U0[i];
    pack_shifted(z_next, c->X0, c->U0, initialized ? 1.0 : 0.0);
  }
  return status;
}
"""

_C_REFERENCE = r"""
/* ---------------------------------------------------------------- reference */
CASADI_SYMBOL_EXPORT int nmpc_ref_eval(double t, double *Xref, double *Uref) {
  const casadi_real *arg[REF_SZ_ARG + 1];
  casadi_real *res[REF_SZ_RES + 1];
  casadi_int iw[REF_SZ_IW + 1];
  casadi_real w[REF_SZ_W + 1];
  arg[0] = &t;
  res[0] = Xref;
  res[1] = Uref;
  return nmpc_reference(arg, res, iw, w, 0);
}
"""

_LOADED: dict = {}


def model_function(plant) -> ca.Function:
    """``nmpc_model(x, u, p) -> (f, df/dx, df/du)`` of the nominal model, dense outputs."""
    nx, nu, npar = plant.n_states, plant.n_inputs, plant.n_params
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", npar)
    f = plant.dynamics(x, u, p)
    A = ca.densify(ca.jacobian(f, x))
    B = ca.densify(ca.jacobian(f, u))
    return ca.Function("nmpc_model", [x, u, p], [ca.densify(f), A, B])


def _generated(functions) -> str:
    gen = ca.CodeGenerator("nmpc_kernel.c", {"with_header": False})
    for fn in functions:
        gen.add(fn)
    return gen.dump()


def kernel_source(plant, horizon: int) -> str:
    """The C source of the kernel library for ``plant`` and horizon ``N``."""
    fn = model_function(plant)
    sizes = {
        "NX": plant.n_states,
        "NU": plant.n_inputs,
        "NP": plant.n_params,
        "NH": int(horizon),
        "MODEL_SZ_ARG": fn.sz_arg(),
        "MODEL_SZ_RES": fn.sz_res(),
        "MODEL_SZ_IW": fn.sz_iw(),
        "MODEL_SZ_W": fn.sz_w(),
        "STATUS_NOT_CONVERGED": STATUS_NOT_CONVERGED,
        "STATUS_NON_FINITE": STATUS_NON_FINITE,
        "STATUS_OK": STATUS_OK,
    }
    defines = "".join(f"#define {k} {v}\n" for k, v in sizes.items())
    return _generated([fn]) + "\n" + defines + _C_KERNEL


def reference_source(fn: ca.Function) -> str:
    """The C source of a reference library: ``nmpc_ref_eval(t, Xref, Uref)`` from the
    NMPC's reference function ``t -> (Xref, Uref)`` (:meth:`.NMPC._reference_fn`)."""
    t = ca.SX.sym("t")
    Xr, Ur = fn(t)
    dense = ca.Function("nmpc_reference", [t], [ca.densify(Xr), ca.densify(Ur)])
    sizes = {
        "REF_SZ_ARG": dense.sz_arg(),
        "REF_SZ_RES": dense.sz_res(),
        "REF_SZ_IW": dense.sz_iw(),
        "REF_SZ_W": dense.sz_w(),
    }
    defines = "".join(f"#define {k} {v}\n" for k, v in sizes.items())
    return _generated([dense]) + "\n" + defines + _C_REFERENCE


def _load(src: str, name: str, cache_dir):
    """A verified library from the cache (compiled once), or None; loaded once a process."""
    if codegen.compiler() is None:
        return None
    key = (hashlib.sha256(src.encode()).hexdigest(), None if cache_dir is None else str(cache_dir))
    lib = _LOADED.get(key)
    if lib is None:  # a failure is not remembered: the environment may change
        lib = codegen.load_library(src, name, ctypes.PyDLL, flags=FLAGS, folder=cache_dir)
        if lib is not None:
            _LOADED[key] = lib
    return lib


_dp = ctypes.c_void_p


class Kernel:
    """The loaded kernel library of one model and horizon.

    Parameters
    ----------
    lib : ctypes.PyDLL
        The library (:func:`load_kernel`).
    nx, nu, horizon : int
        Its sizes.
    """

    def __init__(self, lib, nx: int, nu: int, horizon: int):
        self.lib = lib
        self.nx, self.nu, self.horizon = nx, nu, horizon
        lib.nmpc_ctx_size.restype = ctypes.c_size_t
        lib.nmpc_ctx_size.argtypes = []
        lib.nmpc_ctx_init.restype = None
        lib.nmpc_ctx_init.argtypes = [_dp, _dp, _dp, ctypes.c_double, _dp, ctypes.c_double]
        lib.nmpc_ctx_init.argtypes += [_dp, ctypes.c_double] + [ctypes.c_int] * 3 + [_dp]
        lib.nmpc_step.restype = ctypes.c_int
        lib.nmpc_step.argtypes = [_dp, ctypes.c_double, _dp, _dp, _dp, _dp]
        lib.nmpc_gn.restype = ctypes.c_int
        lib.nmpc_gn.argtypes = [_dp] * 10
        lib.nmpc_psi.restype = None
        lib.nmpc_psi.argtypes = [_dp] * 5
        lib.nmpc_ctx_set_reference.restype = None
        lib.nmpc_ctx_set_reference.argtypes = [_dp] * 3
        lib.nmpc_iterations.restype = ctypes.c_int
        lib.nmpc_iterations.argtypes = [_dp]
        self.ctx_bytes = int(lib.nmpc_ctx_size())
        self.step_address = ctypes.cast(lib.nmpc_step, ctypes.c_void_p).value
        self._step = lib.nmpc_step

    def context(self, p, wx, wN, us, h, balance, tol, max_iter, sqp, squarings, ref=None):
        """A new context (a NumPy buffer; its ``ctypes.data`` is the ``ctx`` pointer).

        ``ref`` is a reference library (:func:`load_reference`) or None (a context for
        :meth:`gn_step` and :meth:`psi` only).
        """
        buf = np.zeros((self.ctx_bytes + 7) // 8 + 8, dtype=np.float64)
        addr = buf.ctypes.data

        def arr(v):
            return np.ascontiguousarray(v, dtype=np.float64)

        keep = [arr(p), arr(wx), arr(us), arr(balance)]
        table = isinstance(ref, ConstantReferenceBlocks)
        ref_addr = None
        if ref is not None and not table:
            ref_addr = ctypes.cast(ref.nmpc_ref_eval, ctypes.c_void_p).value
        self.lib.nmpc_ctx_init(
            addr,
            keep[0].ctypes.data,
            keep[1].ctypes.data,
            float(wN),
            keep[2].ctypes.data,
            float(h),
            keep[3].ctypes.data,
            float(tol),
            int(max_iter),
            1 if sqp else 0,
            int(squarings),
            ref_addr,
        )
        if table:
            self.lib.nmpc_ctx_set_reference(addr, ref.Xref.ctypes.data, ref.Uref.ctypes.data)
        return buf

    def step(self, ctx, t, x, z, u, z_next) -> int:
        """``nmpc_step`` on contiguous float64 arrays; its return code."""
        return self._step(ctx.ctypes.data, t, x.ctypes.data, z.ctypes.data, u.ctypes.data,
                          z_next.ctypes.data)  # fmt: skip

    def iterations(self, ctx) -> int:
        """Gauss-Newton iterations of the context's last step."""
        return int(self.lib.nmpc_iterations(ctx.ctypes.data))

    def gn_step(self, ctx, x0, X, U, Xref, Uref, Psi):
        """One Gauss-Newton step: ``(X_next, U_next, step, defect, code)`` (code 0 or
        :data:`STATUS_NON_FINITE`)."""
        N, nx, nu = self.horizon, self.nx, self.nu
        ins = [np.asfortranarray(a, dtype=np.float64) for a in (x0, X, U, Xref, Uref, Psi)]
        if ins[5].shape != (nx, nx * N):
            raise ValueError(f"Psi must be {nx} x {nx * N}, got {ins[5].shape}")
        Xn = np.empty((nx, N + 1), order="F")
        Un = np.empty((nu, N), order="F")
        sd = np.empty(2)
        code = self.lib.nmpc_gn(
            ctx.ctypes.data, *[a.ctypes.data for a in ins], Xn.ctypes.data, Un.ctypes.data,
            sd.ctypes.data,
        )  # fmt: skip
        return Xn, Un, float(sd[0]), float(sd[1]), int(code)

    def psi(self, ctx, xa, xb, u):
        """``Psi`` of the exponential scheme at the mid-point of ``xa, xb`` (nx x nx)."""
        ins = [np.ascontiguousarray(a, dtype=np.float64).ravel() for a in (xa, xb, u)]
        out = np.empty((self.nx, self.nx), order="F")
        self.lib.nmpc_psi(ctx.ctypes.data, *[a.ctypes.data for a in ins], out.ctypes.data)
        return out


def load_kernel(plant, horizon: int, cache_dir=None) -> Kernel | None:
    """The kernel library of ``plant`` (its ``dynamics``) and ``horizon``, or None when
    nothing can be compiled (no compiler, ``WORKBENCH_COMPILE=0``, a failed build)."""
    lib = _load(kernel_source(plant, horizon), f"nmpc_kernel_N{int(horizon)}", cache_dir)
    if lib is None:
        return None
    return Kernel(lib, plant.n_states, plant.n_inputs, int(horizon))


class ConstantReferenceBlocks:
    """The blocks ``Xref, Uref`` of a reference that does not depend on time (a set point).

    Held in the kernel's context (``nmpc_ctx_set_reference``) instead of a compiled
    reference library, so an analysis over many set points compiles nothing per point.
    """

    def __init__(self, Xref, Uref) -> None:
        self.Xref = np.asfortranarray(Xref, dtype=np.float64)
        self.Uref = np.asfortranarray(Uref, dtype=np.float64)


def constant_reference(fn: ca.Function) -> ConstantReferenceBlocks | None:
    """``fn``'s blocks if ``fn(t) -> (Xref, Uref)`` does not depend on ``t``, else None."""
    t = ca.SX.sym("t")
    try:
        Xr, Ur = fn(t)
    except RuntimeError:
        return None
    if ca.depends_on(ca.vertcat(ca.vec(Xr), ca.vec(Ur)), t):
        return None
    Xn, Un = fn(0.0)
    return ConstantReferenceBlocks(np.asarray(Xn), np.asarray(Un))


def load_reference(fn: ca.Function, cache_dir=None):
    """The reference library of the NMPC's reference function ``fn``, or None.

    A reference that does not depend on time gives its :class:`ConstantReferenceBlocks`
    (nothing compiled).
    """
    blocks = constant_reference(fn)
    if blocks is not None:
        return blocks
    try:
        src = reference_source(fn)
    except RuntimeError:  # a function CasADi cannot generate C for
        return None
    lib = _load(src, "nmpc_reference", cache_dir)
    if lib is None:
        return None
    lib.nmpc_ref_eval.restype = ctypes.c_int
    lib.nmpc_ref_eval.argtypes = [ctypes.c_double, _dp, _dp]
    return lib
