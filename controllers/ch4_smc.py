"""Adaptive integral sliding-mode laws of Chapter 4: ASMC4, AFSMC and the compared ASMC (cASMC).

All three act on the attitude in the affine form (4-2) to (4-11), ``x1 = (phi, theta, psi)``,
``x2 = (p, q, r)``, ``x1'' = F + H nu_m + d`` with ``H = h1 h2``, plus the height ``z`` (which
Section 4.5 flies and the Qball-X4 needs thrust for), and command the four motors through the
pseudo-inverse of the effectiveness ``u = E^+ nu``, ``nu = (U_z, U_phi, U_theta, U_psi)``.

Channels, in the order of every per-channel diagnostic and gain:
:data:`~controllers.quadrotor_channels.CHANNELS`
``("phi", "theta", "psi", "z")`` (the attitude x1 of (4-14), then the height).

Per channel, with ``e = q - q_d`` (4-14):

* sliding variable (4-19), written for the ``ch3`` reading of the gain pairing (the default
  ``printed`` swaps ``kc1`` and ``kc2`` in this line and the next, as (4-19) and (4-21) print
  them; see "Gain pairing" in ``docs/theory.md``): ``sigma = e' + kc1 e + kc2 int e - kc1 e(t0)
  - e'(t0)``, so that ``sigma' = e'' + kc1 e' + kc2 e``;
* bracket of (4-30): ``w = q_d'' - kc1 e' - kc2 e - kc3 sat(sigma / Phi)`` (``- h1 d_hat`` with
  the observer, (4-43)), ``kc3 sat(sigma / Phi)`` computed under the reading of the boundary
  layer (``kc3 clip(sigma, -Phi, Phi)`` under the default ``clip``); the regressor is
  ``rho = w`` for the attitude and ``rho = w + g`` for the height, whose gravity is known;
* proposed control (4-30): ``tau = -Gamma_hat + Psi_hat h1^-1 rho`` (attitude, N m) and
  ``U_z = (Psi_hat_z rho_z - Gamma_hat_z) / (cos phi cos theta)``;
* boundary-layer distance (4-33) ``sigma_Delta = sigma - Phi sat(sigma / Phi)``;
* adaptation (4-31) ``Gamma_hat' = gamma_Gamma sigma_Delta`` and (4-32), (4-44)
  ``Psi_hat' = -gamma_Psi rho sigma_Delta``, projected onto bounds;
* AFSMC: ``Phi`` follows the fuzzy boundary layer (4-34) (:mod:`controllers.fuzzy_boundary_layer`);
* cASMC, the adaptive SMC of [39] as Chapter 1 describes it (a reading, see the theory notes):
  the model-based law (4-27) with nominal ``F``, ``H`` and its switching gain adapted,
  ``K_hat' = gamma_K |sigma|`` (the default reading of Remark 4.1, ``casmc_adaptation``;
  ``gamma_K |sigma_Delta|`` under ``sigma_delta``), ``tau = Psi0 h1^-1 (w - F)`` with
  ``kc3 -> K_hat``;
* observer variants (``observer=True``): the nonlinear disturbance observer (4-39) to (4-42)
  (:mod:`controllers.disturbance_observer`) and the law (4-43), (4-44).

``Gamma_hat`` estimates ``H^-1 F`` of (4-30) on the attitude (a torque, N m) and a force bias on
the height (N); ``Psi_hat`` estimates ``h2^-1`` (the inertia, kg m^2) and the mass (kg, Fig. 4.7).
The derivation, every choice the thesis leaves open and every print slip are in
``docs/theory.md`` ("Chapter 4 controllers"). Discretisation: forward Euler at the control
period, like the Chapter 3 and 6 laws (the integral and the estimates at step k+1 are those at
step k plus ``dt`` times their rates at step k, so ``sigma(t0) = 0`` exactly).

A non-finite input (measurement, reference, state or period) gives a NaN command, which the
simulator flags and replaces by the previous command, leaves the controller state unchanged
(every bound and clip of the law would otherwise turn a NaN into a finite, wrong estimate), and
sets the ``valid`` diagnostic to 0.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

from models.dynamics import body_angular_acceleration, euler_rates
from models.subsystems import attitude_affine_function
from models.validation import positive, positive_vector
from models.vehicle import Vehicle

from .base import ControllerLaw
from .disturbance_observer import DisturbanceObserver, ObserverGains
from .fuzzy_boundary_layer import FuzzyBoundaryLayer
from .quadrotor_channels import (
    CHANNEL_NAMES,
    CHANNELS,
    channel_authority,
    channel_references,
    quadrotor_pseudo_inverse,
)
from .readings import (
    BOUNDARY_LAYER,
    CASMC_ADAPTATION,
    FUZZY_RATE,
    GAIN_PAIRING,
    LAW_READINGS,
    PSI_ADAPTATION,
)
from .sliding_mode import SlidingModeBuilder
from .smc import PositionLoop

__all__ = [
    "Ch4Gains",
    "afsmc_law",
    "asmc4_law",
    "body_rate_matrix",
    "casmc_law",
    "channel_state",
    "nominal_psi",
]

Variant = Literal["casmc", "asmc4", "afsmc"]

Symbolic = ca.SX | ca.MX


@dataclass(frozen=True)
class Ch4Gains:
    """Gains of the Chapter 4 laws, per channel ``(phi, theta, psi, z)``
    (:data:`~controllers.quadrotor_channels.CHANNELS`).

    The attitude entries of ``kc1`` to ``kc3``, ``eta`` and ``boundary_layer`` are the
    experiment gains of Section 4.6; the thesis gives nothing else. The choices are justified in
    ``docs/theory.md`` ("Chapter 4 controllers").

    Parameters
    ----------
    kc1
        The printed ``k_c1 = diag(20, 20, 10)``, height 10 (Chapter 3's). Under the default
        ``printed`` pairing it multiplies the error, ``sigma' = e'' + kc2 e' + kc1 e`` (roll,
        pitch ``s^2 + 100 s + 20``: poles -0.2 and -99.8); under ``ch3`` the rate error, as in
        Chapters 3 and 6, ``sigma' = e'' + kc1 e' + kc2 e`` (``s^2 + 20 s + 100``, yaw and
        height ``s^2 + 10 s + 25``: critically damped).
    kc2
        The printed ``k_c2 = diag(100, 100, 25)``, height 25: the rate gain under ``printed``,
        the error gain under ``ch3``.
    kc3
        Discontinuous gain of (4-27), (4-30): the printed ``diag(12, 12, 10)``; height 1 m/s^2
        (the thesis gives none: small, so that the 0.6 kg payload of Section 4.5, a 2.9 m/s^2
        deficit, leaves the layer and the mass is estimated as Fig. 4.7 shows).
    eta
        ``eta`` of Theorems 4.1, 4.2 (0.1): enters only the condition ``kc3 >= eta + D_d``.
    boundary_layer
        ``Phi`` (m/s or rad/s): the printed ``[0.2, 0.2, 0.15]``, height 0.1 (Chapter 3's). For
        AFSMC the design thickness ``Phi0`` the fuzzy layer starts from.
    gamma_gain
        Gain of (4-31), ``Gamma_hat' = gamma_gain sigma_Delta``; printed 1 (kept).
    psi_gain
        Gain of (4-32), ``Psi_hat' = -psi_gain rho sigma_Delta``; printed 1. Attitude
        ``(0.005, 0.005, 0.01)`` kg m^2 s^3/rad^2, height 0.1 kg s^3/m^2: outside the layer
        the adaptation oscillates at about ``|rho| sqrt(psi_gain / Psi0)``, 5 rad/s on the
        attitude (``|rho| ~ kc3``) and 2.6 rad/s on the height (``|rho| ~ g``), half the
        sliding motion and below the 15 rad/s motors; the printed 1 gives 70 rad/s on roll and
        pitch and loses the 15 rad/s plant.
    psi_bounds
        ``(lo, hi)``: ``Psi_hat`` is projected onto ``[lo, hi] Psi0`` (0.2, 10), as in Chapter 6.
    gamma_bound
        ``|Gamma_hat_i|`` is projected onto ``gamma_bound`` times the largest ``|nu_i|`` the
        healthy motors produce in that channel (1).
    switching_gain_rate
        cASMC: ``gamma_K`` of ``K_hat' = gamma_K |sigma|`` (``|sigma_Delta|`` under the
        ``sigma_delta`` reading), 1/s: 50 on the attitude, 5 on the height.
    switching_gain_bounds
        cASMC: ``K_hat`` is kept in ``[lo, hi] kc3`` (1, 10); it starts at ``kc3``.
    min_tilt_cosine
        Lower bound on ``cos phi cos theta`` in the height channel (0.1, about 84 degrees).

    Raises
    ------
    ValueError
        For a gain vector of the wrong length or with a non-positive entry, or bounds out of
        order.
    """

    kc1: tuple[float, ...] = (20.0, 20.0, 10.0, 10.0)
    kc2: tuple[float, ...] = (100.0, 100.0, 25.0, 25.0)
    kc3: tuple[float, ...] = (12.0, 12.0, 10.0, 1.0)
    eta: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1)
    boundary_layer: tuple[float, ...] = (0.2, 0.2, 0.15, 0.1)
    gamma_gain: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    psi_gain: tuple[float, ...] = (0.005, 0.005, 0.01, 0.1)
    psi_bounds: tuple[float, float] = (0.2, 10.0)
    gamma_bound: float = 1.0
    switching_gain_rate: tuple[float, ...] = (50.0, 50.0, 50.0, 5.0)
    switching_gain_bounds: tuple[float, float] = (1.0, 10.0)
    min_tilt_cosine: float = 0.1

    def __post_init__(self) -> None:
        for name in ("kc1", "kc2", "kc3", "eta", "boundary_layer", "gamma_gain", "psi_gain",
                     "switching_gain_rate"):
            object.__setattr__(self, name, positive_vector(name, getattr(self, name), 4,
                                                           CHANNEL_NAMES))
        for name in ("psi_bounds", "switching_gain_bounds"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (0.0 < lo <= 1.0 <= hi < np.inf):
                raise ValueError(f"{name} must satisfy 0 < lo <= 1 <= hi, got {(lo, hi)}")
            object.__setattr__(self, name, (lo, hi))
        object.__setattr__(self, "gamma_bound", positive("gamma_bound", self.gamma_bound))
        if not 0.0 < self.min_tilt_cosine <= 1.0:
            raise ValueError(f"min_tilt_cosine must lie in (0, 1], got {self.min_tilt_cosine}")

    def sliding_poles(self, gain_pairing: str = GAIN_PAIRING.default) -> np.ndarray:
        """(4, 2) roots of the sliding motion per channel: ``s^2 + kc1 s + kc2`` (the ``"ch3"``
        pairing), or ``s^2 + kc2 s + kc1`` (``"printed"``)."""
        rate, error = ((self.kc1, self.kc2) if GAIN_PAIRING.check(gain_pairing) == "ch3"
                       else (self.kc2, self.kc1))
        return np.array([np.roots([1.0, a, b]) for a, b in zip(rate, error, strict=True)])

    @property
    def switching_gain(self) -> np.ndarray:
        """``k = kc3 / Phi`` (1/s), the gain of the law inside the boundary layer under the
        ``ratio`` reading of (4-28); under the default ``clip`` it is ``kc3``."""
        return np.asarray(self.kc3) / np.asarray(self.boundary_layer)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in asdict(self).items()}


# --------------------------------------------------------------------------------------------
# the equations, one function each
# --------------------------------------------------------------------------------------------


def nominal_psi(vehicle: Vehicle) -> np.ndarray:
    """``Psi0 = (I_xx, I_yy, I_zz, m)``: ``h2^-1`` of (4-7) and the height channel's mass."""
    return np.array([*vehicle.body.inertia, vehicle.body.mass], dtype=float)


def body_rate_matrix(euler: Symbolic, form: str = "full") -> Symbolic:
    """``h1^-1`` of (4-3), in closed form: the matrix from Euler-angle rates to body rates.

    ``[[1, 0, -sin theta], [0, cos phi, sin phi cos theta], [0, -sin phi, cos phi cos theta]]``,
    finite at every attitude (``h1`` itself is singular at ``theta = +-90`` degrees). The
    identity for the small-angle form, whose rate states are the Euler rates.
    """
    if form == "small_angle":
        return ca.DM.eye(3)
    phi, theta = euler[0], euler[1]
    cf, sf, ct, st = ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta)
    return ca.vertcat(ca.horzcat(1.0, 0.0, -st),
                      ca.horzcat(0.0, cf, sf * ct),
                      ca.horzcat(0.0, -sf, cf * ct))


