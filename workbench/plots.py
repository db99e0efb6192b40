"""Figures shared by the studies and the notebooks (matplotlib, no display needed)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402

from .model.boom import INPUT_NAMES  # noqa: E402
from .model.units import quantity  # noqa: E402
from .result import SimResult  # noqa: E402

__all__ = ["paired_figure", "signal_getters", "input_label", "draws_reference", "save"]

STYLE = {
    "reference": dict(color="k", lw=1.0, ls=":"),
    "ideal": dict(color="0.55", lw=1.2, ls="--"),
}


def input_label(name: str) -> str:
    """Axis label of a plant input, by its name and units (``"Q2 (N m)"``, ``"F1 (N)"``;
    a dimensionless spool command by what it is, ``"u1, spool command of valve 1 ..."``).
    """
    units, long_name = quantity(name)
    return f"{name}, {long_name}" if units == "1" else f"{name} ({units})"


def draws_reference(result: SimResult) -> bool:
    """Whether a figure may draw ``result``'s reference: only if its controller tracked
    it (no open-loop run, nor a controller that ignores the reference)."""
    return result.reference is not None and result.reference_tracked


def signal_getters(input_names=INPUT_NAMES) -> dict[str, tuple[str, Callable]]:
    """Named signals of a closed-loop result: label and ``f(result) -> (t, y)``.

    Parameters
    ----------
    input_names : sequence of str
        The plant's inputs (``SimResult.input_names``); the first two are signals named
        and labelled by them (default the paper's ``Q1``, ``Q2``; ``u1``, ``u2``, the
        spool commands, on the valve-driven boom).
    """

    def inp(i):
        return lambda r: (r.t, r.u[:, i])

    def err(i):
        return lambda r: (r.t, r.x[:, i] - r.reference[:, i])

    getters = {
        "theta2": ("theta2 (rad)", lambda r: (r.t, r.x[:, 1])),
        "theta2_ref": ("theta2 (rad)", lambda r: (r.t, r.reference[:, 1])),
        "theta2_error": ("theta2 error (rad)", err(1)),
        "platform_x": ("platform x (m)", lambda r: (r.t, r.platform[:, 0])),
        "platform_x_ref": ("platform x (m)", lambda r: (r.t, r.reference_platform[:, 0])),
        "platform_x_error": (
            "platform x error (m)",
            lambda r: (r.t, r.platform[:, 0] - r.reference_platform[:, 0]),
        ),
        "platform_y": ("platform y (m)", lambda r: (r.t, r.platform[:, 1])),
        "platform_y_ref": ("platform y (m)", lambda r: (r.t, r.reference_platform[:, 1])),
        "platform_y_error": (
            "platform y error (m)",
            lambda r: (r.t, r.platform[:, 1] - r.reference_platform[:, 1]),
        ),
        "delta21": ("delta21 (m)", lambda r: (r.t, r.x[:, 4])),
    }
    for i, name in enumerate(tuple(input_names)[:2]):
        getters[name] = (input_label(name), inp(i))
    return getters


def paired_figure(
    panels: Sequence[tuple[str, SimResult]],
    signal: Callable,
    ylabel: str,
    *,
    title: str = "",
    reference: Callable | None = None,
    ideal: SimResult | None = None,
    ideal_label: str = "exact-model backstepping (ideal)",
    extra: Mapping[str, Callable] | None = None,
):
    """One figure with a panel per result, as the paper's (a)/(b) figures.

    Parameters
    ----------
    panels : sequence of (label, SimResult)
        One panel each, labelled (a), (b), ...
    signal : callable
        ``signal(result) -> (t, y)``.
    ylabel : str
    reference : callable, optional
        ``reference(result) -> (t, y)`` drawn dotted in every panel whose result tracked
        its reference (:func:`draws_reference`: not in an open-loop panel).
    ideal : SimResult, optional
        Drawn dashed in every panel.
    extra : mapping of label to callable, optional
        Further curves per panel, ``f(result) -> (t, y)`` (e.g. the true g2 beside ghat2).
    """
    fig, axes = plt.subplots(
        1, len(panels), figsize=(5.2 * len(panels), 3.4), sharey=True, squeeze=False
    )
    for k, (ax, (label, res)) in enumerate(zip(axes[0], panels, strict=True)):
        if reference is not None and draws_reference(res):
            ax.plot(*reference(res), label="reference", **STYLE["reference"])
        if ideal is not None:
            ax.plot(*signal(ideal), label=ideal_label, **STYLE["ideal"])
        ax.plot(*signal(res), lw=1.3, label=label)
        for elabel, f in (extra or {}).items():
            ax.plot(*f(res), lw=1.0, ls="-.", label=elabel)
        ax.set_title(f"({chr(ord('a') + k)}) {label}", fontsize=10)
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[0][0].set_ylabel(ylabel)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def save(fig, path) -> str:
    """Save a figure as PNG and close it; return the path."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
