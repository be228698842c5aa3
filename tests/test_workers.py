"""Several workers per experiment sharing one learner (cpgjax/trial.py share_weights, `[sweep]
workers`): the shared update is exactly the sum (or mean) of the workers' own increments, teams
stay apart, stopped workers keep their weights, a team counts success and stops as one
experiment (trial.team_protocol, against a plain loop and against analysis/rundata), one worker
per experiment is the per-lane protocol, and a team sweep runs end to end into a report with one
row per experiment, on the MJX engine and on the native one (cpgjax/native/team.py; its unit tests
are tests/test_native_team.py). Real MJX robot, tiny settings."""

import json
import random

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from analysis import rundata, table1
from cpgjax import batch, robot, sweep, trial
from cpgjax.native import engine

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
trial.noise_scale = 8.0
trial.success_trials = 3
trial.trials_after_success = 2
trial.max_trials_without_success = 8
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
    assert res["workers"] == 2 and [e["worker"] for e in sweep.lane_entries(res)] == [0, 1, 0, 1]
    one = sweep.parse(SWEEP.replace("workers = 2", "workers = 1"))
    assert "workers" not in sweep.resolved(one) and sweep.resolved(one)["sweep_id"] != res["sweep_id"]


@pytest.mark.parametrize(
    "text, msg",
    [
        ("workers = 0", "workers must be an integer in [1, 1024]"),
        ('workers = "2"', "workers must be an integer"),
        ('worker_update = "avg"', 'worker_update must be "sum" or "mean"'),
    ],
)
def test_bad_worker_keys_are_refused(text, msg):
    with pytest.raises(ValueError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        sweep.parse(SWEEP.replace("workers = 2", text))


_alone = jax.jit(trial.step_batch)  # one compile for this test and the per-lane protocol's
_team = jax.jit(trial.step_batch, static_argnums=(3, 4))


@pytest.fixture(scope="module")
def stepped(sw, model):
    """(P, S, alone, team): S the teams run past their switch, so that learning happens (run_sweep's
    chunk program), with worker 3 stopped; one step of S alone (workers = 1) and in teams of 2
    summing their increments."""
    P = sweep.stacked(sw.params)
    S = batch.init_batch(model, P, sweep.lane_keys(sw), sweep.init_weights(sw))
    run, _ = batch.compiled_chunk(model, P, S, 40, workers=2, worker_update="sum", physics=sw.physics)
    S, _ = run(model, P, S)
    np.testing.assert_array_equal(S.learner.w_mu[0], S.learner.w_mu[1])  # a team: one learner
    S = S._replace(stopped=S.stopped.at[3].set(True))  # a stopped worker: contributes nothing
    # off the chunk's one-device lane mesh, as init_batch hands it over: the per-lane protocol
    # test's `_alone` then reuses this compiled step (a sharding is part of a program)
    S = jax.device_put(S, jax.devices()[0])
    return P, S, _alone(model, P, S)[0], _team(model, P, S, 2, "sum")[0]


@pytest.mark.parametrize("how", ["sum", "mean"])
def test_shared_update_is_the_workers_increments_combined(model, stepped, how):
    """Summing: step_batch's own team step; mean: trial.share_weights on the workers' own step
    (step_batch hands it worker_update: the two build different programs, checked on their
    jaxprs, which costs no compile)."""
    P, S, alone, team = stepped
    if how == "mean":
        team = jax.jit(trial.share_weights, static_argnums=(2, 3))(S, alone, 2, how)
        jaxpr = {
            u: str(jax.make_jaxpr(trial.step_batch, static_argnums=(3, 4))(model, P, S, 2, u)) for u in ("sum", "mean")
        }
        assert jaxpr["sum"] != jaxpr["mean"]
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


def _run(backend, sw, model, out, **kw):
    if backend == "native":
        return engine.run_native(sw, out, chunk_steps=40, progress=False, processes=2, **kw)
    return batch.run_sweep(sw, out, chunk_steps=40, progress=False, model=model, **kw)


@pytest.mark.parametrize("backend", ["mjx", "native"])
def test_team_sweep_end_to_end_and_report(sw, model, tmp_path, backend):
    r = _run(backend, sw, model, tmp_path, max_steps=80)
    assert not r.complete
    # while no worker has stopped, the workers of a team hold one policy; teams differ
    last = [np.load(tmp_path / "snapshots" / f"lane_{n:03d}" / "last.npz")["w_mu"] for n in range(4)]
    np.testing.assert_array_equal(last[0], last[1])
    np.testing.assert_array_equal(last[2], last[3])
    assert np.abs(last[0]).max() > 0 and not np.array_equal(last[0], last[2])
    r = _run(backend, sw, model, tmp_path)  # resume to the end
    assert r.complete
    if backend == "native":  # a resumed native run writes the uninterrupted run's bytes
        whole = _run(backend, sw, model, tmp_path / "whole")
        assert whole.complete and all(
            (tmp_path / f).read_bytes() == (tmp_path / "whole" / f).read_bytes()
            for f in ("trials.csv", "lanes.json", "eval.csv")
        )
    S = json.loads((tmp_path / "lanes.json").read_text())
    assert len(S) == 4
    run = rundata.load_run(tmp_path)
    res = rundata.lane_results(run)
    assert [x["lane"] for x in res] == [0, 2]  # one row per experiment (its first worker's lane)
    rows = rundata._read_csv(tmp_path / "trials.csv")
    for x in res:  # an experiment's trials are its two workers' trials
        assert x["trials"] == sum(1 for q in rows if q["lane"] in (x["lane"], x["lane"] + 1))
    merged = run["trials"][0]
    assert [q["trial"] for q in merged] == list(range(1, len(merged) + 1))
    assert [q["step"] for q in merged] == sorted(q["step"] for q in merged)
    text = table1.write_report(tmp_path).read_text()
    assert "team of 2 workers" in text
    # the engine's team protocol is the analysis's: success trial, one stop step, the stop rule
    ev = rundata._read_csv(tmp_path / "eval.csv")
    p = sw.params[0].trial
    succeeded = 0
    for x in res:
        team = [S[x["lane"]], S[x["lane"] + 1]]
        rows = run["trials"][x["lane"]]
        assert not any(w["diverged"] for w in team)
        assert team[0]["success_trial"] == team[1]["success_trial"] == x["success_trial"]
        assert team[0]["steps"] == team[1]["steps"]  # every worker stops at the team's step
        assert sum(w["trials"] for w in team) == len(rows)
        limit = min(
            x["success_trial"] + p.trials_after_success
            if x["success_trial"] is not None
            else p.max_trials_without_success,
            p.max_trials,
        )
        stop_step = rows[limit - 1]["step"]  # the step whose ends carry the team's count to limit
        assert team[0]["steps"] == stop_step and rows[-1]["step"] == stop_step
        succeeded += x["success_trial"] is not None
        for w in (x["lane"], x["lane"] + 1):  # the evaluation runs every worker's own trials
            for phase in ("reference", "final"):
                assert sum(1 for q in ev if q["lane"] == w and q["phase"] == phase) == sw.eval_trials
    assert succeeded  # the success branch of the stop rule was exercised


def _team_reference(events, teams, M, t, learn):
    """Plain-loop team protocol: per step, the team's running workers' ends in lane order (the
    analysis's order). events: per step a list of (lane, kind), kind "ok", "fall" or "diverge"
    (a fall that stops that worker alone). Yields per step the per-lane (streak, success_trial,
    stopped) as the engine should hold them; a team with learn = 0 is left out (None)."""
    st = [{"streak": 0, "success": -1, "n": 0} for _ in range(teams)]
    lanes = [(0, -1, False)] * (teams * M)
    for ev in events:
        kind = dict(ev)
        out = list(lanes)
        for g in range(teams):
            ids = range(g * M, (g + 1) * M)
            run = [i for i in ids if not lanes[i][2]]
            ends = [i for i in run if i in kind]
            T = st[g]
            for i in ends:
                T["n"] += 1
                T["streak"] = 0 if kind[i] != "ok" else T["streak"] + 1
                if T["success"] < 0 and T["streak"] >= t["success_trials"]:
                    T["success"] = T["n"]
            limit = T["success"] + t["trials_after_success"] if T["success"] >= 0 else t["max_trials_without_success"]
            stop = bool(ends) and T["n"] >= min(limit, t["max_trials"])
            for i in run:
                out[i] = (T["streak"], T["success"], stop or kind.get(i) == "diverge")
        lanes = out
        yield [None if not learn[i // M] else x for i, x in enumerate(lanes)]


def test_team_protocol_matches_a_plain_loop():
    """team_protocol on hand-made trial ends (3 teams of 3 workers; several ends per step, falls
    among them, a diverging first worker, a team that does not learn) against _team_reference."""
    M, teams, L = 3, 3, 9
    tp = dict(success_trials=3, trials_after_success=4, max_trials_without_success=30, max_trials=60)
    learn = [1.0, 1.0, 0.0]
    t = trial.TrialParams(
        **{k: np.full(L, v, np.int32) for k, v in tp.items()}, learn=np.repeat(np.asarray(learn, np.float32), M)
    )
    # hand-made first steps (team 0): ok, ok, fall at one step (lane order matters); a success in
    # the middle of a step; a stop at a step where one worker ends; then random steps, with team
    # 1's first worker diverging at step 5
    events = [
        [(0, "ok"), (1, "ok"), (2, "fall")],
        [(0, "ok")],
        [(0, "ok"), (1, "ok"), (2, "fall")],
        [(1, "ok"), (2, "ok")],
        [(1, "ok")],
    ]
    rng = random.Random(7)
    for k in range(5, 60):
        events.append(
            [
                (i, "diverge") if (i, k) == (3, 5) else (i, rng.choice(["ok", "ok", "fall"]))
                for i in range(L)
                if (i, k) == (3, 5) or rng.random() < 0.45
            ]
        )
    step = jax.jit(trial.team_protocol, static_argnums=5)
    none = trial.LaneState(*[None] * len(trial.LaneState._fields))
    i32 = lambda v: np.asarray(v, np.int32)  # noqa: E731
    S = none._replace(
        trial=i32([0] * L),
        streak=i32([0] * L),
        success_trial=i32([-1] * L),
        stopped=np.zeros(L, bool),
        diverged=np.zeros(L, bool),
    )
    stops = set()
    for k, (ev, want) in enumerate(zip(events, _team_reference(events, teams, M, tp, learn))):
        kind = dict(ev)
        run = ~S.stopped
        ended = np.array([i in kind for i in range(L)]) & run
        fell = np.array([kind.get(i, "ok") != "ok" for i in range(L)])
        div = np.array([kind.get(i) == "diverge" for i in range(L)]) & run
        # what advance gives a running lane (its own counters, here noise that must be replaced)
        noise = i32(rng.choices(range(-1, 9), k=L))
        new = S._replace(
            trial=S.trial + ended,
            diverged=S.diverged | div,
            streak=np.where(run, noise, S.streak),
            success_trial=np.where(run, noise[::-1], S.success_trial),
            stopped=S.stopped | (run & (noise > 5)) | div,
        )
        out = jax.tree.map(np.asarray, step(t, S, new, ended, fell, M))
        for i in range(L):
            if want[i] is None:  # no team: the lane's own values pass through
                assert (out.streak[i], out.success_trial[i], out.stopped[i]) == (
                    new.streak[i],
                    new.success_trial[i],
                    new.stopped[i],
                ), (k, i)
            else:
                assert (out.streak[i], out.success_trial[i], out.stopped[i]) == want[i], (k, i)
        stops |= {(i // M, k) for i in range(L) if out.stopped[i] and not S.stopped[i]}
        S = out._replace(trial=np.asarray(new.trial), diverged=np.asarray(new.diverged))
    assert (0, 4) in stops and S.success_trial[0] == 6  # team 0: success mid-step, stop at 6 + 4
    assert (1, 5) in stops and S.diverged[3] and not S.diverged[4:6].any()  # team 1's lead alone ...
    assert any(g == 1 and k > 5 for g, k in stops) and S.stopped[3:6].all()  # ... the team later


def test_one_worker_is_the_per_lane_protocol(sw, model):
    """workers = 1: step_batch keeps the paper's per-lane rule (streak, success trial, stop, each
    lane on its own trials, checked against the records), and team_protocol with teams of one
    worker gives exactly advance's bookkeeping. Lanes 1 and 3 explore with 10 x the noise: they
    fall (the streak resets) and stop without success; lanes 0 and 2 succeed."""
    P = sweep.stacked(sw.params)
    t = P.trial
    P = P._replace(  # same dtypes: the same program as `_alone`'s above
        trial=t._replace(
            success_trials=jnp.full_like(t.success_trials, 2),
            trials_after_success=jnp.full_like(t.trials_after_success, 1),
            max_trials_without_success=jnp.full_like(t.max_trials_without_success, 2),
            noise_scale=jnp.asarray([1, 10, 1, 10], t.noise_scale.dtype),
        )
    )
    L = P.trial.learn.shape[0]
    S = batch.init_batch(model, P, sweep.lane_keys(sw), sweep.init_weights(sw))
    team = jax.jit(trial.team_protocol, static_argnums=5)
    ref = [{"streak": 0, "success": -1, "n": 0, "stopped": False, "falls": 0} for _ in range(L)]
    fields = ("trial", "streak", "success_trial", "stopped")
    for k in range(300):
        new, rec = _alone(model, P, S)
        same = team(P.trial, S, new, rec.ended, rec.fell, 1)
        got = {f: np.asarray(getattr(new, f)) for f in fields}
        ended, fell = np.asarray(rec.ended), np.asarray(rec.fell)
        for f in fields[1:]:
            np.testing.assert_array_equal(getattr(same, f), got[f], err_msg=f"{f} at {k}")
        for n, R in enumerate(ref):
            if ended[n]:
                R["n"] += 1
                R["streak"] = 0 if fell[n] else R["streak"] + 1
                R["falls"] += int(fell[n])
                if R["success"] < 0 and R["streak"] >= 2:
                    R["success"] = R["n"]
                R["stopped"] = R["n"] >= (R["success"] + 1 if R["success"] >= 0 else 2)
            assert tuple(got[f][n] for f in fields) == (R["n"], R["streak"], R["success"], R["stopped"]), (k, n)
        S = new
        if bool(np.all(S.stopped)):
            break
    assert np.all(S.stopped)
    assert [R["success"] > 0 for R in ref] == [True, False, True, False]  # both stop branches
    assert ref[1]["falls"] and ref[3]["falls"]
    assert len({int(s) for s in S.step}) > 1  # the lanes stopped on their own, at different steps
