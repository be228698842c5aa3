"""Learning steps per second of the FULL pipeline (robot, learner, trial protocol, records) against
batch size, beside the bare MJX step of the same model at the same batch (the ceiling), with the
compile time and the device memory per lane.

The full pipeline is the sweep engine's own chunk program (`cpgjax.batch.compiled_chunk`:
jit(shard_map(scan of trial.step_batch))), on lanes of sweeps/table1_straight.toml repeated
cyclically to the batch size (lane i: the parameters of Table 1 lane i mod 27, key PRNGKey(i)).
The bare ceiling runs the pipeline's own physics step (`robot.physics_step`: cpgjax.mjx_step.step,
the solver's loop at a fixed trip count, for the JAX implementation; mjx.step for Warp) under
jit(scan(vmap)) for the same number of physics steps with constant controls, from the pipeline's
final states; `--bare-step mjx` times stock mjx.step instead (the ceiling before commit e910d28, which
let the pipeline's faster solver loop show as a ratio above 1). Each is timed over `--repeats` calls of
`--steps` learning steps after a warm-up call that includes the compile (reported separately);
the pipeline's calls start where the previous one ended, so the lanes are in their trials (falls,
resets, learning) as in a sweep.

Memory per lane: XLA's own account of the compiled chunk (`memory_analysis()`: arguments + outputs
+ temporaries, bytes) divided by the batch, which does not depend on what else is on the device
(for Warp, its own allocations outside XLA are not in it).

`--impl warp` runs both on MJX's Warp implementation (robot.Physics.impl, a sweep's
`[sweep] physics_impl`; needs warp-lang; MJX's default CUDA graph mode, recorded in the header):
the pipeline's lanes start from `robot.lane_data` (one contact pool for the batch), the ceiling
steps the pipeline's final Warp data. Run it once per impl on the same machine to compare.

    python benchmarks/pipeline_speed.py --batches 1,16,64 --steps 100 --json reports/pipeline_speed_cpu.json
    python benchmarks/pipeline_speed.py --impl warp --batches 1,27,1024,16384 --json $OUT/pipeline_warp.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from cpgjax import batch, robot, sweep

ROOT = Path(__file__).resolve().parents[1]
SWEEP_FILE = ROOT / "sweeps" / "table1_straight.toml"


def lanes(n: int, sweep_file: Path = SWEEP_FILE):
    """(P, keys): n lanes cycling over the sweep's lanes, PRNGKey(i) for lane i."""
    sw = sweep.load(sweep_file)
    P = sweep.stacked(sw.params)
    idx = np.arange(n) % sw.n_lanes
    P = jax.tree.map(lambda x: np.asarray(x)[idx], P)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(n))
    return P, keys


def _memory(exe) -> int | None:
    try:
        m = exe.memory_analysis()
        return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)
    except Exception:  # not every backend reports it
        return None


def compile_timed(fn, *args, **jit_kw):
    """(compiled jit(fn, **jit_kw) for `args`, seconds of lower + compile)."""
    t0 = time.perf_counter()
    exe = jax.jit(fn, **jit_kw).lower(*args).compile()
    return exe, time.perf_counter() - t0


def time_calls(exe, args, repeats: int, carry_index: int, chunk: bool = False, each=None):
    """(first call s, seconds of `repeats` further calls, last output) of compiled `exe`. Every
    call's output (its first element where `chunk`: a pipeline chunk returns (state, records))
    becomes the next call's argument at `carry_index`, so the calls continue one rollout;
    each(output), if given, sees every timed call's output inside the timed loop."""
    args = list(args)
    t0 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    first_s = time.perf_counter() - t0
    args[carry_index] = out[0] if chunk else out
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = exe(*args)
        args[carry_index] = out[0] if chunk else out
        if each is not None:
            each(out)
    jax.block_until_ready(out)
    return first_s, time.perf_counter() - t0, out


def bare_rollout(physics_steps: int, unroll: int = 1, step=mjx.step):
    """(model, data) -> data after `physics_steps` of vmap(step) as one lax.scan (the bare
    physics ceiling: the controls stay what `data` holds). step: mjx.step, or
    cpgjax.mjx_step.step (its solver loop at a fixed trip count)."""
    if physics_steps < 1 or unroll < 1:
        raise ValueError(f"physics_steps and unroll must be >= 1, got {physics_steps}, {unroll}")

    def rollout(model, data):
        return jax.lax.scan(
            lambda d, _: (jax.vmap(step, in_axes=(None, 0))(model, d), None),
            data,
            None,
            length=physics_steps,
            unroll=unroll,
        )[0]

    return rollout


def substeps(model) -> int:
    """Physics steps per 16 ms learning step of `model` (its opt.timestep)."""
    return int(round(robot.LEARN_DT / float(model.opt.timestep)))


def engine_chunk(model, n: int, steps: int, physics=None, like=None):
    """(executable, compile s, (model, P, S) placed for it) of the engine's chunk of `steps`
    learning steps (batch.compiled_chunk) on n fresh `lanes` on one device."""
    P, keys = lanes(n)
    S = batch.init_batch(model, P, keys, like=like)
    lay = batch.lane_layout(n, jax.devices()[:1])
    model_d, P_d = batch.place_model(lay, model), batch.place_lanes(lay, P)
    S = batch.place_lanes(lay, S, stopped_phantoms=True)
    exe, compile_s = batch.compiled_chunk(model_d, P_d, S, steps, lay.mesh, physics=physics)
    return exe, compile_s, (model_d, P_d, S)


