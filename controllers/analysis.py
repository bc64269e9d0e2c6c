"""Stability of the sliding-mode laws inside their boundary layer, with the motor lag.

Inside the boundary layer ``|sigma_i| < Phi_i`` the saturation ``sat(sigma_i / Phi_i)`` of
(3-26), (3-28) and (6-30) is the identity on ``sigma_i / Phi_i``, so a sliding-mode law and the
plant with its first-order motor lag (2-11), (2-12) form a linear loop. The design models (3-1)
and (6-3), (6-4) have no motor lag. :func:`boundary_layer_stability` finds, per channel, the
motor bandwidth below which that loop is unstable, the largest stable switching gain
``k = Kc3 / Phi`` (the smallest stable ``Phi``) at a given bandwidth, and, where the loop is
unstable, the limit cycle that the describing function of the saturation predicts. Everything
comes from the CasADi functions (the law's step and the vehicle's dynamics, linearised at
hover), never from a typed polynomial; the method (operating point, time base, the path through
the saturation, the channel reduction and its check) and the findings are in
``docs/theory.md`` ("Boundary-layer stability analysis").

The laws analysed are those of :mod:`controllers.registry` whose entry describes their boundary
layer (:class:`~controllers.sliding_mode.BoundaryLayerInfo`: the gains whose ``Phi`` is
scaled, which diagnostics hold ``sigma`` and ``Phi``, and which rigid state each channel
controls); a new sliding-mode law plugs in by registering with one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

import casadi as ca
import numpy as np
from scipy.linalg import block_diag, null_space
from scipy.optimize import brentq

from models.dynamics import RIGID_STATE_NAMES
from models.parameters import octorotor_rigid_body, qball_x4_rigid_body
from models.trim import Trim, hover_trim, linearize
from models.validation import positive
from models.vehicle import Vehicle, coaxial_octorotor_vehicle, qball_x4

from .base import ControllerLaw
from .readings import BOUNDARY_LAYER
from .registry import LAWS, LawSpec, make_law

__all__ = [
    "ANALYSED_BANDWIDTHS",
    "ANALYSIS_VEHICLES",
    "BANDWIDTH_RANGE",
    "BOUNDARY_LAYER_LAWS",
    "GAIN_RANGE",
    "RK4_LIMIT",
    "BoundaryLayerLaw",
    "BoundaryLayerReport",
    "ChannelStability",
    "LimitCycle",
    "TimeDomain",
    "analysed_bandwidth",
    "analysis_vehicle",
    "boundary_layer_law",
    "boundary_layer_stability",
    "saturation_describing_function",
]

TimeDomain = Literal["continuous", "discrete"]

#: Motor bandwidths scanned for the stability limit, rad/s. The top keeps the simulator's RK4
#: step at 1 kHz well inside its stability region (w dt < 2.78), so that the discrete analysis
#: sees the controller, not the integrator.
BANDWIDTH_RANGE: tuple[float, float] = (0.5, 1000.0)
#: Motor bandwidths an analysis may be asked about, rad/s: below, the lag is a stalled motor;
#: above, the discrete loop's matrices lose the channel reduction to round-off (1e7 failed
#: its check) and a first-order lag is no longer a motor model.
ANALYSED_BANDWIDTHS: tuple[float, float] = (1e-3, 1e6)
#: The real-axis edge of RK4's stability region: ``w dt`` beyond it makes the simulator's step
#: of the motor lag unstable whatever the law.
RK4_LIMIT = 2.785293563405282
#: Factors on the law's switching gain scanned for the stable range of k = Kc3 / Phi.
GAIN_RANGE: tuple[float, float] = (1e-4, 1e4)

_ANGLES = frozenset({"phi", "theta", "psi"})


# --------------------------------------------------------------------------------------------
# which laws, and how to read their boundary layer
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoundaryLayerLaw:
    """A law of :data:`controllers.registry.LAWS` that the analysis knows how to read.

    Attributes
    ----------
    name
        The registry name (``"ASMC"``).
    with_layer
        ``with_layer(vehicle, scale, boundary_layer, halved) -> ControllerLaw``: the law with
        its default gains, every boundary-layer width multiplied by ``scale``, flown under the
        boundary-layer reading ``boundary_layer`` (``"ratio"`` or ``"clip"``), and with
        ``halved`` its path through the saturation inside the layer halved
        (:meth:`controllers.sliding_mode.BoundaryLayerInfo.scaled_gains`).
    channels
        Names of the entries of the sigma diagnostic, in order.
    value_rows
        Index in :data:`models.dynamics.RIGID_STATE_NAMES` of each channel's controlled value
        (position or Euler angle), for the limit cycle's amplitude in that value.
    vehicle
        Key in :data:`ANALYSIS_VEHICLES` of the plant the thesis designs the law for.
    sigma
        Diagnostic holding the sliding variables.
    layer
        Diagnostic holding ``Phi`` (one value for all channels, or one per channel).
    adaptive
        How the analysis holds an adaptive ``Phi`` (empty for a fixed one).
    """

    name: str
    with_layer: Callable[[Vehicle, float, str, bool], ControllerLaw]
    channels: tuple[str, ...]
    value_rows: tuple[int, ...]
    vehicle: str
    sigma: str = "sigma"
    layer: str = "Phi"
    adaptive: str = ""

    def __post_init__(self) -> None:
        if self.name not in LAWS:
            raise ValueError(f"{self.name!r} is not a law of controllers.registry")
        if len(self.channels) != len(self.value_rows):
            raise ValueError("channels and value_rows must have the same length")


def _registered(spec: LawSpec) -> BoundaryLayerLaw:
    """The analysis entry of a registered law whose boundary layer the registry describes."""
    info = spec.boundary_layer
    assert info is not None

    def with_layer(vehicle: Vehicle, scale: float, boundary_layer: str = BOUNDARY_LAYER.default,
                   halved: bool = False) -> ControllerLaw:
        gains = info.scaled_gains(scale, boundary_layer=boundary_layer, halved=halved)
        return make_law(spec.name, vehicle, gains=gains,
                        readings={"boundary_layer": boundary_layer})

    return BoundaryLayerLaw(spec.name, with_layer, info.channels,
                            tuple(RIGID_STATE_NAMES.index(c) for c in info.channels),
                            info.vehicle, sigma=info.sigma, layer=info.layer,
                            adaptive=info.adaptive)


def _known_laws() -> Mapping[str, BoundaryLayerLaw]:
    """Every law of the registry that says how its boundary layer is read."""
    return MappingProxyType({spec.name.lower(): _registered(spec) for spec in LAWS.values()
                             if spec.boundary_layer is not None})


#: The laws with a boundary layer, by lower-case name (``"asmc"``); the registry's other laws
#: (LQRCA) have none.
BOUNDARY_LAYER_LAWS: Mapping[str, BoundaryLayerLaw] = _known_laws()

#: Plants by name: the Qball-X4 of Chapter 3 and the coaxial octorotor of Chapter 6.
ANALYSIS_VEHICLES: Mapping[str, Callable[..., Vehicle]] = MappingProxyType({
    "qball_x4": qball_x4, "octorotor": coaxial_octorotor_vehicle})
_BODIES = MappingProxyType({"qball_x4": qball_x4_rigid_body, "octorotor": octorotor_rigid_body})


def boundary_layer_law(name: str) -> BoundaryLayerLaw:
    """The analysable law called ``name`` (case-insensitive).

    Raises
    ------
    ValueError
        If ``name`` has no entry in :data:`BOUNDARY_LAYER_LAWS` (a law without a boundary
        layer, such as LQRCA, or no law at all); the message lists the entries.
    """
    spec = BOUNDARY_LAYER_LAWS.get(str(name).lower())
    if spec is not None:
        return spec
    known = ", ".join(sorted(BOUNDARY_LAYER_LAWS))
    if str(name).lower() in {n.lower() for n in LAWS}:
        raise ValueError(f"controller {name!r} has no boundary layer; the controllers with one "
                         f"are {known}")
    raise ValueError(f"unknown controller {name!r}; the controllers with a boundary layer are "
                     f"{known}")


def analysis_vehicle(name: str, *, drag: bool = True) -> Vehicle:
    """The plant called ``name`` (:data:`ANALYSIS_VEHICLES`), optionally without drag.

    ``drag=False`` removes the assumed drag coefficients (``RigidBodyParams.without_drag``).
    The plant is then the design model (3-1) or (6-3), (6-4) plus the motor lag, whose limits
    are the closed-form ones.

    Raises
    ------
    ValueError
        If ``name`` is not a key of :data:`ANALYSIS_VEHICLES`.
    """
    if name not in ANALYSIS_VEHICLES:
        raise ValueError(f"unknown vehicle {name!r}; known: {', '.join(ANALYSIS_VEHICLES)}")
    body = _BODIES[name]()
    return ANALYSIS_VEHICLES[name](body=body if drag else body.without_drag())


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LimitCycle:
    """The describing-function prediction of a channel's limit cycle.

    Attributes
    ----------
    frequency
        ``w_c``, rad/s: where the phase of the loop gain crosses -180 degrees.
    sigma_amplitude
        Amplitude ``A`` of the sliding variable (m/s or rad/s) from ``N(A / Phi) |L(j w_c)| =
        1``; above ``Phi``, i.e. outside the layer.
    value_amplitude
        Amplitude of the channel's controlled value (m or rad): ``A`` times ``|value / sigma|``
        of the linear part at ``w_c``.
    describing_gain
        ``N(A / Phi) = 1 / |L(j w_c)|``.
    """

    frequency: float
    sigma_amplitude: float
    value_amplitude: float
    describing_gain: float


@dataclass(frozen=True)
class ChannelStability:
    """One channel's loop inside the boundary layer.

    Attributes
    ----------
    channel
        Channel name, also the name of its controlled rigid state (``"theta"``).
    switching_gain
        ``k`` (1/s) of the law inside the layer, from the linearisation: ``-d sigma' / d psi``
        with the motor lag removed (``Kc3 / Phi`` under the ``"ratio"`` reading, ``Kc3`` under
        ``"clip"``).
    boundary_layer
        ``Phi`` of the channel.
    min_bandwidth
        The loop is stable for every motor bandwidth from this one to the top of
        :data:`BANDWIDTH_RANGE`, rad/s (``inf``: unstable at the top; the bottom of the range:
        stable over all of it).
    stable
        Whether the loop is stable at the analysed bandwidth.
    poles
        The channel's closed-loop poles at the analysed bandwidth, 1/s (for the discrete
        analysis the continuous equivalents ``log(z) / dt``).
    gain_range
        ``(k_low, k_high)``: the stable range of ``k`` (1/s) with the largest gains, at the
        analysed bandwidth (``k_low = 0`` if it reaches the bottom of :data:`GAIN_RANGE`,
        ``k_high = inf`` if it reaches the top); ``(nan, nan)`` if no gain is stable.
    crossover_frequency
        The phase-crossover frequency ``w_c`` of ``L(j w)`` with the largest ``|L|``, rad/s
        (``nan`` if the phase never crosses -180 degrees).
    crossover_gain
        ``|L(j w_c)|`` (0 without a crossing). Above 1 the loop is unstable, and
        ``k / |L(j w_c)|`` is the critical gain of that crossing.
    limit_cycle
        The describing-function prediction if the loop is unstable, else None.
    """

    channel: str
    switching_gain: float
    boundary_layer: float
    min_bandwidth: float
    stable: bool
    poles: tuple[complex, ...]
    gain_range: tuple[float, float]
    crossover_frequency: float
    crossover_gain: float
    limit_cycle: LimitCycle | None
    reading: str = "ratio"

    @property
    def max_switching_gain(self) -> float:
        """The largest stable ``k`` at the analysed bandwidth, 1/s."""
        return self.gain_range[1]

    @property
    def min_boundary_layer(self) -> float:
        """The smallest stable ``Phi`` at the analysed bandwidth (``Kc3`` kept); NaN under the
        ``"clip"`` reading, where ``Phi`` does not set the gain inside the layer."""
        if self.reading == "clip":
            return math.nan
        high = self.gain_range[1]
        if math.isnan(high):
            return math.inf
        return self.boundary_layer * self.switching_gain / high


@dataclass(frozen=True)
class BoundaryLayerReport:
    """Per-channel stability of a law inside its boundary layer.

    Attributes
    ----------
    law
        Registry name of the law.
    vehicle
        Name of the plant.
    bandwidth
        Motor bandwidth analysed, rad/s.
    time_domain
        ``"continuous"`` or ``"discrete"``.
    control_period
        The law's ``dt``, s (the sampling period of the discrete analysis).
    channels
        The channels whose saturation reaches the motors (Chapter 3's x and y do not).
    boundary_layer
        The reading of the boundary layer analysed
        (:data:`controllers.readings.BOUNDARY_LAYER`).
    """

    law: str
    vehicle: str
    bandwidth: float
    time_domain: TimeDomain
    control_period: float
    channels: tuple[ChannelStability, ...]
    boundary_layer: str = BOUNDARY_LAYER.default
    adaptive: str = ""

    @property
    def notes(self) -> tuple[str, ...]:
        """What limits the answer: the RK4 step of the discrete analysis (always stated, and
        flagged when ``w dt`` is beyond its edge) and a law's frozen adaptive layer."""
        notes = []
        if self.time_domain == "discrete":
            limit = RK4_LIMIT / self.control_period
            wdt = self.bandwidth * self.control_period
            if wdt > RK4_LIMIT:
                notes.append(f"w dt = {wdt:.4g} is beyond RK4's stability edge {RK4_LIMIT:.4f}: "
                             f"the simulator's step of the motor lag is itself unstable above "
                             f"{limit:.0f} rad/s at {1.0 / self.control_period:g} Hz, whatever "
                             f"the law")
            else:
                notes.append(f"the simulator's RK4 step of the motor lag is stable up to "
                             f"{limit:.0f} rad/s at {1.0 / self.control_period:g} Hz "
                             f"(w dt < {RK4_LIMIT:.4f})")
        if self.adaptive:
            notes.append(f"{self.law}: {self.adaptive}")
        return tuple(notes)

    def to_dict(self) -> dict:
        """JSON-able form (``rotorftc analyse boundary-layer --format json``); infinities
        and NaNs as the strings ``"inf"`` and ``"nan"``."""
        def number(value: float) -> float | str:
            return value if math.isfinite(value) else str(value)

        return {
            "law": self.law, "vehicle": self.vehicle, "bandwidth": self.bandwidth,
            "time_domain": self.time_domain, "control_period": self.control_period,
            "boundary_layer": self.boundary_layer, "notes": list(self.notes),
            "channels": [{
                "channel": c.channel, "switching_gain": c.switching_gain,
                "boundary_layer": c.boundary_layer, "stable": c.stable,
                "min_bandwidth": number(c.min_bandwidth),
                "max_switching_gain": number(c.max_switching_gain),
                "min_boundary_layer": number(c.min_boundary_layer),
                "poles": [[p.real, p.imag] for p in c.poles],
                "limit_cycle": None if c.limit_cycle is None
                else dataclasses.asdict(c.limit_cycle),
            } for c in self.channels],
        }

    def channel(self, name: str) -> ChannelStability:
        """The channel called ``name``.

        Raises
        ------
        KeyError
            If the report has no such channel.
        """
        for item in self.channels:
            if item.channel == name:
                return item
        raise KeyError(f"no channel {name!r}; channels: {[c.channel for c in self.channels]}")

    def to_text(self) -> str:
        """The table ``rotorftc analyse boundary-layer`` prints, then the limit cycles."""
        w = self.bandwidth
        sampling = ("continuous time" if self.time_domain == "continuous"
                    else f"sampled at {1.0 / self.control_period:g} Hz")
        at = f"at {w:g} rad/s"
        reading = ("kc3 sat(sigma / Phi), k = kc3 / Phi" if self.boundary_layer == "ratio"
                   else "kc3 clip(sigma, -Phi, Phi), k = kc3")
        width = max(14, len(at) + 2)  # "at 1e-03 rad/s" must not run into the column before
        lines = [
            f"{self.law} on {self.vehicle} with {w:g} rad/s motors, inside the boundary layer "
            f"({sampling}; boundary layer read as {self.boundary_layer}: {reading})",
            *(f"note: {note}" for note in self.notes),
            "",
            f"{'channel':<8}{'k (1/s)':>8}{'Phi':>7}{'stable for w >':>16}{at:>{width}}"
            f"{'max k (1/s)':>13}{'min Phi':>9}",
        ]
        for c in self.channels:
            lines.append(
                f"{c.channel:<8}{c.switching_gain:>8.1f}{c.boundary_layer:>7.3f}"
                f"{_bandwidth_text(c.min_bandwidth):>16}"
                f"{'stable' if c.stable else 'UNSTABLE':>{width}}"
                f"{_gain_text(c.max_switching_gain):>13}{_layer_text(c.min_boundary_layer):>9}")
        cycles = [_cycle_text(c, c.limit_cycle) for c in self.channels
                  if c.limit_cycle is not None]
        lines += ["", "predicted limit cycle (describing function of sat):",
                  *(cycles or ["none"])]
        return "\n".join(lines)


def _bandwidth_text(value: float) -> str:
    if value <= BANDWIDTH_RANGE[0]:
        return f"<= {BANDWIDTH_RANGE[0]:g}"
    return f"> {BANDWIDTH_RANGE[1]:g}" if math.isinf(value) else f"{value:.2f} rad/s"


def _gain_text(value: float) -> str:
    return "none" if math.isnan(value) else ("inf" if math.isinf(value) else f"{value:.2f}")


def _layer_text(value: float) -> str:
    if math.isnan(value):
        return "-"  # the clip reading: Phi does not set k
    return "none" if math.isinf(value) else ("any" if value == 0.0 else f"{value:.3f}")


def _cycle_text(c: ChannelStability, cycle: LimitCycle) -> str:
    value = (f"{math.degrees(cycle.value_amplitude):.2f} deg" if c.channel in _ANGLES
             else f"{cycle.value_amplitude:.3g} m")
    return (f"{c.channel:<8}{cycle.frequency:.1f} rad/s, |sigma| {cycle.sigma_amplitude:.3f} "
            f"(Phi {c.boundary_layer:g}), |{c.channel}| {value}")


# --------------------------------------------------------------------------------------------
# describing function
# --------------------------------------------------------------------------------------------


def saturation_describing_function(ratio: float) -> float:
    """Describing function ``N(a)`` of the unit-slope saturation, ``a = A / Phi``.

    ``N(a) = 1`` for ``a <= 1`` (inside the layer) and
    ``N(a) = (2 / pi)(asin(1 / a) + (1 / a) sqrt(1 - 1 / a^2))`` above: the first harmonic of
    ``Phi sat(A sin(w t) / Phi)`` divided by ``A sin(w t)``.

    Raises
    ------
    ValueError
        If ``ratio`` is not positive and finite.
    """
    a = positive("ratio", ratio)
    if a <= 1.0:
        return 1.0
    inv = 1.0 / a
    return (2.0 / math.pi) * (math.asin(inv) + inv * math.sqrt(1.0 - inv * inv))


def _describing_ratio(gain: float) -> float:
    """``a > 1`` with ``N(a) = gain`` for ``0 < gain < 1`` (N falls from 1 towards 0)."""
    hi = 2.0
    while saturation_describing_function(hi) > gain:
        hi *= 2.0
    return brentq(lambda a: saturation_describing_function(a) - gain, 1.0, hi, xtol=1e-13)


# --------------------------------------------------------------------------------------------
# linearisation of the law and the plant
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _LawJacobians:
    """The law linearised at the operating point, on its inputs ``(y, s)`` stacked.

    ``state`` is the Jacobian of ``s_next`` (discrete) or of ``(s_next - s) / dt``
    (continuous).
    """

    command: np.ndarray
    state: np.ndarray
    sigma: np.ndarray
    command0: np.ndarray
    rate0: np.ndarray
    sigma0: np.ndarray
    layer: np.ndarray


def _law_jacobians(law: ControllerLaw, spec: BoundaryLayerLaw, y0: np.ndarray, r0: np.ndarray,
                   s0: np.ndarray, dt: float, time_domain: TimeDomain) -> _LawJacobians:
    n_s = s0.size
    x = ca.MX.sym("x", 12 + n_s)
    command, s_next, diag = law.step(0.0, x[:12], r0, x[12:], dt)
    sigma, layer = diag[law.diagnostics[spec.sigma]], diag[law.diagnostics[spec.layer]]
    fn = ca.Function("boundary_layer_linearisation", [x],
                     [command, s_next, sigma, layer, ca.jacobian(command, x),
                      ca.jacobian(s_next, x), ca.jacobian(sigma, x)])
    u0, sn0, sig0, phi, ju, js, jsig = (np.asarray(v, dtype=float) for v in fn(np.r_[y0, s0]))
    shift = np.hstack([np.zeros((n_s, 12)), np.eye(n_s)])
    # The forward-Euler state rate is (s_next - s) / dt; its Jacobian does not depend on dt.
    state = (js - shift) / dt if time_domain == "continuous" else js
    sig0 = sig0.reshape(-1)
    return _LawJacobians(command=ju, state=state, sigma=jsig, command0=u0.reshape(-1),
                         rate0=(sn0.reshape(-1) - s0) / dt, sigma0=sig0,
                         layer=np.broadcast_to(phi.reshape(-1), sig0.shape).copy())


def _sat_paths(one: _LawJacobians, two: _LawJacobians) -> np.ndarray:
    """``gamma_i`` per channel (columns; command rows, then state rows) from Phi and 2 Phi."""
    stacked = 2.0 * np.vstack([one.command - two.command, one.state - two.state])
    paths = stacked @ np.linalg.pinv(one.sigma)
    residual = np.abs(stacked - paths @ one.sigma).max()
    if residual > 1e-9 * max(1.0, np.abs(stacked).max()):
        raise RuntimeError("the law's dependence on Phi is not a path through sat(sigma / Phi)")
    return _chop(paths)


def _with_bandwidth(vehicle: Vehicle, bandwidth: float) -> Vehicle:
    """``vehicle`` with motors of ``bandwidth`` rad/s (fresh CasADi functions)."""
    actuators = dataclasses.replace(vehicle.actuators, bandwidth=bandwidth)
    return Vehicle(vehicle.name, vehicle.body, actuators, vehicle.geometry, vehicle.form)


def _plant(vehicle: Vehicle, trim: Trim, time_domain: TimeDomain,
           dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the plant with its motor lag at the trim: continuous, or one RK4 step."""
    if time_domain == "continuous":
        lin = linearize(vehicle, trim.state, trim.command)
        return lin.A, lin.B
    step = vehicle.step(1)
    x, u = ca.MX.sym("x", vehicle.n_states), ca.MX.sym("u", vehicle.n_motors)
    x_next = step(x, u, trim.health, np.zeros(6), trim.uncertain, dt)
    fn = ca.Function("plant_step_jacobians", [x, u],
                     [ca.jacobian(x_next, x), ca.jacobian(x_next, u)])
    a, b = fn(trim.state, trim.command)
    return np.asarray(a), np.asarray(b)


def _plant_at(vehicle: Vehicle, trim: Trim, bandwidth: float, time_domain: TimeDomain,
              dt: float, unit: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_plant` of ``vehicle`` with motors of ``bandwidth`` rad/s.

    In continuous time the lag rows ``u*' = omega (sat(u) - u*)`` (2-11) are ``omega`` times
    those of a 1 rad/s lag and no other row depends on ``omega``, so ``unit``, the plant at
    1 rad/s, scaled row-wise gives the same numbers as linearising the model again (its
    entries are -1, 0 and the saturation's slope, 1 or 0.5 on a bound, so the products are
    exact): the searches over the bandwidth need one linearisation, not one per trial. One
    RK4 step mixes ``omega dt`` into every row, so the discrete plant is linearised at each
    bandwidth.
    """
    if time_domain != "continuous" or unit is None:
        return _plant(_with_bandwidth(vehicle, bandwidth), trim, time_domain, dt)
    a, b = unit[0].copy(), unit[1].copy()
    a[12:] *= bandwidth
    b[12:] *= bandwidth
    return a, b


def _chop(matrix: np.ndarray) -> np.ndarray:
    """Zero the entries below 1e-10 of the largest.

    The products that form the interconnection (allocation, pseudo-inverses, the change to
    virtual coordinates) leave couplings of round-off size, about 1e-15 of the largest entry,
    between channels that are decoupled at hover. The smallest physical entries (translational
    drag, 0.006 1/s, against at most about 1e5 at 1000 rad/s) lie far above the threshold.
    """
    out = np.array(matrix, dtype=float)
    out[np.abs(out) < 1e-10 * np.abs(out).max(initial=0.0)] = 0.0
    return out


# --------------------------------------------------------------------------------------------
# the interconnection and the channel loops
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Interconnection:
    """Law, allocation and sat paths: the closed loop for any plant matrices.

    The closed-loop state is the plant's (rigid body, lagged commands), then the law's.
    """

    law: _LawJacobians
    allocation: np.ndarray
    paths: np.ndarray
    n_plant: int

    def closed_loop(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
        """``(A, G, C)``: closed loop, sat-path inputs (columns), sigma rows."""
        n_p, n_cmd = self.n_plant, self.law.command.shape[0]
        measure = np.hstack([np.eye(12), np.zeros((12, n_p - 12))])
        command = self.allocation @ self.law.command
        state = self.law.state
        top = np.hstack([a + b @ command[:, :12] @ measure, b @ command[:, 12:]])
        bottom = np.hstack([state[:, :12] @ measure, state[:, 12:]])
        inputs = np.vstack([b @ self.allocation @ self.paths[:n_cmd], self.paths[n_cmd:]])
        sigma = self.law.sigma
        rows = np.hstack([sigma[:, :12], np.zeros((sigma.shape[0], n_p - 12)), sigma[:, 12:]])
        return np.vstack([top, bottom]), inputs, rows


def _virtual_coordinates(vehicle: Vehicle, n_law: int) -> tuple[np.ndarray, np.ndarray]:
    """``(T, T^-1)`` from the closed-loop state to (rigid body, ``E u*``, ``N' u*``, law state).

    At hover the rigid body sees the lagged commands ``u*`` only through the achieved virtual
    control ``E u*`` (the gyroscopic term has a zero Jacobian there); ``N`` spans the null space
    of the effectiveness ``E``.
    """
    e = vehicle.effectiveness
    mix = np.vstack([e, null_space(e).T])
    return (block_diag(np.eye(12), mix, np.eye(n_law)),
            block_diag(np.eye(12), np.linalg.inv(mix), np.eye(n_law)))


def _reachable(a: np.ndarray, start: np.ndarray) -> np.ndarray:
    """States reached from the nonzero entries of ``start`` along ``j -> i`` where ``a[i, j]``."""
    edges = a != 0.0
    seen = start != 0.0
    frontier = seen.copy()
    while frontier.any():
        frontier = edges[:, frontier].any(axis=1) & ~seen
        seen |= frontier
    return seen


@dataclass(frozen=True)
class _ChannelLoop:
    """One channel's loop with its sat path cut, reduced to its own states: ``(A, g, c)``.

    Continuous time (``dt`` None) or the step matrix of the discrete analysis. ``full``,
    ``full_g``, ``full_c`` are the whole interconnection cut the same way, ``value`` the row of
    the channel's controlled value in it (the value need not be one of the kept states).
    """

    a: np.ndarray
    g: np.ndarray
    c: np.ndarray
    dt: float | None
    full: np.ndarray
    full_g: np.ndarray
    full_c: np.ndarray
    value: np.ndarray

    def poles(self, gain: float = 1.0) -> np.ndarray:
        """Poles inside the layer with the switching gain scaled by ``gain``, 1/s."""
        eig = np.linalg.eigvals(self.a + gain * np.outer(self.g, self.c)).astype(complex)
        return eig if self.dt is None else np.log(eig) / self.dt

    def margin(self, gain: float = 1.0) -> float:
        """Largest real part of :meth:`poles`, 1/s: negative when stable."""
        return float(np.max(self.poles(gain).real))

    def point(self, frequency: float) -> complex:
        """``s = j w``, or ``z = exp(j w dt)``."""
        return 1j * frequency if self.dt is None else complex(np.exp(1j * frequency * self.dt))

    def response(self, frequency: float) -> complex:
        """``H = c (s I - A)^-1 g`` at :meth:`point`."""
        x = np.linalg.solve(self.point(frequency) * np.eye(self.a.shape[0]) - self.a, self.g)
        return complex(self.c @ x)

    def full_response(self, frequency: float, row: np.ndarray) -> complex:
        """``row (s I - A)^-1 g`` of the whole interconnection."""
        n = self.full.shape[0]
        return complex(row @ np.linalg.solve(self.point(frequency) * np.eye(n) - self.full,
                                             self.full_g))

    def loop_gain(self, frequency: float) -> complex:
        """``L = -H``: inside the layer the loop closes as ``1 + L = 0``."""
        return -self.response(frequency)


def _channel_loop(a: np.ndarray, g: np.ndarray, c: np.ndarray, value: np.ndarray,
                  dt: float | None) -> _ChannelLoop:
    """Cut the channel's sat path and keep the states between its input and its output."""
    cut = a - np.outer(g, c)
    keep = _reachable(cut, g) & _reachable(cut.T, c)
    loop = _ChannelLoop(a=cut[np.ix_(keep, keep)], g=g[keep], c=c[keep], dt=dt, full=cut,
                        full_g=g, full_c=c, value=value)
    for w in np.geomspace(0.3, 300.0, 7):
        full, reduced = loop.full_response(w, c), loop.response(w)
        if abs(full - reduced) > 1e-6 * max(abs(full), 1e-9):
            raise RuntimeError(f"the reduced loop does not reproduce the interconnection at "
                               f"{w:.3g} rad/s ({reduced} against {full})")
    return loop


# --------------------------------------------------------------------------------------------
# the analysis
# --------------------------------------------------------------------------------------------


class _Analysis:
    """The law linearised once; the closed loop at any motor bandwidth on demand (cached)."""

    def __init__(self, spec: BoundaryLayerLaw, vehicle: Vehicle, dt: float,
                 time_domain: TimeDomain, layer_scale: float,
                 boundary_layer: str = BOUNDARY_LAYER.default) -> None:
        self.spec, self.vehicle, self.dt, self.time_domain = spec, vehicle, dt, time_domain
        self.trim = hover_trim(vehicle)
        y0 = self.trim.state[:12]
        r0 = np.zeros((6, 3))
        r0[0:3, 0] = y0[0:3]
        # The law, and the law with its path through the saturation halved (module docstring).
        laws = [spec.with_layer(vehicle, layer_scale, boundary_layer, halved)
                for halved in (False, True)]
        # Each law at its own initial state: a switching gain that is a state (cASMC's K_hat)
        # starts at the halved gain in the halved law.
        starts = [np.asarray(law.initial_state(y0, r0), dtype=float) for law in laws]
        s0 = starts[0]

        def jacobians(domain: TimeDomain) -> list[_LawJacobians]:
            return [_law_jacobians(law, spec, y0, r0.reshape(-1), start, dt, domain)
                    for law, start in zip(laws, starts, strict=True)]

        own = jacobians(time_domain)
        rate = own if time_domain == "continuous" else jacobians("continuous")
        self.law = own[0]
        self.allocation = (np.eye(vehicle.n_motors) if laws[0].output == "motor"
                           else np.linalg.pinv(vehicle.effectiveness))
        self._check_operating_point()
        self.interconnection = _Interconnection(law=own[0], allocation=self.allocation,
                                                paths=_sat_paths(*own),
                                                n_plant=vehicle.n_states)
        # k is the law's gain whatever the time base: from the continuous-time paths.
        self._rate_paths = _sat_paths(*rate)
        self._coordinates = _virtual_coordinates(vehicle, s0.size)
        self._cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._unit_plant = (_plant(_with_bandwidth(vehicle, 1.0), self.trim, time_domain, dt)
                            if time_domain == "continuous" else None)
        if self._unit_plant is not None:
            # The scaling holds for the lag of (2-11) alone: should the model ever put the
            # bandwidth elsewhere, every bandwidth is linearised afresh instead.
            own = _plant(vehicle, self.trim, time_domain, dt)
            scaled = _plant_at(vehicle, self.trim, vehicle.actuators.bandwidth, time_domain,
                               dt, self._unit_plant)
            if not all(np.array_equal(x, y) for x, y in zip(own, scaled, strict=True)):
                self._unit_plant = None
        n_cmd = self.law.command.shape[0]
        # The channels whose saturation reaches the motors (not Chapter 3's x and y).
        self.actuated = [i for i in range(len(spec.channels)) if
                         np.any(self.allocation @ self.interconnection.paths[:n_cmd, i] != 0)]

    def _check_operating_point(self) -> None:
        law = self.law
        if np.any(np.abs(law.sigma0) >= law.layer):
            raise ValueError(f"sigma {law.sigma0} is not inside the boundary layer {law.layer}")
        command = self.allocation @ law.command0
        if not (np.allclose(command, self.trim.command, atol=1e-9)
                and np.allclose(law.rate0, 0.0, atol=1e-9)):
            raise ValueError(f"{self.spec.name} does not hold {self.vehicle.name} at its hover "
                             f"trim (command {command}, trim {self.trim.command})")

    def matrices(self, bandwidth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, G, C)`` at ``bandwidth`` in virtual coordinates, round-off chopped."""
        if bandwidth not in self._cache:
            a, b = _plant_at(self.vehicle, self.trim, bandwidth, self.time_domain, self.dt,
                             self._unit_plant)
            a, g, c = self.interconnection.closed_loop(a, b)
            t, t_inv = self._coordinates
            self._cache[bandwidth] = (_chop(t @ a @ t_inv),
                                      np.column_stack([_chop(col) for col in (t @ g).T]),
                                      np.vstack([_chop(row) for row in c @ t_inv]))
        return self._cache[bandwidth]

    def loop(self, channel: int, bandwidth: float) -> _ChannelLoop:
        """Channel ``channel``'s loop at ``bandwidth``."""
        a, g, c = self.matrices(bandwidth)
        # Rigid states are not transformed: the value row is a unit row in both coordinates.
        value = np.zeros(a.shape[0])
        value[self.spec.value_rows[channel]] = 1.0
        dt = None if self.time_domain == "continuous" else self.dt
        return _channel_loop(a, g[:, channel], c[channel], value, dt)

    def switching_gain(self, channel: int) -> float:
        """``k = -d sigma' / d psi`` with the lag removed (the lagged command = the command)."""
        a, _ = _plant(self.vehicle, self.trim, "continuous", self.dt)
        n_cmd = self.law.command.shape[0]
        path = self._rate_paths[:, channel]
        rigid_rate = a[:12, 12:] @ self.allocation @ path[:n_cmd]
        row = self.law.sigma[channel]
        return float(-(row[:12] @ rigid_rate + row[12:] @ path[n_cmd:]))


def _stable_runs(stable: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges ``(first, last)`` of consecutive stable grid points."""
    runs, start = [], None
    for i, ok in enumerate(stable):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            runs.append((start, i - 1))
            start = None
    if start is not None:
        runs.append((start, len(stable) - 1))
    return runs


def _edge(margin: Callable[[float], float], lo: float, hi: float) -> float:
    """Where ``margin`` changes sign between ``lo`` and ``hi``, found on a log scale."""
    return math.exp(brentq(lambda t: margin(math.exp(t)), math.log(lo), math.log(hi),
                           xtol=1e-12))


def _min_bandwidth(analysis: _Analysis, channel: int) -> float:
    grid = np.geomspace(*BANDWIDTH_RANGE, 40)

    def margin(w: float) -> float:
        return analysis.loop(channel, w).margin()

    stable = np.array([margin(w) < 0.0 for w in grid])
    if not stable[-1]:
        return math.inf
    first = _stable_runs(stable)[-1][0]
    if first == 0:
        return float(grid[0])
    return _edge(margin, float(grid[first - 1]), float(grid[first]))


def _gain_range(loop: _ChannelLoop, gain: float) -> tuple[float, float]:
    grid = np.geomspace(*GAIN_RANGE, 81)
    runs = _stable_runs(np.array([loop.margin(scale) < 0.0 for scale in grid]))
    if not runs:
        return math.nan, math.nan
    first, last = runs[-1]
    low = 0.0 if first == 0 else _edge(loop.margin, float(grid[first - 1]), float(grid[first]))
    high = (math.inf if last == grid.size - 1
            else _edge(loop.margin, float(grid[last]), float(grid[last + 1])))
    return low * gain, high * gain


def _phase_crossover(loop: _ChannelLoop) -> tuple[float, float]:
    """``(w_c, |L(j w_c)|)`` of the -180 degree crossing with the largest gain."""
    top = 1e4 if loop.dt is None else 0.999 * math.pi / loop.dt
    grid = np.geomspace(1e-2, top, 1500)
    gains = np.array([loop.loop_gain(w) for w in grid])
    best = (math.nan, 0.0)
    for k in np.nonzero(np.diff(np.sign(gains.imag)) != 0)[0]:
        if min(gains[k].real, gains[k + 1].real) >= 0.0:
            continue
        w = brentq(lambda f: loop.loop_gain(f).imag, grid[k], grid[k + 1], xtol=1e-12)
        value = loop.loop_gain(w)
        if value.real < 0.0 and abs(value) > best[1]:
            best = (w, abs(value))
    return best


def _limit_cycle(loop: _ChannelLoop, frequency: float, gain: float,
                 layer: float) -> LimitCycle | None:
    """``N(A / Phi) |L(j w_c)| = 1`` solved for ``A``; None without a crossing beyond -1."""
    if math.isnan(frequency) or gain <= 1.0:
        return None
    amplitude = layer * _describing_ratio(1.0 / gain)
    ratio = abs(loop.full_response(frequency, loop.value) / loop.response(frequency))
    return LimitCycle(frequency=frequency, sigma_amplitude=amplitude,
                      value_amplitude=amplitude * ratio, describing_gain=1.0 / gain)


def analysed_bandwidth(bandwidth: float) -> float:
    """``bandwidth`` (rad/s) if the analysis answers it (:data:`ANALYSED_BANDWIDTHS`).

    Raises
    ------
    ValueError
        ``bandwidth ... rad/s is outside the 0.001 to 1e+06 rad/s the analysis answers``.
    """
    lo, hi = ANALYSED_BANDWIDTHS
    if not lo <= bandwidth <= hi:
        raise ValueError(f"bandwidth {bandwidth:g} rad/s is outside the {lo:g} to {hi:g} rad/s "
                         f"the analysis answers")
    return bandwidth


def boundary_layer_stability(
    law_name: str,
    vehicle: Vehicle | None,
    bandwidth: float,
    *,
    time_domain: TimeDomain = "continuous",
    control_period: float = 1e-3,
    layer_scale: float = 1.0,
    boundary_layer: str = BOUNDARY_LAYER.default,
) -> BoundaryLayerReport:
    """Per-channel stability of a sliding-mode law inside its boundary layer, with motor lag.

    Parameters
    ----------
    law_name
        A key of :data:`BOUNDARY_LAYER_LAWS`, case-insensitive (``"asmc"``, ``"ASMCA"``).
    vehicle
        The plant the law is designed for and flies; None for the law's thesis plant (the
        Qball-X4 for Chapter 3, the coaxial octorotor for Chapter 6). Its own motor bandwidth
        is not used: the plant is taken at each bandwidth analysed (in continuous time its
        lag rows scaled from one linearisation, in discrete time linearised again).
    bandwidth
        Motor bandwidth ``w`` of the first-order lag (2-11), (2-12), rad/s.
    time_domain
        ``"continuous"`` (the closed-form setting) or ``"discrete"`` (the simulator's loop:
        the law's step and the plant's RK4 step at ``control_period``); module docstring, 2.
    control_period
        The law's ``dt``, s (1 kHz in the studies).
    layer_scale
        Factor on every boundary-layer width of the law's default gains (1: the thesis' Phi).
    boundary_layer
        The reading of the boundary layer (:data:`controllers.readings.BOUNDARY_LAYER`):
        ``"ratio"`` (``kc3 sat(sigma / Phi)``, in-layer gain ``kc3 / Phi``) or ``"clip"``
        (``kc3 clip(sigma, -Phi, Phi)``, in-layer gain ``kc3``).

    Returns
    -------
    BoundaryLayerReport
        One :class:`ChannelStability` per channel whose saturation reaches the motors.

    Raises
    ------
    ValueError
        For an unknown law, a bandwidth, period or scale that is not positive and finite, a
        bandwidth outside :data:`ANALYSED_BANDWIDTHS`, an unknown time domain, or a law that
        does not hold the vehicle at hover inside the layer.
    """
    spec = boundary_layer_law(law_name)
    w = analysed_bandwidth(positive("bandwidth", bandwidth))
    dt = positive("control_period", control_period)
    scale = positive("layer_scale", layer_scale)
    BOUNDARY_LAYER.check(boundary_layer)
    if time_domain not in ("continuous", "discrete"):
        raise ValueError(f"time_domain must be 'continuous' or 'discrete', got {time_domain!r}")
    vehicle = vehicle if vehicle is not None else analysis_vehicle(spec.vehicle)
    analysis = _Analysis(spec, vehicle, dt, time_domain, scale, boundary_layer)
    channels = []
    for i in analysis.actuated:
        loop = analysis.loop(i, w)
        k = analysis.switching_gain(i)
        frequency, gain = _phase_crossover(loop)
        stable = loop.margin() < 0.0
        layer = float(analysis.law.layer[i])
        channels.append(ChannelStability(
            channel=spec.channels[i],
            switching_gain=k,
            boundary_layer=layer,
            min_bandwidth=_min_bandwidth(analysis, i),
            stable=stable,
            poles=tuple(complex(p) for p in sorted(loop.poles(), key=lambda p: (p.real, p.imag))),
            gain_range=_gain_range(loop, k),
            crossover_frequency=frequency,
            crossover_gain=gain,
            limit_cycle=None if stable else _limit_cycle(loop, frequency, gain, layer),
            reading=boundary_layer,
        ))
    return BoundaryLayerReport(law=spec.name, vehicle=vehicle.name, bandwidth=w,
                               time_domain=time_domain, control_period=dt,
                               channels=tuple(channels), boundary_layer=boundary_layer,
                               adaptive=spec.adaptive)
