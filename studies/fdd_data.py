"""Training data for the Chapter 5 fault estimators: seeded closed-loop flights of the Qball-X4.

Section 5.4.3 trains each network on 8000 data points from flights "with different types and
magnitudes" of faults, losses from 0 to 0.8, and says nothing more. Here (every choice in
``docs/theory.md``, "Chapter 5: controller, Kalman baseline, data and studies"):

- **Plant and controller.** The Qball-X4 of the Chapter 5 studies (8 N motors, the
  ``table-4.4`` calibration, 15 rad/s) flown by the adaptive SMC of Chapter 5 (``ASMC5``,
  :mod:`controllers.ch5_smc`) without fault information: the loop the networks watch before
  the active scheme exists. The law is flown under :attr:`DataSettings.law_readings` (the
  readings of the studies the networks are to watch: a bank trained on flights of the law
  under another reading has learnt another loop).
- **Episodes.** :attr:`DataSettings.episodes` flights of :attr:`DataSettings.duration` s. Each
  draws from one ``numpy.random.Generator`` (seeded by :attr:`DataSettings.seed`): pitch and
  roll commands as pre-filtered steps (3-41) of up to 5 degrees every 2 to 5 s, and 0, 1 or 2
  faults on distinct motors, each a loss of effectiveness uniform in [0, 0.8] (Section
  5.4.3), abrupt or incipient (5-26) with ``alpha`` log-uniform in [0.1, 3] 1/s, starting at a
  random time, recovering later in some of them (Table 5.2's faults recover at 20 s).
- **Sensor noise** (the thesis gives none): white, on every measured state, :data:`NOISE_STD`
  (2 mm, 1 cm/s, 2 mrad = 0.11 deg, 5 mrad/s), of the order of a motion-capture system and a
  MEMS gyro at 1 kHz. Each episode has its own noise seed.
- **Actuator noise** (Section 5.4.1: "noises are added to actuators to make the diagnosis
  process more challenging"): white, on the command each motor is applied,
  :attr:`DataSettings.actuator_noise_std` (the ``actuator_noise=thesis`` reading of the
  studies, :data:`studies.readings.ACTUATOR_NOISE_STD`), a seed of its own per episode. The
  networks read the command sent, not the noisy one.
- **Samples.** The networks are sampled every :attr:`DataSettings.sample_period` (20 ms), on
  the means over that period of the previous command and the tracking errors (5-4)
  (:func:`estimation.sampled.period_means`, the same means
  :class:`estimation.sampled.SampledEstimator` gives the bank in the loop), formed by
  :func:`estimation.rnn_estimator.bank_inputs`. The target is the true health at the end of
  the period.
- **Lost flights.** With 8 N motors a loss beyond about 0.57 on one motor leaves no hover
  (``docs/theory.md``); such an episode is kept up to :data:`LOSS_MARGIN` s before the loss of
  control.

The data are a reproducible step: the same settings give the same arrays on the same machine,
cached under ``<cache>/fdd-data/`` (``codegen.default_cache_dir``) by the hash of the settings,
written atomically with a JSON description of every episode.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

from codegen import atomic_write_bytes, atomic_write_text, default_cache_dir
from controllers.base import CasadiController
from controllers.ch5_smc import Ch5Controller
from controllers.readings import LAW_READINGS, check_readings
from controllers.registry import LAWS
from estimation.rnn_estimator import RNNArchitecture, bank_inputs
from estimation.sampled import period_means
from models.fault_information import NoInformation, PerfectInformation
from models.faults import FaultSchedule, LossOfEffectiveness, format_fault
from models.references import PrefilteredSteps, Reference
from models.sensors import ActuatorNoise, MeasurementNoise
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.loss import LossCriteria
from simulation.results import SimulationResult
from simulation.simulator import simulate

from .readings import ACTUATOR_NOISE_STD
from .scenario import Plant

if TYPE_CHECKING:
    from estimation.ekf_training import TrainingData, TrainingSettings

__all__ = [
    "CALIBRATION",
    "DATA_FORMAT",
    "LOSS_MARGIN",
    "NOISE_STD",
    "PLANT",
    "TRAINING_LAW",
    "DataSettings",
    "Episode",
    "ImperfectInformation",
    "cached_model",
    "episode_samples",
    "generate_training_data",
    "load_or_generate",
    "measured_states",
    "model_cache_dir",
    "plan_episodes",
    "previous_commands",
    "replay_estimator",
    "settings_for",
    "trained_model",
]

#: The law that flies the training episodes (:data:`controllers.registry.LAWS`).
TRAINING_LAW = "ASMC5"

#: Per-motor thrust calibration of the Chapter 5 plant (8 N, as the Chapter 3 and 4 studies).
CALIBRATION = "table-4.4"
#: The Chapter 5 plant: the Qball-X4 with 8 N motors and Table 3.1's 15 rad/s bandwidth.
PLANT = Plant("qball_x4", calibration=CALIBRATION)

#: Std of the white sensor noise on the 12 measured states (``RIGID_STATE_NAMES`` order):
#: position 2 mm, velocity 1 cm/s, Euler angles 2 mrad (0.11 deg), body rates 5 mrad/s.
NOISE_STD: tuple[float, ...] = (0.002,) * 3 + (0.01,) * 3 + (0.002,) * 3 + (0.005,) * 3

#: Seconds of an episode kept before a loss of control.
LOSS_MARGIN = 0.5

#: ``format`` of the cached data's JSON.
DATA_FORMAT = "rotorftc-fdd-data"
_VERSION = 1

#: Loss criteria of the training flights: attitude-only flights (x, y free), the ground 1 m
#: below the hover point (the model has no ground effect), as the Chapter 3 pitch cases.
_LOSS = LossCriteria(ground=-1.0)


@dataclass(frozen=True)
class DataSettings:
    """How the training flights are drawn.

    Parameters
    ----------
    episodes
        Flights (18; ``fdd train --flights``).
    duration
        Length of each, s (12; ``fdd train --flight-duration``). 18 x 12 s at 20 ms give
        10800 samples, the 8000 of Section 5.4.3 (the training uses the first ``points``) with
        margin for the episodes cut short by a loss of control (about a third: losses beyond
        0.57 are not flyable).
    sample_period
        The estimator's sampling period, s (0.02): a multiple of the control period.
    control_rate
        Controller rate, Hz (1000).
    max_loss
        Largest loss of effectiveness drawn (0.8, Section 5.4.3); magnitudes are uniform in
        ``[0, max_loss]``.
    fault_counts
        Probabilities of 0, 1 and 2 faults in an episode (0.15, 0.55, 0.3).
    incipient_share
        Probability that a fault is incipient (5-26) rather than abrupt (0.5).
    rate_range
        ``alpha`` of (5-26), 1/s, drawn log-uniformly (0.1, 3).
    recovery_share
        Probability that a fault ends before the episode does (0.35).
    onset_range
        Fault onsets, uniform in ``[onset_range[0], duration - onset_range[1]]`` s (1.5, 3).
    amplitude_deg
        Largest pitch and roll command, degrees (5: the thesis' pitch steps).
    step_interval
        Seconds between attitude steps, uniform (2, 5).
    noise_std
        Sensor noise, :data:`NOISE_STD`.
    actuator_noise_std
        Std of the white noise on the applied motor commands (Section 5.4.1),
        :data:`studies.readings.ACTUATOR_NOISE_STD` (0: none; ``fdd train --actuator-noise``).
    told_share
        Probability that an episode is flown by the active FTC (5-20), told an imperfect
        health (:class:`ImperfectInformation`), rather than without fault information (0.5).
        The bank runs inside that loop, where its input ``u_j`` carries the controller's own
        reaction to the estimate; data from the passive loop alone never show it.
    told_delay, told_scale
        The imperfect diagnoser of those episodes: the true health delayed uniformly by
        (0.05, 1) s, its loss scaled uniformly by (0.5, 1.5).
    spurious_share
        Probability that such an episode is also told a spurious loss (up to 0.4, for 1 to
        4 s) on a motor without a fault (0.5).
    seed
        Seed of the ``numpy.random.Generator`` that draws everything.
    law_readings
        Readings of the law flying the episodes (``ASMC5``'s, :data:`TRAINING_LAW`; the
        defaults where not given), resolved to every one it takes.
    """

    episodes: int = 18
    duration: float = 12.0
    sample_period: float = 0.02
    control_rate: float = 1000.0
    max_loss: float = 0.8
    fault_counts: tuple[float, float, float] = (0.15, 0.55, 0.3)
    incipient_share: float = 0.5
    rate_range: tuple[float, float] = (0.1, 3.0)
    recovery_share: float = 0.35
    onset_range: tuple[float, float] = (1.5, 3.0)
    amplitude_deg: float = 5.0
    step_interval: tuple[float, float] = (2.0, 5.0)
    noise_std: tuple[float, ...] = NOISE_STD
    actuator_noise_std: float = ACTUATOR_NOISE_STD
    told_share: float = 0.5
    told_delay: tuple[float, float] = (0.05, 1.0)
    told_scale: tuple[float, float] = (0.5, 1.5)
    spurious_share: float = 0.5
    seed: int = 0
    law_readings: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) \
                or self.episodes < 1:
            raise ValueError(f"episodes must be a positive integer, got {self.episodes!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        for name in ("duration", "sample_period", "control_rate", "amplitude_deg"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if not 0.0 < self.max_loss < 1.0:
            raise ValueError(f"max_loss must lie in (0, 1), got {self.max_loss}")
        counts = tuple(float(p) for p in self.fault_counts)
        if len(counts) != 3 or any(p < 0 for p in counts) or not math.isclose(sum(counts), 1.0):
            raise ValueError(f"fault_counts must be 3 probabilities summing to 1, got {counts}")
        object.__setattr__(self, "fault_counts", counts)
        for name in ("incipient_share", "recovery_share", "told_share", "spurious_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1]")
        lo, hi = self.rate_range
        if not 0.0 < lo <= hi:
            raise ValueError(f"rate_range must satisfy 0 < lo <= hi, got {self.rate_range}")
        a, b = self.onset_range
        if not (0.0 <= a and 0.0 < b and a < self.duration - b):
            raise ValueError(f"onset_range {self.onset_range} leaves no onset time in a "
                             f"{self.duration:g} s episode")
        for name in ("told_delay", "told_scale"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not 0.0 <= lo <= hi:
                raise ValueError(f"{name} must satisfy 0 <= lo <= hi, got {getattr(self, name)}")
            object.__setattr__(self, name, (lo, hi))
        s0, s1 = self.step_interval
        if not 0.0 < s0 <= s1:
            raise ValueError(f"step_interval must satisfy 0 < lo <= hi, got {self.step_interval}")
        if len(self.noise_std) != 12 or any(not (v >= 0 and math.isfinite(v))
                                            for v in self.noise_std):
            raise ValueError("noise_std needs 12 non-negative finite values")
        object.__setattr__(self, "noise_std", tuple(float(v) for v in self.noise_std))
        if not (isinstance(self.actuator_noise_std, int | float)
                and math.isfinite(self.actuator_noise_std) and self.actuator_noise_std >= 0):
            raise ValueError(f"actuator_noise_std must be non-negative and finite, got "
                             f"{self.actuator_noise_std!r}")
        object.__setattr__(self, "actuator_noise_std", float(self.actuator_noise_std))
        try:
            resolved = check_readings(dict(self.law_readings), LAW_READINGS,
                                      LAWS[TRAINING_LAW].readings)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"law_readings of the training law {TRAINING_LAW}: {exc}") from None
        object.__setattr__(self, "law_readings", resolved)
        _ = self.every  # the sample period must be a multiple of the control period

    @classmethod
    def quick(cls, **changes: Any) -> DataSettings:
        """Three 10 s episodes (1500 samples: the points of
        :meth:`estimation.ekf_training.TrainingSettings.quick`), for tests and
        ``fdd train --quick``."""
        return replace(cls(episodes=3, duration=10.0), **changes)

    @property
    def every(self) -> int:
        """Control periods per sample."""
        ratio = self.sample_period * self.control_rate
        every = round(ratio)
        if every < 1 or abs(ratio - every) > 1e-9 * max(1.0, ratio):
            raise ValueError(f"sample_period {self.sample_period:g} s is not a multiple of the "
                             f"control period {1.0 / self.control_rate:g} s")
        return every

    @property
    def samples_per_episode(self) -> int:
        """Samples of a complete episode."""
        return round(self.duration * self.control_rate) // self.every

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    def digest(self) -> str:
        """SHA-256 of the settings (with the data format), the cache key."""
        text = json.dumps({"format": DATA_FORMAT, "version": _VERSION, **self.to_dict()},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class ImperfectInformation:
    """An imperfect diagnoser: what the active FTC of a training flight is told.

    The true health delayed by ``delay`` (zero-order hold, healthy before), its loss scaled by
    ``scale``, times the health of the ``spurious`` losses (fault strings of
    :func:`models.faults.parse_fault`) on motors without a fault, clipped to ``[floor, 1]``.
    A :class:`models.fault_information.HealthInformation`.
    """

    delay: float
    scale: float
    spurious: tuple[str, ...] = ()
    floor: float = 0.2

    def report(self, t: np.ndarray, health: np.ndarray) -> np.ndarray:
        """The told health, (N, m)."""
        delayed = PerfectInformation(self.delay).report(t, health)
        told = 1.0 - self.scale * (1.0 - delayed)
        if self.spurious:
            told = told * FaultSchedule.from_text(self.spurious, health.shape[1]).health(t)
        return np.clip(told, self.floor, 1.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "imperfect", "delay": self.delay, "scale": self.scale,
                "spurious": list(self.spurious), "floor": self.floor}


@dataclass(frozen=True)
class Episode:
    """One training flight: its attitude steps, faults and noise seed.

    Attributes
    ----------
    index
        Position in the data.
    pitch_steps, roll_steps
        ``(times, levels)`` of the pre-filtered steps (3-41), s and rad.
    faults
        Fault specifications in the text form of :func:`models.faults.parse_fault`.
    noise_seed
        Seed of the episode's sensor noise.
    told
        What the active FTC is told (:class:`ImperfectInformation`), or None for a flight
        without fault information.
    actuator_seed
        Seed of the episode's actuator noise (drawn from a generator of its own, so that the
        other draws do not depend on whether there is actuator noise).
    """

    index: int
    pitch_steps: tuple[tuple[float, ...], tuple[float, ...]]
    roll_steps: tuple[tuple[float, ...], tuple[float, ...]]
    faults: tuple[str, ...]
    noise_seed: int
    told: ImperfectInformation | None = None
    actuator_seed: int = 0

    def reference(self) -> Reference:
        """Pitch and roll commands; height, position and yaw held at 0."""
        return Reference(theta=PrefilteredSteps(*self.pitch_steps),
                         phi=PrefilteredSteps(*self.roll_steps))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"index": self.index, "faults": list(self.faults),
                "pitch_steps": [list(v) for v in self.pitch_steps],
                "roll_steps": [list(v) for v in self.roll_steps],
                "noise_seed": self.noise_seed, "actuator_seed": self.actuator_seed,
                "told": None if self.told is None else self.told.to_dict()}


def _steps(rng: np.random.Generator, settings: DataSettings) -> tuple[tuple[float, ...], ...]:
    times, levels = [], []
    t = float(rng.uniform(0.5, settings.step_interval[1]))
    amplitude = math.radians(settings.amplitude_deg)
    while t < settings.duration - 1.0:
        times.append(round(t, 3))
        # Half of the steps go back to level flight, as the thesis' sequences do.
        level = 0.0 if rng.random() < 0.5 else float(rng.uniform(-amplitude, amplitude))
        levels.append(level)
        t += float(rng.uniform(*settings.step_interval))
    return tuple(times), tuple(levels)


def _fault(rng: np.random.Generator, motor: int, settings: DataSettings) -> str:
    loss = float(rng.uniform(0.0, settings.max_loss))
    start = float(rng.uniform(settings.onset_range[0], settings.duration - settings.onset_range[1]))
    end = None
    if rng.random() < settings.recovery_share:
        end = round(float(rng.uniform(start + 1.0, settings.duration - 0.5)), 3)
        if end <= start + 0.5:
            end = None
    incipient = rng.random() < settings.incipient_share
    lo, hi = settings.rate_range
    rate = float(math.exp(rng.uniform(math.log(lo), math.log(hi)))) if incipient else None
    fault = LossOfEffectiveness(motor=motor, loss=round(loss, 4), start=round(start, 3),
                                end=end, profile="incipient" if incipient else "abrupt",
                                rate=None if rate is None else round(rate, 4))
    return format_fault(fault)


def _told(rng: np.random.Generator, settings: DataSettings,
          faulty: list[int]) -> ImperfectInformation:
    delay = round(float(rng.uniform(*settings.told_delay)), 3)
    scale = round(float(rng.uniform(*settings.told_scale)), 3)
    spurious: tuple[str, ...] = ()
    healthy = [m for m in range(1, 5) if m not in faulty]
    if healthy and rng.random() < settings.spurious_share:
        motor = int(rng.choice(healthy))
        start = round(float(rng.uniform(1.0, settings.duration - 2.0)), 3)
        end = round(min(start + float(rng.uniform(1.0, 4.0)), settings.duration), 3)
        spurious = (format_fault(LossOfEffectiveness(
            motor=motor, loss=round(float(rng.uniform(0.05, 0.4)), 4), start=start,
            end=end if end > start else None)),)
    return ImperfectInformation(delay=delay, scale=scale, spurious=spurious)


def plan_episodes(settings: DataSettings) -> tuple[Episode, ...]:
    """Draw every episode from ``numpy.random.default_rng(settings.seed)``, in order (the
    actuator-noise seeds from ``numpy.random.default_rng([settings.seed, 1])``)."""
    rng = np.random.default_rng(settings.seed)
    actuator_rng = np.random.default_rng([settings.seed, 1])
    episodes = []
    for index in range(settings.episodes):
        pitch = _steps(rng, settings)
        roll = _steps(rng, settings)
        count = int(rng.choice(3, p=settings.fault_counts))
        motors = sorted(int(m) + 1 for m in rng.choice(4, size=count, replace=False))
        faults = tuple(_fault(rng, motor, settings) for motor in motors)
        noise_seed = int(rng.integers(2 ** 31))
        told = None
        if rng.random() < settings.told_share:
            told = _told(rng, settings, motors)
        episodes.append(Episode(index=index, pitch_steps=pitch, roll_steps=roll, faults=faults,
                                noise_seed=noise_seed, told=told,
                                actuator_seed=int(actuator_rng.integers(2 ** 31))))
    return tuple(episodes)


def measured_states(result: SimulationResult, noise: MeasurementNoise | None) -> np.ndarray:
    """(N, 12) what the control system measured: the stored states plus the run's noise
    (regenerated from its seed, exactly as the simulator drew it)."""
    states = result.state[:, :12]
    if noise is None:
        return states.copy()
    # The generator fills row after row, so the first rows of the run's draw are these.
    return states + noise.sample(states.shape[0])


def previous_commands(result: SimulationResult) -> np.ndarray:
    """(N, m) the ``u_prev`` of each control period: the lagged command at t0, then the
    previous period's command (as the simulator passes it)."""
    return np.vstack([result.state[:1, 12:], result.command[:-1]])


