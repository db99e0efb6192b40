"""Actuator saturation: inputs clipped to symmetric limits ``|u_i| <= limit_i``."""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["saturate"]


def saturate(u, limits):
    """``u`` clipped to ``|u_i| <= limits_i`` (``limits`` None: ``u`` unchanged).

    ``u`` is a CasADi expression (the result is ``fmin(fmax(u, -lim), lim)``) or a NumPy
    array (the same with ``numpy.minimum``/``numpy.maximum``).
    """
    if limits is None:
        return u
    lim = np.asarray(limits, dtype=float)
    if isinstance(u, np.ndarray):
        return np.minimum(np.maximum(u, -lim), lim)
    lim = ca.DM(lim)
    return ca.fmin(ca.fmax(u, -lim), lim)
