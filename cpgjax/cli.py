"""The `cpgjax` console command. Each subcommand's work lives in its own module (which also declares
its arguments); this file only builds the parser and dispatches."""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

# name -> (module, help). Each module defines `add_arguments(parser)` and `run(args) -> int`.
SUBCOMMANDS = {
    "demo": ("cpgjax.demo", "run the small CPU demo and write its figures"),
    "sweep": ("cpgjax.sweep", "run (or resume) a sweep of learning experiments into a run directory"),
    "report": ("analysis.table1", "write DIR/report.md (Table 1, Figs 9-10) and, for turning lanes, DIR/table2.md (Table 2, Fig. 15)"),
    "evaluate": ("cpgjax.evaluate", "evaluate policies: velocity, stability, slope, transfer to the hardware proxy, turning paths"),
    "render": ("cpgjax.render", "render a rollout (GIF/MP4) and the CPG entrainment figure"),
    "export": ("cpgjax.export", "export one lane's saved policy as a versioned cpgjax-policy .npz file"),
}


def _enable_compilation_cache() -> None:
    """JAX's persistent compilation cache: a rerun (or a resumed sweep) loads its compiled chunk in
    seconds instead of recompiling for a minute. Directory: $CPGJAX_COMPILATION_CACHE, default
    ~/.cache/cpgjax/xla; set CPGJAX_COMPILATION_CACHE=0 to turn it off."""
    where = os.environ.get("CPGJAX_COMPILATION_CACHE", str(Path.home() / ".cache" / "cpgjax" / "xla"))
    if where == "0":
        return
    import jax
    jax.config.update("jax_compilation_cache_dir", where)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cpgjax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        importlib.import_module(module).add_arguments(p)
        p.set_defaults(_module=module)
    args = parser.parse_args(argv)
    _enable_compilation_cache()
    try:
        return importlib.import_module(args._module).run(args) or 0
    except (ValueError, FileNotFoundError) as exc:  # user errors: one clear line, no traceback
        print(f"cpgjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
