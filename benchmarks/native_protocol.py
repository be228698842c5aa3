"""The native alternative doing a sweep's whole protocol (issue 6: "same work"): every lane of a
sweep file learns in native MuJoCo with the NumPy controller and learner until cpgjax/trial.py's
stop rule, and the wall time of the whole set is the number to put beside the GPU's.

    python benchmarks/native_protocol.py sweeps/table1_straight.toml --workers 16 \\
        --set trial.trials_after_success=20 --set trial.max_trials_without_success=250 --json out.json

Each lane is one `cpgjax.native.Lane` (the native kernel with its own lane's parameters from the
sweep: k_S, rates, ...), run from learner.init's weights with its generator seeded by the lane's
seed (`native.lane_rng`), to the first of (trial.py `advance`):
success_trial + trials_after_success trials, max_trials_without_success trials without success,
max_trials, or a non-finite learner update (diverged). Success: `success_trials` successive
fall-free trials (success_trial = trials completed then, as trial.py counts it). The lanes go to
W worker processes (spawn, one core each) in lane order as workers free up, so one worker may run
several short lanes while another runs a long one; wall_s runs from the pool's start (after the
policy files are written) to the last lane's end, and includes process start-up.

`--max-seconds`: a lane still running at that wall time stops where it is and is reported with
`cut` = true; a lane not yet started is reported with `started` = false (its trials 0).

`--out DIR` keeps what the lanes learned, and makes the run resumable by lane:
    DIR/native.json              the sweep file, its overrides and each lane's fingerprint (seed,
                                 parameters, model): a rerun into DIR must be the same sweep
                                 (not `cpgjax sweep`'s run.json: this directory has its own layout)
    DIR/invocations.json         every invocation's wall time, s
    DIR/init/laneNNNNN.npz       the lanes' starting policy files (what the workers read)
    DIR/lanes/laneNNNNN.json     a lane that stopped by rule: its row and one record per trial
                                 (cpgjax.batch.TRIAL_COLUMNS), written atomically as it ends
    DIR/policies/laneNNNNN.npz   its learned policy at the stop, a cpgjax-policy file
                                 (numpy_controller.run_policy, export.load_policy)
    DIR/sweep.toml, sweep.json, trials.csv, eval.csv, lanes.json   when every lane has stopped
                                 by rule: the files of cpgjax/batch.py's run directory that
                                 `cpgjax report DIR` reads (Table 1 and 2, Figs 9 and 15), the
                                 trials in (lane, trial) order; eval.csv holds batch's two phases
                                 (`evaluate_lane`: `[sweep] eval_trials` paired trials of the
                                 start-up controller and of the learned policy, no noise, the
                                 generator `native.lane_rng(seed, native.EVAL_STREAM)`)
    DIR/snapshots/lane_LLL/final.npz   each lane's final policy snapshot (batch.write_snapshot:
                                 the NGnet layout and Fig. 10's policy-mean grid)
    DIR/result.json              the summary (as --json)
    DIR/replay.csv               with `--replay`, once every lane has stopped: each learned policy
                                 run once without noise for the file's walk_time (20 s), the
                                 start-up walk the middle of [switch_min, switch_max]
                                 (numpy_controller.run_policy): REPLAY_COLUMNS
Running the same command again skips the lanes that have their file and reruns the others
(cut or never started) from the start. A lane's trials follow from its seed alone, so a resumed
run ends with the numbers an uninterrupted one gives (tests/test_native_protocol.py); wall_s is
the last invocation's, `wall_s_invocations` every invocation's into DIR (DIR/invocations.json),
and `lanes_resumed` says how many lanes came from files.

What it does not do: no policy snapshots during learning (only each lane's final one), no
checkpoint within a lane (a cut lane starts again), no run.json or progress.csv; randomness from
NumPy, not the JAX keys, so a lane's trials are statistically, not sample for sample, those of the
JAX engine. Sweeps it refuses (ValueError):
`[sweep] workers` > 1, a `[proxy]` section, an init_policy, and sensor delay or noise. The turning
walk (Table 2: the curved mapper, v_x_source = 1) runs.
"""
from __future__ import annotations

