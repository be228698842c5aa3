"""One factor at a time: Table 1 or 2 learned with each documented deviation from the paper set another way.

    python -m analysis.ablation run [SETTING ...] --out runs/ablation [--table 1|2] [--processes N] [--seeds 5]
    python -m analysis.ablation report runs/ablation [--out reports/fidelity_ablation.md]
    python -m analysis.ablation list [--table 1|2]

Every setting of Table 1 is sweeps/table1_straight.toml (27 experiments over k_S), of Table 2
sweeps/table2_turning.toml (45 experiments, 15 at each R_desired, k_S = 10), with `--seeds`
replicates per experiment under one protocol, ours changed in one factor (`SETTINGS`; a setting's
Table 2 overrides where they differ from its Table 1 ones, and the tables it applies to). One
`--out` directory holds one table's settings. The protocol (`PROTOCOL`)
stops a lane at its success (20 successive fall-free trials: trials to success, and the policy at
success in its final snapshot) or gives up at 250 trials, the cut rule of reports/table1.md, so
that a setting costs minutes on a few cores; reports/fidelity_protocol.md measures what the
paper's 5,000-trial give-up adds. Each setting is a `cpgjax sweep` run directory, OUT/SETTING,
run on the native backend in a subprocess (rerun the command to resume a cut one).

`report` reads the run directories only (or, where a setting has none, its lanes file
SETTING.csv: `report --lanes DIR` writes them, one row per lane, so that the tables can be made
again from a few kilobytes); a run directory that is not complete is left out and named. Per
setting and k_S (Table 1) or R_desired (Table 2): successes with the Wilson 95 % interval, mean
trials to success with the Student-t interval (analysis/rundata.py), the share of falls among
the first 10 trials (how hard the task is at the start), the median sigma at success (eq 33,
sigmoid(w_sigma), in trials.csv), the median RMS of the policy mean's weights w_mu at success (the
learned feedback gain, a5 units before eq 15's bound), how many policies at success walk their
`eval_trials` noise-free trials (the mean policy) and how many lanes stopped diverged.
Settings whose intervals of success rate or of mean trials miss the baseline's are marked.
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from analysis.rundata import lane_results, load_run, mean_ci, read_runs, wilson, write_text
from cpgjax.numpy_controller import NativeEnv, run_policy
from cpgjax.policy import Policy

ROOT = Path(__file__).resolve().parent.parent
TABLE1 = "sweeps/table1_straight.toml"
TABLE2 = "sweeps/table2_turning.toml"

# The shared protocol: a lane stops at success or after 250 trials without one (the cut give-up).
PROTOCOL = ("trial.trials_after_success=0", "trial.max_trials_without_success=250")
FIRST_TRIALS = 10  # the start's difficulty: falls among a lane's first this many trials


class Setting(NamedTuple):
    """One ablation point: what it changes (text), its Table 1 sweep file and `--set` overrides, its
    Table 2 overrides (None: the Table 1 ones) and the tables it applies to."""

    what: str
    file: str = TABLE1
    sets: tuple[str, ...] = ()
    sets2: tuple[str, ...] | None = None
    tables: tuple[int, ...] = (1, 2)

    def sweep(self, table: int) -> tuple[str, tuple[str, ...]]:
        """(sweep file, `--set` overrides) of this setting in Table `table` (ValueError: not one of
        its tables)."""
        if table not in self.tables:
            raise ValueError(f"this setting applies to Table {' and '.join(map(str, self.tables))} only, not {table}")
        if table == 1:
            return self.file, self.sets
        return TABLE2, self.sets if self.sets2 is None else self.sets2


SETTINGS: dict[str, Setting] = {
    "base": Setting("ours: rate_scale 0.1, h_ER 0.2, fall = pelvis under 0.17 m or tilted 0.5 rad, V = 0 at a fall"),
    "rate_1.0": Setting("learning rates as printed (rate_scale 1.0)", sets=("learner.rate_scale=1.0",)),
    "rate_0.3": Setting("rate_scale 0.3", sets=("learner.rate_scale=0.3",)),
    "rate_0.03": Setting("rate_scale 0.03", sets=("learner.rate_scale=0.03",)),
    "rates_per_kS": Setting(
        "rate_scale 0.1 / max(1, k_S) (Table 2, k_S = 10: 0.01)",
        file="sweeps/table1_rates_per_kS.toml",
        sets2=("learner.rate_scale=0.01",),
    ),
    "sigma0_0.25": Setting("initial sigma 0.25 (w_sigma0 = -1.0986)", sets=("trial.w_sigma0=-1.0986",)),
    "sigma0_0.75": Setting("initial sigma 0.75 (w_sigma0 = 1.0986)", sets=("trial.w_sigma0=1.0986",)),
    "h_ER_0.3": Setting("extensor response h_ER 0.3", sets=("env.feedback.h_ER=0.3",)),
    "h_ER_0.4": Setting("extensor response h_ER 0.4 (the paper's)", sets=("env.feedback.h_ER=0.4",)),
    "kS_1": Setting(
        "Table 2 at k_S = 1 (the paper does not give Table 2's k_S; ours 10)", sets2=("reward.k_S=1.0",), tables=(2,)
    ),
    "fall_paper": Setting(
        "the paper's fall rule alone: a trial ends where eq 29's r <= -1 (reward.fall_on_reward 1; the"
        " robot's height and tilt rules off: fall_height 0, fall_tilt 1.5 rad)",
        sets=("reward.fall_on_reward=1", "env.robot.fall_height=0.0", "env.robot.fall_tilt=1.5"),
    ),
    "terminal_-1": Setting("V = -1 at a fall (learner.terminal_value)", sets=("learner.terminal_value=-1.0",)),
    "physics_2ms": Setting("MuJoCo timestep 2 ms (ours 4 ms)", sets=("sweep.physics_dt=0.002",)),
    "a5_max_1": Setting("a5_max 1 (eq 15's bound; ours 2)", sets=("env.feedback.a5_max=1.0",)),
    "a5_max_4": Setting("a5_max 4", sets=("env.feedback.a5_max=4.0",)),
    "ngnet_wide": Setting("NGnet bases twice as wide (overlap 0.5)", sets=("ngnet.overlap=0.5",)),
    "ngnet_narrow": Setting("NGnet bases half as wide (overlap 2)", sets=("ngnet.overlap=2.0",)),
    "switch_1_2": Setting(
        "switch time U(1, 2) s (ours U(2, 4))", sets=("trial.switch_min=1.0", "trial.switch_max=2.0")
    ),
}


def sweep_command(name: str, out: Path, seeds: int, processes: int | None, table: int = 1) -> list[str]:
    """The `cpgjax sweep` command line of setting `name` in Table `table` into OUT/name (KeyError:
    unknown name; ValueError: a table the setting does not apply to)."""
    file, own = SETTINGS[name].sweep(table)
    sets = [f"sweep.seeds={seeds}", *PROTOCOL, *own]
    cmd = [sys.executable, "-m", "cpgjax.cli", "sweep", str(ROOT / file), "--backend", "native", "--quiet"]
    cmd += ["--out", str(out / name)] + (["--processes", str(processes)] if processes else [])
    for item in sets:
        cmd += ["--set", item]
    return cmd


# ---------------------------------------------------------------- the report
class Cell(NamedTuple):
    """One (setting, group) cell (`group`: a k_S of Table 1 or an R_desired of Table 2): per-lane
    trials to success (None: none), falls in the first trials, sigma and RMS w_mu at success,
    whether each evaluated policy at success walks, and whether each lane diverged."""

    trials: list
    early_falls: list
    sigma: list
    gain: list
    walks: list
    diverged: list


def _final_weights(run_dir: Path, lane: int) -> tuple[np.ndarray, float] | None:
    """(w_mu as float64, w_sigma) of the lane's final snapshot (the policy at success here), or None
    without one."""
    path = run_dir / "snapshots" / f"lane_{lane:03d}" / "final.npz"
    if not path.exists():
        return None
    with np.load(path) as z:
        return z["w_mu"].astype(np.float64), float(z["w_sigma"])


def _rms_w_mu(run_dir: Path, lane: int) -> float:
    w = _final_weights(run_dir, lane)
    return math.nan if w is None else float(np.sqrt(np.mean(np.square(w[0]))))


LANE_COLUMNS = ("lane", "k_S", "R_desired", "success_trial", "early_falls", "sigma", "rms_w_mu", "walks", "diverged")


def lane_rows(run_dir) -> list[dict]:
    """One row per lane (or team) of run directory `run_dir` (LANE_COLUMNS): its k_S and R_desired
    (inf: straight walking), trials to success (None: none), the share of falls in its first
    FIRST_TRIALS trials, and at success sigma, the RMS of w_mu (final snapshot; NaN without one) and
    whether the policy walked its noise-free evaluation trials (None: not evaluated or no success)."""
    d = Path(run_dir)
    run = load_run(d)
    out = []
    for r in lane_results(run):
        rows = run["trials"][r["lane"]]
        first = rows[:FIRST_TRIALS]
        ok = r["success_trial"] is not None
        out.append(
            {
                "lane": r["lane"],
                "k_S": r["k_S"],
                "R_desired": r["R_desired"],
                "success_trial": r["success_trial"],
                "early_falls": sum(x["fell"] for x in first) / max(1, len(first)),
                "sigma": rows[r["success_trial"] - 1]["sigma"] if ok else math.nan,
                "rms_w_mu": _rms_w_mu(d, r["lane"]) if ok else math.nan,
                "walks": r["final_walks"] if ok else None,
                "diverged": bool(r["diverged"]),
            }
        )
    return out


def write_lanes(rows: list[dict], path) -> Path:
    """`lane_rows` as CSV (empty cells for None), written whole."""
    lines = [",".join(LANE_COLUMNS)]
    for r in rows:
        cells_ = ("" if r[k] is None else str(int(r[k]) if isinstance(r[k], bool) else r[k]) for k in LANE_COLUMNS)
        lines.append(",".join(cells_))
    return write_text(path, "\n".join(lines) + "\n")


def read_lanes(path) -> list[dict]:
    """A `write_lanes` file back as `lane_rows` (ValueError on a header other than LANE_COLUMNS)."""
    with open(path, newline="") as f:
        rd = csv.DictReader(f)
        if tuple(rd.fieldnames or ()) != LANE_COLUMNS:
            raise ValueError(f"{path}: expected the columns {','.join(LANE_COLUMNS)}, got {rd.fieldnames}")
        return [
            {
                "lane": int(r["lane"]),
                "k_S": float(r["k_S"]),
                "R_desired": float(r["R_desired"]),
                "success_trial": int(r["success_trial"]) if r["success_trial"] else None,
                "early_falls": float(r["early_falls"]),
                "sigma": float(r["sigma"]),
                "rms_w_mu": float(r["rms_w_mu"]),
                "walks": bool(int(r["walks"])) if r["walks"] else None,
                "diverged": bool(int(r["diverged"])),
            }
            for r in rd
        ]


def group(row: dict) -> tuple[int, float]:
    """A lane row's cell: (1, k_S) for straight walking (Table 1), (2, R_desired) for turning (Table
    2, whose k_S a setting changes for every lane alike)."""
    return (1, row["k_S"]) if math.isinf(row["R_desired"]) else (2, row["R_desired"])


def group_label(g: tuple[int, float]) -> str:
    return f"k_S = {g[1]:g}" if g[0] == 1 else f"R = {g[1]:g} m"


def cells(rows: list[dict]) -> dict[tuple[int, float], Cell]:
    """`group` -> the Cell of a setting's `lane_rows`."""
    out: dict[tuple[int, float], Cell] = {}
    for r in rows:
        c = out.setdefault(group(r), Cell([], [], [], [], [], []))
        c.trials.append(r["success_trial"])
        c.early_falls.append(r["early_falls"])
        c.diverged.append(r["diverged"])
        if r["success_trial"] is not None:
            c.sigma.append(r["sigma"])
            c.gain.append(r["rms_w_mu"])
            if r["walks"] is not None:
                c.walks.append(r["walks"])
    return out


