"""The batch engine: every lane of a sweep in one jitted program, a host loop between chunks.

    run_chunk = jit(scan over n_steps of trial.step_batch)     (vmap over lanes inside each step)

One compiled program serves every lane whatever its parameter values (they are traced arrays with
a leading lane axis); the MJX model is an argument. A chunk computes every lane's standing start
once (trial.standing_batch: the reset's mjx.forward, which depends only on the lane's parameters);
a lane whose trial ended selects it, with its CPG perturbed, on the step where it ended
(trial.step_batch). No step branches: a batch-level `lax.cond` makes the host read its predicate
every step, and the GPU already idles for a large part of a step (reports/performance.md).

What the lanes start from and learn on (`run_sweep`): every lane's learner starts from its
sweep's initial policy (`init_policy`, cpgjax/sweep.py; `sweep.init_weights`, else learner.init's
zeros and trial.w_sigma0), and the batch's input ring has the length of its largest
sensor.obs_delay (`delay_slots`; 0 = none, the program of a sweep without delay). The MJX model
is `sweep_model(sw)`: mjcf/qrio_like.xml, or for a sweep with a [proxy] section the hardware
proxy's (cpgjax/proxy.py; same shapes, so the same compiled program), whose per-lane torque limit,
gyro cutoff and input delay and noise the sweep has put into the lanes' parameters.

Host loop (`run_sweep`), holding the run directory's lock (cpgjax/rundir.py: one writer at a
time; a second run on the same directory is refused, naming the holder), after each chunk of
`chunk_steps` learning steps:

1. trial ends (a per-step `TrialRecord` of shape (n_steps, L)) become rows appended to
   ``trials.csv`` (flushed and fsynced);
2. new policy snapshots (every 50 trials) are written as ``.npz`` files, and the final policy of
   each lane that stopped in the chunk;
3. every `checkpoint_every` chunks (and when the loop ends) the whole batch state is saved with
   Orbax, with the byte length of ``trials.csv`` in its metadata;
4. a progress line: trials/s, successes, lanes still running, and an estimate of the share done
   and the time left if no lane succeeds from now on (`remaining_steps`).

Resume: started again on the same directory, the run restores the latest checkpoint, truncates
``trials.csv`` to the length recorded in it (rows written after that checkpoint are produced again,
identically) and continues. Every random draw is keyed by the lane's own step counter, so the
resumed run equals an uninterrupted one bit for bit (tests/test_batch.py) wherever the device
repeats a chunk bit for bit: the CPU does; a GPU with JAX physics only under
``XLA_FLAGS=--xla_gpu_deterministic_ops=true``; a GPU with Warp physics does not
(`not_repeatable`, recorded in run.json as ``bit_repeatable``). Results do not depend
on `chunk_steps` either, except that a `max_steps` cap is rounded up to whole chunks.

After every lane has stopped, two short evaluation phases run on the same compiled program with
changed trial parameters: ``reference`` (the start-up controller alone: its walking speed is the
bar for the speed milestone) and ``final`` (each lane's final policy, learning off, noise off:
does it still walk 20 s, how fast), both on the model and with the input delay and noise the
lanes learned with. Their rows go to ``eval.csv``. A run that must end before its
slowest lane (a wall-time cap) can ask for them at its cap (`finish=True`, `cpgjax sweep --finish`):
lanes still running are then evaluated with their policy at the cut, and lanes.json says which
lanes had not stopped. Resumed later, the run deletes that eval.csv as soon as learning moves on.

Run directory (all plain files; `analysis/` reads only these):

    sweep.toml        copy of the sweep file
    sweep.json        resolved sweep (cpgjax.sweep.resolved, compact: what the lanes share once):
                      every lane's parameters, seed and initial policy (path, hashes, source), the
                      [proxy] parameters; cpgjax.sweep.lane_entries reads each lane's entry
    trials.csv        one row per finished trial (columns TRIAL_COLUMNS)
    eval.csv          evaluation rows: phase + TRIAL_COLUMNS
    run.json          one entry per invocation (`invocations`), numbered as in progress.csv: wall
                      and compile time, steps, device, CPU and GPU model, package versions, commit,
                      argv, model_sha256 (of mjcf/qrio_like.xml; `cpgjax export` refuses a changed
                      model), proxy (the ProxyParams the model was built with, or null),
                      sweep_backend ("mjx"; "native" where cpgjax/native/engine.py wrote the same
                      directory) and backend_choice (why, cpgjax/backend.py). Written
                      when an invocation starts ("running": true) and when it ends; an invocation
                      killed in between is marked "killed" at the next start, with its wall time
                      from its progress rows
    lock              the writer's lock and who holds it (cpgjax/rundir.py)
    lanes.json        per-lane summary (trials, success_trial, stopped, falls, NaNs, diverged, steps),
                      rewritten after every chunk
    progress.csv      one row per chunk (columns PROGRESS_COLUMNS): the invocation (index into
                      run.json), the step reached, the wall and compile seconds since that
                      invocation started, lanes running, succeeded, and stopped after a success,
                      trials: how a sweep's wall time was spent (analysis/progress.py)
    snapshots/lane_LLL/trial_TTTTTT.npz   policy after TTTTTT trials (every snapshot_every)
    snapshots/lane_LLL/final.npz          policy when the lane stopped
    snapshots/lane_LLL/last.npz           policy at the end of the latest invocation
    checkpoints/<step>/                   Orbax checkpoints (the newest `keep`)

A snapshot ``.npz`` holds: lane, trial, w_mu (K,), w_c (K,), w_sigma (), sigma () (eq 33),
centres (K, 2), scales (K, 2), x_low (2,), x_high (2,) (the NGnet), and the policy mean on a
GRID_N x GRID_N grid over the NGnet box: grid_roll (G,), grid_pitch (G,), mu_grid (G, G)
(roll index first), so analysis needs no NGnet code.

Stopped lanes keep being stepped (vmap runs every lane) with their state frozen by `where()`, so
a stopped lane costs exactly what a running one does: measured on the 2-core CPU, a 100-step chunk
with every lane stopped took 0.21 s vs 0.19 s running (4 lanes), 0.47 vs 0.51 s (16 lanes), 0.76
vs 0.73 s (27 lanes). The batch is not compacted: every new batch size is a new compile (about
60 s on that CPU), and on a GPU a step's latency hardly depends on the batch size at Table 1's
widths (583 us at 1 lane, 629 us at 27 on an H100: docs/design-notes.md, 'Engine choices'), so
dropping stopped lanes would buy nothing there. The wall time of a sweep is that of its slowest lane.

Several devices: the lane axis is split over a 1-D mesh ("lanes") of every visible device
(`run_sweep(devices=...)` picks others). The chunk program is jit(shard_map(...)): each device
runs the one-device program on its block of lanes, with the model replicated, and no data moves
between devices during a chunk (each device decides its own reset `cond`). A lane count that is
not a multiple of the device count is padded at the end with phantom lanes (copies of lane 0's
parameters and state, marked stopped): they are frozen like any stopped lane, report no trial
ends and take no snapshots, and every file (trials.csv, eval.csv, lanes.json, snapshots,
checkpoints, progress counts) holds the real lanes only. The batch is initialised on the default
device exactly as on one device and then padded and split, so the initial state does not depend
on the device count; checkpoints hold the real lanes, so a run resumes on any device count. On one
device the results are those of the unsharded program bit for bit (trials.csv, eval.csv and every
snapshot of tests/test_batch.py's sweep compared with the code before sharding). On N devices the
same trials end at the same steps over short horizons, but the floats are not bitwise those of
one device: a device's program works on L/N lanes, which XLA compiles differently, and the gait
amplifies the rounding difference (tests/test_sharding.py gives the numbers). A resume on the
same device count stays bit for bit. run.json records n_devices and lanes_padded.

MJX's Warp implementation (`[sweep] physics_impl = "warp"`, cpgjax/robot.py "Implementation")
runs the same programs on one device: the lanes start from `robot.lane_data(mj, physics, L)`
(`init_batch`'s `like`: one contact pool for all L lanes, which vmap steps as one Warp batch), the
pool has no lane axis, so lane states merge through `robot.select`, and run.json records
physics_impl.

Measured throughput (2-core CPU shared with other jobs, jax 0.10.2, 100-step chunks): 1 lane 732
lane-steps/s (11.7 x real time), 4 lanes 2122, 16 lanes 3115, 27 lanes 3705 (137 batch steps/s,
2.2 x real time per lane). Compile of the chunk program 55-76 s cold (persistent cache: a few s),
of the batch initialiser 20-75 s. 25-step chunks cost about 0.09 s more each than their share of
a 100-step chunk would (4 lanes): keep chunks at hundreds of steps.
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import io
import json
import os
import platform
import socket
import sys
import time
from pathlib import Path
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from cpgjax import checkpoint, ngnet, proxy, robot, rundir, sweep as sweep_mod, trial

TRIAL_COLUMNS = ("lane", "trial", "step", "return", "length", "switch_time", "fell", "nan", "speed", "sigma")
GRID_N = 41  # policy-mean grid for figures (Fig. 10), points per axis


class RunResult(NamedTuple):
    """What `run_sweep` did. complete: every lane stopped and the evaluation is written."""

    out: Path
    steps: int
    chunks: int
    trials: int
    complete: bool
    resumed_from: int | None
    wall_s: float
    compile_s: float


def _run_chunk(model, P, S, n_steps: int, workers: int = 1, worker_update: str = "sum", physics=None):
    standing = trial.standing_batch(model, P, S)  # the resets' costly part, once per chunk

    def body(s, _):
        return trial.step_batch(model, P, s, workers, worker_update, physics, standing)

    return jax.lax.scan(body, S, None, length=n_steps)


run_chunk = jax.jit(_run_chunk, static_argnames=("n_steps", "workers", "worker_update", "physics"))
run_chunk.__doc__ = """(state, records) after n_steps learning steps of every lane (records: TrialRecord
of arrays (n_steps, L)). Jitted; n_steps, workers, worker_update and physics (trial.step_batch: the
robot.Physics the model was built with, None = nominal) are static."""


def _init_batch(model, P, keys, init, n_delay: int = 0, like=None):
    robot.check_lanes(like, int(np.shape(keys)[0]))
    return jax.vmap(partial(trial.init_lane, n_delay=n_delay, like=like), in_axes=(None, 0, 0, 0))(model, P, keys, init)


_init_batch_jit = jax.jit(_init_batch, static_argnames=("n_delay",))


def init_batch(model, P, keys, init=None, n_delay: int = 0, like=None):
    """Fresh LaneState of every lane (trial.init_lane under vmap), jitted. init: stacked
    trial.PolicyWeights; None: `start_weights(P)`, the same program (one compile whatever the
    caller passes); n_delay (static): length of the input ring, at least `delay_slots(P)`; like:
    what a Warp model's lanes start from, `robot.lane_data(m, physics, L)` for at least the L
    lanes (None for JAX; ValueError if too small)."""
    init = start_weights(P) if init is None else init
    return _init_batch_jit(model, P, keys, init, n_delay=n_delay, like=like)


def start_weights(P) -> trial.PolicyWeights:
    """learner.init's weights for every lane of stacked LaneParams P: w_mu = w_c = 0 (L, K) and
    w_sigma = trial.w_sigma0 (L,), float32."""
    L, K = np.shape(P.net.centres)[:2]
    zeros = jnp.zeros((L, K), jnp.float32)
    return trial.PolicyWeights(zeros, zeros, jnp.asarray(P.trial.w_sigma0, jnp.float32))


def delay_slots(P) -> int:
    """The input-ring length a batch with stacked LaneParams P needs: its largest
    sensor.obs_delay (0: no ring, trial.py)."""
    d = np.asarray(P.sensor.obs_delay)
    return int(d.max()) if d.size else 0


def sweep_mj_model(sw: sweep_mod.Sweep):
    """(mujoco.MjModel, model record) of `sweep_model`."""
    mj, _ = robot.load_model(physics=sw.physics)
    if sw.proxy is not None:
        mj = proxy.proxy_mj_model(mj, sw.proxy)
    sha = hashlib.sha256(robot.DEFAULT_XML.read_text().encode()).hexdigest()
    return mj, {
        "model_sha256": sha,
        "proxy": sw.proxy._asdict() if sw.proxy is not None else None,
        "physics_dt": sw.physics.physics_dt,
        "physics_impl": sw.physics.impl,
        "solver_loop": sw.physics.solver_loop,
    }


def sweep_model(sw: sweep_mod.Sweep):
    """(mjx.Model, model record) the lanes of `sw` learn on: mjcf/qrio_like.xml, or with a
    [proxy] section its hardware proxy (cpgjax.proxy.proxy_mj_model: same shapes, so the same
    compiled program), with the sweep's timestep and MJX implementation (`sw.physics`,
    robot.load_model / robot.put_model). The record is JSON data for run.json: model_sha256 (of
    the XML the model is built from), proxy (the ProxyParams, or None), physics_dt (s) and
    physics_impl."""
    mj, info = sweep_mj_model(sw)
    return robot.put_model(mj, sw.physics), info


LANE_AXIS = "lanes"  # the one mesh axis: lanes are split over devices, nothing else is


def lane_mesh(devices=None) -> Mesh:
    """1-D `Mesh` with axis "lanes" over `devices` (default: every visible `jax.devices()`)."""
    return Mesh(np.array(list(jax.devices() if devices is None else devices)), (LANE_AXIS,))


def sharded_chunk(mesh: Mesh, n_steps: int, workers: int = 1, worker_update: str = "sum", physics=None):
    """run_chunk split over `mesh`: jit(shard_map(scan of step_batch)).

    P and S (leading lane axis) are split into contiguous blocks of L / n_devices lanes, the model
    is replicated, the records come back split on their lane axis (axis 1). Each device runs the
    one-device program on its own lanes and nothing is exchanged between devices. L must be
    divisible by the device count (run_sweep pads with stopped phantom lanes). check_vma=False: the
    body uses no collectives, so the check has nothing to guard. With workers = M > 1 (teams sharing a learner,
    trial.share_weights) a device's block must hold whole teams (`lane_layout` pads so).
    physics: the robot.Physics the model was built with (None = nominal)."""
    lanes, rep = PartitionSpec(LANE_AXIS), PartitionSpec()
    f = jax.shard_map(
        partial(_run_chunk, n_steps=n_steps, workers=workers, worker_update=worker_update, physics=physics),
        mesh=mesh,
        in_specs=(rep, lanes, lanes),
        out_specs=(lanes, PartitionSpec(None, LANE_AXIS)),
        check_vma=False,
    )
    sh = lambda spec: NamedSharding(mesh, spec)  # noqa: E731
    return jax.jit(
        f, in_shardings=(sh(rep), sh(lanes), sh(lanes)), out_shardings=(sh(lanes), sh(PartitionSpec(None, LANE_AXIS)))
    )


_COMPILED: dict = {}


def release_compiled() -> None:
    """Drop the chunk programs `compiled_chunk` holds for this process (jax.clear_caches does not
    reach them): their memory, and the next call compiles afresh."""
    _COMPILED.clear()


def compiled_chunk(
    model, P, S, n_steps: int, mesh: Mesh | None = None, workers: int = 1, worker_update: str = "sum", physics=None
):
    """(executable, compile seconds) of `sharded_chunk(mesh, n_steps, workers, worker_update,
    physics)` for
    these argument shapes, compiled once per process (0 s when cached; the persistent compilation cache speeds the first
    one up). mesh: default `lane_mesh()` (all devices). The executable takes P and S split on
    the mesh and the model replicated on it (`place_lanes`, `place_model`; on one device, any
    arrays). Raises ValueError if the lane count is not divisible into whole teams per device."""
    mesh = lane_mesh() if mesh is None else mesh
    n_lanes, n_dev = int(np.shape(S.stopped)[0]), mesh.devices.size
    if n_lanes % (n_dev * workers):
        raise ValueError(
            f"{n_lanes} lanes cannot be split evenly over {n_dev} devices in teams of "
            f"{workers}: pad the batch (run_sweep does) or use another mesh"
        )

    def sig(x):
        return f"{np.shape(x)}{np.dtype(x.dtype if hasattr(x, 'dtype') else np.asarray(x).dtype).str}"

    spec = jax.tree.map(sig, (model, P, S))
    key = (
        n_steps,
        workers,
        worker_update,
        physics,
        tuple(d.id for d in mesh.devices.flat),
        jax.tree.structure((model, P, S)),
        tuple(jax.tree.leaves(spec)),
    )
    if key in _COMPILED:
        return _COMPILED[key], 0.0
    t0 = time.time()
    exe = sharded_chunk(mesh, n_steps, workers, worker_update, physics).lower(model, P, S).compile()
    _COMPILED[key] = exe
    return exe, time.time() - t0


class LaneLayout(NamedTuple):
    """How a batch of `n_lanes` lanes lies on `mesh`: padded to `n_padded` (the next multiple of
    the device count) with phantom lanes L..n_padded-1 at the end (on the last devices)."""

    mesh: Mesh
    n_lanes: int
    n_padded: int


def lane_layout(n_lanes: int, devices=None, workers: int = 1) -> LaneLayout:
    """LaneLayout of `n_lanes` lanes over `devices` (default: all visible), padded so that every
    device holds whole teams of `workers` lanes (n_lanes is a multiple of workers)."""
    mesh = lane_mesh(devices)
    unit = mesh.devices.size * workers
    return LaneLayout(mesh, n_lanes, -(-n_lanes // unit) * unit)


def place_model(lay: LaneLayout, model):
    """The model (any pytree) replicated on every device of the layout."""
    return jax.device_put(model, NamedSharding(lay.mesh, PartitionSpec()))


def place_lanes(lay: LaneLayout, tree, stopped_phantoms: bool = False):
    """`tree` (leading axis of n_lanes on every leaf) padded to n_padded with copies of lane 0 and
    split over the mesh. stopped_phantoms: `tree` is a LaneState; the phantom lanes are marked
    stopped, so step_batch freezes them and they report no trial ends and take no snapshots
    (they cost what a real lane costs, like any stopped lane)."""
    k = lay.n_padded - lay.n_lanes
    if k:
        tree = jax.tree.map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[:1], k, 0)]), tree)
        if stopped_phantoms:
            tree = tree._replace(stopped=np.arange(lay.n_padded) >= lay.n_lanes)
    return jax.device_put(tree, NamedSharding(lay.mesh, PartitionSpec(LANE_AXIS)))


def real_lanes(lay: LaneLayout, tree):
    """The first n_lanes lanes of every leaf of `tree` (phantoms dropped), as NumPy arrays; an
    unpadded tree whole (a Warp Data's shared contact pool has no lane axis)."""
    if lay.n_padded == lay.n_lanes:
        return jax.tree.map(np.asarray, tree)
    return jax.tree.map(lambda x: np.asarray(x)[: lay.n_lanes], tree)


def _counters(lay: LaneLayout, S):
    """S's per-lane counters (step, trial, stopped, success_trial, snap_count, n_falls, n_nan,
    diverged) of the real lanes on host; the env, learner and snapshot ring stay on device (None)."""
    return real_lanes(
        lay,
        S._replace(
            env=None, learner=None, snap_w_mu=None, snap_w_c=None, snap_w_sigma=None, snap_trial=None, obs_buf=None
        ),
    )


def _save_npz(path: Path, **arrays) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    rundir.atomic_write(path, buf.getvalue())


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.9g}"


