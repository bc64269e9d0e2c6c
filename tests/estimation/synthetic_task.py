"""The small synthetic task the EKF training and model-file tests train on: four first-order
closed loops whose actuator loses effectiveness, so that the command and the tracking error
tell the loss."""

from __future__ import annotations

import numpy as np

from estimation.ekf_training import TrainingData


def synthetic_data(n_episodes: int = 5, length: int = 300, seed: int = 1,
                   dt: float = 0.02) -> TrainingData:
    """Per motor a loop ``x' = -a x + b (l u - w)`` under PI control, so that in steady state
    ``u = w / l``: the command rises as the effectiveness ``l`` falls, and the tracking error
    ``x - r`` shows the transient. Each flight starts healthy; at a random time an abrupt or
    incipient loss (5-26) to a random level in [0.3, 1] begins; the reference steps every
    1.5 s."""
    rng = np.random.default_rng(seed)
    a, b, w, kp, ki = 1.0, 8.0, 0.25, 1.5, 4.0
    inputs = np.zeros((n_episodes * length, 4, 2))
    targets = np.ones((n_episodes * length, 4))
    for e in range(n_episodes):
        for j in range(4):
            t_fault = rng.uniform(0.2, 0.6) * length * dt
            level = rng.uniform(0.3, 1.0)
            rate = rng.choice([50.0, rng.uniform(0.5, 2.0)])
            x = z = r = 0.0
            for k in range(length):
                t = k * dt
                if k % 75 == 0:
                    r = rng.uniform(-0.05, 0.05)
                gamma = 0.0 if t < t_fault else (1 - level) * (1 - np.exp(-rate * (t - t_fault)))
                error = x - r
                u = min(max(w - kp * error + ki * z, 0.0), 1.0)
                z -= dt * error
                inputs[e * length + k, j] = (u, error)
                targets[e * length + k, j] = 1.0 - gamma
                x += dt * (-a * x + b * ((1.0 - gamma) * u - w)) + rng.normal(0.0, 1e-3)
    return TrainingData(inputs, targets, np.arange(n_episodes) * length)
