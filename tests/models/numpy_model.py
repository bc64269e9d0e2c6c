"""Pieces of the numpy transcription of the vehicle model that the model tests share: the
Euler-angle rates of (2-3) and random states."""

import numpy as np


def euler_rates_np(phi, theta):
    """(2-3)."""
    return np.array([
        [1, np.sin(phi) * np.tan(theta), np.cos(phi) * np.tan(theta)],
        [0, np.cos(phi), -np.sin(phi)],
        [0, np.sin(phi) / np.cos(theta), np.cos(phi) / np.cos(theta)],
    ])


def random_state(rng, n_motors):
    x = np.concatenate([
        rng.normal(size=3), rng.normal(size=3), rng.uniform(-0.6, 0.6, 3),
        rng.normal(scale=2.0, size=3), rng.uniform(0, 1, n_motors),
    ])
    return x
