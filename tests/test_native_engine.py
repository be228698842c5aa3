"""The native engine (cpgjax/native/engine.py) and the choice of backend (cpgjax/backend.py).

The tiny sweep of tests/test_batch.py runs natively end to end into the run directory that
`cpgjax report` and `cpgjax export` read; the files are the same bytes whatever the number of
processes and the chunk size; a capped run resumed from its checkpoint, and a --finish evaluation
discarded by the resume, end with the files of the uninterrupted run; a [proxy] sweep (input delay
and noise) runs; the refusal and the backend choice. Teams: tests/test_native_team.py and
tests/test_workers.py. The kill -9 resume is in tests/test_rundir.py.
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from analysis import rundata
from conftest import MINI_SWEEP
from cpgjax import backend, batch, cli, policy, sweep
from cpgjax.native import engine, kernel as kn, worker
from cpgjax.native.lane import Lane
from cpgjax.native.params import Policy


@pytest.fixture(scope="module")
def sw(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweep") / "mini.toml"
    p.write_text(MINI_SWEEP)
    return sweep.load(p)


@pytest.fixture(scope="module")
def full(sw, tmp_path_factory):
    """The uninterrupted run, in this process, to completion (with the evaluation)."""
    out = tmp_path_factory.mktemp("full")
    return out, engine.run_native(sw, out, chunk_steps=100, processes=1, progress=False)


def _files(out) -> dict[str, bytes]:
    names = ["trials.csv", "lanes.json", "eval.csv"] + sorted(
        str(p.relative_to(out)) for p in out.glob("snapshots/*/*.npz")
    )
    return {n: (out / n).read_bytes() for n in names if (out / n).exists()}


def test_the_native_sweep_end_to_end(sw, full):
    out, r = full
    assert r.complete and r.resumed_from is None and r.trials > 0
    lanes = json.loads((out / "lanes.json").read_text())
    rows = rundata._read_csv(out / "trials.csv")
    assert len(rows) == sum(ln["trials"] for ln in lanes) == r.trials
    assert [(x["step"], x["lane"]) for x in rows] == sorted((x["step"], x["lane"]) for x in rows)
    for ln in lanes:
        mine = [x for x in rows if x["lane"] == ln["lane"]]
        assert [x["trial"] for x in mine] == list(range(1, ln["trials"] + 1)) and ln["stopped"]
        if ln["success_trial"] is not None:  # stop rule: 1 trial after success, or 4 without one
            assert ln["trials"] == ln["success_trial"] + 1
            assert not any(x["fell"] for x in mine[ln["success_trial"] - 2 : ln["success_trial"]])
        else:
            assert ln["trials"] == 4
        assert ln["steps"] == mine[-1]["step"] and ln["falls"] == sum(x["fell"] for x in mine)
        for x in mine:
            assert x["fell"] or abs(x["length"] - 1.2) < 1e-6
            assert 0.4 + 0.2 - 1e-6 <= x["switch_time"] <= 0.4 + 0.5 + 1e-6
        snaps = sorted((out / "snapshots" / f"lane_{ln['lane']:03d}").glob("trial_*.npz"))
        assert [s.name for s in snaps] == [f"trial_{t:06d}.npz" for t in range(2, ln["trials"] + 1, 2)]
        with np.load(out / "snapshots" / f"lane_{ln['lane']:03d}" / "final.npz") as z:
            assert int(z["trial"]) == ln["trials"] and z["mu_grid"].shape == (batch.GRID_N,) * 2
    ev = rundata._read_csv(out / "eval.csv")
    assert sorted((x["phase"], x["lane"]) for x in ev) == sorted(
        (ph, i) for ph in ("reference", "final") for i in range(3)
    )
    assert all(x["speed"] > 0.01 for x in ev if x["phase"] == "reference")  # the start-up walk goes forward
    runs = json.loads((out / "run.json").read_text())
    assert [r["sweep_backend"] for r in runs] == ["native"] and runs[0]["processes"] == 1
    assert runs[0]["versions"]["numba"] is not None and runs[0]["complete"]
    # the command line on the complete directory: native by its checkpoints, nothing to do
    before = _files(out)
    assert cli.main(["sweep", str(out / "sweep.toml"), "--out", str(out), "--quiet"]) == 0
    assert _files(out) == before
    assert json.loads((out / "run.json").read_text())[-1]["sweep_backend"] == "native"
    assert cli.main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "native, 1 processes on" in text and re.search(r"all 3 lanes stopped: \d+ s", text)


def test_the_files_do_not_depend_on_processes_or_chunks(sw, full, tmp_path):
    r = engine.run_native(sw, tmp_path, chunk_steps=37, processes=2, progress=False)
    assert r.complete and _files(tmp_path) == _files(full[0])


def test_a_capped_run_resumes_to_the_uninterrupted_files(sw, full, tmp_path):
    r = engine.run_native(
        sw, tmp_path, chunk_steps=50, max_steps=120, checkpoint_every=1, processes=1, progress=False, finish=True
    )
    assert not r.complete and r.steps == 150  # whole chunks: 3 x 50
    runs = json.loads((tmp_path / "run.json").read_text())
    assert runs[0]["evaluated_at_cap"] and (tmp_path / "eval.csv").exists()
    r = engine.run_native(sw, tmp_path, chunk_steps=30, processes=2, progress=False)
    assert r.complete and r.resumed_from == 150
    assert _files(tmp_path) == _files(full[0])  # the --finish evaluation was replaced by the final one
    runs = json.loads((tmp_path / "run.json").read_text())
    assert [(x["invocation"], x["steps_from"]) for x in runs] == [(0, 0), (1, 150)]


def test_lane_states_round_trip_through_the_checkpoint_arrays(tmp_path):
    sw = sweep.parse(MINI_SWEEP)
    files = engine.write_lane_files(sw, tmp_path)
    assert len(set(files)) == 2  # one file per distinct parameters (kS0; kS1 x 2)
    lanes = [Lane(Policy.load(f), seed=s) for f, s in zip(files, (0, 1, 2))]
    for i, ln in enumerate(lanes):
        ln.run(60 + 50 * i)
    states = [ln.get_state() for ln in lanes]
    back = engine.unpack_states(engine.pack_states(states))
    for a, b in zip(states, back):
        assert a["rng"] == b["rng"]
        for k in ("physics", "st", "lw", "ctr"):
            assert np.array_equal(a[k], b[k]) and a[k].dtype == b[k].dtype, k


def test_export_reads_a_native_checkpoint(full, tmp_path, capsys):
    out = full[0]
    assert (
        cli.main(["export", str(out), "--lane", "1", "--checkpoint", "latest", "--out", str(tmp_path / "c.npz")]) == 0
    )
    assert cli.main(["export", str(out), "--lane", "1", "--final", "--out", str(tmp_path / "f.npz")]) == 0
    a, b = policy.read_policy_file(tmp_path / "c.npz").arrays, policy.read_policy_file(tmp_path / "f.npz").arrays
    for k in ("w_mu", "w_c", "w_sigma"):
        np.testing.assert_array_equal(a[k], b[k])


PROXY_SWEEP = MINI_SWEEP.replace("[defaults]", "[proxy]\n[defaults]", 1)  # the default proxy: delay 1, noise


def test_a_proxy_sweep_with_input_delay_and_noise(tmp_path):
    sw = sweep.parse(PROXY_SWEEP)
    assert {(int(p.sensor.obs_delay), round(float(p.sensor.obs_noise), 6)) for p in sw.params} == {(1, 0.03)}
    r1 = engine.run_native(sw, tmp_path / "a", chunk_steps=40, max_steps=200, processes=1, progress=False)
    engine.run_native(sw, tmp_path / "b", chunk_steps=50, max_steps=200, processes=2, progress=False)
    assert r1.trials > 0 and _files(tmp_path / "a") == _files(tmp_path / "b")
    assert json.loads((tmp_path / "a" / "run.json").read_text())[0]["proxy"] == sw.proxy._asdict()
    pf = policy.read_policy_file(engine.write_lane_files(sw, tmp_path / "files")[0])
    assert pf.metadata["model"]["proxy"] == pytest.approx(sw.proxy._asdict())
    nominal = engine.run_native(
        sweep.parse(MINI_SWEEP), tmp_path / "c", chunk_steps=40, max_steps=200, processes=1, progress=False
    )
    assert nominal.trials > 0
    assert (tmp_path / "c" / "trials.csv").read_bytes() != (tmp_path / "a" / "trials.csv").read_bytes()


def test_the_lanes_start_from_their_init_policy(tmp_path):
    sw0 = sweep.parse(MINI_SWEEP)
    src = tmp_path / "p.npz"
    w = np.linspace(-1, 1, sw0.params[0].net.centres.shape[0]).astype(np.float32)
    batch.SnapshotWriter(sw0.params[0].net).save(src, 0, 50, w, -w, np.float32(-1.5))
    sw = sweep.parse(MINI_SWEEP.replace('name = "mini"', f'name = "mini"\ninit_policy = "{src}"'))
    pf = policy.read_policy_file(engine.write_lane_files(sw, tmp_path / "files")[2])
    np.testing.assert_array_equal(pf.arrays["w_mu"], w)
    np.testing.assert_array_equal(pf.arrays["w_c"], -w)
    assert float(pf.arrays["w_sigma"]) == -1.5


def test_the_native_engine_refuses_warp_and_runs_teams(sw, tmp_path):
    warp = sw._replace(physics=sw.physics._replace(impl="warp"))
    with pytest.raises(ValueError, match="MJX implementation"):
        engine.run_native(warp, tmp_path / "w", progress=False)
    assert not (tmp_path / "w").exists()
    with pytest.raises(ValueError, match="native backend cannot run"):
        backend.choose(warp, "native", tmp_path / "w")
    assert backend.choose(warp, "auto", tmp_path / "w", accelerator="cpu").backend == "mjx"
    teams = sweep.parse(MINI_SWEEP.replace('name = "mini"', 'name = "mini"\nworkers = 2'))
    assert engine.refusal(teams) is None
    assert backend.choose(teams, "auto", tmp_path / "t", accelerator="cpu").backend == "native"


def test_auto_chooses_by_accelerator_lanes_and_run_directory(tmp_path):
    sw = sweep.parse(MINI_SWEEP)  # 3 lanes
    out = tmp_path / "run"
    assert backend.choose(sw, None, out, accelerator="cpu") == (
        "native",
        "no accelerator: native lanes on the CPU cores",
    )
    limit = backend.CROSSOVER_LANES_PER_CORE
    assert backend.choose(sw, "auto", out, accelerator="gpu", cores=1).backend == "native"  # 3 <= limit
    k = limit // 3 + 1
    many = sw._replace(lanes=sw.lanes * k, params=sw.params * k)  # 3 k lanes: one core's limit < 3 k <= two cores'
    assert limit < 3 * k <= 2 * limit
    assert backend.choose(many, None, out, accelerator="gpu", cores=1).backend == "mjx"
    assert backend.choose(many, None, out, accelerator="gpu", cores=2).backend == "native"
    assert backend.choose(sw._replace(backend="mjx"), None, out, accelerator="cpu").backend == "mjx"
    assert backend.choose(sw._replace(backend="mjx"), "native", out, accelerator="cpu").backend == "native"
    # a run directory with checkpoints keeps its backend: an older one (no sweep_backend) is mjx's
    (out / "checkpoints" / "40").mkdir(parents=True)
    (out / "run.json").write_text(json.dumps([{"invocation": 0}]))
    assert backend.choose(sw, "auto", out, accelerator="cpu").backend == "mjx"
    with pytest.raises(ValueError, match="learned on the mjx backend"):
        backend.choose(sw, "native", out, accelerator="cpu")
    (out / "run.json").write_text(json.dumps([{"invocation": 0, "sweep_backend": "native"}]))
    assert backend.choose(sw, None, out, accelerator="gpu", cores=1).backend == "native"
    with pytest.raises(ValueError, match="--backend must be one of"):
        backend.choose(sw, "cuda", out)


def test_the_sweep_file_names_its_backend():
    assert sweep.parse(MINI_SWEEP).backend == "auto"
    native = sweep.parse(MINI_SWEEP.replace('name = "mini"', 'name = "mini"\nbackend = "native"'))
    assert native.backend == "native"
    assert sweep.resolved(native)["sweep_id"] == sweep.resolved(sweep.parse(MINI_SWEEP))["sweep_id"]
    with pytest.raises(ValueError, match="backend must be one of"):
        sweep.parse(MINI_SWEEP.replace('name = "mini"', 'name = "mini"\nbackend = "gpu"'))


def test_a_worker_evaluates_both_phases_with_the_lanes_sensor(tmp_path):
    sw = sweep.parse(PROXY_SWEEP)
    files = engine.write_lane_files(sw, tmp_path)
    worker.init(files, [0, 1, 2], [(1, 0.03)] * 3)
    K = sw.params[0].net.centres.shape[0]
    rows = worker.evaluate(0, 2, (np.zeros(K), np.zeros(K), 0.0))
    assert [r[0] for r in rows] == ["reference"] * 2 + ["final"] * 2
    assert rows[0][6] == rows[2][6]  # paired: the phases' first trials have the same switch time
    assert kn.N_STATE == kn.S_RING + 2 * kn.MAX_DELAY


def test_compare_puts_two_runs_side_by_side(full, tmp_path):
    from analysis import compare

    out = full[0]
    same = compare.compare_markdown(out, out)
    rows = [r for r in same.splitlines() if r.startswith("| ")][1:]
    assert [r.split(" | ")[0] for r in rows] == ["| 0", "| 1", "| **all**"]
    assert all(r.endswith("| yes | —") or r.endswith("| yes | yes |") or r.endswith("| yes | — |") for r in rows), rows
    # censored at step 1: no lane had succeeded yet
    none = compare.compare_markdown(out, out, at_step=1)
    assert "| **all** | 0/3 [0.00, 0.56] | — | 0/3 [0.00, 0.56] | — |" in none
    ks1 = compare.groups(out, {"reward.k_S": 1.0}, None)
    assert list(ks1) == [1.0] and len(ks1[1.0]) == 2


def test_the_checked_in_run_directory_has_the_engines_format(full):
    """tests/data/mini_run (what tests/test_run_fixture.py reports on without compiling) is this
    sweep run natively: the engine still writes its files, columns and keys, and the same sweep.json.
    Its numbers are not compared (float64 MuJoCo and numba may round differently on another CPU)."""
    out, _ = full
    fixture = Path(__file__).resolve().parent / "data" / "mini_run"

    def names(d):
        return sorted(
            str(p.relative_to(d))
            for p in d.rglob("*")
            if p.is_file()
            and p.relative_to(d).parts[0] not in ("checkpoints", "lock")
            and not p.name.startswith("trial_")
            and p.suffix != ".png"
            and p.name != "report.md"
        )

    assert names(out) == names(fixture)
    for f in ("trials.csv", "eval.csv", "progress.csv"):
        assert (out / f).read_text().splitlines()[0] == (fixture / f).read_text().splitlines()[0], f
    a, b = (json.loads((d / "lanes.json").read_text()) for d in (out, fixture))
    assert [sorted(x) for x in a] == [sorted(x) for x in b]
    a, b = (json.loads((d / "run.json").read_text()) for d in (out, fixture))
    assert sorted(a[0]) == sorted(b[0])  # the first invocation (other tests here resume `full` again)
    assert (out / "sweep.json").read_bytes() == (fixture / "sweep.json").read_bytes()
    for p in fixture.glob("snapshots/*/*.npz"):
        with np.load(p) as z, np.load(out / p.relative_to(fixture)) as y:
            assert sorted(z.files) == sorted(y.files) and all(z[k].shape == y[k].shape for k in z.files)
