"""The stepwise engine: one Python iteration per control period.

The reference engine of :func:`simulation.simulate`: the control system
(:class:`~simulation.flight_control.ControlSystem`) is stepped in Python and the plant's
compiled RK4 step (:meth:`models.vehicle.Vehicle.compiled_step`) is called once per period. The
fused engine (:mod:`simulation.fused`) flies the same loop as generated C and is checked
against this one.
"""

from __future__ import annotations

import math

import numpy as np
from tqdm import tqdm

from models.vehicle import Vehicle

from .flight import Flown, SimulationConfig, Tabulated
from .flight_control import ControlSystem
from .loss import LossCriteria, LossReason, first_loss

__all__ = ["fly_stepwise"]


def fly_stepwise(vehicle: Vehicle, system: ControlSystem, config: SimulationConfig,
                  run: Tabulated, loss: LossCriteria) -> Flown:
    """The stepwise engine: one Python iteration per control period."""
    t, n, dt, m = run.t, run.n, run.dt, vehicle.n_motors
    ref, reported, report_changes = run.ref, run.reported, run.report_changes
    stuck_mask, stuck_value, any_stuck = run.stuck_mask, run.stuck_value, run.any_stuck
    meas_noise, noisy = run.meas_noise, run.noisy
    act_noise, act_noisy = run.act_noise, run.act_noisy
    max_tilt = loss.max_tilt
    x = run.x0.copy()
    u_prev = x[12:].copy()

    states = np.empty((n, vehicle.n_states))
    commands = np.empty((n, m))
    applied = np.empty((n, m))
    invalid = np.zeros(n, dtype=bool)

    # The plant step's flat input is [x, u, l_c, d, theta, dt]; the time-only part is tabulated.
    plant = vehicle.compiled_step(config.substeps, compiled=config.compiled)
    nx = vehicle.n_states
    held = np.column_stack([run.health, run.dist, run.theta, np.full(n, dt)])
    flat_in = np.empty(nx + m + held.shape[1])
    # Finite checks as dot products with ones: a NaN or inf anywhere makes them non-finite, at
    # a fraction of the cost of ndarray.sum() for these short vectors.
    ones_m, ones_x = np.ones(m), np.ones(nx)
    system.start(n, float(t[0]), x[:12] + meas_noise[0], ref[0], m)
    step, tell = system.step, system.set_health
    completed, lost_at, reason = True, None, None
    bar = tqdm(total=n, disable=not config.progress, desc="simulate", unit="step",
               mininterval=0.5)
    k = 0
    for k in range(n):
        states[k] = x
        if report_changes[k]:
            tell(reported[k])
        measurement = x[:12] + meas_noise[k] if noisy else x[:12]
        command, valid = step(k, float(t[k]), measurement, ref[k], u_prev)
        command = np.asarray(command, dtype=float)
        if command.shape != (m,) or not math.isfinite(command.dot(ones_m)):
            # Inside the loop a bad command is flagged and the previous one held.
            valid = False
            command = u_prev
        invalid[k] = not valid
        commands[k] = command
        u_apply = np.where(stuck_mask[k], stuck_value[k], command) if any_stuck[k] else command
        if act_noisy:
            u_apply = u_apply + act_noise[k]  # zero on a stuck motor (tabulated so)
        applied[k] = u_apply
        flat_in[:nx] = x
        flat_in[nx:nx + m] = u_apply
        flat_in[nx + m:] = held[k]
        x = plant.call_flat(flat_in).copy()
        u_prev = command
        if not (math.isfinite(x.dot(ones_x)) and abs(x[6]) < max_tilt and abs(x[7]) < max_tilt):
            completed, lost_at = False, float(t[k] + dt)
            reason = LossReason.TILT if math.isfinite(x.dot(ones_x)) else LossReason.NON_FINITE
            break
        if k % 1000 == 999:
            bar.update(1000)
    bar.update(n - bar.n)
    bar.close()
    end = n if completed else k + 1
    # Ground and envelope on the stored trajectory: its first violation is the one the loop
    # would have stopped at (what comes later does not change what came before).
    found = first_loss(loss, states[:end], ref[:end])
    if found is not None and found[0] < end:
        end = max(found[0], 1)
        completed, lost_at, reason = False, float(t[found[0]]), found[1]
    return Flown(states=states, commands=commands, applied=applied, invalid=invalid, end=end,
                 completed=completed, lost_at=lost_at, reason=reason,
                 signals=system.log(end))
