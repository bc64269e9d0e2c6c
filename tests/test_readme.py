"""The README's and the guides' Python examples run as pasted (each in a fresh interpreter, in a
scratch folder)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The documents whose examples must run: the README and the guides of docs/guides.
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs" / "guides").glob("*.md"))]
BLOCKS = [(path.relative_to(ROOT).as_posix(), i + 1, block)
          for path in DOCUMENTS
          for i, block in enumerate(re.findall(r"```python\n(.*?)```", path.read_text(),
                                               flags=re.S))]


def test_the_readme_and_every_guide_have_python_examples():
    names = {name for name, _, _ in BLOCKS}
    assert sum(name == "README.md" for name, _, _ in BLOCKS) >= 5
    assert {f"docs/guides/{p.name}" for p in DOCUMENTS[1:]} <= names
    assert len(DOCUMENTS) >= 4  # the three guides: allocation method, control law, estimator


@pytest.mark.parametrize(("document", "index", "block"), BLOCKS,
                         ids=[f"{name}:{index}" for name, index, _ in BLOCKS])
def test_example_runs_as_pasted(document, index, block, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    run = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"{document} example {index} failed:\n{run.stderr[-3000:]}"
