"""Actuator fault specifications and schedules, Sections 2.2 and 5.4.1.

Health convention
-----------------
The *health* of motor i is the control effectiveness level ``l_c,i`` in [0, 1] of (4-12) and
(6-4): 1 is a healthy motor, 0 a failed one. The *loss* is ``1 - l_c,i``, the loss of control
effectiveness ``l_f,i`` of (2-23), so the faulty command is ``u_f = L_c u = (I - L_f) u``.

Every fault is a frozen dataclass that validates itself on construction and evaluates its loss
as a function of time only, vectorised over a time grid, so that a simulator can tabulate the
health of every motor once before integrating. Motors are numbered from 1 wherever a user sees
them (``motor=1`` is actuator #1 of the thesis); arrays are indexed from 0.

Fault windows are half-open, ``[start, end)``: the fault is present from ``start`` inclusive
and the motor is healthy again from ``end`` on (recovery). ``end=None`` means permanent.

Several faults may act at once, also on the same motor; their healths multiply,
``l_c = prod_k (1 - loss_k)``. A fault that *changes level* (Table 5.3: 20 % from 5 s, 35 % from
15 s) is a chain of :class:`LossOfEffectiveness` stages on one motor with consecutive windows,
each stage ending where the next begins (:func:`staged_loss` builds it); a stage can evolve from
the level its predecessor reached (``base``), and the schedule's events call the hand-over a
change of level, not a recovery. A :class:`StuckAt` fault does not change the health: it freezes
the motor's normalised command at a value (a lock-in-place fault, beyond the thesis), and the
health of that motor still scales the frozen command.
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import MISSING, asdict, dataclass, fields
from typing import Any, ClassVar, Literal, TypeAlias

import numpy as np

from .validation import finite, fraction, motor_number, positive, time_grid, time_window

__all__ = [
    "Failure",
    "Fault",
    "FaultProfile",
    "FaultSchedule",
    "Intermittent",
    "LossOfEffectiveness",
    "StuckAt",
    "fault_from_dict",
    "format_fault",
    "parse_fault",
    "staged_loss",
]

FaultProfile: TypeAlias = Literal["abrupt", "incipient", "ramp"]
_PROFILES: tuple[str, ...] = ("abrupt", "incipient", "ramp")


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _active(t: np.ndarray, start: float, end: float | None) -> np.ndarray:
    """Boolean mask of the half-open window ``[start, end)``."""
    mask = t >= start
    if end is not None:
        mask &= t < end
    return mask


def _as_time(t: Any) -> np.ndarray:
    return np.asarray(t, dtype=float)


def _percent(share: float) -> str:
    return f"{100.0 * share:g} %"


# --------------------------------------------------------------------------------------------
# fault specifications
# --------------------------------------------------------------------------------------------


class _FaultSpec:
    """Behaviour shared by the fault dataclasses (all of them have motor, start and end)."""

    kind: ClassVar[str]
    motor: int
    start: float
    end: float | None

    def _set_window(self) -> None:
        """Validate ``[start, end)`` (``start >= 0``) and store it as floats."""
        start, end = time_window(self.start, self.end, allow_negative_start=False)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dictionary with a ``"type"`` key; inverse of :func:`fault_from_dict`."""
        return {"type": self.kind, **asdict(self)}


