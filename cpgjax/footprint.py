"""What a run of a sweep needs before it starts: host and device memory and disk (`footprint`,
from measured sizes, without compiling anything), and the check that refuses a run that cannot
fit (`check_footprint`, the line `cpgjax sweep` prints before compiling)."""

from __future__ import annotations

import os
import shutil
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from cpgjax import batch, robot, sweep, trial

# Measured sizes behind `footprint` (bytes; K = basis functions of the NGnet).
RECORD_BYTES = 31  # trial.TrialRecord per lane per step: 3 bools + 7 four-byte fields (the records
#                    batch.run_chunk returns; tests/test_sweep_limits.py checks it with jax.eval_shape)
ROW_BYTES = 80  # a trials.csv row: 72 on reports/table1_gpu/trials.csv (3,076,297 bytes, 42,680 rows,
#                 270 lanes), + 8 for lane and trial numbers of 7 digits
ROW_HOST_BYTES = 620  # host memory per row while a chunk's rows are written: 543 at peak (tracemalloc
#                       of batch.record_rows and rows_text, 1,947 rows) + 80 for the encoded copy
WORKSPACE_FACTOR = 1.9  # XLA's temporary buffers of one chunk per lane, in LaneStates: 59,344 bytes
#                         per lane (the 32 KB state of K = 225) from compiled.memory_analysis() of
#                         batch.sharded_chunk at 4 and 16 lanes, 25 and 100 steps, CPU (jax 0.10.2):
#                         the same for both chunk lengths (the records are outputs, not temporaries)
CHECKPOINT_FACTOR = 1.0  # an Orbax checkpoint per byte of LaneState: 0.94 for a random-valued state
#                          of 64 lanes (its zarr chunks compress; an all-zero one takes 0.012)
COMPILE_HOST_BYTES = 2 << 30  # host memory of compiling the chunk program: the process grew 1.16 GB
#                               compiling 4 lanes' chunk on the CPU (VmRSS before and after); 2 GB allowed


def snapshot_bytes(K: int) -> int:
    """Bytes of one policy snapshot .npz (batch.SnapshotWriter.save) for K basis functions: 24 K + 10,278,
    measured exactly for K = 25, 225 and 900 (w_mu, w_c, centres, scales, the 41 x 41 policy-mean
    grid and 13 arrays' npz headers)."""
    return 24 * K + 10_278


class Footprint(NamedTuple):
    """What a run of a sweep needs (`footprint`), in bytes unless named otherwise.

    lanes, devices, lanes_per_device: the sweep's lanes, the devices they are split over, and the
    lanes on each (padded to whole teams per device, batch.lane_layout).
    state_per_lane: a lane's LaneState (jax.eval_shape of batch.init_batch). params_per_lane: its
    stacked LaneParams (the NGnet's arrays included).
    device: memory of one device while a chunk runs: the model, its lanes' parameters, the state
    in and out, XLA's workspace (WORKSPACE_FACTOR) and two chunks' records (RECORD_BYTES per step).
    host: memory the run adds to this process: the checkpoint's host copy of the state and what
    Orbax buffers of it, one chunk's records and rows (ROW_HOST_BYTES), the policy grid of the
    snapshots, the compile (COMPILE_HOST_BYTES); on a CPU the device's memory as well.
    trials_per_chunk: trial ends one chunk may log, with every trial as short as the earliest
    possible learned one (reset to the switch, plus one step).
    disk_chunk: one chunk's trials.csv rows and snapshots plus keep + 1 checkpoints (the one being
    written beside the kept ones). disk_run: the whole run up to its stop rules (or max_steps):
    every lane's trials (rows and snapshots every snapshot_every), its final and last snapshots,
    the evaluation rows and the checkpoints; an upper bound, as lanes that succeed stop earlier.
    """

    lanes: int
    devices: int
    lanes_per_device: int
    state_per_lane: int
    params_per_lane: int
    device: int
    host: int
    trials_per_chunk: int
    disk_chunk: int
    disk_run: int


