"""Chapter 4 laws (ASMC4, AFSMC, cASMC, :mod:`controllers.ch4_smc`): as written, in closed loop.

One step of every law is checked against an independent numpy transcription of (4-19),
(4-30) to (4-34), (4-39) to (4-44) and of the compared ASMC, written from the equations (``h1``
and its derivative by hand, ``h1^-1`` by numerical inversion, the fuzzy system from its closed
form), for random states, under the readings of :mod:`controllers.readings` (boundary layer,
gain pairing, cASMC's adaptation, the Psi_hat gain, the fuzzy layer's rate): the defaults, the
former defaults and their mixtures. The laws are exported to C and must equal CasADi. The
closed-loop tests fly the Qball-X4 with the Table 4.4 calibration (8 N motors) at 1 kHz;
findings that depart from the thesis are tested as findings, each under the readings it is a
finding of (the former defaults unless said: ``boundary_layer="ratio"``,
``gain_pairing="ch3"`` and, for cASMC, ``casmc_adaptation="sigma_delta"``):

- on 100 rad/s motors ASMC4 tracks the pitch steps of Section 4.6 (under the defaults) and
  estimates the payload mass (Fig. 4.7);
- on the 15 rad/s motors of Table 3.1 the thesis' roll/pitch layer (under ``ratio``, in-layer
  gain k = Kc3 / Phi = 60 1/s) is unstable inside the layer, as in Chapter 3: ASMC4
  limit-cycles, its Psi_hat drifts to its bound and control is lost within 25 s, before the
  fault; AFSMC thickens the layer past the stability limit and flies Table 4.3's scenario 2.
  Under the defaults (``clip``, in-layer gain Kc3 = 12 1/s) ASMC4 flies scenario 2;
- cASMC adapts its switching gain only outside the layer under ``sigma_delta``, and on
  ``|sigma|``, inside the layer too, under the default ``sigma`` (Remark 4.1).

The disturbance observer the ``-DOB`` laws use is checked in
tests/controllers/test_disturbance_observer.py.
"""

import dataclasses
import math
import shutil
import subprocess

import numpy as np
import pytest

from codegen import CFLAGS, compile_function, export_function
from controllers.base import CasadiController
from controllers.ch4_smc import (
    Ch4Gains,
    afsmc_law,
    asmc4_law,
    body_rate_matrix,
    casmc_law,
    nominal_psi,
)
from controllers.disturbance_observer import ObserverGains
from controllers.fuzzy_boundary_layer import FuzzyBoundaryLayer
from controllers.quadrotor_channels import CHANNELS
from controllers.readings import LAW_READINGS
from controllers.registry import LAWS, make_law
from controllers.smc import PositionLoop
from models.disturbances import ParameterSchedule, ParametricUncertainty
from models.faults import FaultSchedule, LossOfEffectiveness
from models.geometry import flat_multirotor
from models.parameters import qball_x4_actuators
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle, make_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.timelines import ch4_flight_reference, ch4_payload_mission
from tests.controllers.ch4_plant import table44_vehicle

needs_make = pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None,
                                reason="needs make and a C compiler")

#: Every Chapter 4 law, by a test id: (factory, options). The readings of cASMC's adaptation,
#: of the Psi_hat gain and of the fuzzy layer's rate are options (the defaults where not given:
#: "tuned", "unprojected"); those every law takes are in :data:`READINGS`.
VARIANTS = {
    "asmc4": (asmc4_law, {}),
    "asmc4_psi_printed": (asmc4_law, {"psi_adaptation": "printed"}),
    "afsmc": (afsmc_law, {}),
    "afsmc_projected": (afsmc_law, {"fuzzy_rate": "projected"}),
    "casmc": (casmc_law, {"casmc_adaptation": "sigma"}),
    "casmc_sigma_delta": (casmc_law, {"casmc_adaptation": "sigma_delta"}),
    "asmc4_dob": (asmc4_law, {"observer": True}),
    "afsmc_dob_command": (afsmc_law, {"observer": True,
                                      "observer_gains": ObserverGains((4.0, 6.0, 8.0),
                                                                      "command")}),
    "casmc_dob": (casmc_law, {"observer": True, "casmc_adaptation": "sigma_delta"}),
    "afsmc_loop": (afsmc_law, {"position_loop": PositionLoop(kp=(3.0, 5.0), kd=(4.0, 2.0)),
                               "fuzzy": FuzzyBoundaryLayer(sigma_big=4.0, rate_big=0.3)}),
}

#: The readings of the boundary layer and of the gain pairing (:mod:`controllers.readings`),
#: by a test id: the defaults, the former defaults and the two mixed.
READINGS = {
    "clip-printed": {"boundary_layer": "clip", "gain_pairing": "printed"},
    "ratio-ch3": {"boundary_layer": "ratio", "gain_pairing": "ch3"},
    "ratio-printed": {"boundary_layer": "ratio", "gain_pairing": "printed"},
    "clip-ch3": {"boundary_layer": "clip", "gain_pairing": "ch3"},
}
#: The former defaults, which the findings below were written for: the ratio boundary layer
#: (in-layer gain kc3 / Phi), Chapter 3's gain pairing and, for cASMC, adaptation outside the
#: layer only.
FORMER = {"boundary_layer": "ratio", "gain_pairing": "ch3"}
FORMER_CASMC = {**FORMER, "casmc_adaptation": "sigma_delta"}


