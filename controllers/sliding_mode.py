"""The skeleton every sliding-mode law of rotorftc is built on (Chapters 3, 4, 5 and 6).

A sliding-mode law here is a :class:`~controllers.base.ControllerLaw` whose state holds an
integral of the tracking error (and its offset, so that the sliding variable starts at zero),
perhaps adaptive parameters, a varying boundary layer or an observer's state. What all of them
share is written once in this module:

* :class:`~controllers.base.StateLayout`: the named slices of the law's state (and of its
  diagnostics);
* the integral sliding variable of (4-19), (5-5) and (6-24),
  ``sigma = e' + k_e e + k_i int e - offset`` (:meth:`SlidingModeBuilder.integral_surface`);
* the saturation of the switching term ``k sat(sigma / Phi)`` of (3-27), (4-30), (5-9) and
  (6-30) and the boundary-layer distance ``sigma_Delta`` of (3-28), (4-33), (5-13) and (6-34)
  (:meth:`~SlidingModeBuilder.saturation`, :meth:`~SlidingModeBuilder.boundary_distance`):
  the one place where how the boundary layer is read is decided;
* adaptation by forward Euler with projection onto bounds (:meth:`~SlidingModeBuilder.adapt`);
* observers and other parts with a state of their own (:class:`StateHook`);
* the input guard (a non-finite input leaves the state unchanged and gives a NaN command, which
  the simulator flags and holds), the diagnostics vector and the assembly of the step function
  and its initial state (:meth:`~SlidingModeBuilder.build`).

A law is then a short declaration of its own equations: see :mod:`controllers.smc` (Chapter 3),
:mod:`controllers.ch4_smc`, :mod:`controllers.ch5_smc` and :mod:`controllers.smc_allocation`
(Chapter 6). Every law is discretised by forward Euler at the control period: a state at step
k+1 is the state at step k plus ``dt`` times its rate at step k.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import casadi as ca
import numpy as np

from codegen.guards import all_finite

from .base import ControllerLaw, StateLayout
from .readings import BOUNDARY_LAYER

__all__ = [
    "BoundaryLayerInfo",
    "SlidingModeBuilder",
    "StateHook",
    "boundary_layer_distance",
    "in_layer_gain",
    "sat",
]

Symbolic = ca.SX | ca.MX


def sat(x: Symbolic, width: float | Symbolic) -> Symbolic:
    """Saturation ``sat(x / width)`` of (3-28) and (6-30): ``x / width`` clipped to [-1, 1]."""
    return ca.fmin(ca.fmax(x / width, -1.0), 1.0)


def in_layer_gain(kc3: Any, width: Any, boundary_layer: str) -> np.ndarray:
    """The switching term's gain inside the layer, 1/s, per channel: ``kc3 / Phi`` under the
    ``"ratio"`` reading of (3-28), ``kc3`` under ``"clip"``."""
    reading = BOUNDARY_LAYER.check(boundary_layer)
    kc3 = np.asarray(kc3, dtype=float)
    return kc3 / np.asarray(width, dtype=float) if reading == "ratio" else kc3


def boundary_layer_distance(sigma: Symbolic, width: float | Symbolic) -> Symbolic:
    """``sigma_Delta = sigma - Phi sat(sigma / Phi)``, Theorem 3.2 and (6-34).

    Zero inside the boundary layer ``|sigma| <= Phi``, the distance to it outside; channel by
    channel. The adaptive laws (3-31), (4-31), (4-32), (5-12) and (6-35) adapt only while it is
    nonzero. Computed as ``sigma - clip(sigma, -Phi, Phi)``, the same value under both readings
    of the boundary layer: ``Phi (sigma / Phi)`` is not ``sigma`` in floating point (off by
    about 1e-17 for one in four values), and the adaptation would creep inside the layer.
    """
    return sigma - ca.fmin(ca.fmax(sigma, -width), width)


def _scaled(value: Any, factor: float) -> Any:
    return tuple(factor * v for v in value) if isinstance(value, tuple | list) else value * factor


@dataclass(frozen=True)
class BoundaryLayerInfo:
    """What a registered sliding-mode law says of its boundary layer, for the analysis of
    :mod:`controllers.analysis` (:class:`controllers.registry.LawSpec` carries it).

    Attributes
    ----------
    channels
        Rigid-state name (:data:`models.dynamics.RIGID_STATE_NAMES`) of each entry of the sigma
        diagnostic, in order.
    gains
        The law's gains class; its ``boundary_layer`` field is ``Phi`` (one value, or one per
        channel), which the analysis scales.
    vehicle
        The plant the thesis designs the law for (``"qball_x4"`` or ``"octorotor"``).
    sigma
        Diagnostic holding the sliding variables.
    layer
        Diagnostic holding ``Phi``.
    switching_gain
        The gains' field of the switching gain (``kc3``; Chapter 6's ``kc``).
    adaptive
        For a law whose ``Phi`` adapts in flight, how the linear analysis holds it (one
        sentence, printed with the report); empty for a fixed ``Phi``.
    """

    channels: tuple[str, ...]
    gains: type
    vehicle: str
    sigma: str = "sigma"
    layer: str = "Phi"
    switching_gain: str = "kc3"
    adaptive: str = ""

    def scaled_gains(self, scale: float, *, boundary_layer: str = BOUNDARY_LAYER.default,
                     halved: bool = False) -> Any:
        """The default gains with every ``Phi`` multiplied by ``scale``; with ``halved``, also
        the path through the saturation inside the layer halved: ``Phi`` doubled under the
        ``"ratio"`` reading (the slope of ``sat(sigma / Phi)`` is ``1 / Phi``), the switching
        gain halved under ``"clip"`` (whose slope is 1)."""
        BOUNDARY_LAYER.check(boundary_layer)
        gains = self.gains()
        changes: dict[str, Any] = {"boundary_layer": _scaled(gains.boundary_layer, scale)}
        if halved and boundary_layer == "ratio":
            changes["boundary_layer"] = _scaled(changes["boundary_layer"], 2.0)
        elif halved:
            changes[self.switching_gain] = _scaled(getattr(gains, self.switching_gain), 0.5)
        return dataclasses.replace(gains, **changes)


class StateHook(Protocol):
    """A part of a law with a state of its own (the disturbance observer of Chapter 4, say).

    The builder adds :attr:`sizes` to the law's state layout; the law calls the hook's own
    methods where its equations need them (an estimate before the control, the next state
    from the command), and :meth:`initial_state` gives the hook's slices at the start of a run.
    """

    @property
    def sizes(self) -> Mapping[str, int]:
        """Names and sizes of the hook's state slices."""
        ...

    def initial_state(self, y0: np.ndarray, r0: np.ndarray,
                      command: Callable[[Mapping[str, np.ndarray]], np.ndarray]
                      ) -> dict[str, np.ndarray]:
        """The hook's slices at the start of a run, from the first measurement and reference.

        ``command(values)`` evaluates the law's first command with ``values`` (some of the
        hook's slices) in the initial state, the others zero: for a hook that starts from the
        first command, as a model of the motor lag does.
        """
        ...


