"""benchmarks/native_speed.py: the timer of the native kernel against its bare physics, in process
and through the real worker processes; the bare-physics rounds leave the lanes as they were."""

import json
import math

import numpy as np
import pytest

from conftest import load_benchmark
from cpgjax import native

ns = load_benchmark("native_speed")


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory):
    return ns.write_benchmark_policy(tmp_path_factory.mktemp("native_speed") / "policy.npz")


@pytest.fixture(scope="module")
def policy(policy_path):
    return native.Policy.load(policy_path)


def test_bare_physics_rounds_leave_the_lanes_as_they_were(policy):
    timed, plain = native.Lane(policy, seed=1), native.Lane(policy, seed=1)
    for ln in (timed, plain):
        ln.run(90)
    assert ns.bare_physics_seconds([timed], 40) > 0 and ns.bare_physics_seconds([timed], 40, True) > 0
    a, b = timed.run(120), plain.run(120)
    assert a.records == b.records
    sa, sb = timed.get_state(), plain.get_state()
    assert all(np.array_equal(sa[k], sb[k]) for k in ("physics", "st", "lw", "ctr"))
    assert sa["rng"] == sb["rng"]


def test_time_lanes_reports_kernel_bare_and_ratio(policy):
    res = ns.time_lanes(policy, n_lanes=2, steps=15, warmup=3, repeats=3)
    assert len(res["rounds"]) == 3
    for k in ("kernel_us", "bare_us", "bare_loop_us", "ratio", "ratio_loop"):
        assert math.isfinite(res[k]) and res[k] > 0, k
    assert res["ratio"] == pytest.approx(res["bare_us"] / res["kernel_us"])
    assert res["ratio_loop"] == pytest.approx(res["bare_loop_us"] / res["kernel_us"])
    assert res["kernel_us"] == pytest.approx(sorted(r[0] for r in res["rounds"])[1])  # the median round
    assert res["lane_steps"] == [3 + 3 * 15] * 2 and res["finite"]


def test_tiny_benchmark_through_worker_processes(policy_path, tmp_path, capsys):
    row = ns.run_config(policy_path, workers=1, lanes_per_worker=2, steps=10, warmup=2, repeats=2)
    for key in (
        "kernel_us_per_lane_step",
        "bare_us_per_lane_step",
        "bare_loop_us_per_lane_step",
        "ratio",
        "ratio_loop",
        "lane_steps_per_s",
        "realtime_x_per_lane",
    ):
        assert math.isfinite(row[key]) and row[key] > 0, key
    assert row["lanes"] == 2 and row["finite"] and row["lane_steps_min"] == row["lane_steps_max"] == 22
    assert row["lane_steps_per_s"] == pytest.approx(1e6 / row["kernel_us_per_lane_step"])
    assert row["realtime_x_per_lane"] == pytest.approx(0.016 * row["lane_steps_per_s"] / 2)
    assert "| 1 | 2 | 1 | 10 x 2 |" in ns.markdown_table([row])
    out = tmp_path / "rows.json"
    assert ns.main(["--steps", "5", "--repeats", "1", "--warmup", "1", "--json", str(out)]) == 0
    assert "ratio" in capsys.readouterr().out and json.loads(out.read_text())[0]["steps"] == 5


def test_worker_failure_is_reported_not_hung(tmp_path):
    with pytest.raises(RuntimeError, match="no such policy file"):
        ns.run_config(tmp_path / "missing.npz", workers=1, lanes_per_worker=1, steps=1, timeout_s=120)


def test_a_team_is_timed_as_one_learner(policy_path):
    pol = native.Policy.load(policy_path)
    res = ns.time_lanes(pol, n_lanes=2, steps=15, warmup=3, repeats=2, team=2)
    assert res["lane_steps"] == [3 + 2 * 15] * 2 and res["finite"] and res["kernel_us"] > 0
    with pytest.raises(ValueError, match="teams of 2"):
        ns.time_lanes(pol, n_lanes=3, steps=1, warmup=0, repeats=1, team=2)
    with pytest.raises(ValueError, match="does not form teams of 2"):
        ns.run_config(policy_path, workers=1, lanes_per_worker=3, steps=1, team=2)
