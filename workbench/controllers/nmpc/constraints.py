"""The constrained NMPC kernel: input, input-rate and soft state bounds solved in C by DAQP.

:class:`~workbench.controllers.nmpc.NMPC` with limits runs each sample through one C
function built here, ``nmpcc_step(ctx, t, x, z, u, z_next)``, with the signature of the
unconstrained kernel's ``nmpc_step`` (:mod:`.kernel`, whose source it extends: model,
``Psi_k`` memo, reference, shift). One Gauss-Newton iteration: the stage linearizations,
condensing in the scaled input steps ``dv`` (``NU N`` variables), the QP::

    min 1/2 dv' H dv + g' dv
    s.t. (lbu - U_k) / us <= dv_k <= (ubu - U_k) / us            (hard)
         |U_k + us dv_k - U_{k-1} - us dv_{k-1}| <= rate Ts       (hard, k >= 1)
         |U_0 + us dv_0 - u_prev| <= rate Ts                      (hard, a simple bound)
         lbx_i <= X_k,i + a_k,i + S_k[i, :] dv <= ubx_i           (soft, exact L1 penalty)

solved by DAQP (:mod:`.qp`) on a workspace set up once per context, updated and solved
warm from the previous working set each iteration, then the plan expanded. With rate
limits the controller state carries the applied input after the plan (``u_prev``).

:class:`ConstrainedKernel` is the library bound to one :class:`Bounds`, with the methods
of :class:`.kernel.Kernel` the NMPC calls plus :meth:`ConstrainedKernel.qp_data` (an
iteration's QP, for the check against ``casadi.conic``); :func:`validate_options` and
:func:`kernel_for` are the NMPC's hooks. The formulation, the checks and the measured
numbers are in docs/design/nmpc_constraints.md.
"""

from __future__ import annotations

import ctypes
import math
import weakref
from dataclasses import dataclass

import numpy as np

from ...params import ConfigurationError
from . import kernel as c_kernel
from . import qp as daqp

__all__ = [
    "STATUS_QP_FAILED",
    "validate_options",
    "has_constraints",
    "kernel_for",
    "require_kernel",
    "Bounds",
    "ConstrainedKernel",
    "constrained_source",
    "load_constrained_kernel",
]

STATUS_QP_FAILED = 3
"""Return code of a fallback: DAQP did not solve the QP."""

