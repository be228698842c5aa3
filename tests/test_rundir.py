"""One writer per run directory (cpgjax/rundir.py), and every invocation on record (batch.invocations).

The end-to-end test runs real `cpgjax sweep` processes on the tiny sweep of tests/test_batch.py, on
each backend: a first run is refused company by a second one started while it learns, is killed
with SIGKILL, and a third run finishes the sweep; nothing is lost or doubled and all three
invocations are accounted for. On the native backend the killed run's worker processes end with it,
and the resumed directory holds the bytes of an uninterrupted run.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

from conftest import MINI_SWEEP
from cpgjax import batch, checkpoint, rundir

HOLD = """
import sys, time
from cpgjax import rundir
lock = rundir.RunLock(sys.argv[1]).acquire()
print("held", flush=True)
time.sleep(600)
"""


CHUNK = 40  # tests/test_batch.py's chunk: the MJX run loads its program from the compilation cache


def _holder(out):
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_lock_names_its_holder_and_dies_with_it(tmp_path):
    p = _holder(tmp_path)
    try:
        with pytest.raises(rundir.LockedError, match=rf"pid {p.pid} on host .*started 20"):
            rundir.RunLock(tmp_path).acquire()
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    with rundir.RunLock(tmp_path) as lock:  # the kernel released the killed holder's lock
        assert lock.holder()["pid"] == os.getpid()
        with pytest.raises(rundir.LockedError):  # a second lock in the same process is refused too
            rundir.RunLock(tmp_path).acquire()
    rundir.RunLock(tmp_path).acquire().release()  # released on exit from the block


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    f = tmp_path / "x.json"
    rundir.write_json(f, {"a": 1})
    with pytest.raises(TypeError):
        rundir.write_json(f, {"a": object()})
    assert json.loads(f.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def _cli(*args):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}  # the test run's compilation cache (conftest.py)
    return [sys.executable, "-m", "cpgjax.cli", *args], env


def _wait(pred, timeout, what):
    t0 = time.time()
    while not pred():
        assert time.time() - t0 < timeout, f"timed out waiting for {what}"
        time.sleep(0.2)


def _children(pid: int) -> list[int]:
    """Processes whose parent is `pid` (Linux /proc)."""
    out = []
    for st in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = st.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(st.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _files(out: Path) -> dict[str, bytes]:
    """The result files of a run directory (not its logs of wall times): name -> bytes."""
    names = ["trials.csv", "lanes.json"] + sorted(str(p.relative_to(out)) for p in out.glob("snapshots/*/*.npz"))
    return {n: (out / n).read_bytes() for n in names}


@pytest.mark.parametrize("backend", ["native", "mjx"])
def test_two_runs_one_directory_kill_and_resume(tmp_path, backend):
    sweep_file = tmp_path / "mini.toml"
    sweep_file.write_text(MINI_SWEEP)
    out = tmp_path / "run"
    sets = [
        "--set",
        "trial.max_trials_without_success=1000",  # no lane stops before it is killed
        "--set",
        "trial.success_trials=1000",
    ]
    args = [
        "sweep",
        str(sweep_file),
        "--out",
        str(out),
        "--chunk-steps",
        str(CHUNK),
        "--checkpoint-every",
        "2",
        "--backend",
        backend,
        *sets,
    ] + (["--processes", "2"] if backend == "native" else [])
    cmd, env = _cli(*args)
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    workers = []
    try:
        prog = out / "progress.csv"
        _wait(lambda: prog.exists() and len(prog.read_text().splitlines()) >= 4, 600, "the first run's third chunk")
        workers = _children(first.pid)
        second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert second.returncode == 2, second.stderr
        assert f"in use by another run (pid {first.pid}" in second.stderr
        assert first.poll() is None  # the refused run did not disturb the first
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    if backend == "native":
        assert len(workers) >= 2  # the two worker processes (and multiprocessing's tracker)
        _wait(lambda: not any(_alive(w) for w in workers), 60, "the killed run's workers to end")
    killed_rows = len(prog.read_text().splitlines()) - 1
    cap = checkpoint.latest_step(out / "checkpoints") + 4 * CHUNK  # resumed, then 4 more chunks
    cmd, env = _cli(*args, "--max-steps", str(cap))
    third = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert third.returncode == 0, third.stderr
    rows = (out / "trials.csv").read_text().splitlines()
    assert rows[0] == ",".join(batch.TRIAL_COLUMNS) and rows.count(rows[0]) == 1
    lanes = json.loads((out / "lanes.json").read_text())
    assert max(ln["steps"] for ln in lanes) == cap
    pairs = [tuple(r.split(",")[:2]) for r in rows[1:]]
    assert len(pairs) == len(set(pairs)) == sum(ln["trials"] for ln in lanes)  # none lost, none doubled
    for ln in lanes:  # each lane's trials numbered 1..n in order
        assert [int(t) for lane, t in pairs if int(lane) == ln["lane"]] == list(range(1, ln["trials"] + 1))
    runs = json.loads((out / "run.json").read_text())
    assert [r["invocation"] for r in runs] == [0, 1]
    assert runs[0]["killed"] and not runs[1].get("killed") and runs[1]["steps_to"] == cap
    inv = [int(line.split(",")[0]) for line in prog.read_text().splitlines()[1:]]
    assert inv[:killed_rows] == [0] * killed_rows and set(inv[killed_rows:]) == {1}
    assert runs[0]["wall_s"] == float(prog.read_text().splitlines()[killed_rows].split(",")[3])
    assert runs[1]["versions"]["mujoco"] and runs[1]["cpu"]
    assert "running" not in runs[1]
    assert runs[1]["sweep_backend"] == backend
    if backend == "native":  # bit for bit the files of one uninterrupted run to the same cap
        from cpgjax import sweep
        from cpgjax.native import engine

        ref = tmp_path / "uninterrupted"
        sw = sweep.load(sweep_file, sweep.parse_overrides(sets[1::2]))
        engine.run_native(sw, ref, chunk_steps=CHUNK, max_steps=cap, processes=1, progress=False)
        assert _files(out) == _files(ref)


def test_remaining_steps_follows_the_stop_rules():
    # lane 0: 10 trials in 1,000 steps, no success, gives up at 20; lane 1: success at trial 5,
    # stops 3 trials later, 6 trials in 600 steps; lane 2 stopped (ignored)
    H = NS(
        trial=np.array([10, 6, 4]),
        step=np.array([1000, 600, 50]),
        stopped=np.array([False, False, True]),
        success_trial=np.array([-1, 5, -1]),
    )
    stop = NS(
        trials_after_success=np.array([3, 3, 3]),
        max_trials_without_success=np.array([20, 20, 20]),
        max_trials=np.array([100, 100, 100]),
    )
    assert batch.remaining_steps(H, stop, None) == 1000  # lane 0: 10 trials x 100 steps
    assert batch.remaining_steps(H, stop, 1500) == 500  # within the step cap
    stop.max_trials = np.array([12, 100, 100])
    assert batch.remaining_steps(H, stop, None) == 200  # lane 0 capped at 12 trials; lane 1: 2 x 100
    H.trial[1] = 0
    assert batch.remaining_steps(H, stop, None) is None  # no trial yet: no estimate
    H.stopped[:] = True
    assert batch.remaining_steps(H, stop, None) == 0
