"""Learning steps per second of the MJX robot environment against batch size, beside the bare
MJX step of the same model (the ceiling).

One learning step is 16 ms of simulated time: `LEARN_DT / timestep` physics substeps, each with
the CPG, mapper, IK and PD targets (`robot.step`). The bare ceiling runs the same number of
`mjx.step` calls with constant controls. Both are jit(vmap(scan)) over the same lanes; times are
taken after a warm-up call (compile excluded and reported separately).

    python benchmarks/env_speed.py --batches 1,16,64 --steps 50 --out reports/env_speed_cpu.json
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from mujoco import mjx

from cpgjax import robot


def _lanes(tree, n: int):
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + jnp.shape(x)), tree)


def _time(fn, *args) -> tuple[float, float]:
    """(first-call seconds including compile, steady-state seconds of one call)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return first, time.perf_counter() - t0


def bench(batch: int, steps: int, model, params) -> dict:
    substeps = int(round(robot.LEARN_DT / float(model.opt.timestep)))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    lane_params = _lanes(params, batch)
    states = jax.jit(jax.vmap(robot.reset, in_axes=(None, 0, 0)))(model, lane_params, keys)

    @jax.jit
    def env_rollout(model, lane_params, states):
        def body(s, _):
            return jax.vmap(robot.step, in_axes=(None, 0, 0, None))(model, lane_params, s, 0.0), None

        return jax.lax.scan(body, states, None, length=steps)[0].data.qpos

    @jax.jit
    def bare_rollout(model, data):
        def body(d, _):
            return jax.vmap(mjx.step, in_axes=(None, 0))(model, d), None

        return jax.lax.scan(body, data, None, length=steps * substeps)[0].qpos

    env_first, env_t = _time(env_rollout, model, lane_params, states)
    bare_first, bare_t = _time(bare_rollout, model, states.data)
    return {
        "batch": batch,
        "learning_steps": steps,
        "substeps": substeps,
        "env_learning_steps_per_s": batch * steps / env_t,
        "bare_learning_steps_per_s": batch * steps / bare_t,
        "ratio_env_over_bare": bare_t / env_t,
        "env_compile_s": env_first - env_t,
        "bare_compile_s": bare_first - bare_t,
        "realtime_factor_per_lane": steps * robot.LEARN_DT / env_t,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="1,4,16,64")
    ap.add_argument("--steps", type=int, default=50, help="learning steps (16 ms each) per timed call")
    ap.add_argument("--out", type=Path, default=None, help="JSON file for the results")
    args = ap.parse_args()
    _, model = robot.load_model()
    params = robot.env_params()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = "unknown"
    header = {
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "host": platform.node(),
        "commit": commit,
    }
    rows = []
    print(f"# {header}")
    print("| batch | env steps/s | bare steps/s | env/bare | env compile s | realtime x per lane |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for b in (int(x) for x in args.batches.split(",")):
        r = bench(b, args.steps, model, params)
        rows.append(r)
        print(
            f"| {b} | {r['env_learning_steps_per_s']:.0f} | {r['bare_learning_steps_per_s']:.0f} | "
            f"{r['ratio_env_over_bare']:.2f} | {r['env_compile_s']:.1f} | {r['realtime_factor_per_lane']:.2f} |",
            flush=True,
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"header": header, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
