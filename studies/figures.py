"""Figures that mirror the thesis': tracking and error, motor commands, sliding variables with
the boundary layer, adaptive parameters, demanded against achieved virtual commands.

Each function takes labelled results (``{label: SimulationResult}``) of one scenario and writes
one PNG atomically; a :class:`FigureSet` is the set a comparison study draws for every scenario,
declared once per family of laws (:data:`CH3_FIGURES`, :data:`CH6_FIGURES`, :data:`CH4_FIGURES`),
plus the figures it draws once per study (the fuzzy surface of Fig. 4.11).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from models.geometry import VIRTUAL_AXES
from simulation.results import SimulationResult

from .metrics import identical_runs
from .output import pyplot, save_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .scenario import Scenario

__all__ = [
    "CH3_FIGURES",
    "CH4_FIGURES",
    "CH6_FIGURES",
    "FigureSet",
    "SignalFigure",
    "SurfaceFigure",
    "plot_adaptive",
    "plot_health_estimates",
    "plot_motor_commands",
    "plot_observer",
    "plot_sliding",
    "plot_surface",
    "plot_tracking",
    "plot_virtual",
]

_ANGLES = {"phi", "theta", "psi"}
_UNITS = {"x": "m", "y": "m", "z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}


def _scale(channel: str) -> float:
    return float(np.degrees(1.0)) if channel in _ANGLES else 1.0


def _mark(ax: Axes, fault_time: float | None) -> None:
    if fault_time is not None:
        ax.axvline(fault_time, color="k", lw=0.8, ls=":", label="_fault")
    ax.grid(True, alpha=0.3)


@dataclass(frozen=True)
class _Style:
    """How one design is drawn: its colour, and a dashed line with a note in the label when it
    flew exactly the trajectory of an earlier design (so overplotted curves stay visible)."""

    color: str
    ls: str
    label: str


def _styles(results: Mapping[str, SimulationResult]) -> dict[str, _Style]:
    same = identical_runs(results)
    return {label: _Style(f"C{j}", (0, (4, 3)) if label in same else "-",
                          label + (f" (identical to {same[label]})" if label in same else "")
                          + _lost_note(result))
            for j, (label, result) in enumerate(results.items())}


def _lost_note(result: SimulationResult) -> str:
    if result.metadata.get("completed", True):
        return ""
    reason = result.metadata.get("lost_control_reason") or "lost"
    return f", lost ({reason}) at {result.metadata['lost_control_at']:.2f} s"


def _mark_loss(ax: Axes, result: SimulationResult, y: np.ndarray, color: str) -> None:
    """A cross where a lost run ended."""
    if not result.metadata.get("completed", True) and result.t.size:
        ax.plot(result.t[-1], y[-1], "x", color=color, ms=8, mew=2, label="_lost")


def _legend(ax: Axes, **kwargs: object) -> None:
    """The legend beside the axes, so that it covers no data (none without labelled lines)."""
    if not ax.get_legend_handles_labels()[0]:
        return
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              **kwargs)


def plot_tracking(results: Mapping[str, SimulationResult], channels: Sequence[str], path: Path,
                  *, title: str, fault_time: float | None = None) -> Path:
    """Reference and response (top) and tracking error (bottom) for each channel; a cross
    marks where a lost run ended."""
    plt = pyplot()
    fig, axes = plt.subplots(2, len(channels), figsize=(4.5 * len(channels) + 3, 6),
                             squeeze=False, sharex=True)
    first = max(results.values(), key=lambda r: r.t.size)
    styles = _styles(results)
    for col, channel in enumerate(channels):
        k = _scale(channel)
        top, bottom = axes[0, col], axes[1, col]
        top.plot(first.t, k * first.reference_of(channel), "k--", lw=1.0, label="reference")
        for label, result in results.items():
            st = styles[label]
            value, error = k * result.rigid(channel), k * result.tracking_error(channel)
            top.plot(result.t, value, color=st.color, ls=st.ls, lw=1.0, label=st.label)
            bottom.plot(result.t, error, color=st.color, ls=st.ls, lw=1.0, label=st.label)
            _mark_loss(top, result, value, st.color)
            _mark_loss(bottom, result, error, st.color)
        top.set_ylabel(f"{channel} ({_UNITS[channel]})")
        bottom.set_ylabel(f"{channel} error ({_UNITS[channel]})")
        bottom.set_xlabel("time (s)")
        for ax in (top, bottom):
            _mark(ax, fault_time)
    _legend(axes[0, -1])
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_motor_commands(results: Mapping[str, SimulationResult], path: Path, *, title: str,
                        motors: Sequence[int] | None = None,
                        fault_time: float | None = None) -> Path:
    """Commands of the given motors (1-based; all by default), one panel per design, with the
    command cap where it is below 1."""
    plt = pyplot()
    fig, axes = plt.subplots(len(results), 1, figsize=(10, 2.6 * len(results)), squeeze=False,
                             sharex=True)
    for ax, (label, result) in zip(axes[:, 0], results.items(), strict=True):
        chosen = motors if motors is not None else range(1, result.n_motors + 1)
        for motor in chosen:
            ax.plot(result.t, result.command[:, motor - 1], lw=0.9, label=f"motor {motor}")
        cap = result.metadata.get("vehicle", {}).get("actuators", {}).get("u_max", 1.0)
        if cap < 1.0:
            ax.axhline(cap, color="r", lw=1.0, ls="--", label=f"command cap {cap:g}")
        ax.set_ylabel(f"{label}{_lost_note(result)}\ncommand u (1)", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        _mark(ax, fault_time)
    # One legend for the column: a motor has the same colour in every panel (each panel's
    # colour cycle starts over), so a legend per panel repeated it, at a second of drawing
    # per figure with 16 designs.
    handles: dict[str, object] = {}
    for ax in axes[:, 0]:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(name, handle)
    if handles:
        axes[0, 0].legend(list(handles.values()), list(handles), fontsize=7, loc="upper left",
                          bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, ncol=1)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_sliding(results: Mapping[str, SimulationResult], labels: Sequence[str], path: Path, *,
                 title: str, fault_time: float | None = None,
                 layer_key: str = "boundary_layer") -> Path:
    """Sliding variables ``signals["sigma"]`` with their boundary layer
    ``signals[layer_key]``; ``labels`` name the entries, with their units."""
    usable = {k: r for k, r in results.items() if "sigma" in r.signals}
    styles = _styles(usable)
    n = len(labels)
    plt = pyplot()
    fig, axes = plt.subplots(n, 1, figsize=(10, 2.4 * n), squeeze=False, sharex=True)
    for i, name in enumerate(labels):
        ax = axes[i, 0]
        for label, result in usable.items():
            st = styles[label]
            ax.plot(result.t, result.signals["sigma"][:, i], color=st.color, ls=st.ls, lw=0.9,
                    label=st.label)
        if usable:
            longest = max(usable.values(), key=lambda r: r.t.size)
            phi = longest.signals.get(layer_key)
            if phi is not None:
                # One layer per channel, or one shared by all.
                layer = phi.reshape(len(longest.t), -1)[:, min(i, phi.size // len(longest.t) - 1)]
                ax.plot(longest.t, layer, "k--", lw=0.8, label="boundary layer")
                ax.plot(longest.t, -layer, "k--", lw=0.8, label="_layer")
        ax.set_ylabel(f"sigma {name}", fontsize=8)
        _mark(ax, fault_time)
    return _finish(fig, axes[:, 0], path, title)


def plot_adaptive(results: Mapping[str, SimulationResult], key: str, labels: Sequence[str],
                  path: Path, *, title: str, fault_time: float | None = None) -> Path:
    """Adaptive parameters ``signals[key]`` (one column per label, with its unit) of the
    designs that have them; a one-entry signal (one value shared by every channel, as a
    common boundary layer) is drawn in every panel."""
    usable = {k: r for k, r in results.items() if key in r.signals}
    styles = _styles(usable)
    plt = pyplot()
    fig, axes = plt.subplots(len(labels), 1, figsize=(10, 2.4 * len(labels)), squeeze=False,
                             sharex=True)
    for i, name in enumerate(labels):
        ax = axes[i, 0]
        for label, result in usable.items():
            st = styles[label]
            signal = result.signals[key].reshape(result.t.size, -1)
            ax.plot(result.t, signal[:, min(i, signal.shape[1] - 1)], color=st.color,
                    ls=st.ls, lw=1.0, label=st.label)
        ax.set_ylabel(name, fontsize=8)
        _mark(ax, fault_time)
    return _finish(fig, axes[:, 0], path, title)


def plot_observer(results: Mapping[str, SimulationResult], key: str, axis: int, path: Path, *,
                  title: str, label: str, fault_time: float | None = None) -> Path:
    """The disturbance observer's estimate ``signals[key][:, axis]`` of the designs that have
    one, against the true disturbance of the run as an angular acceleration (Fig. 4.10)."""
    from .metrics import disturbance_acceleration

    usable = {k: r for k, r in results.items() if key in r.signals}
    styles = _styles(usable)
    plt = pyplot()
    fig, ax = plt.subplots(1, 1, figsize=(10, 3.6))
    if results:
        longest = max(results.values(), key=lambda r: r.t.size)
        ax.plot(longest.t, disturbance_acceleration(longest, axis), "k--", lw=1.0,
                label="true disturbance")
    for name, result in usable.items():
        st = styles[name]
        estimate = result.signals[key].reshape(result.t.size, -1)[:, axis]
        ax.plot(result.t, estimate, color=st.color, ls=st.ls, lw=1.0, label=f"{st.label} estimate")
    ax.set_ylabel(label, fontsize=8)
    _mark(ax, fault_time)
    return _finish(fig, [ax], path, title)


def plot_surface(x: np.ndarray, y: np.ndarray, z: np.ndarray, path: Path, *, title: str,
                 xlabel: str, ylabel: str, zlabel: str) -> Path:
    """A surface ``z[i, j] = f(x[j], y[i])`` over a grid, as the fuzzy surface of Fig. 4.11,
    with its contour map beside it."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 4.8))
    grid_x, grid_y = np.meshgrid(x, y)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.plot_surface(grid_x, grid_y, z, cmap="viridis", linewidth=0, antialiased=True)
    ax3.set_xlabel(xlabel, fontsize=8)
    ax3.set_ylabel(ylabel, fontsize=8)
    ax3.set_zlabel(zlabel, fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    lo, hi = float(np.min(z)), float(np.max(z))
    levels = np.linspace(lo, hi, 21) if hi > lo else np.array([lo - 0.5, lo + 0.5])
    contour = ax2.contourf(grid_x, grid_y, z, levels=levels, cmap="viridis")
    fig.colorbar(contour, ax=ax2, label=zlabel)
    ax2.set_xlabel(xlabel, fontsize=8)
    ax2.set_ylabel(ylabel, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_health_estimates(t: np.ndarray, truth: np.ndarray,
                          estimates: Mapping[str, tuple[np.ndarray, np.ndarray]], path: Path, *,
                          title: str, motors: Sequence[int] | None = None,
                          fault_time: float | None = None, alarm: float | None = 0.9) -> Path:
    """True against estimated effectiveness, one panel per actuator (Figs. 5.5 to 5.7).

    ``truth`` is (N, m) over ``t``; ``estimates`` maps a label to ``(t, estimate (N', m))``.
    ``motors`` (1-based) selects the panels (all by default); ``alarm`` draws the level below
    which a healthy motor's estimate is a false alarm.
    """
    m = truth.shape[1]
    chosen = list(motors) if motors is not None else list(range(1, m + 1))
    plt = pyplot()
    fig, axes = plt.subplots(len(chosen), 1, figsize=(10, 2.3 * len(chosen)), squeeze=False,
                             sharex=True)
    for ax, motor in zip(axes[:, 0], chosen, strict=True):
        ax.plot(t, truth[:, motor - 1], "k--", lw=1.2, label="true")
        for j, (label, (t_est, estimate)) in enumerate(estimates.items()):
            ax.plot(t_est, estimate[:, motor - 1], color=f"C{j}", lw=0.9, label=label)
        if alarm is not None:
            ax.axhline(alarm, color="0.6", lw=0.7, ls=":", label=f"alarm {alarm:g}")
        ax.set_ylabel(f"actuator #{motor}\neffectiveness l_c", fontsize=8)
        ax.set_ylim(-0.05, 1.1)
        _mark(ax, fault_time)
    return _finish(fig, axes[:, 0], path, title)


def _flyable_limits(usable: Mapping[str, SimulationResult], i: int) -> tuple[float, float]:
    """The y range of axis ``i`` spanned by the runs that completed (all runs if none did)."""
    kept = ([r for r in usable.values() if r.metadata.get("completed", True)]
            or list(usable.values()))
    values = np.concatenate([np.concatenate([r.signals["v_demand"][:, i],
                                             r.signals["nu_achieved"][:, i]]) for r in kept])
    values = values[np.isfinite(values)]
    if values.size == 0:
        return -1.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    pad = 0.1 * max(hi - lo, 1e-3)
    return lo - pad, hi + pad


def plot_virtual(results: Mapping[str, SimulationResult], path: Path, *, title: str,
                 fault_time: float | None = None) -> Path:
    """Demanded (dashed) against achieved (solid) virtual control, per axis. The axes span the
    runs that completed; a run that diverged beyond them is clipped and says so."""
    usable = {k: r for k, r in results.items() if "v_demand" in r.signals}
    plt = pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for i, axis_name in enumerate(VIRTUAL_AXES):
        ax = axes[i]
        lo, hi = _flyable_limits(usable, i) if usable else (-1.0, 1.0)
        for j, (label, result) in enumerate(usable.items()):
            color = f"C{j}"
            demand, achieved = result.signals["v_demand"][:, i], result.signals["nu_achieved"][:, i]
            outside = bool(np.any((demand < lo) | (demand > hi) | (achieved < lo)
                                  | (achieved > hi)))
            note = _lost_note(result) + (", clipped" if outside else "")
            ax.plot(result.t, demand, "--", color=color, lw=0.8)
            ax.plot(result.t, achieved, color=color, lw=0.9, label=f"{label}{note}")
        ax.set_ylim(lo, hi)
        ax.set_ylabel(axis_name + (" (N)" if i == 0 else " (N m)"))
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 4))  # short tick labels
        _mark(ax, fault_time)
    # One entry per design (its colour) and one per line style: with many designs, an entry
    # per line would not fit beside the axes.
    handles, labels = axes[0].get_legend_handles_labels()
    from matplotlib.lines import Line2D

    styles = [Line2D([], [], color="k", ls="--", lw=0.8), Line2D([], [], color="k", lw=0.9)]
    if handles:  # beside the column, in the space the layout leaves it
        fig.legend([*styles, *handles], ["demanded", "achieved", *labels], fontsize=7,
                   loc="upper left", bbox_to_anchor=(0.8, 0.95), borderaxespad=0.0)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.0, 0.8, 1.0) if handles else None)
    return _save(fig, path)