def channel_state(y: Symbolic, vehicle: Vehicle) -> tuple[Symbolic, Symbolic]:
    """``(q, q')`` of the four channels from the 12 measured rigid-body states.

    ``q = (phi, theta, psi, z)``; the Euler-angle rates are ``h1 x2`` of (4-2) (the rate states
    themselves for the small-angle form).
    """
    euler = y[6:9]
    return (ca.vertcat(euler, y[2]),
            ca.vertcat(euler_rates(euler, y[9:12], vehicle.form), y[5]))


# --------------------------------------------------------------------------------------------
# the laws
# --------------------------------------------------------------------------------------------


def asmc4_law(vehicle: Vehicle, gains: Ch4Gains | None = None, *, observer: bool = False,
              observer_gains: ObserverGains | None = None,
              position_loop: PositionLoop | None = None,
              boundary_layer: str = BOUNDARY_LAYER.default,
              gain_pairing: str = GAIN_PAIRING.default,
              psi_adaptation: str = PSI_ADAPTATION.default) -> ControllerLaw:
    """Proposed adaptive integral SMC of Chapter 4 (ASMC4), (4-19), (4-30) to (4-33).

    ``Gamma_hat`` (4-31) and ``Psi_hat`` (4-32) enter both the continuous part and the
    discontinuous part ``-Psi_hat h1^-1 kc3 sat(sigma / Phi)`` of (4-30); ``Phi`` is fixed.

    Parameters
    ----------
    vehicle
        A quadrotor (4 motors, effectiveness of rank 4); ``Psi0`` is its nominal inertia and
        mass.
    gains
        :class:`Ch4Gains` (Section 4.6's values by default).
    observer
        Add the nonlinear disturbance observer (4-39) to (4-42) and use the law (4-43), (4-44).
    observer_gains
        :class:`~controllers.disturbance_observer.ObserverGains` (``l = 10`` rad/s, lag model).
    position_loop
        PD outer loop from the x, y reference to phi_d, theta_d (Chapter 3's
        :class:`~controllers.smc.PositionLoop`); ``None`` takes phi_d, theta_d from the
        reference and leaves x, y free, as Sections 4.5 and 4.6 fly.
    boundary_layer
        The reading of the boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`):
        ``"ratio"`` (``kc3 sat(sigma / Phi)``) or ``"clip"`` (``kc3 clip(sigma, -Phi, Phi)``).
    gain_pairing
        The reading of (4-19) (:data:`controllers.readings.GAIN_PAIRING`): ``"ch3"`` (``kc1``
        on ``e'``, ``kc2`` on ``e``) or ``"printed"`` (``kc2`` on ``e'``, ``kc1`` on ``e``).
    psi_adaptation
        The reading of the ``Psi_hat`` gain of (4-32)
        (:data:`controllers.readings.PSI_ADAPTATION`): ``"tuned"`` (``gains.psi_gain``) or
        ``"printed"`` (unit gain).

    Returns
    -------
    ControllerLaw
        Motor output. Diagnostics (per channel in
        :data:`~controllers.quadrotor_channels.CHANNELS` order unless noted):
        ``sigma``, ``sigma_delta``, ``Phi``, ``Psi_hat``, ``Gamma_hat``, ``Psi_hat_rate`` (the
        unprojected rate of (4-32)), ``nu`` (demanded U_z, U_phi, U_theta, U_psi), ``u0``,
        ``u1`` (continuous and discontinuous parts, per motor), ``saturated`` (per motor),
        ``reference`` (the six channel references used), ``valid``; with the observer
        ``d_hat`` (roll, pitch, yaw body axes, rad/s^2).

    Raises
    ------
    ValueError
        For a vehicle that is not a quadrotor with an effectiveness of rank 4.
    """
    return _build(vehicle, gains, "asmc4", observer=observer, observer_gains=observer_gains,
                  loop=position_loop, boundary_layer=boundary_layer, gain_pairing=gain_pairing,
                  psi_adaptation=psi_adaptation)


