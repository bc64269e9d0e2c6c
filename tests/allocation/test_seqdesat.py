"""Sequential desaturation (:class:`~allocation.seqdesat.SequentialDesaturation`): with yaw last,
the weighted pseudo-inverse while nothing saturates, yaw given up before roll and pitch, thrust
reduced but never raised, failed motors pinned, bad input refused and its properties; and
``mode="px4"`` (the default) against a transcription of PX4's mixer (``px4_reference``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from px4_reference import PX4SequentialDesaturation

from allocation.problem import AllocationProblem
from allocation.seqdesat import SequentialDesaturation
from allocation.wpi import WeightedPseudoInverse
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

OCTO_WEIGHT = 1.7 * 9.8
QUAD_WEIGHT = 1.4 * 9.8
MOMENTS = slice(1, 3)  # roll and pitch rows


@pytest.fixture(scope="module")
def octo_B() -> np.ndarray:
    return coaxial_octorotor_vehicle().effectiveness


@pytest.fixture(scope="module")
def quad_B() -> np.ndarray:
    return qball_x4().effectiveness


@pytest.fixture(scope="module", params=["octo", "quad"])
def vehicle(request, octo_B, quad_B) -> tuple[np.ndarray, float]:
    """(effectiveness, hover thrust) of each vehicle."""
    return (octo_B, OCTO_WEIGHT) if request.param == "octo" else (quad_B, QUAD_WEIGHT)


def pair(B: np.ndarray, **kwargs) -> tuple[SequentialDesaturation, WeightedPseudoInverse]:
    """The weighted mode (its mixer is the weighted pseudo-inverse) and that pseudo-inverse;
    PX4's own mode is checked against a transcription of PX4 below."""
    problem = AllocationProblem(B, 0.0, 1.0)
    return (SequentialDesaturation(problem, **{"mode": "weighted", **kwargs}),
            WeightedPseudoInverse(problem))


# ----------------------------------------------------------------------------- behaviour


def test_unsaturated_demand_equals_weighted_pseudo_inverse(vehicle) -> None:
    B, weight = vehicle
    seq, wpi = pair(B)
    v = np.array([weight, 0.3, -0.2, 0.05])
    result = seq.allocate(v)
    np.testing.assert_array_equal(result.u, wpi.allocate(v).u)
    assert result.status == "optimal"
    assert result.iterations == 0
    np.testing.assert_allclose(result.v, v, atol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_large_yaw_is_sacrificed_before_roll_and_pitch(vehicle, sign) -> None:
    B, weight = vehicle
    seq, wpi = pair(B)
    v = np.array([weight, 0.8, -0.5 * sign, 3.0 * sign])
    result, clipped = seq.allocate(v), wpi.allocate(v)
    assert result.status == "saturated" and result.iterations > 0
    # Roll and pitch are met far better than by the clipped pseudo-inverse (exactly on the
    # octorotor), while yaw keeps its sign and gives way.
    attitude = np.abs(result.v_error[MOMENTS])
    assert np.all(attitude <= 0.1 * np.abs(clipped.v_error[MOMENTS]))
    assert 0.0 < sign * result.v[3] < abs(v[3])
    relative = np.abs(result.v_error) / np.abs(v)
    assert relative.argmax() == 3


def test_octorotor_keeps_thrust_roll_and_pitch_exactly_under_large_yaw(octo_B) -> None:
    seq, _ = pair(octo_B)
    v = np.array([OCTO_WEIGHT, 0.8, 0.5, 3.0])
    np.testing.assert_allclose(seq.allocate(v).v[:3], v[:3], atol=1e-9)


def test_without_yaw_headroom_only_yaw_gives_way(quad_B) -> None:
    seq, _ = pair(quad_B, yaw_headroom=0.0)
    v = np.array([QUAD_WEIGHT, 0.8, 0.5, 3.0])
    result = seq.allocate(v)
    np.testing.assert_allclose(result.v[:3], v[:3], atol=1e-9)
    assert 0.0 < result.v[3] < v[3]


def test_huge_thrust_is_reduced_and_the_moments_kept(vehicle) -> None:
    B, weight = vehicle
    seq, _ = pair(B)
    v = np.array([4.0 * weight, 0.5, 0.3, 0.1])
    result = seq.allocate(v)
    assert result.status == "saturated"
    assert 0.0 < result.v[0] < B[0].sum()
    np.testing.assert_allclose(result.v[1:], v[1:], atol=1e-9)
    assert result.u.max() == pytest.approx(1.0)


def test_low_thrust_is_never_raised_to_make_room_for_roll(vehicle) -> None:
    B, _ = vehicle
    seq, _ = pair(B)
    v = np.array([2.0, 2.0, 0.0, 0.0])
    result = seq.allocate(v)
    assert result.v[0] == pytest.approx(v[0], abs=1e-9)
    assert 0.0 < result.v[1] < v[1]


def test_failed_motor_stays_at_its_pinned_command(octo_B) -> None:
    problem = AllocationProblem(octo_B, 0.0, 1.0, u_pref=np.full(8, 0.2))
    seq = SequentialDesaturation(problem)
    seq.set_health(np.array([0.0, 1, 1, 1, 0.5, 1, 1, 1]))
    for v in ([OCTO_WEIGHT, 0.0, 0.0, 0.0], [OCTO_WEIGHT, 1.0, -2.0, 3.0],
              [5 * OCTO_WEIGHT, 0.5, 0.3, -0.1], [0.0, -3.0, 3.0, -3.0]):
        assert seq.allocate(np.array(v)).u[0] == 0.2


def test_rejects_other_than_four_virtual_axes(quad_B) -> None:
    with pytest.raises(ValueError, match="4 virtual axes"):
        SequentialDesaturation(AllocationProblem(quad_B[:3], 0.0, 1.0))


@pytest.mark.parametrize("kwargs", [{"yaw_headroom": -0.1}, {"weak": 1.0}, {"weak": np.nan}])
def test_rejects_invalid_tuning(quad_B, kwargs) -> None:
    with pytest.raises(ValueError):
        SequentialDesaturation(AllocationProblem(quad_B, 0.0, 1.0), **kwargs)


# ----------------------------------------------------------------------------- properties

_ALLOCATORS: dict[str, tuple[SequentialDesaturation, WeightedPseudoInverse,
                              WeightedPseudoInverse]] = {}


def allocators(name: str) -> tuple[SequentialDesaturation, WeightedPseudoInverse,
                                   WeightedPseudoInverse]:
    """Desaturation and pseudo-inverse on [0, 1], and the pseudo-inverse without real limits."""
    if name not in _ALLOCATORS:
        B = (coaxial_octorotor_vehicle() if name == "octo" else qball_x4()).effectiveness
        unlimited = WeightedPseudoInverse(AllocationProblem(B, -1e6, 1e6))
        _ALLOCATORS[name] = (*pair(B), unlimited)
    return _ALLOCATORS[name]


health_value = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))
moment = st.floats(-5.0, 5.0)


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(["octo", "quad"]), thrust=st.floats(-10.0, 100.0),
       roll=moment, pitch=moment, yaw=moment, health=st.lists(health_value, min_size=8,
                                                            max_size=8))