def unfinished(root) -> list[str]:
    """Settings under `root` whose run directory is not complete (still running, or cut: its last
    run.json entry is not `complete`); the report leaves them out, as their unfinished lanes would
    count as failures."""
    root = Path(root)
    return [
        n
        for n in SETTINGS
        if (root / n / "sweep.json").exists() and not (read_runs(root / n) or [{}])[-1].get("complete")
    ]


def settings_found(root) -> dict[str, list[dict]]:
    """Setting -> lane rows of every complete setting under `root`: a run directory root/SETTING
    (`unfinished` ones left out), else a lanes file root/SETTING.csv (`write_lanes`), in SETTINGS
    order."""
    root = Path(root)
    skip = set(unfinished(root))
    found = {}
    for n in SETTINGS:
        if (root / n / "sweep.json").exists():
            if n not in skip:
                found[n] = lane_rows(root / n)
        elif (root / f"{n}.csv").exists():
            found[n] = read_lanes(root / f"{n}.csv")
    return found


def _pool(cs: dict[tuple[int, float], Cell]) -> Cell:
    return Cell(*([x for c in cs.values() for x in getattr(c, f)] for f in Cell._fields))


def _rate(c: Cell) -> tuple[int, int, float, float]:
    k = sum(t is not None for t in c.trials)
    return (k, len(c.trials), *wilson(k, len(c.trials)))


