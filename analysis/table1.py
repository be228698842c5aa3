"""Table 1 (straight walking) of Endo et al. (2008) from a run directory, beside the paper's.

Reads only the run directory's files (see cpgjax/batch.py for the format): sweep.json,
trials.csv, eval.csv, lanes.json, run.json and snapshots/lane_LLL/*.npz. Imports nothing from
the engine. `cpgjax report DIR` writes DIR/report.md and the figures next to it.

Definitions (the same as the engine's, recomputed here from the per-trial log as a check):

- success: `trial.success_trials` (20) successive trials without a fall; trials to success = the
  number of trials completed when that happens (the 20th fall-free trial).
- Table 1 groups lanes by k_S (and by the other swept values, one table per variant). Mean trials to
  success are over the successful lanes, as in the paper ("the averaged value of each successful
  experiment with the same k_S"); the total row averages over all successful lanes (the paper's
  696 is that average: (2385 + 3 x 528 + 3 x 195 + 4 x 464 + 2 x 192 + 2 x 1011 + 5 x 95) / 20).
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
import os
import sys
from pathlib import Path

import numpy as np

from cpgjax import sweep as sweep_mod

# Paper Table 1: k_S -> (experiments, simulation successes, mean trials, hardware successes, trials)
PAPER_TABLE1 = {
    0.0: (4, 1, 2385, 0, None),
    1.0: (3, 3, 528, 3, 1600),
    2.0: (3, 3, 195, 1, 800),
    3.0: (4, 4, 464, 2, 1500),
    4.0: (3, 2, 192, 2, 350),
    5.0: (5, 2, 1011, 1, 600),
    10.0: (5, 5, 95, 5, 460),
}
PAPER_TOTAL = (27, 20, 696, 14, 885)
RUNNING = 20  # window of the running averages (Fig. 9 and the speed milestone)

# two-sided 95% Student-t quantiles, df = 1..30 (beyond: normal 1.96)
_T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060,
        2.056, 2.052, 2.048, 2.045, 2.042]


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
            raise ValueError(f"{path}: line {i + 2}: {k}={v!r} is not a number (or the row is "
                             "short)") from None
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
    """Write a report file whole or not at all (temporary file, fsync, rename over `path`)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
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
    return {"dir": d, "sweep": sweep, "trials": by_lane, "eval": evals,
            "lanes_json": {x["lane"]: x for x in lanes_json}, "runs": runs}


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
        out.append({
            "lane": lane, "experiment": ln["experiment"], "group": ln["group"], "seed": ln["seed"],
            "k_S": float(p["reward.k_S"]),
            "R_desired": float(p.get("env.mapper.R_desired", math.inf)),
            "variant": ln["experiment"][len(ln["group"]):],
            "trials": len(rows), "success_trial": success, "success_step": success_step,
            "falls": int(fell.sum()), "team": team,
            "nans": int(sum(r["nan"] for r in rows)), "stopped": lj.get("stopped"),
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
        })
    return out


def straight_results(run: dict) -> list[dict]:
    """`lane_results` of the straight-walking lanes (R_desired = inf): Table 1's. Turning lanes
    (e.g. the Table 2 half of sweeps/all72.toml) are analysis/table2.py's."""
    return [r for r in lane_results(run) if math.isinf(r["R_desired"])]


# ---------------------------------------------------------------- the report
def _f(x, fmt="{:.0f}") -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)


def _ci(m, lo, hi, fmt="{:.0f}") -> str:
    if math.isnan(m):
        return "—"
    return _f(m, fmt) + ("" if math.isnan(lo) else f" [{_f(lo, fmt)}, {_f(hi, fmt)}]")


def _final_cells(g: list[dict]) -> str:
    """'walks k/n | mean final speed | milestone n (median)' over lanes g (— without an evaluation)."""
    ev = [r for r in g if r["final_walks"] is not None]
    if not ev:
        return "— | — | —"
    ms = [r["milestone"] for r in g if r["milestone"] is not None]
    med = f" ({np.median(ms):.0f})" if ms else ""
    return (f"{sum(r['final_walks'] for r in ev)}/{len(ev)} | "
            f"{np.mean([r['final_speed'] for r in ev]):.3f} | {len(ms)}/{len(g)}{med}")