def former(name):
    """The former default readings of the registered law ``name``."""
    return FORMER_CASMC if name == "cASMC" else FORMER


@pytest.fixture(scope="module")
def quad():
    return table44_vehicle()


@pytest.fixture(scope="module")
def fast_quad():
    return table44_vehicle(100.0)


# --------------------------------------------------------------------------------------------
# independent numpy transcription
# --------------------------------------------------------------------------------------------


def h1_matrix(phi, theta):
    """(4-3)."""
    sf, cf, tt, sec = np.sin(phi), np.cos(phi), np.tan(theta), 1.0 / np.cos(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf * sec, cf * sec]])


def h1_dot(phi, theta, phi_dot, theta_dot):
    """d h1 / dt, differentiated by hand."""
    sf, cf, tt, sec = np.sin(phi), np.cos(phi), np.tan(theta), 1.0 / np.cos(theta)
    d_phi = np.array([[0.0, cf * tt, -sf * tt], [0.0, -sf, -cf], [0.0, cf * sec, -sf * sec]])
    d_theta = np.array([[0.0, sf * sec**2, cf * sec**2], [0.0, 0.0, 0.0],
                        [0.0, sf * sec * tt, cf * sec * tt]])
    return d_phi * phi_dot + d_theta * theta_dot


def numpy_fuzzy(fz, a, b):
    """(4-34): min-AND, min-clip, max-aggregation, centroid of non-overlapping triangles."""
    def small(x, lo, hi):
        return np.clip((hi - x) / (hi - lo), 0.0, 1.0)
    ss, rs = small(a, fz.sigma_small, fz.sigma_big), small(b, fz.rate_small, fz.rate_big)
    h = np.array([np.minimum(ss, rs), np.minimum(ss, 1 - rs), np.minimum(1 - ss, rs),
                  np.minimum(1 - ss, 1 - rs)])
    c = np.array([0.0, fz.pb, fz.nb, fz.ns])[:, None] * np.ones_like(a)
    weight = h * (2.0 - h)
    return (c * weight).sum(axis=0) / weight.sum(axis=0)


