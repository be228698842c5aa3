"""Table 1 (straight walking) of Endo et al. (2008) from a run directory, beside the paper's: the
report DIR/report.md with Figs 9-10 (written by `cpgjax report DIR`, analysis/report.py).

Success, trials to success, intervals, the speed milestone and the final policy are defined in
analysis/rundata.py, which reads the run directory's files. Table 1 groups lanes by k_S (and by
the other swept values, one table per variant). Mean trials to success are over the successful
lanes, as in the paper ("the averaged value of each successful experiment with the same k_S"); the
total row averages over all successful lanes (the paper's 696 is that average:
(2385 + 3 x 528 + 3 x 195 + 4 x 464 + 2 x 192 + 2 x 1011 + 5 x 95) / 20).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from analysis import figures, progress
from analysis.rundata import RUNNING, _ci, _f, lane_results, load_run, mean_ci, typical_lane, wilson, write_text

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


def straight_results(run: dict) -> list[dict]:
    """`lane_results` of the straight-walking lanes (R_desired = inf): Table 1's. Turning lanes
    (e.g. the Table 2 half of sweeps/all72.toml) are analysis/table2.py's."""
    return [r for r in lane_results(run) if math.isinf(r["R_desired"])]


# ---------------------------------------------------------------- the report
def _final_cells(g: list[dict]) -> str:
    """'walks k/n | mean final speed | milestone n (median)' over lanes g (— without an evaluation)."""
    ev = [r for r in g if r["final_walks"] is not None]
    if not ev:
        return "— | — | —"
    ms = [r["milestone"] for r in g if r["milestone"] is not None]
    med = f" ({np.median(ms):.0f})" if ms else ""
    return (
        f"{sum(r['final_walks'] for r in ev)}/{len(ev)} | "
        f"{np.mean([r['final_speed'] for r in ev]):.3f} | {len(ms)}/{len(g)}{med}"
    )


def table1_markdown(res: list[dict]) -> str:
    """Table 1 (one table per variant: lanes that differ in more than k_S), ours beside the paper's."""
    parts = []
    for variant in sorted({r["variant"] for r in res}):
        rs = [r for r in res if r["variant"] == variant]
        if variant:
            parts.append(f"Variant `{variant}`\n")
        parts.append(
            "| k_S | experiments (paper) | experiments (ours) | successes (paper, sim.) | "
            "successes (ours) [95% CI of rate] | mean trials to success (paper) | "
            "mean trials to success (ours) [95% CI] | final policy walks, no noise | "
            "final speed, m/s (mean) | speed milestone reached (median trial) |"
        )
        parts.append("|---|---|---|---|---|---|---|---|---|---|")
        tot_n, tot_k, tot_t = 0, 0, []
        for ks in sorted({r["k_S"] for r in rs}):
            g = [r for r in rs if r["k_S"] == ks]
            t = [r["success_trial"] for r in g if r["success_trial"] is not None]
            lo, hi = wilson(len(t), len(g))
            pe = PAPER_TABLE1.get(ks)
            parts.append(
                f"| {ks:g} | {pe[0] if pe else '—'} | {len(g)} | {pe[1] if pe else '—'} | "
                f"{len(t)} [{lo:.2f}, {hi:.2f}] | {_f(pe[2]) if pe else '—'} | "
                f"{_ci(*mean_ci(t))} | {_final_cells(g)} |"
            )
            tot_n, tot_k, tot_t = tot_n + len(g), tot_k + len(t), tot_t + t
        lo, hi = wilson(tot_k, tot_n)
        parts.append(
            f"| **Sum (average)** | {PAPER_TOTAL[0]} | {tot_n} | {PAPER_TOTAL[1]} | "
            f"{tot_k} [{lo:.2f}, {hi:.2f}] | {PAPER_TOTAL[2]} | {_ci(*mean_ci(tot_t))} | "
            f"{_final_cells(rs)} |"
        )
        parts.append("")
    return "\n".join(parts)


def lanes_markdown(res: list[dict]) -> str:
    walk = sorted({r["walk_time"] for r in res})
    walk = f"{walk[0]:g} s" if len(walk) == 1 else "the trial time"
    head = (
        "| lane | experiment | seed | k_S | trials run | trials to success | learning steps at success | "
        "falls | NaN | "
        f"start-up speed (m/s) | final speed, no noise (m/s) | final walks {walk} | "
        "speed milestone (trial) | final sigma | learner diverged |"
    )
    lines = [head, "|" + "---|" * 15]
    for r in res:
        walks = {None: "—", True: "yes", False: "no"}[r["final_walks"]]
        lines.append(
            f"| {r['lane']} | {r['experiment']} | {r['seed']} | {r['k_S']:g} | "
            f"{r['trials']} | {_f(r['success_trial'])} | {_f(r['success_step'])} | "
            f"{r['falls']} | {r['nans']} | "
            f"{_f(r['ref_speed'], '{:.3f}')} | {_f(r['final_speed'], '{:.3f}')} | {walks} | "
            f"{_f(r['milestone'])} | {_f(r['last_sigma'], '{:.3f}')} | "
            f"{'yes' if r['diverged'] else 'no'} |"
        )
    return "\n".join(lines)


