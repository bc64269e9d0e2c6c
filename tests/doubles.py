"""Test doubles shared by the simulator tests."""

import numpy as np


class FixedVirtual:
    """A controller that demands a fixed virtual control, with no feedback."""

    output = "virtual"

    def __init__(self, v):
        self.v = np.asarray(v, dtype=float)

    def reset(self, t0, y, r):
        pass

    def step(self, t, y, r):
        return self.v, {}


class NanController:
    """Emits NaN every 10th step."""

    output = "motor"

    def __init__(self, command):
        self.command = command
        self.k = 0

    def reset(self, t0, measurement, reference):
        self.k = 0

    def step(self, t, measurement, reference):
        self.k += 1
        bad = self.k % 10 == 0
        return (np.full(4, np.nan) if bad else self.command), {"k": float(self.k)}
