"""Which engine runs a sweep: "mjx" (cpgjax/batch.py: every lane in one XLA program, on the
accelerator) or "native" (cpgjax/native/engine.py: one native MuJoCo lane per CPU core), and
`run_sweep`, which runs a sweep on the chosen one.

    choose(sw, requested, out) -> Choice(backend, reason)
    run_sweep(sw, out, backend=None, ...) -> RunResult

`requested` is `cpgjax sweep --backend`, else the sweep file's `[sweep] backend`; "auto" (the
default) decides, in this order:

1. a run directory that already holds a checkpoint resumes on the backend that wrote it (run.json's
   `sweep_backend`; run directories written before the native engine: "mjx");
2. a sweep the native engine refuses (cpgjax.native.engine.refusal: physics_impl "warp") runs
   on mjx;
3. without an accelerator (JAX's default backend is the CPU) native: on a CPU the native lane runs
   at about 0.8 x its bare MuJoCo physics (reports/performance.md), the MJX program at a small
   fraction of it;
4. on an accelerator, native while the lanes are at most `CROSSOVER_LANES_PER_CORE` per usable core,
   mjx beyond: the lane count where the GPU's batch passes the cores' aggregate rate.

An explicit backend that conflicts with the run directory's, or "native" for a sweep the engine
refuses, is a ValueError naming both.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import NamedTuple

import jax

from cpgjax import batch, footprint, sweep as sweep_mod
from cpgjax.native import engine
from cpgjax.native.engine import default_processes, refusal

CHUNK_STEPS = {"mjx": 500, "native": 2000}  # default chunk_steps per engine (`cpgjax sweep --chunk-steps`)
MAX_PROCESSES = 4096  # native worker processes, `cpgjax sweep --processes`

# Lanes per CPU core up to which "auto" picks native on an accelerator (reports/performance.md, "Pipeline
# against its bare step, and the crossover with native"), measured on one H100 host in one command
# (`benchmarks/gpu_native.sh speed crossover`, 2026-12-25): the native backend on its 16 cores (Intel
# Xeon VM) runs 107,615 lane-steps/s at one lane per core (6,726 per core with every core busy);
# MJX-JAX on the H100 runs 80,104, 114,350 and 147,772 at 256, 384 and 512 lanes (313, 298 and 289
# per lane). N cores of native lanes give about 6,726 N lane-steps/s whatever the lane count beyond
# N; the GPU batch passes that at about 359 lanes on a straight line between its 256- and 384-lane
# rows: 22.4 lanes per core.
CROSSOVER_LANES_PER_CORE = 22


class Choice(NamedTuple):
    """The engine chosen ("mjx" or "native") and why, as printed at start and kept in run.json."""

    backend: str
    reason: str


def run_dir_backend(out) -> str | None:
    """The backend that wrote the checkpoints of run directory `out`, or None where it has none."""
    out = Path(out)
    ck = out / "checkpoints"
    if not ck.is_dir() or not any(p.name.isdigit() for p in ck.iterdir()):
        return None
    try:
        runs = json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        runs = []
    for r in reversed(runs if isinstance(runs, list) else []):
        if isinstance(r, dict) and r.get("sweep_backend"):
            return str(r["sweep_backend"])
    return "mjx"


def choose(
    sw: sweep_mod.Sweep, requested: str | None, out, accelerator: str | None = None, cores: int | None = None
) -> Choice:
    """The engine for sweep `sw` into run directory `out` (module docstring). requested: "auto",
    "mjx", "native" or None (the sweep's `[sweep] backend`); accelerator: JAX's default backend
    (None: ask JAX); cores: usable CPU cores (None: this process's)."""
    want = sw.backend if requested is None else requested
    if want not in sweep_mod.BACKENDS:
        raise ValueError(f"--backend must be one of {', '.join(sweep_mod.BACKENDS)}, got {want!r}")
    have = run_dir_backend(out)
    why_not = refusal(sw)
    if want != "auto":
        if have is not None and have != want:
            raise ValueError(
                f"{out} was learned on the {have} backend (its checkpoints): resume it with "
                f"--backend {have}, or start in another --out directory"
            )
        if want == "native" and why_not:
            raise ValueError(f"{sw.path}: the native backend cannot run this sweep: {why_not}")
        return Choice(want, f"asked for ({'--backend' if requested is not None else '[sweep] backend'})")
    if have is not None:
        return Choice(have, f"the run directory's checkpoints are of the {have} backend")
    if why_not:
        return Choice("mjx", why_not)
    if accelerator is None:
        accelerator = jax.default_backend()
    if accelerator == "cpu":
        return Choice("native", "no accelerator: native lanes on the CPU cores")
    cores = default_processes(1 << 30) if cores is None else cores
    limit = CROSSOVER_LANES_PER_CORE * cores
    if sw.n_lanes <= limit:
        return Choice(
            "native",
            f"{sw.n_lanes} lanes <= {CROSSOVER_LANES_PER_CORE} per core x {cores} cores on a {accelerator} host",
        )
    return Choice(
        "mjx",
        f"{sw.n_lanes} lanes > {CROSSOVER_LANES_PER_CORE} per core x {cores} cores: the {accelerator} batch is faster",
    )


def run_sweep(
    sw: sweep_mod.Sweep,
    out,
    backend: str | None = None,
    *,
    chunk_steps: int | None = None,
    max_steps: int | None = None,
    max_seconds: float | None = None,
    checkpoint_every: int = 20,
    keep: int = 3,
    progress: bool = True,
    finish: bool = False,
    processes: int | None = None,
) -> batch.RunResult:
    """Run (or resume) sweep `sw` into run directory `out` on the engine `choose` picks for
    `backend` (None: the sweep's `[sweep] backend`), after checking that it fits: the native
    engine's host memory (cpgjax.native.engine.host_bytes); on mjx the chunk's snapshot ring
    (sweep.check_chunk) and the memory and disk estimate (cpgjax/footprint.py), whose line goes to
    stderr before compiling. ValueError (nothing written) when the sweep cannot run or fit.

    chunk_steps: learning steps per chunk (None: `CHUNK_STEPS` of the engine); max_steps,
    max_seconds: caps of this invocation (a rerun resumes); checkpoint_every: chunks between
    Orbax checkpoints, `keep` of them kept; progress: the choice and progress lines on stderr;
    finish: at the cap, evaluate every lane's current policy; processes: native worker processes
    (None: the usable cores, at most the lanes). Returns the engine's RunResult."""
    choice = choose(sw, backend, Path(out))
    chunk = chunk_steps or CHUNK_STEPS[choice.backend]
    if progress:
        print(f"[{sw.name}] backend {choice.backend}: {choice.reason}", file=sys.stderr, flush=True)
    kw = dict(
        chunk_steps=chunk,
        max_steps=max_steps,
        max_seconds=max_seconds,
        checkpoint_every=checkpoint_every,
        keep=keep,
        progress=progress,
        finish=finish,
        choice=choice.reason,
    )
    if choice.backend == "native":
        need, have = engine.host_bytes(sw), footprint.host_available()
        if have is not None and need > have:
            raise ValueError(
                f"{sw.path}: the sweep does not fit: its {sw.n_lanes} lanes need an estimated "
                f"{footprint.size(need)} of host memory, {footprint.size(have)} available: fewer lanes"
            )
        return engine.run_native(sw, out, processes=processes, **kw)
    sweep_mod.check_chunk(sw, chunk)
    devices, accel = jax.devices(), jax.default_backend()  # those batch.run_sweep splits the lanes over
    fp = footprint.footprint(sw, chunk, len(devices), keep, max_steps, accel)
    limit = (devices[0].memory_stats() or {}).get("bytes_limit")  # None where JAX does not say (CPU)
    print(footprint.check_footprint(sw, fp, Path(out), accel, limit), file=sys.stderr, flush=True)
    return batch.run_sweep(sw, out, **kw)
