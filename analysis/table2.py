"""Table 2 (turning walk) of Endo et al. (2008) from a run directory, beside the paper's; Fig. 15.

Reads only the run directory's files (cpgjax/batch.py's format), through analysis/rundata.py's
readers and statistics (`load_run`, `lane_results`, `wilson`, `mean_ci`): the same definitions of
success and trials to success as Table 1. Lanes are grouped by `env.mapper.R_desired`; lanes with
an infinite R_desired (straight walking, e.g. the Table 1 half of sweeps/all72.toml) are left out.

    python -m analysis.table2 RUN_DIR [--transfer OUT/transfer.json]

writes RUN_DIR/table2.md and RUN_DIR/fig15.png. The hardware column comes from a `cpgjax evaluate
--what transfer --run RUN_DIR` result on the hardware proxy (cpgjax/proxy.py) when given: an
experiment transfers when one of its saved policies (every 50 trials) walks 3 m on the proxy
without falling; its trials = the trial of the first such policy (the paper's hardware numbers
are the trials of the policy that first walked on QRIO).

Fig. 15: the policy mean mu(x) over (roll rate, pitch rate) of the typical lane (trials to success
nearest the median) of each radius, from its final (else latest) snapshot.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from analysis import progress
from analysis.figures import _plt
from analysis.rundata import _ci, _f, lane_results, load_run, mean_ci, typical_lane, wilson, write_text
from cpgjax.policy import latest_snapshot, read_npz

# Paper Table 2: R_desired -> (experiments, sim. successes, mean trials, hardware successes, trials)
PAPER_TABLE2 = {
    0.3: (15, 11, 68, 5, 820),
    0.5: (15, 12, 73, 7, 1529),
    1.0: (15, 12, 293, 10, 2355),
}
PAPER_RATE = 0.78  # sec. 4.5: "78% acquisition rate on average" (35 / 45)


def turning_results(run: dict) -> list[dict]:
    """rundata.lane_results of the turning lanes (finite R_desired)."""
    return [r for r in lane_results(run) if math.isfinite(r["R_desired"])]


def hardware_from_transfer(transfer: dict | None, res: list[dict]) -> dict[int, int | None]:
    """lane -> trial of its first policy walking 3 m on the proxy (None: none did), for the lanes
    the transfer result covers (its experiments are named "lane N (...)" by `cpgjax evaluate`)."""
    if not transfer:
        return {}
    out = {}
    for name, e in transfer["experiments"].items():
        if name.startswith("lane "):
            lane = int(name.split()[1])
            out[lane] = e["first_trial"] if e["first"] is not None else None
    return {r["lane"]: out[r["lane"]] for r in res if r["lane"] in out}


def table2_markdown(res: list[dict], hw: dict[int, int | None] | None = None) -> str:
    """Table 2, ours beside the paper's (simulation; hardware proxy where a transfer result is given)."""
    hw = hw or {}
    lines = [
        "| R_desired (m) | experiments (paper / ours) | successes, sim. (paper) | successes, sim. (ours) "
        "[95% CI of rate] | mean trials (paper) | mean trials (ours) [95% CI] | hardware (paper) | "
        "hardware proxy (ours): transferred (mean trials) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    tot = {"n": 0, "k": 0, "t": [], "hw_n": 0, "hw_t": []}
    for R in sorted({r["R_desired"] for r in res}):
        g = [r for r in res if r["R_desired"] == R]
        t = [r["success_trial"] for r in g if r["success_trial"] is not None]
        lo, hi = wilson(len(t), len(g))
        pe = PAPER_TABLE2.get(round(R, 6))
        covered = [r for r in g if r["success_trial"] is not None and r["lane"] in hw]
        hw_t = [hw[r["lane"]] for r in covered if hw[r["lane"]] is not None]
        ours_hw = (
            f"{len(hw_t)} of {len(covered)} ({_f(float(np.mean(hw_t)) if hw_t else None)})"
            if covered
            else "— (no transfer result)"
        )
        paper_hw = f"{pe[3]} ({pe[4]:,})" if pe else "—"
        lines.append(
            f"| {R:g} | {pe[0] if pe else '—'} / {len(g)} | {pe[1] if pe else '—'} | "
            f"{len(t)} [{lo:.2f}, {hi:.2f}] | {_f(pe[2]) if pe else '—'} | {_ci(*mean_ci(t))} | "
            f"{paper_hw} | {ours_hw} |"
        )
        tot["n"] += len(g)
        tot["k"] += len(t)
        tot["t"] += t
        tot["hw_n"] += len(covered)
        tot["hw_t"] += hw_t
    lo, hi = wilson(tot["k"], tot["n"])
    rate = tot["k"] / tot["n"] if tot["n"] else float("nan")
    hw_tot = (
        f"{len(tot['hw_t'])} of {tot['hw_n']} ({_f(float(np.mean(tot['hw_t'])) if tot['hw_t'] else None)})"
        if tot["hw_n"]
        else "—"
    )
    lines.append(
        f"| **all** | 45 / {tot['n']} | 35 (78 %) | {tot['k']} ({100 * rate:.0f} %) [{lo:.2f}, {hi:.2f}] | "
        f"{_f((11 * 68 + 12 * 73 + 12 * 293) / 35)} | {_ci(*mean_ci(tot['t']))} | 22 | {hw_tot} |"
    )
    return "\n".join(lines)


def fig15(run: dict, res: list[dict], path) -> Path | None:
    """Policy means of the typical lane per radius, grey scale, one panel per R_desired."""
    radii = sorted({r["R_desired"] for r in res})
    panels = []
    for R in radii:
        g = [r for r in res if r["R_desired"] == R]
        lane = typical_lane(g)
        src, what = latest_snapshot(run["dir"], lane)
        if src is not None:
            z = read_npz(src, "policy snapshot")
            panels.append((R, lane, what, int(z["trial"]), z["grid_roll"], z["grid_pitch"], z["mu_grid"]))
    if not panels:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels), 3.0), squeeze=False)
    for ax, (R, lane, what, n, roll, pitch, mu) in zip(axes[0], panels):
        im = ax.pcolormesh(roll, pitch, mu.T, cmap="gray", shading="auto")
        fig.colorbar(im, ax=ax, label="policy mean mu (dimensionless)")
        ax.set_title(f"R_desired {R:g} m: lane {lane}, {what} ({n} trials)", fontsize=7)
        ax.set_xlabel("roll rate (rad/s)")
        ax.set_ylabel("pitch rate (rad/s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def write_report(run_dir, transfer_path=None) -> Path:
    """Write run_dir/table2.md and fig15.png; return the report path."""
    run = load_run(run_dir)
    res = turning_results(run)
    if not res:
        raise ValueError(f"{run_dir}: no turning lanes (every lane has R_desired = inf)")
    transfer = json.loads(Path(transfer_path).read_text()) if transfer_path else None
    hw = hardware_from_transfer(transfer, res)
    d = run["dir"]
    f15 = fig15(run, res, d / "fig15.png")
    n_stopped = sum(bool(r["stopped"]) for r in res)
    lines = [
        f"# Table 2 (turning walk): sweep `{run['sweep']['name']}`",
        "",
        f"{len(res)} turning lanes, {n_stopped} stopped; {sum(r['trials'] for r in res)} trials logged.",
        "",
    ]
    lines += progress.warning_lines(run)
    if n_stopped < len(res):
        lines += ["**The run is not complete**: lanes still running count with the trials they have so far.", ""]
    lines += [
        "## Table 2, ours beside the paper's",
        "",
        table2_markdown(res, hw),
        "",
        "Success: 20 successive trials without a fall (sec. 4.2); mean trials over the successful "
        "experiments. Intervals: Wilson (rate), Student t (mean). Hardware proxy: cpgjax/proxy.py, "
        "a lane transfers when one of its snapshots walks 3 m on it without falling.",
        "",
        "## Per experiment",
        "",
        "| lane | experiment | R_desired | trials run | trials to success | falls | final speed (m/s) | "
        "final walks | speed milestone | proxy: first walking snapshot (trial) |",
        "|" + "---|" * 10,
    ]
    for r in res:
        walks = {None: "—", True: "yes", False: "no"}[r["final_walks"]]
        h = "—" if r["lane"] not in hw else _f(hw[r["lane"]]) if hw[r["lane"]] is not None else "none"
        lines.append(
            f"| {r['lane']} | {r['experiment']} | {r['R_desired']:g} | "
            f"{r['trials']} | {_f(r['success_trial'])} | "
            f"{r['falls']} | {_f(r['final_speed'], '{:.3f}')} | {walks} | {_f(r['milestone'])} | {h} |"
        )
    lines.append("")
    if f15 is not None:
        lines += ["## Fig. 15", "", f"Learned policy mean per radius (typical lane): ![fig15]({f15.name})", ""]
    lines += progress.how_it_ran(d, len(run["sweep"]["lanes"]), run["runs"])
    return write_text(d / "table2.md", "\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.table2", description=__doc__.split("\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--transfer", help="transfer.json of `cpgjax evaluate --what transfer --run RUN_DIR`")
    a = ap.parse_args(argv)
    print(f"wrote {write_report(a.run_dir, a.transfer)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