def _mean(c: Cell) -> tuple[float, float, float]:
    t = [x for x in c.trials if x is not None]
    return mean_ci(t) if t else (math.nan, math.nan, math.nan)


def _apart(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return not any(math.isnan(x) for x in (*a, *b)) and (a[1] < b[0] or b[1] < a[0])


def _fmt_mean(m: tuple[float, float, float]) -> str:
    if math.isnan(m[0]):
        return "—"
    return f"{m[0]:.0f}" + ("" if math.isnan(m[1]) else f" [{m[1]:.0f}, {m[2]:.0f}]")


def _avg(xs, fmt: str) -> str:
    xs = [x for x in xs if not math.isnan(x)]
    return fmt.format(float(np.mean(xs))) if xs else "—"


def _median(xs, fmt: str) -> str:
    """The median: a few lanes succeed with weights thousands of times the others' (a saturated a5)."""
    xs = [x for x in xs if not math.isnan(x)]
    return fmt.format(float(np.median(xs))) if xs else "—"


def summary_row(name: str, c: Cell, base: Cell | None) -> str:
    """One markdown row: successes [CI], mean trials [CI], early falls, sigma, |w_mu|, walks, diverged."""
    k, n, lo, hi = _rate(c)
    m = _mean(c)
    mark_r = mark_m = ""
    if base is not None and name != "base":
        mark_r = " **≠**" if _apart((lo, hi), _rate(base)[2:]) else ""
        mark_m = " **≠**" if _apart(m[1:], _mean(base)[1:]) else ""
    walks = f"{sum(c.walks)}/{len(c.walks)}" if c.walks else "—"
    return (
        f"| {k}/{n} [{lo:.2f}, {hi:.2f}]{mark_r} | {_fmt_mean(m)}{mark_m} | {_avg(c.early_falls, '{:.0%}')} | "
        f"{_median(c.sigma, '{:.3f}')} | {_median(c.gain, '{:.3f}')} | {walks} | {sum(c.diverged)} |"
    )


def report_markdown(root) -> str:
    """The ablation tables of every setting found under `root` (a directory of OUT/SETTING runs)."""
    found = {n: cells(rows) for n, rows in settings_found(root).items()}
    cut = unfinished(root)
    if not found:
        what = f"only unfinished runs ({', '.join(cut)})" if cut else "no run directory or lanes file of a setting"
        raise FileNotFoundError(f"{root}: {what} ({', '.join(SETTINGS)})")
    base = found.get("base")
    cols = (
        "successes [95% CI]",
        "mean trials to success [95% CI]",
        "falls in trials 1-10",
        "sigma at success (median)",
        "RMS w_mu at success (median)",
        "policy at success walks, no noise",
        "lanes diverged",
    )
    lines = [
        "## All lanes pooled",
        "",
        "| setting | what | " + " | ".join(cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    for n, cs in found.items():
        lines.append(f"| `{n}` | {SETTINGS[n].what} {summary_row(n, _pool(cs), base and _pool(base))}")
    lines += [
        "",
        "## Per k_S (Table 1) or R_desired (Table 2)",
        "",
        "Successes / mean trials to success [95 % intervals]; ≠: an interval misses the baseline's.",
        "",
    ]
    ks_all = sorted({k for cs in found.values() for k in cs})
    lines.append("| setting | " + " | ".join(group_label(k) for k in ks_all) + " |")
    lines.append("|---|" + "---|" * len(ks_all))
    for n, cs in found.items():
        row = []
        for k in ks_all:
            c = cs.get(k)
            if c is None:
                row.append("—")
                continue
            s, t, lo, hi = _rate(c)
            m = _mean(c)
            mk = ""
            if base is not None and n != "base" and k in base:
                b = base[k]
                mk = " ≠" if _apart((lo, hi), _rate(b)[2:]) or _apart(m[1:], _mean(b)[1:]) else ""
            row.append(f"{s}/{t} / {_fmt_mean(m)}{mk}")
        lines.append(f"| `{n}` | " + " | ".join(row) + " |")
    lines += ["", "## Sigma and RMS w_mu at success (medians), per k_S or R_desired", ""]
    lines.append("| setting | " + " | ".join(group_label(k) for k in ks_all) + " |")
    lines.append("|---|" + "---|" * len(ks_all))
    for n, cs in found.items():
        row = [
            "—" if k not in cs else f"{_median(cs[k].sigma, '{:.2f}')} / {_median(cs[k].gain, '{:.2f}')}"
            for k in ks_all
        ]
        lines.append(f"| `{n}` | " + " | ".join(row) + " |")
    if cut:
        lines += ["", f"Left out, not complete (rerun `run` to finish them): {', '.join(f'`{n}`' for n in cut)}."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- mu or sigma?
# (w_mu, w_sigma) variants of a policy at success: learned, its mean with the initial spread, mu = 0
# with the learned spread, and the start (mu = 0, sigma = 0.5)
VARIANTS = ("learned", "learned_mu_sigma0.5", "mu0_learned_sigma", "mu0_sigma0.5")


def noise_check(run_dir, template, walks: int = 4, seed: int = 0) -> list[dict]:
    """Whether success came from the learned mean or from the shrunken spread: every successful
    lane's policy at success (its final snapshot, stopped at success) walked `walks` times in native
    MuJoCo with exploration noise (eq 17, as in learning; 20 s after a 3 s start-up,
    `numpy_controller.run_policy`) in each of VARIANTS, counting falls.

    template: a `cpgjax.policy.Policy` exported from the same run (`cpgjax export RUN --lane N
    --final`): its model and parameters, with each lane's w_mu and w_sigma put in (the lanes of one
    setting differ only in k_S and seed, which a walk without learning does not read). Walk i of
    every lane and variant uses numpy Generator seed + i. Returns one dict per lane: lane, k_S,
    sigma at success, walks, {variant: falls} and {variant: mean distance after the switch, m}."""
    run_dir = Path(run_dir)
    rows = lane_rows(run_dir)
    if any(math.isfinite(r["R_desired"]) for r in rows):
        raise ValueError(f"{run_dir}: the noise check walks straight lanes (Table 1) only; this run has turning lanes")
    env = NativeEnv(template)
    out = []
    for r in rows:
        if r["success_trial"] is None:
            continue
        w = _final_weights(run_dir, r["lane"])
        if w is None:
            raise FileNotFoundError(f"{run_dir}: lane {r['lane']} succeeded but saved no final.npz")
        w_mu, w_sigma = w
        falls, distance = {}, {}
        for v in VARIANTS:
            pol = copy.copy(template)
            pol.w_mu = w_mu if v.startswith("learned") else np.zeros_like(w_mu)
            pol.w_sigma = w_sigma if v.endswith("learned_sigma") or v == "learned" else 0.0
            res = [run_policy(pol, rng=np.random.default_rng(seed + i), env=env) for i in range(walks)]
            falls[v] = sum(x.fell for x in res)
            distance[v] = float(np.mean([x.distance for x in res]))
        row = {"lane": r["lane"], "k_S": r["k_S"], "sigma": r["sigma"], "walks": walks}
        out.append({**row, "falls": falls, "distance": distance})
    return out


def noise_markdown(rows: list[dict]) -> str:
    """Falls / walks per k_S and variant, over the successful lanes of `noise_check`."""
    lines = ["| k_S | lanes | " + " | ".join(VARIANTS) + " |", "|---|---|" + "---|" * len(VARIANTS)]
    for ks in [*sorted({r["k_S"] for r in rows}), None]:
        g = [r for r in rows if ks is None or r["k_S"] == ks]
        n = sum(r["walks"] for r in g)
        cells_ = " | ".join(f"{sum(r['falls'][v] for r in g)}/{n}" for v in VARIANTS)
        lines.append(f"| {'**all**' if ks is None else f'{ks:g}'} | {len(g)} | {cells_} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.ablation", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="learn the settings (all by default), one run directory each")
    r.add_argument("settings", nargs="*", help=f"names (default all): {', '.join(SETTINGS)}")
    r.add_argument("--out", type=Path, required=True, help="directory of the settings' run directories")
    r.add_argument("--table", type=int, choices=(1, 2), default=1, help="Table 1 (default) or Table 2")
    r.add_argument("--seeds", type=int, default=5, help="replicates per experiment (default 5)")
    r.add_argument("--processes", type=int, default=None, help="native worker processes (default: all cores)")
    rep = sub.add_parser("report", help="the ablation tables from OUT's run directories")
    rep.add_argument("root", type=Path)
    rep.add_argument("--out", type=Path, default=None, help="write the tables here (markdown) as well")
    rep.add_argument("--lanes", type=Path, default=None, help="write each setting's lane rows here as SETTING.csv")
    nz = sub.add_parser("noise", help="mu or sigma: the policies at success walked with noise (noise_check)")
    nz.add_argument("run_dir", type=Path)
    nz.add_argument("--template", type=Path, required=True, help="a policy file exported from the run")
    nz.add_argument("--walks", type=int, default=4, help="noisy walks per lane and variant (default 4)")
    nz.add_argument("--out", type=Path, required=True, help="write the rows here (JSON)")
    ls = sub.add_parser("list", help="the settings and what each changes")
    ls.add_argument("--table", type=int, choices=(1, 2), default=None, help="only the settings of this table")
    args = p.parse_args(argv)
    if args.cmd == "list":
        for n, s in SETTINGS.items():
            if args.table is None or args.table in s.tables:
                print(f"{n:18s} {s.what}" + ("" if s.tables == (1, 2) else f" [Table {s.tables[0]} only]"))
        return 0
    if args.cmd == "noise":
        try:
            rows = noise_check(args.run_dir, Policy.load(args.template), args.walks)
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(f"python -m analysis.ablation: {e}") from None
        write_text(args.out, json.dumps(rows, indent=1) + "\n")
        print(noise_markdown(rows), end="")
        return 0
    if args.cmd == "run":
        bad = [n for n in args.settings if n not in SETTINGS]
        if bad:
            raise SystemExit(f"python -m analysis.ablation: unknown setting(s) {bad}; known: {', '.join(SETTINGS)}")
        names = args.settings or [n for n, s in SETTINGS.items() if args.table in s.tables]
        other = [n for n in names if args.table not in SETTINGS[n].tables]
        if other:
            raise SystemExit(f"python -m analysis.ablation: {other} do not apply to Table {args.table}")
        for n in names:
            print(f"== {n}: {SETTINGS[n].what}", flush=True)
            rc = subprocess.call(sweep_command(n, args.out, args.seeds, args.processes, args.table))
            if rc:
                return rc
        return 0
    try:
        text = report_markdown(args.root)
        if args.lanes is not None:
            args.lanes.mkdir(parents=True, exist_ok=True)
            for n, rows in settings_found(args.root).items():
                write_lanes(rows, args.lanes / f"{n}.csv")
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"python -m analysis.ablation: {e}") from None
    print(text, end="")
    if args.out is not None:
        write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
