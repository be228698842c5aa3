"""Where a learning step's device time goes, by source file, from a profiler trace of the engine's
pipeline chunk (batch.compiled_chunk, as benchmarks/pipeline_speed.py times it).

One call of `--steps` learning steps is traced with jax.profiler after a warm-up call. Every
device event that XLA tags with its HLO instruction (stat `hlo_op`: a kernel on a GPU, a thunk on
the CPU) is charged to the source file of that instruction's metadata in the compiled program's
HLO text (`source_file`), and the files are grouped into parts:

    physics     mujoco/mjx (the MJX step and forward, JAX or Warp: Warp's kernels run under the
                custom call that launches them)
    controller  cpgjax robot, oscillator, mapper, kinematics, feedback, startup, reward
    learner     cpgjax learner, ngnet
    protocol    cpgjax trial (the trial protocol, the reset, the snapshot ring), batch
    other       jax internals (random bits, scan plumbing), copies without metadata, and the
                kernels XLA runs inside a command buffer (a CUDA graph): the trace tags those with
                the command buffer (`command_buffer_N`), not with an instruction of ours. Each
                row's `top_unattributed_us_per_step` names them

Per part: device microseconds and kernels (events) per learning step. Beside them: the wall time
per learning step of untraced calls, and the device-busy time (the sum of all events, streams
overlapping counted twice), so that `wall - busy` is the time the device waits for the host
(launches, synchronisation). On the CPU the "device" events are XLA's thunks on the host's
threads; the split is an indication there, as every CPU number in reports/performance.md.

    python benchmarks/profile_step.py --impl warp --batches 27,720,16384 --json $OUT/profile_warp.json
"""

from __future__ import annotations

import argparse
import glob
import re
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pipeline_speed

from cpgjax import robot

PARTS = ("physics", "controller", "learner", "protocol", "other")
_CONTROLLER = ("robot", "oscillator", "mapper", "kinematics", "feedback", "startup", "reward")
_LEARNER = ("learner", "ngnet")
_PROTOCOL = ("trial", "batch")
# an HLO instruction line: `%name = type op(...), ..., metadata={...}`; its source is either
# `source_file="..."` or `stack_frame_id=N` into the StackFrames / FileLocations / FileNames tables
# printed after the module (newer XLA)
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?metadata=\{([^}]*)\}")
_SOURCE = re.compile(r'source_file="([^"]*)"')
_FRAME = re.compile(r"stack_frame_id=(\d+)")
_TABLE_ROW = re.compile(r"^(\d+) (.*)$")


def part_of(source_file: str | None) -> str:
    """The part (PARTS) a source file's instructions are charged to."""
    if not source_file:
        return "other"
    p = source_file.replace("\\", "/")
    if "/mujoco/" in p or "mujoco_warp" in p or "/mjx/" in p:
        return "physics"
    m = re.search(r"cpgjax/(\w+)\.py$", p)
    if m:
        mod = m.group(1)
        if mod in _CONTROLLER:
            return "controller"
        if mod in _LEARNER:
            return "learner"
        if mod in _PROTOCOL:
            return "protocol"
    return "other"


def _tables(lines: list[str]) -> dict[str, dict[int, str]]:
    """The FileNames, FileLocations and StackFrames tables of an HLO text: {table: {id: row text}}."""
    out, cur = {}, None
    for line in lines:
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            cur = out.setdefault(line, {})
            continue
        m = _TABLE_ROW.match(line) if cur is not None else None
        if m:
            cur[int(m.group(1))] = m.group(2)
        elif cur is not None and line.strip():
            cur = None
    return out


def hlo_sources(hlo_text: str) -> dict[str, str]:
    """{HLO instruction name: source file} of every instruction whose metadata names one (the
    innermost traced frame: JAX drops its own frames from the stacks it records)."""
    lines = hlo_text.splitlines()
    t = _tables(lines)
    files = {k: v.strip('"') for k, v in t.get("FileNames", {}).items()}
    loc_file = {k: int(re.search(r"file_name_id=(\d+)", v).group(1)) for k, v in t.get("FileLocations", {}).items()}
    frame_loc = {k: int(re.search(r"file_location_id=(\d+)", v).group(1)) for k, v in t.get("StackFrames", {}).items()}
    out = {}
    for line in lines:
        m = _INSTR.match(line)
        if not m:
            continue
        s, f = _SOURCE.search(m.group(2)), _FRAME.search(m.group(2))
        if s:
            out[m.group(1)] = s.group(1)
        elif f and int(f.group(1)) in frame_loc:
            out[m.group(1)] = files.get(loc_file.get(frame_loc[int(f.group(1))]), "")
    return out


