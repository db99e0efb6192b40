"""Mamdani inference of the self-tuning fuzzy PID (MODEL_NOTES.md, "Fuzzy PID").

The gain adapter of references [1] (Miao et al.) and [4] (Meng) of the paper: two inputs,
the error ``e`` and its rate ``ec``, normalized to the universe ``[-3, 3]``; seven labels
``NB NM NS ZO PS PM PB`` with triangular membership functions (peaks at -3, -2, ..., 3,
feet at the neighbouring peaks, shoulders clipped at the ends of the universe); 49 rules
``IF e is A AND ec is B THEN dK is C`` for each of ``dKp``, ``dKi``, ``dKd``; AND = min,
min implication (clipping), max aggregation and centroid defuzzification.

Two implementations of the same inference live here:

* :meth:`FuzzyRuleBase.infer`, a vectorized NumPy inference that is **exact** for this
  membership layout: the aggregated output set is piecewise linear, and the centroid
  integrals are evaluated in closed form over all its breakpoints (peaks, midpoints
  between peaks where adjacent slopes cross, and every point where a slope crosses a
  firing level). It tabulates the control surfaces (:meth:`FuzzyRuleBase.surfaces`)
  that the controller evaluates as CasADi interpolants (:meth:`FuzzyRuleBase.casadi_surfaces`).
* :meth:`FuzzyRuleBase.skfuzzy_infer`, the peer reference built from scikit-fuzzy's
  functions along the algorithm of ``skfuzzy.control`` (scikit-fuzzy is a test
  dependency, imported only there). It samples the output universe
  (``output_resolution`` points, plus the points where each clipped term meets its
  level), so it differs from the exact centroid by a small discretization error.

The rule tables are indexed ``table[i][j]`` with row ``i`` the label of ``e`` and column
``j`` the label of ``ec``, both in the order NB ... PB.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..params import ConfigurationError

__all__ = [
    "LABELS",
    "DEFAULT_RULES",
    "FuzzyRuleBase",
    "parse_rule_table",
    "triangular_memberships",
]

LABELS: tuple[str, ...] = ("NB", "NM", "NS", "ZO", "PS", "PM", "PB")
"""The seven linguistic labels, negative big ... positive big."""

OUTPUTS: tuple[str, ...] = ("dkp", "dki", "dkd")
"""Names of the three gain corrections, in this order."""


def parse_rule_table(text: str) -> tuple[tuple[str, ...], ...]:
    """A rule table from text: one row per line, labels separated by spaces.

    A leading ``"NB:"`` row label is allowed and ignored. Validation is left to
    :class:`FuzzyRuleBase`.
    """
    rows = []
    for line in text.strip().splitlines():
        if ":" in line:
            line = line.split(":", 1)[1]
        if line.strip():
            rows.append(tuple(line.split()))
    return tuple(rows)


# MODEL_NOTES.md, "Fuzzy PID" (the commonly used table of refs. [1], [4]); rows e, cols ec
DEFAULT_RULES: dict[str, tuple[tuple[str, ...], ...]] = {
    "dkp": parse_rule_table(
        """
        NB: PB PB PM PM PS ZO ZO
        NM: PB PB PM PS PS ZO NS
        NS: PM PM PM PS ZO NS NS
        ZO: PM PM PS ZO NS NM NM
        PS: PS PS ZO NS NS NM NM
        PM: PS ZO NS NM NM NM NB
        PB: ZO ZO NM NM NM NB NB
        """
    ),
    "dki": parse_rule_table(
        """
        NB: NB NB NM NM NS ZO ZO
        NM: NB NB NM NS NS ZO ZO
        NS: NB NM NS NS ZO PS PS
        ZO: NM NM NS ZO PS PM PM
        PS: NM NS ZO PS PS PM PB
        PM: ZO ZO PS PS PM PB PB
        PB: ZO ZO PS PM PM PB PB
        """
    ),
    "dkd": parse_rule_table(
        """
        NB: PS NS NB NB NB NM PS
        NM: PS NS NB NM NM NS ZO
        NS: ZO NS NM NM NS NS ZO
        ZO: ZO NS NS NS NS NS ZO
        PS: ZO ZO ZO ZO ZO ZO ZO
        PM: PB PS PS PS PS PS PB
        PB: PB PM PM PM PS PS PB
        """
    ),
}
"""The rule base of MODEL_NOTES.md: ``DEFAULT_RULES[name][i][j]`` for e = LABELS[i],
ec = LABELS[j]."""


def triangular_memberships(v, universe: float = 3.0) -> np.ndarray:
    """Memberships of ``v`` in the seven labels, shape ``(n, 7)``.

    Triangles of half-width ``universe / 3`` peaked at ``-universe, ..., universe``;
    ``v`` is clipped to the universe first, so the memberships of each point sum to 1.
    """
    v = np.clip(np.asarray(v, dtype=float).reshape(-1, 1), -universe, universe)
    step = universe / 3.0
    centers = np.linspace(-universe, universe, 7).reshape(1, -1)
    return np.maximum(0.0, 1.0 - np.abs(v - centers) / step)


def _check_table(name: str, table) -> tuple[tuple[int, ...], ...]:
    """Label indices of a 7x7 table, or a ConfigurationError naming the field."""
    where = f"FuzzyRuleBase.{name}"
    try:
        rows = [tuple(row) for row in table]
    except TypeError:
        raise ConfigurationError(
            f"{where} must be a 7x7 table of labels, got {table!r}", name, table
        ) from None
    if len(rows) != 7:
        raise ConfigurationError(
            f"{where} must have 7 rows (e = NB ... PB) of 7 labels, got {len(rows)} rows",
            name,
            table,
        )
    out = []
    for i, row in enumerate(rows):
        if len(row) != 7:
            raise ConfigurationError(
                f"{where} row {LABELS[i]} must have 7 labels (ec = NB ... PB), got {len(row)}",
                name,
                table,
            )
        idx = []
        for j, lab in enumerate(row):
            if not isinstance(lab, str) or lab.upper() not in LABELS:
                raise ConfigurationError(
                    f"{where}[{LABELS[i]}][{LABELS[j]}] must be one of {LABELS}, got {lab!r}",
                    name,
                    table,
                )
            idx.append(LABELS.index(lab.upper()))
        out.append(tuple(idx))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class FuzzyRuleBase:
    """Rule base and inference of the fuzzy gain adapter (refs. [1], [4]; MODEL_NOTES.md).

    Parameters
    ----------
    dkp, dki, dkd : sequence of 7 sequences of 7 labels
        Rule tables of the corrections ``dKp``, ``dKi``, ``dKd``: entry ``[i][j]`` is the
        consequent of ``IF e is LABELS[i] AND ec is LABELS[j]`` (default: the table of
        MODEL_NOTES.md, :data:`DEFAULT_RULES`).
    universe : float
        Half-width of the normalized universes of the inputs and outputs (3: the
        universe is ``[-3, 3]``). Inputs outside are clipped to it.
    output_resolution : int
        Points of the sampled output universe of the scikit-fuzzy reference (>= 7).

    Notes
    -----
    The defuzzified output of a full ``PB`` consequent alone is the centroid of the
    shoulder triangle, ``universe * 8/9`` (2.667 of 3), so the outputs stay inside
    ``[-8/9, 8/9] * universe``.

    Examples
    --------
    >>> rb = FuzzyRuleBase()
    >>> out = rb.infer([0.0], [0.0])
    >>> [round(float(out[k][0]), 12) for k in ("dkp", "dki", "dkd")]
    [0.0, 0.0, -1.0]
    """

    dkp: tuple = DEFAULT_RULES["dkp"]
    dki: tuple = DEFAULT_RULES["dki"]
    dkd: tuple = DEFAULT_RULES["dkd"]
    universe: float = 3.0
    output_resolution: int = 601

    def __post_init__(self) -> None:
        idx = {}
        for name in OUTPUTS:
            idx[name] = _check_table(name, getattr(self, name))
            object.__setattr__(
                self, name, tuple(tuple(LABELS[k] for k in row) for row in idx[name])
            )
        object.__setattr__(self, "_index", {k: np.array(v, dtype=int) for k, v in idx.items()})
        u = self.universe
        if isinstance(u, bool) or not isinstance(u, (int, float, np.floating, np.integer)):
            raise ConfigurationError(
                f"FuzzyRuleBase.universe must be a number > 0, got {u!r}", "universe", u
            )
        if not (np.isfinite(u) and u > 0):
            raise ConfigurationError(
                f"FuzzyRuleBase.universe must be finite and > 0, got {u!r}", "universe", u
            )
        object.__setattr__(self, "universe", float(u))
        r = self.output_resolution
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or r < 7:
            raise ConfigurationError(
                f"FuzzyRuleBase.output_resolution must be an integer >= 7, got {r!r}",
                "output_resolution",
                r,
            )

    # ------------------------------------------------------------------ tables
    def table(self, name: str) -> np.ndarray:
        """Consequent label indices (7, 7) of the table ``name`` (0 = NB ... 6 = PB)."""
        if name not in OUTPUTS:
            raise ValueError(f"unknown output {name!r}; choose from {OUTPUTS}")
        return self._index[name].copy()

    def centers(self) -> np.ndarray:
        """Peaks of the seven labels on the universe."""
        return np.linspace(-self.universe, self.universe, 7)

    # ------------------------------------------------------------------ NumPy inference
    def infer(self, e, ec, outputs=OUTPUTS) -> dict[str, np.ndarray]:
        """Exact Mamdani inference at points ``(e, ec)`` of the normalized universe.

        Parameters
        ----------
        e, ec : array_like
            Normalized error and error rate (same shape); clipped to the universe.
        outputs : sequence of str
            Which of ``"dkp", "dki", "dkd"`` to compute.

        Returns
        -------
        dict
            Defuzzified outputs on the normalized universe, each of the shape of ``e``.
        """
        e = np.asarray(e, dtype=float)
        ec = np.asarray(ec, dtype=float)
        if e.shape != ec.shape:
            raise ValueError(f"e and ec must have the same shape, got {e.shape} and {ec.shape}")
        shape = e.shape
        mu_e = triangular_memberships(e.ravel(), self.universe)
        mu_ec = triangular_memberships(ec.ravel(), self.universe)
        # rule firing strengths (n, 7, 7): AND = min
        fire = np.minimum(mu_e[:, :, None], mu_ec[:, None, :])
        out = {}
        for name in outputs:
            tab = self.table(name).ravel()
            fr = fire.reshape(fire.shape[0], 49)
            # strength of each consequent label: max over the rules that conclude it
            level = np.zeros((fr.shape[0], 7))
            for k in range(7):
                sel = tab == k
                if sel.any():
                    level[:, k] = fr[:, sel].max(axis=1)
            out[name] = self._centroid(level).reshape(shape)
        return out

    def _centroid(self, level: np.ndarray) -> np.ndarray:
        """Exact centroid of ``mu(y) = max_k min(level_k, T_k(y))`` for each row of ``level``.

        On the interval between the peaks of labels k and k+1 only ``T_k`` (falling) and
        ``T_{k+1}`` (rising) are non-zero. In the local coordinate ``t`` in [0, 1] the set
        is ``max(min(l_k, 1 - t), min(l_{k+1}, t))``, which is linear between the
        breakpoints ``0, 1, 1/2, 1 - l_k, l_k, l_{k+1}, 1 - l_{k+1}``; the integrals of
        ``mu`` and ``y mu`` are exact sums of trapezoids over them.
        """
        U = self.universe
        s = U / 3.0
        c = self.centers()
        n = level.shape[0]
        lk, lk1 = level[:, :-1, None], level[:, 1:, None]  # (n, 6, 1)
        t = np.concatenate(
            [
                np.broadcast_to(np.array([0.0, 0.5, 1.0]), (n, 6, 3)),
                1.0 - lk,
                lk,
                lk1,
                1.0 - lk1,
            ],
            axis=2,
        )
        t = np.sort(t, axis=2)
        mu = np.maximum(np.minimum(lk, 1.0 - t), np.minimum(lk1, t))
        y = c[None, :-1, None] + s * t
        h = np.diff(y, axis=2)
        y0, y1 = y[..., :-1], y[..., 1:]
        m0, m1 = mu[..., :-1], mu[..., 1:]
        area = np.sum(h * (m0 + m1), axis=(1, 2)) / 2.0
        moment = np.sum(h * (y0 * (2 * m0 + m1) + y1 * (m0 + 2 * m1)), axis=(1, 2)) / 6.0
        if np.any(area <= 0):
            raise ValueError("no rule fires at some point: the rule base does not cover it")
        return moment / area

    def surfaces(self, n_grid: int = 121) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The three control surfaces on an ``n_grid x n_grid`` grid of the universe.

        Returns
        -------
        grid : numpy.ndarray (n_grid,)
            Grid of both inputs (``linspace(-universe, universe, n_grid)``).
        values : dict
            ``values[name][i, j]`` = output at ``(e, ec) = (grid[i], grid[j])``.
        """
        if isinstance(n_grid, bool) or not isinstance(n_grid, (int, np.integer)) or n_grid < 7:
            raise ValueError(f"n_grid must be an integer >= 7, got {n_grid!r}")
        grid, values = _tabulate(self.dkp, self.dki, self.dkd, self.universe, int(n_grid))
        return grid.copy(), {k: v.copy() for k, v in values.items()}

    def casadi_surfaces(self, n_grid: int = 121, method: str = "linear") -> dict[str, ca.Function]:
        """The surfaces as CasADi interpolants ``f(e, ec)`` (callable on SX, MX or numbers).

        ``method`` is ``"linear"`` (bilinear on the grid, exact at the nodes) or
        ``"bspline"``. Inputs must be clipped to the universe by the caller.
        """
        if method not in ("linear", "bspline"):
            raise ValueError(f"method must be 'linear' or 'bspline', got {method!r}")
        grid, values = self.surfaces(n_grid)
        out = {}
        for name, v in values.items():
            f = ca.interpolant(f"fuzzy_{name}", method, [grid, grid], v.ravel(order="F"))
            e, ec = ca.SX.sym("e"), ca.SX.sym("ec")
            out[name] = ca.Function(name, [e, ec], [f(ca.vertcat(e, ec))], ["e", "ec"], [name])
        return out

    # ------------------------------------------------------------------ scikit-fuzzy peer
    def skfuzzy_infer(self, e, ec) -> dict[str, np.ndarray]:
        """Mamdani inference with scikit-fuzzy's functions at the points ``(e, ec)``.

        The peer reference, built from ``skfuzzy.trimf``, ``interp_membership``,
        ``interp_universe`` and ``defuzz(..., "centroid")`` along the algorithm of
        ``skfuzzy.control`` (whose import needs networkx, not a dependency here): the
        input memberships are interpolated on ``linspace(-U, U, 61)`` (the kinks of the
        triangles are grid points, so they are exact), rule strengths are ``fmin`` of the
        two memberships, the strength of a consequent label is the ``fmax`` over its
        rules, the output universe (``output_resolution`` points) is refined by the
        points where each term reaches its strength, each term is clipped at its
        strength, the clipped terms are aggregated by ``fmax`` and defuzzified by
        centroid. Inputs are clipped to the universe.
        """
        import skfuzzy as fuzz

        U = self.universe
        s = U / 3.0
        c = self.centers()
        e = np.clip(np.asarray(e, dtype=float).ravel(), -U, U)
        ec = np.clip(np.asarray(ec, dtype=float).ravel(), -U, U)
        if e.shape != ec.shape:
            raise ValueError(f"e and ec must have the same shape, got {e.shape} and {ec.shape}")
        u_in = np.linspace(-U, U, 61)
        u_out = np.linspace(-U, U, self.output_resolution)

        def terms(universe):
            return [
                fuzz.trimf(universe, [max(c[k] - s, -U), c[k], min(c[k] + s, U)]) for k in range(7)
            ]

        mf_in, mf_out = terms(u_in), terms(u_out)
        out = {name: np.empty(e.size) for name in OUTPUTS}
        for n in range(e.size):
            mu_e = [fuzz.interp_membership(u_in, mf, e[n]) for mf in mf_in]
            mu_ec = [fuzz.interp_membership(u_in, mf, ec[n]) for mf in mf_in]
            for name in OUTPUTS:
                tab = self._index[name]
                cut = np.zeros(7)
                for i in range(7):
                    for j in range(7):
                        k = tab[i, j]
                        cut[k] = np.fmax(cut[k], np.fmin(mu_e[i], mu_ec[j]))
                extra = [fuzz.interp_universe(u_out, mf_out[k], cut[k]) for k in range(7)]
                universe = np.union1d(u_out, np.concatenate([np.ravel(x) for x in extra]))
                agg = np.zeros_like(universe)
                for k in range(7):
                    if cut[k] > 0:
                        mf = fuzz.interp_membership(u_out, mf_out[k], universe)
                        agg = np.fmax(agg, np.fmin(cut[k], mf))
                out[name][n] = fuzz.defuzz(universe, agg, "centroid")
        return out


@lru_cache(maxsize=8)
def _tabulate(dkp, dki, dkd, universe, n_grid):
    """Surfaces of a rule base on a grid, cached: controllers are built often."""
    rb = FuzzyRuleBase(dkp=dkp, dki=dki, dkd=dkd, universe=universe)
    grid = np.linspace(-universe, universe, n_grid)
    E, EC = np.meshgrid(grid, grid, indexing="ij")
    values = rb.infer(E, EC)
    for v in values.values():
        v.setflags(write=False)
    grid.setflags(write=False)
    return grid, values