import argparse
import hashlib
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

from cpgjax import native  # noqa: E402
from cpgjax.native.lane import CTR_DIVERGED, CTR_FALLS, CTR_STEP, CTR_SUCCESS, CTR_TRIAL  # noqa: E402

CHUNK = 64  # learning steps between two looks at the wall-time cap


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
        paths.append(export.export_policy(out_dir / f"lane{ln.lane:05d}.npz",
                                          learner.init(p.net, p.trial.w_sigma0),
                                          p, meta, physics=sw.physics))
    return paths


def _fingerprint(policy_path: Path, seed: int) -> str:
    """What fixes a lane's trials: its seed, parameters, controller constants and model."""
    from cpgjax import export

    pf = export.read_policy_file(policy_path)
    m = pf.metadata
    key = {"seed": int(seed), "params": m["params"], "controller": m["controller"],
           "model": m["model"]["sha256"],
           "arrays": {k: np.asarray(v).tolist() for k, v in sorted(pf.arrays.items())}}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def _atomic_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _save_learned(pf, ln: native.Lane, out: Path, lane: int, success_trial: int) -> None:
    """The lane's learned weights as a cpgjax-policy file, with the starting file's parameters."""
    from cpgjax import export

    w_mu, w_c, w_sigma = ln.weights
    arrays = dict(pf.arrays, w_mu=w_mu, w_c=w_c, w_sigma=np.float32(w_sigma))
    meta = json.loads(json.dumps(pf.metadata))
    meta["created_utc"] = time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime())
    meta["policy"]["sigma"] = float(1.0 / (1.0 + np.exp(-w_sigma)))
    meta["source"] = {**meta["source"], "trial": int(ln.ctr[CTR_TRIAL]), "step": int(ln.ctr[CTR_STEP]),
                      "success_trial": success_trial, "learned_by": "native MuJoCo (cpgjax.native.Lane)"}
    export.write_policy_file(out / "policies" / f"lane{lane:05d}.npz", arrays, meta, pf.model_xml)


def evaluate_lane(pf, learned: tuple, lane: int, seed: int, eval_trials: int) -> list[tuple]:
    """cpgjax.batch's two evaluation phases for one lane, rows (phase, *TRIAL_COLUMNS): `reference`
    (the start-up controller alone) and `final` (the learned weights `learned` = (w_mu, w_c,
    w_sigma)), eval_trials trials each with learning and exploration noise off. Both phases draw
    from a generator seeded (seed, EVAL_STREAM): their first trials have the same switch time, and
    so do later ones while the two phases' trials end at the same steps (as in batch, whose draws
    are keyed by the lane's step)."""
    from cpgjax import export

    rows = []
    for phase, use_policy in (("reference", 0.0), ("final", 1.0)):
        meta = json.loads(json.dumps(pf.metadata))
        meta["params"]["trial"]["fields"].update(  # no learning, no noise, stop after eval_trials
            use_policy=use_policy, learn=0.0, noise_scale=0.0, max_trials=eval_trials,
            max_trials_without_success=eval_trials, trials_after_success=eval_trials)
        ln = native.Lane(native.Policy(export.PolicyFile(pf.path, pf.arrays, meta, pf.model_xml)), seed, lane,
                         stream=native.EVAL_STREAM)
        ln.set_weights(*learned)
        while not ln.stopped:
            rows += [(phase,) + r for r in ln.run(CHUNK).records]
    return rows


