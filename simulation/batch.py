"""Many independent flights of one vehicle and control system, the compiled loops in parallel.

:func:`simulate_batch` flies a sequence of flight conditions (the keywords of
:func:`simulation.simulate`: faults, reference, information, disturbances, ...) with one
control system, the way a campaign or a sweep needs it: each flight is tabulated and prepared
in Python, its whole loop runs as the fused engine's generated C
(:class:`simulation.fused.FusedFlight`) on its own contiguous buffers, and ctypes releases the
GIL for the run, so
``threads`` flights run at once on as many cores. Only what ``reduce`` keeps of each
:class:`~simulation.results.SimulationResult` is returned (a metrics row, say): the time series of
a flight are dropped as soon as it is reduced, so memory grows with ``threads``, not with the
number of flights.

The results are those of :func:`~simulation.simulate` flight by flight, bit for bit (the
same preparation, the same compiled loop); the control system is shared, so its Python-side
work (``start``, the allocator's data per health segment, a rare allocator fallback, and
leaving the system as the flight ends, so that its metadata describe it as ``simulate``'s do)
is serialised by a lock, and only the compiled loop runs concurrently. A system that cannot be
fused, or a loop whose generated code is not reentrant, is flown flight after flight (the
stepwise engine, or one thread), and :attr:`BatchResult.engine_note` says so.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from typing import Any, Generic, TypeVar

from models.vehicle import Vehicle

from .flight import SimulationConfig, prepare_flight
from .flight_control import Controller, ControlSystem, as_control_system
from .fused import FusedFlight, NotFusable, fused_parts
from .results import SimulationResult
from .simulator import ENGINES, Engine
from .stepwise import fly_stepwise

__all__ = ["FLIGHT_KEYS", "BatchResult", "simulate_batch"]

#: The keywords of :func:`~simulation.simulate` a flight of a batch may set.
FLIGHT_KEYS: tuple[str, ...] = ("reference", "faults", "information", "disturbances",
                                "parameters", "noise", "initial_state", "loss", "metadata",
                                "actuator_noise")

T = TypeVar("T")


@dataclass
class BatchResult(Generic[T]):
    """What :func:`simulate_batch` returns.

    Attributes
    ----------
    values
        ``reduce(result)`` of each flight, in the order of the flights.
    engine
        ``"fused"`` or ``"stepwise"``: which engine flew the batch.
    threads
        Flights run at once.
    engine_note
        Why the batch was not flown as asked (stepwise, or one thread), else None.
    """

    values: list[T]
    engine: str
    threads: int
    engine_note: str | None = None


def _check_flights(flights: Sequence[Mapping[str, Any]]) -> None:
    for i, flight in enumerate(flights):
        if not isinstance(flight, Mapping):
            raise ValueError(f"flight {i} must be a mapping of simulate() keywords, got "
                             f"{type(flight).__name__}")
        unknown = sorted(set(flight) - set(FLIGHT_KEYS))
        if unknown:
            raise ValueError(f"flight {i}: unknown keyword(s) {', '.join(unknown)}; known: "
                             f"{', '.join(FLIGHT_KEYS)}")


def simulate_batch(
    vehicle: Vehicle,
    system: ControlSystem | Controller,
    config: SimulationConfig,
    flights: Sequence[Mapping[str, Any]],
    *,
    reduce: Callable[[SimulationResult], T] | None = None,
    threads: int = 1,
    engine: Engine = "fused",
    progress: Any = None,
) -> BatchResult[T]:
    """Fly every flight of ``flights`` with ``system``; keep ``reduce`` of each result.

    Parameters
    ----------
    vehicle, config
        The plant and the time base, shared by the flights.
    system
        The control system (shared: it is restarted for each flight, as
        :func:`~simulation.simulate` restarts it).
    flights
        One mapping per flight of :func:`~simulation.simulate`'s condition keywords
        (:data:`FLIGHT_KEYS`).
    reduce
        What to keep of each :class:`~simulation.results.SimulationResult` (None: the result).
    threads
        Flights whose compiled loops run at once (>= 1); the fused engine only.
    engine
        ``"fused"`` (falls back to ``"stepwise"`` with a note when the system is not made of
        CasADi functions) or ``"stepwise"``.
    progress
        A tqdm bar, updated by one per finished flight, or None.

    Returns
    -------
    BatchResult
        The reduced values in the order of ``flights``, and how they were flown.

    Raises
    ------
    ValueError
        For an unknown engine, ``threads < 1``, or a flight with unknown keywords (before any
        flight is flown).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if int(threads) != threads or threads < 1:
        raise ValueError(f"threads must be a positive integer, got {threads!r}")
    _check_flights(flights)
    system = as_control_system(system)
    keep = reduce if reduce is not None else _identity
    if not flights:
        return BatchResult([], engine, int(threads))
    if engine == "fused":
        try:
            parts = fused_parts(system)
            flight_of = partial(FusedFlight, parts=parts)
            samples: dict = {}  # the sampled reference, shared by flights that share it
            first = _prepare_fused(flight_of, vehicle, system, config, flights[0], samples)
        except NotFusable as exc:
            note = f"fused engine not possible: {exc}; flown stepwise"
            warnings.warn(note, RuntimeWarning, stacklevel=2)
            return _stepwise(vehicle, system, config, flights, keep, progress, note)
        threads = int(threads)
        note = None
        if threads > 1 and not first[1].reentrant:
            note = "the generated loop is not reentrant (static solver memory): one thread"
            threads = 1
        values = _fused(flight_of, vehicle, system, config, flights, first, keep, threads,
                        progress, samples)
        return BatchResult(values, "fused", threads, note)
    return _stepwise(vehicle, system, config, flights, keep, progress, None)


