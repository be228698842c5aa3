"""The batch engine on the real MJX robot: a short sweep end to end, kill-and-resume equals an
uninterrupted run bit for bit, a NaN lane leaves the others untouched, run-directory guards,
checkpoint errors. 3 lanes, ~2 s trials, one compiled chunk program (40 steps) for the module."""

import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from analysis import rundata
from conftest import MINI_SWEEP
from cpgjax import batch, checkpoint, cli, oscillator, robot, sweep, trial

CHUNK = 40
SWEEP = MINI_SWEEP


@pytest.fixture(scope="module")
def model():
    return robot.load_model()[1]


@pytest.fixture(scope="module")
def sw(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweep") / "mini.toml"
    p.write_text(SWEEP)
    return sweep.load(p)


@pytest.fixture(scope="module")
def full(sw, model, tmp_path_factory):
    """The uninterrupted run, to completion (with evaluation)."""
    out = tmp_path_factory.mktemp("full")
    r = batch.run_sweep(sw, out, chunk_steps=CHUNK, checkpoint_every=3, progress=False, model=model)
    return out, r


def _rows(out):
    return (Path(out) / "trials.csv").read_text().splitlines()


def test_short_sweep_end_to_end(sw, full):
    out, r = full
    assert r.complete and r.resumed_from is None
    lanes = json.loads((out / "lanes.json").read_text())
    rows = rundata._read_csv(out / "trials.csv")
    assert len(rows) == sum(ln["trials"] for ln in lanes) == r.trials
    for ln in lanes:
        mine = [x for x in rows if x["lane"] == ln["lane"]]
        assert [x["trial"] for x in mine] == list(range(1, ln["trials"] + 1))
        assert ln["stopped"]
        # stop rule: 1 trial after success, or 4 trials without one
        if ln["success_trial"] is not None:
            assert ln["trials"] == ln["success_trial"] + 1
            fell = [x["fell"] for x in mine[: ln["success_trial"]]]
            assert fell[-2:] == [0, 0] and (len(fell) == 2 or fell[-3] == 1)
        else:
            assert ln["trials"] == 4
        assert ln["falls"] == sum(x["fell"] for x in mine)
        assert ln["steps"] == mine[-1]["step"]  # a stopped lane's clock froze at its last trial
        for x in mine:  # a trial ends by a fall or after exactly walk_time of post-switch walking
            assert x["fell"] or abs(x["length"] - 1.2) < 1e-6
            assert 0.4 + 0.2 - 1e-6 <= x["switch_time"] <= 0.4 + 0.5 + 1e-6
        snaps = sorted((out / "snapshots" / f"lane_{ln['lane']:03d}").glob("trial_*.npz"))
        assert [s.name for s in snaps] == [f"trial_{t:06d}.npz" for t in range(2, ln["trials"] + 1, 2)]
        with np.load(out / "snapshots" / f"lane_{ln['lane']:03d}" / "final.npz") as z:
            assert int(z["trial"]) == ln["trials"] and z["mu_grid"].shape == (batch.GRID_N,) * 2
            np.testing.assert_allclose(z["mu_grid"][0, 0], z["w_mu"][0], atol=0.05)  # a corner
    # the evaluation ran both phases for every lane, with the start-up controller walking forward
    ev = rundata._read_csv(out / "eval.csv")
    assert sorted((x["phase"], x["lane"]) for x in ev) == sorted(
        (ph, i) for ph in ("reference", "final") for i in range(3)
    )
    assert all(x["speed"] > 0.01 for x in ev if x["phase"] == "reference")
    # the command line on a complete directory: resumes, finds nothing to do, changes nothing
    before = _rows(out)
    assert cli.main(["sweep", str(out / "sweep.toml"), "--out", str(out), "--quiet"]) == 0
    assert _rows(out) == before and len(json.loads((out / "run.json").read_text())) == 2
    # the report reads only the run directory
    assert cli.main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert re.search(r"all 3 lanes stopped: \d+ s", text) and "Protocol time: every lane" in text
    assert "| 1 | 3 | 2 |" in text and "| **Sum (average)** | 27 | 3 |" in text
    # beside the table: final policy walks k/3 lanes, their mean speed, milestones reached
    assert re.search(r"\| \*\*Sum \(average\)\*\* \| 27 \| 3 \|.* \| [0-3]/3 \| -?\d\.\d{3} \| [0-3]/3", text)
    for f in ("fig9.png", "fig9_lanes.png", "fig10.png"):
        assert (out / f).stat().st_size > 1000


def test_the_report_says_whether_a_run_repeats(full, tmp_path):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(full[0], out)
    assert cli.main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "| yes |" in text and "Not bit-repeatable" not in text  # a CPU run
    runs = json.loads((out / "run.json").read_text())
    why = batch.not_repeatable("gpu", "warp", "")
    runs[-1].update(bit_repeatable=False, not_repeatable_because=why)
    (out / "run.json").write_text(json.dumps(runs))
    assert cli.main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "| no |" in text and f"Not bit-repeatable ({why})" in text


def test_kill_and_resume_equals_uninterrupted(sw, model, full, tmp_path):
    out_full, _ = full
    out = tmp_path / "resumed"
    r1 = batch.run_sweep(
        sw, out, chunk_steps=CHUNK, max_steps=5 * CHUNK, checkpoint_every=2, progress=False, model=model, finish=True
    )
    assert not r1.complete and r1.steps == 5 * CHUNK
    # finish: the evaluation ran at the cap, on every lane's current policy, though lanes run on
    ev = rundata._read_csv(out / "eval.csv")
    assert {(r["phase"], r["lane"]) for r in ev} == {(ph, n) for ph in ("reference", "final") for n in range(3)}
    assert not all(ln["stopped"] for ln in json.loads((out / "lanes.json").read_text()))
    assert json.loads((out / "run.json").read_text())[-1]["evaluated_at_cap"] is True
    # "kill" after chunk 5 was logged but before its checkpoint: drop the newest checkpoint (step
    # 200) so the latest is step 160, and leave a half-written row as a crash mid-append would
    ck = out / "checkpoints"
    assert checkpoint.latest_step(ck) == 5 * CHUNK
    import shutil

    shutil.rmtree(ck / str(5 * CHUNK))
    assert checkpoint.latest_step(ck) == 4 * CHUNK
    with open(out / "trials.csv", "a") as f:
        f.write("2,99,12")
    r2 = batch.run_sweep(sw, out, chunk_steps=CHUNK, checkpoint_every=2, progress=False, model=model)
    assert r2.complete and r2.resumed_from == 4 * CHUNK
    assert _rows(out) == _rows(out_full)  # and the evaluation at the cap was replaced:
    assert (out / "eval.csv").read_text() == (out_full / "eval.csv").read_text()
    for f in sorted((out_full / "snapshots").rglob("*.npz")):
        with np.load(f) as a, np.load(out / f.relative_to(out_full)) as b:
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f.name}:{k}")
    # the final batch states are equal bit for bit
    template = jax.eval_shape(batch.init_batch, model, sweep.stacked(sw.params), sweep.lane_keys(sw))
    sa, _, _ = checkpoint.restore(out_full / "checkpoints", template)
    sb, _, _ = checkpoint.restore(out / "checkpoints", template)
    for a, b in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)):
        np.testing.assert_array_equal(a, b)
    # progress.csv: one row per chunk of each invocation, its clock and counters
    prog = rundata._read_csv(out / "progress.csv")
    runs = json.loads((out / "run.json").read_text())
    assert all(r["bit_repeatable"] and r["not_repeatable_because"] is None for r in runs)  # the CPU
    assert all(r["solver_loop"] == robot.Physics().solver_loop == "fixed" for r in runs)
    assert [r["invocation"] for r in prog] == [0] * 5 + [1] * (len(prog) - 5)
    for inv, run in enumerate(runs):
        mine = [r for r in prog if r["invocation"] == inv]
        assert len(mine) == run["chunks_run"] and mine[-1]["step"] == run["steps_to"]
        assert all(0 < a["wall_s"] <= b["wall_s"] <= run["wall_s"] for a, b in zip(mine, mine[1:]))
    lanes = json.loads((out / "lanes.json").read_text())
    assert prog[-1]["running"] == 0 and prog[-1]["trials"] == sum(ln["trials"] for ln in lanes)
    assert (
        prog[-1]["succeeded"] == prog[-1]["succeeded_stopped"] == sum(ln["success_trial"] is not None for ln in lanes)
    )


