"""Figures and markdown tables from the JSON outputs of `cpgjax evaluate` (cpgjax/evaluate.py).

Reads only the result dictionaries (OUT/<what>.json); imports nothing from the engine.

- velocity (Fig. 12): steady speed per policy against k_S (or the reference gain k), linear fit;
- stability (Fig. 13): return map d_{n+1} against d_n with the fixed point, the identity and the
  least-squares line, eigenvalue beside the paper's -0.0101;
- slope (sec. 4.2): lanes walking 3 m per inclination, the walkable range beside +3 / -4 deg;
- transfer (Tables 1-2, hardware columns): per experiment, which policies walk 3 m on the proxy;
- turning-paths (Fig. 14): centre-of-mass paths against the desired circles, fitted radii;
- robustness (native MuJoCo, cpgjax/native/perturb.py): per perturbation and level, the fall rate
  and distance of the learned policies pooled per k_S beside the start-up controller and mu = 0,
  their speed, lateral drift and heading change, and the range of levels walked without a fall.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from cpgjax import sweep as sweep_mod


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load(path) -> dict:
    return json.loads(Path(path).read_text())


def _f(x, fmt="{:.3f}") -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)


# ---------------------------------------------------------------- figures
def figure(res: dict, path) -> Path:
    """Write the figure of one evaluation result to `path` (PNG) and return it."""
    plt = _plt()
    what = res["what"]
    if what == "robustness":
        return _robustness_figure(plt, res, path)
    fig, ax = plt.subplots(figsize=(4.6, 3.6))
    if what == "velocity":
        rows = [r for r in res["rows"] if r["x"] is not None]
        ok = [r for r in rows if r["speed"] is not None]
        ax.plot([r["x"] for r in ok], [r["speed"] for r in ok], "o", color="k", label="policy")
        fell = [r for r in rows if r["speed"] is None]
        if fell:
            ax.plot([r["x"] for r in fell], [0.0] * len(fell), "x", color="tab:red", label="fell")
        if res.get("fit"):
            xs = np.linspace(min(r["x"] for r in rows), max(r["x"] for r in rows), 10)
            f = res["fit"]
            ax.plot(
                xs,
                f["slope"] * xs + f["intercept"],
                "-",
                color="0.4",
                label=f"fit {f['slope']:.4f} x + {f['intercept']:.3f} (R² {f['r2']:.2f})",
            )
        ax.axhline(0.075, ls=":", color="0.6", label="intrinsic 0.075 m/s (sec. 4.3)")
        ax.set_xlabel("k_S (s/m)" if res["x_key"] == "k_S" else "reference gain k (s/rad; mu = k x roll rate)")
        ax.set_ylabel(f"mean speed over {res['window_s']:g} s (m/s)")
        ax.legend(fontsize=6)
    elif what == "stability":
        p = res["pairs"]
        dn, dn1 = np.array([q["d_n"] for q in p]), np.array([q["d_n1"] for q in p])
        ds = res["d_star"]
        ax.plot(dn, dn1, "o", ms=3, color="k", label=f"{len(p)} perturbations")
        lo, hi = min(dn.min(), dn1.min(), ds) - 0.005, max(dn.max(), dn1.max(), ds) + 0.005
        ax.plot([lo, hi], [lo, hi], "-", color="0.7", lw=0.8, label="identity")
        xs = np.array([lo, hi])
        ax.plot(
            xs,
            ds + res["eigenvalue"] * (xs - ds),
            "-",
            color="tab:blue",
            label=f"least squares, eigenvalue {res['eigenvalue']:+.3f}",
        )
        ax.plot([ds], [ds], "o", mfc="white", mec="k", ms=7, label=f"fixed point {ds * 1000:.1f} mm")
        ax.set_xlabel("d_n: step length after the perturbation (m)")
        ax.set_ylabel("d_n+1: next step length (m)")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal")
        ax.legend(fontsize=6)
    elif what == "slope":
        rows = res["rows"]
        s = [r["slope_deg"] for r in rows]
        ax.bar(s, [r["walked"] / r["lanes"] for r in rows], width=0.8, color="0.5")
        lo, hi = res["paper_range_deg"]
        ax.axvspan(lo - 0.5, hi + 0.5, color="tab:green", alpha=0.12, label=f"paper (hardware): {hi:+d} to {lo:+d} deg")
        ax.set_xlabel("floor inclination (deg, > 0 uphill)")
        ax.set_ylabel(f"fraction of lanes walking {res['distance_m']:g} m")
        ax.set_ylim(0, 1.05)
        ax.legend(fontsize=6)
    elif what == "transfer":
        names = list(res["experiments"])
        for j, n in enumerate(names):
            ps = res["experiments"][n]["policies"]
            for i, q in enumerate(ps):
                ax.plot(i, j, "o" if q["walked"] else "x", color="tab:green" if q["walked"] else "tab:red", ms=5)
        ax.set_yticks(range(len(names)), names, fontsize=6)
        ax.set_xlabel("policy in the series (index, in trial order)")
        ax.set_ylabel("experiment")
        ax.set_title(f"walks {res['distance_m']:g} m on the hardware proxy (o) or not (x)", fontsize=8)
    elif what == "turning-paths":
        for i, r in enumerate(res["rows"]):  # every path (a colour each, cycling after 10)
            c = f"C{i % 10}"
            xy = np.asarray(r["path"])
            ax.plot(
                xy[:, 0],
                xy[:, 1],
                "-",
                color=c,
                lw=1,
                label=f"R_desired {r['R_desired']:g} m: fit {_f(r.get('radius'), '{:.2f}')} m",
            )
            R = r["R_desired"]
            if R is not None:
                th = np.linspace(0, 2 * np.pi, 200)
                ax.plot(R * np.sin(th), -R + R * np.cos(th), ":", color=c, lw=0.8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("COM paths (solid) and desired circles from (0, 0) heading +x (dotted)", fontsize=7)
        ax.legend(fontsize=6)
    else:
        raise ValueError(f"unknown evaluation {what!r}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


# ---------------------------------------------------------------- tables
def markdown(res: dict) -> str:
    """A markdown table of one evaluation result, with the paper's number where it gives one."""
    what = res["what"]
    if what == "velocity":
        lines = [f"| policy | {res['x_key']} | mean speed (m/s) | fell at (s) | a5 rms |", "|---|---|---|---|---|"]
        for r in res["rows"]:
            lines.append(
                f"| {r['label']} | {_f(r['x'], '{:g}')} | {_f(r['speed'])} | {_f(r['fell_at'], '{:.2f}')} | "
                f"{_f(r['a5_rms'])} |"
            )
        f = res.get("fit")
        if f:
            lines += ["", f"Linear fit: speed = {f['slope']:.4f} x + {f['intercept']:.4f} m/s (R² {f['r2']:.3f})."]
        return "\n".join(lines)
    if what == "stability":
        return "\n".join(
            [
                "| quantity | ours | paper |",
                "|---|---|---|",
                f"| eigenvalue of the return map (through d*) | {res['eigenvalue']:+.4f} | "
                f"{res['paper_eigenvalue']:+.4f} |",
                f"| slope with a free intercept | {res['slope_free']:+.4f} | — |",
                f"| fixed point d* (mean of {res['n_fixed']} unperturbed steps) | {res['d_star'] * 1000:.2f} mm "
                f"(sd {res['d_star_std'] * 1000:.2f}) | — |",
                f"| perturbations used / lost / lanes fell | {res['n']} / {res['n_lost']} / {res['n_fell']} | 50 |",
            ]
        )
    if what == "slope":
        lines = ["| slope (deg) | walked 3 m / lanes | fell |", "|---|---|---|"]
        for r in res["rows"]:
            lines.append(f"| {r['slope_deg']:+g} | {r['walked']}/{r['lanes']} | {r['fell']} |")
        lo, hi = res["range_deg"]
        plo, phi = res["paper_range_deg"]
        rng = "none (level ground fails)" if lo is None else f"{hi:+g} to {lo:+g} deg"
        lines += ["", f"Walkable range (every lane walks): {rng}; paper (hardware): {phi:+d} to {plo:+d} deg."]
        return "\n".join(lines)
    if what == "transfer":
        lines = ["| experiment | policies | first walking 3 m on the proxy | its trial |", "|---|---|---|---|"]
        for n, e in res["experiments"].items():
            walked = "".join("o" if q["walked"] else "x" for q in e["policies"])
            lines.append(f"| {n} | {walked} | {e['first_label'] or '—'} | {_f(e['first_trial'], '{}')} |")
        lines += ["", "Proxy parameters:", "", "| parameter | nominal | proxy |", "|---|---|---|"]
        lines += [f"| {k} | {a:g} | {b:g} |" for k, a, b in res["proxy"]]
        return "\n".join(lines)
    if what == "turning-paths":
        lines = [
            "| R_desired (m) | fitted radius (m) | rms of fit (m) | turn | heading change (deg) | fell at (s) |",
            "|---|---|---|---|---|---|",
        ]
        for r in res["rows"]:
            lines.append(
                f"| {_f(r['R_desired'], '{:g}')} | {_f(r.get('radius'))} | {_f(r.get('rms'))} | "
                f"{r.get('turn', '—')} | {_f(r.get('heading_change_deg'), '{:.0f}')} | "
                f"{_f(r['fell_at'], '{:.2f}')} |"
            )
        return "\n".join(lines)
    if what == "robustness":
        return robustness_markdown(res)
    raise ValueError(f"unknown evaluation {what!r}")


