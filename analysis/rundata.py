"""A run directory's files read into plain Python/NumPy data, and the per-lane statistics of Endo et
al. (2008)'s tables computed from them; the number formats of the report tables and `write_text`,
which writes a report file whole.

Reads only the run directory's files (see cpgjax/batch.py for the format): sweep.json,
trials.csv, eval.csv, lanes.json and run.json. Imports nothing from the engine.

Definitions (the same as the engine's, recomputed here from the per-trial log as a check):

- success: `trial.success_trials` (20) successive trials without a fall; trials to success = the
  number of trials completed when that happens (the 20th fall-free trial).
- 95% intervals: Wilson score interval for the success rate; Student-t interval of the mean
  trials to success where at least two lanes succeeded.
- speed milestone: the first trial at which the 20-trial running mean of the post-switch forward
  speed reaches the start-up controller's speed (mean over its `eval_trials` reference trials).
- final policy: the evaluation trials of the final weights with no exploration noise and no
  learning; "walks 20 s" = none of them fell.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from cpgjax import rundir, sweep as sweep_mod

RUNNING = 20  # window of the running averages (Fig. 9 and the speed milestone)

# two-sided 95% Student-t quantiles, df = 1..30 (beyond: normal 1.96)
_T95 = [
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
]


def t95(df: int) -> float:
    return _T95[df - 1] if 1 <= df <= len(_T95) else 1.96


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial rate k/n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def mean_ci(x) -> tuple[float, float, float]:
    """(mean, low, high) with a Student-t 95% interval (NaN bounds for fewer than 2 values)."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return (float("nan"),) * 3
    m = float(x.mean())
    if x.size < 2:
        return (m, float("nan"), float("nan"))
    h = t95(x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)
    return (m, m - h, m + h)


def running_mean(x, n: int = RUNNING) -> np.ndarray:
    """Mean of the last n values (fewer at the start), same length as x."""
    x = np.asarray(x, np.float64)
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(1, x.size + 1)
    lo = np.maximum(i - n, 0)
    return (c[i] - c[lo]) / (i - lo)


# ---------------------------------------------------------------- reading a run directory
def _read_csv(path: Path) -> list[dict]:
    """Rows of a CSV log; an incomplete last line (a run killed mid-write) is dropped."""
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.DictReader(text.splitlines()))
    out = []
    for i, r in enumerate(rows):
        d = {}
        try:
            for k, v in r.items():
                if k == "phase":
                    d[k] = v
                elif k in ("lane", "trial", "step", "fell", "nan"):
                    d[k] = int(v)
                else:
                    d[k] = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: line {i + 2}: {k}={v!r} is not a number (or the row is short)") from None
        out.append(d)
    return out


def read_json(path: Path, default=None):
    """The JSON data of `path` (default if the file does not exist); ValueError naming the file if
    it is not JSON."""
    if not path.exists():
        return default
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def write_text(path: Path, text: str) -> Path:
    """Write a report file whole or not at all (UTF-8, `cpgjax.rundir.atomic_write`); returns `path`."""
    rundir.atomic_write(path, text.encode())
    return path


def read_runs(run_dir) -> list[dict]:
    """run.json's entries (one per invocation of `cpgjax sweep`; [] without run.json)."""
    path = Path(run_dir) / "run.json"
    runs = read_json(path, [])
    if not (isinstance(runs, list) and all(isinstance(e, dict) for e in runs)):
        raise ValueError(f"{path}: expected a JSON list of objects, one per invocation")
    return runs


def read_sweep(run_dir) -> dict:
    """A run directory's sweep.json with every lane's entry under "lanes" (`cpgjax.sweep.lane_entries`:
    compact files list only what differs between lanes). FileNotFoundError without one."""
    d = Path(run_dir)
    if not (d / "sweep.json").exists():
        raise FileNotFoundError(f"{d}: not a run directory of `cpgjax sweep` (no sweep.json)")
    sweep = read_json(d / "sweep.json")
    return {**sweep, "lanes": sweep_mod.lane_entries(sweep)}


def load_run(run_dir) -> dict:
    """Everything the report needs from a run directory, as plain Python/NumPy data."""
    d = Path(run_dir)
    sweep = read_sweep(d)
    trials = _read_csv(d / "trials.csv")
    evals = _read_csv(d / "eval.csv")
    lanes_json = read_json(d / "lanes.json", [])
    runs = read_runs(d)
    by_lane = {ln["lane"]: [] for ln in sweep["lanes"]}
    seen = set()
    for r in trials:  # a crash between log append and checkpoint cannot duplicate rows, but be safe
        key = (r["lane"], r["trial"])
        if key not in seen:
            seen.add(key)
            by_lane[r["lane"]].append(r)
    for rows in by_lane.values():
        rows.sort(key=lambda r: r["trial"])
    if sweep.get("workers", 1) > 1:
        by_lane = _team_rows(sweep, by_lane)
    return {
        "dir": d,
        "sweep": sweep,
        "trials": by_lane,
        "eval": evals,
        "lanes_json": {x["lane"]: x for x in lanes_json},
        "runs": runs,
    }


