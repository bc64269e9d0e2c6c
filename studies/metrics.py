"""Performance metrics of a closed-loop run, as the studies tabulate them: the common columns
(:func:`~studies.metrics.run_metrics`) and the extra columns a study declares as data
(:class:`~studies.metrics.Column` kinds such as :class:`~studies.metrics.AfterFaultRMSE` and
:class:`~studies.metrics.CommandRise`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from estimation.metrics import ESTIMATION_METRICS, EstimationCriteria, estimation_metrics
from simulation.results import SimulationResult

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = [
    "CHATTERING_CUTOFF_HZ",
    "SAME_RUN_TOL",
    "UNITS",
    "AfterFaultChattering",
    "AfterFaultHighFrequencyChattering",
    "AfterFaultRMSE",
    "Column",
    "CommandRise",
    "EstimationColumn",
    "FinalYawRate",
    "MotorPeak",
    "ObserverError",
    "ParameterEstimateError",
    "SignalMean",
    "SteadyOffset",
    "ThesisValue",
    "TrackingRMSE",
    "WindowPeakError",
    "chattering",
    "disturbance_acceleration",
    "high_frequency_chattering",
    "identical_runs",
    "limit_cycle",
    "loss_columns",
    "recovery_time",
    "rmse",
    "run_metrics",
    "virtual_error_rms",
]


def rmse(result: SimulationResult, channel: str, t0: float | None = None,
         t1: float | None = None) -> float:
    """Root-mean-square tracking error of (4-48) over ``[t0, t1]`` (the whole run by default).

    ``sqrt(1/(t1 - t0) * integral |x1 - x1d|^2 dt)``, by the rectangle rule on the controller's
    time grid.
    """
    mask = _window(result.t, t0, t1)
    error = result.tracking_error(channel)[mask]
    return float(np.sqrt(np.mean(error ** 2))) if error.size else math.nan


#: Frequency above which the motion of a motor command counts as chattering, Hz: above the
#: sliding motions (at most 10 rad/s, 1.6 Hz), the pitch pre-filter (2 rad/s) and the
#: adaptations, below the 4 Hz boundary-layer limit cycles and the switching of sign(sigma).
CHATTERING_CUTOFF_HZ = 2.0


def chattering(result: SimulationResult, t0: float | None = None,
               t1: float | None = None) -> float:
    """Mean absolute change of the motor commands per second, averaged over the motors (the
    ``"motion"`` reading of chattering: any motion of the commands counts, a smooth
    adaptation too)."""
    mask = _window(result.t, t0, t1)
    u = result.command[mask]
    if len(u) < 2:
        return math.nan  # no window (e.g. a run lost before t0): nothing to measure
    dt = float(np.median(np.diff(result.t)))
    return float(np.mean(np.abs(np.diff(u, axis=0))) / dt)


def high_frequency_chattering(result: SimulationResult, t0: float | None = None,
                              t1: float | None = None, *,
                              cutoff: float = CHATTERING_CUTOFF_HZ) -> float:
    """RMS of the motor commands' content above ``cutoff`` Hz, over the motors (the
    ``"high_frequency"`` reading of chattering).

    The commands of ``[t0, t1]``, less their linear trend, pass a fourth-order Butterworth
    high-pass filter forwards and backwards (zero phase, ``scipy.signal.sosfiltfilt``, padded
    by three periods of the cutoff so that the window's edges add no transient): the
    high-frequency switching the thesis' figures call chattering (Figs. 3.9, 4.15) stays, slow
    command motion (a ramp, an adaptation, a fault compensated) goes. NaN for a window too
    short to filter.
    """
    mask = _window(result.t, t0, t1)
    u = result.command[mask]
    if len(u) < 64:
        return math.nan
    # Imported here: the rest of the package needs no scipy.signal (about 0.5 s to import).
    from scipy import signal

    dt = float(np.median(np.diff(result.t)))
    sos = signal.butter(4, cutoff, btype="highpass", fs=1.0 / dt, output="sos")
    pad = min(len(u) - 1, math.ceil(3.0 / (cutoff * dt)))
    high = signal.sosfiltfilt(sos, signal.detrend(u, axis=0), axis=0, padlen=pad)
    return float(np.sqrt(np.mean(high ** 2)))


def virtual_error_rms(result: SimulationResult, t0: float | None = None,
                      t1: float | None = None) -> float:
    """RMS (over time, summed over the 4 axes) of the demanded minus the delivered virtual
    control, ``v_demand - nu_achieved``: the virtual-control error of (6-14) that the plant sees.
    NaN for controllers without an allocator."""
    if "v_demand" not in result.signals:
        return math.nan
    mask = _window(result.t, t0, t1)
    error = result.signals["v_demand"][mask] - result.signals["nu_achieved"][mask]
    return float(np.sqrt(np.mean(np.sum(error ** 2, axis=1)))) if error.size else math.nan


def recovery_time(result: SimulationResult, channel: str, fault_time: float | None, *,
                  band: float, hold: float = 1.0) -> float:
    """Time from the fault until the tracking error of ``channel`` stays within ``band``.

    The error must stay within the band for at least ``hold`` seconds (or until the end). 0 if
    the fault never pushes it out; NaN if it never returns or there is no fault.
    """
    if fault_time is None:
        return math.nan
    after = result.t >= fault_time
    t, error = result.t[after], np.abs(result.tracking_error(channel)[after])
    if t.size == 0:
        return math.nan
    outside = np.flatnonzero(error > band)
    if outside.size == 0:
        return 0.0
    last_out = outside[-1]
    if last_out == t.size - 1 or t[-1] - t[last_out] < min(hold, t[-1] - fault_time) * 0.999:
        return math.nan
    return float(t[last_out + 1] - fault_time)


def limit_cycle(result: SimulationResult, channel: str, t0: float,
                t1: float) -> tuple[float, float]:
    """Amplitude and frequency of the oscillation of ``channel``'s tracking error over
    ``[t0, t1)``.

    Parameters
    ----------
    result
        The run.
    channel
        An attitude channel (``"phi"``, ``"theta"``, ``"psi"``): its error, in radians, is
        reported in degrees.
    t0, t1
        The window, s: after the reference has settled, so that what remains is the cycle.

    Returns
    -------
    amplitude_deg : float
        Half the peak-to-peak of the error, with its mean removed, in degrees.
    frequency_rad_s : float
        The largest peak of its spectrum (Hann window, the constant term left out), rad/s.
        Both are NaN when the window holds fewer than 100 samples (a run lost before it).
    """
    t = result.t
    mask = (t >= t0) & (t < t1)
    if mask.sum() < 100:
        return math.nan, math.nan
    error = result.tracking_error(channel)[mask]
    error = error - error.mean()
    spectrum = np.abs(np.fft.rfft(error * np.hanning(error.size)))
    freqs = np.fft.rfftfreq(error.size, float(t[1] - t[0]))
    peak = 2 * math.pi * float(freqs[1 + int(np.argmax(spectrum[1:]))])
    return math.degrees(0.5 * float(error.max() - error.min())), peak


def run_metrics(result: SimulationResult, *, fault_time: float | None, recovery_channel: str,
                recovery_band: float) -> dict[str, float]:
    """The metrics columns of a study table for one run (units in :data:`UNITS`).

    ``max_u`` is the largest command the motors received (the ESC saturates to the actuator
    range), ``max_u_demanded`` the largest the controller or allocator asked for (the Chapter 3
    laws command motors directly and may ask far beyond 1).
    """
    actuators = result.metadata.get("vehicle", {}).get("actuators", {})
    lo, hi = actuators.get("u_min", -math.inf), actuators.get("u_max", math.inf)
    return {
        "rmse_z": rmse(result, "z"),
        "rmse_phi": rmse(result, "phi"),
        "rmse_theta": rmse(result, "theta"),
        "rmse_psi": rmse(result, "psi"),
        "max_u": float(np.max(np.clip(result.applied, lo, hi))),
        "max_u_demanded": float(np.max(result.command)),
        "chattering": chattering(result),
        "virtual_error_rms": virtual_error_rms(result),
        "recovery_time_s": recovery_time(result, recovery_channel, fault_time,
                                         band=recovery_band),
    }


#: Unit of each metric column (``metrics.md`` shows them under the header).
UNITS: dict[str, str] = {
    "rmse_z": "m", "rmse_phi": "rad", "rmse_theta": "rad", "rmse_psi": "rad",
    "max_u": "1", "max_u_demanded": "1", "chattering": "1/s", "virtual_error_rms": "N, N m",
    "recovery_time_s": "s", "completed": "", "lost_control_at_s": "s",
    "lost_control_reason": "", "rmse_theta_after_fault": "rad", "rmse_z_after_fault": "m",
    "rmse_phi_after_fault": "rad", "rmse_psi_after_fault": "rad",
    "chattering_after_fault": "1/s", "chattering_hf_after_fault": "1", "yaw_rate_final": "rad/s",
    # Chapter 4 (studies.ch4)
    "e_rmse": "deg", "thesis_e_rmse": "as printed", "thesis_max_u": "1",
    "theta_offset": "rad", "d_hat_theta": "rad/s^2",
    "d_hat_error": "rad/s^2", "peak_z_error_pickup": "m", "peak_z_error_fault": "m",
    "peak_z_error_drop": "m", "rmse_theta_fault_phase": "rad", "mass_error_loaded": "1",
    "mass_error_unloaded": "1", "peak_theta_error_disturbance": "rad",
}


def loss_columns(result: SimulationResult) -> dict[str, Any]:
    """``completed``, ``lost_control_at_s`` and ``lost_control_reason`` of a run."""
    meta = result.metadata
    return {"completed": bool(meta["completed"]), "lost_control_at_s": meta["lost_control_at"],
            "lost_control_reason": meta.get("lost_control_reason") or ""}


#: Runs whose states and commands agree to this (relative to their size) flew the same.
SAME_RUN_TOL = 1e-9


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(
        np.all(np.abs(a - b) <= SAME_RUN_TOL * (1.0 + np.abs(b))))


def identical_runs(results: Mapping[str, SimulationResult]) -> dict[str, str]:
    """``{label: earlier_label}`` for each run whose states and commands agree, to
    :data:`SAME_RUN_TOL`, with those of a run listed before it (e.g. an adaptive law whose
    adaptation never acted: the two differ by round-off only)."""
    same: dict[str, str] = {}
    labels = list(results)
    for i, label in enumerate(labels):
        mine = results[label]
        for earlier in labels[:i]:
            other = results[earlier]
            if (earlier not in same and _same(mine.state, other.state)
                    and _same(mine.command, other.command)):
                same[label] = earlier
                break
    return same


def _window(t: np.ndarray, t0: float | None, t1: float | None) -> np.ndarray:
    lo = -np.inf if t0 is None else t0
    hi = np.inf if t1 is None else t1
    return (t >= lo) & (t <= hi)


# --------------------------------------------------------------------------------------------
# extra columns, declared by the studies
# --------------------------------------------------------------------------------------------


class Column(Protocol):
    """An extra metrics column: its ``name`` and its value for one run of a scenario."""

    @property
    def name(self) -> str:
        """Column header."""
        ...

    def __call__(self, result: SimulationResult, scenario: Scenario) -> Any:
        """The value for ``result``, a run of ``scenario``."""
        ...


@dataclass(frozen=True)
class AfterFaultRMSE:
    """``rmse_<channel>_after_fault``: the RMSE of ``channel`` from the scenario's fault time."""

    channel: str = "theta"

    @property
    def name(self) -> str:
        """Column header."""
        return f"rmse_{self.channel}_after_fault"

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """RMSE over ``[fault_time, end]`` (the whole run without a fault time)."""
        return rmse(result, self.channel, t0=scenario.fault_time)


@dataclass(frozen=True)
class AfterFaultChattering:
    """``chattering_after_fault``: :func:`chattering` from the scenario's fault time."""

    @property
    def name(self) -> str:
        """Column header."""
        return "chattering_after_fault"

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """Chattering over ``[fault_time, end]``."""
        return chattering(result, t0=scenario.fault_time)


@dataclass(frozen=True)
class AfterFaultHighFrequencyChattering:
    """``chattering_hf_after_fault``: :func:`high_frequency_chattering` from the scenario's
    fault time."""

    @property
    def name(self) -> str:
        """Column header."""
        return "chattering_hf_after_fault"

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """High-frequency chattering over ``[fault_time, end]``."""
        return high_frequency_chattering(result, t0=scenario.fault_time)


@dataclass(frozen=True)
class FinalYawRate:
    """``yaw_rate_final``: the mean body yaw rate r over the last ``window`` seconds, rad/s
    (the steady spin of a vehicle that gave up yaw); NaN for a run lost before the end."""

    window: float = 2.0

    @property
    def name(self) -> str:
        """Column header."""
        return "yaw_rate_final"

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """Mean of r over ``[t_end - window, t_end]``."""
        if not result.metadata.get("completed", True) or result.t.size == 0:
            return math.nan
        late = result.t >= result.t[-1] - self.window
        return float(np.mean(result.rigid("r")[late]))


@dataclass(frozen=True)
class CommandRise:
    """``motor<k>_rise``: how much a motor's command rises to take over after the fault.

    The mean command of ``motor`` from ``settle`` seconds after the fault time on, minus its
    mean over the ``window`` seconds before the fault; NaN without a fault time or when either
    window is empty (a run lost before it).
    """

    motor: int
    window: float = 2.0
    settle: float = 2.0

    @property
    def name(self) -> str:
        """Column header."""
        return f"motor{self.motor}_rise"

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The rise of the motor's mean command across the fault."""
        t_f = scenario.fault_time
        if t_f is None:
            return math.nan
        before = (result.t >= t_f - self.window) & (result.t < t_f)
        late = result.t >= t_f + self.settle
        if not (late.any() and before.any()):
            return math.nan
        column = result.command[:, self.motor - 1]
        return float(np.mean(column[late]) - np.mean(column[before]))


# --------------------------------------------------------------------------------------------
# Chapter 4 columns (studies.ch4)
# --------------------------------------------------------------------------------------------


def _completed(result: SimulationResult) -> bool:
    return bool(result.metadata.get("completed", True))


@dataclass(frozen=True)
class TrackingRMSE:
    """``name``: the (4-48) RMSE of ``channel`` over ``[start, end]`` (the whole run by
    default), in degrees for an angle if ``degrees`` (Table 4.4's ``e_RMSE``); over the part
    flown for a lost run (see ``completed``)."""

    name: str
    channel: str = "theta"
    start: float | None = None
    end: float | None = None
    degrees: bool = False

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The RMSE over the window (NaN where the run has no sample in it)."""
        value = rmse(result, self.channel, self.start, self.end)
        return float(np.degrees(value)) if self.degrees else value


@dataclass(frozen=True)
class MotorPeak:
    """``name`` (default ``max_u<motor>``): the largest command ``motor`` (1-based) received,
    clipped to the actuator range as the ESC does (Table 4.4's "Max Control Input" is that of
    actuator #1). Named ``max_u``, it replaces the common all-motor column."""

    motor: int
    column: str | None = None

    @property
    def name(self) -> str:
        """Column header."""
        return self.column if self.column is not None else f"max_u{self.motor}"

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The peak applied command of the motor."""
        actuators = result.metadata.get("vehicle", {}).get("actuators", {})
        lo, hi = actuators.get("u_min", -math.inf), actuators.get("u_max", math.inf)
        return float(np.max(np.clip(result.applied[:, self.motor - 1], lo, hi)))


@dataclass(frozen=True)
class ThesisValue:
    """``name``: the thesis' own number for a run, keyed by ``(scenario, design label)``
    (NaN where the thesis has none), printed beside the simulated one."""

    name: str
    values: Mapping[tuple[str, str], float]

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The thesis' value of this scenario and design."""
        return float(self.values.get((scenario.name, result.metadata.get("design", "")),
                                     math.nan))


@dataclass(frozen=True)
class WindowPeakError:
    """``name``: the largest absolute tracking error of ``channel`` in ``[start, end)`` (an
    event's transient: a payload pick-up, a fault, a drop); NaN where the run has no sample in
    the window (lost before it, or a quick run that ends earlier)."""

    name: str
    channel: str
    start: float
    end: float

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The peak error in the window."""
        mask = (result.t >= self.start) & (result.t < self.end)
        if not mask.any():
            return math.nan
        return float(np.max(np.abs(result.tracking_error(self.channel)[mask])))


@dataclass(frozen=True)
class SteadyOffset:
    """``name``: the absolute mean tracking error of ``channel`` over the last ``window``
    seconds (the steady offset a constant disturbance leaves), in the channel's unit; NaN for
    a lost run."""

    name: str
    channel: str = "theta"
    window: float = 5.0

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """``|mean error|`` over the last window."""
        if not _completed(result) or result.t.size == 0:
            return math.nan
        late = result.t >= result.t[-1] - self.window
        return float(abs(np.mean(result.tracking_error(self.channel)[late])))


def disturbance_acceleration(result: SimulationResult, axis: int) -> np.ndarray:
    """The external disturbance of a run as the angular acceleration ``d`` of (4-12) on body
    axis ``axis`` (0 roll, 1 pitch, 2 yaw): the applied torque over the true inertia, rad/s^2,
    shape (N,)."""
    return result.disturbance[:, 3 + axis] / result.uncertain[:, 1 + axis]


def _late_entry(result: SimulationResult, key: str, index: int, window: float
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """The last ``window`` seconds of entry ``index`` of diagnostic ``key``: the time mask and
    the values; None for a run without the signal, a lost run or an empty one."""
    signal = result.signals.get(key)
    if signal is None or not _completed(result) or result.t.size == 0:
        return None
    mask = result.t >= result.t[-1] - window
    return mask, signal.reshape(result.t.size, -1)[mask, index]


@dataclass(frozen=True)
class SignalMean:
    """``name``: the mean of entry ``index`` of the law's diagnostic ``key`` over the last
    ``window`` seconds (e.g. the observer's pitch estimate ``d_hat``); NaN for a design without
    it or a lost run."""

    name: str
    key: str
    index: int = 0
    window: float = 5.0

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The late mean of the signal."""
        late = _late_entry(result, self.key, self.index, self.window)
        return math.nan if late is None else float(np.mean(late[1]))


@dataclass(frozen=True)
class ObserverError:
    """``name``: ``|mean(d_hat - d)|`` on body axis ``axis`` over the last ``window`` seconds,
    the disturbance observer's estimate (diagnostic ``key``, rad/s^2) against the true
    disturbance of the run (:func:`disturbance_acceleration`); NaN for a design without an
    observer or a lost run."""

    name: str
    key: str = "d_hat"
    axis: int = 1
    window: float = 5.0

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The late mean estimation error."""
        late = _late_entry(result, self.key, self.axis, self.window)
        if late is None:
            return math.nan
        mask, estimate = late
        return float(abs(np.mean(estimate - disturbance_acceleration(result, self.axis)[mask])))


#: Columns of ``SimulationResult.uncertain``: the true parameters of the run.
_PARAMETERS: tuple[str, ...] = ("mass", "I_xx", "I_yy", "I_zz")


@dataclass(frozen=True)
class ParameterEstimateError:
    """``name``: ``|mean(estimate) - mean(true)| / mean(true)`` over ``[start, end)``, the
    relative error of a law's estimate of a true parameter of the run (entry ``index`` of the
    diagnostic ``key`` against ``parameter`` of ``mass``, ``I_xx``, ``I_yy``, ``I_zz``; the
    total mass of Fig. 4.7 is ``Psi_hat`` entry 3 of the Chapter 4 laws). NaN for a design
    without it or a run with no sample in the window."""

    name: str
    key: str
    index: int
    parameter: str
    start: float
    end: float

    def __post_init__(self) -> None:
        if self.parameter not in _PARAMETERS:
            raise ValueError(f"parameter {self.parameter!r} unknown; known: "
                             f"{', '.join(_PARAMETERS)}")

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The relative error of the window means."""
        signal = result.signals.get(self.key)
        mask = (result.t >= self.start) & (result.t < self.end)
        if signal is None or not mask.any():
            return math.nan
        estimate = signal.reshape(result.t.size, -1)[mask, self.index]
        truth = result.uncertain[mask, _PARAMETERS.index(self.parameter)]
        return float(abs(np.mean(estimate) - np.mean(truth)) / np.mean(truth))


# --------------------------------------------------------------------------------------------
# Chapter 5 columns: fault estimation (studies.ch5, studies.fdd_commands)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EstimationColumn:
    """``name``: one of :func:`estimation.metrics.estimation_metrics` for one motor, from a
    logged estimate.

    Parameters
    ----------
    name
        Column header.
    key
        The signal holding the estimate, (N, m): ``"health_estimate"`` (what a flight-control
        system with an estimator told its parts) by default.
    motor
        1-based motor number.
    metric
        A key of :data:`estimation.metrics.ESTIMATION_METRICS`.
    criteria
        :class:`estimation.metrics.EstimationCriteria`.

    NaN (``false_alarm``: None) for a run without the signal.
    """

    name: str
    motor: int
    metric: str
    key: str = "health_estimate"
    criteria: EstimationCriteria = EstimationCriteria()

    def __post_init__(self) -> None:
        if self.metric not in ESTIMATION_METRICS:
            raise ValueError(f"metric {self.metric!r} unknown; known: "
                             f"{', '.join(ESTIMATION_METRICS)}")

    def __call__(self, result: SimulationResult, scenario: Scenario) -> Any:
        """The metric of the run's logged estimate."""
        signal = result.signals.get(self.key)
        if signal is None or result.t.size == 0:
            return None if self.metric == "false_alarm" else math.nan
        metrics = estimation_metrics(result.t, result.health, signal, self.criteria)
        return metrics[str(self.motor)][self.metric]