def record_rows(rec: trial.TrialRecord) -> list[tuple]:
    """Rows (TRIAL_COLUMNS) of the trials that ended in a chunk, in (step, lane) order."""
    r = jax.tree.map(np.asarray, rec)
    steps, lanes = np.nonzero(r.ended)
    return [
        (
            int(lane),
            int(r.trial[s, lane]),
            int(r.step[s, lane]),
            r.ret[s, lane],
            r.length[s, lane],
            r.switch_time[s, lane],
            bool(r.fell[s, lane]),
            bool(r.nan[s, lane]),
            r.speed[s, lane],
            r.sigma[s, lane],
        )
        for s, lane in zip(steps, lanes)
    ]


def rows_text(rows, prefix: str = "") -> str:
    return "".join(prefix + ",".join(_fmt(v) for v in row) + "\n" for row in rows)


def csv_text(columns, rows) -> str:
    """A whole CSV file of the run directory (trials.csv, eval.csv): the header, then the rows as
    run_sweep formats them (bools 0/1, ints as is, floats to 9 significant digits)."""
    return ",".join(columns) + "\n" + rows_text(rows)


class SnapshotWriter:
    """Writes policy snapshots (npz) with the NGnet layout and the policy-mean grid."""

    def __init__(self, net):
        self.net = {k: np.asarray(getattr(net, k)) for k in net._fields}
        lo, hi = self.net["x_low"], self.net["x_high"]
        self.roll = np.linspace(lo[0], hi[0], GRID_N, dtype=np.float32)
        self.pitch = np.linspace(lo[1], hi[1], GRID_N, dtype=np.float32)
        xs = np.stack(np.meshgrid(self.roll, self.pitch, indexing="ij"), -1).reshape(-1, 2)
        self.B = np.asarray(ngnet.basis(net, jnp.asarray(xs)), np.float64)  # (G*G, K)

    def save(self, path: Path, lane: int, n_trial: int, w_mu, w_c, w_sigma) -> None:
        w_mu, w_c = np.asarray(w_mu, np.float32), np.asarray(w_c, np.float32)
        w_sigma = np.float32(w_sigma)
        _save_npz(
            path,
            lane=np.int32(lane),
            trial=np.int32(n_trial),
            w_mu=w_mu,
            w_c=w_c,
            w_sigma=w_sigma,
            sigma=np.float32(1.0 / (1.0 + np.exp(-float(w_sigma)))),
            grid_roll=self.roll,
            grid_pitch=self.pitch,
            mu_grid=(self.B @ w_mu.astype(np.float64)).reshape(GRID_N, GRID_N).astype(np.float32),
            **self.net,
        )


