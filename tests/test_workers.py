"""Several workers per experiment sharing one learner (cpgjax/trial.py share_weights, `[sweep]
workers`): the shared update is exactly the sum (or mean) of the workers' own increments, teams
stay apart, stopped workers keep their weights, and a team sweep runs end to end into a report
with one row per experiment. Real MJX robot, tiny settings."""
import json

import jax
import numpy as np
import pytest

from analysis import table1
from cpgjax import batch, robot, sweep, trial

SWEEP = """
[sweep]
name = "teams"
eval_trials = 1
workers = 2
[defaults]
learner.rate_scale = 0.1
env.robot.settle_time = 0.1
env.robot.ramp_time = 0.3
trial.switch_min = 0.2
trial.switch_max = 0.3
trial.walk_time = 0.8
trial.success_trials = 2
trial.trials_after_success = 1
trial.max_trials_without_success = 6
trial.snapshot_every = 2
[[experiment]]
name = "kS1"
count = 2
reward.k_S = 1.0
"""


@pytest.fixture(scope="module")
def model():
    return robot.load_model()[1]


@pytest.fixture(scope="module")
def sw(tmp_path_factory):
    p = tmp_path_factory.mktemp("teams") / "teams.toml"
    p.write_text(SWEEP)
    return sweep.load(p)


def test_team_lanes_and_identity(sw):
    assert sw.workers == 2 and sw.n_lanes == 4
    assert [ln.worker for ln in sw.lanes] == [0, 1, 0, 1]
    assert len({ln.seed for ln in sw.lanes}) == 4  # every worker its own random stream
    res = sweep.resolved(sw)
    assert res["workers"] == 2 and [e["worker"] for e in res["lanes"]] == [0, 1, 0, 1]
    one = sweep.parse(SWEEP.replace("workers = 2", "workers = 1"))
    assert "workers" not in sweep.resolved(one) and sweep.resolved(one)["sweep_id"] != res["sweep_id"]


@pytest.mark.parametrize("text, msg", [
    ("workers = 0", "workers must be an integer in [1, 1024]"),
    ('workers = "2"', "workers must be an integer"),
    ('worker_update = "avg"', 'worker_update must be "sum" or "mean"'),
])
def test_bad_worker_keys_are_refused(text, msg):
    with pytest.raises(ValueError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        sweep.parse(SWEEP.replace("workers = 2", text))


@pytest.mark.parametrize("how", ["sum", "mean"])
def test_shared_update_is_the_workers_increments_combined(sw, model, how):
    P = sweep.stacked(sw.params)
    S = batch.init_batch(model, P, sweep.lane_keys(sw))
    # run the teams past their switch so that learning happens, then one step each way
    run = jax.jit(batch._run_chunk, static_argnames=("n_steps", "workers", "worker_update"))
    S, _ = run(model, P, S, n_steps=40, workers=2, worker_update=how)
    np.testing.assert_array_equal(S.learner.w_mu[0], S.learner.w_mu[1])  # a team: one learner
    S = S._replace(stopped=S.stopped.at[3].set(True))  # a stopped worker: contributes nothing
    alone, _ = jax.jit(trial.step_batch)(model, P, S)
    team, _ = jax.jit(trial.step_batch, static_argnums=(3, 4))(model, P, S, 2, how)
    f = (lambda d: d.sum(0)) if how == "sum" else (lambda d: d.mean(0))
    for k in ("w_c", "w_mu", "w_sigma"):
        old, a, t = (np.asarray(getattr(x.learner, k), np.float64) for x in (S, alone, team))
        d = a - old
        assert np.abs(d[:3]).max() > 0, k  # the running workers did learn this step
        np.testing.assert_allclose(t[0], old[0] + f(d[0:2]), rtol=0, atol=1e-6, err_msg=k)
        np.testing.assert_allclose(t[1], t[0], rtol=0, atol=0, err_msg=k)
        np.testing.assert_allclose(t[2], old[2] + f(d[2:4]), rtol=0, atol=1e-6, err_msg=k)
        np.testing.assert_array_equal(t[3], old[3], err_msg=k)  # stopped: kept
        assert not np.allclose(t[0], t[2])  # teams stay apart
    # everything else of a worker is its own step
    for k in ("e_c", "e_mu", "delta"):
        np.testing.assert_array_equal(getattr(team.learner, k), getattr(alone.learner, k))
    np.testing.assert_array_equal(team.env.data.qpos, alone.env.data.qpos)


def test_team_sweep_end_to_end_and_report(sw, model, tmp_path):
    r = batch.run_sweep(sw, tmp_path, chunk_steps=40, max_steps=80, progress=False, model=model)
    assert not r.complete
    # while no worker has stopped, the workers of a team hold one policy; teams differ
    last = [np.load(tmp_path / "snapshots" / f"lane_{n:03d}" / "last.npz")["w_mu"] for n in range(4)]
    np.testing.assert_array_equal(last[0], last[1])
    np.testing.assert_array_equal(last[2], last[3])
    assert np.abs(last[0]).max() > 0 and not np.array_equal(last[0], last[2])
    r = batch.run_sweep(sw, tmp_path, chunk_steps=40, progress=False, model=model)  # resume to the end
    assert r.complete
    S = json.loads((tmp_path / "lanes.json").read_text())
    assert len(S) == 4
    run = table1.load_run(tmp_path)
    res = table1.lane_results(run)
    assert [x["lane"] for x in res] == [0, 2]  # one row per experiment (its first worker's lane)
    rows = table1._read_csv(tmp_path / "trials.csv")
    for x in res:  # an experiment's trials are its two workers' trials
        assert x["trials"] == sum(1 for q in rows if q["lane"] in (x["lane"], x["lane"] + 1))
    merged = run["trials"][0]
    assert [q["trial"] for q in merged] == list(range(1, len(merged) + 1))
    assert [q["step"] for q in merged] == sorted(q["step"] for q in merged)
    text = table1.write_report(tmp_path).read_text()
    assert "team of 2 workers" in text
