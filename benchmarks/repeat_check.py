"""Does the engine repeat itself on this device? The engine's chunk (batch.compiled_chunk) run
`--chunks` times from the same fresh lanes, twice in one process, and the two runs compared bit
for bit: every lane-state leaf and every trial record.

Two MJX-Warp runs of the same Table 1 lanes on an H100, on two days, differed from
their first trial on (reports/performance.md "Repeatability on a GPU"). The engine's resume
guarantee (an interrupted sweep gives the uninterrupted run's numbers) holds only where a chunk from
a given state always gives the same state; this checks that on the device at hand, within one
process, and each row's `digest` (SHA-256 of the first run's lanes and records) lets two processes
be compared (XLA may pick other kernels in another process). Warp's shared contact pool (scratch
that belongs to no lane, robot._shared) is left out of the comparison; every per-lane leaf is in it.

    python benchmarks/repeat_check.py --impl warp --batches 27 --steps 400 --json $OUT/repeat_warp.json
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import jax
import numpy as np
from mujoco import mjx

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pipeline_speed

from cpgjax import robot


def _lane_leaves(tree) -> dict[str, np.ndarray]:
    """{tree path: array} of every leaf of `tree`, Warp's shared contact pool left out."""
    out = {}

    def walk(path, x):
        if isinstance(x, mjx.Data):
            warp = x.impl == mjx.Impl.WARP
            for p, a in jax.tree_util.tree_flatten_with_path(x)[0]:
                if not (warp and robot._shared(p)):
                    out[jax.tree_util.keystr(path + p)] = np.asarray(a)
        elif x is not None:
            out[jax.tree_util.keystr(path)] = np.asarray(x)

    jax.tree_util.tree_map_with_path(walk, tree, is_leaf=lambda x: isinstance(x, mjx.Data))
    return out


def compare(a, b) -> dict:
    """How two pytrees of the same structure differ: leaves compared (Warp's contact pool left
    out), the paths of those that are not bit-identical (NaN equal to NaN), and the largest
    absolute difference among the floating ones."""
    la, lb = _lane_leaves(a), _lane_leaves(b)
    if la.keys() != lb.keys():
        raise ValueError("the two trees have different leaves")
    differ, worst = [], 0.0
    for k, x in la.items():
        y = lb[k]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=np.issubdtype(x.dtype, np.inexact)):
            differ.append(k)
            if x.shape == y.shape and np.issubdtype(x.dtype, np.floating):
                d = np.abs(x.astype(np.float64) - y.astype(np.float64))
                worst = max(worst, float(np.nanmax(d)) if d.size else 0.0)
    return {"leaves": len(la), "differing": differ, "max_abs_diff": worst, "identical": not differ}


def digest(tree) -> str:
    """SHA-256 of every leaf of `tree` (Warp's contact pool left out), in path order: equal
    digests from two processes mean the two runs agree bit for bit across processes too."""
    h = hashlib.sha256()
    for k, x in sorted(_lane_leaves(tree).items()):
        h.update(k.encode())
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


def run_twice(model, n: int, steps: int, chunks: int, physics, like) -> dict:
    """One row: `chunks` chunks of `steps` learning steps from the same fresh n lanes, twice."""
    exe, compile_s, (m, P, S0) = pipeline_speed.engine_chunk(model, n, steps, physics, like)
    finals, recs = [], []
    for _ in range(2):
        S, rr = S0, []
        for _ in range(chunks):
            S, rec = exe(m, P, S)
            rr.append(rec)
        finals.append(jax.block_until_ready(S))
        recs.append(rr)
    state, records = compare(finals[0], finals[1]), compare(recs[0], recs[1])
    ended = int(sum(np.asarray(r.ended).sum() for r in recs[0]))
    return {
        "batch": n,
        "steps": steps * chunks,
        "compile_s": compile_s,
        "trials_ended": ended,
        "state": state,
        "records": records,
        "digest": digest((finals[0], recs[0])),
        "identical": state["identical"] and records["identical"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="27", help="comma-separated lane counts")
    ap.add_argument("--steps", type=int, default=400, help="learning steps (16 ms) per chunk")
    ap.add_argument("--chunks", type=int, default=2, help="chunks per run")
    ap.add_argument("--impl", choices=robot.IMPLS, default="jax", help="MJX implementation (warp needs warp-lang)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here (rewritten after each batch)")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.chunks < 1:
        ap.error("--steps and --chunks must be >= 1")
    physics, mj, model = pipeline_speed.impl_model(ap, args.impl)
    header = pipeline_speed.device_header(model, args.impl)
    print(f"# {header}")
    print(
        "| lanes | learning steps | trials ended | state leaves differing | records differing | max abs diff | digest |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | --- |", flush=True)
    rows = []
    for n in (int(x) for x in args.batches.split(",")):
        r = run_twice(model, n, args.steps, args.chunks, physics, robot.lane_data(mj, physics, n))
        rows.append(r)
        s, c = r["state"], r["records"]
        print(
            f"| {n} | {r['steps']} | {r['trials_ended']} | {len(s['differing'])} of {s['leaves']} | "
            f"{len(c['differing'])} of {c['leaves']} | {max(s['max_abs_diff'], c['max_abs_diff']):.3g} | "
            f"{r['digest'][:16]} |",
            flush=True,
        )
        pipeline_speed.write_rows(args.json, header, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
