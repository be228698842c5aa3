"""The native engine: a sweep's lanes on native MuJoCo in worker processes, into the run directory
of cpgjax.batch (the same files, so `cpgjax report | export | evaluate | render` read either).

    run_native(sw, out)     every lane of `sw` learns (cpgjax.native.Lane) to its stop rule

Each lane is one `cpgjax.native.Lane`: the compiled kernel steps its own MjModel/MjData in
float64, with the lane's parameters and starting weights read from a policy file that the engine
writes from the sweep (cpgjax.export.policy_from_lane_params: the lane's LaneParams, its
init_policy or learner.init's weights, the sweep's physics and [proxy]), and its random numbers
from its seed (`native.lane_rng`), whichever process runs it.

Chunks and rounds. Lanes run in chunks of `chunk_steps` learning steps, one task per lane and
chunk (cpgjax/native/worker.py `learn`: the task carries the lane's state, the result brings back
the new one); with `[sweep] workers` = M > 1, one task per team of M lanes sharing one learner
(cpgjax.native.team: stepped in lockstep, success and stop counted as one experiment), and
"lane" below reads "team". Round r is every running lane's r-th chunk of this run. A lane starts its next chunk
as soon as its last one returns, up to `AHEAD` rounds beyond the oldest round not yet complete,
so the worker processes stay busy while lanes of different lengths finish (lanes are balanced as
they free up, not assigned in advance). The host writes the run directory round by round, in
round order, once a round's every lane has returned: the trial rows of the round in (step, lane)
order to trials.csv, the policy snapshots (every snapshot_every trials), the final policy of a
lane that stopped, lanes.json, a progress.csv row and a progress line; every `checkpoint_every`
rounds a checkpoint. So the files do not depend on the order in which workers return, nor on the
number of processes: a run on 1 process and one on 16 write the same bytes.

Checkpoints (cpgjax/checkpoint.py, Orbax, atomic) hold every lane's state at the end of a written
round: the MjData's integration state, the kernel's state vector, the learner's weights and
traces, the protocol counters and the generator's state (`pack_states`), with the byte length of
trials.csv. A resume truncates trials.csv to that length and runs on from the checkpoint: the
lanes continue bit for bit (no chunk is repeated differently), so a run killed at any point and
resumed writes the files an uninterrupted run writes (tests/test_native_engine.py, kill -9).

Caps as cpgjax.batch: `max_steps` (a round starts only while the lanes' step count is below it;
running lanes all have the same count), `max_seconds` (no round beyond the oldest incomplete one
starts after it; that round is completed and written). Evaluation: once every lane has stopped
(or at the cap with `finish`), each lane's two phases (worker.evaluate: the start-up controller
alone, then the learned policy, learning and noise off) go to eval.csv, phase by phase in (step,
lane) order.

Workers: `processes` (default: the cores this process may use, at most the lanes) spawned
processes whose work never uses JAX (they import this process's main module, as spawn does, but no
module of the package starts a JAX backend at import); with 1 the lanes run in this process. The
kernel is compiled (or loaded from numba's cache) once in this process before the workers start,
so they only load it. run.json records sweep_backend "native", the processes, and numba's version.

Each lane's policy input has the lane's sensor.obs_delay and obs_noise (a [proxy]'s gyro_delay and
gyro_noise; native.Lane's sensor), in learning and in the evaluation phases.

What the native engine does not run (`refusal`, ValueError before anything is written):
physics_impl "warp", an MJX implementation (cpgjax.batch runs it).
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import multiprocessing
import os
import platform
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from cpgjax import batch, checkpoint, learner, rundir, sweep as sweep_mod
from cpgjax.export import policy_from_lane_params
import cpgjax.native.kernel as kn
from cpgjax.native import worker
from cpgjax.native.lane import Lane, TRIAL_COLUMNS
from cpgjax.policy import Policy

AHEAD = 2  # rounds a lane may run beyond the oldest incomplete round (bounds work lost at a cap)
RNG_WORDS = 6  # a PCG64 state packed as uint64: state (lo, hi), inc (lo, hi), has_uint32, uinteger
_M64 = (1 << 64) - 1


def refusal(sw: sweep_mod.Sweep) -> str | None:
    """Why the native engine cannot run sweep `sw` (module docstring), or None."""
    if sw.physics.impl != "jax":
        return f"[sweep] physics_impl = {sw.physics.impl!r} is an MJX implementation"
    return None


def default_processes(n_lanes: int) -> int:
    """Worker processes by default: the cores this process may use, at most n_lanes (the tasks
    that can run at once: lanes, or teams)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return max(1, min(cores, n_lanes))


