"""MJX's JAX implementation against its Warp implementation (MuJoCo Warp through MJX's FFI glue),
side by side on the same device, for mjcf/qrio_like.xml: the bare physics step, and how far the two
drift apart from the same state.

Speed: for each batch size B and each implementation, jit(scan over `--steps` learning steps x
N_SUBSTEPS = 4 physics steps of vmap(mjx.step)) from B copies of the standing state of
`robot.reset` (pelvis upright, soles on the floor, leg servo targets = the standing pose, held
constant), each lane's 12 leg joints perturbed by `--qpos-noise` rad x N(0, 1) so that the lanes
differ. The compile (lower + compile, s) and the first call (s; for Warp it includes loading or
building Warp's kernels, which happens at the first execution) are reported separately; the
timed part is `--repeats` further calls, each starting where the previous one ended. Reported:

- lane-steps/s: learning steps (16 ms) of all lanes per wall second, B x steps x repeats / wall
- physics steps/s: the same in physics steps (4 ms), 4 x lane-steps/s
- ms per physics step: wall time of one batched physics step (all B lanes), ms
- warp / jax: ratio of the lane-steps/s at the same batch (> 1: Warp is faster)
- XLA bytes: XLA's own account of the compiled program (`memory_analysis()`); Warp's internal
  allocations made outside XLA are not in it.

Warp specifics (mujoco/mjx/_src/io.py, mujoco/mjx/warp/ffi.py, forward.py; MJX uses its vendored
copy `mujoco.mjx.third_party.mujoco_warp`, not the separately installed `mujoco_warp` package):
- the model is `mjx.put_model(m, impl="warp", graph_mode=...)`; the data is
  `mjx.make_data(MjModel, impl="warp", naconmax=...)` for ONE world, batched by vmap. `mjx.step`
  is a custom_vmap: under vmap the B lanes become Warp's nworld = B in one kernel launch.
- contacts are one pool shared by all lanes (`_impl.contact__*`, leading dim naconmax, with
  `contact__worldid`), not per lane; naconmax is sized here as N_CONTACTS x B (8 sphere-plane
  contacts per lane at most). Constraint rows are per lane (`_impl.efc__*`, (B, njmax)).
- graph_mode (`--graph-mode`, warp.JaxCallableGraphMode): NONE (no CUDA graph), JAX (XLA captures
  the Warp call into its own command buffer), WARP (Warp captures a CUDA graph per buffer-address
  set and replays it), WARP_STAGED / WARP_STAGED_EX (Warp graph with staging copies inside /
  outside the graph). Left out, MJX's default: WARP on a GPU, JAX on the CPU.
  `--xla-gpu-graph-min-size 1` passes XLA's xla_gpu_graph_min_graph_size as MJX's own
  mujoco/mjx/warp/testspeed.py does (GPU only).
- the model's 2 Newton iterations always hit the limit, and Warp would printf a warning per lane
  per physics step; warn_overflow is set to 0 and the overflow bits (OR over lanes, at the end of
  the timed calls) are reported instead; ITERATIONS (and LS_ITERATIONS) are expected.

Agreement (`--agree-lanes`, `--agree-steps`): both implementations from the same perturbed standing
states for that many physics steps; per step and lane: qpos, the normal force of each sole (sum of
its four spheres' pyramidal constraint forces, N) and the number of penetrating contacts (dist < 0).
Both sides read the forces with cpgjax.robot's `_foot_forces` (for Warp from the shared contact
pool and the lane's constraint rows, `robot._foot_forces_warp`).

The training pipeline itself runs on Warp through `robot.Physics.impl` (cpgjax/robot.py
"Implementation"); this script times the bare step only (benchmarks/pipeline_speed.py --impl
times the pipeline).

    python benchmarks/warp_speed.py --batches 1,4 --steps 5 --json /tmp/warp_speed_cpu.json
    PYTHONPATH=/tmp/site:$PWD python benchmarks/warp_speed.py --json $OUT/warp_speed_gpu.json
"""

from __future__ import annotations

import argparse
import importlib.metadata as metadata
import json
import platform
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
import mujoco.mjx.warp as mjxw

from cpgjax import batch, robot

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pipeline_speed