@dataclass
class SlidingModeBuilder:
    """A sliding-mode law under construction: its symbols, state, next state and diagnostics.

    Parameters
    ----------
    name
        Name of the step function (a C identifier).
    sizes
        The law's own state slices, in order (names and sizes); the hooks' follow.
    hooks
        Parts with a state of their own (:class:`StateHook`), in order.
    boundary_layer
        The reading of the boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`):
        ``"ratio"``, the printed ``sat(sigma / Phi)``, or ``"clip"``, ``clip(sigma, -Phi, Phi)``.

    Attributes
    ----------
    t, y, r, s, dt
        The step's symbolic inputs: time, the 12 measured rigid-body states, the (6, 3)
        reference flattened row-major, the state and the control period.
    state
        The slices of ``s`` by name.
    layout
        The state layout (the law's slices, then the hooks').
    """

    name: str
    sizes: Mapping[str, int]
    hooks: tuple[StateHook, ...] = ()
    boundary_layer: str = BOUNDARY_LAYER.default
    layout: StateLayout = field(init=False)
    t: ca.SX = field(init=False)
    y: ca.SX = field(init=False)
    r: ca.SX = field(init=False)
    s: ca.SX = field(init=False)
    dt: ca.SX = field(init=False)
    state: dict[str, ca.SX] = field(init=False)

    def __post_init__(self) -> None:
        BOUNDARY_LAYER.check(self.boundary_layer)
        sizes = dict(self.sizes)
        for hook in self.hooks:
            for key, size in hook.sizes.items():
                if key in sizes:
                    raise ValueError(f"state slice {key!r} is defined twice")
                sizes[key] = size
        self.layout = StateLayout(sizes)
        self.t, self.y, self.r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
        self.s, self.dt = ca.SX.sym("s", self.layout.size), ca.SX.sym("dt")
        self.state = self.layout.split(self.s)
        self._next: dict[str, Symbolic] = {}
        self._diagnostics: list[tuple[str, Symbolic]] = []

    # ---- the equations the laws share ------------------------------------------------------

    def integral_surface(self, e: Symbolic, e_dot: Symbolic, error_gain: Symbolic,
                         integral_gain: Symbolic, *, integral: str = "integral",
                         offset: str = "offset") -> Symbolic:
        """The integral sliding variable (4-19), (5-5), (6-24), and its integral's next value.

        ``sigma = e' + error_gain e + integral_gain int e - offset``, so that
        ``sigma' = e'' + error_gain e' + integral_gain e``; the state slice ``integral`` holds
        ``int e`` (advanced by ``dt e``) and ``offset`` (held) ``error_gain e(t0) + e'(t0)``,
        which starts ``sigma`` at zero.
        """
        integral_value, offset_value = self.state[integral], self.state[offset]
        self._next[integral] = integral_value + self.dt * e
        self._next[offset] = offset_value
        return e_dot + error_gain * e + integral_gain * integral_value - offset_value

    def saturation(self, sigma: Symbolic, width: Symbolic | float) -> Symbolic:
        """The saturation of the switching term of (3-27), (4-30), (5-9), (6-30), which the law
        multiplies by its switching gain: ``sat(sigma / Phi)`` (the ``"ratio"`` reading, range
        +-1, slope ``1 / Phi`` inside the layer) or ``clip(sigma, -Phi, Phi)`` (``"clip"``,
        range +-Phi, slope 1)."""
        if self.boundary_layer == "clip":
            return ca.fmin(ca.fmax(sigma, -width), width)
        return sat(sigma, width)

    def boundary_distance(self, sigma: Symbolic, width: Symbolic | float) -> Symbolic:
        """``sigma_Delta`` of (3-28), (4-33), (5-13), (6-34): zero inside the layer."""
        return boundary_layer_distance(sigma, width)

    def adapt(self, name: str, value: Symbolic, lower: Any = None, upper: Any = None
              ) -> Symbolic:
        """The next value of the adaptive parameter ``name``: ``value`` (its forward-Euler
        update, written by the law in its own order of operations) projected onto
        ``[lower, upper]`` when bounds are given; returned."""
        if lower is not None and upper is not None:
            value = ca.fmin(ca.fmax(value, lower), upper)
        self._next[name] = value
        return value

    def hold(self, *names: str) -> None:
        """The slices ``names`` keep their value (constants of the law)."""
        for name in names:
            self._next[name] = self.state[name]

    def set_next(self, name: str, value: Symbolic) -> None:
        """The next value of the state slice ``name``."""
        if name not in self.layout.sizes:
            raise ValueError(f"{name!r} is not a slice of the state "
                             f"({', '.join(self.layout.sizes)})")
        self._next[name] = value

    def diagnose(self, name: str, value: Symbolic) -> None:
        """Log ``value`` as the diagnostic ``name`` (appended to the diagnostics vector)."""
        self._diagnostics.append((name, value))

    # ---- assembly ------------------------------------------------------------------------

    def build(self, command: Symbolic, *, output: Literal["motor", "virtual"],
              initial_state: Callable[[np.ndarray, np.ndarray], Mapping[str, Any]],
              parameters: Mapping[str, Any], guard: bool = False) -> ControllerLaw:
        """The law: ``step(t, y, r, s, dt) -> (command, s_next, diagnostics)``.

        Parameters
        ----------
        command
            The law's output (motor commands or the virtual control).
        output
            ``"motor"`` or ``"virtual"``.
        initial_state
            ``initial_state(y0, r0) -> {slice: value}`` for the law's own slices; the hooks add
            theirs.
        parameters
            JSON-able gains and settings for run metadata.
        guard
            A non-finite input (measurement, reference, state or period) leaves the state
            unchanged, makes the command NaN and the ``valid`` diagnostic 0 (appended); a law
            whose bounds and clips would turn a NaN into a finite, wrong estimate needs it.

        Raises
        ------
        ValueError
            If a state slice has no next value.
        """
        missing = [name for name in self.layout.sizes if name not in self._next]
        if missing:
            raise ValueError(f"law {self.name}: no next value for {', '.join(missing)}")
        s_next = self.layout.join(self._next)
        if guard:
            valid = all_finite([self.t, self.y, self.r, self.s, self.dt])
            s_next = ca.if_else(valid, s_next, self.s)
            command = ca.if_else(valid, command, ca.DM.nan(command.numel()))
            self.diagnose("valid", valid)
        diagnostics = StateLayout({key: int(value.numel()) for key, value in self._diagnostics})
        step = ca.Function(self.name, [self.t, self.y, self.r, self.s, self.dt],
                           [command, s_next, ca.vertcat(*(v for _, v in self._diagnostics))],
                           ["t", "y", "r", "s", "dt"], ["command", "s_next", "diagnostics"])
        layout, hooks = self.layout, self.hooks

        def start(y0: np.ndarray, r0: np.ndarray) -> np.ndarray:
            """The state at the start of a run: the law's own slices, then its hooks'."""
            y0 = np.asarray(y0, dtype=float).reshape(-1)[:12]
            r0 = np.asarray(r0, dtype=float).reshape(-1)
            parts = dict(initial_state(y0, r0))
            for hook in hooks:
                parts.update({key: np.zeros(size) for key, size in hook.sizes.items()})
            s0 = layout.pack(parts)
            for hook in hooks:

                def command(values: Mapping[str, np.ndarray], base: np.ndarray = s0
                            ) -> np.ndarray:
                    trial = base.copy()
                    for key, value in values.items():
                        trial[layout.slices[key]] = value
                    return np.asarray(step(0.0, y0, r0, trial, 1e-3)[0],
                                      dtype=float).reshape(-1)

                for key, value in hook.initial_state(y0, r0, command).items():
                    s0[layout.slices[key]] = value
            return s0

        return ControllerLaw(name=self.name, step=step, output=output, initial_state=start,
                             diagnostics=diagnostics.slices, parameters=dict(parameters))