def test_commands_always_within_limits_and_failed_motors_pinned(name, thrust, roll, pitch, yaw,
                                                                health) -> None:
    seq, wpi, unlimited = allocators(name)
    l_c = np.array(health[:seq.problem.m])
    for allocator in (seq, wpi, unlimited):
        allocator.set_health(l_c)
    v = np.array([thrust, roll, pitch, yaw])
    result = seq.allocate(v)
    assert np.all(np.isfinite(result.u))
    assert np.all((result.u >= 0.0) & (result.u <= 1.0))
    assert np.all(result.u[l_c == 0.0] == 0.0)
    assert result.status in ("optimal", "saturated")
    # Where the pseudo-inverse needs no clipping, with and without yaw (the first stage mixes
    # without it), nothing is desaturated.
    raw = unlimited.allocate(v).u
    raw_no_yaw = unlimited.allocate(np.array([thrust, roll, pitch, 0.0])).u
    if np.all((raw >= 0.0) & (raw <= 1.0) & (raw_no_yaw >= 0.0) & (raw_no_yaw <= 1.0)):
        # Equal to round-off: the staged mix adds yaw to the yaw-free mix, which can differ
        # from the one-shot pseudo-inverse in the last bit (seen with numpy 2.4).
        np.testing.assert_allclose(result.u, wpi.allocate(v).u, rtol=1e-12, atol=1e-15)


# ------------------------------------------------------- mode="px4", against PX4's mixer


QUAD = qball_x4().effectiveness
OCTO = coaxial_octorotor_vehicle().effectiveness

CASES = {
    "quad": (QUAD, np.ones(4)),
    "quad, motor 2 at 70 %": (QUAD, np.array([1.0, 0.7, 1.0, 1.0])),
    "octo": (OCTO, np.ones(8)),
    "octo, motor 1 failed": (OCTO, np.array([0.0, 1, 1, 1, 1, 1, 1, 1])),
    "octo, motor 1 failed, motor 5 at 60 %": (OCTO, np.array([0.0, 1, 1, 1, 0.6, 1, 1, 1])),
}