IMPLS = ("jax", "warp")
GRAPH_MODES = ("NONE", "JAX", "WARP", "WARP_STAGED", "WARP_STAGED_EX")
EXPECTED_OVERFLOWS = ("ITERATIONS", "LS_ITERATIONS")  # the model's 2 Newton / 5 line-search iterations


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def warp_unavailable(backend: str | None = None) -> str | None:
    """Why impl='warp' cannot run on the JAX `backend` (default: jax's), or None when it can."""
    backend = backend or jax.default_backend()
    if not mjxw.WARP_INSTALLED:
        return "warp is not importable (MJX: mujoco.mjx.warp.WARP_INSTALLED is False)"
    if mjxw.mujoco_warp is None:
        return "MJX's vendored mujoco.mjx.third_party.mujoco_warp failed to import"
    wp = mjxw.warp
    wp.init()
    if backend == "cpu" and not wp.is_cpu_available():
        return "Warp has no CPU device (warp/bin/warp-clang.so missing), needed on a CPU JAX backend"
    if backend == "gpu" and not wp.is_cuda_available():
        return "Warp sees no CUDA device (driver not found by Warp) while JAX runs on the GPU"
    if backend not in ("cpu", "gpu"):
        return f"MJX-Warp runs on CUDA GPUs or the CPU, not on JAX backend {backend!r}"
    return None


def environment() -> dict:
    """Versions and devices of the JAX and Warp stacks."""
    d = jax.devices()[0]
    env = {
        "device": getattr(d, "device_kind", str(d)),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "jaxlib": _version("jaxlib"),
        "mujoco": mujoco.__version__,
        "mujoco_mjx": _version("mujoco-mjx"),
        "warp": None,
        "warp_devices": None,
        "mujoco_warp_used": "mujoco.mjx.third_party.mujoco_warp (vendored in mujoco-mjx)",
        "mujoco_warp_standalone": _version("mujoco_warp"),
        "host": platform.node(),
        "commit": batch.source_commit(),
    }
    if mjxw.WARP_INSTALLED:
        mjxw.warp.init()
        env["warp"] = mjxw.warp.__version__
        env["warp_devices"] = [str(x) for x in mjxw.warp.get_devices()]
    return env


def physics_model(mj_model: mujoco.MjModel, impl: str, graph_mode: str | None = None) -> mjx.Model:
    """mjx.Model of `impl`; for Warp with `graph_mode` (None: MJX's default) and warnings off."""
    if impl == "jax":
        return mjx.put_model(mj_model, impl="jax")
    if impl != "warp":
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    if graph_mode is not None and graph_mode not in GRAPH_MODES:
        raise ValueError(f"graph_mode must be one of {GRAPH_MODES} or None, got {graph_mode!r}")
    gm = None if graph_mode is None else getattr(mjxw.types.GraphMode, graph_mode)
    model = mjx.put_model(mj_model, impl="warp", graph_mode=gm)
    return model.tree_replace({"opt._impl.warn_overflow": 0})


def graph_mode_name(model: mjx.Model) -> str | None:
    """The CUDA graph mode a Warp model runs with (None for the JAX implementation)."""
    if model.impl != mjx.Impl.WARP:
        return None
    return mjxw.types.GraphMode(int(model.opt._impl.graph_mode)).name


