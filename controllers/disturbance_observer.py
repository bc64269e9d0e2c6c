"""Nonlinear disturbance observer of Section 4.4: (4-38) to (4-42), for the Chapter 4 laws.

The attitude rates obey (4-38) ``x2' = f2(x2) + h2 nu_m + d`` with ``x2 = (p, q, r)`` the body
rates (the measured rate states), ``f2`` the gyroscopic coupling of Euler's equation (4-6),
``h2 = diag(1 / I)`` (4-7) and ``nu_m = B_u L_c u`` the torques of the motors. The observer
(4-39), (4-40) is

    z' = -l z - l (p + f2 + h2 nu_m),     d_hat = z + p,     l = dp / dx2,

and for a constant ``d`` its error ``e_d = d - d_hat`` obeys ``e_d' = -l e_d`` (4-42). The
thesis gives neither ``p`` nor ``l``. Chosen here (``docs/theory.md``, "Chapter 4
controllers", "Disturbance observer"): ``p = l x2`` with ``l = diag(l_1, l_2, l_3)``, so ``l`` is
the constant per-axis observer gain, the error decays as ``exp(-l_i t)`` on each body axis, and
``d_hat(t0) = 0`` sets ``z(t0) = -l x2(t0)``. ``f2`` and ``h2`` are taken at the nominal inertia;
everything the nominal model does not contain (drag, the gyroscopic torque of the rotors,
external torques, an inertia error, a loss of effectiveness) is part of ``d``.

The torque input
----------------
(4-38) has no actuator dynamics, but the motors follow the command through the first-order lag
(2-11), (2-12). The torque the rate states respond to is ``B_u u*`` with ``u*`` the lagged
command, not ``B_u u``. Fed the command (``torque_input="command"``, (4-39) as printed), the
observer takes the lag's transient ``h2 B_u (u* - u)`` for a disturbance and the law cancels it.
In closed loop that reshapes the actuator as ``w (s + l) / (s^2 + w s + l w)``
(:func:`commanded_input_actuator_poles`): for ``l`` above ``w / 2`` it rings, and at 15 rad/s it
destabilises loops that are stable without the observer. By default (``"lag_model"``) the
observer is fed ``B_u u_m``, with ``u_m`` the command passed through a model of the lag inside
the controller (:func:`lag_model_step`). Then ``d_hat`` sees the disturbance only, whatever
``l``, and the nominal loop is unchanged.

Discretisation: ``z`` by forward Euler over the control period ``dt``. For a constant ``d`` and
a constant ``x2'`` over each period, as for an open-loop plant at constant torque, the error is
exactly ``e_d(k+1) = (1 - l dt) e_d(k)``. ``u_m`` is advanced exactly for the held command
(zero-order hold, as the simulator applies it): ``u_m(k+1) = sat(u_k) + (u_m(k) - sat(u_k))
exp(-w dt)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

from models.dynamics import body_angular_acceleration, euler_rate_matrix
from models.parameters import ActuatorParams
from models.validation import positive, positive_vector
from models.vehicle import Vehicle

__all__ = [
    "TORQUE_INPUTS",
    "DisturbanceObserver",
    "ObserverGains",
    "commanded_input_actuator_poles",
    "initial_observer_state",
    "lag_model_step",
    "observer_estimate",
    "observer_function",
    "observer_step",
]

TorqueInput = Literal["lag_model", "command"]
#: What the observer takes as the motors' torque (module docstring, "The torque input").
TORQUE_INPUTS: tuple[str, ...] = ("lag_model", "command")

Symbolic = ca.SX | ca.MX


@dataclass(frozen=True)
class ObserverGains:
    """Gains of the nonlinear disturbance observer (4-39), (4-40).

    Parameters
    ----------
    gain
        ``l_i`` of ``p = l x2`` on the body axes (roll, pitch, yaw), rad/s: the decay rate of
        the estimation error (4-42). Default 10 rad/s on each axis: the natural frequency of
        the roll and pitch sliding motion, below the 15 rad/s motors of Table 3.1 (the
        estimate cannot be acted on faster than the motors respond).
    torque_input
        ``"lag_model"`` (default): the torque of the command passed through the controller's
        model of the motor lag; ``"command"``: the command itself, as (4-39) is printed.
    """

    gain: tuple[float, float, float] = (10.0, 10.0, 10.0)
    torque_input: TorqueInput = "lag_model"

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain", positive_vector("gain", self.gain, 3, "roll, pitch, yaw"))
        if self.torque_input not in TORQUE_INPUTS:
            raise ValueError(f"torque_input must be one of {', '.join(TORQUE_INPUTS)}, got "
                             f"{self.torque_input!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {**asdict(self), "gain": list(self.gain)}


def observer_estimate(z: Symbolic, x2: Symbolic, gain: Symbolic) -> Symbolic:
    """``d_hat = z + p`` of (4-39) with ``p = l x2``: it does not depend on the torque, so a law
    can use it before its command is known."""
    return z + gain * x2


def observer_step(z: Symbolic, x2: Symbolic, torque: Symbolic, inertia: Symbolic,
                  gain: Symbolic, dt: Symbolic) -> tuple[Symbolic, Symbolic]:
    """``(d_hat, z_next)`` of (4-39) with ``p = l x2``, one forward-Euler period.

    Parameters
    ----------
    z
        Observer state (3).
    x2
        Measured body rates (p, q, r), rad/s.
    torque
        Motor torques ``nu_m`` (N m) over the period: ``B_u u_m`` or ``B_u u``.
    inertia
        Nominal ``(I_xx, I_yy, I_zz)`` of ``f2`` (4-6) and ``h2`` (4-7).
    gain
        ``l`` (3), rad/s.
    dt
        Control period, s.
    """
    drift = body_angular_acceleration(x2, ca.DM.zeros(3), inertia)  # f2 of (4-6)
    p = gain * x2
    d_hat = observer_estimate(z, x2, gain)
    z_dot = -gain * z - gain * (p + drift + torque / inertia)
    return d_hat, z + dt * z_dot


def initial_observer_state(x2: np.ndarray, gain: tuple[float, ...]) -> np.ndarray:
    """``z(t0) = -l x2(t0)``: the estimate starts at ``d_hat(t0) = 0``."""
    return -np.asarray(gain, dtype=float) * np.asarray(x2, dtype=float).reshape(3)


def lag_model_step(u_model: Symbolic, command: Symbolic, actuators: ActuatorParams,
                   dt: Symbolic) -> Symbolic:
    """The controller's model of the motor lag (2-11), (2-12) over one held period.

    ``u_m(k+1) = sat(u_k) + (u_m(k) - sat(u_k)) exp(-w dt)``: the exact solution of
    ``u_m' = w (sat(u) - u_m)`` for the command held over ``dt``, with the ESC's saturation
    to ``[u_min, u_max]`` (``models.dynamics.motor_lag``).
    """
    held = ca.fmin(ca.fmax(command, actuators.u_min), actuators.u_max)
    return held + (u_model - held) * ca.exp(-actuators.bandwidth * dt)


class DisturbanceObserver:
    """The observer (4-39) to (4-42) as a part of a sliding-mode law with a state of its own
    (a :class:`~controllers.sliding_mode.StateHook`): the Chapter 4 laws with an observer.

    Its state is ``observer`` (``z``, 3) and, with the lag model, ``nu_model`` (the lag model's
    commands stored as the virtual control ``E u_m`` they produce: ``E`` is invertible, so at
    hover each entry belongs to one channel, as :mod:`controllers.analysis` expects of the
    plant's own lag states).

    Parameters
    ----------
    vehicle
        The plant (nominal inertia, effectiveness ``E``, motor lag).
    gains
        :class:`ObserverGains`.
    pinv
        ``E^+``, the law's map from virtual control to motor commands.
    """

    def __init__(self, vehicle: Vehicle, gains: ObserverGains, pinv: np.ndarray) -> None:
        self.vehicle = vehicle
        self.gains = gains
        self.pinv = np.asarray(pinv, dtype=float)
        self.lag_model = gains.torque_input == "lag_model"

    @property
    def sizes(self) -> dict[str, int]:
        """``observer`` (3), then ``nu_model`` (4) with the lag model."""
        return {"observer": 3, **({"nu_model": 4} if self.lag_model else {})}

    def estimate(self, state: dict[str, Symbolic], euler: Symbolic, x2: Symbolic
                 ) -> tuple[Symbolic, Symbolic]:
        """``(d_hat, compensation)``: the estimate of (4-39) (body axes) and what the law
        (4-43) subtracts per channel ``(phi, theta, psi, z)``: ``h1 d_hat`` (the ``d`` of (4-38)
        acts on ``x2'``; in ``x1''`` it is ``h1 d``, ``docs/theory.md``), none on the height."""
        d_hat = observer_estimate(state["observer"], x2, ca.DM(self.gains.gain))
        h1 = euler_rate_matrix(euler) if self.vehicle.form == "full" else ca.DM.eye(3)
        return d_hat, ca.vertcat(ca.mtimes(h1, d_hat), 0.0)

    def advance(self, law: Any, x2: Symbolic, command: Symbolic) -> None:
        """The observer's next state (and the lag model's) for the law's ``command``.

        The torques the observer takes the rates to respond to ("The torque input" above):
        the lag model's, or the command's as (4-39) is printed.
        """
        e_mat = self.vehicle.effectiveness
        state = law.state
        torque = (state["nu_model"][1:4] if self.lag_model
                  else ca.mtimes(ca.DM(e_mat[1:4]), command))
        _, z_next = observer_step(state["observer"], x2, torque,
                                  ca.DM(self.vehicle.body.inertia), ca.DM(self.gains.gain),
                                  law.dt)
        law.set_next("observer", z_next)
        if self.lag_model:
            u_model = ca.mtimes(ca.DM(self.pinv), state["nu_model"])
            law.set_next("nu_model", ca.mtimes(ca.DM(e_mat), lag_model_step(
                u_model, command, self.vehicle.actuators, law.dt)))

    def initial_state(self, y0: np.ndarray, r0: np.ndarray,
                      command: Any) -> dict[str, np.ndarray]:
        """``d_hat(t0) = 0`` and the lag model at the first command (which does not depend on
        the lag model's state: one evaluation gives it)."""
        z0 = initial_observer_state(y0[9:12], self.gains.gain)
        if not self.lag_model:
            return {"observer": z0}
        a = self.vehicle.actuators
        first = command({"observer": z0})
        return {"observer": z0,
                "nu_model": self.vehicle.effectiveness @ np.clip(first, a.u_min, a.u_max)}


def observer_function(vehicle: Vehicle, gains: ObserverGains | None = None) -> ca.Function:
    """``ndob(z, x2, torque, dt) -> (d_hat, z_next)``: (4-39) for ``vehicle``'s nominal inertia.

    The observer alone, for tests and open-loop use; the Chapter 4 laws build the same
    expressions into their step.
    """
    gains = gains if gains is not None else ObserverGains()
    z, x2, torque, dt = (ca.SX.sym(n, k) for n, k in (("z", 3), ("x2", 3), ("torque", 3),
                                                       ("dt", 1)))
    d_hat, z_next = observer_step(z, x2, torque, ca.DM(vehicle.body.inertia),
                                  ca.DM(gains.gain), dt)
    return ca.Function(f"{vehicle.name}_ndob", [z, x2, torque, dt], [d_hat, z_next],
                       ["z", "x2", "torque", "dt"], ["d_hat", "z_next"])


def commanded_input_actuator_poles(motor_bandwidth: float, gain: float) -> np.ndarray:
    """Poles of the actuator as the commanded-input observer reshapes it.

    With the observer fed the command ``tau_c`` while the airframe feels the lagged
    ``tau_a = w / (s + w) tau_c``, ``d_hat = l / (s + l) (d + (tau_a - tau_c) / I)``. A law
    ``tau_c = tau_n - I d_hat`` then gives ``tau_a = w (s + l) / (s^2 + w s + l w) tau_n`` (and
    ``-l w / (s^2 + w s + l w) I d`` from the disturbance): natural frequency ``sqrt(l w)``,
    damping ``sqrt(w / l) / 2``, below 0.707 for ``l > w / 2``.

    Parameters
    ----------
    motor_bandwidth
        ``w``, rad/s.
    gain
        ``l``, rad/s.
    """
    w, l_ = positive("motor_bandwidth", motor_bandwidth), positive("gain", gain)
    return np.roots([1.0, w, l_ * w])
