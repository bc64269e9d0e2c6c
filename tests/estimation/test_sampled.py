"""The estimator's sampling (:class:`~estimation.sampled.SampledEstimator`): the inner estimator
steps on the means over each period and its estimate is held between samples; the warm-up, the
smoothing and bad inputs."""

import math

import numpy as np
import pytest

from estimation.sampled import SampledEstimator, period_means


class _Recorder:
    """An estimator that records its inputs and reports motor 1 at the mean command."""

    def __init__(self):
        self.calls = []

    def reset(self, t0, measurement, reference, n_motors):
        self.m = n_motors
        self.calls = []

    def step(self, t, measurement, reference, u_prev):
        self.calls.append((t, np.array(measurement), np.array(reference), np.array(u_prev)))
        return np.r_[u_prev[0], np.ones(self.m - 1)], {"inner": np.array([t])}


def test_sampled_estimator_steps_its_estimator_on_period_means():
    inner = _Recorder()
    est = SampledEstimator(inner, 3)
    est.reset(0.0, np.zeros(12), np.zeros((6, 3)), 4)
    rng = np.random.default_rng(0)
    ys, us = rng.normal(size=(7, 12)), rng.uniform(size=(7, 4))
    out = [est.step(k * 1e-3, ys[k], np.zeros((6, 3)), us[k]) for k in range(7)]
    assert len(inner.calls) == 2
    assert np.allclose(inner.calls[0][1], ys[:3].mean(axis=0))
    assert np.allclose(inner.calls[1][3], us[3:6].mean(axis=0))
    assert np.allclose(period_means(us, 3), [c[3] for c in inner.calls])
    assert out[0][0][0] == 1.0 and out[2][0][0] == pytest.approx(us[:3, 0].mean())
    assert out[3][0][0] == out[2][0][0]  # held between samples
    assert [o[1]["estimator_sampled"] for o in out] == [0, 0, 1, 0, 0, 1, 0]


def test_sampled_estimator_warmup_smoothing_and_bad_inputs():
    inner = _Recorder()
    est = SampledEstimator(inner, 1, warmup=2, smoothing=0.01)
    est.reset(0.0, np.zeros(12), np.zeros((6, 3)), 4)
    u = np.full(4, 0.5)
    first = [est.step(k * 1e-3, np.zeros(12), np.zeros((6, 3)), u)[0][0] for k in range(3)]
    assert first[:2] == [1.0, 1.0] and first[2] == 0.5  # warm-up, then the first believed
    nxt = est.step(3e-3, np.zeros(12), np.zeros((6, 3)), np.full(4, 0.0))[0][0]
    assert nxt == pytest.approx(0.5 - 0.5 * (1 - math.exp(-0.1)))  # first-order filter
    # A non-finite period is left out of the mean; an all-bad sample is passed on as NaN.
    est = SampledEstimator(_Recorder(), 2)
    est.reset(0.0, np.zeros(12), np.zeros((6, 3)), 4)
    est.step(0.0, np.full(12, np.nan), np.zeros((6, 3)), u)
    est.step(1e-3, np.zeros(12), np.zeros((6, 3)), u)
    assert np.allclose(est.inner.calls[0][3], u)
    with pytest.raises(ValueError, match="every"):
        SampledEstimator(_Recorder(), 0)
    with pytest.raises(ValueError, match="smoothing"):
        SampledEstimator(_Recorder(), 1, smoothing=-1.0)