def device_events(xplane_pb: str) -> list[tuple[str, float]]:
    """(hlo_op, duration in us) of every innermost event tagged with an HLO instruction in a
    trace: on the GPU planes where the trace has any, else on the host's (CPU backend)."""
    from jax.profiler import ProfileData

    pd = ProfileData.from_file(xplane_pb)
    found: dict[bool, list] = {True: [], False: []}
    for plane in pd.planes:
        on_gpu = plane.name.startswith("/device:GPU")
        for line in plane.lines:
            evs = sorted(
                ((ev.start_ns, ev.duration_ns, dict(ev.stats).get("hlo_op")) for ev in line.events),
                key=lambda e: (e[0], -e[1]),
            )
            evs = [e for e in evs if e[2]]
            for i, (t0, d, op) in enumerate(evs):
                # a CPU thunk of a while or conditional holds its body's thunks: count the leaves only
                if i + 1 < len(evs) and evs[i + 1][0] < t0 + d:
                    continue
                found[on_gpu].append((str(op), d / 1e3))
    return found[True] or found[False]


def split(events, sources: dict[str, str], steps: int) -> dict:
    """Per part: device us and events per learning step, and the top source files by time."""
    us, n = defaultdict(float), defaultdict(int)
    by_file, unattributed = defaultdict(float), defaultdict(float)
    for op, d in events:
        f = sources.get(op)
        us[part_of(f)] += d
        n[part_of(f)] += 1
        by_file[f or "(none)"] += d
        if not f:
            unattributed[op] += d
    top = lambda tab: sorted(tab.items(), key=lambda kv: -kv[1])[:12]  # noqa: E731
    return {
        "us_per_step": {p: us[p] / steps for p in PARTS},
        "events_per_step": {p: n[p] / steps for p in PARTS},
        "busy_us_per_step": sum(us.values()) / steps,
        "top_files_us_per_step": {Path(f).name if f != "(none)" else f: t / steps for f, t in top(by_file)},
        "top_unattributed_us_per_step": {op: t / steps for op, t in top(unattributed)},
    }


def profile(model, n: int, steps: int, repeats: int, physics, like) -> dict:
    """One row: the pipeline chunk of `steps` learning steps at n lanes, timed untraced
    (`repeats` calls) and traced once."""
    exe, compile_s, (model_d, P_d, S) = pipeline_speed.engine_chunk(model, n, steps, physics, like)
    _, wall, (S, _) = pipeline_speed.time_calls(exe, (model_d, P_d, S), repeats, 2, chunk=True)
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            S, rec = exe(model_d, P_d, S)
            jax.block_until_ready(S)
        pbs = glob.glob(f"{d}/**/*.xplane.pb", recursive=True)
        if not pbs:
            raise RuntimeError(f"the profiler wrote no trace under {d}")
        events = device_events(pbs[0])
    row = {
        "batch": n,
        "steps": steps,
        "compile_s": compile_s,
        "wall_us_per_step": wall / (repeats * steps) * 1e6,
        "trials_ended": int(np.asarray(rec.ended).sum()),
        "events": len(events),
    }
    row.update(split(events, hlo_sources(exe.as_text()), steps))
    row["wait_us_per_step"] = row["wall_us_per_step"] - row["busy_us_per_step"]
    return row


def _print(r: dict) -> None:
    u, k = r["us_per_step"], r["events_per_step"]
    parts = " | ".join(f"{u[p]:,.1f} ({k[p]:.0f})" for p in PARTS)
    print(f"| {r['batch']} | {r['wall_us_per_step']:,.1f} | {r['busy_us_per_step']:,.1f} | {parts} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="27", help="comma-separated lane counts")
    ap.add_argument("--steps", type=int, default=20, help="learning steps (16 ms) per call")
    ap.add_argument("--repeats", type=int, default=2, help="untimed-trace calls timed for the wall time")
    ap.add_argument("--impl", choices=robot.IMPLS, default="jax", help="MJX implementation (warp needs warp-lang)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here (rewritten after each batch)")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        ap.error("--steps and --repeats must be >= 1")
    physics, mj, model = pipeline_speed.impl_model(ap, args.impl)
    header = pipeline_speed.device_header(model, args.impl, steps_per_call=args.steps)
    print(f"# {header}")
    print("| lanes | wall us/step | device-busy us/step | " + " | ".join(f"{p} us (kernels)" for p in PARTS) + " |")
    print("| ---: | ---: | ---: | " + " | ".join("---:" for _ in PARTS) + " |", flush=True)
    rows = []
    for n in (int(x) for x in args.batches.split(",")):
        rows.append(profile(model, n, args.steps, args.repeats, physics, robot.lane_data(mj, physics, n)))
        _print(rows[-1])
        pipeline_speed.write_rows(args.json, header, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
