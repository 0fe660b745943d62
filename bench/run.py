#!/usr/bin/env python3
"""Benchmarks: ``python bench/run.py NAME [--json]``, or ``all``.

Each benchmark lives in ``bench/bench_<name>.py`` (dashes become
underscores) and defines ``run(args) -> list[dict]``: one row per
measurement, each with at least ``name``. Ratios against a peer are always
measured side by side in the same run, never against stored numbers.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = sorted(p.stem.removeprefix("bench_").replace("_", "-") for p in HERE.glob("bench_*.py"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("name", choices=[*BENCHES, "all"], help="which benchmark")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--quick", action="store_true", help="shorter runs (smoke test)")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(HERE))
    names = BENCHES if args.name == "all" else [args.name]
    for name in names:
        module = importlib.import_module("bench_" + name.replace("-", "_"))
        for row in module.run(args):
            row = {"bench": name, **row}
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                print("  ".join(f"{k}={_fmt(v)}" for k, v in row.items()), flush=True)
    return 0


def _fmt(v: object) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


if __name__ == "__main__":
    sys.exit(main())