def write_rows(path: Path | None, header: dict, rows: list) -> None:
    """{"header", "rows"} as JSON at `path` (None: nothing), rewritten after each batch."""
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"header": header, "rows": rows}, indent=1))


def bench_pipeline(model, n: int, steps: int, repeats: int, physics=None, like=None) -> dict:
    """One row of the full pipeline at n lanes; physics: the robot.Physics `model` was built with
    (None = nominal); like: robot.lane_data for the n lanes (Warp; None for JAX)."""
    exe, compile_s, (model_d, P_d, S) = engine_chunk(model, n, steps, physics, like)
    ended = []
    first_s, wall, (S, _) = time_calls(
        exe,
        (model_d, P_d, S),
        repeats,
        2,
        chunk=True,
        each=lambda out: ended.append(int(np.asarray(out[1].ended).sum())),
    )
    return {
        "batch": n,
        "learning_steps": steps * repeats,
        "pipeline_wall_s": wall,
        "pipeline_lane_steps_per_s": n * steps * repeats / wall,
        "pipeline_trials_per_s": sum(ended) / wall,
        "pipeline_compile_s": compile_s,
        "pipeline_first_call_s": compile_s + first_s,  # as before: both
        "pipeline_bytes": _memory(exe),
        "realtime_x_per_lane": steps * repeats * robot.LEARN_DT / wall,
        "_data": S.env.data,
    }


def bench_bare(model, data, n: int, steps: int, repeats: int, step=mjx.step) -> dict:
    """The bare physics ceiling at n lanes from `data` (the pipeline's final data), same steps;
    step: the physics step function (bare_rollout)."""
    exe, compile_s = compile_timed(bare_rollout(steps * substeps(model), step=step), model, data)
    _, wall, _ = time_calls(exe, (model, data), repeats, 1)
    return {
        "bare_lane_steps_per_s": n * steps * repeats / wall,
        "bare_compile_s": compile_s,
        "bare_bytes": _memory(exe),
    }


def device_header(model, impl: str, **extra) -> dict:
    """A benchmark's JSON header: the device, backend, jax, mujoco, host, commit, XLA_FLAGS, UTC
    date and MJX implementation, for Warp its version and graph mode (of `model`), then `extra`."""
    d = jax.devices()[0]
    h = {
        "device": getattr(d, "device_kind", str(d)),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "host": platform.node(),
        "commit": batch.source_commit(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "physics_impl": impl,
    }
    if impl == "warp":
        import mujoco.mjx.warp as mjxw

        h["warp"] = mjxw.warp.__version__
        h["warp_graph_mode"] = mjxw.types.GraphMode(int(model.opt._impl.graph_mode)).name
    return {**h, **extra}


def impl_model(ap, impl: str):
    """(robot.Physics, MjModel, mjx.Model) of MJX implementation `impl`, or ap.error where it
    cannot run here (e.g. warp-lang missing)."""
    try:
        physics = robot.physics(impl=impl)
    except ValueError as e:
        ap.error(str(e))
    mj, model = robot.load_model(physics=physics)
    return physics, mj, model


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="1,16,64", help="comma-separated lane counts")
    ap.add_argument("--steps", type=int, default=100, help="learning steps (16 ms) per timed call")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per batch size")
    ap.add_argument("--no-bare", action="store_true", help="skip the bare MJX ceiling")
    ap.add_argument(
        "--bare-step",
        choices=("pipeline", "mjx"),
        default="pipeline",
        help="the ceiling's physics step: the pipeline's own (robot.physics_step) or stock mjx.step",
    )
    ap.add_argument(
        "--impl",
        choices=robot.IMPLS,
        default="jax",
        help="MJX implementation of both (robot.Physics.impl; warp needs warp-lang)",
    )
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = ap.parse_args(argv)
    physics, mj, model = impl_model(ap, args.impl)
    bare_step = robot.physics_step(physics) if args.bare_step == "pipeline" else mjx.step
    header = device_header(
        model,
        args.impl,
        steps_per_call=args.steps,
        repeats=args.repeats,
        bare_step=f"{bare_step.__module__}.{bare_step.__name__}",
    )
    print(f"# {header}")
    print(
        "| lanes | pipeline lane-steps/s | bare lane-steps/s | pipeline / bare | trials/s | "
        "x real time per lane | compile s (pipeline, bare) | MiB per lane (pipeline) |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |", flush=True)
    rows = []
    for n in (int(x) for x in args.batches.split(",")):
        r = bench_pipeline(model, n, args.steps, args.repeats, physics, robot.lane_data(mj, physics, n))
        data = r.pop("_data")
        if not args.no_bare:
            r.update(bench_bare(model, data, n, args.steps, args.repeats, bare_step))
            r["ratio_pipeline_over_bare"] = r["pipeline_lane_steps_per_s"] / r["bare_lane_steps_per_s"]
        rows.append(r)
        mib = "—" if r["pipeline_bytes"] is None else f"{r['pipeline_bytes'] / n / 2**20:.3f}"
        print(
            f"| {n} | {r['pipeline_lane_steps_per_s']:,.0f} | "
            f"{r.get('bare_lane_steps_per_s', float('nan')):,.0f} | "
            f"{r.get('ratio_pipeline_over_bare', float('nan')):.2f} | {r['pipeline_trials_per_s']:.1f} | "
            f"{r['realtime_x_per_lane']:.2f} | {r['pipeline_compile_s']:.0f}, "
            f"{r.get('bare_compile_s', float('nan')):.0f} | {mib} |",
            flush=True,
        )
        write_rows(args.json, header, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
