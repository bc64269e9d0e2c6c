"""Integral sliding-mode virtual control for control allocation, Chapter 6 (ASMCA, NSMCA).

The high-level controller of Fig. 6.2 computes the virtual control
``nu = (U_z, U_phi, U_theta, U_psi)`` for an allocator, one channel at a time
(i = 1..4: height, roll, pitch, yaw) on the transformed state (6-6)
``x = [z, z', phi, phi', theta, theta', psi, psi']`` with the Euler-angle rates formed from the
measured body rates by (2-3). Each channel is ``x_{2i}' = f_i(x) + h_i nu_i + d_i`` (6-11);
``f_i`` and ``h_i`` come from :func:`models.subsystems.channel_affine_function` with
``Omega = 0`` and ``d_ext = 0``: the controller does not know the disturbance ``d_i``, as in
(6-26).

Per channel, with ``e1 = x_{2i-1} - x_{2i-1}^d`` and ``e2 = x_{2i} - x_{2i}^d``:

* sliding variable (6-24)
  ``sigma = e2 + k2 e1 + k1 int_{t0}^t e1 - k2 e1(t0) - e2(t0)``;
* nominal acceleration (the bracket of (6-31) and (6-33))
  ``a = x_{2i}^d' - k2 e2 - k1 e1 - f_i(x)``;
* control (6-33) ``nu = Upsilon_hat (a - kc sat(sigma / Phi)) / g(x)``, NSMCA (6-31) with
  ``Upsilon_hat`` fixed at its nominal value;
* boundary-layer distance (6-34) ``sigma_Delta = sigma - Phi sat(sigma / Phi)``;
* adaptation (6-35) ``Upsilon_hat' = -gamma (a - kc sat(sigma / Phi)) sigma_Delta``.

``kc sat(sigma / Phi)`` is written as printed; the law computes it under the reading of the
boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`): ``kc clip(sigma, -Phi, Phi)``
under the default ``clip`` (in-layer gain ``kc``, switching level ``kc Phi``), the printed
ratio under ``ratio`` (in-layer gain ``kc / Phi``). ``sigma_Delta`` is the same distance to the
layer under both.

Here ``g(x) = h_i(x) / h_i(0)`` is the state-dependent part of ``h_i``: ``cos phi cos theta`` for
height and 1 for the attitude channels, so ``Upsilon_hat`` estimates ``m`` and ``I_xx``,
``I_yy``, ``I_zz``.

Discretisation (forward Euler at the control period ``dt``): the integral of ``e1`` and
``Upsilon_hat`` at step k+1 are those at step k plus ``dt`` times their rates at step k, so the
command at t_k uses the integral up to t_{k-1}, and ``sigma(t0) = 0`` exactly.

Controller state ``s`` (12 values, :data:`STATE_LAYOUT`): ``integral`` (the integral of ``e1``
per channel), ``offset`` (``k2 e1(t0) + e2(t0)``, held constant) and ``upsilon``
(``Upsilon_hat`` per channel, in kg and kg m^2). The law is built on the sliding-mode skeleton
(:mod:`controllers.sliding_mode`).

The consistent forms of the printed equations (the height channel's parametrisation, the sign
and gain of (6-35), the projection, the tilt guard, the rates) and the motor-lag finding are
derived in ``docs/theory.md`` ("Chapter 6 controllers").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np

from models.dynamics import euler_rates
from models.references import CHANNELS
from models.subsystems import channel_affine_function
from models.validation import positive_vector
from models.vehicle import Vehicle

from .base import ControllerLaw, StateLayout
from .readings import BOUNDARY_LAYER
from .sliding_mode import SlidingModeBuilder

__all__ = [
    "DIAGNOSTICS",
    "STATE_LAYOUT",
    "STATE_SLICES",
    "SUBSYSTEM_CHANNELS",
    "Ch6Gains",
    "adaptation_rate",
    "asmca_law",
    "channel_state",
    "nominal_acceleration",
    "nominal_upsilon",
    "nsmca_law",
    "smc_virtual_control",
    "tracking_errors",
]

#: Reference channels of the four subsystems (height, roll, pitch, yaw), in ``CHANNELS``.
SUBSYSTEM_CHANNELS: tuple[str, ...] = ("z", "phi", "theta", "psi")

#: The controller state: the integral of ``e1`` per channel, ``offset`` (``k2 e1(t0) + e2(t0)``,
#: held constant) and ``Upsilon_hat`` per channel (kg and kg m^2).
STATE_LAYOUT = StateLayout({"integral": 4, "offset": 4, "upsilon": 4})
#: Slices of the controller state.
STATE_SLICES: Mapping[str, slice] = STATE_LAYOUT.slices

#: Slices of the diagnostics vector.
DIAGNOSTICS: Mapping[str, slice] = StateLayout(
    {"sigma": 4, "boundary_layer": 4, "upsilon": 4, "v_demand": 4}).slices

Symbolic = ca.SX | ca.MX


@dataclass(frozen=True)
class Ch6Gains:
    """Gains of the sliding-mode virtual controllers of Section 6.4.1.

    Per channel (height, roll, pitch, yaw).

    Attributes
    ----------
    k1
        ``k_i1`` of (6-24), the position (and integral) gain, 1/s^2: 25, 100, 100, 25.
    k2
        ``k_i2`` of (6-24), the rate gain, 1/s: 10, 20, 20, 10. On the sliding surface
        ``e'' + k2 e' + k1 e = 0`` (6-25), (6-28): critically damped, ``omega_n = sqrt(k1)``
        = 5, 10, 10, 5 rad/s.
    kc
        Discontinuous gain ``k_ci`` of (6-29), in m/s^2 or rad/s^2: 5, 10, 10, 5.
    boundary_layer
        ``Phi_i`` of (6-30), in m/s or rad/s: 0.1 for all channels.
    adaptation_gain
        ``gamma_i`` multiplying (6-35) (the thesis prints none, i.e. 1); units
        ``Upsilon`` s^3 / (unit of x)^2.
    upsilon_bounds
        ``(lo, hi)``: ``Upsilon_hat`` is kept in ``[lo, hi]`` times its nominal value.
    min_tilt_cosine
        Lower bound on ``cos phi cos theta`` in the height channel.
    """

    k1: tuple[float, ...] = (25.0, 100.0, 100.0, 25.0)
    k2: tuple[float, ...] = (10.0, 20.0, 20.0, 10.0)
    kc: tuple[float, ...] = (5.0, 10.0, 10.0, 5.0)
    boundary_layer: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1)
    adaptation_gain: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    upsilon_bounds: tuple[float, float] = (0.2, 10.0)
    min_tilt_cosine: float = 0.1

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "kc", "boundary_layer", "adaptation_gain"):
            value = positive_vector(name, getattr(self, name), 4, "height, roll, pitch, yaw")
            object.__setattr__(self, name, value)
        lo, hi = (float(v) for v in self.upsilon_bounds)
        if not (0.0 < lo <= 1.0 <= hi < np.inf):
            raise ValueError(f"upsilon_bounds must satisfy 0 < lo <= 1 <= hi, got {(lo, hi)}")
        object.__setattr__(self, "upsilon_bounds", (lo, hi))
        if not 0.0 < self.min_tilt_cosine <= 1.0:
            raise ValueError(f"min_tilt_cosine must lie in (0, 1], got {self.min_tilt_cosine}")

    @property
    def natural_frequency(self) -> np.ndarray:
        """``omega_n = sqrt(k_i1)`` of the sliding dynamics (6-25), rad/s."""
        return np.sqrt(self.k1)

    @property
    def damping(self) -> np.ndarray:
        """``zeta = k_i2 / (2 sqrt(k_i1))`` of the sliding dynamics (6-25)."""
        return np.asarray(self.k2) / (2.0 * np.sqrt(self.k1))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in asdict(self).items()}


# --------------------------------------------------------------------------------------------
# the equations, one function each
# --------------------------------------------------------------------------------------------


def channel_state(y: Symbolic, vehicle: Vehicle) -> Symbolic:
    """Transformed state (6-6) from the 12 measured rigid-body states.

    Euler-angle rates are ``T_B^I(phi, theta) [p, q, r]`` of (2-3) for the full model and the
    measured rates themselves for the small-angle form.
    """
    euler = y[6:9]
    rate = euler_rates(euler, y[9:12], vehicle.form)
    return ca.vertcat(y[2], y[5], euler[0], rate[0], euler[1], rate[1], euler[2], rate[2])


def tracking_errors(x: Symbolic, r: Symbolic) -> tuple[Symbolic, Symbolic, Symbolic]:
    """``(e1, e2, x2d_dot)`` of the four channels, Section 6.3.2.

    ``e1 = x_{2i-1} - x_{2i-1}^d``, ``e2 = x_{2i} - x_{2i}^d`` and the desired acceleration
    ``x_{2i}^d'``, from the transformed state (6-6) and the flattened (6, 3) reference.
    """
    rows = [CHANNELS.index(c) for c in SUBSYSTEM_CHANNELS]
    value = ca.vertcat(*[r[3 * c] for c in rows])
    rate = ca.vertcat(*[r[3 * c + 1] for c in rows])
    accel = ca.vertcat(*[r[3 * c + 2] for c in rows])
    position = ca.vertcat(x[0], x[2], x[4], x[6])
    velocity = ca.vertcat(x[1], x[3], x[5], x[7])
    return position - value, velocity - rate, accel


def nominal_acceleration(e1: Symbolic, e2: Symbolic, x2d_dot: Symbolic, f: Symbolic,
                         k1: Symbolic, k2: Symbolic) -> Symbolic:
    """``a = x_{2i}^d' - k2 e2 - k1 e1 - f_i(x)``, the bracket of (6-27), (6-31) and (6-33)."""
    return x2d_dot - k2 * e2 - k1 * e1 - f