def _demands(B: np.ndarray, health: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Attainable, slightly, clearly and far unattainable demands, cycling."""
    rng = np.random.default_rng(seed)
    spread = np.abs(B).sum(axis=1)
    out = []
    for i in range(n):
        delta = (0.0, 0.05, 0.3, 1.0)[i % 4] * spread * rng.normal(size=4)
        out.append((B * health) @ rng.uniform(0.0, 1.0, B.shape[1]) + delta)
    return np.array(out)


@pytest.mark.parametrize("case", list(CASES))
def test_px4_mode_reproduces_px4s_mixer(case):
    B, health = CASES[case]
    ours = SequentialDesaturation(AllocationProblem(B, 0.0, 1.0), mode="px4")
    ours.set_health(health)
    px4 = PX4SequentialDesaturation(B, 0.0, 1.0)
    px4.set_health(health)
    worst = max(float(np.abs(ours.allocate(v).u - px4.allocate(v)).max())
                for v in _demands(B, health, 2000, seed=7))
    assert worst <= 1e-9


def test_px4_is_the_default_mode():
    assert SequentialDesaturation(AllocationProblem(QUAD, 0.0, 1.0)).mode == "px4"


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="mode must be one of px4, weighted"):
        SequentialDesaturation(AllocationProblem(QUAD, 0.0, 1.0), mode="betaflight")


@pytest.mark.parametrize("mode", ["px4", "weighted"])
@pytest.mark.parametrize("B", [QUAD, OCTO], ids=["quad", "octo"])
def test_huge_thrust_with_moments_keeps_motors_running_and_the_moments(mode, B):
    # The old variant refused PX4's second (half) thrust pass and returned every motor at 0.
    allocator = SequentialDesaturation(AllocationProblem(B, 0.0, 1.0), mode=mode)
    result = allocator.allocate(np.array([1e6, 0.5, 0.3, 0.0]))
    assert result.u.max() > 0.5
    np.testing.assert_allclose(result.v[1:3], [0.5, 0.3], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(mode=st.sampled_from(["px4", "weighted"]), octo=st.booleans(),
       thrust=st.floats(1e-3, 1e9), moments=st.lists(st.floats(-1e6, 1e6), min_size=3,
                                                     max_size=3))
def test_a_positive_thrust_demand_never_turns_every_motor_off(mode, octo, thrust, moments):
    B = OCTO if octo else QUAD
    result = SequentialDesaturation(AllocationProblem(B, 0.0, 1.0), mode=mode).allocate(
        np.array([thrust, *moments]))
    assert np.all(np.isfinite(result.u))
    assert np.all((result.u >= 0.0) & (result.u <= 1.0))
    assert result.u.max() > 0.0


# --------------------------------------------------------------------------------------------
# the CasADi form (PX4's mode): the generated C equals the numpy form
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def generated(vehicle):
    from codegen import compile_function

    B, _ = vehicle
    allocator = SequentialDesaturation(AllocationProblem(B, 0.0, 1.0))
    return allocator, compile_function(allocator.casadi_function())


def test_the_generated_form_equals_the_numpy_form_to_1e_12(generated):
    """Random demands around hover, healthy, one motor weakened, one failed, one failed and
    another weakened: the same command to 1e-12 (the mixer's pseudo-inverse is taken through
    the Gram matrix, numpy's by an SVD; a pass that moves a command by round-off may be
    counted by one and not the other)."""
    allocator, fn = generated
    B = allocator.problem.B
    m = B.shape[1]
    rng = np.random.default_rng(7)
    scale = np.array([3.0, 0.3, 0.3, 0.05])
    worst = 0.0
    for trial in range(1200):
        health = np.ones(m)
        if trial % 4 == 1:
            health[rng.integers(m)] = rng.uniform(0.2, 1.0)
        elif trial % 4 == 2:
            health[rng.integers(m)] = 0.0
        elif trial % 4 == 3:
            a, b = rng.choice(m, 2, replace=False)
            health[a], health[b] = 0.0, rng.uniform(0.3, 1.0)
        v = B @ rng.uniform(0.0, 1.0, m) * rng.uniform(0.5, 1.5) + rng.normal(0.0, 1.0, 4) * scale
        allocator.set_health(health)
        expected = allocator.allocate(v, None)
        u, v_achieved, iterations, converged = (np.asarray(out).ravel() for out in
                                                fn(v, health, np.zeros(m), np.ones(m)))
        worst = max(worst, float(np.max(np.abs(u - expected.u))))
        assert converged[0] == 1.0 and 0 <= iterations[0] <= 10  # at most two per pass
        np.testing.assert_allclose(v_achieved, allocator.problem.effective_B(health) @ u,
                                   rtol=1e-12, atol=1e-12)
    assert worst <= 1e-12, worst


def test_only_px4_mode_has_a_casadi_form(octo_B):
    from codegen.loop import NotFusable

    weighted = SequentialDesaturation(AllocationProblem(octo_B, 0.0, 1.0), mode="weighted")
    with pytest.raises(NotImplementedError, match="PX4's mode only"):
        weighted.casadi_function()
    with pytest.raises(NotFusable, match="no usable CasADi form"):
        weighted.fused_form()
