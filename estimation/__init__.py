"""Fault estimation of Chapter 5: what tells the flight-control system the actuator health.

The bank of recurrent networks (5-14) (:mod:`estimation.rnn_estimator`) with its EKF training,
Algorithm 1 (:mod:`estimation.ekf_training`) and its model files (:mod:`estimation.fdd_model`,
the shipped model in ``data/fdd_default``); the model-based augmented-state Kalman filter
(:mod:`estimation.kalman_estimator`); an estimator run at a sampling period of its own
(:mod:`estimation.sampled`); and how an estimate is judged (:mod:`estimation.metrics`). Every
estimator implements :class:`estimation.base.Estimator`; it sits beside ``allocation`` and
``controllers`` above ``models`` and imports neither.
"""

from .base import Estimator

__all__ = ["Estimator"]