STATE_OVERHEAD = 2000  # bytes of Python objects per lane state beyond its arrays (14.8 kB measured by
# tracemalloc for a Table 1 lane state, K = 225, whose arrays hold 12.7 kB)


def host_bytes(sw: sweep_mod.Sweep) -> int:
    """Estimated host memory of the engine's process for sweep `sw`: every lane's state up to
    1 + AHEAD times (written, and results of rounds ahead), beside about 1 GB for JAX and the
    snapshot writer."""
    import mujoco

    mj, _ = batch.sweep_mj_model(sw)
    K = int(sw.params[0].net.centres.shape[0])
    arrays = 8 * (
        mujoco.mj_stateSize(mj, mujoco.mjtState.mjSTATE_INTEGRATION) + kn.N_STATE + kn.N_LW * K + kn.N_CTR + RNG_WORDS
    )
    return sw.n_lanes * (1 + AHEAD) * (arrays + STATE_OVERHEAD) + (1 << 30)


# ----------------------------------------------------------------------------------------------
# lane states <-> checkpoint arrays
# ----------------------------------------------------------------------------------------------


def _rng_words(s: dict) -> list[int]:
    if s.get("bit_generator") != "PCG64":
        raise ValueError(f"lane generator {s.get('bit_generator')!r}: only PCG64 states are saved")
    st, inc = int(s["state"]["state"]), int(s["state"]["inc"])
    return [st & _M64, st >> 64, inc & _M64, inc >> 64, int(s["has_uint32"]), int(s["uinteger"])]


def _rng_state(w) -> dict:
    w = [int(x) for x in w]
    return {
        "bit_generator": "PCG64",
        "state": {"state": w[0] | (w[1] << 64), "inc": w[2] | (w[3] << 64)},
        "has_uint32": w[4],
        "uinteger": w[5],
    }


def pack_states(states: list[dict]) -> dict:
    """Lane states (Lane.get_state dicts) as the checkpoint's arrays, lane axis first: physics (L, P),
    st (L, N_STATE), lw (L, N_LW, K) float64; ctr (L, N_CTR) int64; rng (L, RNG_WORDS) uint64."""
    return {
        "physics": np.stack([s["physics"] for s in states]),
        "st": np.stack([s["st"] for s in states]),
        "lw": np.stack([s["lw"] for s in states]),
        "ctr": np.stack([s["ctr"] for s in states]),
        "rng": np.array([_rng_words(s["rng"]) for s in states], np.uint64),
    }


def unpack_states(arrays: dict) -> list[dict]:
    """`pack_states`'s inverse."""
    return [
        {
            "physics": arrays["physics"][i].copy(),
            "st": arrays["st"][i].copy(),
            "lw": arrays["lw"][i].copy(),
            "ctr": arrays["ctr"][i].copy(),
            "rng": _rng_state(arrays["rng"][i]),
        }
        for i in range(len(arrays["ctr"]))
    ]


def shapes(arrays: dict) -> dict:
    """The {name: [shape], dtype} of `pack_states`'s arrays, kept in the checkpoint's metadata."""
    return {k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()}


def restore_states(ckdir, step: int | None = None) -> tuple[list[dict], dict, int]:
    """(lane states, meta, step) of native checkpoint `step` (default: latest) in `ckdir`.
    ValueError (CheckpointError) where it is not a native checkpoint or cannot be read."""
    meta, step = checkpoint.read_meta(ckdir, step)
    if meta.get("backend", "mjx") != "native" or "shapes" not in meta:
        raise checkpoint.CheckpointError(
            f"{ckdir}: checkpoint {step} is of the {meta.get('backend', 'mjx')} backend: resume it with "
            f"--backend {meta.get('backend', 'mjx')}, or use another --out directory"
        )
    template = {k: np.zeros(shape, dtype) for k, (shape, dtype) in meta["shapes"].items()}
    arrays, meta, step = checkpoint.restore(ckdir, template, step)
    return unpack_states(arrays), meta, step