def numpy_step(vehicle, gains, y, r, s, dt, variant, *, boundary_layer, gain_pairing,
               adapt_on="sigma", psi_adaptation="tuned", fuzzy_rate="unprojected",
               observer=False, observer_gains=None, position_loop=None, fuzzy=None):
    """One step of the law, from the equations (see the module docstring), under the readings
    (:mod:`controllers.readings`) ``boundary_layer`` (``"ratio"``: ``K sat(sigma / Phi)``;
    ``"clip"``: ``K clip(sigma, -Phi, Phi)``), ``gain_pairing`` (``"ch3"``: ``kc1`` on ``e'``,
    ``kc2`` on ``e``; ``"printed"``: ``kc2`` on ``e'``, ``kc1`` on ``e``), ``adapt_on``
    (cASMC's ``K_hat' = gamma_K |sigma|`` or ``|sigma_Delta|``), ``psi_adaptation``
    (``"tuned"``: the gains' ``psi_gain``; ``"printed"``: 1) and ``fuzzy_rate`` (the rate of
    (4-32) or the change the projection made)."""
    og = observer_gains or ObserverGains()
    fz = fuzzy or FuzzyBoundaryLayer()
    body, act = vehicle.body, vehicle.actuators
    E = vehicle.effectiveness
    E_inv = np.linalg.inv(E)
    inertia, g = np.asarray(body.inertia), body.gravity
    psi0 = np.r_[inertia, body.mass]
    kc1, kc2, kc3 = (np.asarray(getattr(gains, k)) for k in ("kc1", "kc2", "kc3"))
    phi0 = np.asarray(gains.boundary_layer)
    phi, theta = y[6], y[7]
    H1 = h1_matrix(phi, theta)
    W = np.linalg.inv(H1)
    x2 = y[9:12]
    euler_rate = H1 @ x2
    q, q_dot = np.r_[y[6:9], y[2]], np.r_[euler_rate, y[5]]
    ref = r.reshape(6, 3).copy()
    if position_loop is not None:
        kp, kd = position_loop.kp, position_loop.kd
        ax = ref[0, 2] - kd[0] * (y[3] - ref[0, 1]) - kp[0] * (y[0] - ref[0, 0])
        ay = ref[1, 2] - kd[1] * (y[4] - ref[1, 1]) - kp[1] * (y[1] - ref[1, 0])
        ref[4] = [ax / g, 0.0, 0.0]  # x'' = g theta
        ref[3] = [-ay / g, 0.0, 0.0]  # y'' = -g phi
    rows = [3, 4, 5, 2]
    e, e_dot, accel = q - ref[rows, 0], q_dot - ref[rows, 1], ref[rows, 2]

    k = 8
    integral, offset = s[0:4], s[4:8]
    proposed = variant != "casmc"
    if proposed:
        gam, psi_hat = s[k:k + 4], s[k + 4:k + 8]
        k += 8
    else:
        k_hat = s[k:k + 4]
        k += 4
    layer = phi0
    if variant == "afsmc":
        layer = phi0 + s[k:k + 4]
        k += 4
    if observer:
        z = s[k:k + 3]
        k += 3
        if og.torque_input == "lag_model":
            nu_model = s[k:k + 4]
            k += 4
    assert k == s.size

    k_rate, k_error = {"ch3": (kc1, kc2), "printed": (kc2, kc1)}[gain_pairing]
    sigma = e_dot + k_rate * e + k_error * integral - offset  # (4-19)
    inside = np.minimum(np.maximum(sigma, -layer), layer)  # sigma clipped to the layer
    sigma_delta = sigma - inside  # (4-33), the same under both readings
    sat = {"ratio": np.clip(sigma / layer, -1.0, 1.0), "clip": inside}[boundary_layer]
    switching = (kc3 if proposed else k_hat) * sat
    l_ = np.asarray(og.gain)
    comp = np.zeros(4)
    if observer:
        d_hat = z + l_ * x2  # (4-39), p = l x2
        comp[:3] = H1 @ d_hat
    w = accel - k_rate * e_dot - k_error * e - switching - comp  # (4-30), (4-43)
    rho = w + np.array([0.0, 0.0, 0.0, g])
    tilt = max(np.cos(phi) * np.cos(theta), gains.min_tilt_cosine)
    f2 = -np.cross(x2, inertia * x2) / inertia  # (4-6)
    if not proposed:
        drift = h1_dot(phi, theta, euler_rate[0], euler_rate[1]) @ x2 + H1 @ f2  # F of (4-11)
        gam = np.r_[inertia * (W @ drift), 0.0]
        psi_hat = psi0

    def virtual(bracket, bias):
        return np.r_[(psi_hat[3] * bracket[3] - bias[3]) / tilt,
                     -bias[:3] + psi_hat[:3] * (W @ bracket[:3])]

    nu = virtual(rho, gam)
    u = E_inv @ nu
    u1 = E_inv @ virtual(-switching, np.zeros(4))

    nxt = [integral + dt * e, offset]
    diag = {"sigma": sigma, "sigma_delta": sigma_delta, "Phi": layer, "Psi_hat": psi_hat,
            "Gamma_hat": gam}
    if proposed:
        psi_gain = {"tuned": np.asarray(gains.psi_gain), "printed": 1.0}[psi_adaptation]
        psi_rate = -psi_gain * rho * sigma_delta  # (4-32)
        gam_rate = np.asarray(gains.gamma_gain) * sigma_delta  # (4-31)
        arm, t_max, y_max = body.arm_length, act.max_thrust, act.max_torque
        authority = gains.gamma_bound * np.array([2 * arm * t_max, 2 * arm * t_max, 4 * y_max,
                                                  4 * t_max])
        lo, hi = gains.psi_bounds
        psi_next = np.clip(psi_hat + dt * psi_rate, lo * psi0, hi * psi0)
        nxt += [np.clip(gam + dt * gam_rate, -authority, authority), psi_next]
        diag["Psi_hat_rate"] = psi_rate
        if variant == "afsmc":
            fed = {"unprojected": psi_rate, "projected": (psi_next - psi_hat) / dt}[fuzzy_rate]
            rate = phi0 * numpy_fuzzy(fz, np.abs(sigma) / layer, np.abs(fed) / psi0)
            new = np.clip(layer + dt * rate, fz.min_scale * phi0, fz.max_scale * phi0)
            nxt.append(new - phi0)
            diag["Phi_rate"] = rate
    else:
        drive = np.abs({"sigma_delta": sigma_delta, "sigma": sigma}[adapt_on])
        lo, hi = gains.switching_gain_bounds
        nxt.append(np.clip(k_hat + dt * np.asarray(gains.switching_gain_rate) * drive,
                           lo * kc3, hi * kc3))
        diag["K_hat"] = k_hat
    if observer:
        if og.torque_input == "lag_model":
            torque = nu_model[1:4]
        else:
            torque = E[1:4] @ u
        z_dot = -l_ * z - l_ * (l_ * x2 + f2 + torque / inertia)
        nxt.append(z + dt * z_dot)
        if og.torque_input == "lag_model":
            held = np.clip(u, act.u_min, act.u_max)
            u_model = held + (E_inv @ nu_model - held) * np.exp(-act.bandwidth * dt)
            nxt.append(E @ u_model)
        diag["d_hat"] = d_hat
    diag.update({"nu": nu, "u0": u - u1, "u1": u1,
                 "saturated": ((u < act.u_min) | (u > act.u_max)).astype(float),
                 "reference": ref[:, 0], "valid": np.array([1.0])})
    return u, np.concatenate(nxt), diag


def random_state(rng, law, vehicle, gains, scale):
    """A random controller state of ``law``'s layout, with positive estimates."""
    layout = law.parameters["state_layout"]
    s = np.empty(law.step.nnz_in(3))
    psi0 = nominal_psi(vehicle)
    fill = {
        "integral": lambda n: scale * rng.normal(0, 0.05, n),
        "offset": lambda n: scale * rng.normal(0, 0.5, n),
        "Gamma_hat": lambda n: rng.normal(0, 0.1, n),
        "Psi_hat": lambda n: psi0 * rng.uniform(0.5, 2.0, n),
        "K_hat": lambda n: np.asarray(gains.kc3) * rng.uniform(1.0, 3.0, n),
        "Phi": lambda n: np.asarray(gains.boundary_layer) * rng.uniform(0.0, 2.0, n),
        "observer": lambda n: rng.normal(0, 1.0, n),
        "nu_model": lambda n: vehicle.effectiveness @ rng.uniform(0.2, 0.8, 4),
    }
    for name, (a, b) in layout.items():
        s[a:b] = fill[name](b - a)
    return s