def afsmc_law(vehicle: Vehicle, gains: Ch4Gains | None = None, *,
              fuzzy: FuzzyBoundaryLayer | None = None, observer: bool = False,
              observer_gains: ObserverGains | None = None,
              position_loop: PositionLoop | None = None,
              boundary_layer: str = BOUNDARY_LAYER.default,
              gain_pairing: str = GAIN_PAIRING.default,
              psi_adaptation: str = PSI_ADAPTATION.default,
              fuzzy_rate: str = FUZZY_RATE.default) -> ControllerLaw:
    """Proposed adaptive fuzzy SMC (AFSMC): ASMC4 with the fuzzy boundary layer (4-34).

    ``Phi_i(k) = Phi_i(k-1) + Delta Phi_i(k-1)`` with ``Delta Phi_i`` from Table 4.2 on
    ``|sigma_i|`` and ``|Psi_hat_i'|``
    (:class:`~controllers.fuzzy_boundary_layer.FuzzyBoundaryLayer`), starting from
    ``gains.boundary_layer``.

    Parameters
    ----------
    vehicle, gains, observer, observer_gains, position_loop
        As for :func:`asmc4_law`.
    boundary_layer, gain_pairing, psi_adaptation
        Readings, as for :func:`asmc4_law`.
    fuzzy
        The fuzzy system (defaults of
        :class:`~controllers.fuzzy_boundary_layer.FuzzyBoundaryLayer`).
    fuzzy_rate
        The reading of the rate (4-34) reads (:data:`controllers.readings.FUZZY_RATE`):
        ``"unprojected"`` (the rate (4-32) asks for) or ``"projected"`` (the change made).

    Returns
    -------
    ControllerLaw
        As :func:`asmc4_law`, with ``Phi`` varying and ``Phi_rate`` (the fuzzy output
        ``Delta Phi / dt`` before the bounds, per channel) added.
    """
    return _build(vehicle, gains, "afsmc", fuzzy=fuzzy if fuzzy is not None
                  else FuzzyBoundaryLayer(), observer=observer, observer_gains=observer_gains,
                  loop=position_loop, boundary_layer=boundary_layer, gain_pairing=gain_pairing,
                  psi_adaptation=psi_adaptation, fuzzy_rate=fuzzy_rate)


