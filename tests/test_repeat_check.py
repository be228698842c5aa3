"""benchmarks/repeat_check.py: its comparison finds a one-element change anywhere in a lane state
and ignores nothing else; on the CPU (JAX) the engine's chunk run twice from the same lanes is
bit-identical, past the first trial ends."""

import json

import jax
import numpy as np
import pytest

from conftest import load_benchmark
from cpgjax import batch, robot

rc = load_benchmark("repeat_check")
pipeline_speed = load_benchmark("pipeline_speed")


@pytest.fixture(scope="module")
def lanes():
    model = robot.load_model()[1]
    P, keys = pipeline_speed.lanes(3)  # tests/test_batch.py's 3 lanes: its programs
    return batch.init_batch(model, P, keys)


def test_compare_finds_a_one_element_change(lanes):
    assert rc.compare(lanes, lanes)["identical"]
    qvel = lanes.env.data.qvel.at[1, 3].add(1e-6)
    other = lanes._replace(env=lanes.env._replace(data=lanes.env.data.replace(qvel=qvel)))
    r = rc.compare(lanes, other)
    assert not r["identical"] and len(r["differing"]) == 1 and "qvel" in r["differing"][0]
    assert 0 < r["max_abs_diff"] < 1e-5
    steps = lanes._replace(step=lanes.step + 1)  # an integer leaf counts too
    assert rc.compare(lanes, steps)["differing"] == [k for k in rc._lane_leaves(lanes) if k.endswith(".step")]


def test_the_digest_sees_one_element(lanes):
    qvel = lanes.env.data.qvel.at[1, 3].add(1e-6)
    other = lanes._replace(env=lanes.env._replace(data=lanes.env.data.replace(qvel=qvel)))
    assert rc.digest(lanes) == rc.digest(jax.tree.map(np.array, lanes))
    assert rc.digest(lanes) != rc.digest(other)


def test_nan_equals_nan(lanes):
    qvel = lanes.env.data.qvel.at[0, 0].set(np.nan)
    bad = lanes._replace(env=lanes.env._replace(data=lanes.env.data.replace(qvel=qvel)))
    assert rc.compare(bad, bad)["identical"]


def test_the_chunk_repeats_on_cpu(tmp_path, capsys):
    path = tmp_path / "repeat.json"
    # 40 chunks of 40 steps (tests/test_batch.py's chunk program, from the suite's compilation
    # cache): longer than a whole trial (at most 1,582 steps), so every lane resets
    assert rc.main(["--batches", "3", "--steps", "40", "--chunks", "40", "--json", str(path)]) == 0
    (r,) = json.loads(path.read_text())["rows"]
    assert r["trials_ended"] > 0, "no trial ended: the check did not reach a reset"
    assert r["identical"] and r["state"]["leaves"] > 50 and r["records"]["leaves"] >= 10
    assert "| 3 | 1600 |" in capsys.readouterr().out
