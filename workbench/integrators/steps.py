"""A controller's CasADi step function compiled to a C step for the sampled-data loop.

:func:`compile_step` turns ``step(t, x, z) -> (u, z_next)`` (a :class:`casadi.Function`,
such as :meth:`workbench.Controller.step_function`) into a C function of the signature
that ``wb_sampled`` (:mod:`workbench.integrators.dopri`) calls once per sample::

    int wb_step(void *context, double t, const double *x, const double *z,
                double *u, double *z_next)

The library comes from the verified compile cache (:mod:`workbench.integrators.cache`);
each run takes its own workspace (:meth:`NativeStep.new_context`).
"""

from __future__ import annotations

import ctypes

import casadi as ca

from .cache import load_library, verify_library

__all__ = ["NativeStep", "StepContext", "compile_step", "step_source"]

_WRAPPER = r"""
#include <stdlib.h>

typedef struct {
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
} wb_step_ctx;

void* wb_step_new(void) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  wb_ctrl_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  wb_step_ctx* c = malloc(sizeof(wb_step_ctx));
  if (!c) return 0;
  c->arg = malloc(sizeof(casadi_real*) * (sz_arg > 3 ? sz_arg : 3));
  c->res = malloc(sizeof(casadi_real*) * (sz_res > 2 ? sz_res : 2));
  c->iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  c->w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  return c;
}

void wb_step_free(void* vc) {
  wb_step_ctx* c = vc;
  if (!c) return;
  free(c->arg); free(c->res); free(c->iw); free(c->w); free(c);
}

int wb_step(void* vc, double t, const double* x, const double* z, double* u, double* zn) {
  wb_step_ctx* c = vc;
  c->arg[0] = &t; c->arg[1] = x; c->arg[2] = z;
  c->res[0] = u; c->res[1] = zn;
  return wb_ctrl(c->arg, c->res, c->iw, c->w, 0) ? -1 : 0;
}
"""


def step_source(fn: ca.Function) -> str:
    """The C source of :func:`compile_step` for ``fn(t, x, z) -> (u, z_next)``."""
    if fn.n_in() != 3 or fn.n_out() != 2:
        raise ValueError(
            f"a step function takes (t, x, z) and returns (u, z_next); {fn.name()!r} has "
            f"{fn.n_in()} inputs and {fn.n_out()} outputs"
        )
    args = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
    renamed = ca.Function("wb_ctrl", args, fn.call(args))
    gen = ca.CodeGenerator("wb_step.c", {"with_header": False})
    gen.add(renamed)
    return gen.dump() + _WRAPPER


class NativeStep:
    """A compiled step: :attr:`address` of ``wb_step`` and its library.

    Each run takes its own workspace from :meth:`new_context`, so runs in several threads
    never share one.

    Attributes
    ----------
    address : int
        Address of the C step function.
    path : str
        The verified library.
    """

    def __init__(self, path: str) -> None:
        why = verify_library(path)
        if why is not None:  # never load an unverified library (its code would run)
            raise OSError(f"compiled library {path} {why}")
        lib = ctypes.CDLL(path)
        lib.wb_step_new.restype = ctypes.c_void_p
        lib.wb_step_free.argtypes = [ctypes.c_void_p]
        lib.wb_step_free.restype = None
        self.path, self._lib = str(path), lib
        self.address = int(ctypes.cast(lib.wb_step, ctypes.c_void_p).value)

    def new_context(self) -> StepContext:
        """A fresh workspace for one run (freed when the returned object is)."""
        return StepContext(self._lib)


class StepContext:
    """The workspace of one :class:`NativeStep` run: pass :attr:`address` as ``context``."""

    def __init__(self, lib) -> None:
        ctx = lib.wb_step_new()
        if not ctx:
            raise MemoryError("cannot allocate the workspace of a compiled controller step")
        self._free, self.address = lib.wb_step_free, int(ctx)

    def __del__(self):
        ctx, self.address = getattr(self, "address", 0), 0
        if ctx:
            self._free(ctx)


def compile_step(fn: ca.Function, name: str = "step") -> NativeStep | None:
    """Compile ``fn(t, x, z) -> (u, z_next)`` to a :class:`NativeStep` (None: no compiler)."""
    return load_library(step_source(fn), f"{name}_step", NativeStep)
