"""Simulation results: an immutable object with named signals, status and statistics."""

from __future__ import annotations

import enum
import json
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .io import result_to_xarray, to_jsonable

__all__ = ["SimResult", "Status", "to_jsonable"]

REFERENCE_NAMES = ("theta1", "theta2", "delta11", "delta12", "delta21", "delta22")
"""Entries of a reference ``x_d`` (the paper's coordinates)."""


class Status(enum.StrEnum):
    """Outcome of a simulation."""

    OK = "ok"
    """The integration reached the final time."""
    FAILED = "failed"
    """The integrator stopped with an error (see the message); data up to ``t_reached``."""
    DIVERGED = "diverged"
    """The state left the divergence bound or became non-finite; data up to ``t_reached``."""


def _frozen(a) -> np.ndarray:
    arr = np.array(a, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class SimResult:
    """Result of :func:`workbench.simulate`.

    Arrays are read-only; on failure they hold the trajectory up to ``t_reached``.

    Attributes
    ----------
    t : ndarray (n,)
        Output times.
    x : ndarray (n, 12)
        Plant states, columns named by ``state_names``.
    u : ndarray (n, 6)
        Applied inputs (after saturation), columns ``input_names``.
    z : ndarray (n, nz)
        Controller states, columns ``controller_state_names``.
    platform : ndarray (n, 2)
        Platform position ``[x_p, y_p]`` in m.
    reference : ndarray (n, 6) or None
        Reference ``x_d`` at the output times (closed loop).
    reference_tracked : bool
        Whether the controller tracked ``reference`` (False for open loop and for a
        controller that ignores its reference, whose ``reference`` is only the default
        the loop was handed); figures draw the reference only if True.
    signals : mapping of str to ndarray
        Extra recorded signals (for example ``ghat``, the NN output).
    status : Status
    message : str
        What happened, and on failure what to try.
    t_reached : float
        Last time with valid data.
    wall_time_s : float
        Wall time of the integration itself.
    build_time_s : float
        Wall time of building (and compiling) the closed-loop functions.
    stats : mapping
        Solver statistics (steps, right-hand-side evaluations, ...).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    z: np.ndarray
    platform: np.ndarray
    state_names: tuple
    input_names: tuple
    controller_state_names: tuple = ()
    reference: np.ndarray | None = None
    reference_platform: np.ndarray | None = None
    signals: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    status: Status = Status.OK
    message: str = ""
    t_reached: float = 0.0
    wall_time_s: float = 0.0
    build_time_s: float = 0.0
    stats: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    controller: str = "open-loop"
    integrator: str = "cvodes"
    params: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    reference_tracked: bool | None = None

    def __post_init__(self) -> None:
        if self.reference_tracked is None:  # by default: a reference was recorded
            object.__setattr__(self, "reference_tracked", self.reference is not None)
        object.__setattr__(self, "reference_tracked", bool(self.reference_tracked))
        for name in ("t", "x", "u", "z", "platform"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        for name in ("reference", "reference_platform"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _frozen(v))
        object.__setattr__(
            self,
            "signals",
            MappingProxyType({k: _frozen(v) for k, v in dict(self.signals).items()}),
        )
        object.__setattr__(self, "stats", MappingProxyType(dict(self.stats)))
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))
        object.__setattr__(self, "status", Status(self.status))

    # ------------------------------------------------------------------ access
    @property
    def ok(self) -> bool:
        """True if the simulation reached its final time."""
        return self.status is Status.OK

    def state(self, name: str) -> np.ndarray:
        """One state trajectory by name (``theta2``, ``ddelta21``, ...)."""
        try:
            return self.x[:, self.state_names.index(name)]
        except ValueError:
            raise KeyError(f"unknown state {name!r}; states are {self.state_names}") from None

    def input(self, name: str) -> np.ndarray:
        """One input trajectory by name (``Q1`` ... ``Q6``)."""
        try:
            return self.u[:, self.input_names.index(name)]
        except ValueError:
            raise KeyError(f"unknown input {name!r}; inputs are {self.input_names}") from None

    # ------------------------------------------------------------------ export
    def to_pandas(self):
        """A DataFrame indexed by time with every state, input, controller state,
        the platform position, the reference and the recorded signals."""
        import pandas as pd

        cols: dict[str, np.ndarray] = {}
        for i, n in enumerate(self.state_names):
            cols[n] = self.x[:, i]
        for i, n in enumerate(self.input_names):
            cols[n] = self.u[:, i]
        cols["platform_x"] = self.platform[:, 0]
        cols["platform_y"] = self.platform[:, 1]
        if self.reference is not None:
            # references are 6-vectors in the paper's coordinates, whatever the plant's modes
            for i, n in enumerate(REFERENCE_NAMES[: self.reference.shape[1]]):
                cols[f"ref_{n}"] = self.reference[:, i]
        if self.reference_platform is not None:
            cols["ref_platform_x"] = self.reference_platform[:, 0]
            cols["ref_platform_y"] = self.reference_platform[:, 1]
        for i, n in enumerate(self.controller_state_names):
            cols[f"ctrl_{n}"] = self.z[:, i]
        for k, v in self.signals.items():
            v2 = v.reshape(len(self.t), -1)
            if v2.shape[1] == 1:
                cols[k] = v2[:, 0]
            else:
                for j in range(v2.shape[1]):
                    cols[f"{k}{j + 1}"] = v2[:, j]
        df = pd.DataFrame(cols, index=pd.Index(self.t, name="t"))
        df.attrs.update(self.summary())
        return df

    def to_xarray(self):
        """An ``xarray.Dataset`` (dimensions t, state, input, ...), e.g. for NetCDF."""
        return result_to_xarray(self)

    def plot(self, signals=None, axes=None):
        """Plot named states or inputs against time (one panel each); returns the axes.

        The reference is drawn only if the controller tracked it (``reference_tracked``).
        Panels are labelled with the signals' units.

        Parameters
        ----------
        signals : sequence of str, optional
            State names (``theta2``, ``ddelta21``, ...) or input names (``Q2``, ``u2``),
            or ``"platform_error"`` (needs a reference). Default ``theta2``, ``delta21``
            and the plant's second input (``Q2``; ``u2``, a spool command, on the
            valve-driven boom).
        axes : sequence of matplotlib axes, optional
        """
        import matplotlib.pyplot as plt

        from .model.units import quantity

        if signals is None:
            signals = ("theta2", "delta21", self.input_names[1])
        if axes is None:
            _, axes = plt.subplots(
                len(signals), 1, figsize=(7, 2.2 * len(signals)), sharex=True, squeeze=False
            )
            axes = axes[:, 0]
        for ax, name in zip(axes, signals, strict=True):
            if name in self.state_names:
                y = self.state(name)
                if (
                    self.reference_tracked
                    and self.reference is not None
                    and name in REFERENCE_NAMES
                ):
                    i = REFERENCE_NAMES.index(name)
                    ax.plot(self.t, self.reference[:, i], "k:", lw=1, label="reference")
            elif name in self.input_names:
                y = self.input(name)
            elif name == "platform_error" and self.reference_platform is not None:
                y = np.linalg.norm(self.platform - self.reference_platform, axis=1)
            else:
                raise KeyError(f"unknown signal {name!r}")
            ax.plot(self.t, y, lw=1.2, label=self.controller)
            units = "m" if name == "platform_error" else quantity(name)[0]
            ax.set_ylabel(name if units == "1" else f"{name} ({units})")
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("t (s)")
        axes[0].legend(fontsize=8)
        axes[0].set_title(f"{self.controller}: {self.status.value}", fontsize=10)
        return axes

    def summary(self) -> dict:
        """Status, timing and solver statistics as a JSON-ready dict."""
        return {
            "controller": self.controller,
            "integrator": self.integrator,
            "status": self.status.value,
            "message": self.message,
            "t_reached": float(self.t_reached),
            "wall_time_s": float(self.wall_time_s),
            "build_time_s": float(self.build_time_s),
            "stats": {
                k: (v if isinstance(v, (int, float, str)) else str(v))
                for k, v in self.stats.items()
            },
        }

    def __repr__(self) -> str:
        return (
            f"SimResult(controller={self.controller!r}, status={self.status.value!r}, "
            f"t_reached={self.t_reached:g}, n={len(self.t)}, wall_time_s={self.wall_time_s:.3g})"
        )

    def to_json(self) -> str:
        return json.dumps(self.summary())
