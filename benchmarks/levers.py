"""Issue 6's levers, each measured side by side in one process against its own baseline.

    options  the bare MJX step (jit(scan(vmap(mjx.step)))) of model variants: the solver, its
             iterations and line-search iterations, the integrator, and, as an attribution (not a
             usable setting), contacts or all constraints switched off
    shape    the full pipeline chunk (the engine's `batch.compiled_chunk`) against program-shape
             variants of the same chunk: a plain jit(scan) without shard_map, scan unroll, the
             lane state donated to the call, and the physics timestep 8 ms (2 physics steps per
             16 ms learning step instead of 4)
    learn    a sweep run at another physics timestep (`--set sweep.physics_dt`, default 8 ms),
             for the learning outcome beside the nominal 4 ms run of the same sweep
    attrib   where a step goes: the bare physics (4 mjx.step), + the controller (robot.step: CPG,
             mapper, IK, reflexes, per-lane model), + the learner and trial protocol (the full
             pipeline), same lanes, same batch

XLA flags are per process: run a subcommand under another XLA_FLAGS and compare with a run under
the default flags (`benchmarks/gpu_levers.sh` does). What a timestep does to the robot's gait is
measured by `benchmarks/robot_behaviour.py options` (reports/robot.md).

Every variant is timed over `--repeats` calls of `--steps` learning steps (16 ms = 4 physics steps)
after a warm-up call that includes the compile (reported separately), on the lanes of
sweeps/table1_straight.toml repeated to the batch size (benchmarks/pipeline_speed.py `lanes`).
Rates are lane-steps/s (learning steps x lanes per second of wall time).

    python benchmarks/levers.py options --batches 1,4 --steps 5 --json /tmp/opt.json
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pipeline_speed  # noqa: E402  (benchmarks/ is not a package)

from cpgjax import batch, robot, trial  # noqa: E402

# name -> changes to the MjModel (attribute of m.opt -> value, or "disable" -> mjtDisableBit names)
OPTION_VARIANTS = {
    "base (Newton, 2 it, 5 ls)": {},
    "iterations 1": {"iterations": 1},
    "iterations 4": {"iterations": 4},
    "ls_iterations 2": {"ls_iterations": 2},
    "CG solver": {"solver": mujoco.mjtSolver.mjSOL_CG},
    "implicitfast": {"integrator": mujoco.mjtIntegrator.mjINT_IMPLICITFAST},
    "contacts off (attribution)": {"disable": ("mjDSBL_CONTACT",)},
    "constraints off (attribution)": {"disable": ("mjDSBL_CONSTRAINT",)},
}


def variant_model(mj: mujoco.MjModel, change: dict) -> mujoco.MjModel:
    """A copy of `mj` with the option changes of one OPTION_VARIANTS entry."""
    m = copy.deepcopy(mj)
    for k, v in change.items():
        if k == "disable":
            for bit in v:
                m.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, bit))
        else:
            setattr(m.opt, k, v)
    return m


def bare(model, qpos: jax.Array, steps: int, repeats: int) -> dict:
    """The bare physics ceiling: jit(scan(vmap(mjx.step))) over steps x N_SUBSTEPS physics steps,
    constant controls (the standing pose), from `qpos` (L, nq)."""
    n = qpos.shape[0]

    def make(q):
        d = mjx.make_data(model).replace(qpos=q, ctrl=q[7:])
        return mjx.forward(model, d)
    data = jax.jit(jax.vmap(make))(qpos)

    exe, compile_s = pipeline_speed.compile_timed(pipeline_speed.bare_rollout(steps * robot.N_SUBSTEPS), model, data)
    _, wall, d = pipeline_speed.time_calls(exe, (model, data), repeats, 1)
    finite = bool(np.all(np.isfinite(np.asarray(d.qpos))))
    return {"lane_steps_per_s": n * steps * repeats / wall, "compile_s": compile_s,
            "ms_per_physics_step": 1e3 * wall / (steps * repeats * robot.N_SUBSTEPS),
            "finite": finite, "pelvis_z_mean": float(np.mean(np.asarray(d.qpos)[:, 2]))}


def controller_only(model, P, S, steps: int, repeats: int) -> dict:
    """robot.step of every lane with a5 = 0: physics + CPG + mapper + IK + reflexes + the per-lane
    model, without the learner or the trial protocol (no resets: a fallen lane keeps stepping)."""
    n = S.stopped.shape[0]

    def rollout(model, env_p, env):
        def body(e, _):
            return jax.vmap(robot.step, in_axes=(None, 0, 0, None))(model, env_p, e, 0.0), None
        return jax.lax.scan(body, env, None, length=steps)[0]
    exe, compile_s = pipeline_speed.compile_timed(rollout, model, P.env, S.env)
    _, wall, _ = pipeline_speed.time_calls(exe, (model, P.env, S.env), repeats, 2)
    return {"lane_steps_per_s": n * steps * repeats / wall, "compile_s": compile_s}


def pipeline_variant(model, P, S, steps: int, repeats: int, variant: str, physics=robot.NOMINAL) -> dict:
    """The full pipeline's chunk in one of the program shapes: "engine" (batch.compiled_chunk:
    jit(shard_map(scan))), "jit(scan)", "unroll 2", "unroll 8" (scan unroll), "donate" (the
    engine's chunk with the lane state's buffers donated). physics: the robot.Physics `model` was
    built with."""
    n = S.stopped.shape[0]
    if variant == "engine":
        lay = batch.lane_layout(n, jax.devices()[:1])
        exe, compile_s = batch.compiled_chunk(model, P, S, steps, lay.mesh, physics=physics)
    else:
        unroll = {"jit(scan)": 1, "unroll 2": 2, "unroll 8": 8, "donate": 1}[variant]

        def chunk(model, P, S):
            return jax.lax.scan(lambda s, _: trial.step_batch(model, P, s, physics=physics), S, None,
                                length=steps, unroll=unroll)
        donate = (2,) if variant == "donate" else ()
        exe, compile_s = pipeline_speed.compile_timed(chunk, model, P, S, donate_argnums=donate)
    S = jax.tree.map(jnp.copy, S)  # a donated call consumes its input
    _, wall, (S2, rec) = pipeline_speed.time_calls(exe, (model, P, S), repeats, 2, chunk=True)
    return {"lane_steps_per_s": n * steps * repeats / wall, "compile_s": compile_s,
            "trials_ended": int(np.asarray(rec.ended).sum())}


def timestep_variant(P, keys, timestep: float, steps: int, repeats: int) -> dict:
    """The full pipeline (as "jit(scan)") at another physics timestep (robot.Physics, the CPG
    stays at 1 ms; what `[sweep] physics_dt` selects)."""
    ph = robot.physics(timestep)
    _, mv = robot.load_model(physics=ph)
    S = batch.init_batch(mv, P, keys)
    return {**pipeline_variant(mv, P, S, steps, repeats, "jit(scan)", ph),
            "physics_steps_per_learning_step": ph.n_substeps}


def learn_at_timestep(sweep_file: Path, out: Path, timestep: float, max_seconds: float | None):
    """Run a sweep at another physics timestep (`--set sweep.physics_dt`), to compare what the
    learner does with the nominal 4 ms run of the same sweep file (`cpgjax report` on both)."""
    from cpgjax import sweep
    return batch.run_sweep(sweep.load(sweep_file, {"sweep.physics_dt": timestep}), out,
                           max_seconds=max_seconds)


def _header(args) -> dict:
    d = jax.devices()[0]
    return {"device": getattr(d, "device_kind", str(d)), "backend": jax.default_backend(),
            "jax": jax.__version__, "mujoco": mujoco.__version__, "commit": batch.source_commit(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""), "part": args.part,
            "steps_per_call": args.steps, "repeats": args.repeats}


def run(args) -> list[dict]:
    mj, model = robot.load_model()
    rows = []
    for n in (int(x) for x in args.batches.split(",")):
        P, keys = pipeline_speed.lanes(n)
        S = batch.init_batch(model, P, keys)
        qpos = S.env.data.qpos
        if args.part == "options":
            names = args.variants.split(";") if args.variants else list(OPTION_VARIANTS)
            for name in names:
                mv = mjx.put_model(variant_model(mj, OPTION_VARIANTS[name]))
                rows.append({"batch": n, "variant": name, **bare(mv, qpos, args.steps, args.repeats)})
                _print(rows[-1])
        elif args.part == "shape":
            names = args.variants.split(";") if args.variants else ["engine", "jit(scan)", "unroll 2", "donate",
                                                                     "timestep 8 ms"]
            for name in names:
                if name == "timestep 8 ms":
                    r = timestep_variant(P, keys, 0.008, args.steps, args.repeats)
                else:
                    r = pipeline_variant(model, P, S, args.steps, args.repeats, name)
                rows.append({"batch": n, "variant": name, **r})
                _print(rows[-1])
        else:  # attrib
            for name, f in (("bare physics", lambda: bare(model, qpos, args.steps, args.repeats)),
                            ("+ controller (robot.step)",
                             lambda: controller_only(model, P, S, args.steps, args.repeats)),
                            ("+ learner and protocol (pipeline)",
                             lambda: pipeline_variant(model, P, S, args.steps, args.repeats, "engine"))):
                rows.append({"batch": n, "variant": name, **f()})
                _print(rows[-1])
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.json.with_suffix(".tmp")
            tmp.write_text(json.dumps({"header": _header(args), "rows": rows}, indent=1))
            tmp.replace(args.json)
    return rows


def _print(r: dict):
    extra = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()
             if k not in ("batch", "variant", "lane_steps_per_s", "compile_s")}
    print(f"| {r['batch']} | {r['variant']} | {r['lane_steps_per_s']:,.0f} | {r['compile_s']:.1f} | "
          f"{extra} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=["options", "shape", "attrib", "learn"])
    ap.add_argument("--batches", default="1,27", help="comma-separated lane counts")
    ap.add_argument("--steps", type=int, default=100, help="learning steps (16 ms) per timed call")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per variant")
    ap.add_argument("--variants", default="", help="';'-separated variant names (default: all of the part)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here (rewritten after each batch)")
    ap.add_argument("--sweep", type=Path, default=None, help="learn: the sweep file")
    ap.add_argument("--out", type=Path, default=None, help="learn: the run directory")
    ap.add_argument("--timestep", type=float, default=0.008, help="learn: physics timestep, s")
    ap.add_argument("--max-seconds", type=float, default=None, help="learn: wall-time cap")
    args = ap.parse_args(argv)
    if args.part == "learn":
        if args.sweep is None or args.out is None:
            ap.error("learn needs --sweep and --out")
        r = learn_at_timestep(args.sweep, args.out, args.timestep, args.max_seconds)
        print(f"{r.trials} trials, {r.steps} steps, {r.wall_s:.0f} s, complete {r.complete}")
        return 0
    print(f"# {_header(args)}")
    print("| lanes | variant | lane-steps/s | compile s | other |\n| ---: | --- | ---: | ---: | --- |", flush=True)
    run(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
