"""A CasADi function evaluated at every point of a trajectory by one compiled C call.

:func:`compile_pointwise` takes ``f(t, w, p) -> (y_1, ..., y_m)`` (column vectors) and
returns a :class:`Pointwise` that evaluates it at ``n`` points in one ``ctypes`` call on the
arrays themselves, so a run's outputs (inputs, platform position, reference, monitors)
cost no per-point Python and no conversion to CasADi matrices. The generated C performs
the operations of CasADi's virtual machine in the same order, so the values are those of
``f.map(n)``. The library comes from the verified compile cache.
"""

from __future__ import annotations

import ctypes

import casadi as ca
import numpy as np

from .cache import load_library, verify_library

__all__ = ["Pointwise", "compile_pointwise", "pointwise_source"]

_DRIVER = r"""
#include <stdlib.h>

/* OUT: n rows of NOUT values (the outputs stacked), W: n rows of NW values */
int wb_points(int n, const double* T, const double* W, const double* P, double* OUT) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  wb_pt_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg > 3 ? sz_arg : 3));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res > NRES ? sz_res : NRES));
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  static const int offsets[NRES] = {OFFSETS};
  int flag = 0;
  for (int k = 0; k < n && !flag; k++) {
    arg[0] = T + k; arg[1] = W + (size_t)k * NW; arg[2] = P;
    for (int i = 0; i < NRES; i++) res[i] = OUT + (size_t)k * NOUT + offsets[i];
    flag = wb_pt(arg, res, iw, w, 0);
  }
  free(arg); free(res); free(iw); free(w);
  return flag;
}
"""


def pointwise_source(fn: ca.Function) -> tuple[str, list[int]]:
    """The C source for ``fn(t, w, p)`` and the sizes of its (densified) outputs."""
    if fn.n_in() != 3:
        raise ValueError(f"a pointwise function takes (t, w, p); {fn.name()!r} has {fn.n_in()}")
    args = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
    outs = [ca.densify(ca.vec(o)) for o in fn.call(args)]
    f = ca.Function("wb_pt", args, outs)
    sizes = [int(o.numel()) for o in outs]
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
    gen = ca.CodeGenerator("wb_points.c", {"with_header": False})
    gen.add(f)
    head = (
        f"\n#define NW {int(fn.size1_in(1))}\n#define NRES {len(sizes)}\n"
        f"#define NOUT {int(sum(sizes))}\n"
    )
    return gen.dump() + head + _DRIVER.replace("OFFSETS", ", ".join(map(str, offsets))), sizes


class Pointwise:
    """A compiled pointwise function (see the module docstring)."""

    def __init__(self, path: str, nw: int, np_: int, sizes) -> None:
        why = verify_library(path)
        if why is not None:  # never load an unverified library (its code would run)
            raise OSError(f"compiled library {path} {why}")
        lib = ctypes.CDLL(path)
        vp = ctypes.c_void_p
        lib.wb_points.argtypes = [ctypes.c_int, vp, vp, vp, vp]
        lib.wb_points.restype = ctypes.c_int
        self._lib, self._fn = lib, lib.wb_points
        self.path, self.nw, self.np, self.sizes = str(path), int(nw), int(np_), list(sizes)

    def __call__(self, t, W, p) -> list[np.ndarray]:
        """Outputs at the points: ``t`` (n,), ``W`` (n, nw), ``p`` (np,) -> arrays (n, size_i)."""
        t = np.ascontiguousarray(t, dtype=float).ravel()
        W = np.ascontiguousarray(W, dtype=float)
        p = np.ascontiguousarray(p, dtype=float).ravel()
        n = t.size
        if W.shape != (n, self.nw) or p.size != self.np:
            raise ValueError(
                f"expected W ({n}, {self.nw}) and p ({self.np}), got {W.shape} and {p.size}"
            )
        out = np.empty((n, sum(self.sizes)))
        if self._fn(n, t.ctypes.data, W.ctypes.data, p.ctypes.data, out.ctypes.data):
            raise RuntimeError(f"the compiled outputs in {self.path} failed to evaluate")
        cuts = np.cumsum(self.sizes)[:-1]
        return [a.copy() for a in np.split(out, cuts, axis=1)]


def compile_pointwise(fn: ca.Function, name: str = "outputs") -> Pointwise | None:
    """Compile ``fn(t, w, p)`` to a :class:`Pointwise` (None: no compiler)."""
    src, sizes = pointwise_source(fn)
    nw, np_ = int(fn.size1_in(1)), int(fn.size1_in(2))
    return load_library(src, f"{name}_points", lambda path: Pointwise(path, nw, np_, sizes))
