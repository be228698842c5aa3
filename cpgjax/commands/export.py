"""`cpgjax export RUN_DIR --lane N (--trial T | --latest | --final | --checkpoint [STEP]) --out FILE`:
one lane's saved policy of a run directory as a `cpgjax-policy` file (format: cpgjax/policy.py),
from a snapshot or from an Orbax checkpoint of either engine.

    cpgjax export runs/table1 --lane 5 --latest --out kS1_lane5.npz --check 20
    python -c "from cpgjax.numpy_controller import run_policy; print(run_policy('kS1_lane5.npz'))"
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import jax
import numpy as np

from cpgjax import batch, checkpoint, numpy_controller, proxy, robot, sweep as sweep_mod
from cpgjax.export import export_policy
from cpgjax.native import engine, kernel as kn
from cpgjax.policy import read_snapshot, sha256_text
from cpgjax.trial import PolicyWeights


def add_arguments(parser) -> None:
    parser.description = (
        "Export one lane's saved policy from a run directory (written by `cpgjax sweep`)"
        " as a versioned cpgjax-policy .npz file (format: cpgjax/policy.py)."
    )
    parser.add_argument("run_dir", type=Path, help="run directory of `cpgjax sweep`")
    parser.add_argument("--lane", type=int, required=True, help="lane (experiment) index, 0-based")
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--trial", type=int, help="the snapshot saved after this many trials (every 50)")
    which.add_argument(
        "--latest",
        action="store_true",
        help="the lane's saved policy with the most trials (snapshots, final.npz, last.npz; last.npz on a tie)",
    )
    which.add_argument("--final", action="store_true", help="the policy saved when the lane stopped")
    which.add_argument(
        "--checkpoint",
        nargs="?",
        const="latest",
        metavar="STEP",
        help="the lane's weights in an Orbax checkpoint of the whole batch (default: latest)",
    )
    parser.add_argument("--out", type=Path, required=True, help="policy file to write (.npz)")
    parser.add_argument(
        "--check",
        type=float,
        metavar="SECONDS",
        default=None,
        help="then walk the exported policy for SECONDS in native MuJoCo (NumPy controller,"
        " noise off) and print distance, speed and whether it fell",
    )


def _snapshot(run_dir: Path, lane: int, args) -> tuple[PolicyWeights, int, str, dict]:
    """(weights, trials completed, file name, NGnet arrays) of the chosen snapshot file."""
    lane_dir = run_dir / "snapshots" / f"lane_{lane:03d}"
    files = sorted(lane_dir.glob("trial_*.npz"))
    if args.trial is not None:
        path = lane_dir / f"trial_{args.trial:06d}.npz"
        if not path.is_file():
            have = [int(f.stem.split("_")[1]) for f in files]
            raise ValueError(
                f"{run_dir}: lane {lane} has no snapshot after {args.trial} trials; saved: {have if have else 'none'}"
            )
        snap = read_snapshot(path, lane)
    elif args.final:
        path = lane_dir / "final.npz"
        if not path.is_file():
            raise ValueError(f"{run_dir}: lane {lane} has no final policy (it has not stopped yet); use --latest")
        snap = read_snapshot(path, lane)
    else:
        cands = [p for p in [lane_dir / "last.npz", lane_dir / "final.npz", *files] if p.is_file()]
        if not cands:
            raise ValueError(f"{run_dir}: lane {lane} has no saved policy in {lane_dir}")
        # every candidate is read: a damaged one could be the newest, so it is an error, not skipped
        snaps = [(p, read_snapshot(p, lane)) for p in cands]
        path, snap = max(snaps, key=lambda ps: int(ps[1]["trial"]))  # the first on a tie: last.npz
    net = {k: snap[k] for k in ("centres", "scales", "x_low", "x_high")}
    w = PolicyWeights(w_mu=snap["w_mu"], w_c=snap["w_c"], w_sigma=snap["w_sigma"])
    return w, int(snap["trial"]), path.name, net


def _from_checkpoint(run_dir: Path, res: dict, lanes: list, lane: int, step_arg: str) -> tuple[PolicyWeights, int, str]:
    """(weights, trials completed, origin) of `lane` in Orbax checkpoint `step_arg` of the run."""
    ckdir = run_dir / "checkpoints"
    if step_arg != "latest" and not step_arg.isdigit():
        raise ValueError(f"--checkpoint takes a step number or 'latest', got {step_arg!r}")
    step = None if step_arg == "latest" else int(step_arg)
    have = sorted(int(p.name) for p in ckdir.glob("*") if p.name.isdigit()) if ckdir.is_dir() else []
    if not have or (step is not None and step not in have):
        raise ValueError(f"{ckdir}: no checkpoint {'found' if step is None else step}; saved steps: {have or 'none'}")
    if checkpoint.read_meta(ckdir, step)[0].get("backend") == "native":  # cpgjax/native/engine.py's layout
        states, _, step = engine.restore_states(ckdir, step)
        s = states[lane]
        w = PolicyWeights(w_mu=s["lw"][kn.L_W_MU], w_c=s["lw"][kn.L_W_C], w_sigma=np.float64(s["st"][kn.S_W_SIGMA]))
        return w, int(s["ctr"][kn.CTR_TRIAL]), f"checkpoints/{step}"
    physics = sweep_mod.physics_from_resolved(res, with_impl=True)  # the checkpoint's layout
    mj, model = robot.load_model(physics=physics)
    keys = jax.numpy.stack([jax.random.PRNGKey(ln["seed"]) for ln in sweep_mod.lane_entries(res)])
    P = sweep_mod.stacked(lanes)
    template = jax.eval_shape(
        partial(batch.init_batch, n_delay=batch.delay_slots(P)),
        model,
        P,
        keys,
        like=robot.lane_data(mj, physics, len(lanes)),
    )
    S, _, step = checkpoint.restore(ckdir, template, step)
    lrn = S.learner
    w = PolicyWeights(
        w_mu=np.asarray(lrn.w_mu)[lane], w_c=np.asarray(lrn.w_c)[lane], w_sigma=np.asarray(lrn.w_sigma)[lane]
    )
    return w, int(np.asarray(S.trial)[lane]), f"checkpoints/{step}"


def _check_model_unchanged(run_dir: Path) -> None:
    """Refuse when run.json records a model hash (key ``model_sha256`` of an invocation) that differs
    from today's cpgjax.robot.DEFAULT_XML: the exported file embeds today's XML."""
    rj = run_dir / "run.json"
    if not rj.is_file():
        return
    try:
        runs = json.loads(rj.read_text())
    except ValueError as exc:
        raise ValueError(f"{rj}: not valid JSON ({exc})") from exc
    now = sha256_text(robot.DEFAULT_XML.read_text())
    for r in runs if isinstance(runs, list) else []:
        rec = r.get("model_sha256") if isinstance(r, dict) else None
        if rec is not None and rec != now:
            raise ValueError(f"{run_dir}: the run used a model with sha256 {rec}, {robot.DEFAULT_XML} is now {now}")


def run(args) -> int:
    run_dir = Path(args.run_dir)
    res, entries = sweep_mod.read_resolved(run_dir)
    n_lanes = len(entries)
    if not 0 <= args.lane < n_lanes:
        raise ValueError(f"{run_dir}: --lane must be in [0, {n_lanes - 1}], got {args.lane}")
    # the parameters the run used, as recorded (not today's defaults), validated by their constructors
    lp = sweep_mod.params_from_resolved(res, args.lane)
    _check_model_unchanged(run_dir)
    if args.checkpoint is not None:
        lanes = [lp if i == args.lane else sweep_mod.params_from_resolved(res, i) for i in range(n_lanes)]
        weights, n_trial, origin = _from_checkpoint(run_dir, res, lanes, args.lane, args.checkpoint)
    else:
        weights, n_trial, origin, net = _snapshot(run_dir, args.lane, args)
        for k, v in net.items():
            mine = np.asarray(getattr(lp.net, k))
            if mine.shape != v.shape or not np.allclose(mine, v, rtol=0, atol=1e-6):
                raise ValueError(f"{run_dir}: the snapshot's NGnet {k} differs from the one in sweep.json")
    ln = entries[args.lane]
    meta = {
        "run_dir": str(run_dir.resolve()),
        "sweep": res.get("name"),
        "sweep_id": res.get("sweep_id"),
        **{k: ln.get(k) for k in ("lane", "experiment", "group", "index", "replicate", "seed", "values")},
        "trial": n_trial,
        "from": origin,
    }
    prox = None if res.get("proxy") is None else proxy.proxy_params(**res["proxy"])
    path = export_policy(args.out, weights, lp, meta, physics=sweep_mod.physics_from_resolved(res), proxy=prox)
    sigma = 1.0 / (1.0 + np.exp(-float(weights.w_sigma)))
    print(
        f"wrote {path}: lane {args.lane} ({ln.get('experiment')}, seed {ln.get('seed')}), after {n_trial} trials"
        f" ({origin}), sigma {sigma:.4f}, a5_max {float(lp.env.feedback.a5_max)}"
    )
    if args.check is not None:
        r = numpy_controller.run_policy(path, walk_time=args.check)
        print(
            f"native MuJoCo, NumPy controller, noise off: walked {r.walk_time:.2f} s after the switch at"
            f" {r.switch_time:.2f} s, distance {r.distance:+.3f} m, mean speed {r.mean_speed:+.4f} m/s,"
            f" {'FELL' if r.fell else 'did not fall'}, lateral drift {r.lateral:+.3f} m"
        )
    return 0