def lane_dir(out: Path, lane: int) -> Path:
    return out / "snapshots" / f"lane_{lane:03d}"


def _write_snapshots(out: Path, pol: SnapshotWriter, S, written: np.ndarray) -> np.ndarray:
    """Write the snapshots taken since `written` (per real lane); S may hold phantom lanes after
    the len(written) real ones."""
    count = np.asarray(S.snap_count)[: len(written)]
    if np.any(count - written > trial.SNAPSHOT_SLOTS):
        lane = int(np.argmax(count - written))
        raise RuntimeError(
            f"lane {lane} took {int(count[lane] - written[lane])} policy snapshots in "
            f"one chunk, more than the {trial.SNAPSHOT_SLOTS} slots: use a smaller "
            "--chunk-steps (or a larger trial.snapshot_every)"
        )
    if np.any(count > written):
        w_mu, w_c, w_sig, tr = (np.asarray(a) for a in (S.snap_w_mu, S.snap_w_c, S.snap_w_sigma, S.snap_trial))
        for lane in np.nonzero(count > written)[0]:
            for c in range(int(written[lane]), int(count[lane])):
                k = c % trial.SNAPSHOT_SLOTS
                pol.save(
                    lane_dir(out, lane) / f"trial_{int(tr[lane, k]):06d}.npz",
                    int(lane),
                    int(tr[lane, k]),
                    w_mu[lane, k],
                    w_c[lane, k],
                    w_sig[lane, k],
                )
    return count.copy()