_C_CONSTRAINED = r"""
/* ------------------------------------------------- constrained NMPC kernel (DAQP) */
#include <stdlib.h>
#define NV (NU * NH)
#define NZ0 (1 + NX * (NH + 1) + NU * NH)
#define NAMAX (NX * NH + NU * NH)

typedef struct {
  nmpc_ctx b;
  double lbu[NU], ubu[NU], rate[NU], lbx[NX], ubx[NX];
  int nsb, sidx[NX], have_rate, nA, m, ready, qp_exit, qp_iter;
  double soft_w, soft_rho;
  double H[NV * NV], f[NV], A[NAMAX * NV], bu[NV + NAMAX], bl[NV + NAMAX];
  int sense[NV + NAMAX];
  double soft_rhos[NV + NAMAX], soft_ws[NV + NAMAX];
  double a[NX * (NH + 1)], S[NH * NX * NU], L[NX * NU], lam[NX], dv[NV];
  DAQPProblem qp;
  DAQPSettings settings;
  DAQPWorkspace work;
  DAQPResult res;
  double x_out[NV], lam_out[NV + NAMAX];
} nmpcc_ctx;

CASADI_SYMBOL_EXPORT size_t nmpcc_ctx_size(void) { return sizeof(nmpcc_ctx); }

/* bounds: lbu, ubu (NU); rate (NU, per sample; <= 0 or inf: none); nsb bounded states
   sidx with lbx, ubx; soft penalty weights. Sets up the DAQP workspace. */
CASADI_SYMBOL_EXPORT int nmpcc_ctx_bounds(void *vctx, const double *lbu, const double *ubu,
    const double *rate, int nsb, const int *sidx, const double *lbx, const double *ubx,
    double soft_w, double soft_rho, double primal_tol) {
  nmpcc_ctx *c = (nmpcc_ctx *)vctx;
  int i, k, r = 0;
  if (nsb < 0 || nsb > NX) return -100;
  for (i = 0; i < NU; ++i) { c->lbu[i] = lbu[i]; c->ubu[i] = ubu[i]; c->rate[i] = rate[i]; }
  c->have_rate = 0;
  for (i = 0; i < NU; ++i) if (rate[i] > 0 && isfinite(rate[i])) c->have_rate = 1;
  c->nsb = nsb;
  for (i = 0; i < nsb; ++i) { c->sidx[i] = sidx[i]; c->lbx[i] = lbx[i]; c->ubx[i] = ubx[i]; }
  c->soft_w = soft_w; c->soft_rho = soft_rho;
  c->nA = nsb * NH + (c->have_rate ? NU * (NH - 1) : 0);
  c->m = NV + c->nA;
  memset(c->sense, 0, sizeof c->sense);
  for (k = 0; k < NH; ++k)
    for (i = 0; i < nsb; ++i) c->sense[NV + r++] = DAQP_SOFT;
  for (i = 0; i < NV * NV; ++i) c->H[i] = 0;
  for (i = 0; i < NV; ++i) { c->H[i * (NV + 1)] = 1.0; c->f[i] = 0; }
  for (i = 0; i < c->m; ++i) { c->bu[i] = DAQP_INF; c->bl[i] = -DAQP_INF; }
  memset(c->A, 0, sizeof c->A);
  c->qp.n = NV; c->qp.m = c->m; c->qp.ms = NV;
  c->qp.H = c->H; c->qp.f = c->f; c->qp.A = c->A;
  c->qp.bupper = c->bu; c->qp.blower = c->bl; c->qp.sense = c->sense;
  c->qp.break_points = NULL; c->qp.nh = 0; c->qp.problem_type = 0;
  daqp_default_settings(&c->settings);
  c->settings.primal_tol = primal_tol;
  c->settings.w_soft = soft_w;
  c->settings.rho_soft = soft_rho;
  c->settings.eq_reduction = DAQP_EQ_REDUCTION_OFF;
  memset(&c->work, 0, sizeof c->work);
  c->work.settings = &c->settings;
  if (setup_daqp(&c->qp, &c->work, NULL) < 0) return -101;
  /* the soft rows' weights per constraint, in the QP's own units (DAQP rescales them
     with the rows it normalizes) */
  for (i = 0; i < c->m; ++i) {
    const int soft = (c->sense[i] & DAQP_SOFT) != 0;
    c->soft_rhos[i] = soft ? soft_rho : 0.0;
    c->soft_ws[i] = soft ? soft_w : 0.0;
  }
  if (nsb > 0 && !daqp_set_soft_weights(&c->work, c->soft_rhos, c->soft_rhos, c->soft_ws,
                                        c->soft_ws)) return -102;
  c->res.x = c->x_out;
  c->res.lam = c->lam_out;
  c->ready = 1;
  return 0;
}

CASADI_SYMBOL_EXPORT void nmpcc_ctx_free(void *vctx) {
  nmpcc_ctx *c = (nmpcc_ctx *)vctx;
  if (c->ready) {
    c->work.settings = NULL;   /* ours, not DAQP's to free */
    free_daqp_workspace(&c->work);
    free_daqp_ldp(&c->work);
    c->ready = 0;
  }
}

CASADI_SYMBOL_EXPORT int nmpcc_qp_info(const void *vctx, int *out) {
  const nmpcc_ctx *c = (const nmpcc_ctx *)vctx;
  out[0] = c->qp_exit; out[1] = c->qp_iter; out[2] = c->m; out[3] = c->nA;
  return 0;
}

/* the QP of the last iteration: H (NV x NV), f, A (nA x NV, row-major), bl, bu (m), dv */
CASADI_SYMBOL_EXPORT void nmpcc_qp_data(const void *vctx, double *H, double *f, double *A,
    double *bl, double *bu, double *dv) {
  const nmpcc_ctx *c = (const nmpcc_ctx *)vctx;
  memcpy(H, c->H, sizeof c->H);
  memcpy(f, c->f, sizeof c->f);
  memcpy(A, c->A, sizeof(double) * c->nA * NV);
  memcpy(bl, c->bl, sizeof(double) * c->m);
  memcpy(bu, c->bu, sizeof(double) * c->m);
  memcpy(dv, c->dv, sizeof c->dv);
}

/* one Gauss-Newton step with the constrained QP: 0, STATUS_NON_FINITE or STATUS_QP_FAILED */
/* linearization and condensing at the plan (H, f, the state rows); the largest defect */
static double condense(nmpcc_ctx *cc, const double *x0, const double *X, const double *U,
                       const double *Xref, const double *Uref, const double *Psi) {
  nmpc_ctx *c = &cc->b;
  double tmp[NX], T[NX * NU];
  double defect = -INFINITY;
  int i, j, k, l;
  const int nsb = cc->nsb;
  for (k = 0; k < NH; ++k) {  /* stage linearizations (as the Riccati kernel) */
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
  /* free response a_k: a_0 = x0 - X_0, a_{k+1} = Phi_k a_k + c_k */
  for (i = 0; i < NX; ++i) cc->a[i] = x0[i] - X[i];
  for (k = 0; k < NH; ++k) {
    mv(tmp, c->Phi + k * NX * NX, cc->a + k * NX, NX, NX);
    for (i = 0; i < NX; ++i) cc->a[i + (k + 1) * NX] = tmp[i] + c->c[i + k * NX];
  }
  /* gradient: lam_N = Q_N e_N, lam_k = Q_k e_k + Phi_k' lam_{k+1}; g_j = r_j + Gam_j' lam_{j+1} */
  for (i = 0; i < NX; ++i)
    cc->lam[i] = c->wN * c->q2[i] * (X[i + NH * NX] + cc->a[i + NH * NX] - Xref[i + NH * NX]);
  for (k = NH - 1; k >= 0; --k) {
    double *fk = cc->f + k * NU;
    mtv(fk, c->Gam + k * NX * NU, cc->lam, NX, NU);
    for (i = 0; i < NU; ++i) fk[i] += (U[i + k * NU] - Uref[i + k * NU]) / c->us[i];
    if (k > 0) {
      mtv(tmp, c->Phi + k * NX * NX, cc->lam, NX, NX);
      for (i = 0; i < NX; ++i)
        cc->lam[i] = tmp[i] + c->q2[i] * (X[i + k * NX] + cc->a[i + k * NX] - Xref[i + k * NX]);
    }
  }
  /* Hessian and state rows, column block j: S_{j+1,j} = Gam_j, S_{k+1,j} = Phi_k S_{k,j};
     L_N = Q_N S_N, L_k = Q_k S_k + Phi_k' L_{k+1}; H_{ij} = Gam_i' L_{i+1} (i >= j) */
  for (j = 0; j < NH; ++j) {
    double *S = cc->S;  /* S + (k - j - 1) NX NU holds S_{k,j}, k = j+1..NH */
    memcpy(S, c->Gam + j * NX * NU, sizeof(double) * NX * NU);
    for (k = j + 1; k < NH; ++k)
      mm(S + (k - j) * NX * NU, c->Phi + k * NX * NX, S + (k - j - 1) * NX * NU, NX, NX, NU);
    for (k = j + 1; k <= NH; ++k) {  /* rows of the bounded states at node k */
      const double *Sk = S + (k - j - 1) * NX * NU;
      for (l = 0; l < nsb; ++l) {
        double *row = cc->A + ((k - 1) * nsb + l) * NV + j * NU;
        for (i = 0; i < NU; ++i) row[i] = Sk[cc->sidx[l] + i * NX];
      }
    }
    {
      const double *SN = S + (NH - j - 1) * NX * NU;
      for (l = 0; l < NU; ++l)
        for (i = 0; i < NX; ++i) cc->L[i + l * NX] = c->wN * c->q2[i] * SN[i + l * NX];
    }
    for (k = NH - 1; k >= j; --k) {
      /* H_{k,j} = Gam_k' L_{k+1} */
      mtm(T, c->Gam + k * NX * NU, cc->L, NU, NX, NU);
      for (l = 0; l < NU; ++l)
        for (i = 0; i < NU; ++i) {
          double v = T[i + l * NU] + (k == j && i == l ? 1.0 : 0.0);
          cc->H[(k * NU + i) + (j * NU + l) * NV] = v;
          cc->H[(j * NU + l) + (k * NU + i) * NV] = v;
        }
      if (k > j) {
        const double *Sk = S + (k - j - 1) * NX * NU;
        mtm(T, c->Phi + k * NX * NX, cc->L, NX, NX, NU);
        for (l = 0; l < NU; ++l)
          for (i = 0; i < NX; ++i)
            cc->L[i + l * NX] = T[i + l * NX] + c->q2[i] * Sk[i + l * NX];
      }
    }
  }
  return defect;
}

static int gnq(nmpcc_ctx *cc, const double *x0, const double *X, const double *U,
               const double *Xref, const double *Uref, const double *Psi,
               const double *lbu, const double *ubu, const double *uprev,
               double *Xn, double *Un, double *step_out, double *defect_out) {
  nmpc_ctx *c = &cc->b;
  double e[NX], dx[NX], dxn[NX];
  double defect, step = -INFINITY;
  int i, k, l, ok = 1, r, flag;
  const int nsb = cc->nsb;
  defect = condense(cc, x0, X, U, Xref, Uref, Psi);
  /* bounds */
  for (k = 0; k < NH; ++k)
    for (i = 0; i < NU; ++i) {
      const double uk = U[i + k * NU];
      cc->bl[k * NU + i] = isfinite(lbu[i]) ? (lbu[i] - uk) / c->us[i] : -DAQP_INF;
      cc->bu[k * NU + i] = isfinite(ubu[i]) ? (ubu[i] - uk) / c->us[i] : DAQP_INF;
      if (k == 0 && uprev && cc->rate[i] > 0 && isfinite(cc->rate[i])) {
        /* the rate bound of the first input against the applied one: a simple bound */
        const double lo = (uprev[i] - cc->rate[i] - uk) / c->us[i];
        const double hi = (uprev[i] + cc->rate[i] - uk) / c->us[i];
        if (lo > cc->bl[i]) cc->bl[i] = lo;
        if (hi < cc->bu[i]) cc->bu[i] = hi;
      }
    }
  r = NV;
  for (k = 1; k <= NH; ++k)
    for (l = 0; l < nsb; ++l, ++r) {
      const int s = cc->sidx[l];
      const double xk = X[s + k * NX] + cc->a[s + k * NX];
      cc->bl[r] = isfinite(cc->lbx[l]) ? cc->lbx[l] - xk : -DAQP_INF;
      cc->bu[r] = isfinite(cc->ubx[l]) ? cc->ubx[l] - xk : DAQP_INF;
    }
  if (cc->have_rate) {
    for (k = 1; k < NH; ++k)
      for (i = 0; i < NU; ++i, ++r) {
        double *row = cc->A + (r - NV) * NV;
        const double du = U[i + k * NU] - U[i + (k - 1) * NU];
        memset(row, 0, sizeof(double) * NV);
        row[k * NU + i] = c->us[i];
        row[(k - 1) * NU + i] = -c->us[i];
        if (cc->rate[i] > 0 && isfinite(cc->rate[i])) {
          cc->bl[r] = -cc->rate[i] - du;
          cc->bu[r] = cc->rate[i] - du;
        } else {
          cc->bl[r] = -DAQP_INF;
          cc->bu[r] = DAQP_INF;
        }
      }
  }
  for (i = 0; i < NV; ++i) if (!isfinite(cc->f[i])) ok = 0;
  if (!ok) { *step_out = INFINITY; *defect_out = defect; return STATUS_NON_FINITE; }
  flag = daqp_update_ldp(DAQP_UPDATE_Rinv + DAQP_UPDATE_M + DAQP_UPDATE_v + DAQP_UPDATE_d,
                         &cc->work, &cc->qp);
  if (flag < 0) {
    cc->qp_exit = flag; cc->qp_iter = 0;
    *step_out = INFINITY; *defect_out = defect;
    return STATUS_QP_FAILED;
  }
  daqp_solve(&cc->res, &cc->work);
  cc->qp_exit = cc->res.exitflag;
  cc->qp_iter = cc->res.iter;
  if (cc->res.exitflag <= 0) {
    /* forget the working set: the next solve starts cold */
    for (i = 0; i < cc->m; ++i) cc->work.sense[i] &= ~DAQP_ACTIVE;
    *step_out = INFINITY; *defect_out = defect;
    return STATUS_QP_FAILED;
  }
  memcpy(cc->dv, cc->x_out, sizeof cc->dv);
  /* expansion */
  for (i = 0; i < NX; ++i) { dx[i] = x0[i] - X[i]; Xn[i] = x0[i]; }
  for (k = 0; k < NH; ++k) {
    const double *dvk = cc->dv + k * NU;
    for (i = 0; i < NU; ++i) {
      double un = U[i + k * NU] + c->us[i] * dvk[i];
      step = fmax(step, fabs(dvk[i]));
      if (un < lbu[i]) un = lbu[i];
      if (un > ubu[i]) un = ubu[i];
      if (k == 0 && uprev && cc->rate[i] > 0 && isfinite(cc->rate[i])) {
        if (un < uprev[i] - cc->rate[i]) un = uprev[i] - cc->rate[i];
        if (un > uprev[i] + cc->rate[i]) un = uprev[i] + cc->rate[i];
      }
      Un[i + k * NU] = un;
      if (!isfinite(un)) ok = 0;
    }
    mv(dxn, c->Phi + k * NX * NX, dx, NX, NX);
    mv(e, c->Gam + k * NX * NU, dvk, NX, NU);
    for (i = 0; i < NX; ++i) {
      dx[i] = dxn[i] + e[i] + c->c[i + k * NX];
      Xn[i + (k + 1) * NX] = X[i + (k + 1) * NX] + dx[i];
      if (!isfinite(Xn[i + (k + 1) * NX])) ok = 0;
    }
  }
  if (!isfinite(step)) ok = 0;
  *step_out = step;
  *defect_out = defect;
  return ok ? 0 : STATUS_NON_FINITE;
}

CASADI_SYMBOL_EXPORT int nmpcc_gn(void *vctx, const double *x0, const double *X,
    const double *U, const double *Xref, const double *Uref, const double *Psi,
    const double *lbu, const double *ubu, double *Xn, double *Un, double *step_defect) {
  nmpcc_ctx *cc = (nmpcc_ctx *)vctx;
  if (!cc->ready) return STATUS_QP_FAILED;
  return gnq(cc, x0, X, U, Xref, Uref, Psi, lbu, ubu, NULL, Xn, Un, step_defect,
             step_defect + 1);
}

/* one sample (the constrained nmpc_step) */
CASADI_SYMBOL_EXPORT int nmpcc_step(void *vctx, double t, const double *x, const double *z,
                                    double *u, double *z_next) {
  nmpcc_ctx *cc = (nmpcc_ctx *)vctx;
  nmpc_ctx *c = &cc->b;
  double x0[NX], sd[2], up[NU];
  double *Xc, *Uc, *Xw, *Uw, *sw;
  const double *uprev = NULL;
  int i, it, n_iter, rti, initialized, code, status = STATUS_NOT_CONVERGED;
  initialized = z[0] > 0.5;
  if (cc->have_rate) {  /* z = [plan; the input applied at the previous sample] */
    for (i = 0; i < NU; ++i) up[i] = z[NZ0 + i];
    uprev = up;
  }
  for (i = 0; i < NX; ++i) x0[i] = x[i];
  memcpy(c->X0, z + 1, sizeof c->X0);
  memcpy(c->U0, z + 1 + NX * (NH + 1), sizeof c->U0);
  if (!cc->ready) status = STATUS_QP_FAILED;
  else if (c->ref) {
    if (c->ref(t, c->Xref, c->Uref)) status = STATUS_NON_FINITE;
  } else if (!c->const_ref) {
    status = STATUS_NON_FINITE;
  }
  if (status == STATUS_NOT_CONVERGED) update_psi(c, t);
  rti = !c->sqp && initialized;
  n_iter = rti ? 1 : c->max_iter;
  Xc = c->X0; Uc = c->U0; Xw = c->Xa; Uw = c->Ua;
  c->iterations = 0;
  for (it = 0; it < n_iter && status == STATUS_NOT_CONVERGED; ++it) {
    code = gnq(cc, x0, Xc, Uc, c->Xref, c->Uref, c->Psi, cc->lbu, cc->ubu, uprev, Xw, Uw, sd,
               sd + 1);
    if (code) { status = code; break; }
    c->iterations = it + 1;
    sw = Xc; Xc = Xw; Xw = (sw == c->X0) ? c->Xb : sw;
    sw = Uc; Uc = Uw; Uw = (sw == c->U0) ? c->Ub : sw;
    if (rti || (sd[0] <= c->tol && sd[1] <= c->tol)) { status = STATUS_OK; break; }
  }
  if (status == STATUS_OK) {
    for (i = 0; i < NU; ++i) u[i] = Uc[i];
    pack_shifted(z_next, Xc, Uc, 1.0);
  } else {
    for (i = 0; i < NU; ++i) {  /* the previous plan, within the bounds */
      double v = c->U0[i];
      if (v < cc->lbu[i]) v = cc->lbu[i];
      if (v > cc->ubu[i]) v = cc->ubu[i];
      if (uprev && cc->rate[i] > 0 && isfinite(cc->rate[i])) {
        if (v < uprev[i] - cc->rate[i]) v = uprev[i] - cc->rate[i];
        if (v > uprev[i] + cc->rate[i]) v = uprev[i] + cc->rate[i];
      }
      u[i] = v;
    }
    pack_shifted(z_next, c->X0, c->U0, initialized ? 1.0 : 0.0);
  }
  if (cc->have_rate) for (i = 0; i < NU; ++i) z_next[NZ0 + i] = u[i];
  return status;
}
"""


