"""The campaign of the campaign tests, as a spec mapping and as the TOML file it is read from."""

from __future__ import annotations

SPEC = {
    "base": "ch6-case2/info",
    "designs": ["ASMCA/wls", "NSMCA/wpi"],
    "faults": ["fail:motor=1,start=1", "loe:motor=5,loss={loss5},start={t5}"],
    "duration": 2.0,
    "chunk_size": 2,
    "axes": {"loss5": [0.0, 0.6], "t5": {"start": 1.0, "stop": 1.5, "num": 2}},
}
TOML = """
base = "ch6-case2/info"
designs = ["ASMCA/wls", "NSMCA/wpi"]
faults = ["fail:motor=1,start=1", "loe:motor=5,loss={loss5},start={t5}"]
duration = 2.0
chunk_size = 2
[axes]
loss5 = [0.0, 0.6]
t5 = { start = 1.0, stop = 1.5, num = 2 }
"""
