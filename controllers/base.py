"""Controllers as CasADi step functions, run compiled in the simulator.

A control law is written once, as a ``casadi.Function``

    step(t, y, r, s, dt) -> (command, s_next, diagnostics)

with ``y`` the 12 measured rigid-body states (``models.dynamics.RIGID_STATE_NAMES``), ``r`` the
reference flattened from shape (6, 3) in row-major order (channels ``models.references.CHANNELS``,
each with value, rate and acceleration), ``s`` the controller state (integrators, adaptive
parameters), ``dt`` the control period, and ``diagnostics`` a vector whose named slices (sliding
variables, boundary layers, adaptive parameters, demanded virtual control) the simulator logs.
The same function is simulated (compiled through ``codegen``), differentiated and
exported to C by the code generator.

Two interfaces meet the simulator (:mod:`simulation`): :class:`Controller`, what the stepwise
engine calls each control period, and :class:`FusableController`, what a controller adds to run
inside the fused engine's generated loop: :meth:`~FusableController.fused_form` returns its
CasADi step and what the loop needs of it (:class:`FusedLaw`), and the controller's state is
read before and written back after the flight. :class:`CasadiController` implements both.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from codegen import VirtualMachineFunction, compile_function
from codegen.loop import NotFusable

__all__ = [
    "CasadiController",
    "Controller",
    "ControllerLaw",
    "FusableController",
    "FusedLaw",
    "NotFusable",
    "StateLayout",
]


@dataclass(frozen=True)
class StateLayout:
    """Named consecutive slices of a vector (a law's state, or its diagnostics), in order.

    Parameters
    ----------
    sizes
        Name and number of entries of each slice, in order.

    Raises
    ------
    ValueError
        For a negative or non-integer size.
    """

    sizes: Mapping[str, int]

    def __post_init__(self) -> None:
        checked = {}
        for name, size in dict(self.sizes).items():
            if isinstance(size, bool) or int(size) != size or size < 0:
                raise ValueError(f"the size of {name!r} must be a non-negative integer, got "
                                 f"{size!r}")
            checked[str(name)] = int(size)
        object.__setattr__(self, "sizes", MappingProxyType(checked))

    @property
    def slices(self) -> Mapping[str, slice]:
        """The slice of each name."""
        out, start = {}, 0
        for name, size in self.sizes.items():
            out[name] = slice(start, start + size)
            start += size
        return MappingProxyType(out)

    @property
    def size(self) -> int:
        """Total number of entries."""
        return sum(self.sizes.values())

    def split(self, vector: Any) -> dict[str, Any]:
        """The slices of ``vector`` (symbolic or numeric) by name."""
        return {name: vector[sl] for name, sl in self.slices.items()}

    def join(self, parts: Mapping[str, ca.SX | ca.MX]) -> ca.SX | ca.MX:
        """The symbolic vector of ``parts``, one per name, in order."""
        return ca.vertcat(*[parts[name] for name in self.sizes])

    def pack(self, parts: Mapping[str, Any]) -> np.ndarray:
        """The numeric vector of ``parts`` (each of its slice's size), in order.

        Raises
        ------
        ValueError
            If a part is missing or has the wrong size.
        """
        arrays = []
        for name, size in self.sizes.items():
            if name not in parts:
                raise ValueError(f"no value for {name!r}")
            value = np.asarray(parts[name], dtype=float).reshape(-1)
            if value.size != size:
                raise ValueError(f"{name!r} needs {size} values, got {value.size}")
            arrays.append(value)
        return np.concatenate(arrays) if arrays else np.zeros(0)

    def to_dict(self) -> dict[str, list[int]]:
        """``{name: [start, stop]}``, JSON-able."""
        return {name: [sl.start, sl.stop] for name, sl in self.slices.items()}



class Controller(Protocol):
    """A discrete control law, as the simulator steps it (:class:`CasadiController` is the
    usual one).

    ``output`` is ``"motor"`` if ``step`` returns motor commands, ``"virtual"`` if it returns
    the virtual control (U_z, U_phi, U_theta, U_psi) for an allocator. A controller that
    wants to know the actuator health has ``set_health(l_c)``.
    """

    output: Literal["motor", "virtual"]

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray) -> None:
        """Start a run: measurement (12,) and reference (6, 3) at ``t0``."""
        ...

    def step(
        self, t: float, measurement: np.ndarray, reference: np.ndarray
    ) -> tuple[np.ndarray, Mapping[str, Any]]:
        """One control period: measurement (12,), reference (6, 3) -> command, diagnostics."""
        ...


@dataclass(frozen=True)
class FusedLaw:
    """What a controller hands to the fused engine's generated loop (:mod:`simulation.fused`).

    The loop calls ``step`` once per control period exactly as :meth:`CasadiController.step`
    does: measurement ``y`` (12, noise added), the reference row (18), the state ``s`` and
    ``dt``; it keeps the previous state when ``s_next`` is not finite, and a non-finite command
    is flagged and the previous one held (by the simulator, in both engines).

    Attributes
    ----------
    step
        ``step(t, y, r, s, dt) -> (command, s_next, diagnostics)``; its generated C is what the
        loop runs. The loop's library is cached by this object's identity: hand out the same
        function for the same law.
    dt
        Control period, s.
    diagnostics
        Names of the signals the loop logs and their slices of the ``diagnostics`` output.
    notes
        What the fused run of this part changes against its stepwise run (e.g. "ran in
        CasADi's virtual machine when stepwise"), for the run's ``engine_note``.
    health
        For a law that is told the actuator health: the slice of its state that holds it. The
        loop writes the health the control system tells it there, clipped to [0, 1], whenever
        that changes (what ``set_health`` does stepwise); None: the law is not told.
    """

    step: ca.Function
    dt: float
    diagnostics: Mapping[str, slice]
    notes: tuple[str, ...] = ()
    health: slice | None = None


@runtime_checkable
class FusableController(Protocol):
    """A controller that can run inside the generated loop.

    Beside :class:`Controller`'s methods: :meth:`fused_form`, and its state (``state`` after
    :meth:`~Controller.reset` is where the loop starts; :meth:`load_state` takes the state the
    loop ended with, so that the controller is left as the stepwise engine leaves it).
    """

    output: Literal["motor", "virtual"]

    def fused_form(self) -> FusedLaw:
        """The law's CasADi step and what the loop needs of it.

        Raises
        ------
        codegen.loop.NotFusable
            With the reason, if this controller cannot run in the loop (it listens to the
            health through Python, say).
        """
        ...

    @property
    def state(self) -> np.ndarray:
        """The controller state (a copy)."""
        ...

    def load_state(self, state: np.ndarray) -> None:
        """Continue from ``state`` (what the loop ended with)."""
        ...


@dataclass(frozen=True)
class ControllerLaw:
    """A control law as a CasADi step function and how to read it.

    Attributes
    ----------
    name
        Identifier (also of the generated C).
    step
        ``step(t, y, r, s, dt) -> (command, s_next, diagnostics)``.
    output
        ``"motor"`` (motor commands) or ``"virtual"`` (U_z, U_phi, U_theta, U_psi).
    initial_state
        ``initial_state(y0, r0) -> s0`` with ``r0`` of shape (6, 3); integral sliding surfaces
        start on the surface, so ``s0`` depends on the first measurement and reference.
    diagnostics
        Names of the diagnostic signals and their slices of the diagnostics vector.
    parameters
        JSON-able gains and settings, for run metadata.
    """

    name: str
    step: ca.Function
    output: Literal["motor", "virtual"]
    initial_state: Callable[[np.ndarray, np.ndarray], np.ndarray]
    diagnostics: Mapping[str, slice]
    parameters: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = [self.step.name_in(i) for i in range(self.step.n_in())]
        if names != ["t", "y", "r", "s", "dt"]:
            raise ValueError(f"step inputs must be (t, y, r, s, dt), got {names}")
        if self.step.n_out() != 3:
            raise ValueError("step must return (command, s_next, diagnostics)")
        if self.output not in ("motor", "virtual"):
            raise ValueError(f"output must be 'motor' or 'virtual', got {self.output!r}")


class CasadiController:
    """Runs a :class:`ControllerLaw` in the simulator, compiled by default.

    Parameters
    ----------
    law
        The control law.
    dt
        Control period, s (the simulator's ``1 / control_rate``).
    compiled
        Run the step as compiled C (default) or in CasADi's virtual machine.
    """

    def __init__(self, law: ControllerLaw, dt: float, *, compiled: bool = True) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt}")
        self.law = law
        self.dt = float(dt)
        self.output = law.output
        fn = law.step
        self._compiled = bool(compiled)
        # Built at the first step(): a fused flight runs the law inside its own loop and never
        # calls this one, whose compilation would only cost a cold cache.
        self._fn: Any = None
        self._n_cmd = fn.nnz_out(0)
        self._n_state = fn.nnz_in(3)
        self._flat = np.empty(fn.nnz_in())
        self._state = np.zeros(self._n_state)
        self._ones_state = np.ones(self._n_state)
        self._diag_items = tuple(law.diagnostics.items())

    @property
    def state(self) -> np.ndarray:
        """Current controller state."""
        return self._state.copy()

    def load_state(self, state: np.ndarray) -> None:
        """Continue from ``state`` (e.g. what the fused loop ended with).

        Raises
        ------
        ValueError
            If ``state`` has the wrong size.
        """
        value = np.asarray(state, dtype=float).reshape(-1)
        if value.shape != (self._n_state,):
            raise ValueError(f"the state of {self.law.name} has {self._n_state} values, got "
                             f"{value.size}")
        self._state = value.copy()

    def fused_form(self) -> FusedLaw:
        """The law's step for the fused loop (:class:`FusedLaw`).

        Raises
        ------
        codegen.loop.NotFusable
            If the controller listens to the health through Python (a subclass with
            ``set_health``), which the loop cannot tell it.
        """
        if callable(getattr(self, "set_health", None)):
            raise NotFusable(f"controller {self.law.name} is told the health through Python "
                             "(set_health), which the fused loop cannot do")
        return self._fused_law()

    def _fused_law(self, health: slice | None = None) -> FusedLaw:
        notes: tuple[str, ...] = ()
        if not self._compiled:
            notes = (f"controller {self.law.name} ran in CasADi's virtual machine when "
                     "stepwise; the fused engine runs its generated C",)
        return FusedLaw(step=self.law.step, dt=self.dt, diagnostics=self.law.diagnostics,
                        notes=notes, health=health)

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray) -> None:
        """Start on the sliding surface for the first measurement and reference."""
        s0 = np.asarray(self.law.initial_state(measurement, reference), dtype=float)
        if s0.shape != (self._n_state,):
            raise ValueError(f"initial state needs {self._n_state} values, got {s0.shape}")
        self._state = s0

    def step(
        self, t: float, measurement: np.ndarray, reference: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """One control period."""
        flat = self._flat
        flat[0] = t
        flat[1:13] = measurement
        flat[13:31] = reference.reshape(-1)
        flat[31:31 + self._n_state] = self._state
        flat[-1] = self.dt
        # One copy of the output buffer (the next call overwrites it); the pieces are views.
        if self._fn is None:
            fn = self.law.step
            self._fn = compile_function(fn) if self._compiled else VirtualMachineFunction(fn)
        out = self._fn.call_flat(flat).copy()
        n_cmd, n_state = self._n_cmd, self._n_state
        command = out[:n_cmd]
        new_state = out[n_cmd:n_cmd + n_state]
        # A non-finite state (from a non-finite measurement) would poison every later step:
        # keep the last good one; the non-finite command is flagged and held by the simulator.
        if np.isfinite(new_state.dot(self._ones_state)):
            self._state = new_state
        diag = out[n_cmd + n_state:]
        return command, {key: diag[sl] for key, sl in self._diag_items}

    def describe(self) -> dict:
        """JSON-able description for run metadata."""
        return {"law": self.law.name, "output": self.output, "dt": self.dt,
                "parameters": dict(self.law.parameters)}