@dataclass(frozen=True)
class Bounds:
    """The bounds of the constrained kernel (physical units; ``inf`` for none).

    Attributes
    ----------
    lbu, ubu : tuple of float
        Input bounds (``n_inputs``).
    rate : tuple of float
        Largest change of each input from one sample to the next (``inf``: none).
    state_index : tuple of int
        Indices of the bounded states (soft bounds).
    lbx, ubx : tuple of float
        Their bounds.
    soft_weight : float
        Exact (L1) penalty per unit of a soft bound's violation, in cost units.
    soft_rho : float
        Inverse of the quadratic penalty of a violation.
    """

    lbu: tuple
    ubu: tuple
    rate: tuple
    state_index: tuple = ()
    lbx: tuple = ()
    ubx: tuple = ()
    soft_weight: float = 1e7
    soft_rho: float = 1e2


def constrained_source(plant, horizon: int, daqp_header: str) -> str:
    """The C source of the constrained kernel for ``plant`` and horizon ``N``."""
    defines = f"#define STATUS_QP_FAILED {STATUS_QP_FAILED}\n"
    return (
        daqp_header
        + "\n"
        + c_kernel.kernel_source(plant, horizon)
        + "\n"
        + defines
        + _C_CONSTRAINED
    )


_dp = ctypes.c_void_p


