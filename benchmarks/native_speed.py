"""Timer of the native backend's per-lane kernel (cpgjax.native.Lane) against its own bare physics.

    python benchmarks/native_speed.py                        # one lane, this core
    python benchmarks/native_speed.py --workers 16 --lanes-per-worker 1,8 --steps 500 --json out.json
    python benchmarks/native_speed.py --lanes-per-worker 4 --team 1,4   # 4 lanes alone, then one team of 4

What is timed, per worker process (spawn; BLAS threads 1, so W workers use W cores): B lanes of the
benchmark's lane (`write_benchmark_policy`: the Table 1 sweep's lane, k_S = 1, rate_scale 0.1,
trial.py's protocol, the 15 x 15 NGnet), each `--warmup` untimed learning steps (default 100: past
the 1.3 s settle and ramp), then `--repeats` rounds of:

- kernel: `Lane.run(steps)` of every lane in turn: the full learning step (controller, learner,
  trial ends, success streak, resets), wall time / (B * steps) = us per lane-step; with `--team M`
  the B lanes form B / M teams sharing one learner (cpgjax.native.Team: lockstep steps, shared
  increments), `Team.run(steps)` of every team in turn;
- bare physics: the same lanes' n_substeps `mujoco.mj_step` calls per learning step (servo targets
  held), `steps` learning steps' worth each, on the same core in the same process, called from
  Python ("bare") and from a compiled loop (kernel.bare_steps, "bare_loop": no Python per call,
  as the kernel calls it); the lanes' state is saved before and restored after
  (`Lane.get_state` / `set_state`), so the kernel rounds continue where they left off.

Reported: the medians over the rounds of kernel us/step, bare and bare_loop us/step and the
ratios bare / kernel and bare_loop / kernel (the kernel's rate as a fraction of its own bare
physics' rate), per worker and the median over workers; lane_steps_per_s = W / (kernel seconds
per lane-step) (a worker steps its lanes in turn), realtime_x_per_lane = 0.016 s / (B * kernel
seconds per lane-step). The timed rounds start at a barrier all workers pass after loading and
warming up (process start, model load, numba's compile or cache load and warm-up excluded; the
first trial end of a process also loads a few compiled functions, a one-off that the median
over rounds leaves out).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import queue as queue_mod
import statistics
import sys
import tempfile
import time
import traceback
from pathlib import Path

import mujoco
import numpy as np

from cpgjax import native
from cpgjax.native import kernel as kn
from cpgjax.native.lane import CTR_STEP
from cpgjax.native.team import Team

LEARN_DT = 0.016  # s, one learning step (cpgjax.robot.LEARN_DT)
BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def write_benchmark_policy(path) -> Path:
    """Write the benchmark's lane parameters as a cpgjax-policy file and return its path: the
    Table 1 sweep's lane (robot.env_params(), rate_scale 0.1, k_S 1, trial.py's protocol, the
    15 x 15 NGnet) with learner.init's weights. Imports JAX (the workers never do)."""
    from cpgjax import export, learner, ngnet, reward, robot, startup, trial

    lp = trial.LaneParams(
        env=robot.env_params(),
        learner=learner.kimura_params(rate_scale=0.1),
        reward=reward.reward_params(k_S=1.0),
        startup=startup.startup_params(),
        trial=trial.trial_params(),
        net=ngnet.ngnet_grid(),
    )
    return export.export_policy(path, learner.init(lp.net), lp, {"benchmark": "benchmarks/native_speed.py"})


def bare_physics_seconds(lanes: list, steps: int, compiled_loop: bool = False) -> float:
    """Wall time of each lane's n_substeps mj_step calls per learning step for `steps` learning
    steps, servo targets held, called from Python or (compiled_loop) from kernel.bare_steps;
    every lane's state is restored afterwards."""
    saved = [ln.get_state() for ln in lanes]
    t0 = time.perf_counter()
    for ln in lanes:
        m, d, n = ln.env.model, ln.env.data, ln.env.n_substeps * steps
        if compiled_loop:
            kn.bare_steps(m._address, d._address, n)
        else:
            for _ in range(n):
                mujoco.mj_step(m, d)
    seconds = time.perf_counter() - t0
    for ln, s in zip(lanes, saved):
        ln.set_state(s)
    return seconds