def episode_samples(result: SimulationResult, noise: MeasurementNoise | None, every: int,
                    architecture: RNNArchitecture | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bank's inputs and targets of one flight, sampled every ``every`` periods.

    Returns
    -------
    inputs, targets, times
        ``(K, m, 2)`` (:func:`estimation.rnn_estimator.bank_inputs` of the period means of
        the previous command and of the roll and pitch tracking errors), ``(K, m)`` (the true
        health at the last period of each sample) and ``(K,)`` (that period's time).
    """
    arch = architecture if architecture is not None else RNNArchitecture()
    measured = measured_states(result, noise)
    errors = np.column_stack([measured[:, 6] - result.reference[:, 3, 0],
                              measured[:, 7] - result.reference[:, 4, 0]])
    u_mean = period_means(previous_commands(result), every)
    e_mean = period_means(errors, every)
    last = np.arange(u_mean.shape[0]) * every + every - 1
    inputs = bank_inputs(arch, u_mean, e_mean[:, 0], e_mean[:, 1])
    return inputs, result.health[last], result.t[last]


def _fly(episode: Episode, settings: DataSettings, controllers: tuple[CasadiController, ...],
         vehicle: Any) -> tuple[SimulationResult, MeasurementNoise]:
    noise = MeasurementNoise(std=settings.noise_std, seed=episode.noise_seed)
    passive, active = controllers
    told = episode.told
    result = simulate(vehicle, FlightControlSystem(passive if told is None else active),
                      SimulationConfig(duration=settings.duration,
                                       control_rate=settings.control_rate),
                      reference=episode.reference(),
                      faults=FaultSchedule.from_text(episode.faults, vehicle.n_motors),
                      information=NoInformation() if told is None else told, noise=noise,
                      loss=_LOSS, metadata={"episode": episode.index},
                      actuator_noise=ActuatorNoise(std=settings.actuator_noise_std,
                                                   seed=episode.actuator_seed)
                      if settings.actuator_noise_std > 0 else None)
    return result, noise


def generate_training_data(settings: DataSettings | None = None, *, progress: bool = True
                           ) -> tuple[TrainingData, dict[str, Any]]:
    """Fly every episode and form the training data.

    Returns
    -------
    data, info
        ``estimation.ekf_training.TrainingData`` (episode starts where each flight begins)
        and a JSON-able description (settings, their digest, every episode's faults and
        samples, which were lost and when), for ``model.json``'s ``data``.
    """
    from estimation.ekf_training import TrainingData

    settings = settings if settings is not None else DataSettings()
    vehicle = PLANT.build()
    law = LAWS[TRAINING_LAW].build(vehicle, readings=settings.law_readings)
    controllers = (CasadiController(law, 1.0 / settings.control_rate),
                   Ch5Controller(law, 1.0 / settings.control_rate))
    every = settings.every
    chunks, targets, starts, described = [], [], [], []
    total = 0
    for episode in tqdm(plan_episodes(settings), desc="training flights", unit="flight",
                        disable=not progress):
        result, noise = _fly(episode, settings, controllers, vehicle)
        inputs, target, times = episode_samples(result, noise, every)
        lost_at = None if result.metadata.get("completed", True) \
            else float(result.metadata["lost_control_at"])
        if lost_at is not None:
            keep = times < lost_at - LOSS_MARGIN
            inputs, target = inputs[keep], target[keep]
        described.append({**episode.to_dict(), "samples": len(target),
                          "lost_control_at": lost_at})
        if len(target) == 0:
            continue
        starts.append(total)
        chunks.append(inputs)
        targets.append(target)
        total += len(target)
    if not chunks:
        raise ValueError("every training flight was lost before its first sample")
    data = TrainingData(np.concatenate(chunks), np.concatenate(targets),
                        np.asarray(starts, dtype=int))
    info = {"seed": int(settings.seed), "settings": settings.to_dict(),
            "digest": settings.digest(), "samples": int(total),
            "sample_period": settings.sample_period, "plant": {
                "kind": PLANT.kind, "calibration": PLANT.calibration,
                "bandwidth": vehicle.actuators.bandwidth},
            "controller": f"{TRAINING_LAW}: without fault information, or the active FTC "
                          "(5-20) told an imperfect health", "law_readings":
                dict(settings.law_readings), "episodes": described,
            "lost": int(sum(e["lost_control_at"] is not None for e in described))}
    return data, info


def _cache_paths(settings: DataSettings, cache_dir: Path | None) -> tuple[Path, Path]:
    base = Path(cache_dir) if cache_dir is not None else default_cache_dir() / "fdd-data"
    stem = f"fdd_data_{settings.digest()[:24]}"
    return base / f"{stem}.npz", base / f"{stem}.json"


def load_or_generate(settings: DataSettings | None = None, *, cache_dir: Path | None = None,
                     progress: bool = True) -> tuple[TrainingData, dict[str, Any], bool]:
    """The training data of ``settings``: from the cache if it holds them, else flown (and
    cached, atomically: the arrays first, then the JSON that describes them).

    Returns
    -------
    data, info, reused
        The data, their description, and whether they came from the cache.
    """
    from estimation.ekf_training import TrainingData

    settings = settings if settings is not None else DataSettings()
    npz_path, json_path = _cache_paths(settings, cache_dir)
    if npz_path.is_file() and json_path.is_file():
        try:
            info = json.loads(json_path.read_text())
            payload = npz_path.read_bytes()
            if info.get("digest") == settings.digest() and \
                    info.get("arrays_sha256") == hashlib.sha256(payload).hexdigest():
                with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
                    data = TrainingData(npz["inputs"], npz["targets"], npz["episode_starts"])
                info.pop("arrays_sha256", None)
                return data, info, True
        except (OSError, ValueError, KeyError, json.JSONDecodeError):
            pass  # a damaged cache entry is regenerated below
    data, info = generate_training_data(settings, progress=progress)
    buffer = io.BytesIO()
    np.savez(buffer, inputs=data.inputs, targets=data.targets,
             episode_starts=data.episode_starts)
    payload = buffer.getvalue()
    atomic_write_bytes(npz_path, payload)
    atomic_write_text(json_path, json.dumps(
        {**info, "format": DATA_FORMAT, "version": _VERSION,
         "arrays_sha256": hashlib.sha256(payload).hexdigest()}, indent=2) + "\n")
    return data, info, False



def settings_for(seed: int, quick: bool = False,
                 data_changes: Mapping[str, Any] | None = None,
                 training_changes: Mapping[str, Any] | None = None
                 ) -> tuple[DataSettings, TrainingSettings]:
    """The ``(DataSettings, TrainingSettings)`` of ``seed`` (the thesis', or the quick ones),
    with the fields of ``data_changes`` and ``training_changes`` replaced.

    Raises
    ------
    ValueError
        If the changed settings are inconsistent.
    """
    from estimation.ekf_training import TrainingSettings

    data = DataSettings.quick(seed=seed) if quick else DataSettings(seed=seed)
    training = TrainingSettings.quick(seed=seed) if quick else TrainingSettings(seed=seed)
    try:
        return (replace(data, **dict(data_changes or {})),
                replace(training, **dict(training_changes or {})))
    except TypeError as exc:  # an unknown field
        raise ValueError(str(exc)) from None


def trained_model(data_settings: DataSettings, training: TrainingSettings, out: Path, *,
                  data_cache: Path | None = None, progress: bool = True
                  ) -> tuple[list[Path], dict[str, Any]]:
    """Fly (or reuse) the data of ``data_settings``, train a bank with ``training`` and save
    it to ``out`` (``weights.npz``, ``model.json``, atomically).

    Returns
    -------
    written, summary
        The files, and what was done (samples, flights, lost, whether the data were reused,
        seconds flying and training, the final training RMSE per network).
    """
    import time

    from estimation.ekf_training import train_bank
    from estimation.fdd_model import save_model

    start = time.perf_counter()
    data, info, reused = load_or_generate(data_settings, cache_dir=data_cache,
                                          progress=progress)
    flown = time.perf_counter() - start
    bank, report = train_bank(data, training, progress=progress)
    written = save_model(bank, report, training, out, data_info=info)
    return written, {"samples": data.n_samples, "flights": len(info["episodes"]),
                     "lost": info["lost"], "reused": reused, "flight_seconds": flown,
                     "training_seconds": report.seconds, "networks":
                     training.architecture.n_networks, "points": report.points,
                     "epochs": report.epochs, "rmse": list(report.rmse)}


def model_cache_dir(data_settings: DataSettings, training: TrainingSettings,
                    cache_dir: Path | None = None) -> Path:
    """Where :func:`cached_model` keeps the bank of these settings: under
    ``<cache>/fdd-models/`` by the hash of both settings."""
    base = Path(cache_dir) if cache_dir is not None else default_cache_dir() / "fdd-models"
    text = json.dumps({"data": data_settings.digest(), "training": training.to_dict()},
                      sort_keys=True)
    return base / f"fdd_model_{hashlib.sha256(text.encode()).hexdigest()[:24]}"


def cached_model(data_settings: DataSettings, training: TrainingSettings, *,
                 cache_dir: Path | None = None, progress: bool = True) -> tuple[Path, bool]:
    """The directory of a bank trained with these settings: from the cache if a complete
    model is there, else trained now (:func:`trained_model`) and cached.

    Returns
    -------
    model_dir, reused
    """
    from estimation.fdd_model import load_model

    where = model_cache_dir(data_settings, training, cache_dir)
    if (where / "model.json").is_file():
        try:
            load_model(where)
            return where, True
        except ValueError:
            pass  # a damaged entry is trained again below
    trained_model(data_settings, training, where, progress=progress)
    return where, False


def replay_estimator(estimator: Any, result: SimulationResult,
                     noise: MeasurementNoise | None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Run ``estimator`` over a recorded flight, exactly as it would have run in the loop
    without acting on it: per control period the measurement (:func:`measured_states`), the
    reference and the previous command (:func:`previous_commands`).

    Returns
    -------
    estimate, diagnostics
        ``(N, m)`` estimates and the estimator's diagnostics stacked over the periods.
    """
    measured = measured_states(result, noise)
    u_prev = previous_commands(result)
    n, m = result.command.shape
    estimator.reset(float(result.t[0]), measured[0], result.reference[0], m)
    estimate = np.empty((n, m))
    logged: dict[str, list[np.ndarray]] = {}
    for k in range(n):
        l_hat, diagnostics = estimator.step(float(result.t[k]), measured[k],
                                            result.reference[k], u_prev[k])
        estimate[k] = l_hat
        for key, value in diagnostics.items():
            logged.setdefault(key, []).append(np.asarray(value, dtype=float))
    return estimate, {key: np.stack(values) for key, values in logged.items()
                      if len(values) == n}
