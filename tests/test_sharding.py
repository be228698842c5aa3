"""The batch engine split over several devices (4 forced CPU host devices in a subprocess) against
the same sweep on one device: tests/test_batch.py's mini sweep, 3 lanes padded to 4.

What holds (measured on the 2-core CPU, jax 0.10.2, XLA's default optimisation, whole mini sweep =
13 chunks of 40 steps, 10 trials, 8 s per lane):

- bit for bit: a run on 4 devices resumed on 4 devices equals the uninterrupted 4-device run;
  rows logged before a checkpoint are those of the device count that wrote them; the phantom
  lane never shows up (3 lanes in lanes.json, eval.csv, snapshots, checkpoints).
- the same trials, not the same bits, between 1 and 4 devices: every trial ends at the same step
  with the same fall/NaN flags, length and switch time, and lanes.json is equal; the float
  columns differ. Each device runs the one-device program on 1 lane instead of 3, and XLA compiles
  a batch of 1 differently (fusion, reduction order), so float32 rounding differs from the first
  step and the walking dynamics amplify it (reports/robot.md, 'Reproduce': 2e-6 m -> 2.6 mm in 5
  s). Over long horizons the trajectories drift apart and a fall can flip; this short horizon is
  where equal trials still hold. How much a rounding difference grows depends on where it enters,
  and so on the CPU XLA compiles for. Largest differences (return, speed m/s, sigma, final
  weights), runs: 1 vs 4, 1 -> 4 | 4 -> 1 (the switch at step 120, 6 steps before lane 1's first
  fall):
  - a 2-core AMD EPYC VM, 2026-12-23: 4.7e-4, 4.7e-6, 6.6e-7, 4.2e-6 | 8.0e-3, 3.8e-4,
    5.4e-5, 3.2e-4;
  - a 2-core AMD EPYC VM with AVX-512, 2026-12-25: 8.0e-3, 3.7e-4, 5.4e-5, 3.2e-4 | 7.7e-4, 7.9e-6, 8.3e-7,
    6.3e-6.
  TOL is about 4x the larger (the weights' 3.2e-4 is 1 % of their size). The resumed state itself is
  complete: 4 -> 4 and 1 -> 1 resumes are bit for bit.
- checkpoints hold the real lanes only, so a run checkpointed on 1 device resumes on 4 and vice
  versa with the same trials.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cpgjax import batch, robot, sweep
from test_batch import CHUNK, SWEEP

N_DEV = 4
PART = 3 * CHUNK  # partial runs stop (with a checkpoint) after 3 chunks

# The 4-device half: XLA_FLAGS must be set before jax initialises, hence a fresh interpreter.
SCRIPT = r"""
import json, shutil, sys
from pathlib import Path
import jax
cache, sweep_file, base, chunk, part = sys.argv[1], sys.argv[2], Path(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
jax.config.update("jax_compilation_cache_dir", cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
import numpy as np
from cpgjax import batch, robot, sweep
sw, model = sweep.load(sweep_file), robot.load_model()[1]
lay = batch.lane_layout(sw.n_lanes)
P = sweep.stacked(sw.params)
S0 = batch.init_batch(model, P, sweep.lane_keys(sw))
Sd = batch.place_lanes(lay, S0, stopped_phantoms=True)
Pd = batch.place_lanes(lay, P)
checks = {"devices": jax.device_count(), "n_padded": lay.n_padded,
          "shard_lanes": sorted(s.data.shape[0] for s in Pd.trial.learn.addressable_shards),
          "shard_devices": len({s.device for s in Sd.stopped.addressable_shards}),
          "stopped": np.asarray(Sd.stopped).tolist(),
          "phantom_is_lane0": bool(np.array_equal(np.asarray(Pd.reward.k_S)[3], np.asarray(P.reward.k_S)[0])),
          "roundtrip": all(np.array_equal(a, np.asarray(b)) for a, b in
                           zip(jax.tree.leaves(batch.real_lanes(lay, Sd)), jax.tree.leaves(S0)))}
kw = dict(chunk_steps=chunk, checkpoint_every=3, progress=False, model=model)
r = batch.run_sweep(sw, base / "four", **kw)
checks["compile_s"] = r.compile_s
batch.run_sweep(sw, base / "four_part", max_steps=part, **kw)
shutil.copytree(base / "four_part", base / "four_then_four")
batch.run_sweep(sw, base / "four_then_four", **kw)
batch.run_sweep(sw, base / "one_then_four", **kw)  # a 1-device checkpoint, resumed on 4
print("CHECKS " + json.dumps(checks))
"""


def _rows(out):
    """trials.csv rows as (structure, floats): (lane, trial, step, length, switch_time, fell, nan)
    as text, and (return, speed, sigma)."""
    lines = (Path(out) / "trials.csv").read_text().splitlines()[1:]
    cells = [ln.split(",") for ln in lines]
    return (
        [tuple(c[i] for i in (0, 1, 2, 4, 5, 6, 7)) for c in cells],
        np.array([[float(c[i]) for i in (3, 8, 9)] for c in cells]).reshape(-1, 3),
    )


# absolute tolerances on (return, speed m/s, sigma, final weights): module docstring
TOL = (0.03, 1.5e-3, 2e-4, 1.2e-3)


def _assert_same_trials(a, b, tol=TOL):
    """Same trials (ends, flags, lengths, counts); floats within `tol` (module docstring)."""
    (sa, fa), (sb, fb) = _rows(a), _rows(b)
    assert sa == sb and len(sa) == 10
    for i in range(3):  # return, speed, sigma
        np.testing.assert_allclose(fb[:, i], fa[:, i], rtol=0, atol=tol[i])
    assert (Path(a) / "lanes.json").read_text() == (Path(b) / "lanes.json").read_text()
    for lane in range(3):
        with (
            np.load(Path(a) / f"snapshots/lane_{lane:03d}/last.npz") as x,
            np.load(Path(b) / f"snapshots/lane_{lane:03d}/last.npz") as y,
        ):
            assert int(x["trial"]) == int(y["trial"])
            for k in ("w_mu", "w_c", "w_sigma"):
                np.testing.assert_allclose(y[k], x[k], rtol=0, atol=tol[3], err_msg=k)


def _assert_bitwise(a, b):
    a, b = Path(a), Path(b)
    for f in ("trials.csv", "eval.csv", "lanes.json"):
        assert (a / f).read_text() == (b / f).read_text(), f
    files = sorted(p.relative_to(a) for p in (a / "snapshots").rglob("*.npz"))
    assert files == sorted(p.relative_to(b) for p in (b / "snapshots").rglob("*.npz"))
    for f in files:
        with np.load(a / f) as x, np.load(b / f) as y:
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{f}:{k}")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("sharding")
    sw_file = base / "mini.toml"
    sw_file.write_text(SWEEP)
    sw, model = sweep.load(sw_file), robot.load_model()[1]
    kw = dict(chunk_steps=CHUNK, checkpoint_every=3, progress=False, model=model)
    batch.run_sweep(sw, base / "one", max_steps=PART, **kw)
    shutil.copytree(base / "one", base / "one_then_four")
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={N_DEV}").strip(),
    )
    from conftest import _CACHE

    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(_CACHE), str(sw_file), str(base), str(CHUNK), str(PART)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
    )
    batch.run_sweep(sw, base / "one", **kw)  # meanwhile: the 1-device run to its end
    try:
        stdout, stderr = proc.communicate(timeout=1200)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 0, stderr[-3000:]
    checks = json.loads(stdout.split("CHECKS ", 1)[1])
    shutil.copytree(base / "four_part", base / "four_then_one")
    batch.run_sweep(sw, base / "four_then_one", **kw)  # a 4-device checkpoint, resumed on 1
    return base, checks


def test_lanes_are_padded_and_split_evenly(runs):
    _, c = runs
    assert c["devices"] == N_DEV and c["n_padded"] == 4 and c["shard_lanes"] == [1, 1, 1, 1]
    assert c["shard_devices"] == N_DEV and c["stopped"] == [False, False, False, True]
    assert c["phantom_is_lane0"] and c["roundtrip"]


def test_phantom_lanes_never_reach_the_run_directory(runs):
    base, _ = runs
    four = base / "four"
    lanes = json.loads((four / "lanes.json").read_text())
    assert [ln["lane"] for ln in lanes] == [0, 1, 2] and all(ln["stopped"] for ln in lanes)
    assert sorted(p.name for p in (four / "snapshots").iterdir()) == ["lane_000", "lane_001", "lane_002"]
    assert {ln.split(",")[0] for ln in (four / "trials.csv").read_text().splitlines()[1:]} == {"0", "1", "2"}
    ev = (four / "eval.csv").read_text().splitlines()[1:]
    assert sorted((r.split(",")[0], r.split(",")[1]) for r in ev) == sorted(
        (ph, str(i)) for ph in ("reference", "final") for i in range(3)
    )
    run = json.loads((four / "run.json").read_text())[-1]
    assert run["n_devices"] == N_DEV and run["lanes_padded"] == 4 and run["lanes"] == 3 and run["complete"]
    assert json.loads((base / "one" / "run.json").read_text())[-1]["n_devices"] == 1
    # the checkpoint holds the 3 real lanes: it restores with the 3-lane template
    import jax
    from cpgjax import checkpoint

    sw = sweep.load(base / "mini.toml")
    template = jax.eval_shape(batch.init_batch, robot.load_model()[1], sweep.stacked(sw.params), sweep.lane_keys(sw))
    S, _, _ = checkpoint.restore(four / "checkpoints", template)
    assert np.asarray(S.stopped).shape == (3,)


def test_four_devices_resumed_on_four_equal_the_uninterrupted_run_bit_for_bit(runs):
    base, _ = runs
    _assert_bitwise(base / "four", base / "four_then_four")


def test_four_devices_run_the_same_trials_as_one(runs):
    base, _ = runs
    _assert_same_trials(base / "one", base / "four")
    (_, fa), (_, fb) = _rows(base / "one"), _rows(base / "four")
    assert np.any(fa != fb)  # documents the module docstring: not bitwise (remove if it becomes so)


@pytest.mark.parametrize("resumed, first", [("one_then_four", "one"), ("four_then_one", "four")])
def test_a_checkpoint_resumes_on_another_device_count(runs, resumed, first):
    base, _ = runs
    _assert_same_trials(base / "one", base / resumed)
    _assert_same_trials(base / "four", base / resumed)
    # rows logged before the checkpoint are those of the device count that wrote them
    (s0, f0), (_, f1) = _rows(base / first), _rows(base / resumed)
    before = [i for i, r in enumerate(s0) if int(r[2]) <= PART]
    assert before and np.array_equal(f0[before], f1[before])
    assert json.loads((base / resumed / "run.json").read_text())[-1]["resumed_from"] == PART
