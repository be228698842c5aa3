"""benchmarks/native_protocol.py: a sweep's lanes run natively to trial.py's stop rules through the
real worker processes, repeatably; the wall-time cap; the sweeps it refuses."""
import json

import pytest

from conftest import load_benchmark
from cpgjax import sweep

npr = load_benchmark("native_protocol")

# Short trials (the switch 0-0.5 s after the 1.3 s settle and ramp, drawn per trial, then 0.5 s of
# walking: 112-143 learning steps a fall-free trial) and short rules, so that every lane reaches a
# stop rule within seconds, with step counts that depend on the lane's random draws.
TINY = """
[sweep]
name = "tiny_native"
seed = 7
eval_trials = 0
{sweep_extra}

[defaults]
learner.rate_scale = 0.1
trial.switch_min = 0.0
trial.switch_max = 0.5
trial.walk_time = {walk_time}
trial.success_trials = 2
trial.trials_after_success = {after}
trial.max_trials_without_success = {max_trials}
{defaults_extra}

[[experiment]]
name = "kS0"
count = 2
reward.k_S = 0.0

[[experiment]]
name = "kS1"
count = 1
reward.k_S = 1.0
"""


def _sweep(sweep_extra="", defaults_extra="", walk_time=0.5, max_trials=3, after=1):
    return sweep.parse(TINY.format(sweep_extra=sweep_extra, defaults_extra=defaults_extra, walk_time=walk_time,
                                   max_trials=max_trials, after=after), "tiny.toml")


def test_every_lane_stops_by_the_protocol_and_repeats(tmp_path):
    sw = _sweep()
    res = npr.run(sw, workers=2, tmp_dir=tmp_path)
    assert [r["lane"] for r in res["lanes"]] == [0, 1, 2]
    for r in res["lanes"]:
        assert r["started"] and not r["cut"] and not r["diverged"], r
        if r["success_trial"] >= 0:  # two fall-free trials in a row, then one more trial
            assert r["success_trial"] >= 2 and r["trials"] == r["success_trial"] + 1, r
        else:
            assert r["trials"] == 3, r
        assert r["steps"] >= r["trials"] * 81  # every trial walks at least to its switch at 1.3 s
    assert [(e["group"], e["lanes"]) for e in res["experiments"]] == [("kS0", 2), ("kS1", 1)]
    assert sum(e["successes"] for e in res["experiments"]) == sum(r["success_trial"] >= 0 for r in res["lanes"])
    assert res["slowest_lane_steps"] == max(r["steps"] for r in res["lanes"])
    # a lane's result is a function of its parameters and seed: the same in another process
    again = npr.run_lane((1, str(npr.write_lane_policies(sw, tmp_path)[1]), sw.lanes[1].seed, None))
    first = res["lanes"][1]
    assert {k: again[k] for k in ("trials", "success_trial", "steps", "falls")} == \
        {k: first[k] for k in ("trials", "success_trial", "steps", "falls")}
    assert "| kS0 | 2 |" in npr.markdown(res)


def test_wall_time_cap_cuts_running_lanes(tmp_path):
    # one worker, lanes that would run 1,000 trials: the first is cut at the cap (8 s leaves room
    # for the worker's start-up on a busy machine), the others never start
    res = npr.run(_sweep(max_trials=1000, after=1000), workers=1, max_seconds=8.0, tmp_dir=tmp_path)
    first, rest = res["lanes"][0], res["lanes"][1:]
    assert first["started"] and first["cut"] and 0 < first["trials"] < 1000 and first["steps"] > 0
    assert all(r["cut"] and not r["started"] and r["trials"] == 0 for r in rest)
    assert sum(e["cut"] for e in res["experiments"]) == 3


@pytest.mark.parametrize("sweep_extra, defaults_extra, match", [
    ("workers = 2", "", "teams sharing one learner"),
    ("", "sensor.obs_noise = 0.1", "sensor delay or noise"),
])
def test_sweeps_it_cannot_run_are_refused(tmp_path, sweep_extra, defaults_extra, match):
    with pytest.raises(ValueError, match=match):
        npr.run(_sweep(sweep_extra, defaults_extra), workers=1, tmp_dir=tmp_path)


def test_command_line_writes_its_json_and_refuses_bad_input(tmp_path, capsys):
    f = tmp_path / "tiny.toml"
    f.write_text(TINY.format(sweep_extra="", defaults_extra="", walk_time=0.5, max_trials=3, after=1))
    out = tmp_path / "out" / "res.json"
    assert npr.main([str(f), "--workers", "1", "--set", "trial.trials_after_success=0", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert len(res["lanes"]) == 3 and any(r["success_trial"] >= 0 for r in res["lanes"])
    for r in res["lanes"]:  # the --set rule applied: a lane stops at its success
        assert r["trials"] == (r["success_trial"] if r["success_trial"] >= 0 else 3), r
    assert "| kS1 | 1 |" in capsys.readouterr().out
    for argv, match in (([str(tmp_path / "missing.toml")], "sweep file not found"),
                        ([str(f), "--set", "trial.nonsense=1"], "nonsense")):
        with pytest.raises(SystemExit):
            npr.main(argv)
        assert match in capsys.readouterr().err
