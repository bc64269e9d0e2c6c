"""Linear quadratic regulators: a generic gain and the LQRCA virtual controller of Chapter 6.

:func:`lqr_gain` solves the continuous algebraic Riccati equation for any stabilisable pair.
:func:`lqrca_law` is the LQR with integral action that the thesis compares ASMCA with in
Section 6.4 (LQRCA); the thesis refers to [21] for its gains, which it does not print.

LQRCA design
------------
The design model is the CasADi linearisation of the plant at hover
(:func:`models.trim.linearize_rigid_body`, virtual control as input), restricted to the eight
states ``[z, z', phi, p, theta, q, psi, r]`` of the height and attitude channels (at hover
with ``psi = 0`` they do not depend on ``x, y`` or their rates) and augmented by the integrals
of the four tracking errors, ``xi' = [e_z, e_phi, e_theta, e_psi]``. The control is

    nu = nu_hover + B_a^-1 x_d'' - K [x_tilde; xi]

with ``x_tilde`` the tracking error of the transformed state (6-6) (Euler-angle rates, equal to
the body rates at hover), ``B_a`` the (diagonal) rows of the linearised input matrix for the
four accelerations (``1/m``, ``1/I_xx``, ``1/I_yy``, ``1/I_zz``), so that the feedforward is
``(m z_d'', I_xx phi_d'', I_yy theta_d'', I_zz psi_d'')``, and ``K`` the LQR gain. The
integrals are discretised with forward Euler and start at 0.

Default weights (:func:`triple_pole_weights`): per channel, with the acceleration
``a = b nu`` (``b`` from ``B_a``), the cost
``int (omega^6 xi^2 + 3 omega^4 e^2 + 3 omega^2 e'^2 + a^2) dt``, i.e.
``Q_i = diag(3 omega^4, 3 omega^2, omega^6)`` on ``(e, e', xi)`` and ``R_i = b^2``. For the
triple integrator ``xi''' = a`` the symmetric root locus of this cost is
``(omega^2 - s^2)^3``, so all three closed-loop poles sit at ``-omega``: the LQR channel is
critically damped at the natural frequency of the SMC's sliding dynamics (6-25),
``omega = sqrt(k_i1) = 5, 10, 10, 5`` rad/s. The drag terms of the linearisation, which the
weights ignore, split each triple pole slightly (octorotor: height -5.03, -4.99 +- 0.02j; roll
and pitch -10.18, -9.91 +- 0.15j; yaw -5.35, -4.83 +- 0.27j; see :attr:`HoverLQR.poles`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg import LinAlgError, solve_continuous_are

from models.trim import hover_trim, linearize_rigid_body
from models.vehicle import Vehicle

from .base import ControllerLaw, StateLayout
from .smc_allocation import channel_state, tracking_errors

__all__ = [
    "CH6_BANDWIDTH",
    "DESIGN_STATE_NAMES",
    "DIAGNOSTICS",
    "HoverLQR",
    "default_weights",
    "hover_lqr_design",
    "is_stabilisable",
    "lqr_gain",
    "lqrca_law",
    "triple_pole_weights",
]

#: States of the LQRCA design model: the 8 channel states, then the 4 error integrals.
DESIGN_STATE_NAMES: tuple[str, ...] = (
    "z", "vz", "phi", "p", "theta", "q", "psi", "r",
    "int_z", "int_phi", "int_theta", "int_psi",
)

#: Indices of the 8 channel states in the 12 rigid-body states.
_RIGID_INDEX: tuple[int, ...] = (2, 5, 6, 9, 7, 10, 8, 11)

#: Slices of the LQRCA diagnostics vector.
DIAGNOSTICS: Mapping[str, slice] = StateLayout({"integral": 4, "v_demand": 4}).slices

#: The SMC's natural frequencies sqrt(k_i1) of Section 6.4.1, rad/s.
CH6_BANDWIDTH: tuple[float, ...] = (5.0, 10.0, 10.0, 5.0)


# --------------------------------------------------------------------------------------------
# generic LQR
# --------------------------------------------------------------------------------------------


def is_stabilisable(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> bool:
    """PBH test: ``rank [A - lambda I, B] = n`` for every eigenvalue with ``Re lambda >= 0``."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real >= -tol:
            pencil = np.hstack([A - lam * np.eye(n), B])
            if np.linalg.matrix_rank(pencil, tol=tol * max(1.0, np.abs(pencil).max())) < n:
                return False
    return True


