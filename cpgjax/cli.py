"""The `cpgjax` console command. Each subcommand's work lives in its own module; this file only
parses arguments and dispatches, importing the (heavy) module lazily."""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, help). Each module defines `add_arguments(parser)` and `run(args) -> int`.
SUBCOMMANDS = {
    "demo": ("cpgjax.demo", "run the small CPU demo and write its figures"),
    "sweep": ("cpgjax.sweep", "run (or resume) a sweep of learning experiments into a run directory"),
    "report": ("analysis.table1", "write DIR/report.md (Table 1 beside the paper's, Figs 9-10)"),
    "export": ("cpgjax.export", "export one lane's saved policy as a versioned cpgjax-policy .npz file"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cpgjax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        importlib.import_module(module).add_arguments(p)
        p.set_defaults(_module=module)
    args = parser.parse_args(argv)
    try:
        return importlib.import_module(args._module).run(args) or 0
    except (ValueError, FileNotFoundError) as exc:  # user errors: one clear line, no traceback
        print(f"cpgjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
