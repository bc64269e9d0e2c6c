"""A model-based baseline for Chapter 5's fault estimation: an augmented-state Kalman filter.

Beyond the thesis. Chapter 5 motivates its bank of RNNs by the claim that model-based fault
estimation "may fail ... in the presence of model uncertainties" and cites the two-stage Kalman
filter used on the Qball-X4 ([81]: the actuator effectiveness appended to the state as a
random walk and estimated from the known model and the measurements). This module is that
filter in its plain, one-stage form, so that the RNN bank is compared with something:

* state ``X = (x, l)``: the vehicle's full state ``x`` (12 rigid-body states and the four lagged
  motor commands u* of (2-12)) and the effectiveness ``l = (l_1 .. l_4)`` (1 healthy);
* transition: the vehicle's own CasADi RK4 step (``models.vehicle.Vehicle.step``, the same
  equations the simulated plant uses) ``x_{k+1} = step(x_k, u_k, l_k, 0, theta0, dt)`` at the
  mass and inertia ``theta0`` of its model (the nominal ones unless it is given others:
  ``model_uncertain``), ``l_{k+1} = l_k + w_l`` (random walk);
* actuator noise (Section 5.4.1): a white noise of std ``sigma_u`` on the applied command
  enters the lagged commands, which it moves by ``(1 - exp(-omega dt)) sigma_u`` per period
  (the lag (2-12) over one period): that variance is added to their process noise
  (:attr:`KalmanSettings.command_noise_std`);
* measurement: the 12 rigid-body states with white noise, ``y = x_rigid + v``;
* Jacobians of the step by CasADi (``ca.jacobian``), never a hand-written model.

The whole predict-update cycle is one CasADi function, compiled to C (``codegen``) for the
simulator's loop. The 12 measurements, whose noise is independent, are processed one at a time
(a sequential update, equivalent to the batch update for diagonal R and free of a matrix
inverse). The covariance is symmetrised after each cycle; ``l`` is projected onto
:attr:`KalmanSettings.health_bounds`. Tuning and findings: ``docs/theory.md`` ("Chapter 5:
controller, Kalman baseline, data and studies").
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np

from codegen import VirtualMachineFunction, compile_function
from models.trim import hover_trim
from models.validation import positive
from models.vehicle import Vehicle

from .base import FusedEstimator

__all__ = ["KalmanEstimator", "KalmanSettings", "kalman_parameters", "kalman_step_function"]


def _std_vector(name: str, value: float | Sequence[float], size: int) -> tuple[float, ...]:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (size,))
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class KalmanSettings:
    """Noise model and bounds of the augmented-state Kalman filter.

    Process noise is given as a spectral density (std per square-root second): the filter
    uses ``Q = diag(q^2) dt`` per period, so the tuning does not depend on the control rate.

    Parameters
    ----------
    measurement_std
        Std of the noise on the 12 measured rigid-body states (one value or 12), in their
        units. The default is the documented sensor-noise level of the Chapter 5 studies
        (``studies.fdd_data.NOISE_STD``): 2 mm, 1 cm/s, 2 mrad, 5 mrad/s.
    health_rate
        Random-walk density of each ``l_j``, 1/sqrt(s): 0.3, so that over 1 s the filter
        allows the effectiveness to move by 0.3 (an abrupt 25 % loss is tracked in well under
        a second; the noise of the estimate stays small).
    acceleration_std
        Density of unmodelled accelerations on the velocity and body-rate states,
        (m/s^2, rad/s^2) per sqrt(s): (0.05, 0.2); what the filter allows the model to be
        wrong by (the model is the plant's own equations, so only a parameter error, such as
        a payload, makes it wrong).
    kinematic_std
        Density on the position and angle states (their equations are exact kinematics):
        1e-4.
    lag_std
        Density on the lagged commands u* (1/sqrt(s)): 1e-3. They are not measured; the
        model of the lag is exact, so they follow the commands.
    initial_health_std
        Initial std of each ``l_j`` (from 1): 0.05.
    health_bounds
        ``l`` is projected onto ``[lo, hi]`` after each update: (0, 1.2). The upper bound is
        above 1 so that noise around a healthy motor is not clipped into a bias; the
        estimator reports ``min(l, 1)``.
    command_noise_std
        Std of the white noise the filter assumes on each applied motor command, per control
        period, in units of the normalised command (0: none). It adds
        ``((1 - exp(-omega dt)) command_noise_std)^2`` per period to the variance of each
        lagged command u* (``omega`` the motor bandwidth): the noise reaches the plant through
        the motor lag only.
    """

    measurement_std: float | tuple[float, ...] = (0.002, 0.002, 0.002, 0.01, 0.01, 0.01,
                                                  0.002, 0.002, 0.002, 0.005, 0.005, 0.005)
    health_rate: float = 0.3
    acceleration_std: tuple[float, float] = (0.05, 0.2)
    kinematic_std: float = 1e-4
    lag_std: float = 1e-3
    initial_health_std: float = 0.05
    health_bounds: tuple[float, float] = (0.0, 1.2)
    command_noise_std: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "measurement_std",
                           _std_vector("measurement_std", self.measurement_std, 12))
        object.__setattr__(self, "acceleration_std",
                           _std_vector("acceleration_std", self.acceleration_std, 2))
        for name in ("health_rate", "kinematic_std", "lag_std", "initial_health_std"):
            object.__setattr__(self, name, positive(name, getattr(self, name)))
        lo, hi = (float(v) for v in self.health_bounds)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo < 1.0 < hi):
            raise ValueError(f"health_bounds must satisfy 0 <= lo < 1 < hi, got {(lo, hi)}")
        object.__setattr__(self, "health_bounds", (lo, hi))
        noise = self.command_noise_std
        if not (isinstance(noise, int | float) and np.isfinite(noise) and noise >= 0.0):
            raise ValueError(f"command_noise_std must be non-negative and finite, got {noise!r}")
        object.__setattr__(self, "command_noise_std", float(noise))

    def process_density(self, n_motors: int) -> np.ndarray:
        """(12 + 2 m,) process-noise densities: position, velocity, angles, rates, u*, l."""
        a_lin, a_rot = self.acceleration_std
        k = self.kinematic_std
        return np.concatenate([np.full(3, k), np.full(3, a_lin), np.full(3, k),
                               np.full(3, a_rot), np.full(n_motors, self.lag_std),
                               np.full(n_motors, self.health_rate)])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in asdict(self).items()}


def _model_uncertain(vehicle: Vehicle, model_uncertain: Sequence[float] | None) -> np.ndarray:
    """The ``[m, I_xx, I_yy, I_zz]`` a filter predicts with (the vehicle's nominal ones if
    None), checked."""
    if model_uncertain is None:
        return np.asarray(vehicle.nominal_uncertain, dtype=float).copy()
    theta = np.asarray(model_uncertain, dtype=float).reshape(-1)
    if theta.shape != (4,) or not np.all(np.isfinite(theta)) or np.any(theta <= 0.0):
        raise ValueError(f"model_uncertain must be 4 positive values [m, I_xx, I_yy, I_zz], got "
                         f"{model_uncertain!r}")
    return theta


def kalman_parameters(vehicle: Vehicle, settings: KalmanSettings | None = None, *,
                      model_uncertain: Sequence[float] | None = None) -> np.ndarray:
    """The parameter input ``c`` of :func:`kalman_step_function` for a filter.

    ``c = [theta (4), q^2 (12 + 2 m), r (12), command_noise_std, lo, hi]``: the mass and inertia
    ``[m, I_xx, I_yy, I_zz]`` the model predicts with (``model_uncertain``, else the vehicle's
    nominal ones), the squared process-noise densities
    (:meth:`KalmanSettings.process_density`), the measurement variances, the assumed command
    noise and the health bounds.
    """
    settings = settings if settings is not None else KalmanSettings()
    m = vehicle.n_motors
    return np.concatenate([_model_uncertain(vehicle, model_uncertain),
                           settings.process_density(m) ** 2,
                           np.asarray(settings.measurement_std, dtype=float) ** 2,
                           [settings.command_noise_std, *settings.health_bounds]])


def kalman_step_function(vehicle: Vehicle) -> ca.Function:
    """The filter's predict-update cycle as one CasADi function.

    ``ekf(X, P, u, y, dt, c) -> (X_next, P_next, innovation)`` with ``X`` the augmented state
    (12 + 2 m), ``P`` its covariance (dense, column-major), ``u`` the command applied over the
    period, ``y`` the 12 measured rigid-body states at its end, ``dt`` the period and ``c`` the
    filter's model and noise (:func:`kalman_parameters`). The prediction uses
    ``vehicle.step(1)`` at the mass and inertia of ``c`` and its CasADi Jacobian; the update
    processes the measurements one by one.

    The model and the noise are an input, not constants of the function, so that one compiled
    function serves every filter of a vehicle: an oracle told each plant's own mass, a filter
    tuned otherwise (a cold cache builds this function, about 20 s of compiler time, once per
    vehicle instead of once per filter). On the same values the result is the one the
    constants gave, bit for bit: the operations and their order are the same.
    """
    m = vehicle.n_motors
    nx = vehicle.n_states
    n = nx + m
    xa, u, y = ca.SX.sym("X", n), ca.SX.sym("u", m), ca.SX.sym("y", 12)
    p_flat, dt = ca.SX.sym("P", n * n), ca.SX.sym("dt")
    c = ca.SX.sym("c", kalman_parameters(vehicle).size)  # its layout is defined there
    theta, q, r = c[:4], c[4:4 + n], c[4 + n:16 + n]
    command_noise, lo, hi = c[16 + n], c[17 + n], c[18 + n]
    P = ca.reshape(p_flat, n, n)
    x, l_c = xa[:nx], xa[nx:]
    x_next = vehicle.step(1)(x, u, l_c, ca.DM.zeros(6), theta, dt)
    pred = ca.vertcat(x_next, l_c)
    F = ca.jacobian(pred, xa)
    # Actuator noise through the lag over one period: (1 - exp(-omega dt)) sigma_u on u*
    # (zero, exactly, for sigma_u = 0).
    passed = (1.0 - ca.exp(-vehicle.actuators.bandwidth * dt)) * command_noise
    lag = ca.DM.zeros(n)
    lag[12:nx] = 1.0
    Q = q * dt + lag * passed ** 2
    P = ca.mtimes([F, P, F.T]) + ca.diag(Q)
    X = pred
    innovation = []
    for i in range(12):
        # Sequential scalar update: independent measurement noise makes it the batch update.
        s = P[i, i] + r[i]
        gain = P[:, i] / s
        residual = y[i] - X[i]
        innovation.append(residual)
        X = X + gain * residual
        P = P - ca.mtimes(gain, P[i, :])
    P = 0.5 * (P + P.T)
    X = ca.vertcat(X[:nx], ca.fmin(ca.fmax(X[nx:], lo), hi))
    return ca.Function(f"{vehicle.name}_health_ekf", [xa, p_flat, u, y, dt, c],
                       [X, ca.reshape(P, n * n, 1), ca.vertcat(*innovation)],
                       ["X", "P", "u", "y", "dt", "c"], ["X_next", "P_next", "innovation"])


class KalmanEstimator:
    """The augmented-state Kalman filter as a :class:`estimation.base.Estimator`.

    Parameters
    ----------
    vehicle
        The plant model the filter predicts with (nominal mass and inertia; the plant flown
        may differ, which is the model uncertainty the thesis worries about).
    settings
        Noise model and bounds (:class:`KalmanSettings`).
    compiled
        Run the cycle as compiled C (default) or in CasADi's virtual machine.
    model_uncertain
        The ``[m, I_xx, I_yy, I_zz]`` the filter's model predicts with (None: the vehicle's
        nominal ones). An oracle is given the plant's own; a filter designed on a model that
        is off is given those of its model.

    Notes
    -----
    ``reset`` starts from the first measurement, the lagged commands at the vehicle's healthy
    hover trim and ``l = 1``. ``step(t, y, r, u_prev)`` predicts over ``t - t_prev`` with the
    command of the previous period and updates with ``y``; at ``t0`` only the update runs. A
    non-finite measurement, command or result leaves the filter where it was (the estimate is
    held and the ``kf_valid`` diagnostic is 0): inside the loop a bad value never becomes a
    NaN estimate. Diagnostics: ``kf_health`` (the unclipped estimate), ``kf_std`` (the std of
    each ``l_j``), ``kf_valid``.
    """

    def __init__(self, vehicle: Vehicle, settings: KalmanSettings | None = None, *,
                 compiled: bool = True, model_uncertain: Sequence[float] | None = None
                 ) -> None:
        self.vehicle = vehicle
        self.settings = settings if settings is not None else KalmanSettings()
        self.model_uncertain = _model_uncertain(vehicle, model_uncertain)
        fn = kalman_step_function(vehicle)
        self._c = kalman_parameters(vehicle, self.settings, model_uncertain=self.model_uncertain)
        self._compiled = bool(compiled)
        # Built at the first step(): a flight of the fused loop runs fused_form() and never
        # this function, whose compilation costs a cold cache about 20 s (once per vehicle).
        self._fn: Any = None
        self._m = vehicle.n_motors
        self._nx = vehicle.n_states
        self._n = self._nx + self._m
        self._trim_lag = hover_trim(vehicle).state[12:]
        self._flat = np.empty(fn.nnz_in())
        self._flat[-self._c.size:] = self._c
        self._x = np.zeros(self._n)
        self._p = np.zeros((self._n, self._n))
        self._t: float | None = None
        self._p0 = self._initial_covariance()
        self._cycle = fn
        self._fused: FusedEstimator | None = None

    def _initial_covariance(self) -> np.ndarray:
        s = self.settings
        std = np.concatenate([np.asarray(s.measurement_std), np.full(self._m, 1e-3),
                              np.full(self._m, s.initial_health_std)])
        return np.diag(std ** 2)

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray,
              n_motors: int) -> None:
        """Start from the first measurement, the hover trim's lagged commands and ``l = 1``."""
        if int(n_motors) != self._m:
            raise ValueError(f"the filter models {self._m} motors, the vehicle flown has "
                             f"{n_motors}")
        y0 = np.asarray(measurement, dtype=float).reshape(-1)[:12]
        self._x = np.concatenate([np.where(np.isfinite(y0), y0, 0.0), self._trim_lag,
                                  np.ones(self._m)])
        self._p = self._p0.copy()
        self._t = None

    def prepare(self) -> Any:
        """The cycle that :meth:`step` runs, compiled (or found in the compile cache) now
        rather than at the first step (in CasADi's virtual machine with ``compiled=False``);
        built once."""
        if self._fn is None:
            self._fn = (compile_function(self._cycle) if self._compiled
                        else VirtualMachineFunction(self._cycle))
        return self._fn

    @property
    def health(self) -> np.ndarray:
        """The current estimate of ``l`` (unclipped above 1)."""
        return self._x[self._nx:].copy()

    def step(self, t: float, measurement: np.ndarray, reference: np.ndarray,
             u_prev: np.ndarray) -> tuple[np.ndarray, Mapping[str, Any]]:
        """One period: predict with ``u_prev`` over ``t - t_prev``, update with ``measurement``."""
        n, m = self._n, self._m
        y = np.asarray(measurement, dtype=float).reshape(-1)[:12]
        u = np.asarray(u_prev, dtype=float).reshape(-1)
        dt = 0.0 if self._t is None else float(t) - self._t
        valid = (y.shape == (12,) and u.shape == (m,) and np.isfinite(y.dot(np.ones(12)))
                 and np.isfinite(u.dot(np.ones(m))) and np.isfinite(dt) and dt >= 0.0)
        if valid:
            flat = self._flat
            flat[:n] = self._x
            flat[n:n + n * n] = self._p.reshape(-1, order="F")
            flat[n + n * n:n + n * n + m] = u
            flat[n + n * n + m:n + n * n + m + 12] = y
            flat[n + n * n + m + 12] = dt
            out = self.prepare().call_flat(flat)
            x_new, p_new = out[:n], out[n:n + n * n]
            if np.isfinite(x_new.dot(np.ones(n))) and np.isfinite(p_new.dot(np.ones(n * n))):
                self._x = x_new.copy()
                self._p = p_new.reshape(n, n, order="F").copy()
                self._t = float(t)
            else:
                valid = False
        l_raw = self._x[self._nx:]
        std = np.sqrt(np.clip(np.diag(self._p)[self._nx:], 0.0, None))
        diagnostics = {"kf_health": l_raw.copy(), "kf_std": std, "kf_valid": float(valid)}
        return np.minimum(l_raw, 1.0), diagnostics

    def fused_form(self) -> FusedEstimator:
        """The period as the fused loop runs it (:class:`estimation.base.FusedEstimator`),
        the checks and holds of :meth:`step` included; the state is ``[X, P (column-major),
        t_prev, has_t, c]`` (``has_t`` 0 before the first cycle; ``c`` the filter's
        :func:`kalman_parameters`, carried unchanged). With the model and the noise in the
        state rather than in the function, every filter of a vehicle has the same fused form,
        so the loops of an oracle and of a fair filter, or of oracles told different plants,
        are one build."""
        if self._fused is None:
            n, m, nx, k = self._n, self._m, self._nx, self._c.size
            t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
            u, e = ca.SX.sym("u_prev", m), ca.SX.sym("e", n + n * n + 2 + k)
            x, p, t_prev, has_t = e[:n], e[n:n + n * n], e[n + n * n], e[n + n * n + 1]
            c = e[n + n * n + 2:]
            dt = ca.if_else(has_t, t - t_prev, 0.0)
            big = np.finfo(float).max

            def finite(v: ca.SX) -> ca.SX:  # the sum is finite, as step() tests it
                return ca.fabs(ca.sum1(v)) <= big

            valid = finite(y) * finite(u) * (ca.fabs(dt) <= big) * (dt >= 0.0)
            x_new, p_new, _ = self._cycle(x, p, u, y, dt, c)
            valid = valid * finite(x_new) * finite(p_new)
            e_next = ca.if_else(valid, ca.vertcat(x_new, p_new, t, 1.0, c), e)
            x_kept, p_kept = e_next[:n], ca.reshape(e_next[n:n + n * n], n, n)
            l_raw = x_kept[nx:]
            std = ca.sqrt(ca.fmax(ca.diag(p_kept)[nx:], 0.0))
            fn = ca.Function(f"{self._cycle.name()}_fused", [t, y, r, u, e],
                             [ca.fmin(l_raw, 1.0), e_next, ca.vertcat(l_raw, std, valid)],
                             ["t", "y", "r", "u_prev", "e"], ["l_hat", "e_next", "diagnostics"])
            self._fused = FusedEstimator(fn, {"kf_health": slice(0, m),
                                              "kf_std": slice(m, 2 * m), "kf_valid": 2 * m})
        return self._fused

    def fused_state(self) -> np.ndarray:
        """The state of :meth:`fused_form`: ``[X, P (column-major), t_prev, has_t, c]``."""
        has_t = self._t is not None
        return np.concatenate([self._x, self._p.reshape(-1, order="F"),
                               [self._t if has_t else 0.0, float(has_t)], self._c])

    def load_fused_state(self, state: np.ndarray) -> None:
        """Continue from a state of :meth:`fused_form` (its ``c`` is this filter's own
        parameters, carried unchanged, and is not read back)."""
        n = self._n
        state = np.asarray(state, dtype=float)
        self._x = state[:n].copy()
        self._p = state[n:n + n * n].reshape(n, n, order="F").copy()
        self._t = float(state[n + n * n]) if state[n + n * n + 1] else None

    def form_key(self) -> str:
        """What the compiled cycle (:meth:`prepare`) and the fused form depend on: the vehicle
        alone, since the model and the noise are inputs (:func:`kalman_parameters`). Filters
        with equal keys share their compiled code; :meth:`describe` tells them apart."""
        return json.dumps({"type": "kalman", "vehicle": self.vehicle.describe()},
                          sort_keys=True, default=str)

    def describe(self) -> dict[str, Any]:
        """JSON-able description for run metadata."""
        return {"type": "kalman", "vehicle": self.vehicle.name,
                "settings": self.settings.to_dict(),
                "model_uncertain": self.model_uncertain.tolist()}