def _check_design(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> None:
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A must be ({n}, {n}) for B of shape {B.shape}, got {A.shape}")
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"Q must be ({n}, {n}) and R ({m}, {m}), got {Q.shape}, {R.shape}")
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} must be finite")
    for name, M in (("Q", Q), ("R", R)):
        if not np.allclose(M, M.T, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(M).max())):
            raise ValueError(f"{name} must be symmetric")
    if np.linalg.eigvalsh(Q).min() < -1e-12 * max(1.0, np.abs(Q).max()):
        raise ValueError("Q must be positive semi-definite")
    if np.linalg.eigvalsh(R).min() <= 0.0:
        raise ValueError("R must be positive definite")


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Continuous-time LQR gain ``K = R^-1 B' P`` for ``x' = A x + B u``, ``u = -K x``.

    ``P`` solves the algebraic Riccati equation ``A'P + PA - PBR^-1B'P + Q = 0`` and minimises
    ``int (x'Qx + u'Ru) dt``.

    Parameters
    ----------
    A, B
        System matrices, (n, n) and (n, m).
    Q, R
        Symmetric weights, positive semi-definite (n, n) and positive definite (m, m).

    Returns
    -------
    numpy.ndarray
        (m, n) gain with ``A - B K`` Hurwitz.

    Raises
    ------
    ValueError
        For inconsistent shapes, invalid weights, a pair ``(A, B)`` that is not stabilisable,
        or weights for which no stabilising solution exists (``(Q, A)`` not detectable).
    """
    A, B, Q, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, Q, R))
    _check_design(A, B, Q, R)
    if not is_stabilisable(A, B):
        raise ValueError("(A, B) is not stabilisable: an unstable or marginal mode is "
                         "uncontrollable")
    try:
        P = solve_continuous_are(A, B, Q, R)
    except (LinAlgError, ValueError) as exc:
        raise ValueError(f"no stabilising Riccati solution: {exc}") from exc
    K = np.linalg.solve(R, B.T @ P)
    if np.linalg.eigvals(A - B @ K).real.max() >= 0.0:
        raise ValueError("the Riccati solution does not stabilise (A, B): check that every "
                         "marginal mode is weighted in Q (detectability)")
    return K


def triple_pole_weights(b: float, omega: float) -> tuple[np.ndarray, float]:
    """Weights that put the three poles of ``xi''' = b nu`` (LQR with integral) at ``-omega``.

    Returns ``Q = diag(3 omega^4, 3 omega^2, omega^6)`` on ``(e, e', xi)`` and ``R = b^2``: the
    cost on the acceleration ``b nu`` whose symmetric root locus is ``(omega^2 - s^2)^3``.
    """
    if not (np.isfinite(b) and b != 0.0 and np.isfinite(omega) and omega > 0.0):
        raise ValueError(f"need b != 0 and omega > 0, got b = {b}, omega = {omega}")
    return np.diag([3.0 * omega**4, 3.0 * omega**2, omega**6]), float(b * b)


# --------------------------------------------------------------------------------------------
# LQRCA
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HoverLQR:
    """LQR with integral action on the hover linearisation (the LQRCA design).

    Attributes
    ----------
    A, B
        Augmented design model (12 x 12, 12 x 4), states :data:`DESIGN_STATE_NAMES`.
    Q, R
        Weights used.
    K
        (4, 12) gain, ``nu = nu_hover + feedforward - K [x_tilde; xi]``.
    nu_hover
        Virtual control at hover, ``[m g, 0, 0, 0]``.
    acceleration_gain
        Diagonal of ``B_a``: ``[1/m, 1/I_xx, 1/I_yy, 1/I_zz]``.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    nu_hover: np.ndarray
    acceleration_gain: np.ndarray

    @property
    def poles(self) -> np.ndarray:
        """Closed-loop eigenvalues of ``A - B K``, sorted by real part then imaginary part."""
        eig = np.linalg.eigvals(self.A - self.B @ self.K)
        return eig[np.lexsort((eig.imag, eig.real))]


def _augmented_model(vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    trim = hover_trim(vehicle)
    linear = linearize_rigid_body(vehicle, trim.state, trim.nu)
    idx = list(_RIGID_INDEX)
    A8, B8 = linear.A[np.ix_(idx, idx)], linear.B[idx]
    C = np.zeros((4, 8))
    C[np.arange(4), [0, 2, 4, 6]] = 1.0
    A = np.block([[A8, np.zeros((8, 4))], [C, np.zeros((4, 4))]])
    B = np.vstack([B8, np.zeros((4, 4))])
    return A, B, trim.nu


def default_weights(acceleration_gain: np.ndarray,
                    bandwidth: Sequence[float] = CH6_BANDWIDTH) -> tuple[np.ndarray, np.ndarray]:
    """Block-diagonal :func:`triple_pole_weights` in the order of :data:`DESIGN_STATE_NAMES`."""
    if len(bandwidth) != 4:
        raise ValueError(f"bandwidth needs 4 values, got {len(bandwidth)}")
    Q, R = np.zeros((12, 12)), np.zeros((4, 4))
    for i, (b, omega) in enumerate(zip(acceleration_gain, bandwidth, strict=True)):
        Qi, R[i, i] = triple_pole_weights(float(b), float(omega))
        states = [2 * i, 2 * i + 1, 8 + i]
        Q[np.ix_(states, states)] = Qi
    return Q, R


def hover_lqr_design(vehicle: Vehicle, Q: np.ndarray | None = None, R: np.ndarray | None = None,
                     *, bandwidth: Sequence[float] = CH6_BANDWIDTH) -> HoverLQR:
    """The LQRCA gain; ``Q, R`` default to :func:`default_weights` for ``bandwidth``."""
    A, B, nu_hover = _augmented_model(vehicle)
    acceleration_gain = B[[1, 3, 5, 7], [0, 1, 2, 3]]
    if Q is None or R is None:
        Q_default, R_default = default_weights(acceleration_gain, bandwidth)
        Q = Q_default if Q is None else Q
        R = R_default if R is None else R
    Q, R = np.asarray(Q, dtype=float), np.asarray(R, dtype=float)
    K = lqr_gain(A, B, Q, R)
    return HoverLQR(A=A, B=B, Q=Q, R=R, K=K, nu_hover=np.asarray(nu_hover, dtype=float),
                    acceleration_gain=acceleration_gain)


def lqrca_law(vehicle: Vehicle, Q: np.ndarray | None = None, R: np.ndarray | None = None, *,
              bandwidth: Sequence[float] = CH6_BANDWIDTH, name: str = "lqrca") -> ControllerLaw:
    """LQR virtual controller with integral action for control allocation (LQRCA, Section 6.4).

    Parameters
    ----------
    vehicle
        The vehicle, linearised at hover.
    Q, R
        (12, 12) and (4, 4) weights on :data:`DESIGN_STATE_NAMES` and ``nu``; default
        :func:`default_weights` (all three poles of each channel at ``-bandwidth[i]``).
    bandwidth
        Pole locations of the default weights, rad/s (height, roll, pitch, yaw).
    name
        Function name (a C identifier).

    Returns
    -------
    ControllerLaw
        Output ``"virtual"``; state: the 4 error integrals; diagnostics :data:`DIAGNOSTICS`.
    """
    design = hover_lqr_design(vehicle, Q, R, bandwidth=bandwidth)
    t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
    s, dt = ca.SX.sym("s", 4), ca.SX.sym("dt")
    e1, e2, x2d_dot = tracking_errors(channel_state(y, vehicle), r)
    x_tilde = ca.vec(ca.horzcat(e1, e2).T)  # [e_z, e_vz, e_phi, e_p, ...]
    feedforward = x2d_dot / ca.DM(design.acceleration_gain)
    nu = ca.DM(design.nu_hover) + feedforward - ca.mtimes(ca.DM(design.K),
                                                          ca.vertcat(x_tilde, s))
    s_next = s + dt * e1
    step = ca.Function(name, [t, y, r, s, dt], [nu, s_next, ca.vertcat(s, nu)],
                       ["t", "y", "r", "s", "dt"], ["command", "s_next", "diagnostics"])

    def initial_state(y0: np.ndarray, r0: np.ndarray) -> np.ndarray:
        """The error integrals start at 0."""
        return np.zeros(4)

    return ControllerLaw(
        name=name, step=step, output="virtual", initial_state=initial_state,
        diagnostics=DIAGNOSTICS,
        parameters={"scheme": "LQRCA", "bandwidth": list(map(float, bandwidth)),
                    "Q": design.Q.tolist(), "R": design.R.tolist(), "K": design.K.tolist(),
                    "poles_real": design.poles.real.tolist(),
                    "poles_imag": design.poles.imag.tolist()},
    )
