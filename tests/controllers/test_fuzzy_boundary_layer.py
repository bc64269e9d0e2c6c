"""The fuzzy boundary layer of (4-34), Table 4.2, against scikit-fuzzy as the independent reference.

scikit-fuzzy's Mamdani system (``skfuzzy.control``: AND = min, implication = min, aggregation =
max, centroid of the piecewise-linear aggregate on a sampled universe that it refines at the
clipping levels) is built from the same memberships and rules; on a universe that carries the
consequent triangles' vertices its centroid is exact, and the CasADi closed form must agree with
it to 1e-9 everywhere, including the breakpoints and inputs beyond the universes.
"""

import itertools
import math

import casadi as ca
import numpy as np
import pytest

from controllers.fuzzy_boundary_layer import RULES, FuzzyBoundaryLayer

# skfuzzy 0.5 calls np.maximum with the output as a positional argument (deprecated in numpy 2).
pytestmark = pytest.mark.filterwarnings(
    "ignore:Passing more than 2 positional arguments:DeprecationWarning")

#: A second parameter set, with a "small" plateau on the rate input and asymmetric consequents.
OTHER = FuzzyBoundaryLayer(sigma_small=0.5, sigma_big=2.5, rate_small=0.1, rate_big=1.0,
                           pb=1.5, nb=-1.0, ns=-0.25, min_scale=0.5, max_scale=3.0)


def skfuzzy_system(fz: FuzzyBoundaryLayer, sigma_top: float, rate_top: float):
    """The Table 4.2 system in scikit-fuzzy, on universes [0, top] sampled at 0.005."""
    # Imported here: skfuzzy.control pulls in networkx (0.6 s), which every pytest-xdist
    # worker would pay while collecting, whichever worker runs this file.
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    x_sigma = np.round(np.arange(0.0, sigma_top + 1e-9, 0.005), 12)
    x_rate = np.round(np.arange(0.0, rate_top + 1e-9, 0.005), 12)
    x_out = fz.output_universe(0.05 if fz is not OTHER else 0.125)
    sigma = ctrl.Antecedent(x_sigma, "sigma")
    rate = ctrl.Antecedent(x_rate, "rate")
    out = ctrl.Consequent(x_out, "delta_phi", defuzzify_method="centroid")
    # Shoulders with their breakpoints on the grids, so skfuzzy's interpolation is exact.
    sigma["small"] = fuzz.trapmf(x_sigma, [-1.0, -1.0, fz.sigma_small, fz.sigma_big])
    top = 2.0 * sigma_top
    sigma["big"] = fuzz.trapmf(x_sigma, [fz.sigma_small, fz.sigma_big, top, top])
    rate["small"] = fuzz.trapmf(x_rate, [-1.0, -1.0, fz.rate_small, fz.rate_big])
    rate["big"] = fuzz.trapmf(x_rate, [fz.rate_small, fz.rate_big, 2 * rate_top, 2 * rate_top])
    w = fz.half_width
    for term, centre in fz.centres.items():
        out[term] = fuzz.trimf(x_out, [centre - w, centre, centre + w])
    rules = [ctrl.Rule(sigma[a] & rate[b], out[c]) for a, b, c in RULES]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


def reference(sim, a: float, b: float) -> float:
    sim.input["sigma"] = a
    sim.input["rate"] = b
    sim.compute()
    return float(sim.output["delta_phi"])


@pytest.mark.parametrize("fz", [FuzzyBoundaryLayer(), OTHER], ids=["default", "other"])
def test_casadi_fuzzy_system_equals_scikit_fuzzy_on_a_grid_to_1e_9(fz):
    sigma_top, rate_top = 3.0 * fz.sigma_big, 3.0 * fz.rate_big
    sim = skfuzzy_system(fz, sigma_top, rate_top)
    fn = fz.function()
    # A regular grid through the breakpoints, the breakpoints themselves, and inputs beyond
    # the universes (skfuzzy clips them; the shoulders are flat there).
    sigmas = np.unique(np.r_[np.linspace(0.0, 1.2 * sigma_top, 31), fz.sigma_small,
                             fz.sigma_big, 0.5 * (fz.sigma_small + fz.sigma_big)])
    rates = np.unique(np.r_[np.linspace(0.0, 1.2 * rate_top, 25), fz.rate_small, fz.rate_big,
                            0.37 * fz.rate_big])
    worst = 0.0
    for a, b in itertools.product(sigmas, rates):
        expected = reference(sim, a, b)
        got = float(fn(a, b))
        worst = max(worst, abs(got - expected))
    assert worst < 1e-9


