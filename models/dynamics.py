"""Equations of motion of a multirotor as CasADi expressions, Chapter 2.

Each equation of the thesis is written once here, as a function of CasADi symbols (``SX`` or
``MX``), and everything else (the vehicle model, its RK4 step, the linearisation, the affine
subsystem forms of Chapters 4 to 6 and the generated C) is assembled from these functions.

State of the full model (``form="full"``), 0-based slices in ``STATE_SLICES``::

    [x_e, y_e, z_e,  x_e', y_e', z_e',  phi, theta, psi,  p, q, r,  u*_1 .. u*_m]

position and velocity in the navigation frame (z up), Euler angles, body rates (2-4), and the
lagged motor commands of (2-12). The small-angle form (``form="small_angle"``) of (5-1) and (6-1)
replaces the body rates by the Euler-angle rates.

Sign conventions and every deviation from the printed equations are recorded in
``docs/theory.md``.
"""

from __future__ import annotations

from typing import Literal

import casadi as ca

from .parameters import ActuatorParams, RigidBodyParams

__all__ = [
    "RIGID_STATE_NAMES",
    "STATE_SLICES",
    "ModelForm",
    "body_angular_acceleration",
    "euler_rate_matrix",
    "euler_rates",
    "gyroscopic_torque",
    "motor_lag",
    "rigid_body_rhs",
    "rotation_matrix",
    "rotational_drag_torque",
    "rotor_speed_residual",
    "translational_acceleration",
    "virtual_control",
]

ModelForm = Literal["full", "small_angle"]

#: Names of the 12 rigid-body states (the motor states follow).
RIGID_STATE_NAMES: tuple[str, ...] = (
    "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
)

#: Slices of the state vector.
STATE_SLICES: dict[str, slice] = {
    "position": slice(0, 3),
    "velocity": slice(3, 6),
    "euler": slice(6, 9),
    "rates": slice(9, 12),
    "rigid": slice(0, 12),
}

Symbolic = ca.SX | ca.MX


