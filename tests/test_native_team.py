"""Teams of workers sharing one learner on the native backend (cpgjax/native/team.py): the team's
bookkeeping held to trial.team_counters, the shared step re-derived from each worker's own step,
a team of one is the lane, and a diverging worker stops alone. The team sweep end to end on both
engines is tests/test_workers.py's."""

import random

import jax
import numpy as np
import pytest

from cpgjax import export, trial
from cpgjax.native import kernel as kn, team as nt
from cpgjax.native.lane import CTR_DIVERGED, CTR_STREAK, CTR_SUCCESS, CTR_SWITCH, CTR_TRIAL, CTR_TRIAL_STEP, Lane
from test_native_kernel import lane_params

# trials of about 1 s (the switch 0-0.3 s after a 0.4 s settle and ramp, 0.3 s of walking), the
# noise of tests/test_workers.py so that some fall
SHORT = dict(
    switch_min=0.0,
    switch_max=0.3,
    walk_time=0.3,
    noise_scale=8.0,
    success_trials=3,
    trials_after_success=2,
    max_trials_without_success=8,
    snapshot_every=2,
)


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    return export.policy_from_lane_params(
        tmp_path_factory.mktemp("team") / "p.npz", lane_params(SHORT, settle_time=0.1, ramp_time=0.3)
    )


def test_worker_updates_are_the_jax_engines():
    assert nt.WORKER_UPDATES == trial.WORKER_UPDATES


def test_team_counters_follow_jax():
    rng = random.Random(3)
    T, M = 200, 4
    ended = np.array([[rng.random() < 0.5 for _ in range(M)] for _ in range(T)])
    fell = np.array([[rng.random() < 0.3 for _ in range(M)] for _ in range(T)])
    streak = np.array([rng.randrange(0, 6) for _ in range(T)], np.int32)
    success = np.array([rng.choice([-1, -1, 5, 12]) for _ in range(T)], np.int32)
    n = np.array([rng.randrange(12, 30) for _ in range(T)], np.int32)
    need = np.array([rng.randrange(1, 7) for _ in range(T)], np.int32)
    want = jax.tree.map(np.asarray, jax.jit(trial.team_counters)(ended, fell, streak, success, n, need))
    for t in range(T):
        got = nt.team_counters(ended[t], fell[t], int(streak[t]), int(success[t]), int(n[t]), int(need[t]))
        assert got == (want[0][t], want[1][t], want[2][t]), t


def _team(policy, seeds, how="sum"):
    return nt.Team([Lane(policy, seed=s, lane=k) for k, s in enumerate(seeds)], how)


@pytest.mark.parametrize("how", ["sum", "mean"])
def test_the_shared_step_is_the_workers_own_steps_combined(policy, how):
    """From a team's state, one team step against each worker's own step from the same state: every
    worker's physics, traces and counters are its own step's; its weights are its weights before
    the step plus the combined increments (the sum, or the sum / M)."""
    seeds = (1, 2, 3)
    tm = _team(policy, seeds, how)
    while any(ln.ctr[CTR_TRIAL_STEP] <= ln.ctr[CTR_SWITCH] for ln in tm.lanes):  # every worker learns
        tm.run(1)
    before = [ln.get_state() for ln in tm.lanes]
    assert all(np.array_equal(before[0]["lw"][kn.L_W_MU], b["lw"][kn.L_W_MU]) for b in before)
    tm.run(1)
    solo = []
    for s, b in zip(seeds, before):
        ln = Lane(policy, seed=s)
        ln.set_state(b)
        ln.step([], [])
        solo.append(ln)
    M = len(seeds) if how == "mean" else 1  # "mean": the sum / M, as trial.share_weights takes it
    for row, w in ((kn.L_W_C, None), (kn.L_W_MU, None), (None, kn.S_W_SIGMA)):
        get = (lambda x, r=row: x["lw"][r]) if row is not None else (lambda x, i=w: x["st"][i])
        d = sum(get(ln.get_state()) - get(b) for ln, b in zip(solo, before))
        assert np.any(d != 0)
        for ln, b in zip(tm.lanes, before):
            assert np.array_equal(get(ln.get_state()), get(b) + d / M)
    for ln, own in zip(tm.lanes, solo):
        a, b = ln.get_state(), own.get_state()
        assert np.array_equal(a["physics"], b["physics"]) and a["rng"] == b["rng"]
        assert np.array_equal(np.delete(a["st"], kn.S_W_SIGMA), np.delete(b["st"], kn.S_W_SIGMA))
        for r in (kn.L_E_C, kn.L_E_MU, kn.L_B, kn.L_B_PREV):
            assert np.array_equal(a["lw"][r], b["lw"][r])