def smc_virtual_control(upsilon: Symbolic, gain_shape: Symbolic, accel: Symbolic,
                        kc: Symbolic, switching: Symbolic) -> Symbolic:
    """Virtual control (6-33): ``nu = Upsilon_hat (a - kc sat(sigma / Phi)) / g(x)``.

    With ``Upsilon_hat = h^-1`` (nominal) this is (6-31). ``gain_shape`` is ``g(x)`` of the
    module docstring (``cos phi cos theta`` for height, 1 otherwise).
    """
    return upsilon * (accel - kc * switching) / gain_shape


def adaptation_rate(accel: Symbolic, kc: Symbolic, switching: Symbolic,
                    sigma_delta: Symbolic, gamma: Symbolic) -> Symbolic:
    """``Upsilon_hat' = gamma (-x_2d' + k2 e2 + k1 e1 + f + kc sat) sigma_Delta``, (6-35).

    Written with ``a`` of :func:`nominal_acceleration`: ``-gamma (a - kc sat) sigma_Delta``.
    """
    return -gamma * (accel - kc * switching) * sigma_delta


# --------------------------------------------------------------------------------------------
# the control law
# --------------------------------------------------------------------------------------------


def nominal_upsilon(vehicle: Vehicle) -> np.ndarray:
    """``Upsilon_i = 1 / h_i`` at hover from the extracted model: ``[m, I_xx, I_yy, I_zz]``."""
    _, h, _ = channel_affine_function(vehicle)(np.zeros(8), 0.0, np.zeros(6),
                                               vehicle.nominal_uncertain)
    return 1.0 / np.asarray(h, dtype=float).reshape(-1)