def casmc_law(vehicle: Vehicle, gains: Ch4Gains | None = None, *,
              casmc_adaptation: str = CASMC_ADAPTATION.default, observer: bool = False,
              observer_gains: ObserverGains | None = None,
              position_loop: PositionLoop | None = None,
              boundary_layer: str = BOUNDARY_LAYER.default,
              gain_pairing: str = GAIN_PAIRING.default) -> ControllerLaw:
    """The compared adaptive SMC of [39] (cASMC), as the thesis describes it (a reading).

    The model-based integral SMC (4-27) with the nominal ``F`` and ``H`` of (4-11)
    (:func:`models.subsystems.attitude_affine_function`) whose discontinuous gain is adapted
    and nothing else: ``u = E^+ nu`` with ``tau = Psi0 h1^-1 (q_d'' - kc1 e' - kc2 e - F -
    K_hat sat(sigma / Phi))``, the height alike with ``F = -g``, and
    ``K_hat_i' = gamma_K |sigma_Delta,i|`` (or ``|sigma_i|``) from ``K_hat(t0) = kc3``.

    Parameters
    ----------
    vehicle, gains, observer, observer_gains, position_loop
        As for :func:`asmc4_law` (``gains.switching_gain_rate`` and
        ``gains.switching_gain_bounds`` set the adaptation).
    casmc_adaptation
        The reading of Remark 4.1 (:data:`controllers.readings.CASMC_ADAPTATION`):
        ``"sigma_delta"``: adapt only outside the boundary layer; ``"sigma"``:
        ``K_hat' = gamma_K |sigma|``, which never stops (Remark 4.1 says the schemes of
        [16, 39, 47] adapt on the sliding variable).
    boundary_layer, gain_pairing
        Readings, as for :func:`asmc4_law`.

    Returns
    -------
    ControllerLaw
        Motor output; diagnostics as :func:`asmc4_law` with ``K_hat`` added, ``Psi_hat`` the
        constant ``Psi0`` and ``Gamma_hat`` the model's ``H^-1 F`` (0 for the height), which
        this law uses in place of the estimates; no ``Psi_hat_rate``.
    """
    return _build(vehicle, gains, "casmc", casmc_adaptation=casmc_adaptation,
                  observer=observer, observer_gains=observer_gains, loop=position_loop,
                  boundary_layer=boundary_layer, gain_pairing=gain_pairing)