def run_lane(task: tuple) -> dict:
    """One lane to its stop rule (module docstring). task: (lane, policy path, seed, deadline, out,
    eval_trials), deadline a time.time() value or None, out the `--out` directory or None. With out,
    a lane that stops by rule writes there its row, its trial records, its evaluation rows
    (`evaluate_lane`, if eval_trials > 0) and its learned policy."""
    lane, path, seed, deadline, out, eval_trials = task
    from cpgjax import export

    if deadline is not None and time.time() >= deadline:
        return {"lane": lane, "started": False, "cut": True, "trials": 0, "success_trial": -1, "steps": 0,
                "falls": 0, "diverged": False, "seconds": 0.0}
    t0 = time.perf_counter()
    pf = export.read_policy_file(path)
    ln = native.Lane(native.Policy(pf), seed, lane)
    trials, cut = [], False
    while not ln.stopped:
        trials += ln.run(CHUNK).records
        if deadline is not None and not ln.stopped and time.time() >= deadline:
            cut = True
            break
    success_trial = int(ln.ctr[CTR_SUCCESS])
    row = {"lane": lane, "started": True, "cut": cut, "trials": int(ln.ctr[CTR_TRIAL]),
           "success_trial": success_trial, "steps": int(ln.ctr[CTR_STEP]), "falls": int(ln.ctr[CTR_FALLS]),
           "diverged": bool(ln.ctr[CTR_DIVERGED]), "seconds": time.perf_counter() - t0}
    if out is not None and not cut:
        out = Path(out)
        _save_learned(pf, ln, out, lane, success_trial)
        evals = evaluate_lane(pf, ln.weights, lane, seed, eval_trials) if eval_trials > 0 else []
        _atomic_text(out / "lanes" / f"lane{lane:05d}.json",
                     json.dumps({"row": row, "trials": trials, "eval": evals}))
    return row


REPLAY_COLUMNS = ("lane", "success_trial", "fell", "walk_time", "mean_speed", "distance")


def replay_lane(path: str) -> tuple:
    """One learned policy, deterministic, one trial (module docstring): (fell, walk_time s,
    mean_speed m/s, distance m)."""
    from cpgjax import numpy_controller as nc

    r = nc.run_policy(path)
    return bool(r.fell), float(r.walk_time), float(r.mean_speed), float(r.distance)


def replay(out: Path, workers: int) -> list[dict]:
    """Replay every learned policy of a finished --out directory; writes DIR/replay.csv."""
    res = json.loads((out / "result.json").read_text())
    paths = [str(out / "policies" / f"lane{r['lane']:05d}.npz") for r in res["lanes"]]
    with mp.get_context("spawn").Pool(min(workers, len(paths)), initializer=_init_worker) as pool:
        got = pool.map(replay_lane, paths)
    rows = [dict(zip(REPLAY_COLUMNS, (r["lane"], r["success_trial"]) + g)) for r, g in zip(res["lanes"], got)]
    lines = [",".join(REPLAY_COLUMNS)] + [",".join(str(int(v)) if isinstance(v, bool) else str(v)
                                                   for v in row.values())
                                          for row in rows]
    _atomic_text(out / "replay.csv", "\n".join(lines) + "\n")
    return rows


def _init_worker() -> None:
    for k in native_speed.BLAS_THREAD_VARS:
        os.environ.setdefault(k, "1")


def _prepare_out(sw, out: Path, overrides: list[str]) -> tuple[list[Path], dict[int, dict]]:
    """The --out directory's starting policies (written on first use, checked on a rerun) and the
    lanes already finished there: ({lane: its lane file's content}). ValueError if out holds
    another sweep's run."""
    with tempfile.TemporaryDirectory(prefix="native_protocol_") as tmp:
        fresh = write_lane_policies(sw, Path(tmp))
        prints = [_fingerprint(pth, ln.seed) for ln, pth in zip(sw.lanes, fresh)]
        meta_file = out / "native.json"
        if meta_file.exists():
            old = json.loads(meta_file.read_text())
            if old.get("fingerprints") != prints:
                bad = [i for i, (a, b) in enumerate(zip(old.get("fingerprints", []), prints)) if a != b]
                why = (f"{len(old.get('fingerprints', []))} lanes there, {len(prints)} here" if not bad
                       else f"lane {bad[0]} differs (seed, parameters or model)")
                raise ValueError(f"{out} holds a native run of another sweep ({old.get('sweep')}, "
                                 f"{old.get('overrides')}): {why}; use another --out")
        paths = []
        for ln, pth in zip(sw.lanes, fresh):
            dst = out / "init" / pth.name
            if not dst.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                tmp_dst = dst.with_name(dst.name + ".tmp")
                tmp_dst.write_bytes(pth.read_bytes())
                os.replace(tmp_dst, dst)
            paths.append(dst)
    if not meta_file.exists():
        lanes = [{"lane": ln.lane, "experiment": ln.experiment, "group": ln.group, "seed": ln.seed}
                 for ln in sw.lanes]
        _atomic_text(meta_file, json.dumps({"sweep": sw.path, "overrides": overrides, "fingerprints": prints,
                                           "lanes": lanes}, indent=1))
    return paths, _finished(sw, out)