def _error_function(vehicle: Vehicle) -> ca.Function:
    y, r = ca.SX.sym("y", 12), ca.SX.sym("r", 18)
    e1, e2, _ = tracking_errors(channel_state(y, vehicle), r)
    return ca.Function("ch6_errors", [y, r], [e1, e2], ["y", "r"], ["e1", "e2"])


def asmca_law(vehicle: Vehicle, gains: Ch6Gains | None = None, *, adaptive: bool = True,
              name: str | None = None,
              boundary_layer: str = BOUNDARY_LAYER.default) -> ControllerLaw:
    """Adaptive (ASMCA, (6-33) to (6-35)) or normal (NSMCA, (6-31)) sliding-mode virtual control.

    Parameters
    ----------
    vehicle
        The vehicle; ``f_i`` and ``h_i`` of (6-7) to (6-10) are extracted from its equations
        at the nominal mass and inertia, ``Omega = 0`` and no external disturbance.
    gains
        Section 6.4.1 gains by default.
    adaptive
        True: ``Upsilon_hat`` follows (6-35) (ASMCA). False: it stays at ``h_i^-1`` (NSMCA).
    name
        Function name (a C identifier); ``"asmca"`` or ``"nsmca"`` by default.
    boundary_layer
        The reading of the boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`):
        ``"ratio"`` (``kc sat(sigma / Phi)``) or ``"clip"`` (``kc clip(sigma, -Phi, Phi)``).

    Returns
    -------
    ControllerLaw
        Output ``"virtual"``; state slices :data:`STATE_SLICES`, diagnostics
        :data:`DIAGNOSTICS` (``sigma``, ``boundary_layer``, ``upsilon``, ``v_demand``).
    """
    gains = gains if gains is not None else Ch6Gains()
    name = name if name is not None else ("asmca" if adaptive else "nsmca")
    upsilon0 = nominal_upsilon(vehicle)
    lo, hi = gains.upsilon_bounds
    k1, k2, kc = (ca.DM(getattr(gains, key)) for key in ("k1", "k2", "kc"))
    layer, gamma = ca.DM(gains.boundary_layer), ca.DM(gains.adaptation_gain)

    law = SlidingModeBuilder(name, STATE_LAYOUT.sizes, boundary_layer=boundary_layer)
    upsilon = law.state["upsilon"]
    x = channel_state(law.y, vehicle)
    f, h, _ = channel_affine_function(vehicle)(x, 0.0, ca.DM.zeros(6), vehicle.nominal_uncertain)
    gain_shape = ca.fmax(h * ca.DM(upsilon0), gains.min_tilt_cosine)
    e1, e2, x2d_dot = tracking_errors(x, law.r)
    sigma = law.integral_surface(e1, e2, k2, k1)                                    # (6-24)
    accel = nominal_acceleration(e1, e2, x2d_dot, f, k1, k2)
    switching = law.saturation(sigma, layer)
    nu = smc_virtual_control(upsilon, gain_shape, accel, kc, switching)
    if adaptive:
        rate = adaptation_rate(accel, kc, switching, law.boundary_distance(sigma, layer), gamma)
        law.adapt("upsilon", upsilon + law.dt * rate, lo * ca.DM(upsilon0), hi * ca.DM(upsilon0))
    else:
        law.hold("upsilon")
    for key, value in (("sigma", sigma), ("boundary_layer", layer), ("upsilon", upsilon),
                       ("v_demand", nu)):
        law.diagnose(key, value)
    errors = _error_function(vehicle)

    def initial_state(y0: np.ndarray, r0: np.ndarray) -> dict[str, np.ndarray]:
        """``offset = k2 e1(t0) + e2(t0)``, so ``sigma(t0) = 0`` in (6-24); ``Upsilon_hat`` at
        its nominal value."""
        e1_0, e2_0 = (np.asarray(v, dtype=float).reshape(-1) for v in errors(y0, r0))
        return {"integral": np.zeros(4), "offset": np.asarray(gains.k2) * e1_0 + e2_0,
                "upsilon": upsilon0}

    return law.build(nu, output="virtual", initial_state=initial_state, parameters={
        "scheme": "ASMCA" if adaptive else "NSMCA", "adaptive": adaptive,
        "upsilon_nominal": upsilon0.tolist(), **gains.to_dict(),
        "readings": {"boundary_layer": boundary_layer}})


def nsmca_law(vehicle: Vehicle, gains: Ch6Gains | None = None, *, name: str = "nsmca",
              boundary_layer: str = BOUNDARY_LAYER.default) -> ControllerLaw:
    """The normal sliding-mode control allocation (6-31): :func:`asmca_law` without adaptation."""
    return asmca_law(vehicle, gains, adaptive=False, name=name, boundary_layer=boundary_layer)
