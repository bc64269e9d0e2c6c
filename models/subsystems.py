"""Affine subsystem forms that the controllers of Chapters 4 to 6 are designed on.

They are not written again: each is extracted by CasADi (Jacobians and substitution) from the
same equations of :mod:`models.dynamics` that the simulated plant uses, so the design models and
the plant cannot drift apart.

``attitude_affine_function``
    (4-2) to (4-11): x1 = (phi, theta, psi), x2 = (p, q, r),
    ``x1'' = F(x1, x2) + H(x1, x2) nu_m + d`` with nu_m = (U_phi, U_theta, U_psi) = B_u L_c u.
``channel_affine_function``
    (6-6) to (6-11), and (5-1) for its attitude channels: per channel i (height, roll, pitch,
    yaw) ``x_{2i}' = f_i(x) + h_i nu_i + d_i`` in the small-angle form of (6-1).
"""

from __future__ import annotations

import casadi as ca

from .dynamics import (
    body_angular_acceleration,
    euler_rate_matrix,
    gyroscopic_torque,
    rotational_drag_torque,
    translational_acceleration,
)
from .vehicle import Vehicle

__all__ = ["CHANNEL_STATE_NAMES", "attitude_affine_function", "channel_affine_function"]

#: The transformed state of (6-6).
CHANNEL_STATE_NAMES: tuple[str, ...] = (
    "z", "vz", "phi", "phi_dot", "theta", "theta_dot", "psi", "psi_dot",
)


def attitude_affine_function(vehicle: Vehicle) -> ca.Function:
    """``(x1, x2, Omega, tau_d, theta) -> (F, H, d)`` of (4-10), (4-11).

    ``F = h1' x2 + h1 f2`` and ``H = h1 h2`` as in (4-11); ``d = h1 h2 (M_g + M_f + tau_d)``
    collects the gyroscopic torque, the rotational drag and external torques of (4-8). The
    thesis adds d of (4-5) to (4-10) without the factor h1 (docs/theory.md).
    """
    body = vehicle.body
    x1, x2 = ca.SX.sym("x1", 3), ca.SX.sym("x2", 3)
    omega, tau_d, theta = ca.SX.sym("Omega"), ca.SX.sym("tau_d", 3), ca.SX.sym("theta", 4)
    nu_m, tau_extra = ca.SX.sym("nu_m", 3), ca.SX.sym("tau_extra", 3)
    h1 = euler_rate_matrix(x1)
    euler_rates = ca.mtimes(h1, x2)
    rate_dot = body_angular_acceleration(x2, nu_m + tau_extra, theta[1:4])
    # x1'' = (d h1/dt) x2 + h1 x2', with d h1/dt x2 = (d(h1 x2)/d x1) x1' at fixed x2.
    euler_acc = ca.jtimes(euler_rates, x1, euler_rates) + ca.mtimes(h1, rate_dot)
    zero3 = ca.DM.zeros(3)
    F = ca.substitute(euler_acc, ca.vertcat(nu_m, tau_extra), ca.vertcat(zero3, zero3))
    H = ca.jacobian(euler_acc, nu_m)
    torque = gyroscopic_torque(x2, omega, body) + rotational_drag_torque(euler_rates, body) + tau_d
    d = ca.mtimes(ca.jacobian(euler_acc, tau_extra), torque)
    return ca.Function(
        f"{vehicle.name}_attitude_affine", [x1, x2, omega, tau_d, theta], [F, H, d],
        ["x1", "x2", "Omega", "tau_d", "theta"], ["F", "H", "d"],
    )


def channel_affine_function(vehicle: Vehicle) -> ca.Function:
    """``(x, Omega, d_ext, theta) -> (f, h, d)`` of (6-7) to (6-10).

    ``x`` is the transformed state (6-6). ``f = [-g, f_2, f_3, f_4]`` with the Coriolis terms of
    (6-8) to (6-10), ``h = [cos phi cos theta / m, 1/I_xx, 1/I_yy, 1/I_zz]`` and ``d`` collects
    the drag, the gyroscopic torque and the external disturbance ``d_ext`` (force, navigation
    frame; torque, body frame), so that ``x_{2i}' = f_i + h_i nu_i + d_i`` for the small-angle
    model (6-1). Its attitude channels are (5-1).
    """
    body = vehicle.body
    x = ca.SX.sym("x", 8)
    omega, d_ext, theta = ca.SX.sym("Omega"), ca.SX.sym("d_ext", 6), ca.SX.sym("theta", 4)
    nu = ca.SX.sym("nu", 4)
    force, torque_extra = ca.SX.sym("force", 3), ca.SX.sym("torque_extra", 3)
    euler = ca.vertcat(x[2], x[4], x[6])
    euler_rates = ca.vertcat(x[3], x[5], x[7])
    velocity = ca.vertcat(0.0, 0.0, x[1])
    vz_dot = translational_acceleration(euler, nu[0], velocity, theta[0], force,
                                        body.without_drag())[2]
    rate_dot = body_angular_acceleration(euler_rates, nu[1:4] + torque_extra, theta[1:4])
    acc = ca.vertcat(vz_dot, rate_dot)
    extra = ca.vertcat(force, torque_extra)
    zeros = ca.DM.zeros(10)
    f = ca.substitute(acc, ca.vertcat(nu, extra), zeros)
    h = ca.diag(ca.jacobian(acc, nu))
    drag_force = ca.vertcat(0.0, 0.0, -body.translational_drag[2] * x[1])
    torque = (gyroscopic_torque(euler_rates, omega, body)
              + rotational_drag_torque(euler_rates, body))
    d = ca.mtimes(ca.jacobian(acc, extra), ca.vertcat(drag_force, torque) + d_ext)
    return ca.Function(
        f"{vehicle.name}_channel_affine", [x, omega, d_ext, theta], [f, h, d],
        ["x", "Omega", "d_ext", "theta"], ["f", "h", "d"],
    )
