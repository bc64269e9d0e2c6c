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