class Counters(NamedTuple):
    """Every lane's protocol counters (L,) as cpgjax.batch's host copy names them (lane_summary,
    progress_row, remaining_steps read these)."""

    step: np.ndarray
    trial: np.ndarray
    success_trial: np.ndarray
    stopped: np.ndarray
    n_falls: np.ndarray
    n_nan: np.ndarray
    diverged: np.ndarray
    snap_count: np.ndarray


def counters(ctr: np.ndarray) -> Counters:
    """Counters of the (L, N_CTR) protocol counters of every lane."""
    c = np.asarray(ctr)
    return Counters(
        c[:, kn.CTR_STEP],
        c[:, kn.CTR_TRIAL],
        c[:, kn.CTR_SUCCESS],
        c[:, kn.CTR_STOPPED] > 0,
        c[:, kn.CTR_FALLS],
        c[:, kn.CTR_NANS],
        c[:, kn.CTR_DIVERGED] > 0,
        c[:, kn.CTR_SNAPS],
    )


# ----------------------------------------------------------------------------------------------
# the lanes' policy files and the pool
# ----------------------------------------------------------------------------------------------


def write_lane_files(sw: sweep_mod.Sweep, directory: Path) -> list[str]:
    """One policy file per distinct (parameters, initial policy) of the sweep's lanes, in
    `directory`; the path of each lane's file, in lane order."""
    files, paths = {}, []
    for ln, p in zip(sw.lanes, sw.params):
        key = (id(p), None if ln.init is None else ln.init.weights_sha256)
        if key not in files:
            state = learner.init(p.net, p.trial.w_sigma0)
            if ln.init is not None:
                state = state._replace(w_mu=ln.init.w_mu, w_c=ln.init.w_c, w_sigma=ln.init.w_sigma)
            meta = {"sweep": sw.path, "lane": ln.lane, "experiment": ln.experiment}
            pol = policy_from_lane_params(
                directory / f"lane{ln.lane:07d}.npz", p, meta, physics=sw.physics, learner_state=state, proxy=sw.proxy
            )
            files[key] = str(pol.path)
        paths.append(files[key])
    return paths


class _InProcess(cf.Executor):
    """An executor that runs each task when it is submitted (processes = 1)."""

    def submit(self, fn, /, *args, **kwargs):
        f = cf.Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the caller through the future, as a pool would
            f.set_exception(exc)
        return f


def _pool(processes: int, files: list[str], seeds: list[int], sensors: list, worker_update: str) -> cf.Executor:
    if processes == 1:
        worker.init(files, seeds, sensors, worker_update=worker_update)
        return _InProcess()
    return cf.ProcessPoolExecutor(
        processes,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=worker.init,
        initargs=(files, seeds, sensors, True, worker_update),
    )


def _result(fut: cf.Future, what: str):
    try:
        return fut.result()
    except cf.process.BrokenProcessPool as exc:
        raise RuntimeError(
            f"a native worker process died while running {what} ({exc}); rerun the "
            "same command to resume from the last checkpoint"
        ) from None


def _compile(policy_file: str, seed: int) -> float:
    """Compile (or load from numba's cache) the kernel in this process: one lane, one step. s."""
    t0 = time.perf_counter()
    Lane(Policy.load(policy_file), seed).run(1)
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------------------------
# the run
# ----------------------------------------------------------------------------------------------


