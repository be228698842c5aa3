"""Two runs of the same protocol side by side: success rate and mean trials to success per k_S, each
with its 95 % interval (analysis/rundata.py: Wilson; Student-t), and whether the intervals overlap.

    python -m analysis.compare RUN_A RUN_B [--a-also DIR ...] [--b-also DIR ...] [--where KEY=VALUE ...]
        [--at-step N] [--out FILE.md]

Made for the backend agreement study (the same sweep learned by the mjx and the native backend),
usable for any two runs of Table 1 lanes (straight walking). `--where learner.rate_scale=0.1` keeps
only the lanes whose recorded parameter has that value (in both runs); `--at-step N` counts a
success only when it came within the lanes' first N learning steps, so that a run cut by
`--max-seconds` at N steps and a run capped with `--max-steps N` are censored alike. Reads only
the run directories. `--a-also DIR` (`--b-also`) pools another run of the same protocol with other
seeds into A (B): a sweep split into runs of a few seeds each (`--set sweep.seed=27`, lanes keyed
from seed 27 on) is counted as one; two runs that hold the same lane (seed and parameters) are
refused.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from analysis import table1
from analysis.rundata import load_run, mean_ci, wilson, write_text


def _matches(params: dict, where: dict) -> bool:
    return all(math.isclose(float(params.get(k, math.nan)), v, rel_tol=1e-6) for k, v in where.items())


def groups(run_dirs, where: dict, at_step: int | None) -> dict[float, list[int | None]]:
    """k_S -> the trials to success of each straight lane (None: no success, or none by `at_step`).
    run_dirs: one run directory, or a list of runs pooled (ValueError if two hold the same lane:
    the same seed and parameters)."""
    dirs = [run_dirs] if isinstance(run_dirs, (str, Path)) else list(run_dirs)
    out: dict[float, list[int | None]] = {}
    seen: dict[tuple, str] = {}
    for d in dirs:
        run = load_run(d)
        keep = set()
        for ln in run["sweep"]["lanes"]:
            ident = (ln["seed"], tuple(sorted(ln["params"].items())))
            if ident in seen:
                raise ValueError(
                    f"{d}: lane {ln['lane']} (seed {ln['seed']}) is also in {seen[ident]}: pool runs of other seeds"
                )
            seen[ident] = str(d)
            if _matches(ln["params"], where):
                keep.add(ln["lane"])
        for r in table1.straight_results(run):
            if r["lane"] not in keep:
                continue
            ok = r["success_trial"] is not None and (at_step is None or r["success_step"] <= at_step)
            out.setdefault(r["k_S"], []).append(r["success_trial"] if ok else None)
    return out


def _name(run_dirs) -> str:
    dirs = [run_dirs] if isinstance(run_dirs, (str, Path)) else list(run_dirs)
    return " + ".join(f"`{d}`" for d in dirs)


def _cells(xs: list) -> tuple[str, tuple, tuple]:
    t = [x for x in xs if x is not None]
    lo, hi = wilson(len(t), len(xs))
    m, mlo, mhi = mean_ci(t) if t else (math.nan, math.nan, math.nan)
    text = f"{len(t)}/{len(xs)} [{lo:.2f}, {hi:.2f}] | " + (
        "—" if not t else f"{m:.0f}" + ("" if math.isnan(mlo) else f" [{mlo:.0f}, {mhi:.0f}]")
    )
    return text, (lo, hi), (mlo, mhi)


def _overlap(a: tuple, b: tuple) -> str:
    if any(math.isnan(x) for x in (*a, *b)):
        return "—"
    return "yes" if a[0] <= b[1] and b[0] <= a[1] else "**no**"


def compare_markdown(a, b, where: dict | None = None, at_step: int | None = None) -> str:
    """The comparison table of runs a and b, each a run directory or a list of runs pooled (module
    docstring)."""
    ga, gb = groups(a, where or {}, at_step), groups(b, where or {}, at_step)
    lines = [
        f"A = {_name(a)}, B = {_name(b)}"
        + (f", lanes with {where}" if where else "")
        + (f", successes within {at_step} learning steps" if at_step else ""),
        "",
        "| k_S | A successes [95% CI] | A mean trials [95% CI] | B successes [95% CI] | "
        "B mean trials [95% CI] | rates overlap | means overlap |",
        "|---|---|---|---|---|---|---|",
    ]
    for ks in sorted(set(ga) | set(gb)):
        ta, ra, ma = _cells(ga.get(ks, []))
        tb, rb, mb = _cells(gb.get(ks, []))
        lines.append(f"| {ks:g} | {ta} | {tb} | {_overlap(ra, rb)} | {_overlap(ma, mb)} |")
    ta, ra, ma = _cells([x for v in ga.values() for x in v])
    tb, rb, mb = _cells([x for v in gb.values() for x in v])
    lines.append(f"| **all** | {ta} | {tb} | {_overlap(ra, rb)} | {_overlap(ma, mb)} |")
    return "\n".join(lines) + "\n"


def _where(items: list[str]) -> dict:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep:
            raise SystemExit(f"--where takes KEY=VALUE, got {it!r}")
        out[k] = float(v)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.compare", description=__doc__.split("\n")[0])
    p.add_argument("run_a")
    p.add_argument("run_b")
    p.add_argument("--a-also", action="append", default=[], metavar="DIR", help="pool this run into A (repeatable)")
    p.add_argument("--b-also", action="append", default=[], metavar="DIR", help="pool this run into B (repeatable)")
    p.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="keep only lanes whose parameter KEY has this value (repeatable)",
    )
    p.add_argument("--at-step", type=int, default=None, help="count successes within this many learning steps")
    p.add_argument("--out", type=Path, default=None, help="write the table here (markdown) as well")
    args = p.parse_args(argv)
    a, b = [args.run_a, *args.a_also], [args.run_b, *args.b_also]
    try:
        text = compare_markdown(a if len(a) > 1 else a[0], b if len(b) > 1 else b[0], _where(args.where), args.at_step)
    except ValueError as e:
        raise SystemExit(f"python -m analysis.compare: {e}") from None
    print(text, end="")
    if args.out is not None:
        write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
