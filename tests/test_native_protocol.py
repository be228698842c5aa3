"""benchmarks/native_protocol.py: a sweep's lanes run natively to trial.py's stop rules through the
real worker processes, repeatably; the wall-time cap; the sweeps it refuses; the --out directory's
records, learned policies and resume."""
import csv
import json

import numpy as np
import pytest

from conftest import load_benchmark
from cpgjax import export, sweep
from cpgjax.batch import TRIAL_COLUMNS

npr = load_benchmark("native_protocol")

# Short trials (the switch 0-0.5 s after the 1.3 s settle and ramp, drawn per trial, then 0.5 s of
# walking: 112-143 learning steps a fall-free trial) and short rules, so that every lane reaches a
# stop rule within seconds, with step counts that depend on the lane's random draws.
TINY = """
[sweep]
name = "tiny_native"
seed = 7
eval_trials = {eval_trials}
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


def _sweep(sweep_extra="", defaults_extra="", walk_time=0.5, max_trials=3, after=1, eval_trials=0):
    return sweep.parse(TINY.format(sweep_extra=sweep_extra, defaults_extra=defaults_extra, walk_time=walk_time,
                                   max_trials=max_trials, after=after, eval_trials=eval_trials), "tiny.toml")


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
    again = npr.run_lane((1, str(npr.write_lane_policies(sw, tmp_path)[1]), sw.lanes[1].seed, None, None, 0))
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
    f.write_text(TINY.format(sweep_extra="", defaults_extra="", walk_time=0.5, max_trials=3, after=1, eval_trials=0))
    out = tmp_path / "out" / "res.json"
    assert npr.main([str(f), "--workers", "1", "--set", "trial.trials_after_success=0", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert len(res["lanes"]) == 3 and any(r["success_trial"] >= 0 for r in res["lanes"])
    for r in res["lanes"]:  # the --set rule applied: a lane stops at its success
        assert r["trials"] == (r["success_trial"] if r["success_trial"] >= 0 else 3), r
    assert "| kS1 | 1 |" in capsys.readouterr().out
    run_dir = tmp_path / "run"
    assert npr.main([str(f), "--workers", "2", "--out", str(run_dir), "--replay"]) == 0
    assert "learned policies walk without a fall" in capsys.readouterr().out
    with open(run_dir / "replay.csv") as fh:
        replayed = list(csv.DictReader(fh))
    lanes = json.loads((run_dir / "result.json").read_text())["lanes"]
    assert [int(r["lane"]) for r in replayed] == [0, 1, 2]
    for r, ln in zip(replayed, lanes):  # one 0.5 s trial of the learned policy, or a fall before its end
        assert int(r["success_trial"]) == ln["success_trial"] and r["fell"] in ("0", "1")
        assert (r["fell"] == "0") == (abs(float(r["walk_time"]) - round(0.5 / 0.016) * 0.016) < 1e-6), r
    for argv, match in (([str(tmp_path / "missing.toml")], "sweep file not found"),
                        ([str(f), "--set", "trial.nonsense=1"], "nonsense"),
                        ([str(f), "--replay"], "--replay needs --out")):
        with pytest.raises(SystemExit):
            npr.main(argv)
        assert match in capsys.readouterr().err


def _trials(out):
    with open(out / "trials.csv") as f:
        return list(csv.DictReader(f))


def test_out_dir_keeps_trial_records_and_learned_policies(tmp_path):
    sw, out = _sweep(), tmp_path / "run"
    res = npr.run(sw, workers=2, out=out, overrides=["x=1"])
    assert res["lanes_resumed"] == 0 and json.loads((out / "native.json").read_text())["overrides"] == ["x=1"]
    rows = _trials(out)
    assert list(rows[0]) == list(TRIAL_COLUMNS)
    for r in res["lanes"]:
        mine = [t for t in rows if int(t["lane"]) == r["lane"]]
        assert [int(t["trial"]) for t in mine] == list(range(1, r["trials"] + 1))
        assert int(mine[-1]["step"]) == r["steps"] and sum(t["fell"] == "1" for t in mine) == r["falls"]
        fall_free = [t["fell"] == "0" for t in mine]  # success: the first 2 fall-free trials in a row
        first = next((i + 1 for i in range(1, len(mine)) if fall_free[i] and fall_free[i - 1]), -1)
        assert first == r["success_trial"], (r, fall_free)
        full = round(0.5 / 0.016) * 0.016  # a fall-free trial walks trial.walk_time in whole steps
        for t in mine:
            walk = float(t["length"])
            assert 1.3 - 1e-6 <= float(t["switch_time"]) <= 1.8 + 0.016 and 0.0 <= walk <= full + 1e-6
            assert (t["fell"] == "0") == (abs(walk - full) < 1e-6), t
            assert 0.0 < float(t["sigma"]) < 1.0
        pol = export.load_policy(out / "policies" / f"lane{r['lane']:05d}.npz")
        init = export.load_policy(out / "init" / f"lane{r['lane']:05d}.npz")
        assert pol.metadata["source"]["trial"] == r["trials"] and pol.metadata["source"]["step"] == r["steps"]
        assert np.abs(np.asarray(pol.learner_state.w_c)).max() > 0 == np.abs(np.asarray(init.learner_state.w_c)).max()
        assert abs(pol.metadata["policy"]["sigma"] - float(mine[-1]["sigma"])) < 1e-6
    assert json.loads((out / "result.json").read_text())["lane_steps"] == res["lane_steps"]


def test_an_interrupted_out_dir_resumes_to_the_same_numbers(tmp_path):
    sw = _sweep()
    whole = npr.run(sw, workers=2, out=tmp_path / "whole")
    cut = npr.run(sw, workers=2, out=tmp_path / "cut", max_seconds=0.0)  # no lane gets to start
    assert all(r["cut"] and not r["started"] for r in cut["lanes"])
    assert not (tmp_path / "cut" / "trials.csv").exists() and not list((tmp_path / "cut").glob("lanes/*"))
    (tmp_path / "whole" / "lanes" / "lane00001.json").unlink()  # as if lane 1 had been cut
    resumed = npr.run(sw, workers=2, out=tmp_path / "whole")
    assert resumed["lanes_resumed"] == 2 and len(resumed["wall_s_invocations"]) == 2
    assert resumed["wall_s_invocations"][0] == whole["wall_s"]
    again = npr.run(sw, workers=1, out=tmp_path / "cut")
    keys = ("lane", "trials", "success_trial", "steps", "falls", "diverged")
    for res in (resumed, again):
        assert [{k: r[k] for k in keys} for r in res["lanes"]] == [{k: r[k] for k in keys} for r in whole["lanes"]]
    assert (tmp_path / "whole" / "trials.csv").read_text() == (tmp_path / "cut" / "trials.csv").read_text()
    assert len(_trials(tmp_path / "cut")) == sum(r["trials"] for r in whole["lanes"])


def test_out_dir_of_another_sweep_is_refused(tmp_path):
    out = tmp_path / "run"
    npr.run(_sweep(), workers=1, out=out)
    for other in (_sweep(defaults_extra="reward.k_H = 2.0"), _sweep(sweep_extra="seeds = 2")):
        with pytest.raises(ValueError, match="another sweep"):
            npr.run(other, workers=1, out=out)


def test_out_dir_is_a_run_directory_cpgjax_report_reads(tmp_path):
    from analysis import table1

    sw, out = _sweep(eval_trials=2), tmp_path / "run"
    res = npr.run(sw, workers=2, out=out)
    with open(out / "eval.csv") as fh:
        ev = list(csv.DictReader(fh))
    for r in res["lanes"]:
        ref = [e for e in ev if int(e["lane"]) == r["lane"] and e["phase"] == "reference"]
        fin = [e for e in ev if int(e["lane"]) == r["lane"] and e["phase"] == "final"]
        assert [int(e["trial"]) for e in ref] == [int(e["trial"]) for e in fin] == [1, 2]
        # paired trials: the first switch time is shared, the next one too where trial 1 ended at the same step
        assert ref[0]["switch_time"] == fin[0]["switch_time"]
        if ref[0]["step"] == fin[0]["step"]:
            assert ref[1]["switch_time"] == fin[1]["switch_time"]
    lanes = json.loads((out / "lanes.json").read_text())
    assert [(x["lane"], x["trials"], x["stopped"]) for x in lanes] == [(r["lane"], r["trials"], True) for r in res["lanes"]]
    got = table1.straight_results(table1.load_run(out))
    assert [(g["lane"], g["trials"], g["success_trial"] or -1, g["falls"]) for g in got] == \
        [(r["lane"], r["trials"], r["success_trial"], r["falls"]) for r in res["lanes"]]
    assert all(g["final_walks"] is not None and g["ref_speed"] == g["ref_speed"] for g in got)
    snap = np.load(out / "snapshots" / "lane_002" / "final.npz")
    pol = np.load(out / "policies" / "lane00002.npz")
    assert int(snap["trial"]) == res["lanes"][2]["trials"] and np.array_equal(snap["w_mu"], pol["w_mu"])
    text = table1.write_report(out).read_text()
    assert "Fig. 10 (lane" in text
    assert "| 0 |" in text and "| 1 |" in text, text[:2000]  # a row per k_S of the tiny sweep