@dataclass(frozen=True)
class LossOfEffectiveness(_FaultSpec):
    """Partial loss of control effectiveness of one motor, (2-23) and (5-26).

    Parameters
    ----------
    motor
        1-based motor number.
    loss
        Final loss fraction ``l_f`` in [0, 1] (0.5 is the 50 % fault of Section 3.4.2).
    start
        Onset time ``t_f`` in s, >= 0.
    end
        Recovery time in s (> ``start``) from which the motor is healthy again, or ``None``
        for a permanent fault (Table 5.2 uses faults present during 5-20 s).
    profile
        Time evolution of the loss after onset:

        - ``"abrupt"``: the full ``loss`` at once;
        - ``"incipient"``: ``loss * (1 - exp(-rate (t - start)))``, the fault evolution model
          (5-26) with evolution rate ``alpha = rate``;
        - ``"ramp"``: linear rise from 0 to ``loss`` over ``ramp_time`` seconds, then constant
          (e.g. the 0 to 100 % fault of Section 6.4, case 1).
    rate
        ``alpha`` of (5-26) in 1/s, > 0; required for, and only accepted with, ``"incipient"``.
    ramp_time
        Duration of the linear rise in s, > 0; required for, and only accepted with,
        ``"ramp"``.
    base
        The loss already present at ``start``, from which an incipient or ramp profile evolves
        towards ``loss``: ``base + (loss - base) shape(t - start)`` (None: 0, a fault on a
        healthy motor). It makes a stage of a fault that changes level (:func:`staged_loss`)
        continue from the level its predecessor reached; only accepted with ``"incipient"``
        and ``"ramp"`` (an abrupt stage is at ``loss`` at once whatever came before).
    """

    motor: int
    loss: float
    start: float
    end: float | None = None
    profile: FaultProfile = "abrupt"
    rate: float | None = None
    ramp_time: float | None = None
    base: float | None = None

    kind: ClassVar[str] = "loe"

    def __post_init__(self) -> None:
        object.__setattr__(self, "motor", motor_number(self.motor))
        object.__setattr__(self, "loss", fraction("loss", self.loss))
        self._set_window()
        if self.profile not in _PROFILES:
            raise ValueError(f"profile {self.profile!r} unknown (valid: {', '.join(_PROFILES)})")
        if self.profile == "incipient":
            if self.rate is None:
                raise ValueError("incipient profile needs a positive rate (alpha of (5-26))")
            object.__setattr__(self, "rate", positive("rate", self.rate))
        elif self.rate is not None:
            raise ValueError(f"rate is only used by the incipient profile, not {self.profile!r}")
        if self.profile == "ramp":
            if self.ramp_time is None:
                raise ValueError("ramp profile needs a positive ramp_time")
            object.__setattr__(self, "ramp_time", positive("ramp_time", self.ramp_time))
        elif self.ramp_time is not None:
            raise ValueError(f"ramp_time is only used by the ramp profile, not {self.profile!r}")
        if self.base is not None:
            if self.profile == "abrupt":
                raise ValueError("base is only used by the incipient and ramp profiles (an "
                                 "abrupt loss is at its level at once)")
            object.__setattr__(self, "base", fraction("base", self.base))

    def level_at_start(self) -> float:
        """The loss at ``start`` (``base``, or 0)."""
        return 0.0 if self.base is None else self.base

    def loss_at(self, t: np.ndarray) -> np.ndarray:
        """Loss fraction ``l_f(t)`` (same shape as ``t``); 0 outside ``[start, end)``."""
        t = _as_time(t)
        elapsed = np.maximum(t - self.start, 0.0)
        if self.profile == "incipient":
            assert self.rate is not None
            shape = -np.expm1(-self.rate * elapsed)
        elif self.profile == "ramp":
            assert self.ramp_time is not None
            shape = np.clip(elapsed / self.ramp_time, 0.0, 1.0)
        else:
            shape = np.ones_like(t)
        if self.base is None:
            level = self.loss * shape
        else:
            level = self.base + (self.loss - self.base) * shape
        return np.where(_active(t, self.start, self.end), level, 0.0)

    def summary(self) -> str:
        """One-line human-readable description of the onset."""
        origin = _percent(self.level_at_start())
        if self.profile == "incipient":
            return (
                f"motor {self.motor}: incipient loss towards {_percent(self.loss)} "
                f"(alpha = {self.rate:g} 1/s)"
                + (f" from {origin}" if self.base is not None else "")
            )
        if self.profile == "ramp":
            return (
                f"motor {self.motor}: loss ramping {origin if self.base is not None else 0} to "
                f"{_percent(self.loss)} over {self.ramp_time:g} s"
            )
        return f"motor {self.motor}: {_percent(self.loss)} loss"


@dataclass(frozen=True)
class Failure(_FaultSpec):
    """Complete failure of one motor (loss 1, abrupt): ``l_c = 0`` in ``[start, end)``.

    Parameters
    ----------
    motor
        1-based motor number.
    start
        Failure time in s, >= 0.
    end
        Recovery time in s (> ``start``) or ``None`` for a permanent failure.
    """

    motor: int
    start: float
    end: float | None = None

    kind: ClassVar[str] = "fail"

    def __post_init__(self) -> None:
        object.__setattr__(self, "motor", motor_number(self.motor))
        self._set_window()

    @property
    def loss(self) -> float:
        """The loss fraction, always 1."""
        return 1.0

    def loss_at(self, t: np.ndarray) -> np.ndarray:
        """Loss fraction (1 inside ``[start, end)``, 0 outside), same shape as ``t``."""
        t = _as_time(t)
        return _active(t, self.start, self.end).astype(float)

    def summary(self) -> str:
        """One-line human-readable description of the onset."""
        return f"motor {self.motor}: complete failure"