def _write_policies(out: Path, pol: SnapshotWriter, S, lanes, name: str) -> None:
    if len(lanes) == 0:
        return
    L = jax.tree.map(np.asarray, S.learner)
    tr = np.asarray(S.trial)
    for lane in lanes:
        pol.save(
            lane_dir(out, lane) / f"{name}.npz", int(lane), int(tr[lane]), L.w_mu[lane], L.w_c[lane], L.w_sigma[lane]
        )


def lane_summary(S) -> list[dict]:
    """Per-lane counters of a batch state as JSON-able dicts."""
    a = {
        k: np.asarray(getattr(S, k))
        for k in ("trial", "success_trial", "stopped", "n_falls", "n_nan", "diverged", "step")
    }
    return [
        {
            "lane": i,
            "trials": int(a["trial"][i]),
            "success_trial": (int(a["success_trial"][i]) if a["success_trial"][i] >= 0 else None),
            "stopped": bool(a["stopped"][i]),
            "falls": int(a["n_falls"][i]),
            "nans": int(a["n_nan"][i]),
            "diverged": bool(a["diverged"][i]),
            "steps": int(a["step"][i]),
        }
        for i in range(len(a["trial"]))
    ]


def source_commit() -> str:
    """`git describe`-style commit of the source tree (with -dirty), or '?' outside git."""
    import subprocess

    try:
        return (
            subprocess.run(
                ["git", "describe", "--always", "--dirty"],
                capture_output=True,
                text=True,
                timeout=5,
                cwd=Path(__file__).parent,
            ).stdout.strip()
            or "?"
        )
    except (OSError, subprocess.SubprocessError):
        return "?"


