"""The closed-loop simulator (:func:`simulation.simulate`): trim holds, faults, a payload and a
disturbance act, bad commands are flagged, noise is reproducible, the allocator is told only
what the information model reports, the compiled and the virtual-machine plants fly the same,
and bad set-ups are refused."""

from dataclasses import replace

import numpy as np
import pytest
from doubles import FixedVirtual, NanController

from controllers.open_loop import OpenLoop
from models.disturbances import DisturbanceSet, ParameterSchedule, PayloadEvent, StepDisturbance
from models.fault_information import PartialInformation
from models.faults import FaultSchedule, LossOfEffectiveness, StuckAt
from models.references import hover_reference
from models.sensors import ActuatorNoise, MeasurementNoise
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.loss import LossCriteria
from simulation.simulator import simulate


@pytest.fixture(scope="module")
def quad():
    return qball_x4()


def test_hover_trim_holds_state_within_1e_9_for_10_s(quad):
    trim = hover_trim(quad, position=(0.0, 0.0, 1.0))
    result = simulate(quad, OpenLoop(trim.command), SimulationConfig(duration=10.0),
                      reference=hover_reference(1.0), initial_state=trim.state)
    assert result.metadata["completed"]
    assert result.t.size == 10_000
    deviation = np.max(np.abs(result.state - trim.state))
    assert deviation < 1e-9


def test_half_loss_on_motor_1_without_compensation_breaks_hover(quad):
    trim = hover_trim(quad, position=(0.0, 0.0, 1.0))
    faults = FaultSchedule([LossOfEffectiveness(motor=1, loss=0.5, start=1.0)], 4)
    result = simulate(quad, OpenLoop(trim.command), SimulationConfig(duration=5.0),
                      initial_state=trim.state, faults=faults)
    before = result.t < 1.0
    assert np.max(np.abs(result.state[before] - trim.state)) < 1e-9
    # Motor 1 is the rear motor: losing half of it pitches the nose up (negative theta)
    # and the vehicle sinks; the open loop flips over well within two seconds.
    theta = result.rigid("theta")
    one_second_after = result.t >= 2.0
    assert np.min(theta[result.t < 2.0]) < np.radians(-45.0)
    assert not one_second_after.any() or np.min(theta) < np.radians(-80.0)
    assert not result.metadata["completed"]
    assert result.metadata["lost_control_at"] < 3.0
    assert result.rigid("z")[-1] < 1.0
    np.testing.assert_allclose(result.health[~before][:, 0], 0.5)


def test_compiled_and_virtual_machine_plants_give_the_same_run(quad):
    trim = hover_trim(quad)
    faults = FaultSchedule([LossOfEffectiveness(motor=2, loss=0.2, start=0.1)], 4)
    kwargs = dict(initial_state=trim.state, faults=faults)
    compiled = simulate(quad, OpenLoop(trim.command), SimulationConfig(0.5), **kwargs)
    vm = simulate(quad, OpenLoop(trim.command), SimulationConfig(0.5, compiled=False), **kwargs)
    np.testing.assert_allclose(compiled.state, vm.state, rtol=1e-12, atol=1e-12)


def test_non_finite_commands_are_flagged_and_previous_command_held(quad):
    trim = hover_trim(quad)
    result = simulate(quad, NanController(trim.command), SimulationConfig(0.1),
                      initial_state=trim.state)
    assert result.invalid_command.sum() == 10
    assert np.all(np.isfinite(result.command))
    assert np.all(np.isfinite(result.state))
    np.testing.assert_array_equal(result.signals["k"], np.arange(1, 101))


def test_stuck_motor_receives_its_stuck_value(quad):
    trim = hover_trim(quad)
    faults = FaultSchedule([StuckAt(motor=3, value=0.2, start=0.05)], 4)
    result = simulate(quad, OpenLoop(trim.command), SimulationConfig(0.1),
                      initial_state=trim.state, faults=faults)
    late = result.t >= 0.05
    np.testing.assert_allclose(result.applied[late, 2], 0.2)
    np.testing.assert_allclose(result.command[late, 2], trim.command[2])


def test_payload_pickup_makes_the_trimmed_vehicle_sink(quad):
    trim = hover_trim(quad, position=(0, 0, 1.0))
    params = ParameterSchedule(quad.body.mass, quad.body.inertia,
                               events=[PayloadEvent(time=0.5, mass=0.6)])
    result = simulate(quad, OpenLoop(trim.command), SimulationConfig(1.5),
                      initial_state=trim.state, parameters=params,
                      loss=LossCriteria(ground=None))  # the fall itself is measured
    np.testing.assert_allclose(result.uncertain[-1], [2.0, 0.03, 0.03, 0.04])
    assert result.rigid("z")[-1] < 1.0 - 0.5 * (0.6 * 9.8 / 2.0) * 0.9 ** 2


def test_pitch_step_disturbance_pitches_the_open_loop_vehicle(quad):
    trim = hover_trim(quad)
    dist = DisturbanceSet([StepDisturbance("pitch", 0.5, start=0.2)])
    result = simulate(quad, OpenLoop(trim.command), SimulationConfig(0.4),
                      initial_state=trim.state, disturbances=dist)
    np.testing.assert_allclose(result.disturbance[-1], [0, 0, 0, 0, 0.03 * 0.5, 0])
    # theta'' = 0.5 rad/s^2 for 0.2 s, less a little rotational drag.
    assert result.rigid("theta")[-1] == pytest.approx(0.5 * 0.5 * 0.2 ** 2, rel=0.05)


