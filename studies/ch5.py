"""Chapter 5 studies: fault estimation by the bank of RNNs and by a model-based Kalman filter,
and the active FTC that uses the estimates, on the Qball-X4 (8 N motors, 15 rad/s).

- ``ch5-estimation`` (Sections 5.4.4 and 5.5.2, Tables 5.2 and 5.3): the adaptive SMC of
  Chapter 5 (``ASMC5``, without fault information) flies each fault scenario once; every
  estimator of :data:`ESTIMATORS` watches the same flight (replayed period by period,
  :func:`studies.fdd_data.replay_estimator`): the RNN bank (the shipped model,
  ``estimation/data/fdd_default``, sampled every 20 ms) and two augmented-state Kalman filters
  (:mod:`estimation.kalman_estimator`, beyond the thesis): the oracle (the plant's own model,
  the exact noise) and the fair one (a model whose mass and inertia are 10 % off, a guessed
  actuator noise). Estimation error after settling, settling time, detection delay and false
  alarms on the healthy motors (:func:`estimation.metrics.estimation_metrics`); a scenario
  beyond the tables flies the abrupt fault with the mass and inertia 10 % above the nominal
  values the controller is designed with (Section 5.1's argument against model-based
  estimation).
- ``ch5-active-ftc`` (Section 5.5.2 in simulation): the same faults, the conventional SMC
  (5-10) and the adaptive SMC (5-11) without fault estimation against the active FTC (5-20)
  fed by the RNN bank, by either Kalman filter, and by the true health (perfect information,
  the upper bound); tracking RMSE after the fault and the largest motor command. Table 5.3's
  faults (a 20 % loss on actuator #1 at 5 s growing to 35 % at 15 s, abruptly or after an
  incipient start) are the faults of the thesis' claims on the active FTC (Figs. 5.10, 5.12).

Both studies take the readings of their laws (``boundary_layer``, ``psi_adaptation``) and
``actuator_noise`` (Section 5.4.1: "noises are added to actuators"; on by default), recorded in
every ``run.json`` and in the header of ``metrics.md``.

Table 5.2 prints the time period of scenario 3 garbled ("5, 20" and "3-20"); the text says the
two faults occur "at the same time": both are flown over 5 to 20 s. The incipient evolution
rate of (5-26) is not given: ``alpha`` = :data:`INCIPIENT_RATE`. The reference is not given
for the simulations either: the pitch steps of (3-41) shifted by 2 s (steps at 7, 12, 17,
22 s), so that neither fault onset nor recovery coincides with a step (Table 5.3's change at
15 s falls between two of them too). Every choice is in ``docs/theory.md`` ("Chapter 5:
controller, Kalman baseline, data and studies").
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from codegen.files import atomic_write_text
from codegen.provenance import package_versions
from controllers.base import CasadiController
from controllers.ch5_smc import Ch5Controller
from controllers.registry import LAWS, get_law
from estimation.fdd_model import DEFAULT_MODEL
from estimation.kalman_estimator import KalmanEstimator, KalmanSettings
from estimation.metrics import EstimationCriteria, estimation_metrics
from estimation.sampled import SampledEstimator
from models.disturbances import ParametricUncertainty
from models.fault_information import NoInformation, PerfectInformation
from models.faults import format_fault, staged_loss
from models.references import Reference, pitch_prefilter_steps
from models.sensors import ActuatorNoise, MeasurementNoise
from simulation.flight import SimulationConfig
from simulation.flight_control import ESTIMATE_SIGNAL, FlightControlSystem
from simulation.fused import prepare_fused
from simulation.loss import LossCriteria
from simulation.results import SimulationResult
from simulation.simulator import simulate

from .claims import (
    PITCH_RMSE_AFTER_FAULT,
    Above,
    Below,
    Claim,
    Completed,
    Lower,
    MetricsTable,
    Quantity,
    Row,
)
from .execution import Executor, side_by_side
from .fdd_data import (
    NOISE_STD,
    PLANT,
    TRAINING_LAW,
    DataSettings,
    cached_model,
    replay_estimator,
    settings_for,
)
from .figures import plot_health_estimates, plot_motor_commands, plot_tracking
from .metrics import UNITS, loss_columns, rmse, run_metrics
from .output import write_table
from .readings import ACTUATOR_NOISE_STD
from .runner import compile_loops, readings_line
from .scenario import Scenario
from .study import Study

__all__ = [
    "ACTIVE_DESIGNS",
    "CH5_ACTIVE_FTC",
    "CH5_ESTIMATION",
    "CH5_STUDIES",
    "CRITERIA",
    "ESTIMATORS",
    "ESTIMATOR_NAMES",
    "FAIR_COMMAND_NOISE",
    "FAIR_MODEL_ERROR",
    "FAULT_END",
    "FAULT_START",
    "INCIPIENT_RATE",
    "RNN_SMOOTHING",
    "RNN_WARMUP",
    "SCENARIOS",
    "TABLE_5_2",
    "TABLE_5_3",
    "Ch5Design",
    "actuator_noise_std",
    "ch5_reference",
    "estimation_row_values",
    "fly",
    "kalman_estimator",
    "load_rnn",
    "make_estimator",
    "plant_uncertain",
    "rnn_estimator",
    "rnn_for_readings",
    "scenario_actuator_noise",
    "scenario_noise",
    "training_conditions",
]

#: Table 5.2: the faults act from 5 s to 20 s (recovered at 20 s).
FAULT_START, FAULT_END = 5.0, 20.0
#: ``alpha`` of (5-26) for the incipient faults, 1/s (not given): 95 % of the loss after 10 s.
INCIPIENT_RATE = 0.3
#: Estimator samples after a reset whose estimates are not believed (0.1 s at 20 ms): the
#: bank starts from a zero context (``estimation.sampled.SampledEstimator``).
RNN_WARMUP = 5
#: Time constant of the filter on the bank's estimate before the active FTC is told it, s
#: (``estimation.sampled.SampledEstimator``). Without it the bank and the reconfiguration
#: form a fast loop (the bank reads ``u_j``, which (5-20) divides by the estimate) that
#: oscillates between motors 1 and 2 (``docs/theory.md``).
RNN_SMOOTHING = 0.3
#: How the estimates are judged (:class:`estimation.metrics.EstimationCriteria`).
CRITERIA = EstimationCriteria()
#: The fair Kalman filter's model error: the plant's mass and inertia over its model's (the
#: model is the nominal one when the plant is 10 % heavier, Section 4.6's level).
FAIR_MODEL_ERROR = 1.1
#: The actuator noise the fair Kalman filter assumes, std per 1 kHz period (a design guess:
#: the ESC's command resolution and supply ripple of about 2 % of the range; the noise the
#: ``actuator_noise=thesis`` reading flies is 0.05, and none under ``none``).
FAIR_COMMAND_NOISE = 0.02
#: The estimators by name.
ESTIMATORS: Mapping[str, str] = MappingProxyType({
    "rnn": "RNN bank of Section 5.3.2 (the shipped model, sampled every 20 ms)",
    "kalman-oracle": "augmented-state Kalman filter on the plant's own CasADi model (its mass "
                     "and inertia), told the exact sensor and actuator noise, every state at "
                     "1 kHz (beyond the thesis: an upper bound for a model-based estimator)",
    "kalman-fair": "the same filter designed on a model whose mass and inertia are 10 % below "
                   "the plant's (the nominal model, the plant +10 %), assuming an actuator "
                   f"noise of std {FAIR_COMMAND_NOISE:g} (a design guess) (beyond the thesis)",
})
EstimatorKind = Literal["rnn", "kalman-oracle", "kalman-fair"]
#: Each estimator's name in the tables, figures and claims.
ESTIMATOR_NAMES: Mapping[str, str] = MappingProxyType({
    "rnn": "RNN", "kalman-oracle": "KF-oracle", "kalman-fair": "KF-fair"})


def ch5_reference() -> Reference:
    """Pitch steps of (3-41), +5, 0, -5, 0 degrees at 7, 12, 17, 22 s (the thesis' sequence
    shifted by 2 s, so that the 5 s onsets and 20 s recoveries of Table 5.2 fall between
    steps); height, roll and yaw held at 0."""
    return Reference(theta=pitch_prefilter_steps(offset=2.0))


#: Table 5.3: a 20 % loss on actuator #1 from 5 s, 35 % from 15 s, to 30 s ("5-15 & 15-30").
T53_START, T53_CHANGE, T53_END = 5.0, 15.0, 30.0

_ABRUPT25 = f"loe:motor=1,loss=0.25,start={FAULT_START:g},end={FAULT_END:g}"
_INCIPIENT25 = (f"loe:motor=1,loss=0.25,start={FAULT_START:g},end={FAULT_END:g},"
                f"profile=incipient,rate={INCIPIENT_RATE:g}")
_MULTIPLE = (f"loe:motor=1,loss=0.3,start={FAULT_START:g},end={FAULT_END:g}",
             f"loe:motor=2,loss=0.4,start={FAULT_START:g},end={FAULT_END:g},"
             f"profile=incipient,rate={INCIPIENT_RATE:g}")

#: Beyond Table 5.2: the true mass and inertia 10 % above the nominal ones (Section 4.6's
#: level), which the controller, the Kalman filter's model and the RNN's training data assume.
UNCERTAINTY = ParametricUncertainty(mass_scale=1.1, inertia_scale=(1.1, 1.1, 1.1))

_BASE = Scenario(
    "base", PLANT, ch5_reference, information=NoInformation(), duration=30.0,
    quick_duration=10.0, fault_time=FAULT_START, recovery_band=math.radians(0.5),
    channels=("theta", "phi"), motors=(1, 2), loss=LossCriteria(ground=-1.0))

_T53_ABRUPT = tuple(format_fault(f) for f in staged_loss(
    1, [(T53_START, 0.2), (T53_CHANGE, 0.35)], end=T53_END))
_T53_INCIPIENT = tuple(format_fault(f) for f in staged_loss(
    1, [(T53_START, 0.2, "incipient", INCIPIENT_RATE), (T53_CHANGE, 0.35)], end=T53_END))

#: The scenarios of both studies: Table 5.2, the model-uncertainty variant and Table 5.3.
#: Table 5.3's quick runs last 17 s, so that they see the change at 15 s.
SCENARIOS: Mapping[str, Scenario] = MappingProxyType({s.name: s for s in (
    _BASE.variant("abrupt25", faults=(_ABRUPT25,),
                  description="scenario 1: abrupt 25 % loss on actuator #1, 5-20 s"),
    _BASE.variant("incipient25", faults=(_INCIPIENT25,),
                  description=f"scenario 2: incipient 25 % loss on actuator #1 (alpha "
                              f"{INCIPIENT_RATE:g} 1/s), 5-20 s"),
    _BASE.variant("multiple", faults=_MULTIPLE,
                  description="scenario 3: abrupt 30 % on #1 and incipient 40 % on #2, 5-20 s"),
    _BASE.variant("abrupt25-uncertain", faults=(_ABRUPT25,), uncertainty=UNCERTAINTY,
                  description="scenario 1 with mass and inertia +10 % (beyond the thesis)"),
    _BASE.variant("abrupt20-35", faults=_T53_ABRUPT, quick_duration=17.0,
                  description="Table 5.3 scenario 1, multiple abrupt faults: 20 % loss on "
                              "actuator #1 at 5 s, 35 % from 15 s, to 30 s"),
    _BASE.variant("incipient20-abrupt35", faults=_T53_INCIPIENT, quick_duration=17.0,
                  description=f"Table 5.3 scenario 2, incipient and abrupt faults: incipient "
                              f"towards 20 % on actuator #1 from 5 s (alpha "
                              f"{INCIPIENT_RATE:g} 1/s), abruptly 35 % from 15 s, to 30 s"),
)})
#: The scenarios of Table 5.2 (simulation, Section 5.4.4) and of Table 5.3 (Section 5.5.2).
TABLE_5_2 = ("abrupt25", "incipient25", "multiple")
TABLE_5_3 = ("abrupt20-35", "incipient20-abrupt35")
#: Noise seed of each scenario's flights (different from the training data's).
_NOISE_SEEDS: Mapping[str, int] = MappingProxyType(
    {name: 5001 + i for i, name in enumerate(SCENARIOS)})
#: Actuator-noise seed of each scenario's flights.
_ACTUATOR_SEEDS: Mapping[str, int] = MappingProxyType(
    {name: 6001 + i for i, name in enumerate(SCENARIOS)})


# --------------------------------------------------------------------------------------------
# estimators
# --------------------------------------------------------------------------------------------


def load_rnn(model_dir: str | Path | None = None) -> tuple[Any, dict[str, Any]]:
    """The RNN bank of ``model_dir`` (the shipped model if None) and its ``model.json``.

    Raises
    ------
    ValueError
        ``model <dir>: ...`` for a missing, truncated or other-architecture model, or one
        without the sample period of its training data.
    """
    from estimation.fdd_model import load_model

    where = Path(model_dir) if model_dir is not None else DEFAULT_MODEL
    bank, meta = load_model(where)
    meta = {**meta, "model_dir": str(where)}
    period = meta.get("data", {}).get("sample_period")
    if not (isinstance(period, int | float) and math.isfinite(period) and period > 0):
        raise ValueError(f"model {where}: model.json gives no sample period of its training "
                         "data (data.sample_period)")
    return bank, meta


def rnn_estimator(bank: Any, meta: Mapping[str, Any], control_rate: float,
                  vehicle: Any = None) -> SampledEstimator:
    """The bank as an estimator, sampled at its training data's period (held in between),
    with :data:`RNN_WARMUP` warm-up samples and the :data:`RNN_SMOOTHING` filter."""
    from estimation.rnn_estimator import RNNEstimator

    period = float(meta["data"]["sample_period"])
    every = round(period * control_rate)
    if every < 1 or abs(every - period * control_rate) > 1e-6:
        raise ValueError(f"the model's sample period {period:g} s is not a multiple of the "
                         f"control period {1.0 / control_rate:g} s")
    return SampledEstimator(RNNEstimator(bank, vehicle=vehicle), every, warmup=RNN_WARMUP,
                            smoothing=RNN_SMOOTHING)


def plant_uncertain(scenario: Scenario, vehicle: Any) -> np.ndarray:
    """The ``[m, I_xx, I_yy, I_zz]`` the plant of ``scenario`` flies with at its start (the
    nominal ones scaled by the scenario's uncertainty)."""
    schedule = scenario.parameter_schedule(vehicle)
    if schedule is None:
        return np.asarray(vehicle.nominal_uncertain, dtype=float).copy()
    return schedule.sample(np.zeros(1))[0]


def kalman_estimator(vehicle: Any, kind: Literal["oracle", "fair"] = "oracle", *,
                     plant: Sequence[float] | None = None,
                     actuator_noise: float = 0.0) -> KalmanEstimator:
    """The augmented-state Kalman filter of ``vehicle``, told the sensor noise level.

    Parameters
    ----------
    vehicle
        The vehicle model (its equations, motors and drag).
    kind
        ``"oracle"``: the model's mass and inertia are the plant's (``plant``) and it is told
        the actuator noise the plant has (``actuator_noise``). ``"fair"``: the model's mass
        and inertia are the plant's divided by :data:`FAIR_MODEL_ERROR` (a model 10 % off:
        the nominal model when the plant is 10 % heavier) and it assumes the actuator noise
        :data:`FAIR_COMMAND_NOISE` whatever the plant has.
    plant
        The plant's ``[m, I_xx, I_yy, I_zz]`` (:func:`plant_uncertain`; the nominal ones if
        None).
    actuator_noise
        Std of the plant's actuator noise (:func:`actuator_noise_std`), told to the oracle.
    """
    theta = (np.asarray(vehicle.nominal_uncertain, dtype=float) if plant is None
             else np.asarray(plant, dtype=float))
    if kind == "oracle":
        return KalmanEstimator(vehicle, KalmanSettings(measurement_std=NOISE_STD,
                                                       command_noise_std=actuator_noise),
                               model_uncertain=theta)
    if kind == "fair":
        return KalmanEstimator(vehicle, KalmanSettings(measurement_std=NOISE_STD,
                                                       command_noise_std=FAIR_COMMAND_NOISE),
                               model_uncertain=theta / FAIR_MODEL_ERROR)
    raise ValueError(f"unknown Kalman filter {kind!r}; known: oracle, fair")


def make_estimator(kind: EstimatorKind, vehicle: Any, control_rate: float,
                   rnn: tuple[Any, Mapping[str, Any]] | None = None, *,
                   scenario: Scenario | None = None, actuator_noise: float = 0.0) -> Any:
    """The estimator called ``kind`` (a key of :data:`ESTIMATORS`).

    ``"rnn"`` needs the loaded ``(bank, meta)``; the Kalman filters take the plant of
    ``scenario`` (:func:`plant_uncertain`; nominal if None) and the plant's actuator noise std
    (:func:`kalman_estimator`).
    """
    if kind in ("kalman-oracle", "kalman-fair"):
        plant = None if scenario is None else plant_uncertain(scenario, vehicle)
        return kalman_estimator(vehicle, "oracle" if kind == "kalman-oracle" else "fair",
                                plant=plant, actuator_noise=actuator_noise)
    if kind == "rnn":
        if rnn is None:
            raise ValueError("the RNN estimator needs a model")
        return rnn_estimator(*rnn, control_rate, vehicle)
    raise ValueError(f"unknown estimator {kind!r}; known: {', '.join(ESTIMATORS)}")


# --------------------------------------------------------------------------------------------
# designs and flights
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ch5Design:
    """A Chapter 5 design: a law and where its health information comes from.

    Parameters
    ----------
    name
        The name in tables, figures and claims.
    law
        ``"CSMC5"`` (conventional, (5-10)) or ``"ASMC5"`` (adaptive, (5-11)).
    source
        ``None``: not told anything (no fault estimation); a key of :data:`ESTIMATORS`: told
        the estimate of that estimator (the active FTC (5-20)); ``"perfect"``: told the true
        health (the upper bound).
    """

    name: str
    law: str
    source: Literal["rnn", "kalman-oracle", "kalman-fair", "perfect"] | None = None

    @property
    def active(self) -> bool:
        """Whether the law is told the health (the active FTC)."""
        return self.source is not None


#: The designs of ``ch5-active-ftc``, in table order.
ACTIVE_DESIGNS: tuple[Ch5Design, ...] = (
    Ch5Design("SMC", "CSMC5"),
    Ch5Design("ASMC", "ASMC5"),
    Ch5Design("AFTC-RNN", "ASMC5", "rnn"),
    Ch5Design("AFTC-KF-oracle", "ASMC5", "kalman-oracle"),
    Ch5Design("AFTC-KF-fair", "ASMC5", "kalman-fair"),
    Ch5Design("AFTC-perfect", "ASMC5", "perfect"),
)
#: The flight the estimators watch in ``ch5-estimation``.
_WATCHED = Ch5Design("ASMC", "ASMC5")


def scenario_noise(scenario: Scenario) -> MeasurementNoise:
    """The sensor noise of a Chapter 5 flight of ``scenario`` (:data:`studies.fdd_data.NOISE_STD`,
    a seed of its own per scenario)."""
    return MeasurementNoise(std=NOISE_STD, seed=_NOISE_SEEDS.get(scenario.name, 5000))


def actuator_noise_std(readings: Mapping[str, str] | None) -> float:
    """The actuator noise std of the ``actuator_noise`` reading (its default, ``thesis``,
    if ``readings`` do not give it): :data:`studies.readings.ACTUATOR_NOISE_STD` or 0."""
    from .readings import ACTUATOR_NOISE

    value = ACTUATOR_NOISE.check(dict(readings or {}).get(ACTUATOR_NOISE.key,
                                                          ACTUATOR_NOISE.default))
    return ACTUATOR_NOISE_STD if value == "thesis" else 0.0


def scenario_actuator_noise(scenario: Scenario, readings: Mapping[str, str] | None
                            ) -> ActuatorNoise | None:
    """The actuator noise of a Chapter 5 flight of ``scenario`` under ``readings``
    (:func:`actuator_noise_std`, a seed of its own per scenario), None without any."""
    std = actuator_noise_std(readings)
    if std == 0.0:
        return None
    return ActuatorNoise(std=std, seed=_ACTUATOR_SEEDS.get(scenario.name, 6000))


def _flight_system(scenario: Scenario, design: Ch5Design, *, quick: bool, control_rate: float,
                   rnn: tuple[Any, Mapping[str, Any]] | None, duration: float | None,
                   readings: Mapping[str, str] | None
                   ) -> tuple[Any, FlightControlSystem, SimulationConfig]:
    """The vehicle, control system and configuration :func:`fly` flies."""
    vehicle = scenario.vehicle.build()
    dt = 1.0 / control_rate
    readings = dict(readings or {})
    law = get_law(design.law).build(vehicle, readings=readings)
    controller = Ch5Controller(law, dt) if design.active else CasadiController(law, dt)
    estimator = None
    if design.source in ESTIMATORS:
        estimator = make_estimator(design.source, vehicle, control_rate, rnn, scenario=scenario,
                                   actuator_noise=actuator_noise_std(readings))
    length = duration if duration is not None else scenario.duration_for(quick)
    return (vehicle, FlightControlSystem(controller, estimator=estimator),
            SimulationConfig(duration=length, control_rate=control_rate))


def prepare_filters(name: str, estimators: Iterable[Any]) -> None:
    """Compile the stepwise cycles of the Kalman filters among ``estimators`` side by side
    (:func:`studies.execution.side_by_side`), each distinct cycle once
    (:meth:`~estimation.kalman_estimator.KalmanEstimator.form_key`: one per vehicle), before
    the replays of ``ch5-estimation`` step them (a cold cache compiled them one after
    another)."""
    filters: dict[str, KalmanEstimator] = {}
    for estimator in estimators:
        if isinstance(estimator, KalmanEstimator):
            filters.setdefault(estimator.form_key(), estimator)
    side_by_side([filter_.prepare for filter_ in filters.values()],
                 desc=f"{name}: Kalman filters", unit="filter")


def compile_active_loops(study: Study, jobs: Sequence[tuple[Scenario, Ch5Design]], *,
                         quick: bool, rnn: tuple[Any, Mapping[str, Any]] | None,
                         readings: Mapping[str, str]) -> None:
    """Compile the fused loops of ``jobs`` side by side before they fly
    (:func:`studies.runner.compile_loops`), each once: a loop is told apart by the vehicle,
    the design, the rates and what its estimator's code depends on (a Kalman filter's
    :meth:`~estimation.kalman_estimator.KalmanEstimator.form_key`: its model and noise are in
    its state, so the oracle told each scenario's plant and the fair filter share one loop;
    another estimator's description)."""
    systems = {}
    for scenario, design in jobs:
        vehicle, system, config = _flight_system(scenario, design, quick=quick,
                                                 control_rate=study.control_rate, rnn=rnn,
                                                 duration=None, readings=readings)
        estimator = system.estimator
        # Not the duration: the loop is the same code however long it flies.
        code = (None if estimator is None else estimator.form_key()
                if isinstance(estimator, KalmanEstimator) else estimator.describe())
        key = json.dumps([scenario.describe()["vehicle"], design.name, config.control_rate,
                          config.substeps, code], sort_keys=True, default=str)
        systems.setdefault(key, (vehicle, system, config))
    compile_loops({key: (lambda parts=parts: prepare_fused(*parts))
                   for key, parts in systems.items()}, name=study.name)


def fly(scenario: Scenario, design: Ch5Design, *, quick: bool = False,
        control_rate: float = 1000.0, rnn: tuple[Any, Mapping[str, Any]] | None = None,
        duration: float | None = None,
        readings: Mapping[str, str] | None = None,
        engine: str = "fused") -> SimulationResult:
    """Fly ``design`` on ``scenario`` with the Chapter 5 sensor noise and the actuator noise of
    the ``actuator_noise`` reading.

    Parameters
    ----------
    scenario, design
        What to fly, with what.
    quick
        The scenario's shortened duration.
    control_rate
        Controller rate, Hz.
    rnn
        The loaded ``(bank, meta)`` for a design fed by the RNN bank.
    duration
        Overrides the scenario's duration, s.
    readings
        Readings of the thesis (:mod:`studies.readings`): the law takes those it has
        (:meth:`controllers.registry.LawSpec.build`); the run's metadata records them all.
    engine
        ``"fused"`` (the default: the law, the estimator and the plant as one generated C
        loop; the same flight as stepwise) or ``"stepwise"``.
    """
    vehicle, system, config = _flight_system(scenario, design, quick=quick,
                                             control_rate=control_rate, rnn=rnn,
                                             duration=duration, readings=readings)
    readings = dict(readings or {})
    actuator_noise = scenario_actuator_noise(scenario, readings)
    information = PerfectInformation() if design.source == "perfect" else NoInformation()
    return simulate(
        vehicle, system, config,
        reference=scenario.build_reference(), faults=scenario.fault_schedule(vehicle.n_motors),
        information=information, loss=scenario.loss, noise=scenario_noise(scenario),
        parameters=scenario.parameter_schedule(vehicle), actuator_noise=actuator_noise,
        metadata={"scenario": scenario.name, "design": design.name, "quick": quick,
                  "information": design.source or "none",
                  "noise_seed": scenario_noise(scenario).seed, "readings": readings},
        engine=engine)


# --------------------------------------------------------------------------------------------
# table columns
# --------------------------------------------------------------------------------------------

_RMSE_FAULTY = Quantity("est_rmse_faulty", "estimation RMSE after settling (faulty motors)",
                        fmt=".4f")
_SETTLING = Quantity("est_settling_s", "settling time within 0.1 (faulty motors)", unit="s",
                     fmt=".3f")
_DELAY = Quantity("est_delay_s", "detection delay (faulty motors)", unit="s", fmt=".3f")
_FALSE_ALARMS = Quantity("false_alarms", "motors with a false alarm", fmt=".0f")
_MIN_HEALTHY = Quantity("est_min_healthy", "lowest estimate of a healthy motor", fmt=".3f")
_RMSE_ALL = Quantity("est_rmse_all", "estimation RMSE after settling (all motors)", fmt=".4f")

#: Units of the estimation columns (``metrics.md``).
_ESTIMATION_UNITS = {"est_rmse_faulty": "1", "est_rmse_all": "1", "est_settling_s": "s",
                     "est_delay_s": "s", "false_alarms": "", "est_min_healthy": "1",
                     "est_rmse_healthy": "1", "faulty_motors": ""}


def estimation_row_values(t: np.ndarray, truth: np.ndarray, estimate: np.ndarray,
                          criteria: EstimationCriteria = CRITERIA
                          ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The summary columns of one estimate and its per-motor metrics.

    Faulty motors are those whose true health drops below 1 in the run. The summary takes the
    worst over them (largest RMSE, settling time, delay), the largest RMSE of the healthy
    motors, the lowest estimate of any motor while healthy, the number of motors with a false
    alarm, and the RMSE over all motors. A quantity with nothing to measure is NaN.
    """
    per_motor = estimation_metrics(t, truth, estimate, criteria)
    faulty = [str(j + 1) for j in range(truth.shape[1]) if np.any(truth[:, j] < 1.0 - 1e-9)]
    healthy = [k for k in per_motor if k not in faulty]

    def worst(keys: Sequence[str], metric: str) -> float:
        values = [per_motor[k][metric] for k in keys]
        if not values:
            return math.nan
        return math.nan if any(math.isnan(v) for v in values) else max(values)

    mins = [per_motor[k]["min_when_healthy"] for k in per_motor
            if not math.isnan(per_motor[k]["min_when_healthy"])]
    rmses = [per_motor[k]["rmse_after_settle"] for k in per_motor]
    values = {
        "faulty_motors": " ".join(faulty) or "none",
        "est_rmse_faulty": worst(faulty, "rmse_after_settle"),
        "est_settling_s": worst(faulty, "settling_time_s"),
        "est_delay_s": worst(faulty, "detection_delay_s"),
        "est_rmse_healthy": worst(healthy, "rmse_after_settle"),
        "est_min_healthy": min(mins) if mins else math.nan,
        "false_alarms": sum(bool(per_motor[k]["false_alarm"]) for k in per_motor),
        "est_rmse_all": float(np.sqrt(np.mean(np.square(rmses)))),
    }
    return values, per_motor


def _per_motor_rows(scenario: str, design: str, per_motor: Mapping[str, Mapping[str, Any]]
                    ) -> list[dict[str, Any]]:
    return [{"scenario": scenario, "design": design, "motor": int(k), **metrics}
            for k, metrics in per_motor.items()]


def _write_claims(out: Path, table: MetricsTable, claims: Sequence[Claim], rows: list[dict],
                  study: Study, quick: bool, extra_meta: Mapping[str, Any],
                  per_motor: list[dict[str, Any]], units: Mapping[str, str],
                  readings: Mapping[str, str]) -> list[Path]:
    """Judge ``claims`` on ``table``; write ``metrics.csv``/``.md`` (the readings flown in its
    header), ``estimation_per_motor.csv`` and the study's ``run.json`` (with the readings)."""
    readings = dict(readings)
    verdicts = [(claim.text, claim.resolved(readings).evaluate(table)) for claim in claims]
    lines = ["", "## Thesis claims", "", *(v.line(text) for text, v in verdicts)]
    prefix = ("> Quick run (`--quick`): every flight shortened for checks; these are not the "
              "study's results.\n\n" if quick else "") + readings_line(readings)
    written = write_table(rows, out, "metrics", markdown_suffix="\n".join(lines),
                          markdown_prefix=prefix, units={**UNITS, **units})
    written += write_table(per_motor, out, "estimation_per_motor")
    meta = {"study": study.name, "description": study.description, "quick": quick,
            "control_rate": study.control_rate,
            "scenarios": [s.name for s in study.scenarios], "readings": readings,
            "claims": [v.record(t)
                       for t, v in verdicts],
            "setup": [s.describe() for s in study.scenarios],
            "criteria": CRITERIA.to_dict(), "noise_std": list(NOISE_STD),
            "actuator_noise_std": actuator_noise_std(readings),
            "actuator_noise_seeds": {s.name: _ACTUATOR_SEEDS.get(s.name, 6000)
                                     for s in study.scenarios},
            **extra_meta, "versions": package_versions()}
    written.append(atomic_write_text(out / "run.json", json.dumps(meta, indent=2) + "\n"))
    return written


def _kalman_info() -> dict[str, Any]:
    return {"kalman_fair": {"model_error": FAIR_MODEL_ERROR,
                            "command_noise_std": FAIR_COMMAND_NOISE,
                            "measurement_std": list(NOISE_STD)},
            "kalman_oracle": {"model": "the plant's mass and inertia",
                              "command_noise_std": "the plant's (actuator_noise reading)",
                              "measurement_std": list(NOISE_STD)}}


def training_conditions(readings: Mapping[str, str]) -> dict[str, Any]:
    """The fields of :class:`studies.fdd_data.DataSettings` that a study's ``readings`` fix:
    the training law's readings and the actuator noise (the networks are to watch the loop
    the study flies)."""
    given = {key: readings[key] for key in LAWS[TRAINING_LAW].readings if key in readings}
    return {"law_readings": dict(DataSettings(law_readings=given).law_readings),
            "actuator_noise_std": actuator_noise_std(readings)}


#: The readings of the training law of every model saved before they were recorded.
LEGACY_LAW_READINGS: Mapping[str, str] = MappingProxyType(
    {"boundary_layer": "ratio", "psi_adaptation": "tuned"})


def _trained_under(meta: Mapping[str, Any]) -> dict[str, Any]:
    settings = dict(meta.get("data", {}).get("settings", {}))
    return {"law_readings": dict(settings.get("law_readings", LEGACY_LAW_READINGS)),
            "actuator_noise_std": float(settings.get("actuator_noise_std", 0.0))}


def rnn_for_readings(readings: Mapping[str, str], model_dir: str | Path | None = None, *,
                     quick: bool = False, progress: bool = True
                     ) -> tuple[Any, dict[str, Any]]:
    """The RNN bank a Chapter 5 study flies under ``readings``, and its ``model.json``.

    ``model_dir`` if given (as it is, whatever it was trained on). Otherwise the shipped model
    if it was trained on flights under the same conditions (:func:`training_conditions`), else
    a bank trained with the shipped model's seed and settings under those conditions (the
    quick settings in a quick run: seconds), cached (:func:`studies.fdd_data.cached_model`):
    the networks learn the loop they watch, so a reading of the law changes the bank too. The
    returned metadata records ``trained_for`` (the conditions) and ``why``.
    """
    if model_dir is not None:
        return load_rnn(model_dir)
    shipped = load_rnn(None)
    wanted = training_conditions(readings)
    if _trained_under(shipped[1]) == wanted:
        return shipped[0], {**shipped[1], "trained_for": wanted,
                            "why": "the shipped model (trained under these readings)"}
    selection = shipped[1].get("seed_selection", {})
    seed = int(shipped[1].get("data", {}).get("seed", 0))
    data, training = settings_for(seed, quick,
                                  {**selection.get("data_changes", {}), **wanted},
                                  selection.get("training_changes", {}))
    where, reused = cached_model(data, training, progress=progress)
    bank, meta = load_rnn(where)
    why = (f"the shipped model was trained under other readings: trained with its seed {seed}"
           f"{' (quick settings)' if quick else ''} under these, "
           + ("reused from the cache" if reused else "now (cached)"))
    return bank, {**meta, "trained_for": wanted, "why": why}


def _model_info(rnn: tuple[Any, Mapping[str, Any]]) -> dict[str, Any]:
    meta = rnn[1]
    return {"rnn_model": {"dir": meta.get("model_dir"),
                          "weights_sha256": meta.get("weights_sha256"),
                          "data_seed": meta.get("data", {}).get("seed"),
                          "sample_period": meta.get("data", {}).get("sample_period"),
                          "training_rmse": meta.get("training_error", {}).get("rmse"),
                          "trained_for": meta.get("trained_for", _trained_under(meta)),
                          "why": meta.get("why", "the model given (--model)")}}


# --------------------------------------------------------------------------------------------
# ch5-estimation
# --------------------------------------------------------------------------------------------

#: What each scenario of the claims is, in the thesis' words.
_WHAT: Mapping[str, str] = MappingProxyType({
    "abrupt25": "Table 5.2 scenario 1 (abrupt 25 % on #1)",
    "incipient25": "Table 5.2 scenario 2 (incipient 25 % on #1)",
    "multiple": "Table 5.2 scenario 3 (abrupt 30 % on #1, incipient 40 % on #2)",
    "abrupt20-35": "Table 5.3 scenario 1 (multiple abrupt faults on #1: 20 % at 5 s, 35 % at "
                   "15 s)",
    "incipient20-abrupt35": "Table 5.3 scenario 2 (incipient and abrupt faults on #1: "
                            "incipient 20 % from 5 s, abrupt 35 % at 15 s)",
})
_WHO: Mapping[str, str] = MappingProxyType({
    "RNN": "the RNN bank",
    "KF-oracle": "the oracle Kalman filter (the plant's own model and noise; beyond the "
                 "thesis)",
    "KF-fair": "the fair Kalman filter (a model 10 % off, a guessed actuator noise; beyond the "
               "thesis)",
})


def _estimation_claims() -> tuple[Claim, ...]:
    claims = []
    for scenario in (*TABLE_5_2, *TABLE_5_3):
        recovery = (" and recovers at 20 s without false alarms" if scenario in TABLE_5_2
                    else ", also after the change of level at 15 s, without false alarms")
        where = "Section 5.4.4" if scenario in TABLE_5_2 else "Section 5.5.2, Figs. 5.9, 5.11"
        for name in ESTIMATOR_NAMES.values():
            claims.append(Claim(
                f"{_WHAT[scenario]}: {_WHO[name]} estimates the fault severity precisely "
                f"({where}: within {CRITERIA.band:g} of the truth within {CRITERIA.settle:g} s, "
                f"RMSE after settling below 0.05){recovery}; healthy motors stay above "
                f"{CRITERIA.alarm:g}",
                Below(_SETTLING, CRITERIA.settle, scenario, name),
                Below(_RMSE_FAULTY, 0.05, scenario, name),
                Below(_FALSE_ALARMS, 0.5, scenario, name),
                Above(_MIN_HEALTHY, CRITERIA.alarm, scenario, name)))
    claims.append(Claim(
        "model uncertainty (mass and inertia +10 %, beyond Table 5.2): the RNN bank estimates "
        "better than the model-based filter designed on the nominal model (the fair Kalman "
        "filter; Section 5.1: model-based estimation may fail with model uncertainty, the RNNs "
        "are free from it)",
        Lower(_RMSE_ALL, "RNN", "KF-fair", scenario="abrupt25-uncertain")))
    claims.append(Claim(
        "Section 5.1's argument on every fault of Tables 5.2 and 5.3 (beyond the thesis): the "
        "RNN bank estimates better (all-motor RMSE after settling) than the Kalman filter whose "
        "model's mass and inertia are 10 % off",
        *(Lower(_RMSE_ALL, "RNN", "KF-fair", scenario=s) for s in (*TABLE_5_2, *TABLE_5_3))))
    claims.append(Claim(
        "model uncertainty (mass and inertia +10 %): the RNN bank keeps its precision "
        f"(settles within {CRITERIA.settle:g} s, no false alarm, healthy motors above "
        f"{CRITERIA.alarm:g})",
        Below(_SETTLING, CRITERIA.settle, "abrupt25-uncertain", "RNN"),
        Below(_FALSE_ALARMS, 0.5, "abrupt25-uncertain", "RNN"),
        Above(_MIN_HEALTHY, CRITERIA.alarm, "abrupt25-uncertain", "RNN")))
    return tuple(claims)


ESTIMATION_CLAIMS = _estimation_claims()


def run_estimation(study: Study, out_dir: Path, quick: bool = False, *,
                   model_dir: str | Path | None = None,
                   readings: Mapping[str, str] | None = None,
                   executor: Executor | None = None, engine: str = "fused") -> list[Path]:
    """``ch5-estimation``: one ASMC5 flight per scenario, every estimator replayed on it.

    ``readings`` (those the study takes, :meth:`studies.study.Study.resolve_readings`; the
    defaults if None) fly the law and are recorded in every ``run.json`` and in the header of
    ``metrics.md``. ``engine``: of the flights (:func:`fly`). The flights and the replays run
    in this process (``executor`` is accepted as every runner's, and not used).
    """
    out = Path(out_dir) / study.name
    readings = study.resolve_readings(readings)
    rnn = rnn_for_readings(readings, model_dir, quick=quick)
    rows: list[Row] = []
    per_motor: list[dict[str, Any]] = []
    written: list[Path] = []
    estimators = {(scenario.name, kind): make_estimator(
        kind, scenario.vehicle.build(), study.control_rate, rnn, scenario=scenario,
        actuator_noise=actuator_noise_std(readings))
        for scenario in study.scenarios for kind in ESTIMATOR_NAMES}
    prepare_filters(study.name, estimators.values())
    for scenario in tqdm(study.scenarios, desc=study.name, unit="scenario"):
        result = fly(scenario, _WATCHED, quick=quick, control_rate=study.control_rate,
                     readings=readings, engine=engine)
        written += list(result.save(out / scenario.name / "flight"))
        estimates: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for kind, name in ESTIMATOR_NAMES.items():
            estimator = estimators[scenario.name, kind]
            estimate, _ = replay_estimator(estimator, result, scenario_noise(scenario))
            estimates[name] = (result.t, estimate)
            values, motors = estimation_row_values(result.t, result.health, estimate)
            values.update({"rmse_theta_after_fault": rmse(result, "theta", scenario.fault_time),
                           **loss_columns(result)})
            rows.append(Row(scenario.name, name, name, "none", values))
            per_motor += _per_motor_rows(scenario.name, name, motors)
        title = f"{scenario.name}: {scenario.description} (ASMC flight, estimators watching)"
        written.append(plot_health_estimates(
            result.t, result.health, estimates, out / scenario.name / "health_estimates.png",
            title=title, fault_time=scenario.fault_time, alarm=CRITERIA.alarm))
        written.append(plot_tracking({"ASMC": result}, scenario.channels,
                                     out / scenario.name / "tracking.png", title=title,
                                     fault_time=scenario.fault_time))
    table = MetricsTable(tuple(rows))
    claims = tuple(c for c in ESTIMATION_CLAIMS
                   if all(s in {sc.name for sc in study.scenarios} for s in c.names()[0]))
    written += _write_claims(out, table, claims, [r.as_dict() for r in rows], study, quick,
                             {"estimators": dict(ESTIMATORS), **_kalman_info(),
                              **_model_info(rnn)}, per_motor, _ESTIMATION_UNITS, readings)
    return written


# --------------------------------------------------------------------------------------------
# ch5-active-ftc
# --------------------------------------------------------------------------------------------

_MAX_U = Quantity("max_u", "largest motor command", fmt=".3f")


def _active_claims() -> tuple[Claim, ...]:
    claims = []
    rnn = (f"the active FTC with the RNN bank (its estimate through the {RNN_SMOOTHING:g} s "
           "smoothing filter, as the FTC needs it)")
    for scenario in (*TABLE_5_2, *TABLE_5_3):
        what = _WHAT[scenario]
        if scenario in TABLE_5_3:
            source = ("Section 5.5.2, Fig. 5.10" if scenario == "abrupt20-35"
                      else "Section 5.5.2, Fig. 5.12")
        else:
            source = "Section 5.5.2's claim on Table 5.2's fault"
        claims += [
            Claim(f"{what}: every design flies the whole scenario", Completed(scenario)),
            Claim(f"{what}: the adaptive SMC tracks pitch better after the fault than the "
                  f"conventional SMC ({source})",
                  Lower(PITCH_RMSE_AFTER_FAULT, "ASMC", "SMC", scenario=scenario)),
            Claim(f"{what}: {rnn} tracks pitch better after the fault than the conventional "
                  f"and the adaptive SMC without fault estimation ({source})",
                  Lower(PITCH_RMSE_AFTER_FAULT, "AFTC-RNN", ("SMC", "ASMC"), scenario=scenario)),
            Claim(f"{what}: the active FTC with the oracle Kalman filter tracks pitch better "
                  "after the fault than the conventional and the adaptive SMC (beyond the "
                  "thesis)",
                  Lower(PITCH_RMSE_AFTER_FAULT, "AFTC-KF-oracle", ("SMC", "ASMC"),
                        scenario=scenario)),
            Claim(f"{what}: the active FTC with the fair Kalman filter (a model 10 % off) "
                  "tracks pitch better after the fault than the conventional and the adaptive "
                  "SMC (beyond the thesis)",
                  Lower(PITCH_RMSE_AFTER_FAULT, "AFTC-KF-fair", ("SMC", "ASMC"),
                        scenario=scenario)),
        ]
    return tuple(claims)


ACTIVE_CLAIMS = _active_claims()


def run_active(study: Study, out_dir: Path, quick: bool = False, *,
               model_dir: str | Path | None = None,
               readings: Mapping[str, str] | None = None,
               executor: Executor | None = None, engine: str = "fused") -> list[Path]:
    """``ch5-active-ftc``: every design of :data:`ACTIVE_DESIGNS` on every scenario.

    ``readings`` as for :func:`run_estimation`: every law is built with them. ``engine``: of
    the flights (:func:`fly`; fused, the estimator in the loop, by default). The flights run
    in this process (``executor`` is accepted as every runner's, and not used).
    """
    out = Path(out_dir) / study.name
    readings = study.resolve_readings(readings)
    rnn = rnn_for_readings(readings, model_dir, quick=quick)
    rows: list[Row] = []
    per_motor: list[dict[str, Any]] = []
    written: list[Path] = []
    jobs = [(s, d) for s in study.scenarios for d in ACTIVE_DESIGNS]
    results: dict[str, dict[str, SimulationResult]] = {s.name: {} for s in study.scenarios}
    if engine == "fused":
        compile_active_loops(study, jobs, quick=quick, rnn=rnn, readings=readings)
    for scenario, design in tqdm(jobs, desc=study.name, unit="run"):
        result = fly(scenario, design, quick=quick, control_rate=study.control_rate, rnn=rnn,
                     readings=readings, engine=engine)
        results[scenario.name][design.name] = result
        written += list(result.save(out / scenario.name / design.name))
        values: dict[str, Any] = dict(run_metrics(
            result, fault_time=scenario.fault_time, recovery_channel=scenario.recovery_channel,
            recovery_band=scenario.recovery_band))
        values["rmse_theta_after_fault"] = rmse(result, "theta", scenario.fault_time)
        values["rmse_phi_after_fault"] = rmse(result, "phi", scenario.fault_time)
        told = result.signals.get(ESTIMATE_SIGNAL)
        if told is None:
            told = result.reported_health
        summary, motors = estimation_row_values(result.t, result.health, told)
        values.update({key: summary[key] for key in ("est_rmse_faulty", "est_settling_s",
                                                      "false_alarms", "est_min_healthy")})
        values.update(loss_columns(result))
        rows.append(Row(scenario.name, design.name, design.name, "none", values))
        per_motor += _per_motor_rows(scenario.name, design.name, motors)
    for scenario in study.scenarios:
        runs = results[scenario.name]
        title = f"{scenario.name}: {scenario.description}"
        folder = out / scenario.name
        written.append(plot_tracking(runs, scenario.channels, folder / "tracking.png",
                                     title=title, fault_time=scenario.fault_time))
        written.append(plot_motor_commands(runs, folder / "motors_1_2.png", title=title,
                                           motors=scenario.motors,
                                           fault_time=scenario.fault_time))
        told = {name: (r.t, r.signals[ESTIMATE_SIGNAL] if ESTIMATE_SIGNAL in r.signals
                       else r.reported_health)
                for name, r in runs.items() if name.startswith("AFTC")}
        longest = max(runs.values(), key=lambda r: r.t.size)
        written.append(plot_health_estimates(
            longest.t, longest.health, told, folder / "health_told.png",
            title=f"{title}: the health the active FTC was told", fault_time=scenario.fault_time,
            alarm=CRITERIA.alarm))
    table = MetricsTable(tuple(rows))
    claims = tuple(c for c in ACTIVE_CLAIMS
                   if all(s in {sc.name for sc in study.scenarios} for s in c.names()[0]))
    written += _write_claims(out, table, claims, [r.as_dict() for r in rows], study, quick,
                             {"designs": [d.__dict__ for d in ACTIVE_DESIGNS],
                              "estimators": dict(ESTIMATORS), **_kalman_info(),
                              **_model_info(rnn)}, per_motor, _ESTIMATION_UNITS, readings)
    return written


# --------------------------------------------------------------------------------------------
# the studies
# --------------------------------------------------------------------------------------------

CH5_ESTIMATION = Study(
    "ch5-estimation",
    "Qball-X4 with 8 N motors at 15 rad/s, sensor and actuator noise, Table 5.2's faults "
    "(abrupt 25 % and incipient 25 % on actuator #1, abrupt 30 % on #1 with incipient 40 % on "
    "#2, all 5-20 s), the abrupt fault with mass and inertia +10 %, and Table 5.3's faults (20 % "
    "on #1 from 5 s, 35 % from 15 s, abrupt or after an incipient start): the shipped RNN bank "
    "and two model-based augmented-state Kalman filters (the oracle, and a fair one whose model "
    "is 10 % off) watch the same adaptive-SMC flight; estimation error, settling time, "
    "detection delay, false alarms on healthy motors.",
    scenarios=tuple(SCENARIOS.values()),
    designs=("ASMC5",),
    runner=run_estimation,
    runner_readings=("actuator_noise",),
)

CH5_ACTIVE_FTC = Study(
    "ch5-active-ftc",
    "Qball-X4 with 8 N motors at 15 rad/s, sensor and actuator noise, Table 5.2's faults, the "
    "model-uncertainty variant and Table 5.3's faults: the conventional SMC (5-10) and the "
    "adaptive SMC (5-11) without fault estimation against the active FTC (5-20) told the RNN "
    "bank's estimate, either Kalman filter's, or the true health; pitch RMSE after the fault, "
    "largest motor command.",
    scenarios=tuple(SCENARIOS.values()),
    designs=("CSMC5", "ASMC5"),
    runner=run_active,
    runner_readings=("actuator_noise",),
)

CH5_STUDIES = (CH5_ESTIMATION, CH5_ACTIVE_FTC)


def _check_claims() -> None:
    """Claims name scenarios of the studies: checked at import, as a Study checks its own."""
    for claim in (*ESTIMATION_CLAIMS, *ACTIVE_CLAIMS):
        unknown = claim.names()[0] - set(SCENARIOS)
        if unknown:
            raise ValueError(f"claim {claim.text!r} names unknown scenarios {sorted(unknown)}")


_check_claims()