def table1_markdown(res: list[dict]) -> str:
    """Table 1 (one table per variant: lanes that differ in more than k_S), ours beside the paper's."""
    parts = []
    for variant in sorted({r["variant"] for r in res}):
        rs = [r for r in res if r["variant"] == variant]
        if variant:
            parts.append(f"Variant `{variant}`\n")
        parts.append("| k_S | experiments (paper) | experiments (ours) | successes (paper, sim.) | "
                     "successes (ours) [95% CI of rate] | mean trials to success (paper) | "
                     "mean trials to success (ours) [95% CI] | final policy walks, no noise | "
                     "final speed, m/s (mean) | speed milestone reached (median trial) |")
        parts.append("|---|---|---|---|---|---|---|---|---|---|")
        tot_n, tot_k, tot_t = 0, 0, []
        for ks in sorted({r["k_S"] for r in rs}):
            g = [r for r in rs if r["k_S"] == ks]
            t = [r["success_trial"] for r in g if r["success_trial"] is not None]
            lo, hi = wilson(len(t), len(g))
            pe = PAPER_TABLE1.get(ks)
            parts.append(f"| {ks:g} | {pe[0] if pe else '—'} | {len(g)} | {pe[1] if pe else '—'} | "
                         f"{len(t)} [{lo:.2f}, {hi:.2f}] | {_f(pe[2]) if pe else '—'} | "
                         f"{_ci(*mean_ci(t))} | {_final_cells(g)} |")
            tot_n, tot_k, tot_t = tot_n + len(g), tot_k + len(t), tot_t + t
        lo, hi = wilson(tot_k, tot_n)
        parts.append(f"| **Sum (average)** | {PAPER_TOTAL[0]} | {tot_n} | {PAPER_TOTAL[1]} | "
                     f"{tot_k} [{lo:.2f}, {hi:.2f}] | {PAPER_TOTAL[2]} | {_ci(*mean_ci(tot_t))} | "
                     f"{_final_cells(rs)} |")
        parts.append("")
    return "\n".join(parts)


def lanes_markdown(res: list[dict]) -> str:
    walk = sorted({r["walk_time"] for r in res})
    walk = f"{walk[0]:g} s" if len(walk) == 1 else "the trial time"
    head = ("| lane | experiment | seed | k_S | trials run | trials to success | learning steps at success | "
            "falls | NaN | "
            f"start-up speed (m/s) | final speed, no noise (m/s) | final walks {walk} | "
            "speed milestone (trial) | final sigma | learner diverged |")
    lines = [head, "|" + "---|" * 15]
    for r in res:
        walks = {None: "—", True: "yes", False: "no"}[r["final_walks"]]
        lines.append(f"| {r['lane']} | {r['experiment']} | {r['seed']} | {r['k_S']:g} | "
                     f"{r['trials']} | {_f(r['success_trial'])} | {_f(r['success_step'])} | "
                     f"{r['falls']} | {r['nans']} | "
                     f"{_f(r['ref_speed'], '{:.3f}')} | {_f(r['final_speed'], '{:.3f}')} | {walks} | "
                     f"{_f(r['milestone'])} | {_f(r['last_sigma'], '{:.3f}')} | "
                     f"{'yes' if r['diverged'] else 'no'} |")
    return "\n".join(lines)


def typical_lane(res: list[dict]) -> int:
    """The successful lane whose trials to success is nearest the median (else the longest run)."""
    ok = [r for r in res if r["success_trial"] is not None]
    if ok:
        med = float(np.median([r["success_trial"] for r in ok]))
        return min(ok, key=lambda r: (abs(r["success_trial"] - med), r["lane"]))["lane"]
    return max(res, key=lambda r: (r["trials"], -r["lane"]))["lane"]


def warning_lines(run: dict) -> list[str]:
    """The run's provenance warnings (analysis/progress.py `provenance_warnings`), as marked lines."""
    from analysis import progress
    ws = progress.provenance_warnings(progress.invocations(run["dir"], run["runs"]))
    return [line for w in ws for line in (f"> **Warning**: {w}", "")]