def test_trial_speed_is_the_rewards_velocity(sw, model):
    """The logged speed is eq 29's v_x: the pelvis velocity, or for a turning lane (v_x_source 1)
    the stance leg's velocity relative to the pelvis (on a circle the pelvis x velocity averages
    to about 0)."""
    P = sweep.stacked(sw.params)
    S = batch.init_batch(model, P, sweep.lane_keys(sw))
    S, _ = batch.compiled_chunk(model, P, S, CHUNK, physics=sw.physics)[0](model, P, S)  # run_sweep's
    S = S._replace(switch_step=S.trial_step, speed_sum=jnp.zeros_like(S.speed_sum))  # next: 1st post-switch step
    adv = jax.jit(jax.vmap(trial.advance, in_axes=(None, 0, 0)))
    for src in (0.0, 1.0):
        Pq = P._replace(reward=P.reward._replace(v_x_source=jnp.full_like(P.reward.v_x_source, src)))
        new, rec, _ = adv(model, Pq, S)
        v = np.asarray(new.env.v_x_stance if src else new.env.v_x)
        np.testing.assert_allclose(np.asarray(rec.speed), v, rtol=1e-6)
    assert np.abs(np.asarray(new.env.v_x_stance) - np.asarray(new.env.v_x)).max() > 1e-3


