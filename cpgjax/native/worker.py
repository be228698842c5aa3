"""What a native worker runs: chunks of learning steps and the evaluation phases of one lane.

The native engine (cpgjax/native/engine.py) hands lanes to worker processes task by task, a task
one lane or one team of workers sharing a learner (cpgjax.native.team). A task carries its lanes'
whole states (`Lane.get_state`), so any worker can take any lane at any chunk, and the result
carries the states back: the engine holds every lane's latest state, which is what its
checkpoints save. A worker keeps the lanes it has built (their MjModel and MjData) for its next
tasks, least recently used dropped beyond `MAX_CACHED`, and rebuilds one it dropped from its
policy file; a lane's numbers never depend on which worker ran it.

Module state, set once per process by `init`: each lane's policy file, seed and sensor, and how a
team combines its workers' increments. Never imports JAX: a spawned worker needs NumPy, MuJoCo and
numba's cached kernel only. It also imports its parent's main module (multiprocessing's spawn), which
may import JAX; no module of the package starts a JAX backend at import (tests/test_layers.py), so
no worker claims GPU memory.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import NamedTuple

from cpgjax.policy import Policy, read_policy_file
from cpgjax.native.lane import EVAL_STREAM, Lane, Snapshot
from cpgjax.native.team import Team

MAX_CACHED = 64  # lanes a worker keeps built (one MjModel + MjData each, about 100 kB)
EVAL_PHASES = (("reference", 0.0), ("final", 1.0))  # cpgjax.batch's phases: (name, use_policy)

_files: list[str] = []
_seeds: list[int] = []
_sensors: list[tuple[int, float]] = []
_worker_update = "sum"
_policies: dict[str, Policy] = {}
_lanes: OrderedDict[int, Lane] = OrderedDict()


class ChunkResult(NamedTuple):
    """One lane's chunk: its ended trials' records (TRIAL_COLUMNS tuples) and snapshots, the
    learning steps run, whether it has stopped by its rule, and its state after the chunk."""

    lane: int
    records: list
    snapshots: list[Snapshot]
    steps: int
    stopped: bool
    state: dict


def init(
    files: Sequence[str],
    seeds: Sequence[int],
    sensors: Sequence[tuple[int, float]],
    watch_parent: bool = False,
    worker_update: str = "sum",
) -> None:
    """Set this process's lanes: lane i reads policy file files[i] and has seed seeds[i] and the
    policy input's (obs_delay, obs_noise) sensors[i] (native.Lane's sensor); a team's increments
    combine by worker_update ("sum" or "mean", native.Team). watch_parent (worker processes): end
    this process once its parent is gone (a killed engine's workers would otherwise wait for tasks
    forever)."""
    global _files, _seeds, _sensors, _worker_update
    _files, _seeds, _worker_update = list(files), [int(s) for s in seeds], worker_update
    _sensors = [(int(d), float(n)) for d, n in sensors]
    _policies.clear()
    _lanes.clear()
    if watch_parent:
        threading.Thread(target=_watch, args=(os.getppid(),), daemon=True).start()


def _watch(parent: int, every_s: float = 0.5) -> None:
    while os.getppid() == parent:
        time.sleep(every_s)
    os._exit(1)  # the parent died (we were re-parented): no one will read a result


def _policy_file(lane: int) -> Policy:
    path = _files[lane]
    if path not in _policies:
        _policies[path] = read_policy_file(path)
    return _policies[path]


def _lane(lane: int) -> Lane:
    """This process's Lane object of `lane` (built on first use); its state is the caller's to set."""
    ln = _lanes.pop(lane, None)
    if ln is None:
        ln = Lane(_policy_file(lane), _seeds[lane], lane, sensor=_sensors[lane])
    _lanes[lane] = ln
    while len(_lanes) > MAX_CACHED:
        _lanes.popitem(last=False)
    return ln


def learn(lanes: Sequence[int], n_steps: int, states: Sequence[dict | None]) -> list[ChunkResult]:
    """Up to n_steps learning steps of `lanes` from their `states` (None: the lane's start, a new
    Lane): one lane on its own, several as one team sharing a learner (native.Team). One result per
    lane, in the order given."""
    built = []
    for i, state in zip(lanes, states, strict=True):
        if state is None:
            _lanes.pop(i, None)
        ln = _lane(i)
        if state is not None:
            ln.set_state(state)
        built.append(ln)
    runs = [built[0].run(n_steps)] if len(built) == 1 else Team(built, _worker_update).run(n_steps)
    return [
        ChunkResult(i, r.records, r.snapshots, r.steps, r.stopped, ln.get_state())
        for i, ln, r in zip(lanes, built, runs)
    ]


def evaluation_policy(pf: Policy, use_policy: float, eval_trials: int) -> Policy:
    """The policy of `pf` with cpgjax.batch's evaluation protocol: learning and exploration noise
    off, the learned policy on (use_policy 1) or the start-up controller alone (0), eval_trials
    trials whatever their outcome, no snapshots."""
    meta = json.loads(json.dumps(pf.metadata))
    meta["params"]["trial"]["fields"].update(
        use_policy=use_policy,
        learn=0.0,
        noise_scale=0.0,
        max_trials=eval_trials,
        max_trials_without_success=eval_trials,
        success_trials=eval_trials + 1,
        snapshot_every=2**30,
    )
    return Policy(pf.path, pf.arrays, meta, pf.model_xml)


def evaluate(lane: int, eval_trials: int, weights: tuple, chunk_steps: int = 4096) -> list[tuple]:
    """Rows (phase, *TRIAL_COLUMNS) of both evaluation phases (EVAL_PHASES) of `lane` with the
    learned weights (w_mu, w_c, w_sigma), with the input delay and noise the lane learned with. Both
    phases draw from `lane_rng(seed, EVAL_STREAM)` afresh: their first trials have the same switch
    time and reset, and so do later ones while the two phases' trials end at the same steps (as in
    cpgjax.batch, whose draws are keyed by the lane's step)."""
    rows = []
    for phase, use_policy in EVAL_PHASES:
        ln = Lane(
            evaluation_policy(_policy_file(lane), use_policy, eval_trials),
            _seeds[lane],
            lane,
            stream=EVAL_STREAM,
            sensor=_sensors[lane],
        )
        ln.set_weights(*weights)
        while not ln.stopped:
            rows += [(phase,) + r for r in ln.run(chunk_steps).records]
    return rows