def summary(res: dict) -> str:
    if res["what"] == "robustness":
        return robustness_totals(res) + "\n\n" + robustness_ranges(res)
    return markdown(res)


# ---------------------------------------------------------------- robustness
def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def robustness_groups(res: dict, by: str = "group") -> list[str]:
    """The rows of the tables in order: by "group", the learned policies by k_S, then the
    baselines; by "label", every controller (each policy alone) in the result's order."""
    if by == "label":
        return [c["label"] for c in res["controllers"]]
    learned = sorted(
        {
            (c["group"].startswith("reference"), c["k_S"], c["group"])
            for c in res["controllers"]
            if c["kind"] == "learned"
        }
    )
    rest = list(dict.fromkeys(c["group"] for c in res["controllers"] if c["kind"] != "learned"))
    return [g for *_, g in learned] + rest


def _stats(ws: list, policies: int) -> dict:
    falls = sum(w["fell"] for w in ws)
    return dict(
        walks=len(ws),
        policies=policies,
        falls=falls,
        fall_rate=falls / len(ws),
        distance=_mean(w["distance"] for w in ws),
        speed=_mean(w["speed"] for w in ws),
        lateral_drift=_mean(None if w["lateral_drift"] is None else abs(w["lateral_drift"]) for w in ws),
        heading_change_deg=_mean(None if w["heading_change_deg"] is None else abs(w["heading_change_deg"]) for w in ws),
    )


