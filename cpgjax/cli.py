"""The `cpgjax` console command. Each subcommand's work lives in its own module (which also declares
its arguments); this file only builds the parser and dispatches.

Errors a user can fix (ValueError, every OSError, zipfile.BadZipFile) print one line,
`cpgjax CMD: error: ...`, naming the file and the cause where the error knows them, and exit 2."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import zipfile
from pathlib import Path

from cpgjax import __version__, render

# name -> (module, help). Each module defines `add_arguments(parser)` and `run(args) -> int`.
SUBCOMMANDS = {
    "demo": ("cpgjax.demo", "run the small CPU demo and write its figures"),
    "sweep": ("cpgjax.commands.sweep", "run (or resume) a sweep of learning experiments into a run directory"),
    "report": (
        "analysis.report",
        "write DIR/report.md (Table 1, Figs 9-10) and, for turning lanes, DIR/table2.md (Table 2, Fig. 15)",
    ),
    "evaluate": (
        "cpgjax.commands.evaluate",
        "evaluate policies: velocity, stability, slope, transfer to the hardware proxy, turning paths",
    ),
    "render": ("cpgjax.render", "render a rollout (GIF/MP4) and the CPG entrainment figure"),
    "export": ("cpgjax.commands.export", "export one lane's saved policy as a versioned cpgjax-policy .npz file"),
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


def _zip_file_name(exc: zipfile.BadZipFile) -> str | None:
    """The file a BadZipFile was raised reading: zipfile.ZipFile records it before it parses."""
    name, tb = None, exc.__traceback__
    while tb is not None:
        z = tb.tb_frame.f_locals.get("self")
        if isinstance(z, zipfile.ZipFile) and z.filename:
            name = z.filename
        tb = tb.tb_next
    return name


def error_line(exc: BaseException) -> str:
    """`exc` as one line naming the file (where the error knows it) and the cause."""
    if isinstance(exc, OSError) and exc.filename is not None:
        where = str(exc.filename) + (f" -> {exc.filename2}" if exc.filename2 is not None else "")
        text = f"{where}: {exc.strerror or exc}"
    elif isinstance(exc, zipfile.BadZipFile):
        name = _zip_file_name(exc)
        text = f"{name + ': ' if name else ''}not a valid .npz (zip) file ({exc})"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def _command(argv: list[str]) -> str | None:
    """The subcommand of `argv` (the top-level parser takes no option with a value), None if none."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser() -> argparse.ArgumentParser:
    """The `cpgjax` parser: --version and every subcommand with its module's arguments (this imports
    every subcommand's module, mujoco included)."""
    parser = argparse.ArgumentParser(prog="cpgjax", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--version", action="version", version=f"cpgjax {__version__}", help="print cpgjax's version and exit"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        importlib.import_module(module).add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if _command(argv) == "render" and not {"-h", "--help"} & set(argv):
        # before the subcommand modules import mujoco, which fixes its GL backend at import
        try:
            render.choose_gl_backend()
        except render.NoGLBackend as exc:
            print(f"cpgjax render: error: {exc}", file=sys.stderr)
            return 2
    args = build_parser().parse_args(argv)
    _enable_compilation_cache()
    try:
        return importlib.import_module(args._module).run(args) or 0
    except (ValueError, OSError, zipfile.BadZipFile) as exc:  # user errors: one clear line, no traceback
        print(f"cpgjax {args.command}: error: {error_line(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
