"""Figures and markdown tables from the JSON outputs of `cpgjax evaluate` (cpgjax/evaluate.py).

Reads only the result dictionaries (OUT/<what>.json); imports nothing from the engine.

- velocity (Fig. 12): steady speed per policy against k_S (or the reference gain k), linear fit;
- stability (Fig. 13): return map d_{n+1} against d_n with the fixed point, the identity and the
  least-squares line, eigenvalue beside the paper's -0.0101;
- slope (sec. 4.2): lanes walking 3 m per inclination, the walkable range beside +3 / -4 deg;
- transfer (Tables 1-2, hardware columns): per experiment, which policies walk 3 m on the proxy;
- turning-paths (Fig. 14): centre-of-mass paths against the desired circles, fitted radii.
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
    raise ValueError(f"unknown evaluation {what!r}")


def summary(res: dict) -> str:
    return markdown(res)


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