def _finish(fig: Figure, column: Sequence[Axes], path: Path, title: str) -> Path:
    """Legend beside the top panel, time axis on the bottom one, title; save."""
    _legend(column[0])
    column[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Figure, path: Path) -> Path:
    try:
        return save_figure(fig, path)
    finally:
        pyplot().close(fig)


@dataclass(frozen=True)
class SignalFigure:
    """A figure of one diagnostic signal over time, for the designs that log it.

    Parameters
    ----------
    stem
        File name without ``.png``.
    key
        The signal (a diagnostic of the law, e.g. ``"Phi"``).
    labels
        Names of the entries drawn, with their units (entry i in panel i).
    observer_axis
        If set, the signal is a disturbance estimate on this body axis (0 roll, 1 pitch,
        2 yaw), drawn in one panel against the true disturbance (:func:`plot_observer`).
    """

    stem: str
    key: str
    labels: tuple[str, ...]
    observer_axis: int | None = None

    def draw(self, results: Mapping[str, SimulationResult], out: Path, *, title: str,
             fault_time: float | None) -> list[Path]:
        """The figure, or nothing when no design logs the signal."""
        if not any(self.key in r.signals for r in results.values()):
            return []
        path = out / f"{self.stem}.png"
        if self.observer_axis is not None:
            return [plot_observer(results, self.key, self.observer_axis, path, title=title,
                                  label=self.labels[0], fault_time=fault_time)]
        return [plot_adaptive(results, self.key, self.labels, path, title=title,
                              fault_time=fault_time)]