def time_lanes(
    policy: native.Policy,
    n_lanes: int,
    steps: int,
    warmup: int,
    repeats: int,
    seed: int = 0,
    barrier=None,
    team: int = 1,
) -> dict:
    """The timing of one process (module docstring): {"kernel_us", "bare_us", "bare_loop_us",
    "ratio", "ratio_loop" (medians over the rounds, us per lane-step), "rounds": [(kernel_us,
    bare_us, bare_loop_us), ...], "kernel_seconds", "lane_steps", "trials_ended", "finite"}.
    team: lanes per team sharing one learner (1: every lane on its own; n_lanes a multiple)."""
    if team < 1 or n_lanes % team:
        raise ValueError(f"{n_lanes} lanes do not form teams of {team}")
    lanes = [native.Lane(policy, seed=seed + i, lane=i) for i in range(n_lanes)]
    units = lanes if team == 1 else [Team(lanes[i : i + team]) for i in range(0, n_lanes, team)]

    def run(unit, n):  # the trials ended
        return len(unit.run(n).records) if team == 1 else sum(len(r.records) for r in unit.run(n))

    for u in units:
        run(u, warmup)
    if barrier is not None:
        barrier.wait(timeout=600)
    rounds, kernel_s, ended = [], 0.0, 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for u in units:
            ended += run(u, steps)
        k = time.perf_counter() - t0
        kernel_s += k
        b = bare_physics_seconds(lanes, steps)
        bl = bare_physics_seconds(lanes, steps, compiled_loop=True)
        rounds.append(tuple(x / (n_lanes * steps) * 1e6 for x in (k, b, bl)))
    k_us, b_us, bl_us = (statistics.median(r[i] for r in rounds) for i in range(3))
    return {
        "kernel_us": k_us,
        "bare_us": b_us,
        "bare_loop_us": bl_us,
        "ratio": b_us / k_us,
        "ratio_loop": bl_us / k_us,
        "rounds": rounds,
        "kernel_seconds": kernel_s,
        "lane_steps": [int(ln.ctr[CTR_STEP]) for ln in lanes],
        "trials_ended": ended,
        "finite": all(np.isfinite(ln.lw).all() and np.isfinite(ln.env.data.qpos).all() for ln in lanes),
    }


