"""Parts written outside the package fuse through the public interface alone.

An allocator and a control law defined here, subclassing nothing of rotorftc, implement the
stepwise protocols (:class:`allocation.base.AllocatorLike`, :class:`controllers.base.Controller`)
and ``fused_form()`` (:class:`allocation.base.FusedAllocation`,
:class:`controllers.base.FusedLaw`). The fused engine flies them, and the flight equals the
stepwise one bit for bit (``v_allocated`` to round-off: BLAS against the driver's loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest

from allocation.base import FusedAllocation, HealthSegment
from codegen import compile_function
from controllers.base import FusableController, FusedLaw
from models.fault_information import PerfectInformation
from models.faults import FaultSchedule
from models.references import PrefilteredSteps, Reference
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle
from simulation import FlightControlSystem, SimulationConfig, simulate


class HoverPD:
    """A PD attitude and height law with an integral on the height, as a CasADi step."""

    output = "virtual"

    def __init__(self, vehicle, dt: float) -> None:
        t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
        s, h = ca.SX.sym("s", 1), ca.SX.sym("dt")
        ref = ca.reshape(r, 3, 6).T
        mass, inertia, g = vehicle.body.mass, vehicle.body.inertia, vehicle.body.gravity
        ez = ref[2, 0] - y[2]
        thrust = mass * (g + 4.0 * ez - 3.0 * y[5] + 1.0 * s[0]) / (ca.cos(y[6]) * ca.cos(y[7]))
        torques = [inertia[i] * (100.0 * (ref[3 + i, 0] - y[6 + i]) - 20.0 * y[9 + i])
                   for i in range(3)]
        nu = ca.vertcat(thrust, *torques)
        self.function = ca.Function("outside_pd", [t, y, r, s, h],
                                    [nu, s + h * ez, ca.vertcat(ez, s[0])],
                                    ["t", "y", "r", "s", "dt"],
                                    ["command", "s_next", "diagnostics"])
        self.compiled = compile_function(self.function)
        self.dt = dt
        self._state = np.zeros(1)

    def reset(self, t0, measurement, reference) -> None:
        self._state = np.zeros(1)

    def step(self, t, measurement, reference):
        flat = np.concatenate([[t], measurement, np.asarray(reference).reshape(-1),
                               self._state, [self.dt]])
        out = self.compiled.call_flat(flat).copy()
        if np.all(np.isfinite(out[4:5])):
            self._state = out[4:5]
        return out[:4], {"height_error": out[5:6], "integral": out[6:7]}

    @property
    def state(self) -> np.ndarray:
        return self._state.copy()

    def load_state(self, state) -> None:
        self._state = np.asarray(state, dtype=float).copy()

    def fused_form(self) -> FusedLaw:
        return FusedLaw(step=self.function, dt=self.dt,
                        diagnostics={"height_error": slice(0, 1), "integral": slice(1, 2)})


@dataclass
class Result:
    u: np.ndarray
    v: np.ndarray
    status: str
    iterations: int
    saturated: np.ndarray


class ClippedPseudoInverse:
    """``u = clip(u_pref + (B L)^+ (v - B L u_pref), lo, hi)``: a CasADi allocator written here,
    its stepwise ``allocate`` doing what :class:`allocation.base.FusedAllocation` says the
    loop does."""

    def __init__(self, effectiveness: np.ndarray, umin: float, umax: float) -> None:
        self.B = np.asarray(effectiveness, dtype=float)
        k, m = self.B.shape
        self.umin, self.umax = np.full(m, umin), np.full(m, umax)
        self.u_pref = 0.5 * (self.umin + self.umax)
        self.at_limit = 1e-9 * np.maximum(1.0, self.umax - self.umin)
        v, lc = ca.SX.sym("v", k), ca.SX.sym("l_c", m)
        lo, hi = ca.SX.sym("umin", m), ca.SX.sym("umax", m)
        b_eff = ca.mtimes(ca.DM(self.B), ca.diag(lc))
        pinv = ca.mtimes(b_eff.T, ca.inv(ca.mtimes(b_eff, b_eff.T)))
        u_pref = ca.DM(self.u_pref)
        u = ca.fmin(ca.fmax(u_pref + ca.mtimes(pinv, v - ca.mtimes(b_eff, u_pref)), lo), hi)
        self.function = ca.Function("outside_alloc", [v, lc, lo, hi],
                                    [u, ca.mtimes(b_eff, u), 1.0, 1.0],
                                    ["v", "l_c", "umin", "umax"],
                                    ["u", "v_achieved", "iterations", "converged"])
        self.compiled = compile_function(self.function)
        self.set_health(np.ones(m))

    def set_health(self, l_c) -> None:
        self.health = np.asarray(l_c, dtype=float).copy()

    def allocate(self, v_d, u_prev=None) -> Result:
        v = np.asarray(v_d, dtype=float)
        b_eff = self.B * self.health
        if not np.all(np.isfinite(v)):
            u = np.clip(u_prev, self.umin, self.umax)
            return Result(u, b_eff @ u, "invalid_input", 0, np.zeros(u.size, dtype=bool))
        out = self.compiled.call_flat(np.concatenate([v, self.health, self.umin, self.umax]))
        u = np.minimum(np.maximum(out[:self.umin.size], self.umin), self.umax)
        achieved = b_eff @ u
        worst = np.max(np.abs(v - achieved))
        status = "saturated" if worst > 1e-6 and worst > 1e-6 * np.max(np.abs(v)) else "optimal"
        saturated = (u <= self.umin + self.at_limit) | (u >= self.umax - self.at_limit)
        return Result(u, achieved, status, 1, saturated)

    def _segment(self, l_c) -> HealthSegment:
        self.set_health(l_c)
        return HealthSegment(health=self.health.copy(), effectiveness=self.B * self.health,
                             lower=self.umin.copy(), upper=self.umax.copy(),
                             working=np.ones(self.health.size, dtype=bool))

    def _fallback(self, v, lo, hi, u_prev):
        raise AssertionError("the clipped pseudo-inverse never fails")

    def _resume(self, l_c, u_last) -> None:
        self.set_health(l_c)

    def fused_form(self) -> FusedAllocation:
        return FusedAllocation(
            function=self.function, umin=self.umin, umax=self.umax, u_pref=self.u_pref,
            at_limit=self.at_limit, rate_step=None, tol=1e-6, exact=False,
            segment=self._segment, fallback=self._fallback, resume=self._resume)


@pytest.fixture(scope="module")
def flights():
    vehicle = coaxial_octorotor_vehicle()
    config = SimulationConfig(duration=3.0)
    trim = hover_trim(vehicle, position=(0.0, 0.0, 1.0))
    conditions = {
        "reference": Reference(z=PrefilteredSteps((0.5,), (1.3,), initial=1.0),
                               theta=PrefilteredSteps((1.0,), (0.1,))),
        "faults": FaultSchedule.from_text(("loe:motor=2,loss=0.3,start=1.5",), 8),
        "information": PerfectInformation(), "initial_state": trim.state}

    def fly(engine):
        system = FlightControlSystem(HoverPD(vehicle, config.dt),
                                     ClippedPseudoInverse(vehicle.effectiveness, 0.0, 1.0))
        return simulate(vehicle, system, config, engine=engine, **conditions), system

    return fly("stepwise"), fly("fused")


def test_parts_written_outside_the_package_fuse(flights):
    (_, _), (fused, system) = flights
    assert isinstance(system.controller, FusableController)
    assert fused.metadata["engine"] == "fused", fused.metadata.get("engine_note")
    assert fused.metadata["completed"]
    assert abs(fused.rigid("z")[-1] - 1.3) < 0.05  # it flies: the height step is tracked


def test_the_fused_flight_of_outside_parts_equals_the_stepwise_one(flights):
    (stepwise, s_system), (fused, f_system) = flights
    for name in ("state", "command", "applied", "invalid_command"):
        np.testing.assert_array_equal(getattr(fused, name), getattr(stepwise, name), name)
    for key in ("v_demand", "alloc_status", "alloc_saturated", "height_error", "integral"):
        np.testing.assert_array_equal(fused.signals[key], stepwise.signals[key], key)
    np.testing.assert_allclose(fused.signals["v_allocated"], stepwise.signals["v_allocated"],
                               rtol=0, atol=1e-12 * np.abs(stepwise.signals["v_allocated"]).max())
    # Both engines leave the parts in the same state.
    np.testing.assert_array_equal(f_system.controller.state, s_system.controller.state)
    np.testing.assert_array_equal(f_system.allocator.health, s_system.allocator.health)
