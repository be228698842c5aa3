"""`cpgjax sweep FILE --out DIR`: run (or resume) a sweep file's learning experiments into a run
directory, on the engine cpgjax/backend.py chooses (cpgjax/cli.py dispatches here)."""

from __future__ import annotations

import math

from cpgjax import backend, sweep as sweep_mod
from cpgjax.trial import INT32_MAX


def add_arguments(parser) -> None:
    parser.add_argument("file", help="sweep file (TOML), e.g. sweeps/table1_straight.toml")
    parser.add_argument(
        "--out",
        required=True,
        help="run directory; resumed if it holds a checkpoint of the same sweep, refused if it holds another sweep",
    )
    parser.add_argument(
        "--backend",
        choices=sweep_mod.BACKENDS,
        default=None,
        help="the engine: mjx (one XLA program for all lanes, on the accelerator), native "
        "(native MuJoCo, one lane per CPU core) or auto (default: the sweep's [sweep] "
        "backend, else auto: cpgjax/backend.py)",
    )
    parser.add_argument(
        "--processes",
        type=int,
        default=None,
        help="native backend: worker processes, 1 to 4096 (default: the usable CPU cores, at most the lanes)",
    )
    parser.add_argument(
        "--chunk-steps",
        type=int,
        default=None,
        help="16 ms learning steps per chunk, 1 to 2147483647 (default: 500 = 8 s per "
        "jitted chunk on mjx, 2000 per lane and task on native)",
    )
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="stop when the lanes reach this many learning steps (whole chunks), "
        "1 to 2147483647 (default: run until every lane stops)",
    )
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="stop (with a checkpoint) after this wall time, s, a finite number > 0; "
        "rerun to continue (default: no limit)",
    )
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=20,
        help="chunks between Orbax checkpoints, 1 to 2147483647 (default 20)",
    )
    parser.add_argument("--keep", type=int, default=3, help="checkpoints kept, 1 to 2147483647 (default 3)")
    parser.add_argument(
        "--finish",
        action="store_true",
        help="at the cap, evaluate every lane's current policy (eval.csv) even if "
        "some lanes are still running; a later resume discards that evaluation",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a parameter for every lane (e.g. trial.trials_after_success=100)"
        " or a [sweep] key (sweep.seeds=10); repeatable; part of the sweep's identity",
    )


def check_arguments(args) -> None:
    """ValueError naming the option when a number of `cpgjax sweep` is out of its range: the step
    and chunk counts are integers in [1, 2**31 - 1] (the engine's int32 counters), --max-seconds a
    finite number > 0."""
    for opt, v in (
        ("--chunk-steps", args.chunk_steps),
        ("--max-steps", args.max_steps),
        ("--checkpoint-every", args.checkpoint_every),
        ("--keep", args.keep),
    ):
        if v is not None and not 1 <= v <= INT32_MAX:
            raise ValueError(f"{opt} must be an integer in [1, {INT32_MAX}], got {v}")
    if args.processes is not None and not 1 <= args.processes <= backend.MAX_PROCESSES:
        raise ValueError(f"--processes must be an integer in [1, {backend.MAX_PROCESSES}], got {args.processes}")
    s = args.max_seconds
    if s is not None and not (math.isfinite(s) and s > 0):
        raise ValueError(f"--max-seconds must be a finite number > 0 (s), got {s}")


def run(args) -> int:
    check_arguments(args)
    sw = sweep_mod.load(args.file, sweep_mod.parse_overrides(args.set))  # validated before anything runs
    r = backend.run_sweep(
        sw,
        args.out,
        args.backend,
        chunk_steps=args.chunk_steps,
        max_steps=args.max_steps,
        max_seconds=args.max_seconds,
        checkpoint_every=args.checkpoint_every,
        keep=args.keep,
        progress=not args.quiet,
        finish=args.finish,
        processes=args.processes,
    )
    state = "complete" if r.complete else "stopped early (rerun the same command to resume)"
    print(
        f"{sw.name}: {r.trials} trials, {r.steps} steps, {r.wall_s:.1f} s wall "
        f"(compile {r.compile_s:.1f} s): {state}; results in {r.out}"
    )
    return 0
