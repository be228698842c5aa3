"""analysis/ablation.py: every setting is a valid sweep that changes what it says, and the report's
numbers come from the run directories (the checked-in tests/data/mini_run, and a copy of it with
one lane's trials made falls)."""

import csv
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis import ablation
from cpgjax import cli, sweep as sweep_mod
from cpgjax.numpy_controller import run_policy
from cpgjax.policy import Policy

ROOT = Path(__file__).resolve().parent.parent
MINI = Path(__file__).parent / "data" / "mini_run"


def _parsed(name: str, table: int = 1):
    file, sets = ablation.SETTINGS[name].sweep(table)
    over = sweep_mod.parse_overrides([f"sweep.seeds={2}", *ablation.PROTOCOL, *sets])
    path = ROOT / file
    return sweep_mod.parse(path.read_text(), str(path), over)


@pytest.mark.parametrize("name", [n for n, s in ablation.SETTINGS.items() if 1 in s.tables])
def test_every_setting_is_a_valid_sweep_with_its_change(name):
    sw = _parsed(name)
    base = _parsed("base")
    assert len(sw.lanes) == len(base.lanes) == 54  # 27 experiments x 2 seeds
    assert sorted({ln.values["reward.k_S"] for ln in sw.lanes}) == [0, 1, 2, 3, 4, 5, 10]
    # the protocol's stop rules hold in every lane of every setting
    for ln in sw.lanes:
        assert ln.values["trial.trials_after_success"] == 0
        assert ln.values["trial.max_trials_without_success"] == 250
    differs = {
        k
        for a, b in zip(sw.lanes, base.lanes)
        for k in set(a.values) | set(b.values)
        if a.values.get(k) != b.values.get(k)
    }
    if name == "base":
        assert not differs
    elif name == "physics_2ms":
        assert not differs and sw.physics.physics_dt == 0.002 and base.physics.physics_dt == 0.004
    elif name.startswith("ngnet"):
        assert differs == {"ngnet.overlap"}
        ratio = np.asarray(sw.params[0].net.scales) / np.asarray(base.params[0].net.scales)
        assert np.allclose(ratio, float(ablation.SETTINGS[name].sets[0].split("=")[1]))
    elif name == "rates_per_kS":
        assert differs == {"learner.rate_scale"}
        for ln in sw.lanes:
            assert math.isclose(ln.values["learner.rate_scale"], 0.1 / max(1.0, ln.values["reward.k_S"]))
    else:
        keys = {s.split("=")[0] for s in ablation.SETTINGS[name].sets}
        assert differs == keys


@pytest.mark.parametrize("name", [n for n, s in ablation.SETTINGS.items() if 2 in s.tables])
def test_every_table2_setting_is_table2_with_its_change(name):
    sw = _parsed(name, 2)
    base = _parsed("base", 2)
    assert len(sw.lanes) == len(base.lanes) == 90  # 45 experiments x 2 seeds
    assert sorted({ln.values["env.mapper.R_desired"] for ln in base.lanes}) == [0.3, 0.5, 1.0]
    assert {ln.values["reward.k_S"] for ln in base.lanes} == {10.0}
    for ln in sw.lanes:
        assert ln.values["trial.trials_after_success"] == 0
        assert ln.values["trial.max_trials_without_success"] == 250
    differs = {
        k: {(a.values.get(k), b.values.get(k)) for a, b in zip(sw.lanes, base.lanes)}
        for k in set(sw.lanes[0].values) | set(base.lanes[0].values)
        if any(a.values.get(k) != b.values.get(k) for a, b in zip(sw.lanes, base.lanes))
    }
    if name in ("base", "physics_2ms") or name.startswith("ngnet"):
        assert not differs or set(differs) == {"ngnet.overlap"}
    elif name == "rates_per_kS":
        assert differs == {"learner.rate_scale": {(0.01, 0.1)}}  # 0.1 / k_S at Table 2's k_S = 10
    elif name == "kS_1":
        assert differs == {"reward.k_S": {(1.0, 10.0)}}
    else:
        assert set(differs) == {s.split("=")[0] for s in ablation.SETTINGS[name].sets}


