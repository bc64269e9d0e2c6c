"""Integral sliding-mode controllers of Chapter 3: NSMC (3-27) and ASMC (3-29) to (3-39).

Both laws act on the design model (3-1) ``x'' = A x + B0 u + c``, taken from the CasADi hover
linearisation of the rigid body, with the integral sliding surface (3-11) to (3-13) and the
boundary layer (3-26), discretised by forward Euler; :class:`PositionLoop` is the PD outer loop
of Remark 3.9. The derivations, the consistent forms of the misprinted equations, the
adaptation gain and the motor-lag finding are in ``docs/theory.md`` ("Chapter 3 controllers").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import casadi as ca
import numpy as np

from models.dynamics import ModelForm, euler_rates
from models.trim import hover_trim, linearize_rigid_body
from models.validation import positive, positive_vector
from models.vehicle import Vehicle

from .base import ControllerLaw
from .readings import BOUNDARY_LAYER
from .sliding_mode import SlidingModeBuilder, in_layer_gain

__all__ = [
    "DOF",
    "Ch3Gains",
    "DesignModel",
    "PositionLoop",
    "asmc_law",
    "boundary_layer_poles",
    "design_model",
    "nsmc_law",
    "pseudo_inverse",
    "sliding_variable",
    "surface_integrand",
]

#: Design-model channels, the order of x in (3-1) (Section 3.3).
DOF: tuple[str, ...] = ("x", "y", "z", "phi", "theta", "psi")

#: Rigid-state indices of the channel values (position, Euler angles) ...
_VALUE_ROWS: tuple[int, ...] = (0, 1, 2, 6, 7, 8)
#: ... and of the rows whose derivative is the channels' second derivative at hover
#: (translational acceleration; body-rate derivative = Euler-angle acceleration).
_ACCEL_ROWS: tuple[int, ...] = (3, 4, 5, 9, 10, 11)

_THETA, _PHI = DOF.index("theta"), DOF.index("phi")


@dataclass(frozen=True)
class Ch3Gains:
    """Gains of Section 3.4.1, shared by NSMC and ASMC.

    Parameters
    ----------
    eta
        Reachability margin of (3-21), (3-33) (0.1); enters only those gain conditions.
    boundary_layer
        Boundary-layer width Phi of (3-26) to (3-28) (0.1), per channel.
    kc1
        Diagonal of Kc1, on the rate error in (3-13), (3-16): (4, 4, 10, 20, 20, 10).
    kc2
        Diagonal of Kc2, on the error: (4, 4, 25, 100, 100, 25).
    kc3
        Discontinuous gain Kc3 of (3-19), (3-27): (5, 5, 10, 12, 12, 10).

    Channels are ordered as :data:`DOF`.
    """

    eta: float = 0.1
    boundary_layer: float = 0.1
    kc1: tuple[float, ...] = (4.0, 4.0, 10.0, 20.0, 20.0, 10.0)
    kc2: tuple[float, ...] = (4.0, 4.0, 25.0, 100.0, 100.0, 25.0)
    kc3: tuple[float, ...] = (5.0, 5.0, 10.0, 12.0, 12.0, 10.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "eta", positive("eta", self.eta))
        object.__setattr__(self, "boundary_layer",
                           positive("boundary_layer", self.boundary_layer))
        for name in ("kc1", "kc2", "kc3"):
            object.__setattr__(self, name, positive_vector(name, getattr(self, name), len(DOF)))

    def sliding_poles(self) -> np.ndarray:
        """(6, 2) roots of ``s^2 + Kc1 s + Kc2``, the sliding motion of (3-16), per channel."""
        return np.array([np.roots([1.0, a, b]) for a, b in zip(self.kc1, self.kc2, strict=True)])


@dataclass(frozen=True)
class PositionLoop:
    """PD outer loop from the x, y reference to theta_d, phi_d (Remark 3.9, Section 3.4.3).

    Parameters
    ----------
    kp
        Position gains (x, y), 1/s^2. Default 4: the x, y entries of Kc2.
    kd
        Velocity gains (x, y), 1/s. Default 4: the x, y entries of Kc1. With kp = kd^2 / 4 the
        loop ``s^2 + kd s + kp`` is critically damped (omega_n = 2 rad/s).
    """

    kp: tuple[float, float] = (4.0, 4.0)
    kd: tuple[float, float] = (4.0, 4.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", positive_vector("kp", self.kp, 2))
        object.__setattr__(self, "kd", positive_vector("kd", self.kd, 2))


@dataclass(frozen=True)
class DesignModel:
    """The second-order design model ``x'' = A x + B0 u + c`` of (3-1), Section 3.3.

    Attributes
    ----------
    A
        (6, 6) state matrix on x = (x_e, y_e, z_e, phi, theta, psi).
    B0
        (6, m) effectiveness per unit normalised motor command.
    offset
        (6,) affine offset c, the gravity column ``(0, 0, -g, 0, 0, 0)`` at hover.
    form
        The vehicle's model form, which says whether its rate states are body or Euler rates.
    """

    A: np.ndarray
    B0: np.ndarray
    offset: np.ndarray
    form: ModelForm = "full"

    @property
    def B0_pinv(self) -> np.ndarray:
        """(m, 6) ``B0^+ = (B0' B0)^-1 B0'`` of (3-15)."""
        return pseudo_inverse(self.B0)

    @property
    def actuated(self) -> np.ndarray:
        """(6,) 1 for the channels B0 acts on (z, phi, theta, psi), 0 for x, y."""
        return np.any(self.B0 != 0.0, axis=1).astype(float)

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {"A": self.A.tolist(), "B0": self.B0.tolist(), "offset": self.offset.tolist()}


def pseudo_inverse(b0: np.ndarray) -> np.ndarray:
    """Left pseudo-inverse ``(B0' B0)^-1 B0'`` of a full-column-rank matrix, (3-15).

    Raises
    ------
    ValueError
        If ``B0`` does not have full column rank (Assumption 3.1).
    """
    b0 = np.asarray(b0, dtype=float)
    if np.linalg.matrix_rank(b0) != b0.shape[1]:
        raise ValueError(f"B0 of shape {b0.shape} must have full column rank (Assumption 3.1)")
    return np.linalg.solve(b0.T @ b0, b0.T)


def design_model(vehicle: Vehicle) -> DesignModel:
    """A, B0 and the offset of (3-1) from the CasADi hover linearisation (2-20), (2-21).

    The 12-state Jacobian of the rigid body at the hover trim is reduced to the
    second-order form: rows x'', y'', z'', p', q', r' against the position and Euler-angle
    columns (the velocity columns, drag only, are dropped since (3-1) has no ``x'`` term), and
    ``B0 = B_nu E`` with the effectiveness ``E`` per unit command. The offset is the
    linearisation's affine offset on the same rows.

    Raises
    ------
    ValueError
        If the Euler-angle rates are not the body rates at the trim (the reduction assumes
        ``T_B^I = I``, true at hover with psi = 0 in both model forms).
    """
    trim = hover_trim(vehicle)
    lin = linearize_rigid_body(vehicle, trim.state, trim.nu)
    kinematics = lin.A[np.ix_((6, 7, 8), (9, 10, 11))]
    if not np.allclose(kinematics, np.eye(3), atol=1e-12):
        raise ValueError("the Euler-angle rates are not the body rates at the trim")
    rows, cols = list(_ACCEL_ROWS), list(_VALUE_ROWS)
    return DesignModel(
        A=lin.A[np.ix_(rows, cols)],
        B0=lin.B[rows] @ vehicle.effectiveness,
        offset=lin.affine_offset[rows],
        form=vehicle.form,
    )


def boundary_layer_poles(gains: Ch3Gains, motor_bandwidth: float, *,
                         boundary_layer: str = BOUNDARY_LAYER.default) -> np.ndarray:
    """(6, 4) closed-loop poles per channel inside the boundary layer with a motor lag.

    The design model (3-1) has ``x'' = a`` for the demanded acceleration ``a``; with the
    first-order lag (2-11), (2-12) of bandwidth ``w`` the actuated channels obey
    ``x''(1 + s / w) = a``. Inside the layer, ``a = x_d'' - Kc1 e' - Kc2 e - (Kc3 / Phi) sigma``
    with ``sigma = e' + Kc1 e + Kc2 int(e)`` (the e of sigma_0 cancels against z), which gives
    ``s^4 + w s^3 + w (Kc1 + k) s^2 + w (Kc2 + k Kc1) s + w k Kc2 = 0``, ``k = Kc3 / Phi``
    (the ``"ratio"`` reading of the boundary layer; ``k = Kc3`` under ``"clip"``).

    Parameters
    ----------
    gains
        Surface and switching gains.
    motor_bandwidth
        Motor bandwidth ``w`` in rad/s (``vehicle.actuators.bandwidth``; 15 in Table 3.1).
    boundary_layer
        The reading of the boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`).

    Returns
    -------
    numpy.ndarray
        Complex poles, one row per channel of :data:`DOF` (x and y rows describe the same loop
        as if those channels were actuated).
    """
    w = positive("motor_bandwidth", motor_bandwidth)
    rows = []
    gain = in_layer_gain(gains.kc3, gains.boundary_layer, boundary_layer)
    for a, b, k in zip(gains.kc1, gains.kc2, gain, strict=True):
        rows.append(np.roots([1.0, w, w * (a + k), w * (b + k * a), w * k * b]))
    return np.array(rows)


# --------------------------------------------------------------------------------------------
# building blocks, one per equation
# --------------------------------------------------------------------------------------------


def sliding_variable(e: ca.SX, e_dot: ca.SX, z: ca.SX) -> ca.SX:
    """``sigma = sigma_0 + z`` with ``sigma_0 = e + e'``, (3-11), (3-12)."""
    return e + e_dot + z


def surface_integrand(e: ca.SX, e_dot: ca.SX, kc1: ca.DM, kc2: ca.DM) -> ca.SX:
    """``z' = -e' + Kc1 e' + Kc2 e``, (3-13) as (3-16) requires (see Deviations)."""
    return -e_dot + kc1 * e_dot + kc2 * e


def _nominal_acceleration(
    xdd_d: ca.SX, e: ca.SX, e_dot: ca.SX, x: ca.SX, model: DesignModel, gains: Ch3Gains
) -> ca.SX:
    """``v = x_d'' - Kc1 e' - Kc2 e - A x - c``: the bracket of (3-17), (3-29) with offset."""
    kc1, kc2 = ca.DM(gains.kc1), ca.DM(gains.kc2)
    return xdd_d - kc1 * e_dot - kc2 * e - ca.mtimes(ca.DM(model.A), x) - ca.DM(model.offset)


def _measured(y: ca.SX, form: ModelForm) -> tuple[ca.SX, ca.SX]:
    """Design-model state x and its rate from the 12 rigid states (Euler rates via (2-3))."""
    euler = y[6:9]
    return ca.vertcat(y[0:3], euler), ca.vertcat(y[3:6], euler_rates(euler, y[9:12], form))


def _attitude_from_position(
    y: ca.SX, ref: ca.SX, model: DesignModel, loop: PositionLoop
) -> tuple[ca.SX, ca.SX]:
    """theta_d, phi_d from the x, y reference through the x, y rows of (2-20)."""
    accel = []
    for axis in (0, 1):
        e = y[axis] - ref[axis, 0]
        e_dot = y[3 + axis] - ref[axis, 1]
        accel.append(ref[axis, 2] - loop.kd[axis] * e_dot - loop.kp[axis] * e)
    theta_d = accel[0] / float(model.A[0, _THETA])
    phi_d = accel[1] / float(model.A[1, _PHI])
    return theta_d, phi_d


def _references(
    y: ca.SX, r: ca.SX, model: DesignModel, loop: PositionLoop | None
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Value, rate and acceleration references of the six channels (r is (6, 3) row-major)."""
    ref = ca.reshape(r, 3, 6).T  # CasADi reshapes column-major
    value, rate, accel = ref[:, 0], ref[:, 1], ref[:, 2]
    if loop is None:
        return value, rate, accel
    theta_d, phi_d = _attitude_from_position(y, ref, model, loop)
    value = ca.vertcat(value[0:3], phi_d, theta_d, value[5])
    rate = ca.vertcat(rate[0:3], 0.0, 0.0, rate[5])
    accel = ca.vertcat(accel[0:3], 0.0, 0.0, accel[5])
    return value, rate, accel


@dataclass(frozen=True)
class _Surface:
    """Symbolic signals every Chapter 3 law shares at one step."""

    x: ca.SX
    e: ca.SX
    e_dot: ca.SX
    xdd_d: ca.SX
    reference: ca.SX


def _surface(y: ca.SX, r: ca.SX, model: DesignModel, loop: PositionLoop | None) -> _Surface:
    x, x_dot = _measured(y, model.form)
    value, rate, accel = _references(y, r, model, loop)
    return _Surface(x=x, e=x - value, e_dot=x_dot - rate, xdd_d=accel, reference=value)


def _initial_z(
    vehicle: Vehicle, model: DesignModel, loop: PositionLoop | None
) -> ca.Function:
    """``z(t0) = -e(t0) - e'(t0)`` of (3-13) as a function of (y0, r0)."""
    y, r = ca.SX.sym("y", 12), ca.SX.sym("r", 18)
    s = _surface(y, r, model, loop)
    return ca.Function(f"{vehicle.name}_smc_z0", [y, r], [-s.e - s.e_dot], ["y", "r"], ["z0"])


def _saturated(u: ca.SX, vehicle: Vehicle) -> ca.SX:
    """1 where a command lies outside [u_min, u_max] (the ESC will clip it), else 0."""
    a = vehicle.actuators
    return ca.logic_or(u < a.u_min, u > a.u_max)


def _parameters(
    gains: Ch3Gains, model: DesignModel, loop: PositionLoop | None, **extra: object
) -> dict:
    return {"gains": asdict(gains), "position_loop": None if loop is None else asdict(loop),
            "design_model": model.to_dict(), **extra}


# --------------------------------------------------------------------------------------------
# the two laws
# --------------------------------------------------------------------------------------------


def nsmc_law(
    vehicle: Vehicle,
    gains: Ch3Gains | None = None,
    *,
    position_loop: PositionLoop | None = None,
    output: Literal["motor", "virtual"] = "motor",
    boundary_layer: str = BOUNDARY_LAYER.default,
) -> ControllerLaw:
    """Integral SMC with bounded-uncertainty gain (NSMC), (3-11) to (3-13), (3-20), (3-27).

    ``u = B0^+ (x_d'' - Kc1 e' - Kc2 e - A x - c - Kc3 sat(sigma / Phi))`` with the
    boundary layer of (3-26) to (3-28); see the module docstring for the design model and the
    deviations.

    Parameters
    ----------
    vehicle
        The plant; the design model is its hover linearisation (:func:`design_model`).
    gains
        Section 3.4.1 gains (:class:`Ch3Gains` by default).
    position_loop
        PD outer loop from the x, y reference to phi_d, theta_d (for x, y tracking, Section
        3.4.3); ``None`` (default) takes phi_d, theta_d from the reference (Sections 3.4.1,
        3.4.2).
    output
        ``"motor"`` (the thesis: the law commands the motors) or ``"virtual"``: the law emits
        the virtual control its command would produce on the healthy vehicle,
        ``nu = E u`` (U_z, U_phi, U_theta, U_psi; ``E = vehicle.effectiveness``), for an
        allocator to distribute (e.g. ``yawlast-wls``, which gives up yaw when the demand
        is unattainable). With a pseudo-inverse of the healthy ``E`` the two are the same.
    boundary_layer
        The reading of the boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`):
        ``"ratio"`` (``Kc3 sat(sigma / Phi)``) or ``"clip"`` (``Kc3 clip(sigma, -Phi, Phi)``).

    Returns
    -------
    ControllerLaw
        Output ``output``; state: the six integrals z of (3-13). Diagnostics: ``sigma``,
        ``sigma_delta`` (6 each), ``Phi``, ``u0`` (continuous part), ``u1`` (discontinuous
        part), ``saturated`` (1 where the command is outside the motor limits), and
        ``reference`` (the six channel references used, with the position loop's phi_d,
        theta_d).
    """
    gains = gains if gains is not None else Ch3Gains()
    model = design_model(vehicle)
    return _build_law(f"{vehicle.name}_nsmc", vehicle, model, gains, position_loop,
                      adaptation=None, output=output, boundary_layer=boundary_layer)


def asmc_law(
    vehicle: Vehicle,
    gains: Ch3Gains | None = None,
    *,
    adaptation_gain: float = 1.0e-4,
    adapt_unactuated: bool = False,
    position_loop: PositionLoop | None = None,
    output: Literal["motor", "virtual"] = "motor",
    boundary_layer: str = BOUNDARY_LAYER.default,
) -> ControllerLaw:
    """Adaptive integral SMC (ASMC), (3-29) to (3-31), (3-39), with the fixes of the docstring.

    ``u = B^+_hat (v - Kc3 sat(sigma / Phi))`` and
    ``d/dt B^+_hat = -Gamma B0' sigma_Delta w'`` with ``w = v - Kc3 sat(sigma / Phi)`` and
    ``v = x_d'' - Kc1 e' - Kc2 e - A x - c``; ``B^+_hat(t0) = B0^+``. The estimate enters the
    continuous part ``u0 = B^+_hat v`` and the discontinuous part
    ``u1 = -B^+_hat Kc3 sat(sigma / Phi)``; it changes only outside the boundary layer.

    Parameters
    ----------
    vehicle
        The plant; the design model is its hover linearisation (:func:`design_model`).
    gains
        Section 3.4.1 gains (:class:`Ch3Gains` by default), the same as NSMC's.
    adaptation_gain
        Gamma > 0, not given by the thesis. The printed law's implicit 1 diverges; the default
        1e-4 separates the adaptation from the sliding motion (module docstring, "Gamma").
    adapt_unactuated
        Also adapt the x, y columns of ``B^+_hat`` (regressor ``w`` instead of ``P w``).
    position_loop, output, boundary_layer
        As for :func:`nsmc_law`.

    Returns
    -------
    ControllerLaw
        Output ``output``; state: the six integrals z of (3-13), then the 24 entries of
        ``B^+_hat`` (4x6, row-major). Diagnostics: those of :func:`nsmc_law` plus
        ``B_pinv_hat`` (24, row-major) and ``adaptive_parameter``, the entry of
        ``B^+_hat`` for motor 1 on pitch (Figs. 3.7, 3.12; ``B0^+`` gives it 1.25e-2).
    """
    gains = gains if gains is not None else Ch3Gains()
    gamma = positive("adaptation_gain", adaptation_gain)
    model = design_model(vehicle)
    return _build_law(f"{vehicle.name}_asmc", vehicle, model, gains, position_loop,
                      adaptation=(gamma, bool(adapt_unactuated)), output=output,
                      boundary_layer=boundary_layer)


def _build_law(
    name: str,
    vehicle: Vehicle,
    model: DesignModel,
    gains: Ch3Gains,
    loop: PositionLoop | None,
    adaptation: tuple[float, bool] | None,
    output: Literal["motor", "virtual"] = "motor",
    boundary_layer: str = BOUNDARY_LAYER.default,
) -> ControllerLaw:
    """Assemble NSMC (``adaptation=None``) or ASMC (``(Gamma, adapt_unactuated)``)."""
    if output not in ("motor", "virtual"):
        raise ValueError(f"output must be 'motor' or 'virtual', got {output!r}")
    m, n = vehicle.n_motors, len(DOF)
    b0_pinv = model.B0_pinv
    if output == "virtual":
        name = f"{name}_virtual"
    sizes = {"z": n, **({"B_pinv_hat": m * n} if adaptation is not None else {})}
    law = SlidingModeBuilder(name, sizes, boundary_layer=boundary_layer)
    z = law.state["z"]
    srf = _surface(law.y, law.r, model, loop)
    sigma = sliding_variable(srf.e, srf.e_dot, z)                                # (3-11)
    switching = ca.DM(gains.kc3) * law.saturation(sigma, gains.boundary_layer)   # (3-27)
    v = _nominal_acceleration(srf.xdd_d, srf.e, srf.e_dot, srf.x, model, gains)
    sigma_delta = law.boundary_distance(sigma, gains.boundary_layer)             # (3-28)
    law.set_next("z", z + law.dt * surface_integrand(srf.e, srf.e_dot, ca.DM(gains.kc1),
                                                     ca.DM(gains.kc2)))          # (3-13)

    if adaptation is None:
        gain_matrix = ca.DM(b0_pinv)
        extra: list[tuple[str, ca.SX]] = []
        parameters = _parameters(gains, model, loop, law="nsmc",
                                 readings={"boundary_layer": boundary_layer})
    else:
        gamma, adapt_unactuated = adaptation
        gain_matrix = ca.reshape(law.state["B_pinv_hat"], n, m).T  # row-major (m, 6)
        regressor = v - switching
        if not adapt_unactuated:
            regressor = ca.DM(model.actuated) * regressor
        rate = -gamma * ca.mtimes(ca.mtimes(ca.DM(model.B0.T), sigma_delta), regressor.T)  # (3-31)
        b_next = gain_matrix + law.dt * rate
        law.adapt("B_pinv_hat", ca.reshape(b_next.T, m * n, 1))
        extra = [("B_pinv_hat", ca.reshape(gain_matrix.T, m * n, 1)),
                 ("adaptive_parameter", gain_matrix[0, _THETA])]
        parameters = _parameters(gains, model, loop, law="asmc", adaptation_gain=gamma,
                                 adapt_unactuated=adapt_unactuated,
                                 readings={"boundary_layer": boundary_layer})

    u0 = ca.mtimes(gain_matrix, v)
    u1 = -ca.mtimes(gain_matrix, switching)
    u = u0 + u1
    for key, value in [("sigma", sigma), ("sigma_delta", sigma_delta),
                       ("Phi", ca.SX(gains.boundary_layer)), ("u0", u0), ("u1", u1),
                       ("saturated", _saturated(u, vehicle)), ("reference", srf.reference),
                       *extra]:
        law.diagnose(key, value)
    command = u if output == "motor" else ca.mtimes(ca.DM(vehicle.effectiveness), u)
    z0 = _initial_z(vehicle, model, loop)

    def initial_state(y0: np.ndarray, r0: np.ndarray) -> dict[str, np.ndarray]:
        """``z(t0) = -e(t0) - e'(t0)`` (so sigma(t0) = 0), then ``B^+_hat(t0) = B0^+``."""
        parts = {"z": np.asarray(z0(y0, r0)).reshape(-1), "B_pinv_hat": b0_pinv.reshape(-1)}
        return {key: parts[key] for key in sizes}

    return law.build(command, output=output, initial_state=initial_state,
                     parameters=parameters)
