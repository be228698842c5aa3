"""How a sweep ran: its wall time, from progress.csv (one row per chunk; columns
cpgjax.batch.PROGRESS_COLUMNS) and run.json (one entry per invocation of `cpgjax sweep`), and
the versions and devices it ran with. Imports nothing from the engine.

The wall time of a run directory is the sum over its invocations (a resumed invocation re-runs
the chunks after the last checkpoint, which counts: it is wall time spent), killed ones included
(`invocations`). "Protocol time" is the first time at which every lane that succeeded in the run
had met its stop rule (success + `trials_after_success` trials); lanes that never succeeded may
still be running then.

`provenance_warnings` says when a run's numbers are not a single-version result (resumed, or
invocations with other versions or devices; `warning_lines`: as report lines); `compare_versions`
compares two run directories.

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

from analysis.rundata import _read_csv, lane_results, load_run, read_runs, success_index

# run.json "versions" keys and how the report names them
VERSIONS = (
    ("jax", "jax"),
    ("jaxlib", "jaxlib"),
    ("mujoco", "mujoco"),
    ("mujoco_mjx", "mujoco-mjx"),
    ("numpy", "numpy"),
    ("optax", "optax"),
    ("orbax_checkpoint", "orbax-checkpoint"),
    ("python", "python"),
    ("cpgjax", "cpgjax"),
    ("numba", "numba"),
)
NATIVE_ONLY = ("numba",)  # versions only the native backend records: listed where recorded
# what must be the same in every invocation for the run to be a single-version result
PROVENANCE = tuple(k for k, _ in VERSIONS) + ("commit", "cpu", "gpu", "sweep_backend", "backend", "device", "n_devices")
_NAMES = dict(VERSIONS)
_INT_COLUMNS = ("invocation", "chunk", "step", "running", "succeeded", "succeeded_stopped", "trials")


def invocations(run_dir, runs: list[dict] | None = None) -> list[dict]:
    """Every invocation of `cpgjax sweep` on run_dir that left a trace, in the order they ran: dicts
    with number (progress.csv's `invocation`), entry (its run.json entry, None for one killed before
    writing it), rows (its progress.csv rows), wall_s and compile_s (s: its entry's where recorded,
    else its last progress row's), killed (no entry, or an entry marked `killed`), running (its
    entry is the one written at its start: still running, or killed since and not yet marked).

    runs: run.json's entries (default: read from run_dir). progress.csv rows start a new invocation
    where the number changes, wall_s decreases or the chunk count does not go up by one: before
    run.json recorded killed invocations, the invocation resuming a killed one reused its number. An
    entry (numbered by its `invocation`, else its index) owns the last row group of its number unless
    it ran no chunks (`chunks_run` 0); the other groups are killed invocations."""
    if runs is None:
        runs = read_runs(run_dir)
    groups: list[list[dict]] = []
    for r in _read_csv(Path(run_dir) / "progress.csv"):
        for k in _INT_COLUMNS:
            r[k] = int(r[k])
        prev = groups[-1][-1] if groups else None
        if (
            prev is None
            or r["invocation"] != prev["invocation"]
            or r["wall_s"] < prev["wall_s"]
            or r["chunk"] != prev["chunk"] + 1
        ):
            groups.append([])
        groups[-1].append(r)
    by_number: dict[int, list] = {}
    for g in groups:
        by_number.setdefault(g[0]["invocation"], []).append(g)
    entries = {int(e.get("invocation", i)): e for i, e in enumerate(runs)}
    out = []
    for n in sorted(set(by_number) | set(entries)):
        gs, e = by_number.get(n, []), entries.get(n)
        own = e is not None and bool(gs) and e.get("chunks_run") != 0
        out += [_invocation(n, None, g) for g in (gs[:-1] if own else gs)]
        if e is not None:
            out.append(_invocation(n, e, gs[-1] if own else []))
    return out


def _invocation(number: int, entry: dict | None, rows: list[dict]) -> dict:
    e, last = entry or {}, rows[-1] if rows else {}
    wall = e["wall_s"] if e.get("wall_s") is not None else last.get("wall_s")
    comp = e["compile_s"] if e.get("compile_s") is not None else last.get("compile_s")
    return {
        "number": number,
        "entry": entry,
        "rows": rows,
        "wall_s": 0.0 if wall is None else float(wall),
        "compile_s": comp,
        "killed": entry is None or bool(e.get("killed")),
        "running": bool(e.get("running")),
    }


def read(run_dir, invs: list[dict] | None = None) -> list[dict]:
    """progress.csv rows with `wall_total_s`: seconds since the directory's first invocation began
    (the wall time of every earlier invocation added, `invocations`)."""
    out, base = [], 0.0
    for inv in invocations(run_dir) if invs is None else invs:
        for r in inv["rows"]:
            out.append({**r, "wall_total_s": base + r["wall_s"]})
        base += inv["wall_s"]
    return out


def milestones(rows: list[dict], n_lanes: int, total_s: float | None = None) -> dict:
    """wall_total_s when: the first lane succeeded; every lane that has succeeded by the last row
    had stopped (the protocol time: success + trials_after_success for all of them; lanes with no
    success may still run); all lanes had stopped. None where not reached. total_s: the run's wall
    time (default: the last row's wall_total_s)."""
    first = next((r for r in rows if r["succeeded"] > 0), None)
    end = rows[-1] if rows else None
    proto = None
    if end and end["succeeded"] > 0 and end["succeeded_stopped"] == end["succeeded"]:
        r = next(r for r in rows if r["succeeded_stopped"] == end["succeeded"])
        proto = {"wall_s": r["wall_total_s"], "step": r["step"], "succeeded": end["succeeded"], "running": r["running"]}
    allstop = next((r for r in rows if r["running"] == 0), None)
    if total_s is None and end:
        total_s = end["wall_total_s"]
    return {
        "first_success_s": first["wall_total_s"] if first else None,
        "protocol": proto,
        "succeeded_running": (end["succeeded"] - end["succeeded_stopped"]) if end else 0,
        "all_stopped_s": allstop["wall_total_s"] if allstop else None,
        "wall_total_s": total_s,
        "lanes": n_lanes,
    }


def _n(k: int, what: str) -> str:
    return f"{k} {what}" + ("" if k == 1 else "s")


def markdown(run_dir, n_lanes: int, invs: list[dict] | None = None) -> list[str]:
    """Report lines on the wall time (empty if the directory has neither progress.csv nor run.json)."""
    invs = invocations(run_dir) if invs is None else invs
    if not invs:
        return []
    rows = read(run_dir, invs)
    m = milestones(rows, n_lanes, sum(inv["wall_s"] for inv in invs))
    p = m["protocol"]
    f = lambda x: "not reached" if x is None else f"{x:.0f} s"  # noqa: E731
    killed = sum(inv["killed"] for inv in invs)
    line = (
        f"Wall time: {f(m['wall_total_s'])}, the sum over {_n(len(invs), 'invocation')} "
        f"({killed} killed), compile included"
    )
    if not rows:
        return [line + " (no progress.csv: no milestones).", ""]
    lines = [
        line + f"; first success at {f(m['first_success_s'])}; all {n_lanes} lanes stopped: {f(m['all_stopped_s'])}."
    ]
    if p:
        lines.append(
            f"Protocol time: every lane that succeeded ({p['succeeded']} of {n_lanes}) had met its "
            f"stop rule at {p['wall_s']:.0f} s (step {p['step']}); {p['running']} lanes without a "
            "success were still running then."
        )
    elif m["succeeded_running"]:
        lines.append(
            f"Protocol time not reached: {m['succeeded_running']} succeeded lanes were still in "
            "their trials after success at the end."
        )
    return lines + [""]


# ---------------------------------------------------------------- versions and devices
def recorded(entry: dict) -> dict:
    """The PROVENANCE values of one run.json entry; None where it does not record one. gpu: the GPU
    the run used, "none" for a run on the CPU (entries written before run.json had `gpu`: the
    device of a run whose backend was "gpu"); entries written before `versions` hold only jax and
    python."""
    v = entry.get("versions")
    out = {k: (v.get(k) if v is not None else entry.get(k) if k in ("jax", "python") else None) for k, _ in VERSIONS}
    out.update({k: entry.get(k) for k in PROVENANCE if k not in out})
    if "gpu" in entry:
        out["gpu"] = entry["gpu"] or "none"
    elif entry.get("backend") is not None:
        out["gpu"] = entry.get("device") if entry["backend"] == "gpu" else "none"
    return out


def _values(entries: list[dict], key: str) -> list[str]:
    """The distinct recorded values of `key` over run.json entries, in the order they appear."""
    vals = [str(recorded(e)[key]) for e in entries if recorded(e)[key] is not None]
    return list(dict.fromkeys(vals))


def differing(entries: list[dict]) -> dict[str, list[str]]:
    """PROVENANCE key -> its distinct recorded values, for the keys that differ between entries."""
    return {k: vs for k in PROVENANCE if len(vs := _values(entries, k)) > 1}


def provenance_lines(invs: list[dict]) -> list[str]:
    """Report lines: the versions, CPU and GPU the invocations ran with ("not recorded" where none says)."""
    entries = [inv["entry"] for inv in invs if inv["entry"] is not None]
    if not entries:
        return ["Versions, CPU and GPU: not recorded (no run.json entry).", ""]
    val = lambda k: " / ".join(_values(entries, k)) or "not recorded"  # noqa: E731
    shown = [(k, name) for k, name in VERSIONS if k not in NATIVE_ONLY or _values(entries, k)]
    return [
        "Versions: " + ", ".join(f"{name} {val(k)}" for k, name in shown) + f". CPU: {val('cpu')}; GPU: {val('gpu')}.",
        "",
    ]


def provenance_warnings(invs: list[dict]) -> list[str]:
    """Why the run's numbers are not a single-version result, one sentence each: it was resumed
    (more than one invocation, or the first recorded one resumed from a checkpoint), or its
    invocations differ in versions or devices (the differing keys named). Empty if neither."""
    out = []
    killed = sum(inv["killed"] for inv in invs)
    first = invs[0]["entry"] if invs else None
    earlier = first.get("resumed_from") if first else None
    if len(invs) > 1 or earlier is not None:
        w = f"resumed run: {_n(len(invs), 'invocation')} of `cpgjax sweep` ({killed} killed"
        if running := sum(inv["running"] for inv in invs):
            w += f", {running} still running or killed"
        w += ")"
        if earlier is not None:
            w += (
                f"; the first recorded one resumed from step {earlier}: earlier invocations are not "
                "recorded and their wall time is missing from the total"
            )
        w += (
            "; it equals one uninterrupted run only where every invocation is bit-repeatable and all "
            "ran the same versions on the same device"
        )
        out.append(w + ".")
    diff = differing([inv["entry"] for inv in invs if inv["entry"] is not None])
    if diff:
        out.append(
            "the invocations differ in "
            + "; ".join(f"{_NAMES.get(k, k)} ({' / '.join(v)})" for k, v in diff.items())
            + ": this run's numbers are not a single-version result."
        )
    return out


def warning_lines(run: dict) -> list[str]:
    """The run's provenance warnings (`provenance_warnings`), as marked lines."""
    ws = provenance_warnings(invocations(run["dir"], run["runs"]))
    return [line for w in ws for line in (f"> **Warning**: {w}", "")]


def compare_versions(dir_a, dir_b) -> dict[str, tuple[list[str], list[str]]]:
    """PROVENANCE keys whose recorded values differ between two run directories (for tables compared
    across runs): key -> (distinct values over a's invocations, over b's); [] where not recorded."""
    a, b = (read_runs(d) for d in (dir_a, dir_b))
    return {k: (va, vb) for k in PROVENANCE if (va := _values(a, k)) != (vb := _values(b, k))}


def how_it_ran(run_dir, n_lanes: int, runs: list[dict] | None = None) -> list[str]:
    """The report's "How it ran" section: versions and devices, wall time, one row per invocation."""
    invs = invocations(run_dir, runs)
    lines = ["## How it ran", ""] + provenance_lines(invs) + markdown(run_dir, n_lanes, invs)
    if not invs:
        return lines
    lines += [
        "| invocation | started (UTC) | wall s | compile s | steps | device | bit-repeatable | "
        "commit | ended | command |",
        "|" + "---|" * 10,
    ]
    repeat = {True: "yes", False: "no", None: "not recorded"}
    for inv in invs:
        e, rows = inv["entry"] or {}, inv["rows"]
        ended = (
            "killed"
            if inv["killed"]
            else "still running, or killed"
            if inv["running"]
            else "complete"
            if e.get("complete")
            else "at its cap"
        )
        steps = f"{e.get('steps_from', '?')}-{e.get('steps_to', '?')}" if e else f"?-{rows[-1]['step']}"
        if e.get("device") is None:
            device = "—"
        elif e.get("sweep_backend") == "native":
            device = f"native, {e.get('processes')} processes on {e.get('device')}"
        else:
            device = f"{e.get('backend')} {e.get('device')} x{e.get('n_devices')}"
        comp = "—" if inv["compile_s"] is None else inv["compile_s"]
        lines.append(
            f"| {inv['number']} | {str(e.get('started_utc') or '—')[:19]} | {inv['wall_s']:.3f} | "
            f"{comp} | {steps} | {device} | {repeat[e.get('bit_repeatable')]} | "
            f"{e.get('commit', '—')} | {ended} | `{' '.join(e.get('argv') or [])}` |"
        )
    lines.append("")
    why = sorted(
        {
            inv["entry"]["not_repeatable_because"]
            for inv in invs
            if inv["entry"] and inv["entry"].get("bit_repeatable") is False
        }
    )
    if why:
        lines += [
            f"Not bit-repeatable ({'; '.join(why)}): this run is one sample of its experiments; "
            "run again, or resumed, it gives other trials with the same statistics.",
            "",
        ]
    return lines


def trial_steps_max(params: dict) -> int:
    """The most learning steps one trial takes (a lane's sweep.json params): reset to the switch
    (settle_time + ramp_time + switch_max) plus the walk after it (walk_time), over learner.dt."""
    t = (
        params["env.robot.settle_time"]
        + params["env.robot.ramp_time"]
        + params["trial.switch_max"]
        + params["trial.walk_time"]
    )
    return math.ceil(t / params["learner.dt"] - 1e-9)  # 1e-9: a whole number of steps stays whole in floats


def stop_bounds(
    trials: list[dict],
    success_trials: int,
    trials_after_success: int,
    give_up: int,
    trial_steps: int,
    diverged: bool = False,
) -> tuple[str, int, int]:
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
    succ = success_index([r["fell"] for r in trials], success_trials)
    if (succ is None or succ >= give_up) and len(trials) >= give_up:
        s = trials[give_up - 1]["step"]
        return "give up", s, s
    if succ is not None and len(trials) > succ + trials_after_success:
        s = trials[succ + trials_after_success]["step"]
        return "success", s, s
    end = (succ + 1 if succ is not None else give_up) + trials_after_success  # worst case: success at give_up
    return "open", last, last + (end - len(trials)) * trial_steps


def bounds_markdown(
    run_dir, trials_after_success: int, give_up: int, where: dict | None = None, rates: tuple[float, ...] = ()
) -> str:
    """The lanes of a run directory (those whose sweep.json params match `where`) under the stop
    rules: how many meet which, the largest lo and hi steps, and for each batch rate (lane-steps/s
    at this many lanes) the wall time those steps take (stopped lanes cost what running ones do)."""
    run = load_run(run_dir)
    params = {ln["lane"]: ln["params"] for ln in run["sweep"]["lanes"]}
    lanes = [
        r
        for r in lane_results(run)  # one row per experiment (a team's first lane)
        if all(params[r["lane"]].get(k) == v for k, v in (where or {}).items())
    ]
    if not lanes:
        raise ValueError(f"{run_dir}: no lane has the params {where}")
    counts, lo, hi = {}, 0, 0
    for r in lanes:
        p = params[r["lane"]]
        rule, a, b = stop_bounds(
            run["trials"][r["lane"]],
            r["success_trials"],
            trials_after_success,
            give_up,
            trial_steps_max(p),
            r["diverged"],
        )
        counts[rule] = counts.get(rule, 0) + 1
        lo, hi = max(lo, a), max(hi, b)
    n = len(lanes)
    out = [
        f"{n} lanes of {run['dir']} ({where or 'all'}), stop rules: success + {trials_after_success} trials, "
        f"or {give_up} trials without success.",
        "Lanes by rule met in the logged trials: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ".",
        f"Learning steps until every lane has stopped: at least {lo:,}, at most {hi:,}.",
    ]
    for rate in rates:
        per = rate / n
        out.append(f"At {rate:,.0f} lane-steps/s ({per:,.0f} steps/s per lane): {lo / per:,.0f}-{hi / per:,.0f} s.")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Steps (and wall time) a run's lanes need under other stop rules.")
    ap.add_argument("run_dir")
    ap.add_argument("--after", type=int, default=20, help="trials after success (default 20, the Table 1 protocol)")
    ap.add_argument("--give-up", type=int, default=250, help="trials without success (default 250)")
    ap.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="KEY=NUMBER",
        help="only lanes whose sweep.json param KEY equals NUMBER (repeatable)",
    )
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