DETERMINISTIC_OPS = "--xla_gpu_deterministic_ops=true"  # XLA picks deterministic GPU kernels (scatter-adds too)


def not_repeatable(backend: str, physics_impl: str, xla_flags: str) -> str | None:
    """Why a run on `backend` ("cpu", "gpu", ...) with MJX implementation `physics_impl` and these
    XLA_FLAGS does not repeat itself bit for bit; None where it was measured to. Where it does not,
    a resumed run goes on correctly from its checkpoint but does not equal an uninterrupted one,
    and two runs of the same sweep differ (as two samples of the same experiment do).

    Measured with benchmarks/repeat_check.py (reports/performance.md "Repeatability on a GPU"): the CPU repeats
    (JAX and Warp); on an H100, JAX repeats only with XLA's deterministic ops (DETERMINISTIC_OPS;
    likely cause: MJX's scatter-adds, summed in the order the GPU's atomics land), Warp not at all (its
    contacts take pool slots by atomic counter, and the mujoco_warp that mujoco-mjx 3.17 ships
    has no deterministic option)."""
    backend = {"cuda": "gpu", "rocm": "gpu"}.get(backend, backend)  # a device's platform name
    if backend == "cpu":
        return None
    if backend != "gpu":
        return f"not measured on a {backend} backend"
    if physics_impl == "warp":
        return "MuJoCo Warp on a GPU orders contacts by atomic counter"
    name, on = DETERMINISTIC_OPS.split("=")[0], False
    for tok in xla_flags.split():  # XLA reads `--flag` as true, and the last occurrence wins
        if tok.split("=")[0] == name:
            on = tok.partition("=")[2].lower() in ("", "true", "1")
    if not on:
        return f"JAX on a GPU sums scatter-adds by atomics: set XLA_FLAGS={DETERMINISTIC_OPS} to repeat"
    return None


def _not_repeatable_here(lay: LaneLayout, physics_impl: str) -> str | None:
    """`not_repeatable` for the lanes' devices and this process's XLA_FLAGS."""
    return not_repeatable(lay.mesh.devices.flat[0].platform, physics_impl, os.environ.get("XLA_FLAGS", ""))


def _device_info(lay: LaneLayout, commit: str, physics_impl: str) -> dict:
    d = lay.mesh.devices.flat[0]
    why = _not_repeatable_here(lay, physics_impl)
    return {
        "commit": commit,
        "backend": jax.default_backend(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "bit_repeatable": why is None,
        "not_repeatable_because": why,
        "device": getattr(d, "device_kind", str(d)),
        "n_devices": int(lay.mesh.devices.size),
        "lanes_padded": lay.n_padded,
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "versions": package_versions(),
        "cpu": cpu_model(),
        "gpu": getattr(d, "device_kind", None) if d.platform == "gpu" else None,
    }


VERSIONED = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "optax", "orbax-checkpoint", "cpgjax")


def package_versions() -> dict:
    """Versions of Python and of the packages a run's numbers depend on (None: not installed);
    keys with '_' for '-' (mujoco_mjx)."""
    out = {"python": sys.version.split()[0]}
    for name in VERSIONED:
        try:
            out[name.replace("-", "_")] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name.replace("-", "_")] = None
    return out


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux, else platform.processor())."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


PROGRESS_COLUMNS = (
    "invocation",
    "chunk",
    "step",
    "wall_s",
    "compile_s",
    "running",
    "succeeded",
    "succeeded_stopped",
    "trials",
)


def progress_row(invocation: int, chunks: int, wall: float, compile_s: float, H) -> str:
    ok = H.success_trial >= 0
    return (
        f"{invocation},{chunks},{int(H.step.max())},{wall:.3f},{compile_s:.3f},"
        f"{int(np.sum(~H.stopped))},{int(np.sum(ok))},{int(np.sum(ok & H.stopped))},"
        f"{int(H.trial.sum())}\n"
    )


def remaining_steps(H, stop: trial.TrialParams, max_steps: int | None, workers: int = 1) -> int | None:
    """Estimated learning steps until the slowest running lane stops, if no lane succeeds from now on.

    H: the real lanes' counters (host arrays); stop: stacked TrialParams (lane axis). A lane's
    stop rule bounds its trials (success + trials_after_success, or max_trials_without_success,
    within max_trials); in a team of `workers` lanes the team's trials count and each worker runs a
    1/workers share. Trials left times the lane's mean steps per trial so far, the largest over
    running lanes, within max_steps. A later success moves a lane's bound, so this is an estimate.
    None while a running lane has finished no trial."""
    run = ~H.stopped
    if not run.any():
        return 0
    n = H.trial.reshape(-1, workers).sum(1).repeat(workers)  # the team's trial count (its own, M = 1)
    bound = np.where(H.success_trial >= 0, H.success_trial + stop.trials_after_success, stop.max_trials_without_success)
    bound = np.minimum(bound, stop.max_trials)
    if np.any(H.trial[run] == 0):
        return None
    left = np.maximum(bound - n, 0)[run] / workers * (H.step[run] / H.trial[run])
    out = int(np.ceil(left.max()))
    return out if max_steps is None else min(out, max(max_steps - int(H.step.max()), 0))


