"""The paper model and the NN-backstepping closed loop in plain NumPy.

This is what a user mimicking the paper's MATLAB/ode45 set-up would write: a right-hand
side that builds the matrices of eqs. (2)-(5) with NumPy on every call, for
``scipy.integrate.solve_ivp``. It is written independently of the CasADi model and is
also used by the tests as a cross-check of it.
"""

from __future__ import annotations

import numpy as np

PI = np.pi


def paper_matrices(x1, x2, p):
    """``Hbar`` and ``bias = Kbar x2^2 + Cbar x1 + Nbar`` of eqs. (2)-(5) (errata fixed)."""
    d1, d2, m1, m2, m, ei1, ei2, g = p
    th1, th2 = x1[0], x1[1]
    c12, s12 = np.cos(th1 - th2), np.sin(th1 - th2)
    M = np.array(
        [
            [(m1 / 3 + m2 + m) * d1**2, (m2 / 2 + m) * d1 * d2 * c12],
            [(m2 / 2 + m) * d1 * d2 * c12, (m2 / 3 + m) * d2**2],
        ]
    )
    V = np.array(
        [
            [m1 * d1 / PI, m1 * d1 / (2 * PI), 2 * m2 * d1 * c12 / PI, 0.0],
            [0.0, 0.0, m2 * d2 / PI, m2 * d2 / (2 * PI)],
        ]
    )
    H = np.diag([m1 / 2, m1 / 2, m2 / 2, m2 / 2])
    Hbar = np.block([[M, V], [V.T, H]])
    U = np.array([[0.0, (m2 / 2 + m) * d1 * d2 * s12], [-(m2 / 2 + m) * d1 * d2 * s12, 0.0]])
    K = np.array([[0.0, 0.0, -2 * m2 * d1 * s12 / PI, 0.0], [0.0, 0.0, 0.0, 0.0]])
    C = np.diag(
        [
            ei1 * PI**4 / (2 * d1**3),
            8 * ei1 * PI**4 / d1**3,
            ei2 * PI**4 / (2 * d2**3),
            8 * ei2 * PI**4 / d2**3,
        ]
    )
    Kbar = np.block([[U, np.zeros((2, 4))], [K.T, np.zeros((4, 4))]])
    Cbar = np.block([[np.zeros((2, 2)), np.zeros((2, 4))], [np.zeros((4, 2)), C]])
    N = np.array(
        [
            (2 / PI) * m2 * d1 * s12 * (x2[0] + x2[1]) * x1[4]
            + (m1 / 2 + m2 + m) * g * d1 * np.cos(th1),
            (m2 / 2 + m) * g * d2 * np.cos(th2),
        ]
    )
    Nbar = np.concatenate([N, np.zeros(4)])
    bias = Kbar @ (x2**2) + Cbar @ x1 + Nbar
    return Hbar, bias


def plant_rhs(x, u, p):
    """``dx/dt`` of eq. (5)."""
    x1, x2 = x[:6], x[6:]
    Hbar, bias = paper_matrices(x1, x2, p)
    return np.concatenate([x2, np.linalg.solve(Hbar, u - bias)])


def nn_closed_loop_rhs(
    t,
    w,
    p_plant,
    p_nom,
    c1=20.0,
    c2=20.0,
    sigma=250.0,
    gamma=0.005,
    n_units=10,
    width=50.0,
    eps=1e-6,
):
    """The paper's NN-backstepping closed loop (eqs. 18, 20) with the paper reference."""
    x = w[:12]
    W = w[12:].reshape(6, n_units).T  # column-major like the workbench's state
    x1, x2 = x[:6], x[6:]
    xd = np.array([2 * PI / 3, np.sin(t), 0, 0, 0, 0])
    dxd = np.array([0, np.cos(t), 0, 0, 0, 0])
    ddxd = np.array([0, -np.sin(t), 0, 0, 0, 0])
    e1 = x1 - xd
    e2 = x2 + c1 * e1 - dxd
    v = -e1 - c2 * e2 - c1 * (x2 - dxd) + ddxd
    zeta = np.exp(-np.sum(x**2) / (2 * width**2)) * np.ones(n_units)
    ghat = W.T @ zeta
    Hnom, _ = paper_matrices(x1, x2, p_nom)
    u = Hnom @ (v - ghat)
    eta = np.sqrt(e1 @ e1 + e2 @ e2 + eps**2) - eps
    dW = (np.outer(zeta, e2) - gamma * eta * W) * sigma
    return np.concatenate([plant_rhs(x, u, p_plant), dW.T.ravel()])
