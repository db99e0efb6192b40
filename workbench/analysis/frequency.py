"""Vectorized frequency-domain margins of a batch of closed loops.

The engine behind :func:`workbench.analysis.batch.margin_batch`: every margin comes
from the input sensitivity ``S = (I + L)^-1`` in closed-loop state-space form,
evaluated in modal form (:class:`LoopBatch`); crossovers are bracketed on a dense grid
and refined by the Illinois method, peaks by golden section, the disk margin from an
optimized-D upper bound on ``mu``. Use :func:`evaluate_margins`. Derivations:
docs/design/margins.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LoopBatch", "BatchMargins", "evaluate_margins", "disk_margin_from_alpha"]

_INF = float("inf")

GM_ZERO_LOOP = 1e9
"""Phase crossovers with ``|L|`` below ``1 / GM_ZERO_LOOP`` or above ``GM_ZERO_LOOP``
(``|GM|`` above 180 dB) are not counted: ``L`` has a zero or a pole there."""


def disk_margin_from_alpha(alpha: float) -> tuple[float, float]:
    """Disk-based gain margin (dB) and phase margin (deg) of a balanced disk ``alpha``.

    Same formulas as ``control.disk_margins`` with skew 0: the disk meets the real axis
    at ``(1 - alpha/2) / (1 + alpha/2)`` and its inverse.
    """
    if not np.isfinite(alpha):
        return _INF, _INF
    if alpha >= 2.0:
        return _INF, 90.0
    gmin = (1 - 0.5 * alpha) / (1 + 0.5 * alpha)
    gmax = 1.0 / gmin
    gm_db = 20 * np.log10(min(1 / gmin, gmax))
    c = (1 + gmin * gmax) / (gmin + gmax)
    pm = _INF if abs(c) >= 1.0 else float(np.degrees(np.arccos(c)))
    return float(gm_db), pm


@dataclass
class LoopBatch:
    """Closed loops ``S = I + C_S (sI - A_S)^-1 B_S`` of equal order, as a batch.

    Attributes
    ----------
    A, B, C : numpy.ndarray
        ``(G, n, n)``, ``(G, n, m)``, ``(G, m, n)``.
    dt : float or None
        Sample period of discrete-time loops (None: continuous time).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: float | None = None

    def __post_init__(self) -> None:
        G, n, _ = self.A.shape
        self.G, self.n, self.m = G, n, self.B.shape[2]
        lam, V = np.linalg.eig(self.A) if n else (np.zeros((G, 0)), np.zeros((G, 0, 0)))
        self.lam = lam
        ok = np.ones(G, dtype=bool)
        if n:
            cond = np.linalg.cond(V)
            ok = np.isfinite(cond) & (cond < 1e8)
        self.modal_ok = ok
        CV = np.zeros((G, self.m, n), dtype=complex)
        VB = np.zeros((G, n, self.m), dtype=complex)
        if n and ok.any():
            CV[ok] = self.C[ok] @ V[ok]
            VB[ok] = np.linalg.solve(V[ok], self.B[ok].astype(complex))
        self.CV, self.VB = CV, VB
        # residues of the diagonal entries: S_ii = 1 + sum_k res[k, i] / (s - lambda_k)
        self.res = np.einsum("gin,gni->gni", CV, VB)

    # ------------------------------------------------------------------ evaluation
    def point(self, omega):
        """Complex frequency ``j omega`` (or ``exp(j omega dt)``) of real ``omega``."""
        omega = np.asarray(omega, dtype=float)
        if self.dt is None:
            return 1j * omega
        return np.exp(1j * omega * self.dt)

    def _solve(self, g, s, cols=None):
        """``C (sI - A)^-1 B`` by linear solves for loops ``g`` (k,) at points ``s`` (k,)."""
        A, B, C = self.A[g], self.B[g], self.C[g]
        if cols is not None:
            B = B[np.arange(len(g)), :, cols][:, :, None]
        M = s[:, None, None] * np.eye(self.n) - A
        X = np.linalg.solve(M, B.astype(complex))
        return C @ X

    def diag(self, g, omega, i):
        """``S_ii(j omega)`` for flat index arrays ``g``, ``omega``, ``i`` (same shape)."""
        g = np.asarray(g)
        s = self.point(omega)
        out = np.ones(g.shape, dtype=complex)
        if self.n == 0:
            return out
        W = 1.0 / (s[..., None] - self.lam[g])
        out = out + np.sum(W * self.res[g, :, i], axis=-1)
        bad = ~self.modal_ok[g]
        if bad.any():
            gb, sb, ib = g[bad], s[bad], np.asarray(i)[bad]
            Y = self._solve(gb, sb, ib)
            out[bad] = 1.0 + Y[np.arange(len(gb)), ib, 0]
        return out

    def diag_grid(self, omega):
        """``S_ii`` on a per-loop grid ``omega`` (G, k): array (G, k, m)."""
        s = self.point(omega)
        out = np.ones(omega.shape + (self.m,), dtype=complex)
        if self.n == 0:
            return out
        W = 1.0 / (s[:, :, None] - self.lam[:, None, :])
        out = out + W @ self.res
        for g in np.flatnonzero(~self.modal_ok):
            out[g] = np.diagonal(self.full_one(g, omega[g]), axis1=1, axis2=2)
        return out

    def full_one(self, g, omega):
        """Full ``S`` (k, m, m) of loop ``g`` at frequencies ``omega`` (k,)."""
        s = self.point(omega)
        eye = np.eye(self.m)
        if self.n == 0:
            return np.broadcast_to(eye, (len(s), self.m, self.m)).astype(complex)
        if self.modal_ok[g]:
            W = 1.0 / (s[:, None] - self.lam[g][None, :])
            return eye + (self.CV[g][None] * W[:, None, :]) @ self.VB[g]
        return eye + self._solve(np.full(len(s), g), s)

    def full(self, omega):
        """Full ``S`` on a per-loop grid ``omega`` (G, k): array (G, k, m, m)."""
        G, k = omega.shape
        out = np.empty((G, k, self.m, self.m), dtype=complex)
        s = self.point(omega)
        eye = np.eye(self.m)
        if self.n == 0:
            out[:] = eye
            return out
        ok = self.modal_ok
        if ok.any():
            W = 1.0 / (s[ok][:, :, None] - self.lam[ok][:, None, :])  # (g, k, n)
            out[ok] = eye + (self.CV[ok][:, None] * W[:, :, None, :]) @ self.VB[ok][:, None]
        for g in np.flatnonzero(~ok):
            out[g] = self.full_one(g, omega[g])
        return out

    # ------------------------------------------------------------------ grids
    def stable(self) -> np.ndarray:
        if self.n == 0:
            return np.ones(self.G, dtype=bool)
        if self.dt is None:
            return np.max(self.lam.real, axis=1) < 0
        return np.max(np.abs(self.lam), axis=1) < 1

    def continuous_poles(self) -> np.ndarray:
        """The closed-loop poles as s-plane values (``log(z) / T`` in discrete time)."""
        if self.dt is None:
            return self.lam
        with np.errstate(divide="ignore"):
            return np.log(np.where(self.lam == 0, 1e-300, self.lam)) / self.dt

    def pole_frequencies(self):
        """``(|Im s|, |s|)`` of the closed-loop poles (G, n) in rad/s."""
        s = self.continuous_poles()
        return np.abs(s.imag), np.abs(s)

    def grid(self, n_base: int, w_lo: float, w_hi: float, n_pole: int = 0) -> np.ndarray:
        """Per-loop sorted grids (G, k): a log grid plus points around every pole.

        Around a pole ``s = -sigma + j omega_0`` the response traces a circle
        parametrized smoothly by ``phi = atan((omega - omega_0) / sigma)``; ``n_pole``
        points uniform in ``phi`` resolve it however light the damping.
        """
        if self.dt is not None:
            w_hi = min(w_hi, np.pi / self.dt)
        base = np.logspace(np.log10(w_lo), np.log10(w_hi), n_base)
        base = np.broadcast_to(base, (self.G, n_base))
        parts = [base]
        if self.n:
            s = self.continuous_poles()
            w0 = np.abs(s.imag)
            parts.append(np.abs(s))
            if n_pole:
                # one pole of each conjugate pair (plus half of the real poles, whose
                # modulus is in the grid already): the first half by imaginary part
                order = np.argsort(-s.imag, axis=1)[:, : (self.n + 1) // 2]
                s = np.take_along_axis(s, order, axis=1)
                w0 = np.abs(s.imag)
                sig = np.maximum(np.abs(s.real), 1e-9 * np.maximum(np.abs(s), 1e-300))
                phi = np.linspace(-np.pi / 2, np.pi / 2, n_pole + 2)[1:-1]
                pts = w0[:, :, None] + sig[:, :, None] * np.tan(phi)[None, None, :]
                parts.append(pts.reshape(self.G, -1))
        grid = np.concatenate(parts, axis=1)
        grid = np.where((grid >= w_lo) & (grid <= w_hi), grid, w_lo)
        return np.sort(grid, axis=1)


def _illinois(fun, a, b, fa, fb, iters: int = 60, rtol: float = 1e-13):
    """Vectorized Illinois (modified regula falsi) on brackets ``[a, b]`` with sign change."""
    a, b, fa, fb = (np.array(v, dtype=float) for v in (a, b, fa, fb))
    side = np.zeros(a.shape, dtype=int)
    for _ in range(iters):
        denom = fb - fa
        safe = np.where(denom != 0, denom, 1.0)
        c = np.where(denom != 0, (a * fb - b * fa) / safe, 0.5 * (a + b))
        c = np.clip(c, np.minimum(a, b), np.maximum(a, b))
        fc = fun(c)
        left = np.sign(fc) == np.sign(fa)
        # replace a where f(c) has the sign of f(a), else b; halve the stale end's value
        a_new = np.where(left, c, a)
        fa_new = np.where(left, fc, np.where(side == -1, fa / 2, fa))
        b_new = np.where(left, b, c)
        fb_new = np.where(left, np.where(side == 1, fb / 2, fb), fc)
        side = np.where(left, 1, -1)
        a, b, fa, fb = a_new, b_new, fa_new, fb_new
        if np.all(np.abs(b - a) <= rtol * np.maximum(np.abs(a), 1e-300)) or np.all(fc == 0):
            break
    return np.where(np.abs(fa) < np.abs(fb), a, b)


@dataclass
class BatchMargins:
    """Margins of a batch of loops (arrays over the G loops and m channels).

    Infinite margins are ``inf``; crossover frequencies of absent crossings are ``nan``.
    """

    stable: np.ndarray
    gain_margin: np.ndarray
    phase_margin_deg: np.ndarray
    delay_margin_s: np.ndarray
    phase_crossover: np.ndarray
    gain_crossover: np.ndarray
    disk_alpha: np.ndarray
    disk_frequency: np.ndarray
    peak_sensitivity: np.ndarray
    peak_frequency: np.ndarray
    poles: np.ndarray

    @property
    def gain_margin_db(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return 20 * np.log10(self.gain_margin)

    @property
    def disk_gain_margin_db(self) -> np.ndarray:
        return np.array([disk_margin_from_alpha(a)[0] for a in self.disk_alpha])

    @property
    def disk_phase_margin_deg(self) -> np.ndarray:
        return np.array([disk_margin_from_alpha(a)[1] for a in self.disk_alpha])


def _crossings(batch: LoopBatch, omega: np.ndarray, Sd: np.ndarray):
    """Loop-at-a-time margins from ``S_ii`` on the grid (refined); arrays (G, m)."""
    G, m = batch.G, batch.m
    logw = np.log(omega)
    gm = np.full((G, m), _INF)
    wpc = np.full((G, m), np.nan)
    pm = np.full((G, m), _INF)
    wgc = np.full((G, m), np.nan)
    dm = np.full((G, m), _INF)

    def refine(fpart):
        f = fpart(Sd) if fpart is not None else None
        s = np.sign(f)
        g, k, i = np.nonzero(s[:, :-1, :] * s[:, 1:, :] < 0)
        exact = np.nonzero(f == 0)
        w_exact = (exact[0], omega[exact[0], exact[1]], exact[2])
        if g.size == 0:
            return (np.zeros(0, int), np.zeros(0), np.zeros(0, int)), w_exact

        def fun(lw):
            return fpart(batch.diag(g, np.exp(lw), i))

        lw = _illinois(fun, logw[g, k], logw[g, k + 1], f[g, k, i], f[g, k + 1, i])
        return (g, np.exp(lw), i), w_exact

    # gain crossovers: Re S_ii = 1/2
    brackets, exact = refine(lambda S: S.real - 0.5)
    gg = np.concatenate([brackets[0], exact[0]])
    ww = np.concatenate([brackets[1], exact[1]])
    ii = np.concatenate([brackets[2], exact[2]])
    if gg.size:
        S = batch.diag(gg, ww, ii)
        L = 1.0 / S - 1.0
        pmc = np.remainder(np.angle(L, deg=True), 360.0) - 180.0
        tau = np.remainder(np.radians(pmc), 2 * np.pi) / ww
        for g, i, p, w, t in zip(gg, ii, pmc, ww, tau, strict=True):
            if abs(p) < abs(pm[g, i]):
                pm[g, i], wgc[g, i] = p, w
            dm[g, i] = min(dm[g, i], t)

    # phase crossovers: Im S_ii = 0 with Re S_ii outside [0, 1]
    brackets, exact = refine(lambda S: S.imag)
    gg = [brackets[0], exact[0]]
    ww = [brackets[1], exact[1]]
    ii = [brackets[2], exact[2]]
    # omega = 0 (and the Nyquist frequency in discrete time), where L is real
    ends = [0.0] if batch.dt is None else [0.0, np.pi / batch.dt]
    for w_end in ends:
        gi, ci = np.meshgrid(np.arange(G), np.arange(m), indexing="ij")
        gg.append(gi.ravel())
        ww.append(np.full(gi.size, w_end))
        ii.append(ci.ravel())
    gg, ww, ii = np.concatenate(gg), np.concatenate(ww), np.concatenate(ii)
    finite = np.ones(gg.size, dtype=bool)
    if batch.dt is None and batch.n:
        # S(0) needs no closed-loop pole at 0
        finite = np.min(np.abs(batch.lam[gg]), axis=1) > 0
    gg, ww, ii = gg[finite], ww[finite], ii[finite]
    if gg.size:
        S = batch.diag(gg, ww, ii)
        real = np.abs(S.imag) <= 1e-9 * np.maximum(np.abs(S), 1.0)
        outside = (S.real > 1.0) | (S.real < 0.0)
        # S = 1 (L = 0, a channel without feedback): inf or nan, never kept below
        with np.errstate(divide="ignore", invalid="ignore"):
            gmc = np.abs(S / (1.0 - S))  # 1 / |L|
        # |L| below 1e-9 or above 1e9 (|GM| above 180 dB): a zero or pole of L there (pure
        # rate feedback, a double integrator at omega = 0), not a crossover
        keep = real & outside & (gmc < GM_ZERO_LOOP) & (gmc > 1.0 / GM_ZERO_LOOP)
        for g, i, v, w in zip(gg[keep], ii[keep], gmc[keep], ww[keep], strict=True):
            cur = gm[g, i]
            if not np.isfinite(cur) or abs(np.log(v)) < abs(np.log(cur)):
                gm[g, i], wpc[g, i] = v, w
    return gm, pm, dm, wpc, wgc


def _sigma_max(M: np.ndarray) -> np.ndarray:
    """Largest singular value of each matrix: ``sqrt(lambda_max(M^H M))``.

    The largest eigenvalue of the Hermitian ``M^H M`` is accurate to round-off relative
    to itself (it is ``||M||^2``), and LAPACK's Hermitian eigenvalues (``heevd``) take
    about half the time of the singular values (``gesdd``) for these 6 x 6 matrices.
    """
    H = np.conj(np.swapaxes(M, -1, -2)) @ M
    return np.sqrt(np.maximum(np.linalg.eigvalsh(H)[..., -1], 0.0))


def _osborne(M: np.ndarray, iters: int = 8) -> np.ndarray:
    """Osborne-type balancing scalings ``d`` (..., m) of ``M`` (simultaneous updates).

    Each sweep equalizes the off-diagonal row and column 2-norms of ``D M D^-1``
    (``d_i <- d_i (c_i / r_i)^(1/4)``); any ``d`` gives an upper bound on ``mu``.
    """
    A = np.abs(M) ** 2
    m = M.shape[-1]
    A = A * (1.0 - np.eye(m))
    d2 = np.ones(M.shape[:-1])
    for _ in range(iters):
        inv = 1.0 / d2
        r = d2 * np.einsum("...ij,...j->...i", A, inv)
        c = inv * np.einsum("...ji,...j->...i", A, d2)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where((r > 0) & (c > 0), np.sqrt(c / r), 1.0)
        d2 = d2 * f
        d2 = d2 / np.exp(np.mean(np.log(d2), axis=-1, keepdims=True))
    return np.sqrt(d2)


def _mu_upper(M: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
    """``sigma_max(D M D^-1)``, an upper bound on ``mu`` (diagonal complex blocks)."""
    if d is None:
        d = _osborne(M)
    return _sigma_max(M * d[..., :, None] / d[..., None, :])


def _mu_refined(M: np.ndarray, logd: np.ndarray | None = None, steps: int = 30):
    """``min_D sigma_max(D M D^-1)`` by gradient steps on ``log d``.

    ``d sigma / d log d_i = sigma (|u_i|^2 - |v_i|^2)`` with ``u, v`` the top singular
    vectors; steps grow on success and shrink on failure. Starts from ``logd`` (warm
    start) or from Osborne's scalings. Returns ``(bound, logd)``; the bound agrees with
    SLICOT ``ab13md`` to about 1e-4 (tests).
    """
    if logd is None:
        logd = np.log(_osborne(M))
    d = np.exp(logd)
    best = _mu_upper(M, d)
    step = np.full(M.shape[:-2], 0.5)
    for _ in range(steps):
        dd = np.exp(logd)
        N = M * dd[..., :, None] / dd[..., None, :]
        U, _, Vh = np.linalg.svd(N)
        grad = np.abs(U[..., :, 0]) ** 2 - np.abs(Vh[..., 0, :]) ** 2
        trial = logd - step[..., None] * grad
        val = _mu_upper(M, np.exp(trial))
        better = val < best
        best = np.where(better, val, best)
        logd = np.where(better[..., None], trial, logd)
        step = np.where(better, step * 1.5, step * 0.5)
    return best, logd


def _mu_peak(full_at, w0: np.ndarray, span: float = 0.12, n: int = 7):
    """Largest optimized-D bound near ``w0`` (G,): a warm-started stencil and a parabola.

    The Osborne bound that locates the peak on the grid is a few per cent high and its
    maximum can sit a few per cent away from the optimized bound's, so the optimized
    bound is evaluated on ``w0 * exp(linspace(-span, span, n))`` (each point warm-started
    from its neighbour's scalings) and at the vertex of the parabola (in ``log omega``)
    through the best stencil point and its neighbours.
    """
    G = w0.shape[0]
    rows = np.arange(G)
    offs = np.linspace(-span, span, n)
    eye = np.eye(full_at(w0).shape[-1])
    vals = np.empty((G, n))
    logds = np.empty((G, n, eye.shape[0]))
    c = n // 2
    M = full_at(w0) - 0.5 * eye
    vals[:, c], logds[:, c] = _mu_refined(M, steps=15)
    for direction in (range(c + 1, n), range(c - 1, -1, -1)):
        logd = logds[:, c]
        for j in direction:
            M = full_at(w0 * np.exp(offs[j])) - 0.5 * eye
            vals[:, j], logd = _mu_refined(M, logd, steps=4)
            logds[:, j] = logd
    j = np.argmax(vals, axis=1)
    best_v = vals[rows, j]
    best_w = w0 * np.exp(offs[j])
    inner = (j > 0) & (j < n - 1)
    if inner.any():
        jj = np.clip(j, 1, n - 2)
        y0, y1, y2 = vals[rows, jj - 1], vals[rows, jj], vals[rows, jj + 1]
        h = offs[1] - offs[0]
        den = y0 - 2 * y1 + y2
        with np.errstate(divide="ignore", invalid="ignore"):
            shift = np.where(den < 0, 0.5 * h * (y0 - y2) / den, 0.0)
        shift = np.clip(np.nan_to_num(shift), -h, h)
        wv = w0 * np.exp(offs[jj] + shift)
        M = full_at(wv) - 0.5 * eye
        v, _ = _mu_refined(M, logds[rows, jj], steps=8)
        upd = inner & (v > best_v)
        best_v = np.where(upd, v, best_v)
        best_w = np.where(upd, wv, best_w)
    return best_v, best_w


def _peak_refine(fun, w: np.ndarray, vals: np.ndarray, n_candidates: int = 2, iters: int = 40):
    """Refine the maxima of ``fun`` (vectorized over loops) around the best grid points.

    ``w``, ``vals``: (G, k); ``fun(omega (G,)) -> (G,)``. Golden-section search in
    ``log omega`` between the grid neighbours of the ``n_candidates`` largest grid
    values. Returns (peak value, frequency), each (G,).
    """
    G, k = w.shape
    rows = np.arange(G)
    lw = np.log(w)
    order = np.argsort(-vals, axis=1)[:, :n_candidates]
    best_v = vals[rows, order[:, 0]].copy()
    best_w = w[rows, order[:, 0]].copy()
    phi = (np.sqrt(5) - 1) / 2
    for c in range(order.shape[1]):
        j = order[:, c]
        a = lw[rows, np.maximum(j - 1, 0)]
        b = lw[rows, np.minimum(j + 1, k - 1)]
        x1 = b - phi * (b - a)
        x2 = a + phi * (b - a)
        f1, f2 = fun(np.exp(x1)), fun(np.exp(x2))
        for _ in range(iters):
            left = f1 > f2  # the maximum lies in [a, x2]
            a, b = np.where(left, a, x1), np.where(left, x2, b)
            xn = np.where(left, b - phi * (b - a), a + phi * (b - a))
            fn = fun(np.exp(xn))
            x1, x2, f1, f2 = (
                np.where(left, xn, x2),
                np.where(left, x1, xn),
                np.where(left, fn, f2),
                np.where(left, f1, fn),
            )
        xm = np.where(f1 > f2, x1, x2)
        fm = np.maximum(f1, f2)
        upd = fm > best_v
        best_v = np.where(upd, fm, best_v)
        best_w = np.where(upd, np.exp(xm), best_w)
    return best_v, best_w


def evaluate_margins(
    batch: LoopBatch,
    *,
    n_dense: int = 400,
    n_coarse: int = 60,
    w_lo: float = 1e-4,
    w_hi: float = 1e5,
) -> BatchMargins:
    """All margins of a batch of loops (see the module docstring).

    Parameters
    ----------
    batch : LoopBatch
    n_dense : int
        Log-spaced frequencies bracketing the crossovers (plus the pole frequencies).
    n_coarse : int
        Log-spaced frequencies locating the peaks of ``sigma_max(S)`` and of ``mu``.
    w_lo, w_hi : float
        Frequency range in rad/s (capped at the Nyquist frequency in discrete time;
        extended to a decade beyond the closed-loop poles).
    """
    m = batch.m
    if batch.n:
        _, wa = batch.pole_frequencies()
        w_hi = max(w_hi, 10 * float(np.max(wa)))
        nz = wa[wa > 0]
        if nz.size:
            w_lo = min(w_lo, 0.01 * float(np.min(nz)))
    omega = batch.grid(n_dense, w_lo, w_hi, n_pole=12)
    Sd = batch.diag_grid(omega)
    gm, pm, dm, wpc, wgc = _crossings(batch, omega, Sd)

    wc = batch.grid(n_coarse, w_lo, w_hi, n_pole=2)
    Sf = batch.full(wc)
    sig = _sigma_max(Sf)
    eye = np.eye(m)

    def sig_fun(w):
        return _sigma_max(batch.full(w[:, None])[:, 0])

    def mu_fun(w):
        return _mu_upper(batch.full(w[:, None])[:, 0] - 0.5 * eye)

    peak, wpeak = _peak_refine(sig_fun, wc, sig)
    mu = _mu_upper(Sf - 0.5 * eye)
    _, w_osb = _peak_refine(mu_fun, wc, mu)
    mu_best, w_mu = _mu_peak(lambda w: batch.full(w[:, None])[:, 0], w_osb)
    with np.errstate(divide="ignore"):
        alpha = np.where(mu_best > 0, 1.0 / mu_best, _INF)
    return BatchMargins(
        stable=batch.stable(),
        gain_margin=gm,
        phase_margin_deg=pm,
        delay_margin_s=dm,
        phase_crossover=wpc,
        gain_crossover=wgc,
        disk_alpha=alpha,
        disk_frequency=w_mu,
        peak_sensitivity=peak,
        peak_frequency=wpeak,
        poles=batch.lam,
    )
