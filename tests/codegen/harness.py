"""Reading what the example program of an exported function prints: per case, each output's
name followed by its values."""

from __future__ import annotations

import numpy as np


def parse_harness_output(text: str, names: list[str]) -> list[dict[str, np.ndarray]]:
    """The outputs of each case printed by the example executable."""
    cases = []
    for line in text.splitlines():
        fields = line.split(":", 1)[1].split("|")
        case = {}
        for field, name in zip(fields, names, strict=True):
            tokens = field.split()
            assert tokens[0] == name
            case[name] = np.array([float(t) for t in tokens[1:]])
        cases.append(case)
    return cases
