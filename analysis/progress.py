"""Where a sweep's wall time went, from its progress.csv (one row per chunk; columns
cpgjax.batch.PROGRESS_COLUMNS) and run.json. Imports nothing from the engine.

The wall clock of a run directory is the sum over its invocations (a resumed invocation re-runs
the chunks after the last checkpoint, which counts: it is wall time spent). "Protocol time" is the
first time at which every lane that succeeded in the run had met its stop rule (success +
`trials_after_success` trials); lanes that never succeeded may still be running then.

`stop_bounds` / `bounds_markdown` estimate how many learning steps a protocol with other stop
rules (e.g. the Table 1 protocol's 20 confirming trials on a run made with 50) would have needed,
from a run's logged trials; a lane not yet at a rule gets a range up to its longest possible end:

    python -m analysis.progress RUN_DIR --after 20 --give-up 250 --where learner.rate_scale=0.1 \
        --rate 151414 --rate 228969     (lane-steps/s of the batch, to turn steps into wall time)
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from analysis import table1


def read(run_dir) -> list[dict]:
    """progress.csv rows with `wall_total_s`: seconds since the directory's first invocation began
    (earlier invocations' last wall_s added)."""
    rows = table1._read_csv(Path(run_dir) / "progress.csv")
    base, last, inv = 0.0, 0.0, None
    for r in rows:
        for k in ("invocation", "chunk", "step", "running", "succeeded", "succeeded_stopped", "trials"):
            r[k] = int(r[k])
        if r["invocation"] != inv:
            base, inv = base + last, r["invocation"]
        last = r["wall_s"]
        r["wall_total_s"] = base + r["wall_s"]
    return rows


def milestones(rows: list[dict], n_lanes: int) -> dict:
    """wall_total_s when: the first lane succeeded; every lane that has succeeded by the last row
    had stopped (the protocol time: success + trials_after_success for all of them; lanes with no
    success may still run); all lanes had stopped. None where not reached."""
    first = next((r for r in rows if r["succeeded"] > 0), None)
    end = rows[-1] if rows else None
    proto = None
    if end and end["succeeded"] > 0 and end["succeeded_stopped"] == end["succeeded"]:
        r = next(r for r in rows if r["succeeded_stopped"] == end["succeeded"])
        proto = {"wall_s": r["wall_total_s"], "step": r["step"], "succeeded": end["succeeded"],
                 "running": r["running"]}
    allstop = next((r for r in rows if r["running"] == 0), None)
    return {"first_success_s": first["wall_total_s"] if first else None, "protocol": proto,
            "succeeded_running": (end["succeeded"] - end["succeeded_stopped"]) if end else 0,
            "all_stopped_s": allstop["wall_total_s"] if allstop else None,
            "wall_total_s": end["wall_total_s"] if end else None, "lanes": n_lanes}


def markdown(run_dir, n_lanes: int) -> list[str]:
    """Report lines (empty if the directory has no progress.csv)."""
    rows = read(run_dir)
    if not rows:
        return []
    m = milestones(rows, n_lanes)
    p = m["protocol"]
    f = lambda x: "not reached" if x is None else f"{x:.0f} s"  # noqa: E731
    lines = [f"Wall time from progress.csv (all invocations, compile included): {f(m['wall_total_s'])}; "
             f"first success at {f(m['first_success_s'])}; all {n_lanes} lanes stopped: {f(m['all_stopped_s'])}."]
    if p:
        lines.append(f"Protocol time: every lane that succeeded ({p['succeeded']} of {n_lanes}) had met its "
                     f"stop rule at {p['wall_s']:.0f} s (step {p['step']}); {p['running']} lanes without a "
                     "success were still running then.")
    elif m["succeeded_running"]:
        lines.append(f"Protocol time not reached: {m['succeeded_running']} succeeded lanes were still in "
                     "their trials after success at the end.")
    return lines + [""]


def trial_steps_max(params: dict) -> int:
    """The most learning steps one trial takes (a lane's sweep.json params): reset to the switch
    (settle_time + ramp_time + switch_max) plus the walk after it (walk_time), over learner.dt."""
    t = (params["env.robot.settle_time"] + params["env.robot.ramp_time"] + params["trial.switch_max"]
         + params["trial.walk_time"])
    return math.ceil(t / params["learner.dt"] - 1e-9)  # 1e-9: a whole number of steps stays whole in floats


def stop_bounds(trials: list[dict], success_trials: int, trials_after_success: int, give_up: int,
                trial_steps: int, diverged: bool = False) -> tuple[str, int, int]:
    """(rule, lo, hi): the learning step at which a lane with these logged trials (dicts with
    `step`, the lane's step count when the trial ended, and `fell`; in trial order) meets the stop
    rules "success (success_trials fall-free trials in a row) + trials_after_success trials" or
    "give_up trials without success". rule "success" / "give up" (lo == hi) where its logged trials
    reach one; "diverged" (lo == hi = its last step) for a diverged learner, which the engine stops;
    "open" otherwise, with lo = its last logged step and hi = lo + the trials the rules still allow
    at most, trial_steps (`trial_steps_max`) each."""
    last = trials[-1]["step"] if trials else 0
    if diverged:
        return "diverged", last, last
    succ = table1.success_index([r["fell"] for r in trials], success_trials)
    if (succ is None or succ >= give_up) and len(trials) >= give_up:
        s = trials[give_up - 1]["step"]
        return "give up", s, s
    if succ is not None and len(trials) > succ + trials_after_success:
        s = trials[succ + trials_after_success]["step"]
        return "success", s, s
    end = (succ + 1 if succ is not None else give_up) + trials_after_success  # worst case: success at give_up
    return "open", last, last + (end - len(trials)) * trial_steps


def bounds_markdown(run_dir, trials_after_success: int, give_up: int, where: dict | None = None,
                    rates: tuple[float, ...] = ()) -> str:
    """The lanes of a run directory (those whose sweep.json params match `where`) under the stop
    rules: how many meet which, the largest lo and hi steps, and for each batch rate (lane-steps/s
    at this many lanes) the wall time those steps take (stopped lanes cost what running ones do)."""
    run = table1.load_run(run_dir)
    params = {ln["lane"]: ln["params"] for ln in run["sweep"]["lanes"]}
    lanes = [r for r in table1.lane_results(run)  # one row per experiment (a team's first lane)
             if all(params[r["lane"]].get(k) == v for k, v in (where or {}).items())]
    if not lanes:
        raise ValueError(f"{run_dir}: no lane has the params {where}")
    counts, lo, hi = {}, 0, 0
    for r in lanes:
        p = params[r["lane"]]
        rule, a, b = stop_bounds(run["trials"][r["lane"]], r["success_trials"], trials_after_success,
                                 give_up, trial_steps_max(p), r["diverged"])
        counts[rule] = counts.get(rule, 0) + 1
        lo, hi = max(lo, a), max(hi, b)
    n = len(lanes)
    out = [f"{n} lanes of {run['dir']} ({where or 'all'}), stop rules: success + {trials_after_success} trials, "
           f"or {give_up} trials without success.",
           "Lanes by rule met in the logged trials: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ".",
           f"Learning steps until every lane has stopped: at least {lo:,}, at most {hi:,}."]
    for rate in rates:
        per = rate / n
        out.append(f"At {rate:,.0f} lane-steps/s ({per:,.0f} steps/s per lane): {lo / per:,.0f}-{hi / per:,.0f} s.")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Steps (and wall time) a run's lanes need under other stop rules.")
    ap.add_argument("run_dir")
    ap.add_argument("--after", type=int, default=20, help="trials after success (default 20, the Table 1 protocol)")
    ap.add_argument("--give-up", type=int, default=250, help="trials without success (default 250)")
    ap.add_argument("--where", action="append", default=[], metavar="KEY=NUMBER",
                    help="only lanes whose sweep.json param KEY equals NUMBER (repeatable)")
    ap.add_argument("--rate", type=float, action="append", default=[], help="batch lane-steps/s (repeatable)")
    a = ap.parse_args(argv)
    where = {}
    for w in a.where:
        k, _, v = w.partition("=")
        try:
            where[k] = float(v)  # no "=" leaves v empty: a ValueError too
        except ValueError:
            ap.error(f"--where {w!r}: expected KEY=NUMBER")
    try:
        sys.stdout.write(bounds_markdown(a.run_dir, a.after, a.give_up, where, tuple(a.rate)))
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
