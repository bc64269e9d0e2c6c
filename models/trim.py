"""Hover trim and linearisation by CasADi Jacobians, Section 2.1.4.

At hover with psi = 0 and no drag, the Jacobians of the rigid body with respect to its state and
the virtual control are the linear model (2-20), (2-21); a test checks this entry by entry.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import lsq_linear

from .dynamics import RIGID_STATE_NAMES
from .vehicle import Vehicle

__all__ = ["LinearModel", "Trim", "hover_trim", "linearize", "linearize_rigid_body"]


@dataclass(frozen=True)
class Trim:
    """An equilibrium of the full model.

    Attributes
    ----------
    state
        Full state (rigid body and lagged commands).
    command
        Motor commands u in [u_min, u_max].
    nu
        Virtual control B L_c u at the trim.
    health
        Health l_c the trim was computed for.
    uncertain
        [m, I_xx, I_yy, I_zz] the trim was computed for.
    """

    state: np.ndarray
    command: np.ndarray
    nu: np.ndarray
    health: np.ndarray
    uncertain: np.ndarray


@dataclass(frozen=True)
class LinearModel:
    """``x' ~ A (x - x0) + B (u - u0) + c`` about an operating point.

    ``c`` is the derivative at the operating point (zero at an equilibrium). ``affine_offset``
    gives the form ``x' = A x + B u + (c - A x0 - B u0)`` in which (2-21) is printed, whose
    offset is the gravity column.
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def affine_offset(self) -> np.ndarray:
        """``c - A x0 - B u0``."""
        return self.c - self.A @ self.x0 - self.B @ self.u0


def _health(vehicle: Vehicle, health: np.ndarray | None) -> np.ndarray:
    if health is None:
        return np.ones(vehicle.n_motors)
    lc = np.asarray(health, dtype=float).reshape(-1)
    if lc.shape != (vehicle.n_motors,):
        raise ValueError(f"health needs {vehicle.n_motors} values, got {lc.size}")
    if not np.all(np.isfinite(lc)) or np.any((lc < 0) | (lc > 1)):
        raise ValueError(f"health must lie in [0, 1], got {lc.tolist()}")
    return lc


def hover_trim(
    vehicle: Vehicle,
    *,
    position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
    health: np.ndarray | None = None,
    uncertain: np.ndarray | None = None,
) -> Trim:
    """Commands that hold the vehicle still at ``position`` with yaw ``yaw``.

    Solves ``B L_c u = [m g, 0, 0, 0]`` for the minimum-norm ``u`` (the symmetric solution of
    a healthy vehicle) and, if that violates the limits, for the bounded least-squares one.

    Raises
    ------
    ValueError
        If no command within the limits produces hover (for example a quadrotor with a failed
        motor, which cannot balance yaw and attitude at once).
    """
    lc = _health(vehicle, health)
    theta = vehicle.nominal_uncertain if uncertain is None else np.asarray(uncertain, float)
    if theta.shape != (4,) or not np.all(np.isfinite(theta)) or np.any(theta <= 0):
        raise ValueError(f"uncertain parameters [m, Ixx, Iyy, Izz] must be positive, got {theta}")
    a = vehicle.actuators
    b_eff = vehicle.effectiveness * lc
    nu = np.array([theta[0] * vehicle.body.gravity, 0.0, 0.0, 0.0])
    u = np.linalg.pinv(b_eff) @ nu
    if np.any(u < a.u_min) or np.any(u > a.u_max):
        u = lsq_linear(b_eff, nu, bounds=(a.u_min, a.u_max), method="bvls", tol=1e-14).x
    residual = b_eff @ u - nu
    if np.linalg.norm(residual) > 1e-9 * max(1.0, np.linalg.norm(nu)):
        raise ValueError(
            "hover is not attainable with health "
            f"{lc.tolist()}: best virtual-control error {residual.round(6).tolist()} "
            "(U_z, U_phi, U_theta, U_psi)"
        )
    state = np.zeros(vehicle.n_states)
    state[0:3] = position
    state[8] = yaw
    state[12:] = u
    return Trim(state=state, command=u, nu=b_eff @ u, health=lc, uncertain=theta)


def _jacobians(fn: ca.Function, args: list, wrt: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """Value and Jacobians of ``fn``'s first output with respect to inputs ``wrt``."""
    ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    out = fn(*ins)
    jac = ca.Function(
        "linearization", ins, [out, ca.jacobian(out, ins[wrt[0]]), ca.jacobian(out, ins[wrt[1]])]
    )
    value, ja, jb = jac(*args)
    return np.asarray(value).reshape(-1), np.asarray(ja), np.asarray(jb)


def linearize(
    vehicle: Vehicle,
    state: np.ndarray,
    command: np.ndarray,
    *,
    health: np.ndarray | None = None,
    disturbance: np.ndarray | None = None,
    uncertain: np.ndarray | None = None,
) -> LinearModel:
    """Linearise the full model (motor lag included) about ``(state, command)``."""
    lc = _health(vehicle, health)
    d = np.zeros(6) if disturbance is None else np.asarray(disturbance, float)
    theta = vehicle.nominal_uncertain if uncertain is None else np.asarray(uncertain, float)
    x0, u0 = np.asarray(state, float), np.asarray(command, float)
    c, A, B = _jacobians(vehicle.dynamics, [x0, u0, lc, d, theta], (0, 1))
    names = (*RIGID_STATE_NAMES, *(f"u*{i + 1}" for i in range(vehicle.n_motors)))
    return LinearModel(A, B, c, x0, u0, names,
                       tuple(f"u{i + 1}" for i in range(vehicle.n_motors)))


def linearize_rigid_body(
    vehicle: Vehicle,
    state: np.ndarray,
    nu: np.ndarray,
    *,
    residual_speed: float = 0.0,
    uncertain: np.ndarray | None = None,
) -> LinearModel:
    """Linearise the rigid body with the virtual control as input, the form of (2-21)."""
    theta = vehicle.nominal_uncertain if uncertain is None else np.asarray(uncertain, float)
    x0, u0 = np.asarray(state, float)[:12], np.asarray(nu, float)
    args = [x0, u0, residual_speed, np.zeros(6), theta]
    c, A, B = _jacobians(vehicle.rigid_body, args, (0, 1))
    return LinearModel(A, B, c, x0, u0, RIGID_STATE_NAMES, ("U_z", "U_phi", "U_theta", "U_psi"))