def _team_rows(sweep: dict, by_lane: dict) -> dict:
    """Experiments run by teams of workers (sweep.json `workers` > 1): each team's trials in the
    order they ended (learning step, then lane), renumbered 1, 2, ... as the experiment's trials,
    under the team's first lane; the other workers' lanes get no rows of their own. Success is
    then the experiment's: 20 successive fall-free trials in that order, whichever worker ran them,
    as the engine counts it (cpgjax/trial.py team_protocol: its success trial, in lanes.json, and
    its stop rule count the team's trials in this order)."""
    out = {ln["lane"]: [] for ln in sweep["lanes"]}
    for ln in sweep["lanes"]:
        lead = ln["lane"] - ln.get("worker", 0)
        out[lead] += [{**r, "worker_trial": r["trial"]} for r in by_lane[ln["lane"]]]
    for lead, rows in out.items():
        rows.sort(key=lambda r: (r["step"], r["lane"]))
        for i, r in enumerate(rows):
            r["trial"] = i + 1
    return out


def success_index(fell, need: int) -> int | None:
    """Index (0-based) of the trial that completes the first `need` successive trials without a
    fall, in a lane's trials in order (`fell`: one flag per trial); None if none does."""
    streak = 0
    for i, f in enumerate(fell):
        streak = 0 if f else streak + 1
        if streak >= need:
            return i
    return None


def lane_results(run: dict) -> list[dict]:
    """Per-experiment results: success, trials to success, speeds, milestone, evaluation. One row
    per lane, or per team of workers (its first lane) when the sweep has `workers` > 1."""
    out = []
    team = run["sweep"].get("workers", 1) > 1
    for ln in run["sweep"]["lanes"]:
        if ln.get("worker", 0):
            continue
        lane, p = ln["lane"], ln["params"]
        rows = run["trials"][ln["lane"]]
        fell = np.array([r["fell"] for r in rows], bool)
        speed = np.array([r["speed"] for r in rows])
        need = int(p["trial.success_trials"])
        i = success_index(fell, need)
        success, success_step = (None, None) if i is None else (i + 1, int(rows[i]["step"]))
        ref = [r for r in run["eval"] if r["lane"] == lane and r["phase"] == "reference"]
        fin = [r for r in run["eval"] if r["lane"] == lane and r["phase"] == "final"]
        ref_speed = float(np.mean([r["speed"] for r in ref])) if ref else float("nan")
        milestone = None
        if rows and ref:
            hit = np.nonzero(running_mean(speed) >= ref_speed)[0]
            milestone = int(rows[hit[0]]["trial"]) if hit.size else None
        lj = run["lanes_json"].get(lane, {})
        out.append(
            {
                "lane": lane,
                "experiment": ln["experiment"],
                "group": ln["group"],
                "seed": ln["seed"],
                "k_S": float(p["reward.k_S"]),
                "R_desired": float(p.get("env.mapper.R_desired", math.inf)),
                "variant": ln["experiment"][len(ln["group"]) :],
                "trials": len(rows),
                "success_trial": success,
                "success_step": success_step,
                "falls": int(fell.sum()),
                "team": team,
                "nans": int(sum(r["nan"] for r in rows)),
                "stopped": lj.get("stopped"),
                "engine_success_trial": lj.get("success_trial"),
                "ref_speed": ref_speed,
                "final_speed": float(np.mean([r["speed"] for r in fin])) if fin else float("nan"),
                "final_walks": (all(not r["fell"] for r in fin) if fin else None),
                "milestone": milestone,
                "last_sigma": rows[-1]["sigma"] if rows else float("nan"),
                # the engine's flag; runs written before it existed show it as a non-finite sigma
                "diverged": bool(lj.get("diverged") or (rows and not math.isfinite(rows[-1]["sigma"]))),
                "walk_time": float(p["trial.walk_time"]),
                "success_trials": need,
            }
        )
    return out


def typical_lane(res: list[dict]) -> int:
    """The successful lane whose trials to success is nearest the median (else the longest run)."""
    ok = [r for r in res if r["success_trial"] is not None]
    if ok:
        med = float(np.median([r["success_trial"] for r in ok]))
        return min(ok, key=lambda r: (abs(r["success_trial"] - med), r["lane"]))["lane"]
    return max(res, key=lambda r: (r["trials"], -r["lane"]))["lane"]


# ---------------------------------------------------------------- the report tables' cells
def _f(x, fmt="{:.0f}") -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)


def _ci(m, lo, hi, fmt="{:.0f}") -> str:
    if math.isnan(m):
        return "—"
    return _f(m, fmt) + ("" if math.isnan(lo) else f" [{_f(lo, fmt)}, {_f(hi, fmt)}]")