@dataclass(frozen=True)
class Intermittent(_FaultSpec):
    """A loss of effectiveness that comes and goes periodically.

    Between ``start`` and ``end`` the loss ``loss`` is present during the first
    ``duty * period`` seconds of every period (counted from ``start``) and absent for the rest.

    Parameters
    ----------
    motor
        1-based motor number.
    loss
        Loss fraction in [0, 1] while the fault is present.
    start, end
        Window in s, ``0 <= start < end`` (an intermittent fault must end).
    period
        Period in s, > 0.
    duty
        Fraction of each period with the loss present, in (0, 1]; 1 is a plain abrupt fault.
    """

    motor: int
    loss: float
    start: float
    end: float
    period: float
    duty: float

    kind: ClassVar[str] = "intermittent"

    def __post_init__(self) -> None:
        object.__setattr__(self, "motor", motor_number(self.motor))
        object.__setattr__(self, "loss", fraction("loss", self.loss))
        if self.end is None:
            raise ValueError("end is required for an intermittent fault")
        self._set_window()
        object.__setattr__(self, "period", positive("period", self.period))
        duty = finite("duty", self.duty)
        if not 0.0 < duty <= 1.0:
            raise ValueError(f"duty {duty:g} outside (0, 1]")
        object.__setattr__(self, "duty", duty)

    def loss_at(self, t: np.ndarray) -> np.ndarray:
        """Loss fraction (same shape as ``t``); 0 outside ``[start, end)`` and off-duty."""
        t = _as_time(t)
        phase = np.mod(t - self.start, self.period)
        on = _active(t, self.start, self.end) & (phase < self.duty * self.period)
        return np.where(on, self.loss, 0.0)

    def summary(self) -> str:
        """One-line human-readable description of the onset."""
        return (
            f"motor {self.motor}: intermittent {_percent(self.loss)} loss "
            f"(period {self.period:g} s, duty {self.duty:g})"
        )


@dataclass(frozen=True)
class StuckAt(_FaultSpec):
    """Lock-in-place fault: the motor's normalised command is frozen at ``value``.

    Beyond the thesis. It does not change the health ``l_c`` (its :meth:`loss_at` is zero);
    the simulator replaces the commanded input of the motor by ``value`` in ``[start, end)``.

    Parameters
    ----------
    motor
        1-based motor number.
    value
        Frozen normalised command in [0, 1].
    start
        Onset time in s, >= 0.
    end
        Release time in s (> ``start``) or ``None`` for a permanent fault.
    """

    motor: int
    value: float
    start: float
    end: float | None = None

    kind: ClassVar[str] = "stuck"

    def __post_init__(self) -> None:
        object.__setattr__(self, "motor", motor_number(self.motor))
        object.__setattr__(self, "value", fraction("value", self.value))
        self._set_window()

    def loss_at(self, t: np.ndarray) -> np.ndarray:
        """Zero loss (same shape as ``t``): a stuck motor keeps its effectiveness."""
        return np.zeros_like(_as_time(t))

    def active_at(self, t: np.ndarray) -> np.ndarray:
        """Boolean mask (same shape as ``t``) of the times at which the command is frozen."""
        return _active(_as_time(t), self.start, self.end)

    def summary(self) -> str:
        """One-line human-readable description of the onset."""
        return f"motor {self.motor}: stuck at command {self.value:g}"


Fault: TypeAlias = LossOfEffectiveness | Failure | Intermittent | StuckAt

_FAULT_TYPES: dict[str, type[Fault]] = {
    cls.kind: cls for cls in (LossOfEffectiveness, Failure, Intermittent, StuckAt)
}

_RECOVERY_TEXT: dict[str, str] = {
    "loe": "recovered",
    "fail": "recovered",
    "intermittent": "intermittent fault ends",
    "stuck": "released",
}


def fault_from_dict(data: Mapping[str, Any]) -> Fault:
    """Rebuild a fault from the dictionary of its ``to_dict`` method.

    Raises
    ------
    ValueError
        If the ``"type"`` key is missing or unknown, or a field is missing, unknown or invalid.
    """
    values = dict(data)
    kind = values.pop("type", None)
    if kind not in _FAULT_TYPES:
        raise ValueError(f"fault type {kind!r} unknown (valid: {', '.join(_FAULT_TYPES)})")
    try:
        return _FAULT_TYPES[kind](**values)
    except TypeError as error:
        raise ValueError(f"bad fields for fault type {kind!r}: {error}") from None