def test_each_rule_alone_gives_its_consequent_and_the_table_corners():
    fz = FuzzyBoundaryLayer()
    fn = fz.function()
    far = 10.0 * fz.sigma_big
    assert float(fn(0.0, 0.0)) == 0.0  # small |sigma|, no adaptation: hold
    assert float(fn(0.0, 10.0)) == pytest.approx(fz.pb, abs=1e-15)  # adaptation near the layer
    assert float(fn(far, 0.0)) == pytest.approx(fz.nb, abs=1e-15)
    assert float(fn(far, 10.0)) == pytest.approx(fz.ns, abs=1e-15)
    # Halfway on both inputs every rule fires at 1/2: the mean of the four centres.
    mid = float(fn(0.5 * (fz.sigma_small + fz.sigma_big), 0.5 * fz.rate_big))
    assert mid == pytest.approx(np.mean(list(fz.centres.values())), abs=1e-15)


def test_closed_form_is_the_clipped_triangle_centroid_by_quadrature():
    # Independent of skfuzzy: the centroid of max_r min(h_r, tri_r(x)) by fine quadrature.
    fz = OTHER
    w = fz.half_width
    x = np.linspace(fz.nb - w, fz.pb + w, 400_001)
    strengths = ca.Function("h", [a := ca.SX.sym("a"), b := ca.SX.sym("b")],
                            [ca.vertcat(*fz.rule_strengths(a, b))])
    for a_, b_ in [(0.7, 0.2), (1.9, 0.55), (0.2, 0.95), (2.2, 0.05)]:
        h = np.asarray(strengths(a_, b_)).ravel()
        mu = np.zeros_like(x)
        for (_, _, term), level in zip(RULES, h, strict=True):
            tri = np.clip(1.0 - np.abs(x - fz.centres[term]) / w, 0.0, None)
            mu = np.maximum(mu, np.minimum(level, tri))
        centroid = np.trapezoid(x * mu, x) / np.trapezoid(mu, x)
        assert float(fz.function()(a_, b_)) == pytest.approx(centroid, abs=1e-8)


def test_layer_moves_by_dt_times_the_rate_and_stays_within_its_bounds():
    fz = FuzzyBoundaryLayer()
    phi0, psi0, dt = 0.2, 0.03, 1e-3
    rate = float(fz.layer_rate(0.3, phi0, 0.3, 1.0, psi0))  # |sigma| = Phi, adapting fast
    assert rate == pytest.approx(phi0 * fz.pb)
    assert float(fz.next_layer(0.3, phi0, rate, dt)) == pytest.approx(0.3 + dt * rate)
    assert float(fz.next_layer(0.8, phi0, 1e3, dt)) == pytest.approx(fz.max_scale * phi0)
    assert float(fz.next_layer(0.2, phi0, -1e3, dt)) == pytest.approx(fz.min_scale * phi0)
    # |sigma| is measured in current layers: 0.3 is "small" for Phi = 0.3 and "big" for 0.1.
    assert float(fz.layer_rate(0.1, phi0, 0.3, 0.0, psi0)) == pytest.approx(phi0 * fz.nb)


def test_surface_for_fig_4_11_is_in_physical_units():
    fz = FuzzyBoundaryLayer()
    surface = fz.surface(0.2, 0.03)
    # |sigma| = 0.1 (inside a 0.2 layer), Psi_hat' = 0.03 / s (rate 1 / s: big): PB.
    assert surface(0.1, 0.03) == pytest.approx(0.2 * fz.pb)
    assert surface(0.0, 0.0) == 0.0
    assert math.isfinite(surface(-5.0, -1.0))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"sigma_small": 3.0, "sigma_big": 1.0}, "sigma_big"),
    ({"rate_small": -0.1}, "rate_small"),
    ({"ns": 0.5}, "nb < ns < 0 < pb"),
    ({"nb": -0.2, "ns": -0.5}, "nb < ns < 0 < pb"),
    ({"min_scale": 1.5}, "min_scale <= 1 <= max_scale"),
    ({"max_scale": 0.0}, "max_scale"),
])
def test_invalid_parameters_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FuzzyBoundaryLayer(**kwargs)


def test_output_universe_needs_the_vertices_on_its_grid():
    fz = FuzzyBoundaryLayer()
    grid = fz.output_universe(0.05)
    for centre in fz.centres.values():
        for vertex in (centre - fz.half_width, centre, centre + fz.half_width):
            assert np.any(grid == round(vertex, 12))
    with pytest.raises(ValueError, match="vertices on the grid"):
        fz.output_universe(0.3)
