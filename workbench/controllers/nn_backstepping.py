"""Backstepping with an RBF neural network in place of the model, eqs. (15)-(20).

The law (18) is backstepping's (14) with ``g(x)`` replaced by the network output
``ghat = W^T zeta(x)`` (17); ``Hbar`` is still the controller's nominal mass matrix. The
RBF network has ``zeta_j = exp(-||x - b_j||^2 / (2 sigma_j^2))`` over the input
``x = [x1; x2]`` (12 inputs, paper: 10 units, centers 0, widths 50). The weights
``W`` (units x 6) follow the adaptive law (20) in matrix form

    dW/dt = (zeta e2^T - gamma ||eta||_eps W) Sigma,    eta = [e1; e2],

with ``Sigma = 250 I`` and ``gamma = 0.005`` in the paper.

**The norm at eta = 0.** The paper's initial state lies exactly on the reference, so
``eta = 0`` at t = 0, where ``||eta||`` has no derivative: the Jacobian that an implicit
integrator needs is NaN there (CasADi differentiates ``sqrt`` at 0 to inf * 0). The law
uses the smooth norm ``||eta||_eps = sqrt(||eta||^2 + eps^2) - eps`` (``eps`` = 1e-6 by
default): zero at eta = 0, differentiable everywhere, and within ``eps`` of ``||eta||``
everywhere, so the leakage term differs from the paper's by at most
``gamma * eps * |W|``.

**What the paper's network is.** With every center at 0 and one width of 50, the ten
units are identical and each is 0.997-0.999 over the operating range: the network acts
as one adaptive bias per output. :func:`spread_centers` builds a network whose centers
cover the operating range, for the ablation study.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..model.boom import FlexibleBoom
from ..params import PlatformParams
from .backstepping import _check_gain, backstepping_acceleration
from .base import Controller

__all__ = ["NNBackstepping", "RBFNetwork", "spread_centers"]


@dataclass(frozen=True, eq=False)
class RBFNetwork:
    """Gaussian RBF layer ``zeta_j(x) = exp(-||x - b_j||^2 / (2 sigma_j^2))`` (Section 3.2).

    Parameters
    ----------
    centers : array_like, shape (m, 12)
        Centers ``b_j`` (paper: all zero, m = 10).
    widths : array_like, shape (m,)
        Widths ``sigma_j`` > 0 (paper: 50).
    """

    centers: np.ndarray = field(default_factory=lambda: np.zeros((10, 12)))
    widths: np.ndarray = field(default_factory=lambda: np.full(10, 50.0))

    def __post_init__(self) -> None:
        c = np.atleast_2d(np.asarray(self.centers, dtype=float))
        w = np.atleast_1d(np.asarray(self.widths, dtype=float)).ravel()
        if c.ndim != 2 or c.shape[1] != 12 or c.shape[0] < 1:
            raise ValueError(f"RBFNetwork.centers must have shape (m, 12), got {c.shape}")
        if w.size == 1:
            w = np.full(c.shape[0], w[0])
        if w.shape != (c.shape[0],):
            raise ValueError(
                f"RBFNetwork.widths must have {c.shape[0]} entries (one per unit), got {w.shape}"
            )
        if not np.all(np.isfinite(c)):
            raise ValueError("RBFNetwork.centers must be finite")
        if not np.all(np.isfinite(w) & (w > 0)):
            raise ValueError(f"RBFNetwork.widths must be finite and > 0, got {w}")
        c.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "widths", w)

    @property
    def n_units(self) -> int:
        return self.centers.shape[0]

    def activations(self, x):
        """``zeta(x)`` (m,) as a CasADi expression of the 12 inputs."""
        out = []
        for b, s in zip(self.centers, self.widths, strict=True):
            d = x - ca.DM(b)
            out.append(ca.exp(-ca.sumsqr(d) / (2 * s**2)))
        return ca.vertcat(*out)


def spread_centers(n_per_axis: int = 5, width: float = 0.6) -> RBFNetwork:
    """A network whose centers cover the operating range of the paper's motion.

    Centers on a grid over ``theta2`` in [-1, 1] rad and ``dtheta2`` in [-1, 1] rad/s
    (the reference's range), with ``theta1`` at 2 pi/3 and the modal coordinates at 0.
    """
    if n_per_axis < 1:
        raise ValueError(f"n_per_axis must be >= 1, got {n_per_axis}")
    g = np.linspace(-1.0, 1.0, n_per_axis) if n_per_axis > 1 else np.zeros(1)
    centers = []
    for th2 in g:
        for dth2 in g:
            c = np.zeros(12)
            c[0], c[1], c[7] = 2 * np.pi / 3, th2, dth2
            centers.append(c)
    return RBFNetwork(centers=np.array(centers), widths=np.full(len(centers), width))


@dataclass(frozen=True, eq=False)
class NNBackstepping(Controller):
    """RBF-NN backstepping, eqs. (15)-(20).

    Parameters
    ----------
    nominal : PlatformParams
        The controller's nominal model; only its mass matrix ``Hbar`` is used (eq. 18).
    network : RBFNetwork
        The RBF layer (paper: 12-10-6, centers 0, widths 50).
    c1, c2 : float
        Backstepping gains (paper: 20, 20).
    sigma : float or array_like (6,)
        Adaptation gains, the diagonal of ``Sigma`` (paper: 250).
    gamma : float
        Leakage (sigma-modification) gain (paper: 0.005).
    eps : float
        Smoothing of ``||eta||`` at 0 (see the module docstring).
    model : str
        Model variant of the nominal model.

    Notes
    -----
    The controller state is the weight matrix ``W`` (units x 6), stored column by
    column (``W[j,i]`` for unit j and output i); it starts at zero.
    """

    nominal: PlatformParams = field(default_factory=lambda: PlatformParams(load_mass=0.0))
    network: RBFNetwork = field(default_factory=RBFNetwork)
    c1: float = 20.0
    c2: float = 20.0
    sigma: object = 250.0
    gamma: float = 0.005
    eps: float = 1e-6
    model: str = "paper"
    name = "nn-backstepping"

    def __post_init__(self) -> None:
        if not isinstance(self.nominal, PlatformParams):
            raise TypeError(f"NNBackstepping.nominal must be PlatformParams, got {self.nominal!r}")
        if not isinstance(self.network, RBFNetwork):
            raise TypeError(f"NNBackstepping.network must be an RBFNetwork, got {self.network!r}")
        object.__setattr__(self, "c1", _check_gain("NNBackstepping", "c1", self.c1))
        object.__setattr__(self, "c2", _check_gain("NNBackstepping", "c2", self.c2))
        object.__setattr__(self, "eps", _check_gain("NNBackstepping", "eps", self.eps))
        g = float(self.gamma)
        if not (np.isfinite(g) and g >= 0):
            raise ValueError(f"NNBackstepping.gamma must be finite and >= 0, got {self.gamma!r}")
        object.__setattr__(self, "gamma", g)
        s = np.atleast_1d(np.asarray(self.sigma, dtype=float)).ravel()
        if s.size == 1:
            s = np.full(6, s[0])
        if s.shape != (6,) or not np.all(np.isfinite(s) & (s > 0)):
            raise ValueError(
                f"NNBackstepping.sigma must be > 0 (one or 6 values), got {self.sigma!r}"
            )
        object.__setattr__(self, "sigma", tuple(float(v) for v in s))
        object.__setattr__(self, "_plant", FlexibleBoom(self.nominal, model=self.model))

    @property
    def state_names(self) -> tuple[str, ...]:
        m = self.network.n_units
        return tuple(f"W[{j},{i}]" for i in range(6) for j in range(m))

    def weights(self, z):
        """The weight matrix ``W`` (units x 6) from the controller state."""
        return ca.reshape(z, self.network.n_units, 6)

    def _parts(self, x, z, ref):
        v, e1, e2 = backstepping_acceleration(x, ref, self.c1, self.c2)
        zeta = self.network.activations(x)
        W = self.weights(z)
        ghat = ca.mtimes(W.T, zeta)  # eq. (17)
        return v, e1, e2, zeta, W, ghat

    def law(self, t, x, z, ref):
        v, e1, e2, zeta, W, ghat = self._parts(x, z, ref)
        Hbar = self._plant.mass_matrix(x, ca.DM(self.nominal.to_vector()))
        u = ca.mtimes(Hbar, v - ghat)  # eq. (18)
        eta_sq = ca.sumsqr(e1) + ca.sumsqr(e2)
        eta_norm = ca.sqrt(eta_sq + self.eps**2) - self.eps
        dW = ca.mtimes(
            ca.mtimes(zeta, e2.T) - self.gamma * eta_norm * W, ca.diag(ca.DM(self.sigma))
        )
        return u, ca.vec(dW)  # eq. (20)

    def monitors(self, t, x, z, ref):
        *_, ghat = self._parts(x, z, ref)
        return {"ghat": ghat}
