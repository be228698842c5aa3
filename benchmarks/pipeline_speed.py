"""Learning steps per second of the FULL pipeline (robot, learner, trial protocol, records) against
batch size, beside the bare MJX step of the same model at the same batch (the ceiling), with the
compile time and the device memory per lane (issue 6).

The full pipeline is the sweep engine's own chunk program (`cpgjax.batch.compiled_chunk`:
jit(shard_map(scan of trial.step_batch))), on lanes of sweeps/table1_straight.toml repeated
cyclically to the batch size (lane i: the parameters of Table 1 lane i mod 27, key PRNGKey(i)).
The bare ceiling runs `mjx.step` under jit(scan(vmap)) for the same number of physics steps with
constant controls, from the same initial states. Each is timed over `--repeats` calls of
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
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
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


def bench_pipeline(model, n: int, steps: int, repeats: int, physics=None, like=None) -> dict:
    """One row of the full pipeline at n lanes; physics: the robot.Physics `model` was built with
    (None = nominal); like: robot.lane_data for the n lanes (Warp; None for JAX)."""
    P, keys = lanes(n)
    S = batch.init_batch(model, P, keys, like=like)
    lay = batch.lane_layout(n, jax.devices()[:1])
    model_d, P_d = batch.place_model(lay, model), batch.place_lanes(lay, P)
    S = batch.place_lanes(lay, S, stopped_phantoms=True)
    t0 = time.perf_counter()
    exe, compile_s = batch.compiled_chunk(model_d, P_d, S, steps, lay.mesh, physics=physics)
    S, rec = exe(model_d, P_d, S)
    jax.block_until_ready(S)
    first_s = time.perf_counter() - t0
    trials = 0
    t0 = time.perf_counter()
    for _ in range(repeats):
        S, rec = exe(model_d, P_d, S)
        trials += int(np.asarray(rec.ended).sum())
    jax.block_until_ready(S)
    wall = time.perf_counter() - t0
    return {"batch": n, "learning_steps": steps * repeats, "pipeline_wall_s": wall,
            "pipeline_lane_steps_per_s": n * steps * repeats / wall,
            "pipeline_trials_per_s": trials / wall,
            "pipeline_compile_s": compile_s, "pipeline_first_call_s": first_s,
            "pipeline_bytes": _memory(exe), "realtime_x_per_lane": steps * repeats * robot.LEARN_DT / wall,
            "_data": S.env.data}


def bench_bare(model, data, n: int, steps: int, repeats: int) -> dict:
    substeps = int(round(robot.LEARN_DT / float(model.opt.timestep)))

    def rollout(model, data):
        def body(d, _):
            return jax.vmap(mjx.step, in_axes=(None, 0))(model, d), None
        return jax.lax.scan(body, data, None, length=steps * substeps)[0]

    t0 = time.perf_counter()
    exe = jax.jit(rollout).lower(model, data).compile()
    compile_s = time.perf_counter() - t0
    d = jax.block_until_ready(exe(model, data))
    t0 = time.perf_counter()
    for _ in range(repeats):
        d = exe(model, d)
    jax.block_until_ready(d)
    wall = time.perf_counter() - t0
    return {"bare_lane_steps_per_s": n * steps * repeats / wall, "bare_compile_s": compile_s,
            "bare_bytes": _memory(exe)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="1,16,64", help="comma-separated lane counts")
    ap.add_argument("--steps", type=int, default=100, help="learning steps (16 ms) per timed call")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per batch size")
    ap.add_argument("--no-bare", action="store_true", help="skip the bare MJX ceiling")
    ap.add_argument("--impl", choices=robot.IMPLS, default="jax",
                    help="MJX implementation of both (robot.Physics.impl; warp needs warp-lang)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = ap.parse_args(argv)
    try:
        physics = robot.physics(impl=args.impl)
    except ValueError as e:
        ap.error(str(e))
    mj, model = robot.load_model(physics=physics)
    d = jax.devices()[0]
    header = {"device": getattr(d, "device_kind", str(d)), "backend": jax.default_backend(),
              "jax": jax.__version__, "host": platform.node(), "commit": batch.source_commit(),
              "steps_per_call": args.steps, "repeats": args.repeats, "physics_impl": args.impl}
    if args.impl == "warp":
        import mujoco.mjx.warp as mjxw
        header["warp"] = mjxw.warp.__version__
        header["warp_graph_mode"] = mjxw.types.GraphMode(int(model.opt._impl.graph_mode)).name
    print(f"# {header}")
    print("| lanes | pipeline lane-steps/s | bare lane-steps/s | pipeline / bare | trials/s | "
          "x real time per lane | compile s (pipeline, bare) | MiB per lane (pipeline) |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |", flush=True)
    rows = []
    for n in (int(x) for x in args.batches.split(",")):
        r = bench_pipeline(model, n, args.steps, args.repeats, physics, robot.lane_data(mj, physics, n))
        data = r.pop("_data")
        if not args.no_bare:
            r.update(bench_bare(model, data, n, args.steps, args.repeats))
            r["ratio_pipeline_over_bare"] = r["pipeline_lane_steps_per_s"] / r["bare_lane_steps_per_s"]
        rows.append(r)
        mib = "—" if r["pipeline_bytes"] is None else f"{r['pipeline_bytes'] / n / 2**20:.3f}"
        print(f"| {n} | {r['pipeline_lane_steps_per_s']:,.0f} | "
              f"{r.get('bare_lane_steps_per_s', float('nan')):,.0f} | "
              f"{r.get('ratio_pipeline_over_bare', float('nan')):.2f} | {r['pipeline_trials_per_s']:.1f} | "
              f"{r['realtime_x_per_lane']:.2f} | {r['pipeline_compile_s']:.0f}, "
              f"{r.get('bare_compile_s', float('nan')):.0f} | {mib} |", flush=True)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({"header": header, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