def test_an_ended_trial_restarts_from_robot_reset(sw, model):
    """A lane whose trial ends on a step starts the next one from robot.reset with that step's
    reset key (the chunk's standing start, its CPG perturbed), and only that lane's env changes."""
    P = sweep.stacked(sw.params)
    rp = P.env.robot
    P = P._replace(env=P.env._replace(robot=rp._replace(reset_noise=jnp.full_like(rp.reset_noise, 0.05))))
    S = batch.init_batch(model, P, sweep.lane_keys(sw))
    S, _ = batch.compiled_chunk(model, P, S, CHUNK, physics=sw.physics)[0](model, P, S)  # run_sweep's
    walk = np.round(np.asarray(P.trial.walk_time) / np.asarray(P.learner.dt)).astype(np.int32)
    S = S._replace(trial_step=S.trial_step.at[0].set(S.switch_step[0] + walk[0] - 1))  # lane 0 times out now
    new, rec = jax.jit(trial.step_batch)(model, P, S)  # its standing start computed in the step
    adv, _, _ = jax.jit(jax.vmap(trial.advance, in_axes=(None, 0, 0)))(model, P, S)
    assert np.asarray(rec.ended).tolist() == [True, False, False]
    p0 = jax.tree.map(lambda x: x[0], P)
    k_reset = trial._step_keys(S.key[0], S.step[0])[1]
    want = jax.jit(robot.reset)(model, p0.env, k_reset)
    for got, w in zip(jax.tree.leaves(jax.tree.map(lambda x: x[0], new.env)), jax.tree.leaves(want)):
        w = np.asarray(w)  # float32 rounding of the solver, relative to the leaf's scale (two compiles)
        scale = float(np.abs(w).max()) if w.size and np.issubdtype(w.dtype, np.floating) else 0.0
        np.testing.assert_allclose(np.asarray(got), w, rtol=1e-5, atol=1e-6 * max(1.0, scale))
    assert float(np.abs(np.asarray(new.env.cpg.z[0]) - np.asarray(oscillator.init_state().z)).max()) > 0
    for got, a in zip(jax.tree.leaves(new.env), jax.tree.leaves(adv.env)):  # lanes 1, 2: advance's env
        np.testing.assert_array_equal(np.asarray(got)[1:], np.asarray(a)[1:])


def test_nan_lane_is_a_counted_fall_and_leaves_other_lanes_alone(sw, model):
    P, keys = sweep.stacked(sw.params), sweep.lane_keys(sw)
    S0 = batch.init_batch(model, P, keys)
    qvel = S0.env.data.qvel.at[2, 0].set(jnp.nan)
    S_bad = S0._replace(env=S0.env._replace(data=S0.env.data.replace(qvel=qvel)))
    run, _ = batch.compiled_chunk(model, P, S0, CHUNK, physics=sw.physics)
    a, ra = run(model, P, S0)
    b, rb = run(model, P, S_bad)
    for _ in range(3):
        a, _ = run(model, P, a)
        b, _ = run(model, P, b)
    # lanes 0 and 1 are bit-identical with and without the broken lane
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x)[:2], np.asarray(y)[:2])
    # lane 2 ended its first trial at step 1 as a NaN fall, counted, and went on from a clean reset
    rows = batch.record_rows(rb)
    first = [r for r in rows if r[0] == 2][0]
    assert first[1:3] == (1, 1) and first[6] and first[7]  # trial 1, step 1, fell, nan
    assert int(b.n_nan[2]) == 1 and int(b.n_falls[2]) >= 1 and int(b.trial[2]) >= 2
    assert int(a.n_nan[2]) == 0
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(b.env) if jnp.issubdtype(x.dtype, jnp.floating))


