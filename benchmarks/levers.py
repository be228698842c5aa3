"""The speed levers, each measured side by side in one process against its own baseline
(results: reports/performance.md, "Other levers").

    options  the bare MJX step (jit(scan(vmap(mjx.step)))) of model variants: the solver, its
             iterations and line-search iterations, the integrator, and, as an attribution (not a
             usable setting), contacts, friction losses, joint limits or all constraints switched
             off (each row gives `nefc`, the constraint rows per lane); and the base model stepped
             by cpgjax.mjx_step ("base, fixed solver loop": the solver's loop at a fixed trip count)
    shape    the full pipeline chunk (the engine's `batch.compiled_chunk`) against program-shape
             variants of the same chunk: a plain jit(scan) without shard_map, scan unroll, the
             lane state donated to the call, and the physics timestep 8 ms (2 physics steps per
             16 ms learning step instead of 4); and (the branch-free reset lever, not in the
             default list) "reset under lax.cond", the step up to commit d800692, and "standing
             every step", the reset's mjx.forward on every step; and (the solver-loop lever)
             "solver while loop" / "solver fixed loop", the engine's chunk with
             robot.Physics.solver_loop set. Time them with --steps 200: the warm-up
             call then covers the settle and start-up phase, and the timed calls the first trial ends
    learn    a sweep run at another physics timestep (`--set sweep.physics_dt`, default 8 ms),
             for the learning outcome beside the nominal 4 ms run of the same sweep
    attrib   where a step goes: the bare physics (4 steps of robot.physics_step, the pipeline's
             own), + the controller (robot.step: CPG, mapper, IK, reflexes, per-lane model), + the
             learner and trial protocol (the full pipeline), same lanes, same batch; each row also
             gives its part's increment over the previous row in us per lane-step
             (`us_over_previous`; the bare physics row: its own time), so that the increments add
             up to the pipeline's time per lane-step

`--impl warp` runs attrib and shape on MJX's Warp implementation (robot.Physics.impl; needs
warp-lang), as benchmarks/pipeline_speed.py does: the lanes start from `robot.lane_data` (one
contact pool for the batch), the bare physics steps the batch's initial data (robot.reset's, on
either implementation), and every row of a part runs on Warp. options (model variants built with
mjx.make_data inside jit, which Warp cannot allocate) and learn (its sweep file's
`[sweep] physics_impl` decides) refuse it.

XLA flags are per process: run a subcommand under another XLA_FLAGS and compare with a run under
the default flags (`benchmarks/gpu_levers.sh` does). What a timestep does to the robot's gait is
measured by `benchmarks/robot_behaviour.py options` (reports/robot.md).

Every variant is timed over `--repeats` calls of `--steps` learning steps (16 ms = 4 physics steps)
after a warm-up call that includes the compile (reported separately), on the lanes of
sweeps/table1_straight.toml repeated to the batch size (benchmarks/pipeline_speed.py `lanes`).
Rates are lane-steps/s (learning steps x lanes per second of wall time); `us_per_lane_step` is
its inverse in microseconds (one learning step of one lane, 4 physics steps).

    python benchmarks/levers.py options --batches 1,4 --steps 5 --json /tmp/opt.json
    python benchmarks/levers.py attrib --impl warp --batches 27,720,16384 --json $OUT/attrib_warp.json
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pipeline_speed

from cpgjax import batch, robot, trial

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
    # the constraint rows other than the 32 of the 8 sole contacts: 12 gear-head friction losses
    # and 12 joint-range limits (mjcf/qrio_like.xml), each a share of the solver's work and launches
    "frictionloss off (attribution)": {"disable": ("mjDSBL_FRICTIONLOSS",)},
    "joint limits off (attribution)": {"disable": ("mjDSBL_LIMIT",)},
    # not a model change: the base model stepped by cpgjax.mjx_step (solver loop of fixed trips)
    "base, fixed solver loop": {"solver_loop": "fixed"},
}


def variant_model(mj: mujoco.MjModel, change: dict) -> mujoco.MjModel:
    """A copy of `mj` with the option changes of one OPTION_VARIANTS entry."""
    m = copy.deepcopy(mj)
    for k, v in change.items():
        if k == "solver_loop":
            continue  # chooses the step function (`bare`), not the model
        if k == "disable":
            for bit in v:
                m.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, bit))
        else:
            setattr(m.opt, k, v)
    return m


def standing_data(model, qpos: jax.Array):
    """Data of the JAX `model` for each lane's standing pose `qpos` (L, nq), controls = the legs'
    pose, after mjx.forward (allocated inside jit: JAX only)."""

    def make(q):
        d = mjx.make_data(model).replace(qpos=q, ctrl=q[7:])
        return mjx.forward(model, d)

    return jax.jit(jax.vmap(make))(qpos)


def bare(model, data, steps: int, repeats: int, step=mjx.step) -> dict:
    """The bare physics ceiling: jit(scan(vmap(step))) over steps learning steps of the model's
    physics steps (4 at 4 ms), constant controls, from `data` (L lanes; for Warp, Data of a batch
    of L lanes: robot.lane_data's pool). step: mjx.step or cpgjax.mjx_step.step."""
    n = data.qpos.shape[0]
    n_sub = pipeline_speed.substeps(model)
    exe, compile_s = pipeline_speed.compile_timed(pipeline_speed.bare_rollout(steps * n_sub, step=step), model, data)
    _, wall, d = pipeline_speed.time_calls(exe, (model, data), repeats, 1)
    finite = bool(np.all(np.isfinite(np.asarray(d.qpos))))
    return {
        "lane_steps_per_s": n * steps * repeats / wall,
        "compile_s": compile_s,
        "ms_per_physics_step": 1e3 * wall / (steps * repeats * n_sub),
        "finite": finite,
        "pelvis_z_mean": float(np.mean(np.asarray(d.qpos)[:, 2])),
    }


def controller_only(model, P, S, steps: int, repeats: int, physics=robot.NOMINAL) -> dict:
    """robot.step of every lane with a5 = 0: physics + CPG + mapper + IK + reflexes + the per-lane
    model, without the learner or the trial protocol (no resets: a fallen lane keeps stepping).
    physics: the robot.Physics `model` was built with."""
    n = S.stopped.shape[0]

    def rollout(model, env_p, env):
        def body(e, _):
            return jax.vmap(lambda p, x: robot.step(model, p, x, 0.0, physics))(env_p, e), None

        return jax.lax.scan(body, env, None, length=steps)[0]

    exe, compile_s = pipeline_speed.compile_timed(rollout, model, P.env, S.env)
    _, wall, _ = pipeline_speed.time_calls(exe, (model, P.env, S.env), repeats, 2)
    return {"lane_steps_per_s": n * steps * repeats / wall, "compile_s": compile_s}


def cond_reset_step(model, P, S, physics=robot.NOMINAL):
    """trial.step_batch as it was up to commit d800692, for the "reset under lax.cond"
    variant: the reset (robot.reset, with its mjx.forward) of every lane under a batch-level
    `lax.cond` on any trial end, where the engine now selects a standing start computed once per
    chunk. workers = 1."""
    new, rec, k_reset = jax.vmap(partial(trial.advance, physics=physics), in_axes=(None, 0, 0))(model, P, S)
    need = rec.ended & ~S.stopped

    def reset(n):
        fresh = jax.vmap(lambda p, e, k: robot.reset(model, p.env, k, e.data))(P, n.env, k_reset)
        return n._replace(env=robot.select(need, fresh, n.env))

    new = jax.lax.cond(jnp.any(need), reset, lambda n: n, new)
    return robot.select(S.stopped, S, new), rec._replace(ended=need)


def pipeline_variant(model, P, S, steps: int, repeats: int, variant: str, physics=robot.NOMINAL) -> dict:
    """The full pipeline's chunk in one of the program shapes: "engine" (batch.compiled_chunk:
    jit(shard_map(scan))), "jit(scan)", "unroll 2", "unroll 8" (scan unroll), "donate" (the
    engine's chunk with the lane state's buffers donated), "reset under lax.cond" (the step up to
    commit d800692, `cond_reset_step`), "standing every step" (the standing start recomputed on every
    step: what the lax.cond step costs where some trial ends on every step). physics: the
    robot.Physics `model` was built with."""
    n = S.stopped.shape[0]
    if variant in SOLVER_VARIANTS:
        variant, physics = "engine", physics._replace(solver_loop=SOLVER_VARIANTS[variant])
    if variant == "engine":
        lay = batch.lane_layout(n, jax.devices()[:1])
        exe, compile_s = batch.compiled_chunk(model, P, S, steps, lay.mesh, physics=physics)
    else:
        unroll = {
            "jit(scan)": 1,
            "unroll 2": 2,
            "unroll 8": 8,
            "donate": 1,
            "reset under lax.cond": 1,
            "standing every step": 1,
        }[variant]

        def chunk(model, P, S):
            if variant == "reset under lax.cond":
                step = partial(cond_reset_step, model, P, physics=physics)
            else:
                standing = None if variant == "standing every step" else trial.standing_batch(model, P, S)
                step = partial(trial.step_batch, model, P, physics=physics, standing=standing)
            return jax.lax.scan(lambda s, _: step(s), S, None, length=steps, unroll=unroll)

        donate = (2,) if variant == "donate" else ()
        exe, compile_s = pipeline_speed.compile_timed(chunk, model, P, S, donate_argnums=donate)
    S = jax.tree.map(jnp.copy, S)  # a donated call consumes its input
    _, wall, (S2, rec) = pipeline_speed.time_calls(exe, (model, P, S), repeats, 2, chunk=True)
    return {
        "lane_steps_per_s": n * steps * repeats / wall,
        "compile_s": compile_s,
        "trials_ended": int(np.asarray(rec.ended).sum()),
    }


def timestep_variant(P, keys, timestep: float, steps: int, repeats: int, impl: str = "jax") -> dict:
    """The full pipeline (as "jit(scan)") at another physics timestep (robot.Physics, the CPG
    stays at 1 ms; what `[sweep] physics_dt` selects), on MJX implementation `impl`."""
    ph = robot.physics(timestep, impl=impl)
    mj, mv = robot.load_model(physics=ph)
    S = batch.init_batch(mv, P, keys, like=robot.lane_data(mj, ph, int(keys.shape[0])))
    return {
        **pipeline_variant(mv, P, S, steps, repeats, "jit(scan)", ph),
        "physics_steps_per_learning_step": ph.n_substeps,
    }


def learn_at_timestep(sweep_file: Path, out: Path, timestep: float, max_seconds: float | None):
    """Run a sweep at another physics timestep (`--set sweep.physics_dt`), to compare what the
    learner does with the nominal 4 ms run of the same sweep file (`cpgjax report` on both)."""
    from cpgjax import sweep

    return batch.run_sweep(sweep.load(sweep_file, {"sweep.physics_dt": timestep}), out, max_seconds=max_seconds)


SHAPE_VARIANTS = ("engine", "jit(scan)", "unroll 2", "donate", "timestep 8 ms")  # the shape part's default
RESET_VARIANTS = ("engine", "reset under lax.cond", "standing every step")  # the branch-free reset lever
# the solver-loop lever: the engine's chunk with robot.Physics.solver_loop set
SOLVER_VARIANTS = {"solver while loop": "while", "solver fixed loop": "fixed"}
# attrib's rows: bare physics, robot.step (controller_only), the engine's chunk (pipeline_variant "engine")
ATTRIB_PARTS = ("bare physics", "+ controller (robot.step)", "+ learner and protocol (pipeline)")


def impl_refusal(args) -> str | None:
    """Why `args.part` cannot run on `args.impl`; None if it can (attrib and shape run on both)."""
    if args.impl == "warp" and args.part == "options":
        return (
            "options builds its model variants' Data with mjx.make_data inside jit, which MJX's Warp "
            "implementation cannot allocate: run options with --impl jax"
        )
    if args.impl == "warp" and args.part == "learn":
        return 'learn runs on its sweep file\'s own [sweep] physics_impl: set physics_impl = "warp" there'
    return None


def _header(args, model) -> dict:
    return pipeline_speed.device_header(
        model, args.impl, part=args.part, steps_per_call=args.steps, repeats=args.repeats
    )


def run(args) -> list[dict]:
    """The rows of `args.part` for each of `args.batches` on `args.impl`, printed as a table as
    they come (`args.json` rewritten after each batch). ValueError where the part cannot run on
    the implementation (impl_refusal)."""
    if why := impl_refusal(args):
        raise ValueError(why)
    physics = robot.physics(impl=args.impl)
    mj, model = robot.load_model(physics=physics)
    header = _header(args, model)
    print(f"# {header}")
    print(
        "| lanes | variant | lane-steps/s | us per lane-step (over previous) | compile s | other |\n"
        "| ---: | --- | ---: | ---: | ---: | --- |",
        flush=True,
    )
    if args.part == "options":
        names = args.variants.split(";") if args.variants else list(OPTION_VARIANTS)
    elif args.part == "shape":
        names = args.variants.split(";") if args.variants else list(SHAPE_VARIANTS)
    else:
        names = list(ATTRIB_PARTS)
    rows = []
    for n in (int(x) for x in args.batches.split(",")):
        P, keys = pipeline_speed.lanes(n)
        S = batch.init_batch(model, P, keys, like=robot.lane_data(mj, physics, n))
        prev_us = 0.0
        for name in names:
            if args.part == "options":
                mv = mjx.put_model(variant_model(mj, OPTION_VARIANTS[name]))
                step = robot.physics_step(
                    physics._replace(  # stock mjx.step unless the variant says "fixed"
                        solver_loop=OPTION_VARIANTS[name].get("solver_loop", "while")
                    )
                )
                d0 = standing_data(mv, S.env.data.qpos)
                r = bare(mv, d0, args.steps, args.repeats, step)
                r["nefc"] = int(d0._impl.efc_J.shape[-2])  # constraint rows per lane (JAX's DataJAX)
            elif name == "timestep 8 ms":
                r = timestep_variant(P, keys, 0.008, args.steps, args.repeats, args.impl)
            elif name == ATTRIB_PARTS[0]:
                r = bare(model, S.env.data, args.steps, args.repeats, robot.physics_step(physics))
            elif name == ATTRIB_PARTS[1]:
                r = controller_only(model, P, S, args.steps, args.repeats, physics)
            else:  # a shape variant or the pipeline of attrib
                r = pipeline_variant(
                    model, P, S, args.steps, args.repeats, "engine" if name == ATTRIB_PARTS[2] else name, physics
                )
            r = {"batch": n, "variant": name, **r, "us_per_lane_step": 1e6 / r["lane_steps_per_s"]}
            if args.part == "attrib":
                r["us_over_previous"], prev_us = r["us_per_lane_step"] - prev_us, r["us_per_lane_step"]
            rows.append(r)
            _print(r)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.json.with_suffix(".tmp")
            tmp.write_text(json.dumps({"header": header, "rows": rows}, indent=1))
            tmp.replace(args.json)
    return rows


def _print(r: dict):
    extra = {
        k: (round(v, 4) if isinstance(v, float) else v)
        for k, v in r.items()
        if k not in ("batch", "variant", "lane_steps_per_s", "compile_s", "us_per_lane_step", "us_over_previous")
    }
    over = f" ({r['us_over_previous']:+,.1f})" if "us_over_previous" in r else ""
    print(
        f"| {r['batch']} | {r['variant']} | {r['lane_steps_per_s']:,.0f} | {r['us_per_lane_step']:,.1f}{over} | "
        f"{r['compile_s']:.1f} | {extra} |",
        flush=True,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=["options", "shape", "attrib", "learn"])
    ap.add_argument("--batches", default="1,27", help="comma-separated lane counts")
    ap.add_argument("--steps", type=int, default=100, help="learning steps (16 ms) per timed call")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per variant")
    ap.add_argument("--variants", default="", help="';'-separated variant names (default: all of the part)")
    ap.add_argument(
        "--impl",
        choices=robot.IMPLS,
        default="jax",
        help="MJX implementation of attrib and shape (robot.Physics.impl; warp needs warp-lang)",
    )
    ap.add_argument("--json", type=Path, default=None, help="write the rows here (rewritten after each batch)")
    ap.add_argument("--sweep", type=Path, default=None, help="learn: the sweep file")
    ap.add_argument("--out", type=Path, default=None, help="learn: the run directory")
    ap.add_argument("--timestep", type=float, default=0.008, help="learn: physics timestep, s")
    ap.add_argument("--max-seconds", type=float, default=None, help="learn: wall-time cap")
    args = ap.parse_args(argv)
    if why := impl_refusal(args):
        ap.error(f"{args.part} on --impl {args.impl}: {why}")
    try:
        robot.physics(impl=args.impl)
    except ValueError as e:
        ap.error(str(e))
    if args.part == "learn":
        if args.sweep is None or args.out is None:
            ap.error("learn needs --sweep and --out")
        r = learn_at_timestep(args.sweep, args.out, args.timestep, args.max_seconds)
        print(f"{r.trials} trials, {r.steps} steps, {r.wall_s:.0f} s, complete {r.complete}")
        return 0
    run(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
