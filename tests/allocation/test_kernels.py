"""The numpy kernels of the allocators (:mod:`allocation.kernels`): the gain of sequential
desaturation brings the worst motor back when all violate the same way, compromises between
motors pulling opposite ways, and is zero without saturation or usable motors."""

from __future__ import annotations

import numpy as np
import pytest

from allocation.kernels import desaturation_gain


def test_gain_brings_the_worst_motor_back_when_all_violate_the_same_way() -> None:
    u, d = np.array([1.5, 1.2, 0.5]), np.ones(3)
    k = desaturation_gain(u, d, np.zeros(3), np.ones(3), np.ones(3, dtype=bool))
    assert k == pytest.approx(-0.5)


def test_gain_compromises_between_motors_pulling_opposite_ways() -> None:
    u, d = np.array([1.4, -0.1, 0.5]), np.ones(3)
    k = desaturation_gain(u, d, np.zeros(3), np.ones(3), np.ones(3, dtype=bool))
    assert k == pytest.approx(-0.4 + 0.1)


def test_gain_is_zero_without_saturation_or_usable_motors() -> None:
    lo, hi, d = np.zeros(2), np.ones(2), np.ones(2)
    assert desaturation_gain(np.array([0.2, 0.9]), d, lo, hi, np.ones(2, dtype=bool)) == 0.0
    assert desaturation_gain(np.array([2.0, 0.9]), d, lo, hi, np.zeros(2, dtype=bool)) == 0.0