def test_a_diverged_learner_stops_its_lane_and_leaves_other_lanes_alone(sw, model):
    P, keys = sweep.stacked(sw.params), sweep.lane_keys(sw)
    S0 = batch.init_batch(model, P, keys)
    # lane 2's learner already holds a non-finite weight: its first learning update must be refused
    w_mu = S0.learner.w_mu.at[2, 0].set(jnp.inf)
    S_bad = S0._replace(learner=S0.learner._replace(w_mu=w_mu))
    run, _ = batch.compiled_chunk(model, P, S0, CHUNK, physics=sw.physics)
    a, b = S0, S_bad
    recs = []
    for _ in range(4):
        a, _ = run(model, P, a)
        b, rb = run(model, P, b)
        recs += batch.record_rows(rb)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x)[:2], np.asarray(y)[:2])
    assert bool(b.diverged[2]) and bool(b.stopped[2]) and not bool(a.diverged[2])
    rows2 = [r for r in recs if r[0] == 2]
    assert rows2 and rows2[-1][6] and rows2[-1][7]  # the lane's last trial: a fall flagged NaN
    assert int(b.trial[2]) == len(rows2) and int(b.n_nan[2]) == 1
    finite = [np.asarray(x)[2] for x in (b.learner.w_c, b.learner.w_sigma)]
    assert all(np.all(np.isfinite(x)) for x in finite)  # the diverged update was discarded
    assert [d["diverged"] for d in batch.lane_summary(b)] == [False, False, True]


def test_a_directory_of_another_sweep_is_refused(sw, full, model):
    out, _ = full
    other = sweep.parse(SWEEP.replace('name = "mini"', 'name = "other"'), "other.toml")
    with pytest.raises(ValueError, match="holds a different sweep"):
        batch.run_sweep(other, out, chunk_steps=CHUNK, progress=False, model=model)


def test_checkpoint_missing_or_corrupt_is_a_clear_error(tmp_path):
    tree = {"a": np.arange(4.0, dtype=np.float32), "b": (np.zeros((0,), np.int32), np.int32(3))}
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint found"):
        checkpoint.restore(tmp_path / "none", tree)
    for s in (1, 2, 3, 4):
        checkpoint.save(tmp_path / "ck", s, tree, {"s": s}, keep=2)
    assert sorted(int(p.name) for p in (tmp_path / "ck").iterdir() if p.name.isdigit()) == [3, 4]
    got, meta, step = checkpoint.restore(tmp_path / "ck", tree)
    assert step == 4 and meta == {"s": 4}
    np.testing.assert_array_equal(got["a"], tree["a"])
    assert got["b"][0].shape == (0,) and int(got["b"][1]) == 3
    with pytest.raises(checkpoint.CheckpointError, match=r"array 0 is float32\[4\], expected float64\[4\]"):
        checkpoint.restore(tmp_path / "ck", {"a": np.zeros(4, np.float64), "b": tree["b"]})
    for f in (tmp_path / "ck" / "4").rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"\0garbage")
    with pytest.raises(checkpoint.CheckpointError, match="checkpoint 4 is unreadable or corrupt"):
        checkpoint.restore(tmp_path / "ck", tree)


def test_a_snapshot_slot_is_written_only_where_taken():
    buf = jnp.arange(12.0).reshape(4, 3)
    put = jax.jit(jax.vmap(trial._put_slot))
    out = put(jnp.stack([buf, buf]), jnp.full((2, 3), -1.0), jnp.array([2, 1]), jnp.array([True, False]))
    assert np.array_equal(out[0], buf.at[2].set(-1.0)) and np.array_equal(out[1], buf)


@pytest.mark.parametrize(
    "backend,impl,flags,repeats",
    [
        ("cpu", "jax", "", True),
        ("cpu", "warp", "", True),
        ("gpu", "jax", "--xla_gpu_triton_gemm_any=true", False),
        ("gpu", "jax", "--xla_gpu_triton_gemm_any=true --xla_gpu_deterministic_ops=true", True),
        ("gpu", "jax", "--xla_gpu_deterministic_ops=false", False),
        ("gpu", "warp", "--xla_gpu_deterministic_ops=true", False),
        ("tpu", "jax", "", False),
        ("cuda", "jax", "--xla_gpu_deterministic_ops=true", True),
        ("cuda", "jax", "", False),
        ("gpu", "jax", "--xla_gpu_deterministic_ops", True),
        ("gpu", "jax", "--xla_gpu_deterministic_ops=true --xla_gpu_deterministic_ops=false", False),
        ("gpu", "jax", "--xla_gpu_deterministic_ops_other=true", False),
    ],
)
def test_which_runs_repeat_bit_for_bit(backend, impl, flags, repeats):
    why = batch.not_repeatable(backend, impl, flags)
    assert (why is None) == repeats
    if backend == "gpu" and impl == "jax" and not repeats:
        assert batch.DETERMINISTIC_OPS in why  # the fix is named