def robustness_cells(res: dict, by: str = "group") -> dict[tuple[str, str, float], dict]:
    """{(perturbation, row, level): statistics of the walks pooled over the row's controllers}
    (rows: `robustness_groups`): walks, policies, falls, fall_rate, distance and speed (means over
    every walk, a fall's up to the fall; m, m/s), lateral_drift and heading_change_deg (means of the
    absolute values over the walks that did not fall; m, deg; None if every walk fell)."""
    row = [c[by] for c in res["controllers"]]
    pooled: dict[tuple, list] = {}
    ctrls: dict[tuple, set] = {}
    for cell in res["cells"]:
        key = (cell["perturbation"], row[cell["controller"]], cell["level"])
        pooled.setdefault(key, []).extend(cell["walks"])
        ctrls.setdefault(key, set()).add(cell["controller"])
    return {key: _stats(ws, len(ctrls[key])) for key, ws in pooled.items()}


def fall_free_range(res: dict, name: str, group: str, cells: dict | None = None) -> tuple | None:
    """(lo, hi): the levels of perturbation `name` next to its nominal (the swept levels in order)
    at which no walk of row `group` fell; None when it falls at the nominal level or that is not swept."""
    cells = robustness_cells(res) if cells is None else cells
    levels = sorted(res["perturbations"][name]["levels"])
    nominal = res["perturbations"][name]["nominal"]
    if nominal not in levels or cells[(name, group, nominal)]["falls"]:
        return None
    i = j = levels.index(nominal)
    while i > 0 and not cells[(name, group, levels[i - 1])]["falls"]:
        i -= 1
    while j < len(levels) - 1 and not cells[(name, group, levels[j + 1])]["falls"]:
        j += 1
    return levels[i], levels[j]


