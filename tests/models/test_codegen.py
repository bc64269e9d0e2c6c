"""The vehicle models' functions give the same numbers compiled as in CasADi's VM."""

import numpy as np
import pytest

from codegen import CompiledFunction, VirtualMachineFunction, compile_function
from models.subsystems import attitude_affine_function, channel_affine_function
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

VEHICLES = {"qball_x4": qball_x4, "octorotor": coaxial_octorotor_vehicle}


def random_args(fn, rng):
    """Random inputs of the right size, states in a physically sensible range."""
    args = []
    for i in range(fn.n_in()):
        sp = fn.sparsity_in(i)
        args.append(rng.uniform(-1.0, 1.0, sp.shape).reshape(-1) if sp.size2() == 1
                    else rng.uniform(-1.0, 1.0, sp.shape))
    return args


def functions_of(vehicle):
    return [vehicle.dynamics, vehicle.step(2), vehicle.rigid_body, vehicle.outputs,
            attitude_affine_function(vehicle), channel_affine_function(vehicle)]


def assert_equivalent(fn, n_samples, tmp_path, seed):
    compiled = compile_function(fn, cache_dir=tmp_path)
    assert isinstance(compiled, CompiledFunction)
    vm = VirtualMachineFunction(fn)
    rng = np.random.default_rng(seed)
    for _ in range(n_samples):
        args = random_args(fn, rng)
        got, want = compiled(*args), vm(*args)
        got = got if isinstance(got, tuple) else (got,)
        want = want if isinstance(want, tuple) else (want,)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", VEHICLES)
def test_compiled_model_functions_equal_the_virtual_machine(name, tmp_path):
    for k, fn in enumerate(functions_of(VEHICLES[name]())):
        assert_equivalent(fn, 200, tmp_path, seed=k)


@pytest.mark.slow
@pytest.mark.parametrize("name", VEHICLES)
def test_compiled_model_functions_equal_the_virtual_machine_thoroughly(name, tmp_path):
    for k, fn in enumerate(functions_of(VEHICLES[name]())):
        assert_equivalent(fn, 10_000, tmp_path, seed=100 + k)