def _tree_bytes(tree) -> int:
    return int(sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def footprint(
    sw: sweep.Sweep,
    chunk_steps: int = 500,
    n_devices: int = 1,
    keep: int = 3,
    max_steps: int | None = None,
    backend: str = "cpu",
) -> Footprint:
    """Estimate what running `sw` in chunks of `chunk_steps` steps over `n_devices` devices needs
    (host and device memory, disk), without compiling anything (see `Footprint`, and the measured
    sizes RECORD_BYTES ... COMPILE_HOST_BYTES above). The LaneState size is this sweep's own:
    jax.eval_shape of batch.init_batch on one lane (its NGnet size and input ring; a Warp sweep is
    sized with the JAX layout, whose per-lane arrays it shares). keep: checkpoints kept. max_steps:
    the run's step cap (None: to the stop rules). backend: jax.default_backend(); on "cpu" the
    device memory is host memory."""
    mj, _ = batch.sweep_mj_model(sw)
    model = robot.put_model(mj, sw.physics._replace(impl="jax"))
    distinct = list({id(p): p for p in sw.params}.values())
    n_delay = max(int(p.sensor.obs_delay) for p in distinct)
    P1 = sweep.stacked(sw.params[:1])
    S1 = jax.eval_shape(partial(batch.init_batch, n_delay=n_delay), model, P1, jax.ShapeDtypeStruct((1, 2), np.uint32))
    state, params, model_b = _tree_bytes(S1), _tree_bytes(P1), _tree_bytes(model)
    K = int(sw.params[0].net.centres.shape[0])
    L, W = sw.n_lanes, sw.workers
    unit = n_devices * W
    per_dev = -(-L // unit) * unit // n_devices
    records = chunk_steps * RECORD_BYTES
    device = model_b + per_dev * (params + int(state * (2 + WORKSPACE_FACTOR)) + 2 * records)

    counts: dict = {}  # id(LaneParams) -> [lanes, LaneParams]
    for p in sw.params:
        counts.setdefault(id(p), [0, p])[0] += 1
    chunk_trials = chunk_snaps = run_rows = run_snaps = 0
    for n, p in counts.values():
        st = trial.lane_steps(p, W)
        shortest = st.switch_min + 1  # reset to the switch, one learned step, a fall
        trials = st.trials if max_steps is None else min(st.trials, -(-max_steps // shortest))
        per_chunk = min(trials, -(-chunk_steps // shortest))
        every = int(p.trial.snapshot_every)
        chunk_trials += n * per_chunk
        chunk_snaps += n * min(trial.SNAPSHOT_SLOTS, -(-per_chunk // every))
        run_rows += n * trials
        run_snaps += n * (trials // every + 2)  # + final.npz and last.npz
    snap = snapshot_bytes(K)
    ckpt = int((keep + 1) * CHECKPOINT_FACTOR * state * L)
    disk_chunk = chunk_trials * ROW_BYTES + chunk_snaps * snap + ckpt
    disk_run = run_rows * ROW_BYTES + run_snaps * snap + 2 * L * sw.eval_trials * (ROW_BYTES + 10) + ckpt
    host = (
        2 * state * L
        + L * (records + params)
        + chunk_trials * ROW_HOST_BYTES
        + batch.GRID_N**2 * K * 8
        + COMPILE_HOST_BYTES
    )
    if backend == "cpu":
        host += n_devices * device
    return Footprint(L, n_devices, per_dev, state, params, device, host, chunk_trials, disk_chunk, disk_run)


def size(n: int) -> str:
    """Bytes as a short decimal size (12.3 MB)."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n} B"


def host_available() -> int | None:
    """Bytes of memory the host can still give (MemAvailable; None where it cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def disk_free(out: Path) -> int:
    """Free bytes of the filesystem `out` is (or will be) on: that of its nearest existing parent."""
    p = out.resolve()
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


def check_footprint(sw: sweep.Sweep, fp: Footprint, out: Path, backend: str, device_limit: int | None) -> str:
    """The line `cpgjax sweep` prints before compiling (lanes, devices, the estimates of `fp`);
    ValueError with the estimate when the run cannot fit: more host memory than is available,
    more device memory than `device_limit` (bytes per device, where JAX reports it), or more disk
    than the filesystem of `out` has free, for one chunk with its checkpoints or for the whole run."""
    line = (
        f"[{sw.name}] {fp.lanes} lanes on {fp.devices} {backend} device(s), {fp.lanes_per_device} per "
        f"device; estimated: {size(fp.device)} of device memory per device, {size(fp.host)} of host "
        f"memory, disk {size(fp.disk_chunk)} per chunk with the checkpoints and up to "
        f"{size(fp.disk_run)} for the whole run (LaneState: {fp.state_per_lane} bytes per lane)"
    )
    free = disk_free(out)
    on = f"free on the filesystem of {out}"
    need = [
        ("host memory", fp.host, host_available(), "available", "fewer lanes"),
        (
            "device memory per device",
            fp.device,
            device_limit,
            "per device",
            "fewer lanes, more devices or a smaller --chunk-steps",
        ),
        (
            "disk for one chunk and the checkpoints",
            fp.disk_chunk,
            free,
            on,
            "fewer lanes, a smaller --chunk-steps or --keep",
        ),
        ("disk for the whole run", fp.disk_run, free, on, "fewer lanes, or a part of the run with --max-steps"),
    ]
    for what, n, have, where, hint in need:
        if have is not None and n > have:
            raise ValueError(
                f"{sw.path}: the sweep does not fit: its {fp.lanes} lanes need an estimated "
                f"{size(n)} of {what}, {size(have)} {where}: {hint}"
            )
    return line