def write_report(run_dir) -> Path:
    """Write run_dir/report.md, fig9.png, fig9_lanes.png and fig10.png; return the report path."""
    run = load_run(run_dir)
    d = run["dir"]
    res = straight_results(run)
    if not res:
        raise ValueError(f"{run_dir}: no straight-walking lanes (every lane has a finite R_desired)")
    sw = run["sweep"]
    mismatch = [
        r["lane"] for r in res if r["stopped"] and not r["team"] and r["engine_success_trial"] != r["success_trial"]
    ]
    lane = typical_lane(res)
    fig9 = figures.fig9(run, lane, d / "fig9.png")
    figures.fig9_lanes(run, d / "fig9_lanes.png")
    fig10 = figures.fig10(d, lane, d / "fig10.png")
    n_stopped = sum(bool(r["stopped"]) for r in res)
    lines = [
        f"# Table 1 (straight walking): sweep `{sw['name']}`",
        "",
        sw.get("description", ""),
        "",
        f"{len(res)} lanes, {n_stopped} stopped, {sum(r['diverged'] for r in res)} with a diverged "
        f"learner; {sum(r['trials'] for r in res)} trials logged.",
        "",
    ] + progress.warning_lines(run)
    if res and res[0]["team"]:
        st = [r["success_step"] for r in res if r["success_step"] is not None]
        lines += [
            f"Every experiment is a team of {sw['workers']} workers sharing one learner "
            f"(`[sweep] workers`, increments combined by {sw.get('worker_update', 'sum')}; "
            "cpgjax/trial.py share_weights): a row is an experiment, its trials are its workers' "
            "in the order they ended. Learning steps at success, per worker (the lane clock): "
            f"mean {_f(float(np.mean(st)) if st else None)} ("
            f"{_f(float(np.mean(st)) * float(sw['lanes'][0]['params']['learner.dt']) if st else None, '{:.0f}')}"
            " s simulated).",
            "",
        ]
    if n_stopped < len(res):
        lines += [
            "**The run is not complete**: lanes still running are counted with the trials "
            "they have so far (their success may still come).",
            "",
        ]
        if run["eval"]:
            lines += [
                "The final-policy evaluation was taken at the run's cap (`cpgjax sweep --finish`): "
                "for lanes still running it is their policy at the cut.",
                "",
            ]
    need = "/".join(f"{x:g}" for x in sorted({r["success_trials"] for r in res}))
    walk = "/".join(f"{x:g}" for x in sorted({r["walk_time"] for r in res}))
    lines += [
        "## Table 1, ours beside the paper's",
        "",
        table1_markdown(res),
        "",
        f"Success: {need} successive trials without a fall (paper: 20, sec. 4.2); mean "
        "trials to success over the successful experiments, as in the paper. Intervals: "
        "Wilson (rate), Student t (mean).",
        "",
        "## Per experiment",
        "",
        lanes_markdown(res),
        "",
        f"Start-up speed: the hand-designed controller's mean forward speed over the {walk} s "
        "after the switch time (reference trials). Final speed: the final policy's mean with "
        "no exploration noise and no learning. Speed milestone: first trial whose "
        f"{RUNNING}-trial running mean speed reaches the start-up speed.",
        "",
    ]
    if mismatch:
        lines += [f"Warning: engine and log disagree on the success trial of lanes {mismatch}.", ""]
    lines += [
        "## Figures",
        "",
        f"Fig. 9 (lane {lane}): accumulated reward per trial and its {RUNNING}-trial running "
        f"average: ![fig9]({fig9.name}) (all lanes: ![fig9_lanes](fig9_lanes.png))",
        "",
    ]
    if fig10 is not None:
        lines += [
            f"Fig. 10 (lane {lane}, {fig10[1]}): policy mean mu(x) over (roll rate, pitch "
            f"rate): ![fig10]({fig10[0].name})",
            "",
        ]
    lines += progress.how_it_ran(d, len(sw["lanes"]), run["runs"])
    return write_text(d / "report.md", "\n".join(lines))
