"""Rewrite the stored baseline of a study after a deliberate change of its results.

    python tests/regenerate_baseline.py ch6-allocators [--kind quick|full]

Runs the study, stores its ``metrics.csv``, full-precision ``metrics_precise.csv`` and
``claims.json`` and the ``versions.json`` it was made with under
``tests/data/baseline_<kind>/<study>/`` and prints which rows changed, for
the changelog in ``tests/data/README.md`` (every regeneration must be listed there, with why).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import shutil
import sys
import tempfile
from pathlib import Path

# study_baseline is a support module of the tests, here; the project root goes first so that the
# test directories named after the packages (tests/studies, ...) never stand in for them.
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# The kernels the tests compare with, asked for before numpy loads (as conftest.py does).
from fp_environment import use_baseline_kernels

use_baseline_kernels()

from study_baseline import DATA, environment, precise_rows, read_rows  # noqa: E402

import studies  # noqa: E402


def _csv(rows: list[dict[str, str]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", choices=list(studies.STUDIES))
    parser.add_argument("--kind", choices=("quick", "full"), default="quick")
    args = parser.parse_args(argv)
    stored = DATA / f"baseline_{args.kind}" / args.name
    old = read_rows(stored / "metrics.csv") if (stored / "metrics.csv").exists() else []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        studies.run(args.name, out, quick=args.kind == "quick")
        stored.mkdir(parents=True, exist_ok=True)
        shutil.copy(out / args.name / "metrics.csv", stored / "metrics.csv")
        if studies.get_study(args.name).runner is None:
            (stored / "metrics_precise.csv").write_text(_csv(precise_rows(out, args.name)))
            claims = json.loads((out / args.name / "run.json").read_text())["claims"]
            (stored / "claims.json").write_text(json.dumps(
                [{"text": c["text"], "holds": c["holds"]} for c in claims], indent=2) + "\n")
    (stored / "versions.json").write_text(json.dumps(environment(), indent=2) + "\n")
    new = read_rows(stored / "metrics.csv")
    for before, after in zip(old, new, strict=False):
        if before != after:
            print("changed:", {k: (before.get(k), v) for k, v in after.items()
                               if before.get(k) != v})
    if len(old) != len(new):
        print(f"rows: {len(old)} -> {len(new)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