@dataclass(frozen=True)
class FigureSet:
    """The figures of one scenario of a comparison study, as in the thesis.

    Tracking of the scenario's channels, the scenario's motors and all motors, the sliding
    variables with their boundary layer, the adaptive parameter and, for laws that feed an
    allocator, demanded against achieved virtual control. Only what differs between families
    of laws is a parameter.

    Parameters
    ----------
    sliding_labels
        Names of the entries of the ``sigma`` signal.
    layer_key
        Signal holding the boundary-layer width.
    adaptive_key, adaptive_labels
        Signal of the adaptive parameters and the names of its columns.
    virtual
        Also plot the virtual control (designs with an allocator).
    title
        Title used when a scenario has no description.
    signals
        Further signals drawn per scenario (:class:`SignalFigure`), each only when a design
        logs it.
    once
        Figures drawn once per study, not per scenario: ``figure(out) -> paths`` with ``out``
        the study's folder (the fuzzy surface of Fig. 4.11).
    """

    sliding_labels: tuple[str, ...]
    layer_key: str
    adaptive_key: str
    adaptive_labels: tuple[str, ...]
    virtual: bool = False
    title: str = ""
    signals: tuple[SignalFigure, ...] = ()
    once: tuple[Callable[[Path], list[Path]], ...] = ()

    def draw_once(self, out: Path) -> list[Path]:
        """Write the study-level figures into ``out``; return their paths."""
        return [path for figure in self.once for path in figure(out)]

    def parts(self) -> int:
        """How many independent parts :meth:`draw_part` draws a scenario's figures in (one
        figure each, or a signal's, which may be none): tasks that may run side by side."""
        return 5 + self.virtual + len(self.signals)

    def draw(self, scenario: Scenario, results: Mapping[str, SimulationResult],
             out: Path) -> list[Path]:
        """Write the figures of ``scenario`` into ``out``; return their paths."""
        return [path for part in range(self.parts())
                for path in self.draw_part(part, scenario, results, out)]

    def draw_part(self, part: int, scenario: Scenario,
                  results: Mapping[str, SimulationResult], out: Path) -> list[Path]:
        """Write part ``part`` (``0 <= part <`` :meth:`parts`) of the figures of ``scenario``
        into ``out``: tracking, the scenario's motors, all motors, the sliding variables, the
        adaptive parameter, the virtual control (if drawn), then each signal's figure."""
        if not 0 <= part < self.parts():
            raise ValueError(f"figure part {part} out of range 0..{self.parts() - 1}")
        title = f"{scenario.name}: {scenario.description or self.title}"
        t_f = scenario.fault_time
        motors = scenario.motors
        motors_name = ("motor_" if len(motors) == 1 else "motors_") \
            + "_".join(map(str, motors)) + ".png"
        drawers = [
            lambda: [plot_tracking(results, scenario.channels, out / "tracking.png",
                                   title=title, fault_time=t_f)],
            lambda: [plot_motor_commands(results, out / motors_name, title=title,
                                         motors=motors, fault_time=t_f)],
            lambda: [plot_motor_commands(results, out / "motors_all.png", title=title,
                                         fault_time=t_f)],
            lambda: [plot_sliding(results, self.sliding_labels, out / "sliding.png",
                                  title=title, fault_time=t_f, layer_key=self.layer_key)],
            lambda: [plot_adaptive(results, self.adaptive_key, self.adaptive_labels,
                                   out / "adaptive.png", title=title, fault_time=t_f)],
        ]
        if self.virtual:
            drawers.append(lambda: [plot_virtual(results, out / "virtual.png", title=title,
                                                 fault_time=t_f)])
        drawers += [(lambda signal=signal: signal.draw(results, out, title=title,
                                                       fault_time=t_f))
                    for signal in self.signals]
        return drawers[part]()


