"""`cpgjax evaluate --what {velocity,stability,slope,transfer,turning-paths,robustness} ...`: evaluate
policies (cpgjax/evaluate.py: files of `cpgjax export`, a run directory's lanes or hand-set
reference policies, in batched MJX rollouts; robustness: exported files in native MuJoCo,
cpgjax/native/perturb.py) and write OUT/<what>.json and its figure (analysis/evaluations.py)."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import jax
import numpy as np

from analysis import evaluations as figs
from cpgjax import proxy, robot, rundir, sweep as sweep_mod
from cpgjax.native import perturb
from cpgjax.evaluate import (
    Subject,
    evaluate_slopes,
    evaluate_stability,
    evaluate_transfer,
    evaluate_turning,
    evaluate_velocity,
    physics_of,
    policies_from_run,
    policy_from_file,
    reference_policy,
    with_radius,
)
from cpgjax.policy import Policy

WHATS = ("velocity", "stability", "slope", "transfer", "turning-paths", "robustness")


def _option(cast, ok, what: str):
    """An argparse type: cast(text), refused with "must be WHAT, got TEXT" unless ok(value)."""

    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    return parse


_COUNT = _option(int, lambda v: v >= 1, "an integer >= 1")
_LANE = _option(int, lambda v: v >= 0, "a lane index >= 0")
_SEED = _option(int, lambda v: 0 <= v < 2**63, "an integer in [0, 2**63)")
_SECONDS = _option(float, lambda v: math.isfinite(v) and v > 0, "a finite number of seconds > 0")
_FINITE = _option(float, math.isfinite, "a finite number")
_TURN_RADIUS = _option(
    float, lambda v: not math.isnan(v) and v != 0, "a nonzero radius in m (> 0 turns right, inf walks straight)"
)


def add_arguments(parser) -> None:
    parser.description = (
        "Evaluate policies (paper secs. 4.2-4.5): velocity (Fig. 12), stability (return map,"
        " Fig. 13), slope range, transfer to the hardware proxy (Tables 1-2 hardware columns),"
        " turning paths (Fig. 14), robustness (native MuJoCo: learned policy, start-up controller"
        " and mu = 0 under perturbations of the floor, the robot and the gyro)."
        " Writes OUT/<what>.json and OUT/<what>.png."
    )
    parser.add_argument(
        "--what",
        choices=WHATS,
        required=True,
        help="the evaluation: velocity (Fig. 12), stability (return map, Fig. 13), slope"
        " (walkable slope range), transfer (to the hardware proxy), turning-paths"
        " (Fig. 14), robustness (--policy files only; --perturb)",
    )
    parser.add_argument("--policy", nargs="*", default=[], type=Path, help="cpgjax-policy .npz files (cpgjax export)")
    parser.add_argument("--run", type=Path, help="run directory of `cpgjax sweep` (with --lanes)")
    parser.add_argument(
        "--lanes",
        type=_LANE,
        nargs="*",
        default=None,
        help="lanes of --run (default: all); their latest policy, or every snapshot for transfer",
    )
    parser.add_argument(
        "--reference",
        type=_FINITE,
        nargs="*",
        default=None,
        metavar="K",
        help="reference policies mu = K * roll rate (hand-set; default when no policy is given:"
        " velocity 0.25..3, others 2.0)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--seed",
        type=_SEED,
        default=0,
        help="seed of the evaluation's random numbers (initial CPG state noise, sensor noise,"
        " stability's perturbation times and sizes; default 0)",
    )
    parser.add_argument("--n-perturb", type=_COUNT, default=50, help="stability: perturbations (lanes)")
    parser.add_argument(
        "--slopes",
        type=_FINITE,
        nargs=3,
        default=(-8, 8, 1),
        metavar=("LO", "HI", "STEP"),
        help="slope: grid in degrees, LO <= HI, STEP > 0 (default -8 8 1)",
    )
    parser.add_argument(
        "--seeds",
        type=_COUNT,
        default=3,
        help="slope: lanes per slope; robustness: start conditions (start-up times, noise streams) per cell",
    )
    parser.add_argument("--max-walk-time", type=_SECONDS, default=60.0, help="slope/transfer: s to walk 3 m")
    parser.add_argument(
        "--radii", type=_TURN_RADIUS, nargs="*", default=[0.3, 0.5, 1.0], help="turning-paths: R_desired, m"
    )
    parser.add_argument(
        "--duration", type=_SECONDS, default=20.0, help="turning-paths, robustness: s walked after the switch"
    )
    parser.add_argument(
        "--proxy",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="transfer: override hardware-proxy parameters (cpgjax/proxy.py ProxyParams), e.g. torque_limit=3.5",
    )
    parser.add_argument(
        "--perturb",
        nargs="*",
        default=[],
        metavar="NAME=LEVELS",
        help="robustness: perturbations to sweep, each with comma-separated levels, e.g. slope_deg=-4,0,4"
        " friction=1,0.3 (default: all at their default levels). "
        + "; ".join(f"{k} ({s.unit}): {s.doc}, in [{s.lo:g}, {s.hi:g}]" for k, s in perturb.PERTURBATIONS.items()),
    )


def _check_args(args) -> None:
    """What argparse's per-value types cannot check: --slopes as a grid of model slopes, --lanes
    only with --run. ValueError naming the option."""
    lo, hi, step = args.slopes
    if step <= 0 or lo > hi:
        raise ValueError(f"--slopes takes LO HI STEP with LO <= HI and STEP > 0, got {lo:g} {hi:g} {step:g}")
    for name, deg in (("LO", lo), ("HI", hi)):
        try:
            robot.robot_params(slope=math.radians(deg))
        except ValueError as exc:
            raise ValueError(f"--slopes {name} = {deg:g} degrees: {exc} (rad)") from None
    if args.lanes and args.run is None:
        raise ValueError("--lanes selects lanes of --run: give --run too")


def _policies(args, transfer: bool = False):
    """{experiment name: [Subject, ...]} from --policy, --run/--lanes or --reference."""
    exps: dict[str, list[Subject]] = {}
    for f in args.policy:
        p = policy_from_file(f)
        exps.setdefault(p.meta.get("experiment") or p.label, []).append(p)
    if args.run is not None:
        _, entries = sweep_mod.read_resolved(args.run)
        lanes = args.lanes if args.lanes else list(range(len(entries)))
        for ln in lanes:
            ps = policies_from_run(args.run, ln, "snapshots" if transfer else "latest")
            exps[f"lane {ln} ({entries[ln]['experiment']})"] = ps
    if not exps:
        if args.reference:
            ks = args.reference
        elif args.what == "velocity" or transfer:
            ks = [0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
        else:
            ks = [2.0]
        ref = [reference_policy(k) for k in ks]
        exps = {"reference series": ref} if transfer else {p.label: [p] for p in ref}
    return exps


def _proxy_from_args(items: list[str]) -> proxy.ProxyParams:
    kw = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or key not in proxy.ProxyParams._fields:
            raise ValueError(
                f"--proxy takes FIELD=VALUE with FIELD one of {list(proxy.ProxyParams._fields)}, got {item!r}"
            )
        try:
            kw[key] = int(val) if key == "gyro_delay" else float(val)
        except ValueError:
            raise ValueError(f"--proxy {key}: not a number: {val!r}") from None
    return proxy.proxy_params(**kw)


def _levels_from_args(items: list[str]) -> dict[str, tuple] | None:
    """--perturb NAME=V,V,... items as {name: levels} validated (perturb.check_sweep); None if none."""
    if not items:
        return None
    levels = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or key not in perturb.PERTURBATIONS:
            raise ValueError(
                f"--perturb takes NAME=LEVELS with NAME one of {list(perturb.PERTURBATIONS)}, got {item!r}"
            )
        if key in levels:
            raise ValueError(f"--perturb {key} given twice")
        try:
            levels[key] = tuple(int(v) if key == "gyro_delay" else float(v) for v in val.split(","))
        except ValueError:
            raise ValueError(f"--perturb {key}: levels must be comma-separated numbers, got {val!r}") from None
        if not all(math.isfinite(v) for v in levels[key]):
            raise ValueError(f"--perturb {key}: levels must be finite numbers, got {val!r}")
    return perturb.check_sweep(levels)


def _robustness(args) -> dict:
    """The robustness evaluation of the --policy files (native MuJoCo; no JAX program)."""
    if args.run is not None or args.reference:
        raise ValueError(
            "--what robustness runs exported policy files (--policy); export a run's lanes first"
            " (cpgjax export RUN --lane N --latest --out FILE)"
        )
    if not args.policy:
        raise ValueError("--what robustness needs --policy FILE ... (cpgjax export)")
    levels = _levels_from_args(args.perturb)
    pols = [Policy.load(f) for f in args.policy]
    return perturb.evaluate_robustness(
        pols, levels, conditions=args.seeds, walk_time=args.duration, seed=args.seed, log=print
    )


def run(args) -> int:
    _check_args(args)
    if args.perturb and args.what != "robustness":
        raise ValueError("--perturb is an option of --what robustness")
    prox = _proxy_from_args(args.proxy)
    out = Path(args.out)
    t0 = time.time()
    what = args.what
    if what == "robustness":
        res = _robustness(args)
        out.mkdir(parents=True, exist_ok=True)
        return _write(res, out, what, t0, "native MuJoCo (CPU)")
    out.mkdir(parents=True, exist_ok=True)
    exps = _policies(args, transfer=what == "transfer")
    mj, model = robot.load_model(physics=physics_of([p for ps in exps.values() for p in ps]))
    if what == "transfer":
        res = evaluate_transfer(mj, exps, prox, seed=args.seed, max_walk_time=args.max_walk_time)
    else:
        pols = [p for ps in exps.values() for p in ps]
        if what == "velocity":
            key = "reference_k" if all("reference_k" in p.meta for p in pols) else "k_S"
            res = evaluate_velocity(model, pols, seed=args.seed, x_key=key)
        elif what == "stability":
            res = evaluate_stability(model, pols[0], n_perturb=args.n_perturb, seed=args.seed)
        elif what == "slope":
            lo, hi, st = args.slopes
            grid = tuple(float(x) for x in np.arange(lo, hi + st / 2, st))
            res = evaluate_slopes(
                model, pols[0], slopes_deg=grid, seeds=args.seeds, seed=args.seed, max_walk_time=args.max_walk_time
            )
        else:
            tp = []
            for p in pols:
                if p.meta.get("R_desired") is not None:
                    tp.append(p)
                else:
                    tp.extend(with_radius(p, R) for R in args.radii)
            res = evaluate_turning(model, tp, seed=args.seed, duration_after_switch=args.duration)
    return _write(res, out, what, t0, jax.default_backend())


def _write(res: dict, out: Path, what: str, t0: float, backend: str) -> int:
    """OUT/<what>.json and OUT/<what>.png of result `res`, the summary printed."""
    res["wall_s"] = round(time.time() - t0, 1)
    res["backend"] = backend
    path = out / f"{what}.json"
    rundir.atomic_write(path, json.dumps(res, indent=1, default=_json_default).encode())
    png = figs.figure(res, out / f"{what}.png")
    print(figs.summary(res))
    print(f"wrote {path} and {png} ({res['wall_s']} s)")
    return 0


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
