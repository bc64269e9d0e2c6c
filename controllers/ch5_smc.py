"""Chapter 5: the adaptive integral sliding-mode law and the active fault-tolerant scheme.

Three laws on the Qball-X4, all commanding the four motors through ``u = L_hat^-1 B^+ nu``:

* ``csmc5_law``: the conventional model-based SMC (5-10), nominal parameters, no adaptation
  (the "conventional SMC without fault estimation" of Section 5.5.2);
* ``asmc5_law``: the adaptive SMC (5-11) to (5-13);
* the active FTC (5-20) to (5-22) is either law with the actuator health estimate ``L_hat_c``
  it is told (:class:`Ch5Controller.set_health`), held in the law's state so that the step stays
  one CasADi function (simulated compiled, exportable to C).

Channels, in the order of every per-channel gain and diagnostic:
:data:`~controllers.quadrotor_channels.CHANNELS`
``("phi", "theta", "psi", "z")``: the subsystems i = 1, 2, 3 of (5-3), then the height, which
the thesis does not write but the Qball-X4 needs for thrust.

Per channel, with ``e = x_{2i-1} - x_{2i-1}^d`` (5-4):

* integral sliding surface (5-5): ``sigma = e' + kc2 e + kc1 int e - kc2 e(t0) - e'(t0)``, so
  ``sigma' = e'' + kc2 e' + kc1 e``;
* bracket ``w = x_d'' - kc2 e' - kc1 e - kc3 sat(sigma / Phi)`` of (5-11), (5-9);
* virtual control, the consistent form of (5-11) (``docs/theory.md``, "Chapter 5"):
  ``nu_i = Psi_hat_i w_i - Gamma1_hat_i g1_i - Gamma2_hat_i x_{2i}`` (a torque, N m), with
  ``g1 = (theta' psi', phi' psi', phi' theta')`` the products of (5-1) and ``x_{2i}`` the
  channel's rate (the drag of (5-1) acts on the rate; (5-3) prints the angle). Height:
  ``U_z = (Psi_hat_z (w_z + g) - Gamma1_hat_z - Gamma2_hat_z z') / (cos phi cos theta)``;
* adaptation (5-12) with gains: ``Gamma1_hat' = gamma1 g1 sigma_Delta``,
  ``Gamma2_hat' = gamma2 x_{2i} sigma_Delta``, ``Psi_hat' = -gamma_Psi w sigma_Delta``,
  ``sigma_Delta`` of (5-13), projected onto bounds;
* motors (5-20): ``u = L_hat^-1 E^+ nu`` with ``E^+`` the pseudo-inverse of the effectiveness
  and ``L_hat`` the health the law is told (1 until told; clipped to ``[min_health, 1]``).

``Psi`` estimates ``h_i^-1`` (the inertia, kg m^2; the mass on the height), ``Gamma1`` the
Coriolis coefficient ``h^-1 f1`` (``I_yy - I_zz`` etc., kg m^2), ``Gamma2`` the drag
``h^-1 f2`` (``-K4 L_d`` etc., N m s). All start from the nominal model, read by CasADi from
:func:`models.subsystems.channel_affine_function` (:func:`nominal_parameters`).

Discretisation: forward Euler at the control period, like the Chapter 3, 4 and 6 laws. A
non-finite input gives a NaN command (flagged by the simulator, which holds the previous one),
the state unchanged and the ``valid`` diagnostic 0.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np

from models.dynamics import euler_rates
from models.subsystems import channel_affine_function
from models.validation import positive, positive_vector
from models.vehicle import Vehicle

from .base import CasadiController, ControllerLaw, FusedLaw, StateLayout
from .quadrotor_channels import (
    CHANNEL_NAMES,
    CHANNELS,
    channel_authority,
    channel_references,
    quadrotor_pseudo_inverse,
)
from .readings import BOUNDARY_LAYER, PSI_ADAPTATION
from .sliding_mode import SlidingModeBuilder, in_layer_gain
from .smc import PositionLoop

__all__ = [
    "STATE_LAYOUT",
    "Ch5Controller",
    "Ch5Gains",
    "NominalParameters",
    "asmc5_law",
    "csmc5_law",
    "inside_layer_min_bandwidth",
    "nominal_parameters",
]

#: The law's state, in order: the integral of (5-5), its offset, the three estimates of (5-12),
#: and the actuator health L_hat_c of (5-20) the law was told.
STATE_LAYOUT = StateLayout({
    "integral": 4, "offset": 4, "Gamma1_hat": 4, "Gamma2_hat": 4, "Psi_hat": 4, "health": 4})


@dataclass(frozen=True)
class Ch5Gains:
    """Gains of the Chapter 5 laws, per channel ``(phi, theta, psi, z)``.

    The thesis prints none (neither for the simulations of Section 5.4 nor for the flights of
    Section 5.5). They are chosen against the boundary-layer stability analysis; the reasons
    are in ``docs/theory.md`` ("Chapter 5: controller, Kalman baseline, data and studies").

    Parameters
    ----------
    kc1
        Integral gain of (5-5) (the error gain of ``sigma' = e'' + kc2 e' + kc1 e``): 25.
    kc2
        Proportional gain of (5-5) (the rate gain of sigma'): 10. Sliding motion
        ``s^2 + 10 s + 25``, critically damped at 5 rad/s. A rate gain below the motor
        bandwidth (15 rad/s) keeps the loop inside the boundary layer stable for every
        in-layer gain ``k`` (:meth:`in_layer_gain`; :func:`inside_layer_min_bandwidth` tends
        to ``kc2`` as ``k`` grows); Chapter 3's 20 on roll and pitch does not.
    kc3
        Discontinuous gain of (5-8): 10 rad/s^2 on roll and pitch (Chapter 3's yaw value),
        3 rad/s^2 on yaw, 2 m/s^2 on the height. Theorem 5.1 asks ``kc3 >= eta + D_d``. For the
        conventional SMC, which adapts nothing, ``D_d`` includes the fault: a loss ``l_f`` on
        one motor of the hovering Qball-X4 is a roll or pitch disturbance of
        ``l_f m g L_d / (4 I) = 22.9 l_f`` rad/s^2 (5.7 for the 25 % of Table 5.2, 6.9 for
        30 %, 9.1 for 40 %), a yaw disturbance of ``2.9 l_f`` rad/s^2 (both faults of
        scenario 3 together: 2.0) and a height deficit of ``l_f g / 4`` (0.6 m/s^2 for 25 %,
        1.7 for scenario 3's two faults).
    eta
        ``eta`` of Theorem 5.1 (0.1); enters only the condition on ``kc3``.
    boundary_layer
        ``Phi`` of (5-9): 0.2 rad/s on roll and pitch, 0.3 rad/s on yaw, 0.2 m/s on the height.
        Under the ``ratio`` reading of the boundary layer the in-layer gain ``k = kc3 / Phi``
        is 50 1/s on roll and pitch and 10 1/s on yaw and height, and a step disturbance ``d``
        leaves ``sigma = d Phi / kc3`` inside the layer; under the default ``clip`` it is
        ``k = kc3`` (10, 3, 2 1/s), the switching level outside the layer is ``kc3 Phi`` and a
        disturbance below it leaves ``sigma = d / kc3``. Yaw and
        height are slower because their effectiveness per motor is small (0.27 N m of yaw
        torque at full command): with ``k = 50`` on every channel the sensor noise of the
        Chapter 5 studies (``studies.fdd_data.NOISE_STD``, through ``kc2 e`` in sigma) moves
        each motor command by 0.047 (std per control period) at hover, with these by 0.020.
    gamma1_gain, gamma2_gain
        Gains of the first two laws of (5-12), printed 1 (kept).
    psi_gain
        Gain of the third law of (5-12), printed 1: ``(0.005, 0.005, 0.01, 0.1)``. Outside
        the layer ``Psi_hat`` closes an oscillation at about ``|w| sqrt(psi_gain / Psi)``:
        4 rad/s on the attitude (``|w| ~ kc3``, ``Psi ~ 0.03 kg m^2``), 2.6 rad/s on the
        height (``|w| ~ g``), below the 15 rad/s motors; the printed 1 gives 58 rad/s.
    psi_bounds
        ``Psi_hat`` is projected onto ``[lo, hi] Psi0`` (0.2, 10), as in Chapters 4 and 6.
    gamma1_bound, gamma2_bound
        ``|Gamma1_hat_i|`` and ``|Gamma2_hat_i|`` are projected onto these bounds (kg m^2 and
        N m s; the height's in N and N s/m): ``(0.1, 0.1, 0.1, 2.0)`` and
        ``(0.1, 0.1, 0.1, 1.0)``, ten times and more the nominal values.
    min_health
        ``L_hat_c`` is clipped to ``[min_health, 1]`` before it is inverted in (5-20): 0.2,
        the largest loss (0.8) of the training data (Section 5.4.3).
    min_tilt_cosine
        Lower bound on ``cos phi cos theta`` in the height channel (0.1, about 84 degrees).
    """

    kc1: tuple[float, ...] = (25.0, 25.0, 25.0, 25.0)
    kc2: tuple[float, ...] = (10.0, 10.0, 10.0, 10.0)
    kc3: tuple[float, ...] = (10.0, 10.0, 3.0, 2.0)
    eta: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1)
    boundary_layer: tuple[float, ...] = (0.2, 0.2, 0.3, 0.2)
    gamma1_gain: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    gamma2_gain: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    psi_gain: tuple[float, ...] = (0.005, 0.005, 0.01, 0.1)
    psi_bounds: tuple[float, float] = (0.2, 10.0)
    gamma1_bound: tuple[float, ...] = (0.1, 0.1, 0.1, 2.0)
    gamma2_bound: tuple[float, ...] = (0.1, 0.1, 0.1, 1.0)
    min_health: float = 0.2
    min_tilt_cosine: float = 0.1

    def __post_init__(self) -> None:
        for name in ("kc1", "kc2", "kc3", "eta", "boundary_layer", "gamma1_gain", "gamma2_gain",
                     "psi_gain", "gamma1_bound", "gamma2_bound"):
            object.__setattr__(self, name, positive_vector(name, getattr(self, name), 4,
                                                           CHANNEL_NAMES))
        lo, hi = (float(v) for v in self.psi_bounds)
        if not (0.0 < lo <= 1.0 <= hi < np.inf):
            raise ValueError(f"psi_bounds must satisfy 0 < lo <= 1 <= hi, got {(lo, hi)}")
        object.__setattr__(self, "psi_bounds", (lo, hi))
        health = positive("min_health", self.min_health)
        if health > 1.0:
            raise ValueError(f"min_health must lie in (0, 1], got {health}")
        object.__setattr__(self, "min_health", health)
        if not 0.0 < self.min_tilt_cosine <= 1.0:
            raise ValueError(f"min_tilt_cosine must lie in (0, 1], got {self.min_tilt_cosine}")

    @property
    def switching_gain(self) -> np.ndarray:
        """``k = kc3 / Phi`` (1/s), the gain of the law inside the boundary layer under the
        ``ratio`` reading (:meth:`in_layer_gain` for either)."""
        return np.asarray(self.kc3) / np.asarray(self.boundary_layer)

    def in_layer_gain(self, boundary_layer: str = BOUNDARY_LAYER.default) -> np.ndarray:
        """(4,) the gain of the law inside the boundary layer, 1/s, under the reading
        ``boundary_layer``: ``kc3 / Phi`` (``"ratio"``) or ``kc3`` (``"clip"``), (5-8), (5-9).
        """
        return in_layer_gain(self.kc3, self.boundary_layer, boundary_layer)

    def sliding_poles(self) -> np.ndarray:
        """(4, 2) roots of ``s^2 + kc2 s + kc1``, the sliding motion of (5-5), per channel."""
        return np.array([np.roots([1.0, a, b]) for a, b in zip(self.kc2, self.kc1, strict=True)])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in asdict(self).items()}


def inside_layer_min_bandwidth(gains: Ch5Gains, boundary_layer: str = BOUNDARY_LAYER.default
                               ) -> np.ndarray:
    """(4,) the motor bandwidth (rad/s) above which each channel is stable inside the layer.

    Inside the layer the law is linear, ``x'' = w`` with the motor lag ``1 / (1 + s / omega)``
    gives ``s^4 + omega s^3 + omega (kc2 + k) s^2 + omega (kc1 + k kc2) s + omega k kc1`` with
    ``k`` the in-layer gain of the reading ``boundary_layer`` (:meth:`Ch5Gains.in_layer_gain`;
    the Chapter 3 polynomial of ``controllers.smc.boundary_layer_poles`` with Chapter 5's gain
    names). Routh: stable iff
    ``omega > (kc1 + k kc2)^2 / (kc2 (kc1 + k kc2 + k^2))``, which rises towards ``kc2`` as
    ``k`` grows. A closed form of the continuous, drag-free design model; the CasADi analysis
    of the sampled loop is in ``docs/theory.md``.
    """
    a, b = np.asarray(gains.kc2), np.asarray(gains.kc1)
    k = gains.in_layer_gain(boundary_layer)
    return (b + k * a) ** 2 / (a * (b + k * a + k ** 2))


@dataclass(frozen=True)
class NominalParameters:
    """The nominal values of the estimated parameters of (5-11), from the CasADi model.

    Attributes
    ----------
    psi
        ``h_i^-1``: ``(I_xx, I_yy, I_zz, m)``.
    gamma1
        ``h_i^-1 f_1i``: the Coriolis coefficients ``(I_yy - I_zz, I_zz - I_xx, I_xx - I_yy)``
        of (5-1), and 0 for the height (whose gravity is known).
    gamma2
        ``h_i^-1 f_2i``: the drag on each channel's rate ``(-K4 L_d, -K5 L_d, -K6, -K3)``.
    """

    psi: np.ndarray
    gamma1: np.ndarray
    gamma2: np.ndarray

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-able description."""
        return {"psi": self.psi.tolist(), "gamma1": self.gamma1.tolist(),
                "gamma2": self.gamma2.tolist()}


def nominal_parameters(vehicle: Vehicle) -> NominalParameters:
    """``Psi0``, ``Gamma1_0``, ``Gamma2_0`` of (5-11) read from the channel model (5-1).

    :func:`models.subsystems.channel_affine_function` gives ``x_{2i}' = f_i + h_i nu_i + d_i``
    at the nominal mass and inertia. At the level hover point: ``Psi0 = 1 / h``; ``f1`` is the
    mixed second derivative of the drift ``f_i`` in the two rates of (5-1) (the drift is their
    product times ``f1``); ``f2`` is the derivative of ``d_i`` (drag, with the rotors'
    gyroscopic term off) in the channel's own rate.
    """
    affine = channel_affine_function(vehicle)
    x = ca.SX.sym("x", 8)
    theta = ca.DM(vehicle.nominal_uncertain)
    f, h, d = affine(x, 0.0, ca.DM.zeros(6), theta)
    # Rows of f, h, d are (height, roll, pitch, yaw); the rates of the transformed state (6-6)
    # (vz, phi', theta', psi') sit at indices 1, 3, 5, 7.
    rate_index = (1, 3, 5, 7)
    pairs = ((5, 7), (3, 7), (3, 5))  # (5-1): phi'' ~ theta' psi', theta'' ~ phi' psi', ...
    mixed = [ca.jacobian(ca.jacobian(f[1 + i], x[a]), x[b]) for i, (a, b) in enumerate(pairs)]
    drag = [ca.jacobian(d[row], x[rate_index[row]]) for row in range(4)]
    fn = ca.Function("ch5_nominal", [x], [h, ca.vertcat(*mixed), ca.vertcat(*drag)])
    h0, f1, f2 = (np.asarray(v, dtype=float).reshape(-1) for v in fn(np.zeros(8)))
    # Virtual rows (U_z, U_phi, U_theta, U_psi) -> channels (phi, theta, psi, z).
    h_ch = np.array([h0[1], h0[2], h0[3], h0[0]])
    f2_ch = np.array([f2[1], f2[2], f2[3], f2[0]])
    psi = 1.0 / h_ch
    return NominalParameters(psi=psi, gamma1=np.append(f1 * psi[:3], 0.0), gamma2=f2_ch * psi)


# --------------------------------------------------------------------------------------------
# building blocks
# --------------------------------------------------------------------------------------------




# --------------------------------------------------------------------------------------------
# the laws
# --------------------------------------------------------------------------------------------


def asmc5_law(vehicle: Vehicle, gains: Ch5Gains | None = None, *,
              position_loop: PositionLoop | None = None,
              boundary_layer: str = BOUNDARY_LAYER.default,
              psi_adaptation: str = PSI_ADAPTATION.default) -> ControllerLaw:
    """The adaptive SMC of Chapter 5, (5-5), (5-9), (5-11) to (5-13), with (5-20)'s ``L_hat``.

    Run by :class:`Ch5Controller` and told the health (an estimate, or the truth), it is the
    active FTC of (5-20); run by a plain :class:`~controllers.base.CasadiController` it keeps
    ``L_hat = I``: the adaptive SMC without fault estimation.

    Parameters
    ----------
    vehicle
        The Qball-X4 (any quadrotor with an effectiveness of rank 4).
    gains
        :class:`Ch5Gains` (defaults chosen in the theory notes).
    position_loop
        PD outer loop from the x, y reference to phi_d, theta_d; None (default) takes them from
        the reference and leaves x, y free.
    boundary_layer
        The reading of the boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`).
    psi_adaptation
        The reading of the ``Psi_hat`` gain (:data:`controllers.readings.PSI_ADAPTATION`):
        ``"tuned"`` (``gains.psi_gain``) or ``"printed"`` (unit gain, as (5-12) prints).

    Returns
    -------
    ControllerLaw
        Motor output; state :data:`STATE_LAYOUT`. Diagnostics (per channel,
        :data:`~controllers.quadrotor_channels.CHANNELS`
        order): ``sigma``, ``sigma_delta``, ``Phi``, ``Psi_hat``, ``Gamma1_hat``,
        ``Gamma2_hat``, ``nu`` (demanded U_z, U_phi, U_theta, U_psi), ``u0``, ``u1``
        (continuous and discontinuous parts, per motor), ``saturated`` (per motor),
        ``health_used`` (``L_hat_c`` after the clip, per motor), ``reference`` (six channels),
        ``valid``.
    """
    return _build(vehicle, gains, adaptive=True, loop=position_loop,
                  boundary_layer=boundary_layer, psi_adaptation=psi_adaptation)


def csmc5_law(vehicle: Vehicle, gains: Ch5Gains | None = None, *,
              position_loop: PositionLoop | None = None,
              boundary_layer: str = BOUNDARY_LAYER.default) -> ControllerLaw:
    """The conventional (model-based, non-adaptive) SMC (5-10) of Chapter 5.

    ``u = L_hat^-1 B^+ [h^-1 (x_d'' - kc2 e' - kc1 e - f1 g1 - f2 x_2) - h^-1 kc3 sat(sigma)]``
    with the nominal ``h``, ``f1``, ``f2`` (:func:`nominal_parameters`): the law of
    :func:`asmc5_law` with its estimates frozen at their nominal values. Same parameters,
    state and diagnostics.
    """
    return _build(vehicle, gains, adaptive=False, loop=position_loop,
                  boundary_layer=boundary_layer)


def _build(vehicle: Vehicle, gains: Ch5Gains | None, *, adaptive: bool,
           loop: PositionLoop | None, boundary_layer: str = BOUNDARY_LAYER.default,
           psi_adaptation: str = PSI_ADAPTATION.default) -> ControllerLaw:
    """Assemble the Chapter 5 law (module docstring for the equations)."""
    gains = gains if gains is not None else Ch5Gains()
    psi_gain = gains.psi_gain if PSI_ADAPTATION.check(psi_adaptation) == "tuned" else (1.0,) * 4
    pinv = quadrotor_pseudo_inverse(vehicle, "the Chapter 5 laws (4 motors, Fig. 5.1)")
    nominal = nominal_parameters(vehicle)
    g = vehicle.body.gravity
    name = f"{vehicle.name}_{'asmc5' if adaptive else 'csmc5'}"
    law = SlidingModeBuilder(name, STATE_LAYOUT.sizes, boundary_layer=boundary_layer)
    y, dt = law.y, law.dt
    kc1, kc2, kc3 = (ca.DM(getattr(gains, k)) for k in ("kc1", "kc2", "kc3"))
    layer = ca.DM(gains.boundary_layer)
    gamma1, gamma2, psi = (law.state[k] for k in ("Gamma1_hat", "Gamma2_hat", "Psi_hat"))
    health = law.state["health"]

    euler = y[6:9]
    # (5-1) is written on the Euler-angle rates; measured here from the body rates by (2-3).
    angle_rates = euler_rates(euler, y[9:12], vehicle.form)
    q = ca.vertcat(euler, y[2])
    q_dot = ca.vertcat(angle_rates, y[5])
    value, rate, accel, reference = channel_references(y, law.r, vehicle, loop)
    e, e_dot = q - value, q_dot - rate
    sigma = law.integral_surface(e, e_dot, kc2, kc1)                         # (5-5)
    switching = kc3 * law.saturation(sigma, layer)                           # (5-9)
    sigma_delta = law.boundary_distance(sigma, layer)                        # (5-13)
    w = accel - kc2 * e_dot - kc1 * e - switching                            # bracket of (5-11)
    rho = w + ca.DM([0.0, 0.0, 0.0, g])  # the height's gravity is known
    p_, q_, r_ = angle_rates[0], angle_rates[1], angle_rates[2]
    g1 = ca.vertcat(q_ * r_, p_ * r_, p_ * q_, 1.0)  # (5-1) products; a bias on the height
    x2 = q_dot                                       # drag acts on the rate (see docstring)
    tilt = ca.fmax(ca.cos(euler[0]) * ca.cos(euler[1]), gains.min_tilt_cosine)

    def virtual(bracket: ca.SX, bias: ca.SX) -> ca.SX:
        """Consistent (5-11) per channel, reordered to (U_z, U_phi, U_theta, U_psi)."""
        per_channel = psi * bracket - bias
        return ca.vertcat(per_channel[3] / tilt, per_channel[0:3])

    nu = virtual(rho, gamma1 * g1 + gamma2 * x2)
    nu1 = virtual(-switching, ca.DM.zeros(4))
    l_used = ca.fmin(ca.fmax(health, gains.min_health), 1.0)
    u = ca.mtimes(ca.DM(pinv), nu) / l_used                                  # (5-20)
    u1 = ca.mtimes(ca.DM(pinv), nu1) / l_used

    law.hold("health")
    if adaptive:                                                             # (5-12)
        lo, hi = gains.psi_bounds
        psi0 = ca.DM(nominal.psi)
        b1, b2 = ca.DM(gains.gamma1_bound), ca.DM(gains.gamma2_bound)
        law.adapt("Gamma1_hat", gamma1 + dt * ca.DM(gains.gamma1_gain) * g1 * sigma_delta,
                  -b1, b1)
        law.adapt("Gamma2_hat", gamma2 + dt * ca.DM(gains.gamma2_gain) * x2 * sigma_delta,
                  -b2, b2)
        law.adapt("Psi_hat", psi - dt * ca.DM(psi_gain) * rho * sigma_delta,
                  lo * psi0, hi * psi0)
    else:
        law.hold("Gamma1_hat", "Gamma2_hat", "Psi_hat")

    a = vehicle.actuators
    for key, val in (("sigma", sigma), ("sigma_delta", sigma_delta), ("Phi", ca.SX(layer)),
                     ("Psi_hat", psi), ("Gamma1_hat", gamma1), ("Gamma2_hat", gamma2),
                     ("nu", nu), ("u0", u - u1), ("u1", u1),
                     ("saturated", ca.logic_or(u < a.u_min, u > a.u_max)),
                     ("health_used", l_used), ("reference", reference)):
        law.diagnose(key, val)
    yr = [law.y, law.r]
    errors = ca.Function(f"{name}_errors", yr, [e, e_dot], ["y", "r"], ["e", "e_dot"])

    def initial_state(y0: np.ndarray, r0: np.ndarray) -> dict[str, np.ndarray]:
        """``sigma(t0) = 0`` (zero integral, ``offset = kc2 e(t0) + e'(t0)``), the estimates at
        their nominal values, and ``L_hat = I``."""
        e0, ed0 = (np.asarray(v, dtype=float).reshape(-1) for v in errors(y0, r0))
        return {"integral": np.zeros(4), "offset": np.asarray(gains.kc2) * e0 + ed0,
                "Gamma1_hat": nominal.gamma1, "Gamma2_hat": nominal.gamma2,
                "Psi_hat": nominal.psi, "health": np.ones(4)}

    parameters: dict[str, Any] = {
        "law": "asmc5" if adaptive else "csmc5", "channels": list(CHANNELS),
        "gains": gains.to_dict(), "nominal": nominal.to_dict(),
        "authority": channel_authority(vehicle).tolist(),
        "position_loop": None if loop is None else asdict(loop),
        "state_layout": law.layout.to_dict(),
        "readings": {"boundary_layer": boundary_layer,
                     **({"psi_adaptation": psi_adaptation} if adaptive else {})},
    }
    return law.build(u, output="motor", initial_state=initial_state, parameters=parameters,
                     guard=True)


class Ch5Controller(CasadiController):
    """A Chapter 5 law that listens to the actuator health: the active FTC of (5-20).

    ``set_health(l_c)`` writes ``L_hat_c`` into the law's state; the law holds it there and
    divides its pseudo-inverse command by it. A
    :class:`~simulation.flight_control.FlightControlSystem` tells it the estimate of its
    estimator (combined with the reported health by the minimum) or, without one, the reported
    health.

    A non-finite or wrongly shaped health is not believed: the last good one is kept (inside
    the loop a bad value never becomes a NaN command).
    """

    def set_health(self, l_c: np.ndarray) -> None:
        """Tell the law the actuator health ``l_c`` (4,), 1 healthy."""
        value = np.asarray(l_c, dtype=float).reshape(-1)
        if value.shape != (4,) or not np.all(np.isfinite(value)):
            return
        self._state[STATE_LAYOUT.slices["health"]] = np.clip(value, 0.0, 1.0)

    @property
    def health(self) -> np.ndarray:
        """The ``L_hat_c`` the law currently holds."""
        return self._state[STATE_LAYOUT.slices["health"]].copy()

    def fused_form(self) -> FusedLaw:
        """The law for the fused loop, which writes the health it is told into the state's
        ``health`` slice as :meth:`set_health` does (:class:`controllers.base.FusedLaw`)."""
        return self._fused_law(health=STATE_LAYOUT.slices["health"])