@jax.jit
def _reset_pose(model: mjx.Model, params: robot.EnvParams, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    data = robot.reset(model, params, key).data  # jit: XLA drops the unused mjx.forward
    return data.qpos, data.ctrl


def standing_pose(mj_model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(qpos (nq,), ctrl (nu,)): robot.reset's standing state and its servo targets."""
    qpos, ctrl = _reset_pose(mjx.put_model(mj_model), robot.env_params(), jax.random.PRNGKey(0))
    return np.asarray(qpos), np.asarray(ctrl)


def initial_data(mj_model: mujoco.MjModel, model: mjx.Model, n: int, qpos_noise: float, seed: int = 0) -> mjx.Data:
    """n lanes (leading axis) of the standing state, leg joints perturbed by qpos_noise * N(0, 1) rad.

    The perturbation depends only on (n, qpos_noise, seed), so both implementations start from the
    same states. Warp data gets a contact pool of N_CONTACTS * n (all lanes share it).
    """
    if n < 1:
        raise ValueError(f"batch size must be >= 1, got {n}")
    if qpos_noise < 0:
        raise ValueError(f"qpos_noise must be >= 0, got {qpos_noise}")
    qpos, ctrl = standing_pose(mj_model)
    noise = qpos_noise * jax.random.normal(jax.random.PRNGKey(seed), (n, robot.LEG_QPOS.stop - robot.LEG_QPOS.start))
    q = jnp.tile(jnp.asarray(qpos, jnp.float32), (n, 1)).at[:, robot.LEG_QPOS].add(noise)
    if model.impl == mjx.Impl.WARP:
        d0 = mjx.make_data(mj_model, impl="warp", naconmax=robot.N_CONTACTS * n)
    else:
        d0 = mjx.make_data(model)
    ctrl = jnp.asarray(ctrl, jnp.float32)
    return jax.vmap(lambda qi: d0.replace(qpos=qi, ctrl=ctrl))(q)


def _step_batch(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    return jax.vmap(mjx.step, in_axes=(None, 0))(model, data)


def overflow_names(data: mjx.Data) -> list[str] | None:
    """Names of the Warp overflow bits set in any lane (None for the JAX implementation)."""
    if data.impl != mjx.Impl.WARP:
        return None
    bits = int(np.bitwise_or.reduce(np.asarray(data._impl.overflow).ravel()))
    return [f.name for f in mjxw.mjwp_types.OverflowType if f.name != "ALL" and f.value and bits & f.value]


def bench(
    mj_model: mujoco.MjModel,
    model: mjx.Model,
    n: int,
    steps: int,
    repeats: int,
    qpos_noise: float = 0.01,
    unroll: int = 1,
    compiler_options: dict | None = None,
) -> dict:
    """One timing row: `repeats` calls of `steps` learning steps of n lanes (see the module doc)."""
    if steps < 1 or repeats < 1:
        raise ValueError(f"steps and repeats must be >= 1, got {steps}, {repeats}")
    impl = "warp" if model.impl == mjx.Impl.WARP else "jax"
    physics = steps * robot.N_SUBSTEPS
    data = initial_data(mj_model, model, n, qpos_noise)
    exe, compile_s = pipeline_speed.compile_timed(
        pipeline_speed.bare_rollout(physics, unroll), model, data, compiler_options=compiler_options
    )
    first_s, wall, d = pipeline_speed.time_calls(exe, (model, data), repeats, 1)
    lane_steps = n * steps * repeats / wall
    return {
        "impl": impl,
        "batch": n,
        "graph_mode": graph_mode_name(model),
        "learning_steps": steps * repeats,
        "physics_steps": physics * repeats,
        "wall_s": wall,
        "lane_steps_per_s": lane_steps,
        "physics_steps_per_s": robot.N_SUBSTEPS * lane_steps,
        "ms_per_physics_step": 1e3 * wall / (physics * repeats),
        "compile_s": compile_s,
        "first_call_s": first_s,
        "xla_bytes": pipeline_speed._memory(exe),
        "finite": bool(np.all(np.isfinite(np.asarray(d.qpos)))),
        "overflow": overflow_names(d),
        **({"naconmax": int(d._impl.naconmax), "njmax": int(d._impl.njmax)} if impl == "warp" else {}),
    }


def warp_contact_counts(data: mjx.Data) -> jax.Array:
    """(B,) penetrating contacts (dist < 0) per lane of batched Warp data."""
    impl = data._impl
    n = data.qpos.shape[0]
    live = (jnp.arange(impl.contact__dist.shape[0]) < impl.nacon[0]) & (impl.contact__dist < 0)
    return jnp.sum((impl.contact__worldid[None] == jnp.arange(n)[:, None]) & live[None], -1)


def foot_forces(model: mjx.Model, data: mjx.Data) -> jax.Array:
    """(B, 2) sole normal forces, N, of batched data of either implementation."""
    return jax.vmap(robot._foot_forces, in_axes=(None, 0))(model, data)


def contact_counts(model: mjx.Model, data: mjx.Data) -> jax.Array:
    """(B,) penetrating contacts per lane of batched data of either implementation."""
    if model.impl == mjx.Impl.WARP:
        return warp_contact_counts(data)
    return jnp.sum(data._impl.contact.dist < 0, -1)


def trajectory(
    mj_model: mujoco.MjModel, model: mjx.Model, n: int, physics_steps: int, qpos_noise: float = 0.01
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos (T, n, nq), f_z (T, n, 2) N, penetrating contacts (T, n)) after each of T physics steps."""

    def body(d, _):
        d = _step_batch(model, d)
        return d, (d.qpos, foot_forces(model, d), contact_counts(model, d))

    run = jax.jit(lambda m, d: jax.lax.scan(body, d, None, length=physics_steps)[1])
    return tuple(np.asarray(x) for x in run(model, initial_data(mj_model, model, n, qpos_noise)))


def agreement(mj_model: mujoco.MjModel, models: dict, n: int, physics_steps: int, qpos_noise: float = 0.01) -> dict:
    """JAX against Warp from the same n states over `physics_steps` (see the module doc)."""
    if physics_steps < 1:
        raise ValueError(f"physics_steps must be >= 1, got {physics_steps}")
    (qj, fj, cj), (qw, fw, cw) = (trajectory(mj_model, models[i], n, physics_steps, qpos_noise) for i in IMPLS)
    dq = np.abs(qj - qw)
    return {
        "lanes": n,
        "physics_steps": physics_steps,
        "graph_mode": graph_mode_name(models["warp"]),
        "qpos_max_abs_diff_step1": float(dq[0].max()),
        "qpos_max_abs_diff_final": float(dq[-1].max()),
        "pelvis_pos_max_abs_diff_final_m": float(dq[-1][:, :3].max()),
        "leg_max_abs_diff_final_rad": float(dq[-1][:, robot.LEG_QPOS].max()),
        "f_z_max_abs_diff_final_N": float(np.abs(fj[-1] - fw[-1]).max()),
        "f_z_total_mean_N": {"jax": float(fj.sum(-1).mean()), "warp": float(fw.sum(-1).mean())},
        "f_z_final_N": {"jax": fj[-1].tolist(), "warp": fw[-1].tolist()},
        "contacts_final": {"jax": cj[-1].tolist(), "warp": cw[-1].tolist()},
        "contact_count_mismatch_fraction": float(np.mean(cj != cw)),
        "finite": bool(np.isfinite(qj).all() and np.isfinite(qw).all()),
    }


def _fmt(r: dict | None, key: str, spec: str) -> str:
    return "—" if r is None or key not in r else format(r[key], spec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="1,27,1024,16384", help="comma-separated lane counts")
    ap.add_argument("--steps", type=int, default=200, help="learning steps (x4 physics steps) per timed call")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per batch size and impl")
    ap.add_argument("--impls", default="jax,warp", help="comma-separated subset of jax,warp")
    ap.add_argument(
        "--graph-mode",
        choices=GRAPH_MODES,
        default=None,
        help="Warp CUDA graph mode (default: MJX's, WARP on GPU, JAX on CPU)",
    )
    ap.add_argument(
        "--xla-gpu-graph-min-size",
        type=int,
        default=None,
        help="XLA's xla_gpu_graph_min_graph_size for both impls (GPU only; MJX's testspeed uses 1)",
    )
    ap.add_argument("--unroll", type=int, default=1, help="lax.scan unroll of the physics steps")
    ap.add_argument("--qpos-noise", type=float, default=0.01, help="std of the per-lane leg-joint perturbation, rad")
    ap.add_argument(
        "--agree-lanes",
        type=int,
        default=4,
        help="lanes of the agreement check (0: skip it; runs only with both impls)",
    )
    ap.add_argument("--agree-steps", type=int, default=100, help="physics steps of the agreement check")
    ap.add_argument("--json", type=Path, default=None, help="write header, rows and agreement here")
    args = ap.parse_args(argv)
    impls = tuple(s.strip() for s in args.impls.split(",") if s.strip())
    if not impls or any(i not in IMPLS for i in impls):
        ap.error(f"--impls must be a subset of {','.join(IMPLS)}, got {args.impls!r}")
    try:
        batches = [int(x) for x in args.batches.split(",")]
    except ValueError:
        ap.error(f"--batches must be comma-separated integers, got {args.batches!r}")
    if any(b < 1 for b in batches):
        ap.error(f"--batches must be >= 1, got {args.batches!r}")
    if "warp" in impls and (why := warp_unavailable()):
        ap.error(f"impl 'warp' cannot run here: {why}; pass --impls jax")
    if args.xla_gpu_graph_min_size is not None and jax.default_backend() != "gpu":
        ap.error("--xla-gpu-graph-min-size applies to a GPU backend only")
    options = (
        None if args.xla_gpu_graph_min_size is None else {"xla_gpu_graph_min_graph_size": args.xla_gpu_graph_min_size}
    )

    mj_model, _ = robot.load_model()
    models = {i: physics_model(mj_model, i, args.graph_mode) for i in impls}
    header = {
        **environment(),
        "impls": list(impls),
        "graph_mode": graph_mode_name(models["warp"]) if "warp" in models else None,
        "xla_gpu_graph_min_graph_size": args.xla_gpu_graph_min_size,
        "steps_per_call": args.steps,
        "physics_steps_per_call": args.steps * robot.N_SUBSTEPS,
        "repeats": args.repeats,
        "unroll": args.unroll,
        "qpos_noise": args.qpos_noise,
    }
    print(f"# {header}")
    out = {"header": header, "rows": [], "agreement": None}

    def write():
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=1))

    print(
        "| lanes | jax lane-steps/s | warp lane-steps/s | warp / jax | jax physics steps/s | "
        "warp physics steps/s | ms per physics step (jax, warp) | compile s (jax, warp) | "
        "first call s (jax, warp) | warp overflow |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |", flush=True)
    for n in batches:
        got = {}
        for impl in impls:
            try:
                got[impl] = bench(
                    mj_model, models[impl], n, args.steps, args.repeats, args.qpos_noise, args.unroll, options
                )
            except Exception as e:  # record and go on: one failing size must not lose the others
                got[impl] = None
                out["rows"].append({"impl": impl, "batch": n, "error": f"{type(e).__name__}: {e}"[:2000]})
                print(f"# {impl} at batch {n} failed: {type(e).__name__}: {str(e)[:500]}", flush=True)
        j, w = got.get("jax"), got.get("warp")
        if j and w:
            w["ratio_warp_over_jax"] = w["lane_steps_per_s"] / j["lane_steps_per_s"]
        out["rows"].extend(r for r in (j, w) if r)
        over = "—" if not w else (",".join(w["overflow"]) or "none")
        print(
            f"| {n} | {_fmt(j, 'lane_steps_per_s', ',.0f')} | {_fmt(w, 'lane_steps_per_s', ',.0f')} | "
            f"{_fmt(w, 'ratio_warp_over_jax', '.2f')} | {_fmt(j, 'physics_steps_per_s', ',.0f')} | "
            f"{_fmt(w, 'physics_steps_per_s', ',.0f')} | {_fmt(j, 'ms_per_physics_step', '.3f')}, "
            f"{_fmt(w, 'ms_per_physics_step', '.3f')} | {_fmt(j, 'compile_s', '.1f')}, "
            f"{_fmt(w, 'compile_s', '.1f')} | {_fmt(j, 'first_call_s', '.1f')}, "
            f"{_fmt(w, 'first_call_s', '.1f')} | {over} |",
            flush=True,
        )
        write()

    if args.agree_lanes > 0 and set(impls) == set(IMPLS):
        a = agreement(mj_model, models, args.agree_lanes, args.agree_steps, args.qpos_noise)
        out["agreement"] = a
        print(
            f"\nAgreement, {a['lanes']} lanes after {a['physics_steps']} physics steps "
            f"(graph mode {a['graph_mode']}):\n"
        )
        print(
            "| max abs qpos diff, step 1 | final | pelvis pos final, m | legs final, rad | "
            "f_z final diff, N | mean total f_z (jax, warp), N | contacts final (jax; warp) | "
            "contact-count mismatch |"
        )
        print("| ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |")
        print(
            f"| {a['qpos_max_abs_diff_step1']:.2e} | {a['qpos_max_abs_diff_final']:.2e} | "
            f"{a['pelvis_pos_max_abs_diff_final_m']:.2e} | {a['leg_max_abs_diff_final_rad']:.2e} | "
            f"{a['f_z_max_abs_diff_final_N']:.2e} | {a['f_z_total_mean_N']['jax']:.2f}, "
            f"{a['f_z_total_mean_N']['warp']:.2f} | {a['contacts_final']['jax']}; {a['contacts_final']['warp']} | "
            f"{a['contact_count_mismatch_fraction']:.3f} |",
            flush=True,
        )
        write()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
