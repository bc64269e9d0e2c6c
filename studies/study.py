"""A study declared as data: scenarios, designs, extra metric columns, claims and a figure set,
from which the runner, the registry entry and the command-line listing are derived. A comparison
study needs nothing but the declaration; a study of another shape (the open-loop one, which
flies no controller) gives its own ``runner`` and is registered the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any
from uuid import uuid4

from simulation.simulator import ENGINES

from .claims import Claim
from .designs import Design, parse_design
from .execution import Executor, open_executor, usable_cores
from .figures import FigureSet
from .metrics import Column
from .readings import READINGS, resolve
from .runner import STUDY_ENGINE, run_comparison
from .scenario import Scenario

__all__ = ["Study"]


@dataclass(frozen=True)
class Study:
    """A reproducible study.

    Parameters
    ----------
    name
        Identifier (``rotorftc study run NAME``, output folder).
    description
        One paragraph: what the study flies and compares (``rotorftc study list``).
    scenarios
        The flights.
    designs
        Labels such as ``"ASMCA/wls"`` (see :func:`studies.designs.parse_design`) or
        :class:`~studies.designs.Design` objects; every design flies every scenario.
    claims
        The thesis' claims, checked on the metrics table.
    figures
        The figure set drawn for every scenario (none if None).
    columns
        Extra metric columns after the common ones (:mod:`studies.metrics`).
    control_rate
        Controller rate, Hz.
    runner
        ``runner(study, out_dir, quick, readings=..., executor=..., engine=...) -> files``
        for a study that is not a comparison of designs over scenarios (``executor``: where
        its flights may run, :class:`studies.execution.Executor`; ``engine``: as for
        :meth:`run`); None runs
        :func:`studies.runner.run_comparison`.
    runner_readings
        The readings a ``runner`` takes besides those of the study's designs and claims.
    default_readings
        The study's own defaults of its readings (the readings' defaults otherwise).
    """

    name: str
    description: str
    scenarios: Sequence[Scenario] = ()
    designs: Sequence[Design | str] = ()
    claims: Sequence[Claim] = ()
    figures: FigureSet | None = None
    columns: Sequence[Column] = ()
    control_rate: float = 1000.0
    runner: Callable[..., list[Path]] | None = None
    runner_readings: tuple[str, ...] = ()
    default_readings: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        designs = tuple(parse_design(d) if isinstance(d, str) else d for d in self.designs)
        object.__setattr__(self, "designs", designs)
        for key in ("scenarios", "claims", "columns"):
            object.__setattr__(self, key, tuple(getattr(self, key)))
        if self.runner is None and not (self.scenarios and self.designs):
            raise ValueError(f"study {self.name}: a comparison needs scenarios and designs "
                             "(or give a runner)")
        _unique(self.name, "scenario", [s.name for s in self.scenarios])
        _unique(self.name, "design", [d.label for d in designs])
        _unique(self.name, "design name", [d.shown for d in designs])
        _unique(self.name, "column", [c.name for c in self.columns])
        object.__setattr__(self, "default_readings",
                           MappingProxyType(dict(self.default_readings)))
        unknown = sorted(set(self.runner_readings) - set(READINGS))
        if unknown:
            raise ValueError(f"study {self.name}: unknown reading(s) {unknown}")
        scenario_names = {s.name for s in self.scenarios}
        design_names = {d.label for d in designs} | {d.law for d in designs} \
            | {d.name for d in designs if d.name is not None}
        for claim in self.claims:
            scenarios, names = claim.names()
            unknown = sorted(scenarios - scenario_names) + sorted(names - design_names)
            if unknown:
                raise ValueError(f"study {self.name}: claim {claim.text!r} names unknown "
                                 f"scenario(s) or design(s) {unknown}")

    @property
    def reading_keys(self) -> tuple[str, ...]:
        """The readings the study takes: those of its designs' laws, of its claims'
        quantities and of its runner (in the order of :data:`studies.readings.READINGS`)."""
        keys: set[str] = set(self.runner_readings)
        for design in self.designs:
            keys.update(design.reading_keys)
        for claim in self.claims:
            keys.update(claim.reading_keys())
        return tuple(key for key in READINGS if key in keys)

    def resolve_readings(self, readings: Mapping[str, Any] | None = None) -> dict[str, str]:
        """The readings to fly: ``readings``, else the study's defaults, else the readings'.

        Raises
        ------
        ValueError
            For a reading the study does not take (naming those it does) or an unknown value.
        """
        given = {**self.default_readings, **(readings or {})}
        keys = self.reading_keys
        for key in given:
            if key in READINGS and key not in keys:
                raise ValueError(f"study {self.name}: the reading {key} does not apply to it "
                                 f"(its readings: {', '.join(keys) or 'none'})")
        try:
            return resolve(given, keys)
        except ValueError as exc:
            raise ValueError(f"study {self.name}: {exc}") from None

    def run(self, out_dir: str | Path = "results", quick: bool = False,
            engine: str = STUDY_ENGINE, readings: Mapping[str, Any] | None = None, *,
            workers: int | None = 1, scheduler: str | None = None,
            executor: Executor | None = None,
            progress: bool = True) -> list[Path]:
        """Run the study into ``out_dir/<name>``; return the files it wrote.

        Parameters
        ----------
        out_dir
            Parent folder of the study's folder.
        quick
            Shortened runs (for tests and checks).
        engine
            ``"fused"`` (the default, :data:`studies.runner.STUDY_ENGINE`: the whole loop in
            generated C; designs that cannot be fused fly stepwise and say so in their run
            metadata) or ``"stepwise"``; a study with its own runner is given it too.
        readings
            Readings of the thesis other than the defaults (:meth:`resolve_readings`).
        workers, scheduler
            Where the runs fly (:func:`studies.execution.open_executor`): ``workers`` local
            processes (1: this process; capped at the runs to fly; None: the usable cores, or
            this process for a few runs, :data:`studies.runner.PARALLEL_FROM_RUNS`) or the Dask
            cluster at ``scheduler``. The results are the same bytes wherever they are flown.
        executor
            An executor already open (shared by several studies); overrides ``workers`` and
            ``scheduler``.
        progress
            Show a progress bar of the runs.

        A comparison study resumes: runs stored by an earlier call into the same ``out_dir``
        with the same settings and code are not flown again
        (:func:`studies.runner.run_comparison`).
        """
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        resolved = self.resolve_readings(readings)
        if self.runner is not None:
            if executor is not None:
                return self.runner(self, Path(out_dir), quick, readings=resolved,
                                   executor=executor, engine=engine)
            count = usable_cores() if workers is None else workers
            with open_executor(count, scheduler, tag=f"{self.name}-{uuid4().hex}") as opened:
                return self.runner(self, Path(out_dir), quick, readings=resolved,
                                   executor=opened, engine=engine)
        return run_comparison(self, Path(out_dir), quick=quick, engine=engine,
                              readings=resolved, workers=workers, scheduler=scheduler,
                              executor=executor, progress=progress)


def _unique(study: str, what: str, names: Sequence[str]) -> None:
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"study {study}: repeated {what} name(s) {repeated}")