def test_measurement_noise_is_reproducible_by_seed(quad):
    class Recorder:
        output = "motor"

        def __init__(self):
            self.seen = []

        def reset(self, t0, y, r):
            self.seen = []

        def step(self, t, y, r):
            self.seen.append(y.copy())
            return trim.command, {}

    trim = hover_trim(quad)
    runs = []
    for seed in (7, 7, 8):
        rec = Recorder()
        simulate(quad, rec, SimulationConfig(0.01), initial_state=trim.state,
                 noise=MeasurementNoise(std=0.01, seed=seed))
        runs.append(np.array(rec.seen))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])


def test_actuator_noise_is_added_to_the_applied_command_only(quad):
    # Section 5.4.1's "noises ... added to actuators": the plant gets command + noise, the
    # control system only its own command; a stuck motor stays at its value; seeded.
    trim = hover_trim(quad)
    faults = FaultSchedule([StuckAt(motor=3, value=0.2, start=0.05)], 4)
    noise = ActuatorNoise(std=(0.02, 0.02, 0.02, 0.0), seed=11)
    kwargs = dict(initial_state=trim.state, faults=faults)
    runs = [simulate(quad, OpenLoop(trim.command), SimulationConfig(0.1), actuator_noise=n,
                     **kwargs) for n in (noise, noise, replace(noise, seed=12), None)]
    first, again, other, quiet = runs
    np.testing.assert_array_equal(first.command, np.broadcast_to(trim.command, (100, 4)))
    drawn = noise.sample(100, 4)
    late = first.t >= 0.05
    np.testing.assert_array_equal(first.applied[~late], trim.command + drawn[~late])
    np.testing.assert_array_equal(first.applied[late][:, [0, 1]],
                                  trim.command[[0, 1]] + drawn[late][:, [0, 1]])
    assert np.all(first.applied[late, 2] == 0.2)                   # stuck: no noise
    np.testing.assert_array_equal(first.applied[:, 3], trim.command[3])  # std 0
    np.testing.assert_array_equal(first.state, again.state)
    assert not np.array_equal(first.state, other.state)
    assert not np.array_equal(first.state, quiet.state)
    np.testing.assert_array_equal(quiet.applied[~late], np.broadcast_to(trim.command,
                                                                        (50, 4)))
    assert first.metadata["actuator_noise"] == {"type": "actuator_noise",
                                                "std": [0.02, 0.02, 0.02, 0.0], "seed": 11}
    assert quiet.metadata["actuator_noise"] is None


@pytest.mark.parametrize(("make", "message"), [
    (lambda: ActuatorNoise(std=-0.1), "non-negative finite"),
    (lambda: ActuatorNoise(std=float("nan")), "non-negative finite"),
    (lambda: ActuatorNoise(std=[[0.1]]), "one or one per motor"),
    (lambda: ActuatorNoise(std=0.1, seed=1.5), "seed must be an integer"),
    (lambda: ActuatorNoise(std=(0.1, 0.1)).sample(3, 4), "2 std values, the vehicle 4 motors"),
])
def test_bad_actuator_noise_is_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


class RecordingAllocator:
    def __init__(self, b):
        self.b = b
        self.health_calls = []
        self.health = np.ones(b.shape[1])

    def set_health(self, l_c):
        self.health = np.asarray(l_c, float).copy()
        self.health_calls.append(self.health)

    def allocate(self, v_d, u_prev=None):
        b_eff = self.b * self.health
        u = np.linalg.pinv(b_eff) @ v_d

        class R:
            pass

        r = R()
        r.u, r.v, r.status = u, b_eff @ u, "optimal"
        r.iterations, r.saturated = 1, np.zeros(u.size, dtype=bool)
        return r


def test_allocator_is_told_only_what_the_information_model_reports():
    octo = coaxial_octorotor_vehicle()
    trim = hover_trim(octo)
    faults = FaultSchedule.from_text(["fail:motor=1,start=0.05", "loe:motor=5,loss=0.4,start=0.05"],
                                     8)
    alloc = RecordingAllocator(octo.effectiveness)
    result = simulate(octo, FlightControlSystem(FixedVirtual(trim.nu), alloc),
                      SimulationConfig(0.1), initial_state=trim.state, faults=faults,
                      information=PartialInformation(motors=(1,)))
    assert len(alloc.health_calls) == 2
    np.testing.assert_array_equal(alloc.health_calls[-1], [0, 1, 1, 1, 1, 1, 1, 1])
    late = result.t > 0.09
    # The allocator believes it meets the demand; the plant does not deliver it.
    np.testing.assert_allclose(result.signals["v_allocated"][late], result.signals["v_demand"][
        late], atol=1e-9)
    gap = result.signals["v_demand"][late, 0] - result.signals["nu_achieved"][late, 0]
    assert np.all(gap > 0.5)


def test_virtual_controller_without_allocator_is_rejected(quad):
    with pytest.raises(ValueError, match="give an allocator"):
        simulate(quad, FixedVirtual(np.zeros(4)), SimulationConfig(0.01))


def test_fault_schedule_for_wrong_motor_count_is_rejected(quad):
    with pytest.raises(ValueError, match="8 motors"):
        simulate(quad, OpenLoop(np.zeros(4)), SimulationConfig(0.01),
                 faults=FaultSchedule([], 8))


@pytest.mark.slow
def test_long_compiled_and_vm_simulations_agree():
    vehicle = coaxial_octorotor_vehicle()
    trim = hover_trim(vehicle)
    command = trim.command * (1 + 0.01 * np.arange(8) / 8)
    runs = [simulate(vehicle, OpenLoop(command), SimulationConfig(3.0, compiled=c),
                     initial_state=trim.state) for c in (True, False)]
    np.testing.assert_allclose(runs[0].state, runs[1].state, rtol=1e-10, atol=1e-10)