def robustness_ranges(res: dict, by: str = "group") -> str:
    """Markdown: per row (`robustness_groups`), the fall-free range of every perturbation swept
    (`fall_free_range`)."""
    cells = robustness_cells(res, by)
    names = list(res["perturbations"])
    units = [res["perturbations"][n]["unit"] for n in names]
    lines = [
        "| controller | policies | " + " | ".join(f"{n} ({u})" for n, u in zip(names, units)) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for g in robustness_groups(res, by):
        row = []
        for n in names:
            r = fall_free_range(res, n, g, cells)
            row.append("falls at nominal" if r is None else f"{r[0]:g} to {r[1]:g}")
        npol = cells[(names[0], g, res["perturbations"][names[0]]["levels"][0])]["policies"]
        lines.append(f"| {g} | {npol} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def robustness_totals(res: dict, by: str = "group") -> str:
    """Markdown: per row, falls at the nominal robot and over every perturbed cell of the grid (each
    walk once), mean distance and speed over the perturbed walks."""
    row = [c[by] for c in res["controllers"]]
    nominal, perturbed = {}, {}
    for cell in res["cells"]:
        nom = cell["level"] == res["perturbations"][cell["perturbation"]]["nominal"]
        if nom and cell["controller"] in nominal.setdefault(row[cell["controller"]], {}):
            continue  # the nominal robot of every perturbation: the same walks, counted once
        where = nominal if nom else perturbed
        where.setdefault(row[cell["controller"]], {}).setdefault(cell["controller"], []).extend(cell["walks"])
    lines = [
        "| controller | policies | falls / walks, nominal | falls / walks, perturbed | fall rate, perturbed |"
        f" distance in {res['walk_time_s']:g} s, perturbed (m) | speed, perturbed (m/s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for g in robustness_groups(res, by):
        n = _stats([w for ws in nominal[g].values() for w in ws], len(nominal[g]))
        pw = [w for ws in perturbed.get(g, {}).values() for w in ws]
        if pw:
            p = _stats(pw, len(perturbed[g]))
            rest = (
                f"{p['falls']}/{p['walks']} | {p['fall_rate']:.2f} | {_f(p['distance'], '{:.2f}')} | {_f(p['speed'])}"
            )
        else:  # only the nominal level was swept
            rest = "— | — | — | —"
        lines.append(f"| {g} | {n['policies']} | {n['falls']}/{n['walks']} | {rest} |")
    return "\n".join(lines)


def robustness_markdown(res: dict) -> str:
    """Markdown: falls at nominal and perturbed (`robustness_totals`), the fall-free ranges per row
    and per policy (`robustness_ranges`), then per perturbation two tables (rows x levels): falls /
    walks and mean distance; speed, |lateral drift| and |heading change| (`robustness_cells`)."""
    cells = robustness_cells(res)
    groups = robustness_groups(res)
    T = res["walk_time_s"]
    parts = [
        "Falls at the nominal robot and over the perturbed cells:",
        "",
        robustness_totals(res),
        "",
        f"Levels walked without a fall by every policy of the row ({res['conditions']} start conditions each):",
        "",
        robustness_ranges(res),
        "",
        "The same for each policy alone:",
        "",
        robustness_ranges(res, by="label"),
    ]
    for name, p in res["perturbations"].items():
        levels = p["levels"]
        head = "| controller | " + " | ".join(f"{v:g}" for v in levels) + " |"
        rule = "|---|" + "---|" * len(levels)
        a, b = [head, rule], [head, rule]
        for g in groups:
            cs = [cells[(name, g, v)] for v in levels]
            fd = [f"{c['falls']}/{c['walks']} · {_f(c['distance'], '{:.2f}')}" for c in cs]
            a.append(f"| {g} | " + " | ".join(fd) + " |")
            b.append(
                f"| {g} | "
                + " | ".join(
                    f"{_f(c['speed'])} · {_f(c['lateral_drift'], '{:.2f}')} · {_f(c['heading_change_deg'], '{:.0f}')}"
                    for c in cs
                )
                + " |"
            )
        parts += [
            "",
            f"**{name}** ({p['unit']}; nominal {p['nominal']:g}): {p['doc']}.",
            "",
            f"Falls / walks · mean distance in {T:g} s (m):",
            "",
            *a,
            "",
            "Mean speed (m/s) · mean |lateral drift| (m) · mean |heading change| (deg), drift and heading"
            " over the walks that did not fall:",
            "",
            *b,
        ]
    return "\n".join(parts)


def _robustness_figure(plt, res: dict, path) -> Path:
    """Fall rate (top) and mean distance (bottom) against the level of each perturbation, one line
    per group: the learned policies by k_S (viridis), the start-up controller (black, dashed), mu = 0
    (grey, dotted)."""
    cells = robustness_cells(res)
    groups = robustness_groups(res)
    names = list(res["perturbations"])
    learned = [g for g in groups if g.startswith(("k_S", "reference"))]
    cmap = plt.get_cmap("viridis")
    style = {g: dict(color=cmap(i / max(1, len(learned) - 1)), ls="-", marker="o") for i, g in enumerate(learned)}
    for g in groups:
        if g not in style:
            dashed = g.startswith("start-up")
            style[g] = dict(color="k" if dashed else "0.55", ls="--" if dashed else ":", marker="s")
    fig, axes = plt.subplots(2, len(names), figsize=(3.0 * len(names), 5.6), squeeze=False)
    for j, n in enumerate(names):
        p = res["perturbations"][n]
        levels = sorted(p["levels"])
        for g in groups:
            cs = [cells[(n, g, v)] for v in levels]
            kw = dict(ms=3, lw=1.2, label=g, **style[g])
            axes[0, j].plot(levels, [c["fall_rate"] for c in cs], **kw)
            axes[1, j].plot(levels, [np.nan if c["distance"] is None else c["distance"] for c in cs], **kw)
        for ax in axes[:, j]:
            ax.axvline(p["nominal"], color="0.85", lw=0.8, zorder=0)
        axes[0, j].set_ylim(-0.03, 1.03)
        axes[0, j].set_title(n, fontsize=9)
        axes[1, j].set_xlabel(f"{n} ({p['unit']})", fontsize=8)
    axes[0, 0].set_ylabel("fall rate")
    axes[1, 0].set_ylabel(f"mean distance in {res['walk_time_s']:g} s (m)")
    axes[0, -1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle(
        f"native MuJoCo, deterministic policy mean, {res['conditions']} start conditions per policy and level",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def transfer_by_group(transfer: dict, sweep: dict, key: str = "reward.k_S", paper: dict | None = None) -> str:
    """The hardware column of Table 1 (key reward.k_S) or Table 2 (env.mapper.R_desired) on the proxy:
    per value of `key`, how many of the evaluated experiments (`cpgjax evaluate --what transfer --run`,
    experiments named "lane N (...)") have a snapshot walking 3 m on the proxy, and the mean trial of
    their first such snapshot. sweep: the run directory's sweep.json. paper: value -> (hardware
    successes, trials) to print beside."""
    by_lane = {ln["lane"]: ln for ln in sweep_mod.lane_entries(sweep)}
    groups: dict[float, list] = {}
    for name, e in transfer["experiments"].items():
        if not name.startswith("lane "):
            continue
        lane = int(name.split()[1])
        groups.setdefault(float(by_lane[lane]["params"][key]), []).append(
            e["first_trial"] if e["first"] is not None else None
        )
    lines = [
        f"| {key} | experiments evaluated | transferred to the proxy | "
        "mean trials of the first walking snapshot | "
        "hardware, paper (trials) |",
        "|---|---|---|---|---|",
    ]
    tot, tt = 0, []
    for v in sorted(groups):
        g = groups[v]
        t = [x for x in g if x is not None]
        pe = (paper or {}).get(v)
        hw = "—" if pe is None else f"{pe[0]} ({_f(pe[1], '{:,}')})"
        mean = _f(float(np.mean(t)) if t else None, "{:.0f}")
        lines.append(f"| {v:g} | {len(g)} | {len(t)} | {mean} | {hw} |")
        tot += len(g)
        tt += t
    lines.append(f"| **all** | {tot} | {len(tt)} | {_f(float(np.mean(tt)) if tt else None, '{:.0f}')} | |")
    return "\n".join(lines)