def test_a_setting_refuses_a_table_it_does_not_apply_to(tmp_path):
    with pytest.raises(ValueError, match="Table 2 only"):
        ablation.sweep_command("kS_1", tmp_path, seeds=5, processes=None, table=1)
    with pytest.raises(SystemExit, match="do not apply to Table 1"):
        ablation.main(["run", "base", "kS_1", "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir())  # nothing ran
    cmd = ablation.sweep_command("rates_per_kS", tmp_path, seeds=5, processes=None, table=2)
    assert cmd[4] == str(ROOT / ablation.TABLE2)
    assert [cmd[i + 1] for i, c in enumerate(cmd) if c == "--set"][-1] == "learner.rate_scale=0.01"


def test_sweep_command_resumes_the_same_directory(tmp_path):
    cmd = ablation.sweep_command("rate_0.3", tmp_path, seeds=5, processes=2)
    assert cmd[:4] == [sys.executable, "-m", "cpgjax.cli", "sweep"]
    assert cmd[cmd.index("--out") + 1] == str(tmp_path / "rate_0.3")
    assert cmd[cmd.index("--backend") + 1] == "native"
    sets = [cmd[i + 1] for i, c in enumerate(cmd) if c == "--set"]
    assert sets == ["sweep.seeds=5", *ablation.PROTOCOL, "learner.rate_scale=0.3"]
    with pytest.raises(KeyError):
        ablation.sweep_command("no_such_setting", tmp_path, 5, None)


def _fell_lane(run: Path, lane: int) -> None:
    path = run / "trials.csv"
    rows = list(csv.DictReader(path.open()))
    for r in rows:
        if int(r["lane"]) == lane:
            r["fell"] = "1"
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_report_counts_from_the_run_directories(tmp_path):
    shutil.copytree(MINI, tmp_path / "base")
    shutil.copytree(MINI, tmp_path / "rate_1.0")
    _fell_lane(tmp_path / "rate_1.0", 1)
    base = ablation.cells(ablation.lane_rows(tmp_path / "base"))
    other = ablation.cells(ablation.lane_rows(tmp_path / "rate_1.0"))
    assert sorted(base) == [(1, 0.0), (1, 1.0)]
    b1, o1 = base[(1, 1.0)], other[(1, 1.0)]
    assert b1.trials == [2, 2] and o1.trials == [None, 2]
    assert o1.early_falls == [1.0, 0.0] and b1.early_falls == [0.0, 0.0]
    # sigma at success is the success trial's, the gain the final snapshot's RMS w_mu
    rows = [r for r in csv.DictReader((MINI / "trials.csv").open()) if r["lane"] == "2" and r["trial"] == "2"]
    assert b1.sigma[1] == pytest.approx(float(rows[0]["sigma"]))
    with np.load(MINI / "snapshots" / "lane_002" / "final.npz") as z:
        assert b1.gain[1] == pytest.approx(float(np.sqrt(np.mean(z["w_mu"].astype(float) ** 2))))
    text = ablation.report_markdown(tmp_path)
    assert "| `base` |" in text and "| `rate_1.0` |" in text
    assert "3/3 [" in text and "2/3 [" in text
    assert "1/2 / 2" in text  # rate_1.0 at k_S = 1: one success, after 2 trials
    # the lanes files hold what the report needs: the same tables from them alone
    assert ablation.main(["report", str(tmp_path), "--lanes", str(tmp_path / "lanes")]) == 0
    assert sorted(p.name for p in (tmp_path / "lanes").iterdir()) == ["base.csv", "rate_1.0.csv"]
    assert ablation.read_lanes(tmp_path / "lanes" / "rate_1.0.csv") == [
        {**r, "sigma": pytest.approx(r["sigma"], nan_ok=True), "rms_w_mu": pytest.approx(r["rms_w_mu"], nan_ok=True)}
        for r in ablation.lane_rows(tmp_path / "rate_1.0")
    ]
    assert ablation.report_markdown(tmp_path / "lanes") == text
    (tmp_path / "lanes" / "base.csv").write_text("lane,k_S\n0,1\n")
    with pytest.raises(ValueError, match="expected the columns"):
        ablation.read_lanes(tmp_path / "lanes" / "base.csv")


def test_report_leaves_out_a_run_that_is_not_complete(tmp_path):
    shutil.copytree(MINI, tmp_path / "base")
    shutil.copytree(MINI, tmp_path / "rate_1.0")
    runs = json.loads((tmp_path / "rate_1.0" / "run.json").read_text())
    runs[-1] = {**runs[-1], "complete": False, "running": True}  # a run still going, or cut
    (tmp_path / "rate_1.0" / "run.json").write_text(json.dumps(runs))
    assert ablation.unfinished(tmp_path) == ["rate_1.0"]
    text = ablation.report_markdown(tmp_path)
    assert "| `base` |" in text and "| `rate_1.0` |" not in text
    assert "Left out, not complete (rerun `run` to finish them): `rate_1.0`." in text
    shutil.rmtree(tmp_path / "base")
    with pytest.raises(SystemExit, match="only unfinished runs"):
        ablation.main(["report", str(tmp_path)])


def test_report_refuses_a_directory_without_runs(tmp_path, capsys):
    with pytest.raises(SystemExit, match="no run directory"):
        ablation.main(["report", str(tmp_path)])
    with pytest.raises(SystemExit, match="unknown setting"):
        ablation.main(["run", "nope", "--out", str(tmp_path)])


def test_noise_check_walks_each_lanes_own_policy(tmp_path):
    # the template's parameters with a lane's weights put in walk as that lane's own export does
    run = tmp_path / "run"
    shutil.copytree(MINI, run)
    for lane in (0, 2):
        out = tmp_path / f"{lane}.npz"
        assert cli.main(["export", str(run), "--lane", str(lane), "--final", "--out", str(out)]) == 0
    rows = ablation.noise_check(run, Policy.load(tmp_path / "0.npz"), walks=2, seed=5)
    assert [r["lane"] for r in rows] == [0, 1, 2]  # every lane of the fixture succeeded
    own = Policy.load(tmp_path / "2.npz")
    want = [run_policy(own, rng=np.random.default_rng(5 + i)) for i in range(2)]
    assert rows[2]["distance"]["learned"] == pytest.approx(np.mean([w.distance for w in want]), abs=1e-12)
    assert rows[2]["falls"]["learned"] == sum(w.fell for w in want)
    # the variants differ: mu = 0 and sigma = 0.5 is not the learned policy
    assert rows[2]["distance"]["mu0_sigma0.5"] != rows[2]["distance"]["learned"]
    assert "| **all** | 3 |" in ablation.noise_markdown(rows)


def test_sigma_and_gain_at_success_are_medians(tmp_path):
    # one runaway lane (a saturated a5) must not make the setting's gain: 0.2, not the mean 3.1
    rows = [
        {
            "lane": i,
            "k_S": 1.0,
            "R_desired": math.inf,
            "success_trial": 30,
            "early_falls": 0.5,
            "sigma": s,
            "rms_w_mu": g,
        }
        | {"walks": True, "diverged": False}
        for i, (s, g) in enumerate([(0.2, 0.1), (0.3, 0.2), (0.9, 9.0)])
    ]
    ablation.write_lanes(rows, tmp_path / "base.csv")
    text = ablation.report_markdown(tmp_path)
    assert "| `base` | 0.30 / 0.20 |" in text  # the per-k_S table
    assert "| 0.300 | 0.200 |" in text  # the pooled row


def _turning(src: Path, dst: Path, radius: float) -> Path:
    """A copy of run directory src whose lanes walk circles of R_desired `radius` (sweep.json)."""
    shutil.copytree(src, dst)
    path = dst / "sweep.json"
    sw = json.loads(path.read_text())
    for p in sw["points"]:
        p["params"]["env.mapper.R_desired"] = p["values"]["env.mapper.R_desired"] = radius
    path.write_text(json.dumps(sw))
    return dst


def test_table2_report_groups_by_radius_and_noise_check_refuses_it(tmp_path):
    _turning(MINI, tmp_path / "base", 0.5)
    _fell_lane(_turning(MINI, tmp_path / "kS_1", 0.5), 2)
    rows = ablation.lane_rows(tmp_path / "kS_1")
    assert [r["R_desired"] for r in rows] == [0.5, 0.5, 0.5]
    assert sorted(ablation.cells(rows)) == [(2, 0.5)]  # one cell: the radius, whatever the k_S
    text = ablation.report_markdown(tmp_path)
    assert "| setting | R = 0.5 m |" in text and "| setting | k_S =" not in text
    assert "| `kS_1` | 2/3 / " in text and "| `base` | 3/3 / " in text
    # the lanes file keeps the radius
    (tmp_path / "lanes").mkdir()
    ablation.write_lanes(rows, tmp_path / "lanes" / "kS_1.csv")
    assert [r["R_desired"] for r in ablation.read_lanes(tmp_path / "lanes" / "kS_1.csv")] == [0.5] * 3
    with pytest.raises(ValueError, match="straight lanes"):
        ablation.noise_check(tmp_path / "base", None)