class _Lib:
    """The loaded constrained-kernel library (one per model and horizon)."""

    def __init__(self, lib, nx, nu, horizon):
        self.lib = lib
        self.base = c_kernel.Kernel(lib, nx, nu, horizon)
        lib.nmpcc_ctx_size.restype = ctypes.c_size_t
        lib.nmpcc_ctx_size.argtypes = []
        lib.nmpcc_ctx_bounds.restype = ctypes.c_int
        lib.nmpcc_ctx_bounds.argtypes = [_dp, _dp, _dp, _dp, ctypes.c_int, _dp, _dp, _dp]
        lib.nmpcc_ctx_bounds.argtypes += [ctypes.c_double] * 3
        lib.nmpcc_ctx_free.restype = None
        lib.nmpcc_ctx_free.argtypes = [_dp]
        lib.nmpcc_qp_info.restype = ctypes.c_int
        lib.nmpcc_qp_info.argtypes = [_dp, _dp]
        lib.nmpcc_qp_data.restype = None
        lib.nmpcc_qp_data.argtypes = [_dp] * 7
        lib.nmpcc_gn.restype = ctypes.c_int
        lib.nmpcc_gn.argtypes = [_dp] * 12
        lib.nmpcc_step.restype = ctypes.c_int
        lib.nmpcc_step.argtypes = [_dp, ctypes.c_double, _dp, _dp, _dp, _dp]
        self.ctx_bytes = int(lib.nmpcc_ctx_size())
        self.step_address = ctypes.cast(lib.nmpcc_step, ctypes.c_void_p).value