#: Chapter 3 laws (NSMC, ASMC): six sliding variables with the layer ``Phi``, and the entry
#: of the estimated ``B^+`` for motor 1 on pitch (Figs. 3.7, 3.12).
CH3_FIGURES = FigureSet(
    sliding_labels=("x (m)", "y (m)", "z (m)", "phi (rad)", "theta (rad)", "psi (rad)"),
    layer_key="Phi", adaptive_key="adaptive_parameter",
    adaptive_labels=("B+ estimate, motor 1 on theta (s^2/rad)",),
    title="Chapter 3",
)

@dataclass(frozen=True)
class SurfaceFigure:
    """A study-level figure (for :attr:`FigureSet.once`): ``function(x, y) -> z`` evaluated
    over a grid and drawn by :func:`plot_surface` (the fuzzy surface of Fig. 4.11).

    Parameters
    ----------
    stem
        File name without ``.png``.
    function
        ``function(x, y) -> z`` for scalar inputs.
    x, y
        ``(low, high)`` of each input.
    xlabel, ylabel, zlabel
        Axis names with their units.
    title
        Figure title.
    points
        Grid points per input.
    """

    stem: str
    function: Callable[[float, float], float]
    x: tuple[float, float]
    y: tuple[float, float]
    xlabel: str
    ylabel: str
    zlabel: str
    title: str
    points: int = 41

    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, z)`` with ``z[i, j] = function(x[j], y[i])``."""
        x = np.linspace(*self.x, self.points)
        y = np.linspace(*self.y, self.points)
        z = np.array([[float(self.function(float(a), float(b))) for a in x] for b in y])
        return x, y, z

    def __call__(self, out: Path) -> list[Path]:
        """Write ``out/<stem>.png``."""
        x, y, z = self.grid()
        return [plot_surface(x, y, z, out / f"{self.stem}.png", title=self.title,
                             xlabel=self.xlabel, ylabel=self.ylabel, zlabel=self.zlabel)]


#: Chapter 4 laws (cASMC, ASMC4, AFSMC and the observer forms), channels roll, pitch, yaw and
#: height: the sliding variables with their boundary layer ``Phi``, the adaptive ``Psi_hat``
#: (inertia and mass: Figs. 4.7, 4.19), and over time ``Gamma_hat``, the compared ASMC's
#: switching gain ``K_hat``, the boundary-layer thickness (Fig. 4.20) and the observer's pitch
#: estimate against the true d (Fig. 4.10).
CH4_FIGURES = FigureSet(
    sliding_labels=("roll (rad/s)", "pitch (rad/s)", "yaw (rad/s)", "height (m/s)"),
    layer_key="Phi", adaptive_key="Psi_hat",
    adaptive_labels=("Psi_hat roll (kg m^2)", "Psi_hat pitch (kg m^2)", "Psi_hat yaw (kg m^2)",
                     "Psi_hat height: mass (kg)"),
    title="Chapter 4",
    signals=(
        SignalFigure("boundary_layer", "Phi", ("Phi roll (rad/s)", "Phi pitch (rad/s)",
                                               "Phi yaw (rad/s)", "Phi height (m/s)")),
        SignalFigure("gamma_hat", "Gamma_hat", ("Gamma_hat roll (N m)", "Gamma_hat pitch (N m)",
                                                "Gamma_hat yaw (N m)", "Gamma_hat height (N)")),
        SignalFigure("k_hat", "K_hat", ("K_hat roll (rad/s^2)", "K_hat pitch (rad/s^2)",
                                        "K_hat yaw (rad/s^2)", "K_hat height (m/s^2)")),
        SignalFigure("d_hat", "d_hat", ("pitch disturbance d (rad/s^2)",), observer_axis=1),
    ),
)

#: Chapter 6 laws (ASMCA, NSMCA, LQRCA): four channels, ``Upsilon_hat`` and the virtual control.
CH6_FIGURES = FigureSet(
    sliding_labels=("height (m/s)", "roll (rad/s)", "pitch (rad/s)", "yaw (rad/s)"),
    layer_key="boundary_layer", adaptive_key="upsilon",
    adaptive_labels=("upsilon height (kg)", "upsilon roll (kg m^2)", "upsilon pitch (kg m^2)",
                     "upsilon yaw (kg m^2)"),
    virtual=True, title="Chapter 6",
)