def rotation_matrix(euler: Symbolic) -> Symbolic:
    """Body-to-navigation rotation R_B^I = R(psi, z) R(theta, y) R(phi, x), (2-1)."""
    phi, theta, psi = euler[0], euler[1], euler[2]
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    cp, sp = ca.cos(psi), ca.sin(psi)
    # Row 2, column 2 is printed "sin psi sin theta sin psi + ..." in the thesis; the product
    # of the three rotations gives sin phi sin theta sin psi (docs/theory.md).
    return ca.vertcat(
        ca.horzcat(ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
        ca.horzcat(ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        ca.horzcat(-st, sf * ct, cf * ct),
    )


def euler_rate_matrix(euler: Symbolic) -> Symbolic:
    """T_B^I mapping body rates to Euler-angle rates, (2-3) and h_1 of (4-3)."""
    phi, theta = euler[0], euler[1]
    cf, sf = ca.cos(phi), ca.sin(phi)
    tt, sec = ca.tan(theta), 1.0 / ca.cos(theta)
    return ca.vertcat(
        ca.horzcat(1.0, sf * tt, cf * tt),
        ca.horzcat(0.0, cf, -sf),
        ca.horzcat(0.0, sf * sec, cf * sec),
    )


def euler_rates(euler: Symbolic, rates: Symbolic, form: ModelForm = "full") -> Symbolic:
    """Euler-angle rates from the rate states: ``T_B^I [p, q, r]`` of (2-3), (2-4) for the full
    model; in the small-angle form of (5-1), (6-1) the rate states already are Euler rates."""
    if form not in ("full", "small_angle"):
        raise ValueError(f"form must be 'full' or 'small_angle', got {form!r}")
    return ca.mtimes(euler_rate_matrix(euler), rates) if form == "full" else rates


def translational_acceleration(
    euler: Symbolic,
    thrust: Symbolic,
    velocity: Symbolic,
    mass: Symbolic,
    force: Symbolic,
    body: RigidBodyParams,
    lateral: Symbolic | None = None,
) -> Symbolic:
    """Acceleration in the navigation frame, (2-7) and (2-8).

    ``X'' = [0, 0, -g] + (R e_3 U_z - K v + F_d) / m`` with ``K = diag(K1, K2, K3)`` and an
    external force ``F_d`` (navigation frame) that carries wind and other disturbances. With
    ``lateral`` (the body-frame ``(F_x, F_y)`` of tilted rotors) the rotors' force is
    ``R (F_x, F_y, U_z)``.
    """
    drag = ca.vertcat(*body.translational_drag)
    gravity = ca.vertcat(0.0, 0.0, -body.gravity)
    if lateral is None:
        thrust_force = rotation_matrix(euler)[:, 2] * thrust
    else:
        thrust_force = ca.mtimes(rotation_matrix(euler), ca.vertcat(lateral[0], lateral[1],
                                                                    thrust))
    return gravity + (thrust_force - drag * velocity + force) / mass


def gyroscopic_torque(rates: Symbolic, residual_speed: Symbolic, body: RigidBodyParams) -> Symbolic:
    """Gyroscopic torque of the spinning rotors M_g, (2-9).

    ``M_g = -omega x h_r`` with the rotors' angular momentum ``h_r = -I_r Omega e_3``, where
    ``Omega = sum s_i Omega_i`` and ``s_i = +1`` for clockwise rotors. This gives
    ``I_r Omega [q, -p, 0]``; the thesis prints the opposite sign (docs/theory.md).
    """
    p, q = rates[0], rates[1]
    return body.rotor_inertia * residual_speed * ca.vertcat(q, -p, 0.0)


def rotational_drag_torque(euler_rates: Symbolic, body: RigidBodyParams) -> Symbolic:
    """Rotational drag M_f = -[K4 L_d phi', K5 L_d theta', K6 psi'], (2-9)."""
    k4, k5, k6 = body.rotational_drag
    scale = ca.vertcat(k4 * body.arm_length, k5 * body.arm_length, k6)
    return -scale * euler_rates


def body_angular_acceleration(rates: Symbolic, torque: Symbolic, inertia: Symbolic,
                              products: tuple[float, float, float] | None = None) -> Symbolic:
    """Euler's rotation equation omega' = I^-1 (tau - omega x I omega), (2-5) and (2-10).

    ``inertia`` is the diagonal; ``products`` (J_xy, J_xz, J_yz), if any is nonzero, the
    off-diagonal entries of the tensor (a vehicle without principal body axes)."""
    if products is None or not any(products):
        return (torque - ca.cross(rates, inertia * rates)) / inertia
    jxy, jxz, jyz = products
    J = ca.vertcat(ca.horzcat(inertia[0], jxy, jxz), ca.horzcat(jxy, inertia[1], jyz),
                   ca.horzcat(jxz, jyz, inertia[2]))
    return ca.solve(J, torque - ca.cross(rates, ca.mtimes(J, rates)))


def virtual_control(effectiveness: Symbolic, health: Symbolic, lagged: Symbolic) -> Symbolic:
    """Virtual control nu = B L_c u*, (2-18) with faults as in (4-12) and (6-4)."""
    return ca.mtimes(effectiveness, health * lagged)


def rotor_speed_residual(
    lagged: Symbolic, health: Symbolic, spin: Symbolic, actuators: ActuatorParams
) -> Symbolic:
    """Signed sum of rotor speeds Omega = sum s_i Omega_i, below (2-10).

    Rotor speed is taken proportional to the lagged command and to health
    (``Omega_i = Omega_max l_ci u*_i``: a failed motor is stopped), an assumption recorded in
    docs/theory.md; the term only feeds the small gyroscopic torque.
    """
    return actuators.max_speed * ca.dot(spin, health * lagged)


def motor_lag(command: Symbolic, lagged: Symbolic, actuators: ActuatorParams) -> Symbolic:
    """First-order motor lag u*' = omega (sat(u) - u*), (2-11) and (2-12).

    The command saturates at [u_min, u_max] first, as the ESC does.
    """
    saturated = ca.fmin(ca.fmax(command, actuators.u_min), actuators.u_max)
    return actuators.bandwidth * (saturated - lagged)


def rigid_body_rhs(
    state: Symbolic,
    nu: Symbolic,
    residual_speed: Symbolic,
    disturbance: Symbolic,
    uncertain: Symbolic,
    body: RigidBodyParams,
    form: ModelForm = "full",
    lateral: Symbolic | None = None,
) -> Symbolic:
    """Time derivative of the 12 rigid-body states for a virtual control nu (and, for tilted
    rotors, the body-frame lateral force ``lateral = (F_x, F_y)`` they add).

    Parameters
    ----------
    state
        12 rigid-body states (see module docstring).
    nu
        Virtual control (U_z, U_phi, U_theta, U_psi), N and N m.
    residual_speed
        Omega of (2-10), rad/s.
    disturbance
        (F_x, F_y, F_z) in the navigation frame (N) and (tau_x, tau_y, tau_z) in the body frame
        (N m).
    uncertain
        (m, I_xx, I_yy, I_zz): the parameters that payloads and uncertainty change.
    body
        Fixed parameters (drag, rotor inertia, gravity).
    form
        ``"full"``: (2-4), (2-8), (2-10) with body rates. ``"small_angle"``: (5-1), (6-1), in
        which the Euler-angle rates replace the body rates (T_B^I = I).
    """
    velocity = state[3:6]
    euler = state[6:9]
    rates = state[9:12]
    mass, inertia = uncertain[0], uncertain[1:4]
    euler_rate = euler_rates(euler, rates, form)
    accel = translational_acceleration(euler, nu[0], velocity, mass, disturbance[0:3], body,
                                       lateral)
    torque = (
        nu[1:4]
        + gyroscopic_torque(rates, residual_speed, body)
        + rotational_drag_torque(euler_rate, body)
        + disturbance[3:6]
    )
    rate_dot = body_angular_acceleration(rates, torque, inertia, body.products_of_inertia)
    return ca.vertcat(velocity, accel, euler_rate, rate_dot)