def _finished(sw, out: Path) -> dict[int, dict]:
    """{lane: its lane file's content} for the lanes of `sw` that have stopped by rule in out."""
    done = {}
    for ln in sw.lanes:
        f = out / "lanes" / f"lane{ln.lane:05d}.json"
        if f.exists() and (out / "policies" / f.with_suffix(".npz").name).exists():
            d = json.loads(f.read_text())
            if "eval" in d:  # files of an earlier layout, without evaluation rows, run again
                done[ln.lane] = d
    return done


def _write_results(sw, out: Path, res: dict, done: dict[int, dict]) -> None:
    """The files `cpgjax report` reads (cpgjax/batch.py's layout): sweep.toml, sweep.json,
    trials.csv, eval.csv, lanes.json, snapshots/lane_LLL/final.npz; and result.json."""
    from cpgjax import batch, export, sweep as sweep_mod

    csv_text, TRIAL_COLUMNS = batch.csv_text, batch.TRIAL_COLUMNS
    lanes = sorted(done)
    _atomic_text(out / "sweep.toml", sw.source)
    _atomic_text(out / "sweep.json", json.dumps(sweep_mod.resolved(sw), indent=1, sort_keys=True))
    _atomic_text(out / "trials.csv", csv_text(TRIAL_COLUMNS, [r for ln in lanes for r in done[ln]["trials"]]))
    _atomic_text(out / "eval.csv", csv_text(("phase",) + TRIAL_COLUMNS,
                                            [r for ph in ("reference", "final") for ln in lanes
                                             for r in done[ln]["eval"] if r[0] == ph]))
    summary = []
    for ln in lanes:
        r, trials = done[ln]["row"], done[ln]["trials"]
        summary.append({"lane": ln, "trials": r["trials"],
                        "success_trial": r["success_trial"] if r["success_trial"] >= 0 else None,
                        "stopped": True, "falls": r["falls"], "nans": sum(bool(t[7]) for t in trials),
                        "diverged": r["diverged"], "steps": r["steps"]})
    _atomic_text(out / "lanes.json", json.dumps(summary, indent=1))
    for ln, p in zip(sw.lanes, sw.params):
        a = export.read_policy_file(out / "policies" / f"lane{ln.lane:05d}.npz").arrays
        batch.write_snapshot(out, p.net, ln.lane, done[ln.lane]["row"]["trials"], a["w_mu"], a["w_c"],
                             a["w_sigma"])
    _atomic_text(out / "result.json", json.dumps(res, indent=1))