class ConstrainedKernel:
    """The constrained kernel library bound to one :class:`Bounds`.

    The interface of :class:`.kernel.Kernel` (what the NMPC calls), with contexts that
    hold a DAQP workspace (freed with the context's buffer).
    """

    constrained = True
    extra_status = ((STATUS_QP_FAILED, "qp failed: daqp"),)

    def __init__(self, lib: _Lib, bounds: Bounds, primal_tol: float = 1e-9):
        self._lib = lib
        self.lib = lib.lib
        self.nx, self.nu, self.horizon = lib.base.nx, lib.base.nu, lib.base.horizon
        self.bounds = bounds
        self.primal_tol = float(primal_tol)
        self.step_address = lib.step_address
        self._step = lib.lib.nmpcc_step
        b = bounds
        self._arrays = [
            np.ascontiguousarray(b.lbu, dtype=np.float64),
            np.ascontiguousarray(b.ubu, dtype=np.float64),
            np.ascontiguousarray(b.rate, dtype=np.float64),
            np.ascontiguousarray(b.state_index, dtype=np.intc),
            np.ascontiguousarray(b.lbx, dtype=np.float64),
            np.ascontiguousarray(b.ubx, dtype=np.float64),
        ]
        for name, a, n in zip(
            ("lbu", "ubu", "rate"), self._arrays[:3], (self.nu,) * 3, strict=True
        ):
            if a.shape != (n,):
                raise ValueError(f"Bounds.{name} must have {n} entries, got {a.shape}")
        ns = self._arrays[3].size
        if self._arrays[4].shape != (ns,) or self._arrays[5].shape != (ns,):
            raise ValueError("Bounds.lbx and Bounds.ubx must have one entry per state_index")
        if ns and (self._arrays[3].min() < 0 or self._arrays[3].max() >= self.nx):
            raise ValueError(f"Bounds.state_index must be in 0..{self.nx - 1}, got {b.state_index}")

    def context(self, p, wx, wN, us, h, balance, tol, max_iter, sqp, squarings, ref=None):
        """A new context: the base kernel's settings, then the bounds and DAQP set up."""
        lib = self._lib
        buf = np.zeros((lib.ctx_bytes + 7) // 8 + 8, dtype=np.float64)
        addr = buf.ctypes.data
        base = lib.base
        keep = [np.ascontiguousarray(v, dtype=np.float64) for v in (p, wx, us, balance)]
        table = isinstance(ref, c_kernel.ConstantReferenceBlocks)
        ref_addr = None
        if ref is not None and not table:
            ref_addr = ctypes.cast(ref.nmpc_ref_eval, ctypes.c_void_p).value
        base.lib.nmpc_ctx_init(
            addr, keep[0].ctypes.data, keep[1].ctypes.data, float(wN), keep[2].ctypes.data,
            float(h), keep[3].ctypes.data, float(tol), int(max_iter), 1 if sqp else 0,
            int(squarings), ref_addr,
        )  # fmt: skip
        if table:
            base.lib.nmpc_ctx_set_reference(addr, ref.Xref.ctypes.data, ref.Uref.ctypes.data)
        a = self._arrays
        b = self.bounds
        code = self.lib.nmpcc_ctx_bounds(
            addr, a[0].ctypes.data, a[1].ctypes.data, a[2].ctypes.data, int(a[3].size),
            a[3].ctypes.data, a[4].ctypes.data, a[5].ctypes.data, float(b.soft_weight),
            float(b.soft_rho), self.primal_tol,
        )  # fmt: skip
        if code != 0:
            raise RuntimeError(f"DAQP workspace setup failed (code {code})")
        weakref.finalize(buf, self.lib.nmpcc_ctx_free, addr)
        return buf

    def step(self, ctx, t, x, z, u, z_next) -> int:
        """``nmpcc_step`` on contiguous float64 arrays; its return code."""
        return self._step(ctx.ctypes.data, t, x.ctypes.data, z.ctypes.data, u.ctypes.data,
                          z_next.ctypes.data)  # fmt: skip

    def iterations(self, ctx) -> int:
        """Gauss-Newton iterations of the context's last step."""
        return self._lib.base.iterations(ctx)

    def psi(self, ctx, xa, xb, u):
        """``Psi`` of the exponential scheme (the base kernel's)."""
        return self._lib.base.psi(ctx, xa, xb, u)

    def gn_step(self, ctx, x0, X, U, Xref, Uref, Psi, lbu=None, ubu=None):
        """One Gauss-Newton step: ``(X_next, U_next, step, defect, code)``; ``lbu, ubu``
        replace the input bounds for this step (the offset-free NMPC's shifted ones)."""
        N, nx, nu = self.horizon, self.nx, self.nu
        ins = [np.asfortranarray(v, dtype=np.float64) for v in (x0, X, U, Xref, Uref, Psi)]
        if ins[5].shape != (nx, nx * N):
            raise ValueError(f"Psi must be {nx} x {nx * N}, got {ins[5].shape}")
        lb = np.ascontiguousarray(self.bounds.lbu if lbu is None else lbu, dtype=np.float64)
        ub = np.ascontiguousarray(self.bounds.ubu if ubu is None else ubu, dtype=np.float64)
        Xn = np.empty((nx, N + 1), order="F")
        Un = np.empty((nu, N), order="F")
        sd = np.empty(2)
        code = self.lib.nmpcc_gn(
            ctx.ctypes.data, *[v.ctypes.data for v in ins], lb.ctypes.data, ub.ctypes.data,
            Xn.ctypes.data, Un.ctypes.data, sd.ctypes.data,
        )  # fmt: skip
        return Xn, Un, float(sd[0]), float(sd[1]), int(code)

    def qp_info(self, ctx) -> dict:
        """DAQP's exit flag and iterations of the last QP, and the QP's sizes."""
        out = np.zeros(4, dtype=np.intc)
        self.lib.nmpcc_qp_info(ctx.ctypes.data, out.ctypes.data)
        return {"exitflag": int(out[0]), "iterations": int(out[1]), "m": int(out[2]),
                "n_general": int(out[3])}  # fmt: skip

    def qp_data(self, ctx) -> dict:
        """The last iteration's QP and DAQP's solution: ``H, g, A, lbx, ubx, lba, uba, dv``
        (the simple bounds on ``dv`` and the general rows ``lba <= A dv <= uba``; the first
        ``soft_rows`` rows of ``A`` are soft)."""
        info = self.qp_info(ctx)
        n = self.nu * self.horizon
        m, na = info["m"], info["n_general"]
        H = np.empty((n, n), order="F")
        g = np.empty(n)
        A = np.empty((max(na, 1), n))
        bl, bu, dv = np.empty(m), np.empty(m), np.empty(n)
        self.lib.nmpcc_qp_data(
            ctx.ctypes.data, H.ctypes.data, g.ctypes.data, A.ctypes.data, bl.ctypes.data,
            bu.ctypes.data, dv.ctypes.data,
        )  # fmt: skip
        big = 1e29
        bl = np.where(bl <= -big, -np.inf, bl)
        bu = np.where(bu >= big, np.inf, bu)
        return {
            "H": H, "g": g, "A": A[:na], "lbx": bl[:n], "ubx": bu[:n], "lba": bl[n:],
            "uba": bu[n:], "dv": dv, "soft_rows": len(self.bounds.state_index) * self.horizon,
        }  # fmt: skip


_LIBS: dict = {}


def load_constrained_kernel(plant, horizon: int, bounds: Bounds, cache_dir=None):
    """A :class:`ConstrainedKernel` of ``plant`` and ``horizon`` with ``bounds``, or None
    when DAQP or the kernel cannot be built (no compiler or sources, a failed build)."""
    if daqp.load_daqp(cache_dir) is None:
        return None
    srcs = daqp.sources()
    if srcs is None:
        return None
    src = constrained_source(plant, horizon, daqp.header(srcs))
    lib = c_kernel._load(src, f"nmpcc_kernel_N{int(horizon)}", cache_dir)
    if lib is None:
        return None
    key = id(lib)
    wrapped = _LIBS.get(key)
    if wrapped is None or wrapped.lib is not lib:
        wrapped = _Lib(lib, plant.n_states, plant.n_inputs, int(horizon))
        _LIBS[key] = wrapped
    return ConstrainedKernel(wrapped, bounds)


# ---------------------------------------------------------------- the NMPC's options
def validate_options(ctrl, plant) -> None:
    """Check and normalize an NMPC's ``rate_limits``, ``angle_limits`` and ``soft_weight``.

    ``rate_limits``: None, or one or ``n_inputs`` numbers > 0 (``inf``: none), the largest
    rate of change of each input (N m/s, N/s). ``angle_limits``: None, or one pair
    ``(lower, upper)`` (rad, ``lower < upper``, ``-inf``/``inf`` allowed) per joint, soft
    bounds on the predicted joint angles. ``soft_weight``: the exact penalty per rad of an
    angle bound's violation (finite, > 0).

    Raises
    ------
    ConfigurationError
        Naming the field and the value.
    """
    own = type(ctrl).__name__
    set_ = object.__setattr__
    nu, nj = plant.n_inputs, plant.n_joints
    for name in ("rate_limits", "angle_limits"):
        value = getattr(ctrl, name)
        if value is not None and ctrl.mode == "ipopt":
            raise ConfigurationError(
                f"{own}.{name} needs mode 'rti' or 'sqp' (the constrained kernel), not 'ipopt'",
                name,
                value,
            )
    if (
        ctrl.rate_limits is not None
        and type(ctrl).discrete_step.__qualname__ != "NMPC.discrete_step"
    ):
        raise ConfigurationError(
            f"{own}.rate_limits: only the nominal NMPC carries the applied input in its state",
            "rate_limits",
            ctrl.rate_limits,
        )
    rate = ctrl.rate_limits
    if rate is not None:
        try:
            arr = np.asarray(rate, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.ndim == 0:
            arr = np.full(nu, float(arr))
        if arr is None or arr.shape != (nu,) or np.any(np.isnan(arr)) or np.any(arr <= 0):
            raise ConfigurationError(
                f"{own}.rate_limits must be one or {nu} numbers > 0 (inf: no limit), got {rate!r}",
                "rate_limits",
                rate,
            )
        set_(ctrl, "rate_limits", tuple(float(v) for v in arr))
    lim = ctrl.angle_limits
    if lim is not None:
        try:
            arr = np.asarray(lim, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.shape == (2,) and nj != 2:
            arr = np.tile(arr, (nj, 1))
        bad = arr is None or arr.shape != (nj, 2) or np.any(np.isnan(arr))
        if not bad and not np.all(arr[:, 0] < arr[:, 1]):
            bad = True
        if bad:
            raise ConfigurationError(
                f"{own}.angle_limits must be {nj} pairs (lower, upper) in rad with lower < "
                f"upper, got {lim!r}",
                "angle_limits",
                lim,
            )
        set_(ctrl, "angle_limits", tuple((float(a), float(b)) for a, b in arr))
    w = ctrl.soft_weight
    if isinstance(w, bool) or not isinstance(w, (int, float, np.floating, np.integer)):
        raise ConfigurationError(f"{own}.soft_weight must be a number, got {w!r}", "soft_weight", w)
    if not (math.isfinite(float(w)) and float(w) > 0):
        raise ConfigurationError(
            f"{own}.soft_weight must be finite and > 0, got {w!r}", "soft_weight", w
        )
    set_(ctrl, "soft_weight", float(w))


def has_constraints(ctrl) -> bool:
    """Whether an NMPC has input, rate, angle or other soft state limits."""
    limits = (ctrl.input_limits, ctrl.rate_limits, ctrl.angle_limits)
    return any(v is not None for v in limits) or bool(getattr(ctrl, "soft_state_bounds", ()))


def bounds_of(ctrl) -> Bounds:
    """The kernel's :class:`Bounds` of an NMPC (rates per sample)."""
    plant = ctrl._plant
    nu, nj = plant.n_inputs, plant.n_joints
    inf = float("inf")
    rate = (inf,) * nu
    if ctrl.rate_limits is not None:
        rate = tuple(r * ctrl.sample_period for r in ctrl.rate_limits)
    idx, lbx, ubx = (), (), ()
    if ctrl.angle_limits is not None:
        idx = tuple(range(nj))
        lbx = tuple(a for a, _ in ctrl.angle_limits)
        ubx = tuple(b for _, b in ctrl.angle_limits)
    # general soft state bounds of the prediction model (the hydraulic one's pressures)
    for i, lo, hi in getattr(ctrl, "soft_state_bounds", ()):
        idx += (int(i),)
        lbx += (float(lo),)
        ubx += (float(hi),)
    return Bounds(
        lbu=tuple(float(v) for v in ctrl._lbu),
        ubu=tuple(float(v) for v in ctrl._ubu),
        rate=rate,
        state_index=idx,
        lbx=lbx,
        ubx=ubx,
        soft_weight=ctrl.soft_weight,
    )


def kernel_for(ctrl):
    """The constrained kernel of an NMPC, or None (not compiled, another scheme, no DAQP)."""
    if not (ctrl.compile and ctrl.kernel and ctrl.scheme == "exponential"):
        return None
    from . import build

    folder = ctrl.cache_dir if ctrl.cache_dir is not None else build.default_cache_dir()
    return load_constrained_kernel(ctrl._plant, ctrl.horizon, bounds_of(ctrl), folder)


def require_kernel(ctrl) -> None:
    """Raise if an NMPC without its constrained kernel would drop a constraint.

    Rate and angle limits are imposed only by the kernel, and ``qp_solver="kernel"``
    asks for it.
    """
    own = type(ctrl).__name__
    why = (
        "imposed only by the constrained kernel (qp_solver 'auto' or 'kernel'), which is not "
        "available here (it needs compile=True, kernel=True, the exponential scheme, a C "
        "compiler and the DAQP sources: python -m workbench.controllers.nmpc.qp)"
    )
    for name in ("rate_limits", "angle_limits", "pressure_limits"):
        value = getattr(ctrl, name, None)
        if value is not None:
            raise ConfigurationError(f"{own}.{name}: {why}", name, value)
    if ctrl.qp_solver == "kernel":
        raise ConfigurationError(f"{own}.qp_solver 'kernel': {why}", "qp_solver", "kernel")
