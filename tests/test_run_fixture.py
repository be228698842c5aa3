"""`cpgjax report` and `cpgjax export` on a real run directory checked in at tests/data/mini_run:
the mini sweep of tests/conftest.py (3 lanes, success after 2 fall-free trials) run to its end on
the native backend, its checkpoints, lock and every-2-trials snapshot ring left out. Nothing is
compiled. tests/test_native_engine.py holds the fixture to the engine's current format; to
regenerate it: `cpgjax sweep tests/data/mini_run/sweep.toml --backend native --processes 1 --out DIR`,
then remove DIR/checkpoints, DIR/lock and DIR/snapshots/*/trial_*."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from analysis import compare, rundata
from cpgjax import cli, policy, sweep

FIXTURE = Path(__file__).resolve().parent / "data" / "mini_run"


def _copy(tmp_path) -> Path:
    d = tmp_path / "run"
    shutil.copytree(FIXTURE, d)
    return d


def test_report_rows_are_the_run_directorys_lanes(tmp_path):
    d = _copy(tmp_path)
    assert cli.main(["report", str(d)]) == 0
    text = (d / "report.md").read_text()
    lanes = json.loads((d / "lanes.json").read_text())
    entries = sweep.lane_entries(json.loads((d / "sweep.json").read_text()))
    rows = {
        int(r.split("|")[1]): [c.strip() for c in r.split("|")[1:-1]]
        for r in text.split("## Per experiment")[1].split("##")[0].splitlines()
        if r.startswith("| ") and r.split("|")[1].strip().isdigit()
    }
    assert sorted(rows) == [ln["lane"] for ln in lanes]
    trials = rundata._read_csv(d / "trials.csv")
    for ln in lanes:  # lane | experiment | seed | k_S | trials run | trials to success | steps at success | falls
        r = rows[ln["lane"]]
        assert int(r[4]) == ln["trials"] == sum(t["lane"] == ln["lane"] for t in trials)
        assert int(r[5]) == ln["success_trial"]
        succ = [t for t in trials if t["lane"] == ln["lane"] and t["trial"] == ln["success_trial"]]
        assert int(r[6]) == succ[0]["step"]
        assert int(r[7]) == ln["falls"]
        assert r[1] == entries[ln["lane"]]["experiment"] and int(r[2]) == entries[ln["lane"]]["seed"]
    for fig in ("fig9.png", "fig9_lanes.png", "fig10.png"):
        assert (d / fig).stat().st_size > 1000 and f"]({fig})" in text


def test_export_writes_the_lanes_final_policy(tmp_path):
    d = _copy(tmp_path)
    out = tmp_path / "lane1.npz"
    assert cli.main(["export", str(d), "--lane", "1", "--final", "--out", str(out)]) == 0
    pf = policy.read_policy_file(out)
    with np.load(d / "snapshots" / "lane_001" / "final.npz") as z:
        for k in ("w_mu", "w_sigma", "w_c"):
            np.testing.assert_array_equal(pf.arrays[k], z[k])


def test_compare_pools_runs_of_other_seeds_and_refuses_the_same_lanes_twice(tmp_path, capsys):
    d = _copy(tmp_path)
    other = tmp_path / "other"  # the same run as if its lanes had been keyed from seed 100 on
    shutil.copytree(FIXTURE, other)
    s = json.loads((other / "sweep.json").read_text())
    for pt in s["points"]:
        pt["seed"] += 100
    (other / "sweep.json").write_text(json.dumps(s))
    one = compare.groups(d, {}, None)
    assert sorted(one) == [0.0, 1.0] and sum(map(len, one.values())) == 3
    pooled = compare.groups([d, other], {}, None)
    assert {k: v + v for k, v in one.items()} == pooled
    with pytest.raises(ValueError, match="lane 0 \\(seed 0\\) is also in"):
        compare.groups([d, d], {}, None)
    assert compare.main([str(d), str(d), "--a-also", str(other), "--out", str(tmp_path / "c.md")]) == 0
    text = (tmp_path / "c.md").read_text()
    assert text.startswith(f"A = `{d}` + `{other}`, B = `{d}`")
    assert "| **all** | " + compare._cells(pooled[0.0] + pooled[1.0])[0] in text
    with pytest.raises(SystemExit, match="is also in"):
        compare.main([str(d), str(d), "--b-also", str(d)])