def _identity(result: SimulationResult) -> SimulationResult:
    return result


def _prepare_fused(make: Callable[..., Any], vehicle: Vehicle, system: ControlSystem,
                   config: SimulationConfig, flight: Mapping[str, Any],
                   samples: dict | None = None) -> tuple[Any, Any]:
    prepared = prepare_flight(vehicle, config, samples=samples, **flight)
    return prepared, make(vehicle, system, config, prepared.run, prepared.loss)


def _fused(make: Callable[..., Any], vehicle: Vehicle, system: ControlSystem,
           config: SimulationConfig, flights: Sequence[Mapping[str, Any]],
           first: tuple[Any, Any], keep: Callable, threads: int, progress: Any,
           samples: dict) -> list:
    lock = threading.Lock()

    def fly(index: int) -> Any:
        with lock:  # the shared control system is prepared in Python, one flight at a time
            prepared, flown = first if index == 0 else _prepare_fused(
                make, vehicle, system, config, flights[index], samples)
        flown.advance(lock=lock)
        with lock:
            # The system left as simulate leaves it (the allocator at the flight's last health,
            # the law's last state), so that the result's metadata describe this flight.
            done = flown.finish(leave_state=True)
            result = prepared.result(vehicle, system, config, done,
                                     {"engine": "fused", **done.notes})
        value = keep(result)
        if progress is not None:
            with lock:
                progress.update(1)
        return value

    if threads == 1:
        return [fly(i) for i in range(len(flights))]
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="rotorftc-batch") as pool:
        return list(pool.map(fly, range(len(flights))))


def _stepwise(vehicle: Vehicle, system: ControlSystem, config: SimulationConfig,
              flights: Sequence[Mapping[str, Any]], keep: Callable, progress: Any,
              note: str | None) -> BatchResult:
    values = []
    meta = {"engine": "stepwise", **({"engine_note": note} if note else {})}
    samples: dict = {}
    for flight in flights:
        prepared = prepare_flight(vehicle, config, samples=samples, **flight)
        flown = fly_stepwise(vehicle, system, config, prepared.run, prepared.loss)
        values.append(keep(prepared.result(vehicle, system, config, flown, meta)))
        if progress is not None:
            progress.update(1)
    return BatchResult(values, "stepwise", 1, note)
