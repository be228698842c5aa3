"""The `cpgjax report DIR` command (cpgjax/cli.py dispatches here): Table 1 (analysis/table1.py) for
the straight lanes and Table 2 (analysis/table2.py) for the turning lanes of a run directory."""

from __future__ import annotations

import math
import sys

from analysis import progress, table1, table2
from analysis.rundata import read_sweep


def add_arguments(parser) -> None:
    parser.add_argument("run_dir", help="run directory written by `cpgjax sweep`")


def run(args) -> int:
    """Table 1 for the straight lanes and Table 2 (analysis/table2.py) for the turning lanes."""
    sw = read_sweep(args.run_dir)
    for w in progress.provenance_warnings(progress.invocations(args.run_dir)):
        print(f"cpgjax report: warning: {args.run_dir}: {w}", file=sys.stderr)
    radii = [float(ln["params"].get("env.mapper.R_desired", math.inf)) for ln in sw["lanes"]]
    if any(math.isinf(R) for R in radii):
        print(f"wrote {table1.write_report(args.run_dir)}")
    if any(math.isfinite(R) for R in radii):
        print(f"wrote {table2.write_report(args.run_dir)}")
    return 0