def run(sw, workers: int, max_seconds: float | None = None, tmp_dir=None, out: Path | None = None,
        overrides: list[str] | None = None) -> dict:
    """Every lane of sweep `sw` to its stop rule on `workers` processes; {"header", "lanes",
    "experiments", "wall_s", "lanes_resumed"} (module docstring). out: the `--out` directory (resume
    by lane), overrides: the --set strings recorded there. ValueError on a refused sweep, workers < 1
    or an out directory of another sweep."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if (why := refusal(sw)):
        raise ValueError(f"{sw.path}: {why}")
    with tempfile.TemporaryDirectory(prefix="native_protocol_", dir=tmp_dir) as tmp:
        if out is None:
            paths, done = write_lane_policies(sw, Path(tmp)), {}
        else:
            paths, done = _prepare_out(sw, Path(out), list(overrides or []))
        t0, start = time.perf_counter(), time.time()
        deadline = None if max_seconds is None else start + max_seconds
        tasks = [(ln.lane, str(pth), ln.seed, deadline, None if out is None else str(out), sw.eval_trials)
                 for ln, pth in zip(sw.lanes, paths) if ln.lane not in done]
        rows = [dict(d["row"]) for d in done.values()]
        if tasks:
            with mp.get_context("spawn").Pool(min(workers, len(tasks)), initializer=_init_worker) as pool:
                rows += list(pool.imap_unordered(run_lane, tasks))
        rows.sort(key=lambda r: r["lane"])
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
    walls = [wall]
    if out is not None:  # every invocation's wall time, cut ones included
        log = Path(out) / "invocations.json"
        walls = (json.loads(log.read_text()) if log.exists() else []) + [wall]
        _atomic_text(log, json.dumps(walls))
    res = {"header": header, "wall_s": wall, "wall_s_invocations": walls, "lanes_resumed": len(done),
           "slowest_lane_steps": max(r["steps"] for r in rows),
           "lane_steps": sum(r["steps"] for r in rows), "experiments": experiments, "lanes": rows}
    if out is not None and not any(r["cut"] for r in rows):
        _write_results(sw, Path(out), res, _finished(sw, Path(out)))
    return res


def _commit() -> str:
    from cpgjax import batch
    return batch.source_commit()


def markdown(res: dict) -> str:
    """The per-experiment table of a `run` result."""
    lines = ["| experiment | lanes | successes | mean trials to success | diverged | cut |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for e in res["experiments"]:
        m = "—" if e["mean_trials_to_success"] is None else f"{e['mean_trials_to_success']:.1f}"
        lines.append(f"| {e['group']} | {e['lanes']} | {e['successes']} | {m} | {e['diverged']} |"
                     f" {e['cut']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from cpgjax import sweep

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep_file", type=Path)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a sweep value, as `cpgjax sweep --set` (repeatable)")
    ap.add_argument("--workers", type=int, default=os.cpu_count(),
                    help="worker processes (default: all cores)")
    ap.add_argument("--max-seconds", type=float, default=None, help="wall-time cap; running lanes stop there")
    ap.add_argument("--json", type=Path, default=None, help="write the result here (atomically)")
    ap.add_argument("--out", type=Path, default=None,
                    help="keep trial records and learned policies here; rerun to resume (module docstring)")
    ap.add_argument("--replay", action="store_true",
                    help="with --out: replay each learned policy once without noise (DIR/replay.csv)")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")  # the parent writes the policy files with JAX
    try:
        sw = sweep.load(args.sweep_file, sweep.parse_overrides(args.set))
        if args.replay and args.out is None:
            raise ValueError("--replay needs --out")
        res = run(sw, args.workers, args.max_seconds, out=args.out, overrides=args.set)
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    print(f"# {res['header']}")
    print(markdown(res))
    print(f"\nwall {res['wall_s']:.1f} s for {res['header']['lanes']} lanes on {args.workers} workers;"
          f" slowest lane {res['slowest_lane_steps']:,} learning steps, {res['lane_steps']:,} in all")
    if args.replay and not any(r["cut"] for r in res["lanes"]):
        rows = replay(args.out, args.workers)
        walks = sum(not r["fell"] for r in rows)
        won = [r for r in rows if r["success_trial"] >= 0]
        print(f"replay: {walks} of {len(rows)} learned policies walk without a fall"
              f" ({sum(not r['fell'] for r in won)} of the {len(won)} that succeeded);"
              f" {args.out / 'replay.csv'}")
    elif args.replay:
        print("replay: not run, some lanes were cut (rerun to finish them)")
    if args.json:
        _atomic_text(args.json, json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