def _worker(
    rank: int,
    policy_path: str,
    n_lanes: int,
    steps: int,
    warmup: int,
    repeats: int,
    seed: int,
    barrier,
    out,
    team: int = 1,
) -> None:
    try:
        res = time_lanes(
            native.Policy.load(policy_path),
            n_lanes,
            steps,
            warmup,
            repeats,
            seed=seed + 1000 * rank,
            barrier=barrier,
            team=team,
        )
        out.put({"rank": rank, **res})
    except BaseException:
        barrier.abort()
        out.put({"rank": rank, "error": traceback.format_exc()})


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_config(
    policy_path,
    workers: int,
    lanes_per_worker: int,
    steps: int,
    warmup: int = 20,
    repeats: int = 3,
    seed: int = 0,
    timeout_s: float = 1800.0,
    team: int = 1,
) -> dict:
    """Time W = `workers` processes of B = `lanes_per_worker` lanes, in teams of `team`
    (module docstring); one row."""
    if workers < 1 or lanes_per_worker < 1 or steps < 1 or warmup < 0 or repeats < 1:
        raise ValueError(
            f"need workers, lanes_per_worker, steps, repeats >= 1 and warmup >= 0, got"
            f" {workers}, {lanes_per_worker}, {steps}, {repeats}, {warmup}"
        )
    if team < 1 or lanes_per_worker % team:
        raise ValueError(f"--lanes-per-worker {lanes_per_worker} does not form teams of {team}")
    here = str(Path(__file__).resolve().parent)  # spawned workers import this module by name
    if here not in sys.path:
        sys.path.insert(0, here)
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(workers), ctx.Queue()
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARS}
    for k in BLAS_THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        procs = [
            ctx.Process(
                target=_worker,
                args=(r, str(policy_path), lanes_per_worker, steps, warmup, repeats, seed, barrier, out, team),
                daemon=True,
            )
            for r in range(workers)
        ]
        for p in procs:
            p.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    results, errors = [], []
    try:
        while len(results) + len(errors) < workers:
            try:
                res = out.get(timeout=timeout_s)
            except queue_mod.Empty:
                errors.append(f"no result within {timeout_s} s")
                break
            (errors if "error" in res else results).append(res.get("error", res))
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
    if errors:
        raise RuntimeError("native_speed worker failed:\n" + "\n".join(map(str, errors)))
    lanes = workers * lanes_per_worker
    per_lane_s = statistics.median(r["kernel_us"] for r in results) * 1e-6
    return {
        "workers": workers,
        "lanes_per_worker": lanes_per_worker,
        "team": team,
        "lanes": lanes,
        "steps": steps,
        "warmup": warmup,
        "repeats": repeats,
        "kernel_us_per_lane_step": per_lane_s * 1e6,
        "bare_us_per_lane_step": statistics.median(r["bare_us"] for r in results),
        "bare_loop_us_per_lane_step": statistics.median(r["bare_loop_us"] for r in results),
        "ratio": statistics.median(r["ratio"] for r in results),
        "ratio_loop": statistics.median(r["ratio_loop"] for r in results),
        "per_worker": [
            {k: r[k] for k in ("rank", "kernel_us", "bare_us", "bare_loop_us", "ratio", "ratio_loop", "rounds")}
            for r in results
        ],
        "lane_steps_per_s": workers / per_lane_s,  # a worker steps its lanes in turn
        "realtime_x_per_lane": LEARN_DT / (per_lane_s * lanes_per_worker),
        "lane_steps_min": min(min(r["lane_steps"]) for r in results),
        "lane_steps_max": max(max(r["lane_steps"]) for r in results),
        "trials_ended": sum(r["trials_ended"] for r in results),
        "finite": all(r["finite"] for r in results),
        "compiled": native.COMPILED,
        "host": platform.node(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def markdown_table(rows: list[dict]) -> str:
    """The result rows as a markdown table."""
    lines = [
        "| workers | lanes/worker | team | steps x repeats | kernel us/lane-step | bare physics us/lane-step"
        " (Python, compiled loop) | ratio (Python, loop) | lane-steps/s |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['workers']} | {r['lanes_per_worker']} | {r.get('team', 1)} |"
            f" {r['steps']} x {r['repeats']} |"
            f" {r['kernel_us_per_lane_step']:.1f} | {r['bare_us_per_lane_step']:.1f},"
            f" {r['bare_loop_us_per_lane_step']:.1f} | {r['ratio']:.2f}, {r['ratio_loop']:.2f} |"
            f" {r['lane_steps_per_s']:,.0f} |"
        )
    return "\n".join(lines)


def _ints(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1, got {text!r}")
    return vals


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=_ints, default=[1], help="comma-separated worker-process counts")
    ap.add_argument("--lanes-per-worker", type=_ints, default=[1], help="comma-separated lanes per worker")
    ap.add_argument("--steps", type=int, default=300, help="timed learning steps (16 ms each) per lane per round")
    ap.add_argument("--repeats", type=int, default=5, help="timed rounds (kernel, then bare physics)")
    ap.add_argument(
        "--warmup",
        type=int,
        default=100,
        help="untimed learning steps before the timed ones (100: past the 1.3 s settle and ramp)",
    )
    ap.add_argument(
        "--team",
        type=_ints,
        default=[1],
        help="comma-separated lanes per team sharing one learner (each divides --lanes-per-worker)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="write the result rows here")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")  # the parent writes the policy file with JAX, on the CPU
    rows = []
    with tempfile.TemporaryDirectory(prefix="native_speed_") as tmp:
        policy_path = write_benchmark_policy(Path(tmp) / "policy.npz")
        for w in args.workers:
            for b in args.lanes_per_worker:
                for m in args.team:
                    try:
                        row = run_config(policy_path, w, b, args.steps, args.warmup, args.repeats, args.seed, team=m)
                    except ValueError as e:
                        ap.error(str(e))
                    rows.append(row)
                    print(
                        f"workers {w} lanes/worker {b} team {m}: kernel {row['kernel_us_per_lane_step']:.1f}"
                        f" us/lane-step, bare physics {row['bare_us_per_lane_step']:.1f} us"
                        f" ({row['bare_loop_us_per_lane_step']:.1f} us in a compiled loop), ratio"
                        f" {row['ratio']:.2f} ({row['ratio_loop']:.2f})",
                        flush=True,
                    )
    print(
        f"\nhost {rows[0]['host']} ({rows[0]['cpu_model']}), os.cpu_count() = {rows[0]['cpu_count']},"
        f" mujoco {rows[0]['mujoco']}, numpy {rows[0]['numpy']}, compiled kernel {rows[0]['compiled']}\n"
    )
    print(markdown_table(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