def run_native(
    sw: sweep_mod.Sweep,
    out,
    chunk_steps: int = 2000,
    max_steps: int | None = None,
    max_seconds: float | None = None,
    checkpoint_every: int = 20,
    keep: int = 3,
    progress: bool = True,
    finish: bool = False,
    processes: int | None = None,
    choice: str = "",
) -> batch.RunResult:
    """Run (or resume) sweep `sw` natively in run directory `out` until every lane stops or a cap.

    Arguments as cpgjax.batch.run_sweep's (chunk_steps: learning steps per lane and task;
    checkpoint_every: rounds between checkpoints); processes: worker processes (default
    `default_processes`); choice: why this backend was chosen (recorded in run.json). ValueError
    for a sweep the engine refuses (`refusal`) or a run directory of another sweep or backend."""
    t_start = time.time()
    commit = batch.source_commit()
    if why := refusal(sw):
        raise ValueError(f"{sw.path}: the native backend cannot run this sweep: {why}")
    for name, v, lo in (
        ("chunk_steps", chunk_steps, 1),
        ("checkpoint_every", checkpoint_every, 1),
        ("keep", keep, 1),
        ("processes", 1 if processes is None else processes, 1),
    ):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    teams = sw.n_lanes // sw.workers
    processes = default_processes(teams) if processes is None else min(processes, teams)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with rundir.RunLock(out), tempfile.TemporaryDirectory(prefix="cpgjax-native-") as tmp:
        return _run_locked(
            sw,
            out,
            Path(tmp),
            t_start,
            commit,
            chunk_steps,
            max_steps,
            max_seconds,
            checkpoint_every,
            keep,
            progress,
            finish,
            processes,
            choice,
        )


def _device_info(commit: str, processes: int, choice: str) -> dict:
    try:
        import numba

        numba_version = numba.__version__
    except ImportError:
        numba_version = None
    cpu = batch.cpu_model()
    return {
        "commit": commit,
        "sweep_backend": "native",
        "backend_choice": choice,
        "backend": "cpu",
        "bit_repeatable": True,
        "not_repeatable_because": None,
        "device": cpu,
        "n_devices": 1,
        "processes": processes,
        "kernel_compiled": kn.COMPILED,
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "versions": {**batch.package_versions(), "numba": numba_version},
        "cpu": cpu,
        "gpu": None,
    }