def call(law, y, r, s, dt):
    u, s_next, diag = law.step(0.0, y, r.reshape(-1), s, dt)
    diag = np.asarray(diag).ravel()
    return (np.asarray(u).ravel(), np.asarray(s_next).ravel(),
            {key: diag[sl] for key, sl in law.diagnostics.items()})


# --------------------------------------------------------------------------------------------
# gains, vehicles, registry
# --------------------------------------------------------------------------------------------


def test_gain_pairings_give_the_printed_0_2_rad_s_pole_or_critically_damped_sliding_motion():
    # The default, as (4-19), (4-21) print the names (k_c2 on e', k_c1 on e): s^2 + 100 s + 20.
    printed = np.sort(Ch4Gains().sliding_poles()[:2].real, axis=1)
    np.testing.assert_allclose(printed, [[-99.8, -0.2], [-99.8, -0.2]], atol=1e-3)
    np.testing.assert_allclose(np.sort(np.roots([1.0, 100.0, 20.0])), [-99.8, -0.2], atol=1e-3)
    # Chapter 3's pairing (k_c1 on e'): s^2 + 20 s + 100, critically damped at 10 rad/s.
    poles = Ch4Gains().sliding_poles("ch3")
    np.testing.assert_allclose(poles, [[-10, -10], [-10, -10], [-5, -5], [-5, -5]], atol=1e-6)
    # kc3 / Phi: the in-layer gain under the "ratio" boundary layer (under "clip" it is kc3).
    np.testing.assert_allclose(Ch4Gains().switching_gain, [60.0, 60.0, 200.0 / 3.0, 10.0])


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"kc1": (1.0, 2.0, 3.0)}, "kc1 needs 4 values"),
    ({"kc3": (12.0, 12.0, 10.0, 0.0)}, "kc3 must be positive"),
    ({"boundary_layer": (0.2, -0.2, 0.15, 0.1)}, "boundary_layer must be positive"),
    ({"psi_bounds": (1.5, 10.0)}, "psi_bounds"),
    ({"switching_gain_bounds": (0.5, 0.9)}, "switching_gain_bounds"),
    ({"gamma_bound": 0.0}, "gamma_bound"),
    ({"min_tilt_cosine": 0.0}, "min_tilt_cosine"),
])
def test_gains_reject_invalid_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Ch4Gains(**kwargs)


def test_bad_options_are_rejected(quad):
    with pytest.raises(ValueError, match="casmc_adaptation: unknown value 'always'"):
        casmc_law(quad, casmc_adaptation="always")
    with pytest.raises(ValueError, match="torque_input"):
        ObserverGains(torque_input="lagged")
    with pytest.raises(ValueError, match="gain needs 3"):
        ObserverGains(gain=(1.0, 2.0))