def duration(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def progress_line(
    name,
    dt,
    trials,
    steps_run,
    wall,
    H,
    L,
    left,
    max_seconds,
    elapsed,
    lane_steps: float | None = None,
    where: str = "",
):
    """The progress line: trials, successes, lanes running, speed, share done and time left.

    steps_run: learning steps one running lane advanced in `wall` s (the ETA's rate); lane_steps:
    the lane-steps run in that time (default steps_run x L: every lane steps, as in the batch);
    where: text after the speed (" on 16 processes")."""
    step = int(H.step.max())
    succ = int(np.sum(H.success_trial >= 0))
    rate = steps_run / max(wall, 1e-9)  # learning steps of a running lane per second
    total = rate * L if lane_steps is None else lane_steps / max(wall, 1e-9)
    eta = ""
    if left is not None:
        t_left = left / max(rate, 1e-9)
        if max_seconds is not None:
            t_left = min(t_left, max(max_seconds - elapsed, 0.0))
        eta = f" | {100 * step / max(step + left, 1):.0f} % (est.), {duration(t_left)} left"
    print(
        f"[{name}] step {step} ({step * dt:.0f} s/lane) | trials {int(H.trial.sum())} "
        f"({trials / max(wall, 1e-9):.1f}/s) | successes {succ}/{L} | running "
        f"{L - int(H.stopped.sum())}/{L} | {total:.0f} lane-steps/s{where}{eta}",
        file=sys.stderr,
        flush=True,
    )


def _eval_params(P, eval_trials: int, use_policy: float):
    L = P.trial.learn.shape[0]
    f = lambda v: jnp.full((L,), v, jnp.float32)  # noqa: E731
    i = lambda v: jnp.full((L,), v, jnp.int32)  # noqa: E731
    return P._replace(
        trial=P.trial._replace(
            use_policy=f(use_policy),
            learn=f(0.0),
            noise_scale=f(0.0),
            max_trials=i(eval_trials),
            max_trials_without_success=i(eval_trials),
            success_trials=i(eval_trials + 1),
            snapshot_every=i(2**30),
        )
    )


def _evaluate(
    lay: LaneLayout, model, model_d, compiled, P, keys, lm, eval_trials, n_delay: int, like=None
) -> list[tuple]:
    """Rows (phase, *TRIAL_COLUMNS) of the reference and final-policy evaluation phases.

    lm: the real lanes' final learner state. Both phases use the same keys (fold_in(lane key,
    2)): the same switch times and resets, so the final policy and the start-up controller are
    compared on paired trials. They run on the model and with the input delay and noise the lanes
    learned with (only the exploration noise is off). Initialised on the default device like the
    main run (from `like`, robot.lane_data), then split."""
    rows = []
    ekeys = jax.vmap(lambda k: jax.random.fold_in(k, 2))(keys)
    final = trial.PolicyWeights(w_mu=lm.w_mu, w_c=lm.w_c, w_sigma=lm.w_sigma)
    for phase, use_policy in (("reference", 0.0), ("final", 1.0)):
        Pe = _eval_params(P, eval_trials, use_policy)
        S = init_batch(model, Pe, ekeys, final, n_delay=n_delay, like=like)
        S, Pe = place_lanes(lay, S, stopped_phantoms=True), place_lanes(lay, Pe)
        while not bool(np.all(np.asarray(S.stopped))):
            S, rec = compiled(model_d, Pe, S)
            rows += [(phase,) + r for r in record_rows(rec)]
    return rows


def run_sweep(
    sw: sweep_mod.Sweep,
    out,
    chunk_steps: int = 500,
    max_steps: int | None = None,
    max_seconds: float | None = None,
    checkpoint_every: int = 20,
    keep: int = 3,
    progress: bool = True,
    model=None,
    devices=None,
    finish: bool = False,
    choice: str = "",
) -> RunResult:
    """Run (or resume) sweep `sw` in directory `out` until every lane stops, or a cap is hit.

    chunk_steps: learning steps per jitted chunk (16 ms each). max_steps: stop once the lanes'
    step counter reaches this (rounded up to whole chunks). max_seconds: stop after the chunk in
    which this wall time is exceeded (resumable later). checkpoint_every: chunks between Orbax
    checkpoints (one is always written when the loop ends). keep: checkpoints kept. model: an
    mjx.Model (default: `sweep_model(sw)`, the nominal model or, for a sweep with a [proxy]
    section, the proxy's; such a sweep refuses a caller's model; a caller's model must have the
    sweep's timestep, `[sweep] physics_dt`, and the JAX implementation). devices: the devices the lanes
    are split over (default: every visible one; see "Several devices" in the module docstring;
    `[sweep] physics_impl = "warp"` runs on one device: its lanes share one contact pool).
    finish: run the evaluation phases at the cap even if some lanes are still running (module
    docstring). choice: why this backend was chosen (cpgjax/backend.py; recorded in run.json).
    Raises ValueError if `out` holds another sweep.
    """
    t_start = time.time()
    commit = source_commit()  # of the code this process runs (taken now: the tree may change meanwhile)
    for name, v, lo in (("chunk_steps", chunk_steps, 1), ("checkpoint_every", checkpoint_every, 1), ("keep", keep, 1)):
        if not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if model is not None and sw.proxy is not None:
        raise ValueError(
            f"{sw.path}: a sweep with a [proxy] section learns on the proxy model "
            "(batch.sweep_model); run_sweep does not take another model for it"
        )
    if model is not None and sw.physics.impl != "jax":
        raise ValueError(
            f"{sw.path}: a sweep with physics_impl {sw.physics.impl!r} builds its own model "
            "(its lanes' Data comes from the MjModel); run_sweep does not take one"
        )
    mj = None
    if model is None:
        mj, model_info = sweep_mj_model(sw)
        model = robot.put_model(mj, sw.physics)
    else:  # a caller's own model is not a file we can name
        model_info = {
            "model_sha256": None,
            "proxy": None,
            "physics_dt": sw.physics.physics_dt,
            "physics_impl": sw.physics.impl,
            "solver_loop": sw.physics.solver_loop,
        }
    if abs(float(model.opt.timestep) - sw.physics.physics_dt) > 1e-7:  # float32 in MJX
        raise ValueError(
            f"{sw.path}: the model's timestep {float(model.opt.timestep):.6g} s is not the "
            f"sweep's physics_dt {sw.physics.physics_dt} s (robot.load_model(physics=...))"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with rundir.RunLock(out):
        return _run_locked(
            sw,
            out,
            model,
            mj,
            model_info,
            t_start,
            commit,
            chunk_steps,
            max_steps,
            max_seconds,
            checkpoint_every,
            keep,
            progress,
            devices,
            finish,
            choice,
        )


def open_run_dir(sw: sweep_mod.Sweep, out: Path) -> dict:
    """The resolved sweep of run directory `out` (held under its lock): sweep.toml and sweep.json
    written on the first run, checked on a resume. ValueError if `out` holds another sweep."""
    res = sweep_mod.resolved(sw)
    sj = out / "sweep.json"
    if sj.exists():
        old = json.loads(sj.read_text())
        if old.get("sweep_id") != res["sweep_id"]:
            raise ValueError(
                f"{out} holds a different sweep ({old.get('name')!r}, id "
                f"{old.get('sweep_id')}) than {sw.path} ({sw.name!r}, id "
                f"{res['sweep_id']}): use another --out directory"
            )
    else:
        rundir.atomic_write(out / "sweep.toml", sw.source.encode())
        rundir.write_json(sj, res)
    return res


def _restore_or_start(sw, res: dict, out: Path, model, P, keys, n_delay: int, like, progress: bool):
    """(LaneState, chunks run, step resumed from or None) of run directory `out`: its latest
    checkpoint (trials.csv cut back to what that checkpoint had logged; ValueError if it is of
    another sweep), else every lane's fresh state and a trials.csv with only its header."""
    ckdir, log = out / "checkpoints", out / "trials.csv"
    resumed_from = checkpoint.latest_step(ckdir)
    if resumed_from is None:
        S = init_batch(model, P, keys, sweep_mod.init_weights(sw), n_delay=n_delay, like=like)
        rundir.atomic_write(log, (",".join(TRIAL_COLUMNS) + "\n").encode())
        return S, 0, None
    template = jax.eval_shape(partial(init_batch, n_delay=n_delay), model, P, keys, like=like)
    S, meta, _ = checkpoint.restore(ckdir, template)
    if meta.get("sweep_id") != res["sweep_id"]:
        raise ValueError(f"{ckdir}: checkpoint of sweep id {meta.get('sweep_id')}, expected {res['sweep_id']}")
    with open(log, "r+b") as f:
        f.truncate(int(meta["log_bytes"]))
    if progress:
        print(f"[{sw.name}] resuming from checkpoint at step {resumed_from}", file=sys.stderr)
    return S, int(meta["chunks"]), resumed_from


def _run_locked(
    sw,
    out: Path,
    model,
    mj,
    model_info: dict,
    t_start: float,
    commit: str,
    chunk_steps: int,
    max_steps,
    max_seconds,
    checkpoint_every: int,
    keep: int,
    progress: bool,
    devices,
    finish: bool,
    choice: str = "",
) -> RunResult:
    """run_sweep's work once it holds the run directory's lock."""
    res = open_run_dir(sw, out)

    L = sw.n_lanes
    dt = float(sw.params[0].learner.dt)
    P = sweep_mod.stacked(sw.params)
    keys = sweep_mod.lane_keys(sw)
    n_delay = delay_slots(P)
    pol = SnapshotWriter(sw.params[0].net)
    log = out / "trials.csv"
    ckdir = out / "checkpoints"

    lay = lane_layout(L, devices, sw.workers)
    n_dev = int(lay.mesh.devices.size)
    if n_dev > 1 and sw.physics.impl == "warp":
        raise ValueError(
            f"{sw.path}: physics_impl 'warp' runs on one device (all lanes share one "
            f"contact pool), got {n_dev}: pass devices=[one] or make one visible "
            "(e.g. CUDA_VISIBLE_DEVICES=0)"
        )
    like = robot.lane_data(mj, sw.physics, lay.n_padded) if mj is not None else None
    model_d, P_d = place_model(lay, model), place_lanes(lay, P)
    S, chunks, resumed_from = _restore_or_start(sw, res, out, model, P, keys, n_delay, like, progress)
    S = place_lanes(lay, S, stopped_phantoms=True)
    if progress:
        print(
            f"[{sw.name}] {L} lanes on {n_dev} {jax.default_backend()} device(s), "
            f"{lay.n_padded // n_dev} per device ({lay.n_padded - L} stopped phantom lanes)",
            file=sys.stderr,
        )
        if why := _not_repeatable_here(lay, sw.physics.impl):
            print(
                f"[{sw.name}] note: this run does not repeat bit for bit ({why}); a resume goes on "
                "from its checkpoint but will not equal an uninterrupted run",
                file=sys.stderr,
            )

    compile_s = 0.0
    exe = []  # compiled lazily: a complete run directory needs no compile

    def call(m, p, s):
        nonlocal compile_s
        if not exe:
            if progress:
                print(
                    f"[{sw.name}] compiling the chunk program ({lay.n_padded} lanes x {chunk_steps} steps) ...",
                    file=sys.stderr,
                    flush=True,
                )
            fn, compile_s = compiled_chunk(m, p, s, chunk_steps, lay.mesh, sw.workers, sw.worker_update, sw.physics)
            if progress:
                print(f"[{sw.name}] compiled in {compile_s:.1f} s", file=sys.stderr, flush=True)
            exe.append(fn)
        return exe[0](m, p, s)

    H = _counters(lay, S)  # the real lanes' counters, on host
    prog = out / "progress.csv"
    if not prog.exists():
        rundir.atomic_write(prog, (",".join(PROGRESS_COLUMNS) + "\n").encode())
    runs = invocations(out)
    invocation = max((r["invocation"] for r in runs), default=-1) + 1
    step0 = int(H.step.max())
    started = {
        "invocation": invocation,
        "running": True,
        "started_utc": utc(t_start),
        "steps_from": step0,
        "resumed_from": resumed_from,
        "argv": sys.argv,
        **model_info,
        "sweep_backend": "mjx",
        "backend_choice": choice,
        **_device_info(lay, commit, sw.physics.impl),
    }
    rundir.write_json(out / "run.json", runs + [started])  # a killed invocation stays on record
    written = H.snap_count.copy()
    was_stopped = H.stopped.copy()
    trials0 = int(H.trial.sum())
    stop = jax.tree.map(np.asarray, sweep_mod.stacked([p.trial for p in sw.params]))  # for the ETA
    t_loop = time.time()
    ran = 0

    while not bool(np.all(H.stopped)):
        step = int(H.step.max())
        if max_steps is not None and step >= max_steps:
            break
        if max_seconds is not None and time.time() - t_start > max_seconds:
            break
        if ran == 0 and (out / "eval.csv").exists():
            (out / "eval.csv").unlink()  # an earlier --finish evaluation: learning moves on now
        S, rec = call(model_d, P_d, S)
        H = _counters(lay, S)
        rundir.append(log, rows_text(record_rows(rec)))  # phantom lanes report no trial ends
        written = _write_snapshots(out, pol, S, written)
        _write_policies(out, pol, S, np.nonzero(H.stopped & ~was_stopped)[0], "final")
        rundir.write_json(out / "lanes.json", lane_summary(H))  # current, so a killed run is reportable
        was_stopped = H.stopped.copy()
        chunks += 1
        rundir.append(prog, progress_row(invocation, chunks, time.time() - t_start, compile_s, H))
        ran += 1
        if ran % checkpoint_every == 0:
            _checkpoint(ckdir, real_lanes(lay, S), res, log, chunks, keep)
        if progress:
            wall = time.time() - t_loop - compile_s
            progress_line(
                sw.name,
                dt,
                int(H.trial.sum()) - trials0,
                ran * chunk_steps,
                wall,
                H,
                L,
                remaining_steps(H, stop, max_steps, sw.workers),
                max_seconds,
                time.time() - t_start,
            )
    if ran % checkpoint_every != 0 or (ran == 0 and resumed_from is None):
        _checkpoint(ckdir, real_lanes(lay, S), res, log, chunks, keep)
    _write_policies(out, pol, S, range(L), "last")
    rundir.write_json(out / "lanes.json", lane_summary(H))
    complete = bool(np.all(H.stopped))
    if (complete or finish) and not (out / "eval.csv").exists() and sw.eval_trials > 0:
        if progress:
            print(
                f"[{sw.name}] evaluating the final policies ({sw.eval_trials} trials per lane and phase)",
                file=sys.stderr,
                flush=True,
            )
        rows = _evaluate(lay, model, model_d, call, P, keys, real_lanes(lay, S.learner), sw.eval_trials, n_delay, like)
        rundir.atomic_write(out / "eval.csv", csv_text(("phase",) + TRIAL_COLUMNS, rows).encode())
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
        "trials": int(H.trial.sum()),
        "complete": complete,
        "evaluated_at_cap": bool(finish and not complete and (out / "eval.csv").exists()),
    }
    rundir.write_json(out / "run.json", runs + [info])
    return RunResult(out, steps, chunks, int(H.trial.sum()), complete, resumed_from, wall, compile_s)


def utc(t: float) -> str:
    return datetime.datetime.fromtimestamp(t, datetime.UTC).isoformat()


def invocations(out: Path) -> list[dict]:
    """run.json's entries, one per earlier invocation, each with its number ("invocation"). An
    invocation that died before writing its final entry (kill -9, power loss) is recorded as
    killed: its wall and compile seconds, steps and chunks from its last progress.csv row
    (wall_s None if it died before its first chunk). Older run directories, whose entries carry
    no number and whose killed invocations left only progress rows, get numbers by position and
    entries rebuilt from those rows."""
    path = out / "run.json"
    runs = json.loads(path.read_text()) if path.exists() else []
    last = {}  # invocation -> its last progress row
    prog = out / "progress.csv"
    if prog.exists():
        lines = prog.read_text().splitlines()
        for line in lines[1:]:
            row = dict(zip(PROGRESS_COLUMNS, line.split(",")))
            if len(row) == len(PROGRESS_COLUMNS):
                last[int(row["invocation"])] = row
    out_runs = []
    for i, r in enumerate(runs):
        r = {**r, "invocation": r.get("invocation", i)}
        if r.pop("running", False):
            row = last.get(r["invocation"])
            r.update(
                killed=True,
                wall_s=float(row["wall_s"]) if row else None,
                compile_s=float(row["compile_s"]) if row else None,
                steps_to=int(row["step"]) if row else None,
                chunks_run=None,
            )
        out_runs.append(r)
    known = {r["invocation"] for r in out_runs}
    for n in sorted(set(last) - known):
        row = last[n]
        out_runs.append(
            {
                "invocation": n,
                "killed": True,
                "wall_s": float(row["wall_s"]),
                "compile_s": float(row["compile_s"]),
                "steps_to": int(row["step"]),
            }
        )
    out_runs.sort(key=lambda r: r["invocation"])
    return out_runs


def _checkpoint(ckdir: Path, S, res: dict, log: Path, chunks: int, keep: int) -> None:
    step = int(np.asarray(S.step).max())
    checkpoint.save(
        ckdir,
        step,
        S,
        {"sweep_id": res["sweep_id"], "chunks": chunks, "log_bytes": log.stat().st_size, "step": step},
        keep=keep,
    )
