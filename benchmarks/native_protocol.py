"""The native alternative doing a sweep's whole protocol (issue 6: "same work"): every lane of a
sweep file learns in native MuJoCo with the NumPy controller and learner until cpgjax/trial.py's
stop rule, and the wall time of the whole set is the number to put beside the GPU's.

    python benchmarks/native_protocol.py sweeps/table1_straight.toml --workers 16 \\
        --set trial.trials_after_success=20 --set trial.max_trials_without_success=250 --json out.json

Each lane is one 1-lane `native_speed.LaneBatch` (the per-lane float controller, its own lane's
parameters from the sweep: k_S, rates, ...), run from learner.init's weights with NumPy's
generator seeded by the lane's seed, to the first of (trial.py `advance`):
success_trial + trials_after_success trials, max_trials_without_success trials without success,
max_trials, or a non-finite learner update (diverged). Success: `success_trials` successive
fall-free trials (success_trial = trials completed then, as trial.py counts it). The lanes go to
W worker processes (spawn, one core each) in lane order as workers free up, so one worker may run
several short lanes while another runs a long one; wall_s runs from the pool's start (after the
policy files are written) to the last lane's end, and includes process start-up.

`--max-seconds`: a lane still running at that wall time stops where it is and is reported with
`cut` = true; a lane not yet started is reported with `started` = false (its trials 0).

What it does not do (as native_speed.py, whose LaneBatch it runs): no snapshots, no per-trial
records, no evaluation trials; randomness from NumPy, not the JAX keys, so a lane's trials are
statistically, not sample for sample, those of the JAX engine. Sweeps it refuses (ValueError):
`[sweep] workers` > 1, a `[proxy]` section, an init_policy, and sensor delay or noise. The turning
walk (Table 2: the curved mapper, v_x_source = 1) runs.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))  # spawned workers import native_speed by name

import native_speed  # noqa: E402


def refusal(sw) -> str | None:
    """Why this sweep cannot run natively here, or None."""
    if sw.workers > 1:
        return f"[sweep] workers = {sw.workers}: teams sharing one learner are not implemented natively"
    if sw.proxy is not None:
        return "a [proxy] section: the hardware proxy is not implemented natively"
    for ln, p in zip(sw.lanes, sw.params):
        if ln.init is not None:
            return f"lane {ln.lane} ({ln.experiment}) starts from an init_policy: not implemented natively"
        if int(p.sensor.obs_delay) != 0 or float(p.sensor.obs_noise) != 0.0:
            return f"lane {ln.lane} ({ln.experiment}) has sensor delay or noise: not implemented natively"
    return None


def write_lane_policies(sw, out_dir: Path) -> list[Path]:
    """One cpgjax-policy file per lane (its LaneParams, learner.init's weights, the sweep's
    physics), in lane order. Imports JAX (the workers never do)."""
    from cpgjax import export, learner

    paths = []
    for ln, p in zip(sw.lanes, sw.params):
        meta = {"benchmark": "benchmarks/native_protocol.py", "sweep": sw.path, "lane": ln.lane}
        paths.append(export.export_policy(out_dir / f"lane{ln.lane:05d}.npz", learner.init(p.net, p.trial.w_sigma0),
                                          p, meta, physics=sw.physics))
    return paths


def run_lane(task: tuple) -> dict:
    """One lane to its stop rule (module docstring). task: (lane, policy path, seed, deadline),
    deadline a time.time() value or None."""
    lane, path, seed, deadline = task
    from cpgjax import numpy_controller as nc

    if deadline is not None and time.time() >= deadline:
        return {"lane": lane, "started": False, "cut": True, "trials": 0, "success_trial": -1, "steps": 0,
                "falls": 0, "diverged": False, "seconds": 0.0}
    t0 = time.perf_counter()
    b = native_speed.LaneBatch(nc.Policy.from_file(path), 1, np.random.default_rng(seed))
    tp = b.P.trial
    success_trial, cut = -1, False
    while True:
        if b.learning_step()[0]:
            trial = int(b.trial[0])
            if success_trial < 0 and int(b.streak[0]) >= tp.success_trials:
                success_trial = trial
            if (b.diverged[0] or trial >= tp.max_trials
                    or (success_trial >= 0 and trial >= success_trial + tp.trials_after_success)
                    or (success_trial < 0 and trial >= tp.max_trials_without_success)):
                break
        if deadline is not None and int(b.step[0]) % 64 == 0 and time.time() >= deadline:
            cut = True
            break
    return {"lane": lane, "started": True, "cut": cut, "trials": int(b.trial[0]), "success_trial": success_trial,
            "steps": int(b.step[0]), "falls": int(b.n_falls[0]), "diverged": bool(b.diverged[0]),
            "seconds": time.perf_counter() - t0}


def _init_worker() -> None:
    for k in native_speed.BLAS_THREAD_VARS:
        os.environ.setdefault(k, "1")


def run(sw, workers: int, max_seconds: float | None = None, tmp_dir=None) -> dict:
    """Every lane of sweep `sw` to its stop rule on `workers` processes; {"header", "lanes",
    "experiments", "wall_s"} (module docstring). ValueError on a refused sweep or workers < 1."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if (why := refusal(sw)):
        raise ValueError(f"{sw.path}: {why}")
    with tempfile.TemporaryDirectory(prefix="native_protocol_", dir=tmp_dir) as tmp:
        paths = write_lane_policies(sw, Path(tmp))
        t0, start = time.perf_counter(), time.time()
        deadline = None if max_seconds is None else start + max_seconds
        tasks = [(ln.lane, str(pth), ln.seed, deadline) for ln, pth in zip(sw.lanes, paths)]
        with mp.get_context("spawn").Pool(min(workers, len(tasks)), initializer=_init_worker) as pool:
            rows = sorted(pool.imap_unordered(run_lane, tasks), key=lambda r: r["lane"])
        wall = time.perf_counter() - t0
    for r, ln in zip(rows, sw.lanes):
        r["experiment"], r["group"], r["seed"] = ln.experiment, ln.group, ln.seed
    groups = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(r)
    experiments = []
    for name, rs in groups.items():
        won = [r["success_trial"] for r in rs if r["success_trial"] >= 0]
        experiments.append({"group": name, "lanes": len(rs), "successes": len(won),
                            "mean_trials_to_success": float(np.mean(won)) if won else None,
                            "diverged": sum(r["diverged"] for r in rs), "cut": sum(r["cut"] for r in rs)})
    header = {"sweep": sw.path, "lanes": len(rows), "workers": workers, "max_seconds": max_seconds,
              "host": platform.node(), "cpu_model": native_speed._cpu_model(), "cpu_count": os.cpu_count(),
              "commit": _commit(), "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime(start))}
    return {"header": header, "wall_s": wall, "slowest_lane_steps": max(r["steps"] for r in rows),
            "lane_steps": sum(r["steps"] for r in rows), "experiments": experiments, "lanes": rows}


def _commit() -> str:
    from cpgjax import batch
    return batch.source_commit()


def markdown(res: dict) -> str:
    """The per-experiment table of a `run` result."""
    lines = ["| experiment | lanes | successes | mean trials to success | diverged | cut |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for e in res["experiments"]:
        m = "—" if e["mean_trials_to_success"] is None else f"{e['mean_trials_to_success']:.1f}"
        lines.append(f"| {e['group']} | {e['lanes']} | {e['successes']} | {m} | {e['diverged']} | {e['cut']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from cpgjax import sweep

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep_file", type=Path)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a sweep value, as `cpgjax sweep --set` (repeatable)")
    ap.add_argument("--workers", type=int, default=os.cpu_count(), help="worker processes (default: all cores)")
    ap.add_argument("--max-seconds", type=float, default=None, help="wall-time cap; running lanes stop there")
    ap.add_argument("--json", type=Path, default=None, help="write the result here (atomically)")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")  # the parent writes the policy files with JAX
    try:
        sw = sweep.load(args.sweep_file, sweep.parse_overrides(args.set))
        res = run(sw, args.workers, args.max_seconds)
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    print(f"# {res['header']}")
    print(markdown(res))
    print(f"\nwall {res['wall_s']:.1f} s for {res['header']['lanes']} lanes on {args.workers} workers;"
          f" slowest lane {res['slowest_lane_steps']:,} learning steps, {res['lane_steps']:,} in all")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps(res, indent=1))
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
