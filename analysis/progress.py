"""Where a sweep's wall time went, from its progress.csv (one row per chunk; columns
cpgjax.batch.PROGRESS_COLUMNS) and run.json. Imports nothing from the engine.

The wall clock of a run directory is the sum over its invocations (a resumed invocation re-runs
the chunks after the last checkpoint, which counts: it is wall time spent). "Protocol time" is the
first time at which every lane that succeeded in the run had met its stop rule (success +
`trials_after_success` trials); lanes that never succeeded may still be running then.
"""
from __future__ import annotations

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
