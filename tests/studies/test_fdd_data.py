"""The training data of the Chapter 5 fault estimators (:mod:`studies.fdd_data`): episodes drawn
from the seed with losses up to 0.8, imperfect information delayed, scaled and with spurious
losses, and the data exactly what the sampled estimator sees in the loop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from estimation.rnn_estimator import RNNArchitecture, bank_inputs
from estimation.sampled import SampledEstimator
from models.fault_information import NoInformation
from models.faults import FaultSchedule, parse_fault
from models.sensors import MeasurementNoise
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.fdd_data import (
    NOISE_STD,
    DataSettings,
    ImperfectInformation,
    episode_samples,
    plan_episodes,
    replay_estimator,
)


def test_episodes_are_drawn_from_the_seed_with_losses_up_to_0_8():
    settings = DataSettings(episodes=30)
    assert plan_episodes(settings) == plan_episodes(settings)
    assert plan_episodes(settings) != plan_episodes(replace(settings, seed=1))
    faults = [parse_fault(f) for e in plan_episodes(settings) for f in e.faults]
    assert all(0.0 <= f.loss <= 0.8 for f in faults)
    assert {f.profile for f in faults} == {"abrupt", "incipient"}
    assert any(f.end is not None for f in faults) and any(f.end is None for f in faults)
    told = [e.told for e in plan_episodes(settings) if e.told is not None]
    assert 0 < len(told) < 30 and any(t.spurious for t in told)
    with pytest.raises(ValueError, match="multiple"):
        DataSettings(sample_period=0.0025, control_rate=1000.0)
    with pytest.raises(ValueError, match="max_loss"):
        DataSettings(max_loss=1.0)


def test_imperfect_information_delays_scales_and_adds_spurious_losses():
    t = np.arange(0, 4, 0.01)
    health = np.ones((t.size, 4))
    health[t >= 1.0, 0] = 0.6
    told = ImperfectInformation(0.5, 1.5, ("loe:motor=3,loss=0.2,start=2,end=3",)).report(
        t, health)
    assert np.allclose(told[t < 1.5, 0], 1.0) and np.allclose(told[t >= 1.5, 0], 0.4)
    assert np.allclose(told[(t >= 2) & (t < 3), 2], 0.8) and np.allclose(told[:, 1], 1.0)


def test_the_data_are_what_the_sampled_estimator_sees_in_the_loop():
    """Fly with a recording estimator in the loop; the recorded means, formed into the bank's
    inputs, are the training inputs of the same flight, and replaying gives the same."""

    class Recorder:
        def reset(self, t0, measurement, reference, n_motors):
            self.rows = []

        def step(self, t, measurement, reference, u_prev):
            self.rows.append(bank_inputs(RNNArchitecture(), u_prev, measurement[6] -
                                         reference[3, 0], measurement[7] - reference[4, 0])[0])
            return np.ones(4), {}

    from controllers.base import CasadiController
    from controllers.ch5_smc import asmc5_law
    from studies.ch5 import ch5_reference
    from studies.fdd_data import PLANT

    vehicle = PLANT.build()
    noise = MeasurementNoise(std=NOISE_STD, seed=4)
    in_loop = SampledEstimator(Recorder(), 20)
    result = simulate(vehicle, FlightControlSystem(CasadiController(asmc5_law(vehicle), 1e-3),
                                                   estimator=in_loop),
                      SimulationConfig(duration=1.0), reference=ch5_reference(),
                      information=NoInformation(), noise=noise,
                      faults=FaultSchedule.from_text(("loe:motor=1,loss=0.3,start=0.4",), 4),
                      # it takes off from the ground and sinks a centimetre after the fault: the
                      # whole second is flown (this is about the data, not the flight)
                      loss=LossCriteria(ground=-1.0))
    inputs, targets, times = episode_samples(result, noise, 20)
    assert inputs.shape == (50, 4, 2) and np.allclose(times, np.arange(50) * 0.02 + 0.019)
    assert np.allclose(np.array(in_loop.inner.rows), inputs, rtol=0, atol=1e-12)
    assert np.allclose(targets[-1], [0.7, 1, 1, 1])
    replayed = SampledEstimator(Recorder(), 20)
    replay_estimator(replayed, result, noise)
    assert np.allclose(np.array(replayed.inner.rows), inputs, rtol=0, atol=1e-12)


def test_the_training_flights_have_actuator_noise_of_their_own_seed():
    from controllers.base import CasadiController
    from controllers.ch5_smc import Ch5Controller, asmc5_law
    from models.sensors import ActuatorNoise
    from studies.fdd_data import PLANT, _fly
    from studies.readings import ACTUATOR_NOISE_STD

    settings = DataSettings.quick(duration=5.0, onset_range=(1.0, 3.0))
    assert settings.actuator_noise_std == ACTUATOR_NOISE_STD == 0.05
    quiet = replace(settings, actuator_noise_std=0.0)
    noisy_plan, quiet_plan = plan_episodes(settings), plan_episodes(quiet)
    # The actuator seeds come from a generator of their own: every other draw is unchanged.
    assert [replace(e, actuator_seed=0) for e in noisy_plan] == \
        [replace(e, actuator_seed=0) for e in quiet_plan]
    assert len({e.actuator_seed for e in noisy_plan}) == len(noisy_plan)
    assert settings.digest() != quiet.digest()
    vehicle = PLANT.build()
    law = asmc5_law(vehicle)
    controllers = (CasadiController(law, 1e-3), Ch5Controller(law, 1e-3))
    episode = noisy_plan[0]
    result, _ = _fly(episode, settings, controllers, vehicle)
    drawn = ActuatorNoise(std=0.05, seed=episode.actuator_seed).sample(result.t.size, 4)
    np.testing.assert_array_equal(result.applied, result.command + drawn)
    still, _ = _fly(episode, quiet, controllers, vehicle)
    np.testing.assert_array_equal(still.applied, still.command)
    with pytest.raises(ValueError, match="actuator_noise_std must be non-negative"):
        DataSettings(actuator_noise_std=-0.01)


def test_the_training_law_flies_the_readings_it_is_given():
    from controllers.readings import PSI_ADAPTATION

    default = DataSettings()
    assert set(default.law_readings) == {"boundary_layer", "psi_adaptation"}
    other = next(v for v in ("ratio", "clip") if v != default.law_readings["boundary_layer"])
    changed = DataSettings(law_readings={"boundary_layer": other})
    assert changed.law_readings == {"boundary_layer": other,
                                    "psi_adaptation": PSI_ADAPTATION.default}
    assert changed.digest() != default.digest()      # another cache entry
    assert changed.to_dict()["law_readings"] == changed.law_readings
    with pytest.raises(ValueError, match="law_readings of the training law ASMC5: unknown "
                                         "reading 'gain_pairing'"):
        DataSettings(law_readings={"gain_pairing": "printed"})
    with pytest.raises(ValueError, match="boundary_layer: unknown value 'thick'"):
        DataSettings(law_readings={"boundary_layer": "thick"})


def test_settings_for_changes_fields_and_names_an_unknown_one():
    from studies.fdd_data import settings_for

    data, training = settings_for(3, quick=True, data_changes={"episodes": 4},
                                  training_changes={"epochs": 5})
    assert (data.seed, data.episodes, training.seed, training.epochs) == (3, 4, 3, 5)
    with pytest.raises(ValueError, match="flights_per_day"):
        settings_for(0, data_changes={"flights_per_day": 2})


def test_a_cached_model_is_trained_once_then_reused(tmp_path):
    from estimation.fdd_model import load_model
    from studies.fdd_data import cached_model, model_cache_dir, settings_for

    data, training = settings_for(0, quick=True, training_changes={"epochs": 2})
    where, reused = cached_model(data, training, cache_dir=tmp_path, progress=False)
    assert not reused and where == model_cache_dir(data, training, tmp_path)
    _, meta = load_model(where)
    assert meta["data"]["settings"]["law_readings"] == dict(data.law_readings)
    again, reused = cached_model(data, training, cache_dir=tmp_path, progress=False)
    assert reused and again == where
    # A damaged entry is trained again, not trusted.
    (where / "weights.npz").write_bytes(b"truncated")
    _, reused = cached_model(data, training, cache_dir=tmp_path, progress=False)
    assert not reused
    load_model(where)