def _build(vehicle: Vehicle, gains: Ch4Gains | None, variant: Variant, *,
           fuzzy: FuzzyBoundaryLayer | None = None,
           casmc_adaptation: str = CASMC_ADAPTATION.default,
           observer: bool = False, observer_gains: ObserverGains | None = None,
           loop: PositionLoop | None = None, boundary_layer: str = BOUNDARY_LAYER.default,
           gain_pairing: str = GAIN_PAIRING.default,
           psi_adaptation: str = PSI_ADAPTATION.default,
           fuzzy_rate: str = FUZZY_RATE.default) -> ControllerLaw:
    """Assemble one of the three laws (module docstring for the equations)."""
    gains = gains if gains is not None else Ch4Gains()
    readings = {"boundary_layer": boundary_layer, "gain_pairing": gain_pairing}
    readings.update({"casmc_adaptation": casmc_adaptation} if variant == "casmc"
                    else {"psi_adaptation": psi_adaptation})
    if variant == "afsmc":
        readings["fuzzy_rate"] = fuzzy_rate
    for key, value in readings.items():
        LAW_READINGS[key].check(value)
    observer_gains = observer_gains if observer_gains is not None else ObserverGains()
    pinv = quadrotor_pseudo_inverse(vehicle, "the Chapter 4 laws (4 motors, Fig. 4.1)")
    psi0 = nominal_psi(vehicle)
    g = vehicle.body.gravity
    proposed = variant != "casmc"

    sizes: dict[str, int] = {"integral": 4, "offset": 4}
    sizes.update({"Gamma_hat": 4, "Psi_hat": 4} if proposed else {"K_hat": 4})
    if variant == "afsmc":
        sizes["Phi"] = 4  # Phi - Phi0, so that a law built with a scaled Phi0 starts on it
    dob = DisturbanceObserver(vehicle, observer_gains, pinv) if observer else None
    name = f"{vehicle.name}_{variant}" + ("_dob" if observer else "")
    law = SlidingModeBuilder(name, sizes, hooks=(dob,) if dob is not None else (),
                             boundary_layer=boundary_layer)
    y, dt, state = law.y, law.dt, law.state

    kc1, kc2, kc3 = (ca.DM(getattr(gains, k)) for k in ("kc1", "kc2", "kc3"))
    # (4-19): the rate gain and the error gain of sigma' = e'' + rate e' + error e.
    rate_gain, error_gain = (kc1, kc2) if gain_pairing == "ch3" else (kc2, kc1)
    phi0 = ca.DM(gains.boundary_layer)
    layer = phi0 + state["Phi"] if variant == "afsmc" else phi0

    q, q_dot = channel_state(y, vehicle)
    value, rate, accel, reference = channel_references(y, law.r, vehicle, loop)
    e, e_dot = q - value, q_dot - rate
    sigma = law.integral_surface(e, e_dot, rate_gain, error_gain)               # (4-19)
    switching_gain = kc3 if proposed else state["K_hat"]
    switching = switching_gain * law.saturation(sigma, layer)
    sigma_delta = law.boundary_distance(sigma, layer)                            # (4-33)

    euler, x2 = y[6:9], y[9:12]
    w_inv = body_rate_matrix(euler, vehicle.form)
    if dob is not None:
        d_hat, compensation = dob.estimate(state, euler, x2)
    else:
        compensation = ca.DM.zeros(4)
    w = accel - rate_gain * e_dot - error_gain * e - switching - compensation  # (4-30), (4-43)
    rho = w + ca.DM([0.0, 0.0, 0.0, g])  # the height's gravity is known
    tilt = ca.fmax(ca.cos(euler[0]) * ca.cos(euler[1]), gains.min_tilt_cosine)

    if proposed:
        gamma_hat, psi_hat = state["Gamma_hat"], state["Psi_hat"]
    else:
        # (4-27): the model's H^-1 F in place of Gamma_hat, the nominal h2^-1 for Psi_hat.
        drift = _model_drift(vehicle, euler, x2)
        gamma_hat = ca.vertcat(ca.DM(psi0[:3]) * ca.mtimes(w_inv, drift), 0.0)
        psi_hat = ca.DM(psi0)

    def virtual(bracket: Symbolic, bias: Symbolic) -> Symbolic:
        """(4-30) per channel, rows reordered to (U_z, U_phi, U_theta, U_psi)."""
        torque = -bias[0:3] + psi_hat[0:3] * ca.mtimes(w_inv, bracket[0:3])
        thrust = (psi_hat[3] * bracket[3] - bias[3]) / tilt
        return ca.vertcat(thrust, torque)

    nu = virtual(rho, gamma_hat)
    nu1 = virtual(-switching, ca.DM.zeros(4))
    u = ca.mtimes(ca.DM(pinv), nu)
    u1 = ca.mtimes(ca.DM(pinv), nu1)

    for key, val in (("sigma", sigma), ("sigma_delta", sigma_delta), ("Phi", ca.SX(layer)),
                     ("Psi_hat", ca.SX(psi_hat)), ("Gamma_hat", gamma_hat)):
        law.diagnose(key, val)
    if proposed:
        psi_gain = gains.psi_gain if psi_adaptation == "tuned" else (1.0,) * 4
        psi_rate = -ca.DM(psi_gain) * rho * sigma_delta  # (4-32), (4-44)
        gamma_rate = ca.DM(gains.gamma_gain) * sigma_delta  # (4-31)
        lo, hi = gains.psi_bounds
        bound = ca.DM(gains.gamma_bound * channel_authority(vehicle))
        law.adapt("Gamma_hat", gamma_hat + dt * gamma_rate, -bound, bound)
        psi_next = law.adapt("Psi_hat", psi_hat + dt * psi_rate, lo * ca.DM(psi0),
                             hi * ca.DM(psi0))
        law.diagnose("Psi_hat_rate", psi_rate)
        if variant == "afsmc":
            assert fuzzy is not None
            # (4-34) reads the rate asked for, or the change the projection let through.
            fed = psi_rate if fuzzy_rate == "unprojected" else (psi_next - psi_hat) / dt
            layer_rate = fuzzy.layer_rate(layer, phi0, ca.fabs(sigma), ca.fabs(fed),
                                          ca.DM(psi0))
            law.adapt("Phi", fuzzy.next_layer(layer, phi0, layer_rate, dt) - phi0)    # (4-34)
            law.diagnose("Phi_rate", layer_rate)
    else:
        k_hat = state["K_hat"]
        drive = ca.fabs(sigma_delta if casmc_adaptation == "sigma_delta" else sigma)
        lo, hi = gains.switching_gain_bounds
        law.adapt("K_hat", k_hat + dt * ca.DM(gains.switching_gain_rate) * drive,
                  lo * kc3, hi * kc3)
        law.diagnose("K_hat", k_hat)
    if dob is not None:
        dob.advance(law, x2, u)
        law.diagnose("d_hat", d_hat)

    a = vehicle.actuators
    for key, val in (("nu", nu), ("u0", u - u1), ("u1", u1),
                     ("saturated", ca.logic_or(u < a.u_min, u > a.u_max)),
                     ("reference", reference)):
        law.diagnose(key, val)
    errors = ca.Function(f"{name}_errors", [law.y, law.r], [e, e_dot], ["y", "r"],
                         ["e", "e_dot"])

    def initial_state(y0: np.ndarray, r0: np.ndarray) -> dict[str, np.ndarray]:
        """``sigma(t0) = 0`` (zero integral, ``offset = kc1 e(t0) + e'(t0)``), the estimates at
        their nominal values (``Gamma_hat = 0``, ``Psi_hat = Psi0``, ``K_hat = kc3``,
        ``Phi = Phi0``); the observer's hook adds ``d_hat(t0) = 0`` and the lag model at the
        first command."""
        e0, ed0 = (np.asarray(v, dtype=float).reshape(-1) for v in errors(y0, r0))
        offset_gain = gains.kc1 if gain_pairing == "ch3" else gains.kc2
        parts = {"integral": np.zeros(4), "offset": np.asarray(offset_gain) * e0 + ed0,
                 "Gamma_hat": np.zeros(4), "Psi_hat": psi0, "K_hat": np.asarray(gains.kc3),
                 "Phi": np.zeros(4)}
        return {key: parts[key] for key in sizes}

    parameters: dict[str, Any] = {
        "law": variant, "observer": observer, "channels": list(CHANNELS),
        "gains": gains.to_dict(), "psi_nominal": psi0.tolist(),
        "position_loop": None if loop is None else asdict(loop),
        "state_layout": law.layout.to_dict(),
    }
    if fuzzy is not None:
        parameters["fuzzy"] = fuzzy.to_dict()
    if observer:
        parameters["observer_gains"] = observer_gains.to_dict()
    parameters["readings"] = readings
    return law.build(u, output="motor", initial_state=initial_state, parameters=parameters,
                     guard=True)


def _model_drift(vehicle: Vehicle, euler: Symbolic, x2: Symbolic) -> Symbolic:
    """``F(x1, x2)`` of (4-11) at the nominal inertia, no rotor speed, no external torque.

    From :func:`models.subsystems.attitude_affine_function` for the full model; the gyroscopic
    coupling ``f2`` of (4-6) for the small-angle form, whose rate states are the Euler rates.
    """
    theta = ca.DM(vehicle.nominal_uncertain)
    if vehicle.form == "small_angle":
        return body_angular_acceleration(x2, ca.DM.zeros(3), theta[1:4])
    drift, _, _ = attitude_affine_function(vehicle)(euler, x2, 0.0, ca.DM.zeros(3), theta)
    return drift