def test_laws_need_a_quadrotor_with_full_rank_effectiveness():
    with pytest.raises(ValueError, match=r"designed for a quadrotor.*has 8"):
        asmc4_law(coaxial_octorotor_vehicle())
    # Four rotors on a line: no roll moment, rank 3.
    line = dataclasses.replace(flat_multirotor(4, 0.2), positions=np.array(
        [[0.2, 0.0, 0.0], [0.1, 0.0, 0.0], [-0.1, 0.0, 0.0], [-0.2, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="rank 4"):
        afsmc_law(make_vehicle("line", line))


@pytest.mark.parametrize("name", ["cASMC", "ASMC4", "AFSMC", "ASMC4-DOB", "AFSMC-DOB"])
def test_any_x_quadrotor_hovers_in_equilibrium(name):
    x_quad = make_vehicle("x_quad", flat_multirotor(4, 0.2, first_angle_deg=45.0),
                          actuators=qball_x4_actuators("table-4.4"))
    law = make_law(name, x_quad)
    trim = hover_trim(x_quad)
    y0, r0 = trim.state[:12], np.zeros((6, 3))
    s0 = law.initial_state(y0, r0)
    u, s_next, diag = call(law, y0, r0, s0, 1e-3)
    np.testing.assert_allclose(u, trim.command, rtol=1e-12)
    np.testing.assert_allclose(s_next, s0, atol=1e-15)
    np.testing.assert_array_equal(diag["sigma"], 0.0)


def test_registry_names_options_and_the_diagnostics_of_the_studies_interface(quad):
    expected = {"cASMC": ("K_hat",), "ASMC4": ("Psi_hat_rate",), "AFSMC": ("Phi_rate",),
                "ASMC4-DOB": ("d_hat",), "AFSMC-DOB": ("d_hat", "Phi_rate")}
    for name, extra in expected.items():
        spec = LAWS[name]
        assert spec.output == "motor"
        law = make_law(name, quad)
        assert law.output == "motor"
        for key in ("sigma", "Phi", "Psi_hat", "Gamma_hat", *extra):
            assert key in law.diagnostics, (name, key)
        for key in ("sigma", "Phi", "Psi_hat", "Gamma_hat"):
            assert law.diagnostics[key].stop - law.diagnostics[key].start == len(CHANNELS)
        assert ("d_hat" in law.diagnostics) == name.endswith("-DOB")
        assert ("K_hat" in law.diagnostics) == (name == "cASMC")
        assert law.parameters["channels"] == ["phi", "theta", "psi", "z"]
    assert make_law("ASMC4-DOB", quad).parameters["observer"] is True
    # Options pass through the registry.
    wide = Ch4Gains(boundary_layer=(0.6, 0.6, 0.45, 0.3))
    law = make_law("AFSMC-DOB", quad, gains=wide, position_loop=PositionLoop())
    assert law.parameters["gains"]["boundary_layer"] == [0.6, 0.6, 0.45, 0.3]
    assert law.parameters["position_loop"] is not None


# --------------------------------------------------------------------------------------------
# one step against the transcription
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("reading", list(READINGS))
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_step_equals_numpy_transcription_for_random_states(quad, variant, reading):
    make, options = VARIANTS[variant]
    readings = READINGS[reading]
    gains = Ch4Gains()
    law = make(quad, gains, **options, **readings)
    kind = law.parameters["law"]
    recorded = law.parameters["readings"]
    given = {key: value for key, value in options.items() if key in LAW_READINGS}
    assert {**recorded, **readings, **given} == recorded  # flown as asked
    transcribed = {"boundary_layer": readings["boundary_layer"],
                   "gain_pairing": readings["gain_pairing"],
                   "adapt_on": options.get("casmc_adaptation"),
                   "psi_adaptation": options.get("psi_adaptation", "tuned"),
                   "fuzzy_rate": options.get("fuzzy_rate", "unprojected")}
    rng = np.random.default_rng(sum(map(ord, variant)))
    for i in range(30):
        scale = 1.0 if i % 2 else 0.01  # half inside the layer
        y = np.r_[rng.normal(0, 0.5, 6), rng.normal(0, 0.3, 3), rng.normal(0, 1.0, 3)] * \
            np.r_[np.ones(6), np.full(6, scale ** 0.5)]
        r = rng.normal(0, 0.3, (6, 3)) * scale ** 0.5
        s = random_state(rng, law, quad, gains, scale)
        dt = (1e-3, 2e-2, 1.0)[i % 3]  # the last one drives estimates into their bounds
        u, s_next, diag = call(law, y, r, s, dt)
        u_ref, s_ref, d_ref = numpy_step(quad, gains, y, r, s, dt, kind, **transcribed,
                                         observer=options.get("observer", False),
                                         observer_gains=options.get("observer_gains"),
                                         position_loop=options.get("position_loop"),
                                         fuzzy=options.get("fuzzy"))
        np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(s_next, s_ref, rtol=1e-9, atol=1e-11)
        assert set(diag) == set(d_ref)
        for key, value in d_ref.items():
            np.testing.assert_allclose(diag[key], value, rtol=1e-9, atol=1e-11, err_msg=key)


def test_body_rate_matrix_inverts_h1_everywhere_and_is_finite_at_90_degrees():
    rng = np.random.default_rng(5)
    for phi, theta in rng.uniform(-1.4, 1.4, (20, 2)):
        w = np.asarray(body_rate_matrix(np.array([phi, theta, 0.3]))).astype(float)
        np.testing.assert_allclose(w @ h1_matrix(phi, theta), np.eye(3), atol=1e-12)
    assert np.all(np.isfinite(np.asarray(body_rate_matrix(np.array([0.2, np.pi / 2, 0.0])))))


@pytest.mark.parametrize("name", ["cASMC", "ASMC4", "AFSMC", "ASMC4-DOB", "AFSMC-DOB"])
def test_initial_state_starts_on_the_surface_with_nominal_estimates(quad, name):
    law = make_law(name, quad)
    rng = np.random.default_rng(6)
    y0 = np.r_[rng.normal(0, 0.5, 6), rng.normal(0, 0.2, 3), rng.normal(0, 0.5, 3)]
    r0 = rng.normal(0, 0.2, (6, 3))
    controller = CasadiController(law, 1e-3, compiled=False)
    controller.reset(0.0, y0, r0)
    command, diag = controller.step(0.0, y0, r0)
    np.testing.assert_allclose(diag["sigma"], 0.0, atol=1e-12)
    layout = law.parameters["state_layout"]
    s0 = controller.state  # after one step inside the layer: the estimates have not moved
    if "Psi_hat" in layout:
        np.testing.assert_array_equal(diag["Psi_hat"], nominal_psi(quad))
        np.testing.assert_array_equal(diag["Gamma_hat"], 0.0)
    if "K_hat" in layout:
        np.testing.assert_array_equal(diag["K_hat"], Ch4Gains().kc3)
    np.testing.assert_array_equal(diag["Phi"], Ch4Gains().boundary_layer)
    if "observer" in layout:
        np.testing.assert_allclose(diag["d_hat"], 0.0, atol=1e-12)
        a, b = layout["nu_model"]
        first = law.initial_state(y0, r0)[a:b]
        np.testing.assert_allclose(first, quad.effectiveness @ np.clip(command, 0.0, 1.0),
                                   rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(s0))


def _states_inside_the_layer(law, count=10, seed=7):
    """``count`` random (measurement, reference, state) with every sliding variable moved
    inside the design layer (|sigma| < 0.9 Phi) through the law's offset."""
    rng = np.random.default_rng(seed)
    a, b = law.parameters["state_layout"]["offset"]
    for _ in range(count):
        y = np.r_[rng.normal(0, 0.3, 6), rng.normal(0, 0.1, 3), rng.normal(0, 0.3, 3)]
        r = rng.normal(0, 0.1, (6, 3))
        s = law.initial_state(y, r)
        s[a:b] -= rng.uniform(-0.9, 0.9, 4) * np.asarray(Ch4Gains().boundary_layer)
        yield y, r, s


@pytest.mark.parametrize("name", ["cASMC", "ASMC4", "AFSMC", "AFSMC-DOB"])
def test_estimates_and_layer_do_not_move_inside_the_boundary_layer_under_the_former_readings(
    quad, name
):
    # cASMC adapting on sigma_Delta; under the default "sigma" its K_hat moves inside the layer
    # (next test). The round-off of sigma_Delta inside the layer: the test after it.
    law = make_law(name, quad, readings=former(name))
    layout = law.parameters["state_layout"]
    for y, r, s in _states_inside_the_layer(law):
        _, s_next, diag = call(law, y, r, s, 1e-3)
        assert np.all(np.abs(diag["sigma"]) < diag["Phi"])
        np.testing.assert_array_equal(diag["sigma_delta"], 0.0)
        for key in ("Gamma_hat", "Psi_hat", "K_hat", "Phi"):
            if key in layout:
                a, b = layout[key]
                np.testing.assert_array_equal(s_next[a:b], s[a:b], err_msg=key)


@pytest.mark.parametrize("reading", list(READINGS))
def test_casmc_adapts_its_switching_gain_on_sigma_inside_the_layer_by_default(quad, reading):
    # Remark 4.1: the adaptation of [39] "is not easy to be stopped" (casmc_adaptation="sigma").
    law = casmc_law(quad, **READINGS[reading])
    assert law.parameters["readings"]["casmc_adaptation"] == "sigma"
    gains, dt = Ch4Gains(), 1e-3
    layout = law.parameters["state_layout"]
    for y, r, s in _states_inside_the_layer(law):
        _, s_next, diag = call(law, y, r, s, dt)
        assert np.all(np.abs(diag["sigma"]) < diag["Phi"])
        a, b = layout["K_hat"]
        np.testing.assert_allclose(s_next[a:b], s[a:b] + dt * np.asarray(
            gains.switching_gain_rate) * np.abs(diag["sigma"]), rtol=1e-14)
        assert np.all(s_next[a:b] > s[a:b])


def test_sigma_delta_is_exactly_zero_inside_the_layer_and_nothing_adapts_there(quad):
    law = asmc4_law(quad)
    y, r = np.zeros(12), np.zeros((6, 3))  # e = e' = 0
    s = law.initial_state(y, r)
    a, b = law.parameters["state_layout"]["offset"]
    s[a:b] = [0.0, 0.0, -0.095, 0.0]  # sigma = -offset: 0.095 on yaw, inside Phi = 0.15
    assert 0.095 - 0.15 * (0.095 / 0.15) != 0.0  # the round-off the distance must not keep
    _, s_next, diag = call(law, y, r, s, 1e-3)
    np.testing.assert_array_equal(diag["sigma"], [0.0, 0.0, 0.095, 0.0])
    np.testing.assert_array_equal(diag["sigma_delta"], 0.0)
    a, b = law.parameters["state_layout"]["Gamma_hat"]
    np.testing.assert_array_equal(s_next[a:b], s[a:b])


@pytest.mark.parametrize("name", ["cASMC", "ASMC4", "AFSMC", "ASMC4-DOB", "AFSMC-DOB"])
def test_a_non_finite_input_gives_a_nan_command_and_leaves_the_state_as_it_was(quad, name):
    law = make_law(name, quad)
    trim = hover_trim(quad)
    y0, r0 = trim.state[:12], np.zeros((6, 3))
    r0[4] = [0.05, 0.1, 0.0]  # away from the equilibrium, so every estimate would move
    s = law.initial_state(y0, r0)
    s[law.parameters["state_layout"]["offset"][0]] += 3.0  # sigma far outside the layer
    for bad in ("y", "r", "s", "dt"):
        args = {"y": y0.copy(), "r": r0.reshape(-1).copy(), "s": s.copy(), "dt": 1e-3}
        value = np.inf if bad == "dt" else np.nan
        if bad == "dt":
            args["dt"] = value
        else:
            args[bad][1] = value
        u, s_next, diag = law.step(0.0, args["y"], args["r"], args["s"], args["dt"])
        u, s_next, diag = (np.asarray(v).ravel() for v in (u, s_next, diag))
        assert np.all(np.isnan(u)), bad
        if bad != "s":
            np.testing.assert_array_equal(s_next, s)  # not a clipped NaN: the old state
        assert diag[law.diagnostics["valid"]][0] == 0.0
    # In the loop: the controller keeps its state, the next good step is the clean one's.
    clean, poisoned = (CasadiController(law, 1e-3, compiled=False) for _ in range(2))
    for c in (clean, poisoned):
        c.reset(0.0, y0, r0)
    y_bad = y0.copy()
    y_bad[7] = np.nan
    command, _ = poisoned.step(0.0, y_bad, r0)
    assert np.all(np.isnan(command))
    np.testing.assert_array_equal(poisoned.state, clean.state)
    np.testing.assert_array_equal(poisoned.step(1e-3, y0, r0)[0], clean.step(1e-3, y0, r0)[0])


# --------------------------------------------------------------------------------------------
# generated C
# --------------------------------------------------------------------------------------------


@needs_make
@pytest.mark.parametrize("variant", ["casmc", "afsmc_loop", "asmc4_dob", "afsmc_dob_command"])
def test_step_exports_builds_strictly_and_the_compiled_step_equals_casadi(quad, variant,
                                                                           tmp_path):
    make, options = VARIANTS[variant]
    law = make(quad, **options)
    fn = law.step
    rng = np.random.default_rng(8)
    y = np.r_[rng.normal(0, 0.3, 6), rng.normal(0, 0.2, 3), rng.normal(0, 0.5, 3)]
    r = rng.normal(0, 0.2, (6, 3))
    s = random_state(rng, law, quad, Ch4Gains(), 1.0)
    case = np.concatenate([[0.01], y, r.reshape(-1), s, [1e-3]])
    written = export_function(fn, tmp_path, testset=case[None, :])
    assert {p.name for p in written} >= {f"{fn.name()}.c", f"{fn.name()}.h", "Makefile"}
    assert " ".join(CFLAGS) in (tmp_path / "Makefile").read_text()
    subprocess.run(["make", "-s", "-C", str(tmp_path)], check=True, capture_output=True)
    compiled = compile_function(fn)
    expected = np.concatenate([np.asarray(v).ravel(order="F") for v in fn(*np.split(
        case, np.cumsum([fn.nnz_in(i) for i in range(fn.n_in() - 1)])))])
    np.testing.assert_allclose(compiled.call_flat(case), expected, rtol=1e-12, atol=1e-12)
    # The non-finite guard survives code generation.
    bad = case.copy()
    bad[8] = np.nan
    out = compiled.call_flat(bad)
    assert np.all(np.isnan(out[:4]))
    np.testing.assert_array_equal(out[4:4 + s.size], s)


# --------------------------------------------------------------------------------------------
# closed loop
# --------------------------------------------------------------------------------------------


INERTIA_10 = ParametricUncertainty(inertia_scale=(1.1, 1.1, 1.1))  # Section 4.6


def flight(vehicle, law, loss=0.0, duration=70.0):
    """Section 4.6 in simulation: +10 % inertia, a loss on motor 1 from 25 s to 60 s."""
    faults = FaultSchedule([LossOfEffectiveness(1, loss, 25.0, 60.0)] if loss else [], 4)
    body = vehicle.body
    return simulate(vehicle, CasadiController(law, 1e-3), SimulationConfig(duration),
                    reference=ch4_flight_reference(), faults=faults,
                    parameters=ParameterSchedule(body.mass, body.inertia, uncertainty=INERTIA_10),
                    loss=LossCriteria(ground=-1.0), engine="fused")


def pitch_rmse_deg(result, t0=0.0, t1=math.inf):
    w = (result.t >= t0) & (result.t < t1)
    return math.degrees(float(np.sqrt(np.mean(result.tracking_error("theta")[w] ** 2))))


def test_asmc4_hovers_and_tracks_the_pitch_steps_on_100_rad_s_motors(fast_quad):
    result = flight(fast_quad, asmc4_law(fast_quad), duration=25.0)
    assert result.metadata["completed"]
    assert pitch_rmse_deg(result) < 0.01  # 5-degree steps, +10 % inertia
    assert np.max(np.abs(result.tracking_error("z"))) < 1e-3
    assert np.all((result.command >= 0.0) & (result.command <= 1.0))
    # 10 % inertia keeps sigma inside the layer: nothing adapts.
    np.testing.assert_array_equal(result.signals["Psi_hat"][-1], nominal_psi(fast_quad))


def test_asmc4_adapts_psi_hat_to_a_50_percent_loss_and_keeps_tracking_on_100_rad_s(fast_quad):
    # Under the former readings (ratio, ch3); under "clip" (switching level kc3 Phi outside the
    # layer) sigma leaves the layer more and the estimate ends near 0.08 or above.
    result = flight(fast_quad, asmc4_law(fast_quad, **FORMER), loss=0.5)
    assert result.metadata["completed"]
    psi_pitch = result.signals["Psi_hat"][:, 1]
    t = result.t
    assert psi_pitch[t < 25.0].max() == pytest.approx(0.03)
    # The effective h2^-1 of pitch with motor 1 at half effectiveness and +10 % inertia is
    # about 0.033 / 0.5; the estimate rises towards it and stops inside the layer.
    assert 0.045 < psi_pitch[-1] < 0.08
    assert pitch_rmse_deg(result, 25.0, 60.0) < 0.5


def test_casmc_adapts_its_switching_gain_only_outside_the_layer_under_sigma_delta(fast_quad):
    # casmc_adaptation="sigma_delta", with the former readings (ratio, ch3): a 30 % loss keeps
    # the attitude inside its layer (the height, kc3 = 1, leaves it briefly).
    mild = flight(fast_quad, casmc_law(fast_quad, **FORMER_CASMC), loss=0.3)
    np.testing.assert_array_equal(mild.signals["K_hat"][-1, :3], Ch4Gains().kc3[:3])
    severe = flight(fast_quad, casmc_law(fast_quad, **FORMER_CASMC), loss=0.5)
    assert severe.metadata["completed"]
    k_pitch = severe.signals["K_hat"][:, 1]
    assert k_pitch[severe.t < 25.0].max() == 12.0
    assert k_pitch[-1] > 20.0
    assert np.all(np.diff(k_pitch) >= 0.0)
    # The default, "sigma" (Remark 4.1): fault-free, the attitude stays deep inside its layer
    # and the gain grows all the same (pitch, whose steps move sigma), never down.
    law = casmc_law(fast_quad)
    assert law.parameters["readings"]["casmc_adaptation"] == "sigma"
    default = flight(fast_quad, law, duration=25.0)
    assert np.all(np.abs(default.signals["sigma"][:, :3]) < default.signals["Phi"][:, :3])
    k_hat = default.signals["K_hat"]
    assert k_hat[-1, 1] > 12.0
    assert np.all(np.diff(k_hat, axis=0) >= 0.0)


def test_payload_mass_is_estimated_by_the_height_channel_as_fig_4_7(fast_quad):
    reference, events = ch4_payload_mission()
    body = fast_quad.body
    # Under the former readings (ratio, ch3); under "clip" the estimate after the pick-up
    # overshoots to about 2.3 kg.
    result = simulate(fast_quad, CasadiController(asmc4_law(fast_quad, **FORMER), 1e-3),
                      SimulationConfig(80.0), reference=reference,
                      parameters=ParameterSchedule(body.mass, body.inertia, events=events),
                      loss=LossCriteria(), engine="fused")
    assert result.metadata["completed"]
    mass, t = result.signals["Psi_hat"][:, 3], result.t
    assert mass[t < 10.0].max() == pytest.approx(1.4)
    assert mass[(t > 14.0) & (t < 15.0)].mean() == pytest.approx(2.0, abs=0.25)  # 1.4 + 0.6
    assert mass[-1] == pytest.approx(1.4, abs=0.25)  # after the drop at 70 s
    z_error = np.abs(result.tracking_error("z"))
    assert z_error[t < 70.0].max() < 0.1  # the pick-up sag, 6.5 cm
    assert z_error.max() < 0.15  # the jump at the drop, 12.5 cm


@pytest.fixture(scope="module")
def lagged_runs(quad):
    """Scenario 2 of Table 4.3 (50 % on motor 1, 25-60 s) on the 15 rad/s plant, under the
    former readings (ratio: in-layer gain kc3 / Phi) and ASMC4 under the defaults."""
    default = asmc4_law(quad)
    assert default.parameters["readings"]["boundary_layer"] == "clip"
    return {"ASMC4": flight(quad, asmc4_law(quad, **FORMER), loss=0.5),
            "AFSMC": flight(quad, afsmc_law(quad, **FORMER), loss=0.5),
            "ASMC4-defaults": flight(quad, default, loss=0.5)}


def test_15_rad_s_motors_make_asmc4_limit_cycle_and_overestimate_until_lost_under_ratio(
    lagged_runs
):
    result = lagged_runs["ASMC4"]
    assert not result.metadata["completed"]
    assert result.metadata["lost_control_at"] < 25.0  # before the fault
    t = result.t
    cycling = (t > 7.0) & (t < 11.0)
    error = result.tracking_error("theta")[cycling]
    spectrum = np.abs(np.fft.rfft(error - error.mean()))
    frequency = 2 * np.pi * np.fft.rfftfreq(error.size, 1e-3)[np.argmax(spectrum)]
    # The describing function gives 24.8 rad/s at Psi_hat = Psi0 (1 kHz analysis); the cycle
    # speeds up as Psi_hat, the loop's gain factor, grows.
    assert 20.0 < frequency < 36.0
    assert np.max(np.abs(result.signals["sigma"][cycling, 1])) > 0.2  # outside Phi = 0.2
    assert result.signals["Psi_hat"][:, 1].max() == pytest.approx(0.3)  # the 10x bound
    # Under the defaults ("clip": in-layer gain kc3 = 12 1/s, within the limit) ASMC4 flies
    # scenario 2, without overestimating to the bound.
    default = lagged_runs["ASMC4-defaults"]
    assert default.metadata["completed"]
    assert default.signals["Psi_hat"][:, 1].max() < 0.15


def test_15_rad_s_motors_afsmc_thickens_its_layer_past_the_limit_and_flies_scenario_2_under_ratio(
    lagged_runs
):
    result = lagged_runs["AFSMC"]
    assert result.metadata["completed"]
    phi_pitch = result.signals["Phi"][:, 1]
    assert phi_pitch[0] == pytest.approx(0.2)
    assert phi_pitch.max() > 0.42  # the 1 kHz limit k < 25.3 1/s needs Phi > 0.47 / (Psi ratio)
    assert phi_pitch.max() <= 0.8 + 1e-12  # 4 Phi0
    assert pitch_rmse_deg(result, 30.0, 60.0) < 0.1
    assert result.signals["Psi_hat"][:, 1].max() < 0.15  # no overestimation to the bound


@pytest.mark.parametrize("plant", ["x_quadrotor", "small_angle"])
@pytest.mark.parametrize("name", ["cASMC", "ASMC4", "AFSMC-DOB"])
def test_other_quadrotor_layouts_and_the_small_angle_form_fly_the_30_percent_case(plant, name):
    actuators = qball_x4_actuators("table-4.4", bandwidth=100.0)
    vehicle = (make_vehicle("x_quad", flat_multirotor(4, 0.2, first_angle_deg=45.0),
                            actuators=actuators) if plant == "x_quadrotor"
               else qball_x4(actuators=actuators, form="small_angle"))
    # The bounds are those of the former readings (ratio, ch3; cASMC on sigma_Delta); under
    # the defaults ("clip", in-layer gain kc3 instead of kc3 / Phi) every law flies the case too.
    result = flight(vehicle, make_law(name, vehicle, readings=former(name)), loss=0.3,
                    duration=40.0)
    assert result.metadata["completed"]
    assert pitch_rmse_deg(result) < 0.05
    assert np.max(np.abs(result.tracking_error("z"))) < 0.02
    assert flight(vehicle, make_law(name, vehicle), loss=0.3,
                  duration=40.0).metadata["completed"]
