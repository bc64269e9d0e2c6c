"""Per-step cost of the closed loop, split into its parts, measured along one trajectory.

Flies the Chapter 6 octorotor (ASMCA, motor 1 failed and motor 5 at 60 % from 14 s) for each
allocator and reports, in µs per control step: the whole ``simulate`` loop, then the controller
step, the allocator call and the plant's RK4 step, each replayed on the logged trajectory, and
what is left: the loop's own bookkeeping and logging. Run with ``make bench``.
"""

from __future__ import annotations

import time

import numpy as np

from allocation import AllocationProblem, make_allocator
from controllers.base import CasadiController
from controllers.smc_allocation import asmca_law
from models.faults import Failure, FaultSchedule, LossOfEffectiveness
from models.parameters import ActuatorParams
from models.vehicle import coaxial_octorotor_vehicle
from simulation.flight import SimulationConfig
from simulation.simulator import simulate

try:  # the thesis timelines live in studies since the architecture change
    from studies.timelines import ch6_reference
except ImportError:  # pragma: no cover - pre-change tree
    from models.references import ch6_reference

try:
    from simulation.flight_control import FlightControlSystem
except ImportError:  # pragma: no cover - pre-change tree
    FlightControlSystem = None

DURATION = 16.0
DESIGNS = (("wpi", {}), ("wls", {}), ("compiled", {"method": "wls"}))


def _fly(vehicle, allocator_name, options):
    problem = AllocationProblem(vehicle.effectiveness, 0.0, 1.0)
    controller = CasadiController(asmca_law(vehicle), 1e-3)
    allocator = make_allocator(allocator_name, problem, **options)
    faults = FaultSchedule([Failure(motor=1, start=14.0),
                            LossOfEffectiveness(motor=5, loss=0.4, start=14.0)], 8)
    config = SimulationConfig(duration=DURATION)
    def run():
        if FlightControlSystem is not None:
            return simulate(vehicle, FlightControlSystem(controller, allocator), config,
                            reference=ch6_reference(), faults=faults)
        return simulate(vehicle, controller, config, reference=ch6_reference(),
                        allocator=allocator, faults=faults)

    run()  # warm-up: compiles and caches
    start = time.perf_counter()
    result = run()
    total = time.perf_counter() - start
    return result, total, controller, allocator


def _per_step(fn, n):
    start = time.perf_counter()
    fn()
    return 1e6 * (time.perf_counter() - start) / n


def main() -> None:
    vehicle = coaxial_octorotor_vehicle(actuators=ActuatorParams(bandwidth=100.0))
    print(f"closed loop, ch6 case 2 with ASMCA, {DURATION:g} s at 1 kHz, µs per step")
    print("| allocator | whole loop | controller | allocator | plant RK4 | loop and logging |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, options in DESIGNS:
        result, total, controller, allocator = _fly(vehicle, name, options)
        n = result.t.size
        y = result.state[:, :12]
        ref = result.reference
        controller.reset(0.0, y[0], ref[0])

        def replay_controller(controller=controller, y=y, ref=ref, result=result, n=n):
            for k in range(n):
                controller.step(float(result.t[k]), y[k], ref[k])

        demand = result.signals["v_demand"]
        health = result.reported_health

        def replay_allocator(allocator=allocator, health=health, demand=demand,
                             result=result, n=n):
            allocator.set_health(health[0])
            u_prev = result.state[0, 12:]
            for k in range(n):
                if k and (health[k] != health[k - 1]).any():
                    allocator.set_health(health[k])
                u_prev = allocator.allocate(demand[k], u_prev).u

        plant = vehicle.compiled_step(1)  # the simulator's own compiled step
        held = np.column_stack([result.health, result.disturbance, result.uncertain,
                                np.full(n, 1e-3)])
        flat = np.concatenate([result.state, result.applied, held], axis=1)

        def replay_plant(plant=plant, flat=flat, n=n):
            for k in range(n):
                plant.call_flat(flat[k]).copy()

        t_total = 1e6 * total / n
        t_ctrl = _per_step(replay_controller, n)
        t_alloc = _per_step(replay_allocator, n)
        t_plant = _per_step(replay_plant, n)
        label = name if name != "compiled" else f"compiled-{options['method']}"
        print(f"| {label} | {t_total:.1f} | {t_ctrl:.1f} | {t_alloc:.1f} | {t_plant:.1f} | "
              f"{t_total - t_ctrl - t_alloc - t_plant:.1f} |")


if __name__ == "__main__":
    main()