def write_report(run_dir) -> Path:
    """Write run_dir/report.md, fig9.png, fig9_lanes.png and fig10.png; return the report path."""
    from analysis import figures, progress
    run = load_run(run_dir)
    d = run["dir"]
    res = straight_results(run)
    if not res:
        raise ValueError(f"{run_dir}: no straight-walking lanes (every lane has a finite R_desired)")
    sw = run["sweep"]
    mismatch = [r["lane"] for r in res if r["stopped"] and not r["team"]
                and r["engine_success_trial"] != r["success_trial"]]
    lane = typical_lane(res)
    fig9 = figures.fig9(run, lane, d / "fig9.png")
    figures.fig9_lanes(run, d / "fig9_lanes.png")
    fig10 = figures.fig10(d, lane, d / "fig10.png")
    n_stopped = sum(bool(r["stopped"]) for r in res)
    lines = [f"# Table 1 (straight walking): sweep `{sw['name']}`", "",
             sw.get("description", ""), "",
             f"{len(res)} lanes, {n_stopped} stopped, {sum(r['diverged'] for r in res)} with a diverged "
             f"learner; {sum(r['trials'] for r in res)} trials logged.",
             ""] + warning_lines(run)
    if res and res[0]["team"]:
        st = [r["success_step"] for r in res if r["success_step"] is not None]
        lines += [f"Every experiment is a team of {sw['workers']} workers sharing one learner "
                  f"(`[sweep] workers`, increments combined by {sw.get('worker_update', 'sum')}; "
                  "cpgjax/trial.py share_weights): a row is an experiment, its trials are its workers' "
                  "in the order they ended. Learning steps at success, per worker (the lane clock): "
                  f"mean {_f(float(np.mean(st)) if st else None)} ("
                  f"{_f(float(np.mean(st)) * float(sw['lanes'][0]['params']['learner.dt']) if st else None, '{:.0f}')}"
                  " s simulated).", ""]
    if n_stopped < len(res):
        lines += ["**The run is not complete**: lanes still running are counted with the trials "
                  "they have so far (their success may still come).", ""]
        if run["eval"]:
            lines += ["The final-policy evaluation was taken at the run's cap (`cpgjax sweep --finish`): "
                      "for lanes still running it is their policy at the cut.", ""]
    need = "/".join(f"{x:g}" for x in sorted({r["success_trials"] for r in res}))
    walk = "/".join(f"{x:g}" for x in sorted({r["walk_time"] for r in res}))
    lines += ["## Table 1, ours beside the paper's", "", table1_markdown(res), "",
              f"Success: {need} successive trials without a fall (paper: 20, sec. 4.2); mean "
              "trials to success over the successful experiments, as in the paper. Intervals: "
              "Wilson (rate), Student t (mean).", "",
              "## Per experiment", "", lanes_markdown(res), "",
              f"Start-up speed: the hand-designed controller's mean forward speed over the {walk} s "
              "after the switch time (reference trials). Final speed: the final policy's mean with "
              "no exploration noise and no learning. Speed milestone: first trial whose "
              f"{RUNNING}-trial running mean speed reaches the start-up speed.", ""]
    if mismatch:
        lines += [f"Warning: engine and log disagree on the success trial of lanes {mismatch}.", ""]
    lines += ["## Figures", "",
              f"Fig. 9 (lane {lane}): accumulated reward per trial and its {RUNNING}-trial running "
              f"average: ![fig9]({fig9.name}) (all lanes: ![fig9_lanes](fig9_lanes.png))", ""]
    if fig10 is not None:
        lines += [f"Fig. 10 (lane {lane}, {fig10[1]}): policy mean mu(x) over (roll rate, pitch "
                  f"rate): ![fig10]({fig10[0].name})", ""]
    lines += progress.how_it_ran(d, len(sw["lanes"]), run["runs"])
    return write_text(d / "report.md", "\n".join(lines))


# `cpgjax report DIR` (cpgjax/cli.py dispatches here)
def add_arguments(parser) -> None:
    parser.add_argument("run_dir", help="run directory written by `cpgjax sweep`")


def run(args) -> int:
    """Table 1 for the straight lanes and Table 2 (analysis/table2.py) for the turning lanes."""
    from analysis import progress, table2
    sw = read_sweep(args.run_dir)
    for w in progress.provenance_warnings(progress.invocations(args.run_dir)):
        print(f"cpgjax report: warning: {args.run_dir}: {w}", file=sys.stderr)
    radii = [float(ln["params"].get("env.mapper.R_desired", math.inf)) for ln in sw["lanes"]]
    if any(math.isinf(R) for R in radii):
        print(f"wrote {write_report(args.run_dir)}")
    if any(math.isfinite(R) for R in radii):
        print(f"wrote {table2.write_report(args.run_dir)}")
    return 0