def _run_locked(
    sw,
    out: Path,
    tmp: Path,
    t_start: float,
    commit: str,
    chunk_steps: int,
    max_steps,
    max_seconds,
    checkpoint_every: int,
    keep: int,
    progress: bool,
    finish: bool,
    processes: int,
    choice: str,
) -> batch.RunResult:
    res = batch.open_run_dir(sw, out)
    L, dt = sw.n_lanes, float(sw.params[0].learner.dt)
    log, ckdir, prog = out / "trials.csv", out / "checkpoints", out / "progress.csv"
    mj, model_info = batch.sweep_mj_model(sw)
    del mj  # the lanes build their own models from their policy files
    files = write_lane_files(sw, tmp)
    seeds = [ln.seed for ln in sw.lanes]
    sensors = [(int(p.sensor.obs_delay), float(p.sensor.obs_noise)) for p in sw.params]
    compile_s = _compile(files[0], seeds[0])

    resumed_from = checkpoint.latest_step(ckdir)
    if resumed_from is not None:
        loaded, meta, _ = restore_states(ckdir)
        if meta.get("sweep_id") != res["sweep_id"]:
            raise ValueError(f"{ckdir}: checkpoint of sweep id {meta.get('sweep_id')}, expected {res['sweep_id']}")
        if len(loaded) != L:
            raise ValueError(f"{ckdir}: checkpoint of {len(loaded)} lanes, the sweep has {L}")
        with open(log, "r+b") as f:
            f.truncate(int(meta["log_bytes"]))
        states: list[dict | None] = list(loaded)
        chunks = int(meta["chunks"])
        ctr = np.stack([s["ctr"] for s in loaded])
        if progress:
            print(f"[{sw.name}] resuming from checkpoint at step {resumed_from}", file=sys.stderr)
    else:
        rundir.atomic_write(log, (",".join(TRIAL_COLUMNS) + "\n").encode())
        states = [None] * L
        chunks = 0
        ctr = np.zeros((L, kn.N_CTR), np.int64)
        ctr[:, kn.CTR_SUCCESS] = -1
    if not prog.exists():
        rundir.atomic_write(prog, (",".join(batch.PROGRESS_COLUMNS) + "\n").encode())
    runs = batch.invocations(out)
    invocation = max((r["invocation"] for r in runs), default=-1) + 1
    H = counters(ctr)
    started = {
        "invocation": invocation,
        "running": True,
        "started_utc": batch.utc(t_start),
        "steps_from": int(H.step.max()),
        "resumed_from": resumed_from,
        "argv": sys.argv,
        **model_info,
        **_device_info(commit, processes, choice),
    }
    rundir.write_json(out / "run.json", runs + [started])
    if progress:
        print(
            f"[{sw.name}] {L} lanes on {processes} native worker process(es), kernel ready in {compile_s:.1f} s",
            file=sys.stderr,
            flush=True,
        )
    snap = batch.SnapshotWriter(sw.params[0].net)
    stop_rules = jax.tree.map(np.asarray, sweep_mod.stacked([p.trial for p in sw.params]))

    def save_checkpoint():
        step = int(H.step.max())
        arrays = pack_states(states)
        checkpoint.save(
            ckdir,
            step,
            arrays,
            {
                "sweep_id": res["sweep_id"],
                "backend": "native",
                "chunks": chunks,
                "log_bytes": log.stat().st_size,
                "step": step,
                "shapes": shapes(arrays),
            },
            keep=keep,
        )

    def weights(i):
        lw, st = states[i]["lw"], states[i]["st"]
        return lw[kn.L_W_MU].copy(), lw[kn.L_W_C].copy(), float(st[kn.S_W_SIGMA])

    stopped = H.stopped.copy()
    M = sw.workers
    groups = [range(g * M, (g + 1) * M) for g in range(L // M)]  # a task's lanes: one lane, or a team
    trials0, ran, lane_steps = int(H.trial.sum()), 0, 0
    pending: dict[int, dict[int, list[worker.ChunkResult]]] = {}  # round -> group -> its lanes' results
    latest: list[dict | None] = list(states)  # each lane's state after its latest returned chunk
    inflight: dict[cf.Future, tuple[int, int]] = {}  # -> (group, round)
    t_loop = time.time()
    stop_after = None  # set at the max_seconds cap: the last round to run

    def goes_on(g: int, stop, step) -> bool:  # a group runs another round: a lane runs, below max_steps
        return not all(stop[i] for i in groups[g]) and (
            max_steps is None or max(int(step[i]) for i in groups[g]) < max_steps
        )

    # groups ready for their next round: `queue` (round, group) within the run-ahead limit, `later`
    # round -> groups beyond it; a group that stopped or reached max_steps leaves both
    queue = collections.deque((0, g) for g in range(len(groups)) if goes_on(g, stopped, ctr[:, kn.CTR_STEP]))
    later: dict[int, list[int]] = {}
    members = len(queue)  # groups that run round `ran`

    with _pool(processes, files, seeds, sensors, sw.worker_update) as pool:
        while True:
            if stop_after is None and max_seconds is not None and time.time() - t_start > max_seconds:
                stop_after = ran  # the oldest incomplete round is the last
            if stop_after is not None and ran > stop_after:
                break
            limit = ran + AHEAD if stop_after is None else stop_after + 1  # rounds [ran, limit) may start
            while queue and len(inflight) < 2 * processes:
                r, g = queue.popleft()
                if r >= limit:  # beyond the max_seconds cap's last round: not run in this invocation
                    continue
                if ran == 0 and r == 0 and (out / "eval.csv").exists():
                    (out / "eval.csv").unlink()  # an earlier --finish evaluation: learning moves on now
                task = pool.submit(worker.learn, tuple(groups[g]), chunk_steps, [latest[i] for i in groups[g]])
                inflight[task] = (g, r)
            if not inflight:
                break
            finished, _ = cf.wait(list(inflight), return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                g, r = inflight.pop(fut)
                crs = _result(
                    fut, f"lane {groups[g][0]}" if M == 1 else f"the team of lanes {groups[g][0]}..{groups[g][-1]}"
                )
                pending.setdefault(r, {})[g] = crs
                for cr in crs:
                    latest[cr.lane] = cr.state
                    lane_steps += cr.steps
                if goes_on(
                    g, {cr.lane: cr.stopped for cr in crs}, {cr.lane: cr.state["ctr"][kn.CTR_STEP] for cr in crs}
                ):
                    if r + 1 < ran + AHEAD:
                        queue.append((r + 1, g))
                    else:
                        later.setdefault(r + 1, []).append(g)
            while ran in pending and len(pending[ran]) == members:  # write every complete round, in order
                got = pending[ran]
                rows, newly = [], []
                for g in sorted(got):
                    for cr in got[g]:
                        i = cr.lane
                        rows += cr.records
                        for s in cr.snapshots:
                            snap.save(
                                batch.lane_dir(out, i) / f"trial_{s.trial:06d}.npz",
                                i,
                                s.trial,
                                s.w_mu,
                                s.w_c,
                                s.w_sigma,
                            )
                        states[i] = cr.state
                        ctr[i] = cr.state["ctr"]
                        if cr.stopped and not stopped[i]:
                            newly.append(i)
                rows.sort(key=lambda row: (row[2], row[0]))
                rundir.append(log, batch.rows_text(rows))
                H = counters(ctr)
                for i in newly:
                    stopped[i] = True
                    snap.save(batch.lane_dir(out, i) / "final.npz", i, int(ctr[i, kn.CTR_TRIAL]), *weights(i))
                rundir.write_json(out / "lanes.json", batch.lane_summary(H))
                del pending[ran]
                ran += 1
                chunks += 1
                members = sum(1 for g in got if goes_on(g, stopped, ctr[:, kn.CTR_STEP]))
                queue.extend((ran + AHEAD - 1, g) for g in later.pop(ran + AHEAD - 1, []))
                row = batch.progress_row(invocation, chunks, time.time() - t_start, compile_s, H)
                rundir.append(prog, row)
                if ran % checkpoint_every == 0:
                    save_checkpoint()
                if progress:
                    wall = time.time() - t_loop
                    left = batch.remaining_steps(H, stop_rules, max_steps, M)
                    batch.progress_line(
                        sw.name,
                        dt,
                        int(H.trial.sum()) - trials0,
                        ran * chunk_steps,
                        wall,
                        H,
                        L,
                        left,
                        max_seconds,
                        time.time() - t_start,
                        lane_steps=lane_steps,
                        where=f" on {processes} processes",
                    )
        for fut in list(inflight):  # rounds beyond the last written one: dropped, rerun on resume
            fut.cancel()
        if ran % checkpoint_every != 0 and states[0] is not None:
            save_checkpoint()
        if all(s is not None for s in states):
            for i in range(L):
                snap.save(batch.lane_dir(out, i) / "last.npz", i, int(ctr[i, kn.CTR_TRIAL]), *weights(i))
        rundir.write_json(out / "lanes.json", batch.lane_summary(H))
        complete = bool(np.all(H.stopped))
        if (complete or finish) and not (out / "eval.csv").exists() and sw.eval_trials > 0:
            if progress:
                print(
                    f"[{sw.name}] evaluating the final policies ({sw.eval_trials} trials per lane and phase)",
                    file=sys.stderr,
                    flush=True,
                )
            futs = [pool.submit(worker.evaluate, i, sw.eval_trials, weights(i)) for i in range(L)]
            rows = [row for i, f in enumerate(futs) for row in _result(f, f"the evaluation of lane {i}")]
            order = {p: k for k, (p, _) in enumerate(worker.EVAL_PHASES)}
            rows.sort(key=lambda row: (order[row[0]], row[3], row[1]))
            rundir.atomic_write(out / "eval.csv", batch.csv_text(("phase",) + TRIAL_COLUMNS, rows).encode())
    wall = time.time() - t_start
    steps = int(H.step.max())
    info = {
        **{k: v for k, v in started.items() if k != "running"},
        "wall_s": round(wall, 3),
        "compile_s": round(compile_s, 3),
        "chunk_steps": chunk_steps,
        "steps_to": steps,
        "chunks_run": ran,
        "lanes": L,
        "lane_steps": lane_steps,
        "trials": int(H.trial.sum()),
        "complete": complete,
        "evaluated_at_cap": bool(finish and not complete and (out / "eval.csv").exists()),
    }
    rundir.write_json(out / "run.json", runs + [info])
    return batch.RunResult(out, steps, chunks, int(H.trial.sum()), complete, resumed_from, wall, compile_s)