def test_a_team_of_one_is_the_lane(policy):
    a, b = Lane(policy, seed=5), _team(policy, (5,))
    ra, (rb,) = a.run(400), b.run(400)
    assert ra.records and ra.records == rb.records and ra.steps == rb.steps and ra.stopped == rb.stopped
    assert [s.trial for s in ra.snapshots] == [s.trial for s in rb.snapshots]
    sa, sb = a.get_state(), b.lanes[0].get_state()
    for k in ("physics", "st", "lw", "ctr"):
        assert np.array_equal(sa[k], sb[k]), k


def test_a_team_runs_to_its_stop_rule_as_one_experiment(policy):
    """Two workers to the team's stop: one stop step, the team's streak and success trial on both,
    the stop at success + trials_after_success team trials (or without success), snapshots of the
    shared weights."""
    tm = _team(policy, (7, 8))
    res = tm.run(5000)
    assert tm.stopped and res[0].steps == res[1].steps < 5000
    ends = sorted((r[2], r[0], r[6]) for x in res for r in x.records)  # (step, lane, fell): team order
    streak, success = 0, -1
    for n, (_, _, fell) in enumerate(ends, 1):
        streak = 0 if fell else streak + 1
        if success < 0 and streak >= SHORT["success_trials"]:
            success = n
    limit = success + SHORT["trials_after_success"] if success >= 0 else SHORT["max_trials_without_success"]
    before = sum(1 for e in ends if e[0] < ends[-1][0])
    assert before < limit <= len(ends)  # the stop step's ends carried the team's count to the limit
    for ln in tm.lanes:
        assert int(ln.ctr[CTR_STREAK]) == streak and int(ln.ctr[CTR_SUCCESS]) == success
    assert sum(int(ln.ctr[CTR_TRIAL]) for ln in tm.lanes) == len(ends)
    snaps = [s for x in res for s in x.snapshots]
    assert snaps and all(np.abs(s.w_mu).max() > 0 for s in snaps)
    w = tm.lanes[0].weights
    assert all(np.array_equal(x, y) for x, y in zip(w[:2], tm.lanes[1].weights[:2]))


def test_a_diverging_worker_stops_alone(policy):
    tm = _team(policy, (1, 2))
    a, b = tm.lanes
    tm.run(1)
    while a.ctr[CTR_TRIAL_STEP] < a.ctr[CTR_SWITCH]:  # up to worker 0's switch: its learner acts
        tm.run(1)
    n0 = sum(int(ln.ctr[CTR_TRIAL]) for ln in tm.lanes)
    tm.lanes[0].lw[kn.L_W_MU, :] = np.inf  # worker 0's v turns non-finite: its update is discarded
    (r0, r1) = tm.run(1)
    assert r0.stopped and int(a.ctr[CTR_DIVERGED]) == 1 and r0.records[-1][6] and r0.records[-1][7]
    assert not r1.stopped and not b.stopped
    assert sum(int(ln.ctr[CTR_TRIAL]) for ln in tm.lanes) == n0 + 1 + bool(r1.records)
    assert int(b.ctr[CTR_STREAK]) == (1 if r1.records and not r1.records[-1][6] else 0)
    frozen = a.get_state()
    r0, r1 = tm.run(30)
    assert r0.steps == 0 and r1.steps == 30
    assert all(np.array_equal(frozen[k], a.get_state()[k]) for k in ("physics", "st", "lw", "ctr"))
