"""Figs 16-17 of Endo et al. (2008): online learning from an initial policy (sec. 4.6), from a
run directory of e.g. sweeps/proxy_online.toml.

    python -m analysis.online RUN_DIR        (RUN_DIR/online.md, fig16.png, fig17.png)

Fig. 16 (straight lanes, R_desired = inf) and Fig. 17 (circular lanes): the accumulated reward
per trial and its 20-trial running average, one panel per lane. The table answers the paper's
question, "does it improve within 200 trials": per lane, the mean accumulated reward and the falls
over the first and the last 20 trials, and the change. Reads only the run directory's files.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from analysis.figures import _curve, _plt
from analysis.rundata import RUNNING, load_run, write_text


def lane_rows(run: dict) -> list[dict]:
    """Per lane: experiment, R_desired, trials, first/last RUNNING-trial mean return and falls."""
    out = []
    for ln in run["sweep"]["lanes"]:
        rows = run["trials"][ln["lane"]]
        ret = np.array([r["return"] for r in rows])
        fell = np.array([r["fell"] for r in rows], bool)
        n = min(RUNNING, len(rows))
        out.append(
            {
                "lane": ln["lane"],
                "experiment": ln["experiment"],
                "seed": ln["seed"],
                "R_desired": float(ln["params"].get("env.mapper.R_desired", math.inf)),
                "trials": len(rows),
                "first_mean": float(ret[:n].mean()) if n else math.nan,
                "last_mean": float(ret[-n:].mean()) if n else math.nan,
                "first_falls": int(fell[:n].sum()),
                "last_falls": int(fell[-n:].sum()),
            }
        )
    return out


def _figure(run: dict, lanes: list[int], title: str, path: Path) -> Path | None:
    if not lanes:
        return None
    plt = _plt()
    cols = min(len(lanes), 5)
    nrow = math.ceil(len(lanes) / cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(2.8 * cols, 2.2 * nrow), squeeze=False, sharey=True)
    for ax in axes.ravel()[len(lanes) :]:
        ax.axis("off")
    for lane, ax in zip(lanes, axes.ravel()):
        ln = run["sweep"]["lanes"][lane]
        _curve(ax, run["trials"][lane], f"lane {lane} (seed {ln['seed']})", label_size=6)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def write_report(run_dir) -> Path:
    """RUN_DIR/online.md with the per-lane table, and fig16.png / fig17.png."""
    run = load_run(run_dir)
    d = run["dir"]
    rows = lane_rows(run)
    straight = [r["lane"] for r in rows if math.isinf(r["R_desired"])]
    circle = [r["lane"] for r in rows if math.isfinite(r["R_desired"])]
    f16 = _figure(run, straight, "Fig. 16: online learning, straight walking", d / "fig16.png")
    f17 = _figure(run, circle, "Fig. 17: online learning, circular walking", d / "fig17.png")
    lines = [
        f"# Online learning from an initial policy (sec. 4.6, Figs 16-17): sweep `{run['sweep']['name']}`",
        "",
        run["sweep"].get("description", ""),
        "",
        f"| lane | experiment | seed | trials | mean accumulated reward, first {RUNNING} | last {RUNNING} "
        f"| change | falls, first {RUNNING} | last {RUNNING} |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['lane']} | {r['experiment']} | {r['seed']} | {r['trials']} | "
            f"{r['first_mean']:.3f} | {r['last_mean']:.3f} | {r['last_mean'] - r['first_mean']:+.3f} | "
            f"{r['first_falls']} | {r['last_falls']} |"
        )
    lines.append("")
    for name, f in (("Fig. 16 (straight)", f16), ("Fig. 17 (circle)", f17)):
        if f is not None:
            lines += [f"{name}: ![{f.stem}]({f.name})", ""]
    return write_text(d / "online.md", "\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    args = ap.parse_args(argv)
    print(f"wrote {write_report(args.run_dir)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