# --------------------------------------------------------------------------------------------
# schedule
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FaultSchedule:
    """A set of faults on an ``n_motors`` vehicle, evaluated over a time grid.

    Parameters
    ----------
    faults
        Fault specifications, in declaration order (which decides overlapping stuck faults).
    n_motors
        Number of motors m; every fault's motor must lie in 1..m.

    Examples
    --------
    Case 2 of Section 6.4: motor 1 fails and motor 5 loses 40 % at 14 s.

    >>> schedule = FaultSchedule([Failure(1, 14.0), LossOfEffectiveness(5, 0.4, 14.0)], 8)
    >>> schedule.health(np.array([0.0, 20.0]))[:, [0, 4]]
    array([[1. , 1. ],
           [0. , 0.6]])
    """

    faults: Sequence[Fault]
    n_motors: int

    def __post_init__(self) -> None:
        try:
            n_motors = operator.index(self.n_motors)
        except TypeError:
            raise ValueError(f"n_motors must be an integer, got {self.n_motors!r}") from None
        if isinstance(self.n_motors, bool) or n_motors < 1:
            raise ValueError(f"n_motors must be a positive integer, got {self.n_motors!r}")
        faults = tuple(self.faults)
        for fault in faults:
            if not isinstance(fault, tuple(_FAULT_TYPES.values())):
                raise ValueError(f"{fault!r} is not a fault specification")
            if fault.motor > n_motors:
                raise ValueError(f"motor {fault.motor} out of range 1..{n_motors}")
        object.__setattr__(self, "faults", faults)
        object.__setattr__(self, "n_motors", n_motors)

    @classmethod
    def none(cls, n_motors: int) -> FaultSchedule:
        """Fault-free schedule for ``n_motors`` motors."""
        return cls((), n_motors)

    @classmethod
    def from_text(cls, texts: Iterable[str], n_motors: int) -> FaultSchedule:
        """Schedule from CLI fault strings (see :func:`parse_fault`)."""
        return cls(tuple(parse_fault(text) for text in texts), n_motors)

    @property
    def first_onset(self) -> float | None:
        """Earliest fault start in s, or ``None`` for a fault-free schedule."""
        return min((fault.start for fault in self.faults), default=None)

    def health(self, t: np.ndarray) -> np.ndarray:
        """Control effectiveness levels ``l_c`` of (4-12) over a time grid.

        Parameters
        ----------
        t
            Time grid in s, shape (N,).

        Returns
        -------
        numpy.ndarray
            Shape (N, n_motors), values in [0, 1]; ``prod_k (1 - loss_k(t))`` per motor.
        """
        grid = time_grid(t)
        health = np.ones((grid.size, self.n_motors))
        for fault in self.faults:
            health[:, fault.motor - 1] *= 1.0 - fault.loss_at(grid)
        return np.clip(health, 0.0, 1.0)

    def loss(self, t: np.ndarray) -> np.ndarray:
        """Loss fractions ``1 - l_c`` (the diagonal of L_f in (2-23)), shape (N, n_motors)."""
        return 1.0 - self.health(t)

    def stuck(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frozen commands of :class:`StuckAt` faults over a time grid.

        Parameters
        ----------
        t
            Time grid in s, shape (N,).

        Returns
        -------
        mask : numpy.ndarray
            Boolean, shape (N, n_motors): True where the motor's command is frozen.
        values : numpy.ndarray
            Shape (N, n_motors): the frozen normalised command where ``mask`` is True, 0
            elsewhere. Where stuck faults overlap on one motor the last declared one wins.
        """
        grid = time_grid(t)
        mask = np.zeros((grid.size, self.n_motors), dtype=bool)
        values = np.zeros((grid.size, self.n_motors))
        for fault in self.faults:
            if isinstance(fault, StuckAt):
                active = fault.active_at(grid)
                column = fault.motor - 1
                mask[:, column] |= active
                values[active, column] = fault.value
        return mask, values

    def events(self) -> list[tuple[float, str]]:
        """Onset, change-of-level and recovery times with human-readable descriptions, sorted
        by time.

        A loss of effectiveness that ends where another on the same motor begins (a stage of
        a fault that changes level, :func:`staged_loss`) is not a recovery: the next stage's
        onset reads ``motor j: loss changes to ...``.
        """
        handovers = {(f.motor, f.start) for f in self.faults
                     if isinstance(f, LossOfEffectiveness)}
        continued = {(f.motor, f.end) for f in self.faults
                     if isinstance(f, LossOfEffectiveness) and f.end is not None
                     and (f.motor, f.end) in handovers}
        events: list[tuple[float, str]] = []
        for fault in self.faults:
            text = fault.summary()
            if isinstance(fault, LossOfEffectiveness) and (fault.motor, fault.start) in continued:
                text = text.replace(f"motor {fault.motor}: ", f"motor {fault.motor}: loss "
                                    "changes to ", 1)
            events.append((fault.start, text))
            if fault.end is not None and not (isinstance(fault, LossOfEffectiveness)
                                              and (fault.motor, fault.end) in continued):
                events.append((fault.end, f"motor {fault.motor}: {_RECOVERY_TEXT[fault.kind]}"))
        return sorted(events, key=lambda event: event[0])

    def change_times(self, motor: int) -> tuple[float, ...]:
        """The times at which ``motor``'s faults begin, change level or end, sorted (each
        once): onsets, the hand-overs between the stages of a fault that changes level, and
        recoveries."""
        times = {f.start for f in self.faults if f.motor == motor}
        times |= {f.end for f in self.faults if f.motor == motor and f.end is not None}
        return tuple(sorted(times))

    def summary(self) -> str:
        """Multi-line summary of the schedule's events."""
        header = f"fault schedule ({self.n_motors} motors)"
        if not self.faults:
            return f"{header}: fault-free"
        lines = [f"{header}:"]
        lines += [f"  t = {time:8.3f} s  {text}" for time, text in self.events()]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dictionary; inverse of :meth:`from_dict`."""
        return {
            "type": "fault_schedule",
            "n_motors": self.n_motors,
            "faults": [fault.to_dict() for fault in self.faults],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FaultSchedule:
        """Rebuild a schedule from the dictionary of :meth:`to_dict`."""
        kind = data.get("type", "fault_schedule")
        if kind != "fault_schedule":
            raise ValueError(f"expected type 'fault_schedule', got {kind!r}")
        for key in ("n_motors", "faults"):
            if key not in data:
                raise ValueError(f"fault schedule dictionary lacks {key!r}")
        return cls(tuple(fault_from_dict(item) for item in data["faults"]), data["n_motors"])


# --------------------------------------------------------------------------------------------
# text form for the command line
# --------------------------------------------------------------------------------------------

_KIND_ALIASES: dict[str, str] = {
    "loe": "loe",
    "loss": "loe",
    "fail": "fail",
    "failure": "fail",
    "intermittent": "intermittent",
    "stuck": "stuck",
}

_TEXT_FIELDS: dict[str, tuple[str, ...]] = {
    "loe": ("motor", "loss", "start", "end", "profile", "rate", "ramp_time", "base"),
    "fail": ("motor", "start", "end"),
    "intermittent": ("motor", "loss", "start", "end", "period", "duty"),
    "stuck": ("motor", "value", "start", "end"),
}


def _parse_value(key: str, text: str) -> Any:
    if key == "profile":
        return text
    if key == "motor":
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"field 'motor': {text!r} is not an integer") from None
    if key in ("end", "rate", "ramp_time", "base") and text.lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"field {key!r}: cannot read {text!r} as a number") from None


def parse_fault(text: str) -> Fault:
    """Parse a command-line fault specification.

    The form is ``kind:key=value,key=value,...`` with kind one of ``loe`` (alias ``loss``),
    ``fail`` (alias ``failure``), ``intermittent`` and ``stuck``, and the keys the fields of
    the corresponding class. Examples::

        loe:motor=1,loss=0.5,start=14
        loe:motor=1,loss=0.25,start=5,end=20,profile=incipient,rate=0.5
        fail:motor=1,start=14
        stuck:motor=2,value=0.3,start=5
        intermittent:motor=3,loss=0.4,start=10,end=30,period=2,duty=0.25

    Raises
    ------
    ValueError
        Naming the unknown kind, the malformed, unknown, repeated or missing field, or the
        invalid value.
    """
    if not isinstance(text, str):
        raise ValueError(f"a fault specification must be text like 'loe:motor=1,loss=0.5,"
                         f"start=14', got {text!r}")
    kind_text, sep, body = text.strip().partition(":")
    kind = _KIND_ALIASES.get(kind_text.strip().lower())
    if kind is None:
        raise ValueError(
            f"fault kind {kind_text.strip()!r} unknown (valid: {', '.join(_KIND_ALIASES)})"
        )
    if not sep or not body.strip():
        raise ValueError(f"fault {text!r} has no fields; expected '{kind}:key=value,...'")
    valid = _TEXT_FIELDS[kind]
    given: dict[str, Any] = {}
    for item in body.split(","):
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not key or not value:
            raise ValueError(f"field {item.strip()!r} is not of the form key=value")
        if key not in valid:
            raise ValueError(f"unknown field {key!r} for {kind!r} (valid: {', '.join(valid)})")
        if key in given:
            raise ValueError(f"field {key!r} given twice")
        given[key] = _parse_value(key, value)
    try:
        return _FAULT_TYPES[kind](**given)
    except TypeError:
        missing = [
            spec.name
            for spec in fields(_FAULT_TYPES[kind])
            if spec.default is MISSING and spec.name not in given
        ]
        raise ValueError(f"missing field(s) {', '.join(missing)} for {kind!r}") from None


def staged_loss(motor: int, stages: Sequence[Sequence[Any]], end: float | None = None,
                *, continuous: bool = True) -> tuple[LossOfEffectiveness, ...]:
    """A loss of effectiveness of one motor that changes level: one stage after another.

    Table 5.3's scenarios are of this kind: "a 20% loss of control effectiveness fault occurs
    at 5 s and then it undergoes a severer trend up to 35% loss of control effectiveness at
    15 s" (the time periods "5-15 & 15-30"). Stage ``i`` acts over ``[start_i, start_{i+1})``,
    the last one up to ``end``; their healths never multiply, since their windows do not
    overlap.

    Parameters
    ----------
    motor
        1-based motor number.
    stages
        ``(start, loss)`` or ``(start, loss, profile, rate_or_ramp_time)`` per stage, starts
        strictly increasing: ``profile`` as :class:`LossOfEffectiveness` (``"abrupt"`` by
        default), the fourth item its ``rate`` (incipient) or ``ramp_time`` (ramp).
    end
        Recovery time of the last stage, s (None: permanent).
    continuous
        An incipient or ramp stage after another starts from the level the previous stage
        reached at the hand-over (``base``), so that the loss does not drop back to 0 before
        rising; False: every stage starts from no loss.

    Returns
    -------
    tuple of LossOfEffectiveness
        The stages, in time order (a :class:`FaultSchedule` takes them as they are).

    Raises
    ------
    ValueError
        For no stage, a malformed stage, starts that do not increase, an ``end`` not after the
        last start, or an invalid stage (naming it).
    """
    items = [tuple(stage) for stage in stages]
    if not items:
        raise ValueError("a staged loss needs at least one stage")
    starts = []
    for i, stage in enumerate(items):
        if len(stage) not in (2, 4):
            raise ValueError(f"stage {i + 1}: expected (start, loss) or (start, loss, profile, "
                             f"rate_or_ramp_time), got {stage!r}")
        starts.append(finite(f"stage {i + 1} start", stage[0]))
    if any(b <= a for a, b in itertools.pairwise(starts)):
        raise ValueError(f"stage starts must increase strictly, got {starts}")
    if end is not None and finite("end", end) <= starts[-1]:
        raise ValueError(f"end {end:g} must come after the last stage's start {starts[-1]:g}")
    out: list[LossOfEffectiveness] = []
    for i, stage in enumerate(items):
        stop = starts[i + 1] if i + 1 < len(items) else end
        profile = stage[2] if len(stage) == 4 else "abrupt"
        extra: dict[str, Any] = {}
        if len(stage) == 4:
            extra["rate" if profile == "incipient" else "ramp_time"] = stage[3]
        if continuous and out and profile in ("incipient", "ramp"):
            before = out[-1]
            extra["base"] = float(before.loss_at(np.array([np.nextafter(starts[i], -np.inf)
                                                           ]))[0])
        try:
            out.append(LossOfEffectiveness(motor=motor, loss=stage[1], start=starts[i],
                                           end=stop, profile=profile, **extra))
        except ValueError as exc:
            raise ValueError(f"stage {i + 1}: {exc}") from None
    return tuple(out)


def format_fault(fault: Fault) -> str:
    """Command-line text of a fault; ``parse_fault(format_fault(f)) == f``."""
    items = [
        f"{key}={value!r}" if isinstance(value, float) else f"{key}={value}"
        for key, value in asdict(fault).items()
        if value is not None and not (key == "profile" and value == "abrupt")
    ]
    return f"{fault.kind}:{','.join(items)}"
