"""The physics timestep as a sweep option (robot.Physics, `[sweep] physics_dt`): validation, the
nominal 4 ms unchanged (values, sweep ids), an 8 ms step is 2 physics steps of 8 ms, and an 8 ms
sweep end to end (run directory records, trial lengths, evaluation and export use its physics).
One compiled 8 ms chunk program (3 lanes, 40 steps) for the module. Also the MJX implementation
option (`impl`, `[sweep] physics_impl`): its validation and unchanged ids, without warp."""

import json
from functools import partial
from pathlib import Path

import jax
import numpy as np
import pytest

from analysis import rundata
from conftest import MINI_SWEEP
from cpgjax import batch, checkpoint, cli, evaluate, numpy_controller, robot, sweep
from cpgjax.policy import read_policy_file

REPO = Path(__file__).resolve().parent.parent
CHUNK = 40
SWEEP = MINI_SWEEP.replace('name = "mini"\n', 'name = "mini8"\nphysics_dt = 0.008\n')
PHYS8 = robot.physics(0.008)


def test_physics_values_and_validation():
    assert robot.NOMINAL == robot.Physics() == robot.physics() == robot.physics(0.004)
    assert (robot.NOMINAL.n_substeps, robot.NOMINAL.cpg_substeps) == (robot.N_SUBSTEPS, robot.CPG_SUBSTEPS) == (4, 4)
    assert (robot.NOMINAL.physics_dt, robot.NOMINAL.cpg_dt) == (robot.PHYSICS_DT, robot.CPG_DT)
    assert (PHYS8.n_substeps, PHYS8.cpg_substeps) == (2, 8)
    assert (robot.physics(0.016).n_substeps, robot.physics(0.002).n_substeps) == (1, 8)
    assert robot.physics(0.008, 0.002).cpg_substeps == 4
    hash(PHYS8)  # a static jit argument
    for dt, needle in (
        (0.005, "must divide the 0.016 s learning step"),
        (0.032, "must divide the 0.016 s learning step"),
        (0.0, "positive number"),
        (-0.004, "positive number"),
        ("0.008", "positive number"),
        (float("nan"), "positive number"),
        (True, "positive number"),
    ):
        with pytest.raises(ValueError, match=needle):
            robot.physics(dt)
    with pytest.raises(ValueError, match="cpg_dt = 0.003 s must divide physics_dt = 0.008"):
        robot.physics(0.008, 0.003)
    with pytest.raises(ValueError, match="cpg_dt = 0.008 s must divide physics_dt = 0.004"):
        robot.physics(0.004, 0.008)


def test_sweep_physics_dt_key_and_unchanged_ids(tmp_path):
    # ids computed with the code before physics_dt existed: existing run directories still resume
    for name, sid in (
        ("demo", "069ebb003eed3ce7"),
        ("workers_lever", "222ad5e6993fe1d6"),
        ("proxy_online", "538021509f7bcab7"),
    ):
        sw = sweep.load(REPO / "sweeps" / f"{name}.toml")
        assert sw.physics == robot.NOMINAL
        res = sweep.resolved(sw)
        assert res["sweep_id"] == sid and res["physics_dt"] == 0.004
        assert sweep.physics_from_resolved(res) == robot.NOMINAL
        old = {k: v for k, v in res.items() if k != "physics_dt"}  # a sweep.json written before
        assert sweep.physics_from_resolved(old) == robot.NOMINAL
    demo = REPO / "sweeps" / "demo.toml"
    assert sweep.resolved(sweep.load(demo, {"sweep.physics_dt": 0.004}))["sweep_id"] == "069ebb003eed3ce7"
    sw8 = sweep.load(demo, {"sweep.physics_dt": 0.008})
    res8 = sweep.resolved(sw8)
    assert sw8.physics == PHYS8 and res8["physics_dt"] == 0.008
    assert res8["sweep_id"] != "069ebb003eed3ce7"
    assert sweep.physics_from_resolved(json.loads(json.dumps(res8))) == PHYS8
    f = tmp_path / "bad.toml"
    f.write_text(SWEEP.replace("physics_dt = 0.008", "physics_dt = 0.005"))
    with pytest.raises(ValueError, match=r"bad\.toml: \[sweep\] physics_dt = 0\.005 s must divide the 0\.016 s"):
        sweep.load(f)
    with pytest.raises(ValueError, match=r"\[sweep\] physics_dt must be a positive number of seconds, got 'x'"):
        sweep.load(demo, {"sweep.physics_dt": "x"})


def test_physics_impl_validation_and_unchanged_ids(monkeypatch):
    # MJX's implementation (robot.Physics.impl, [sweep] physics_impl): "jax" is the default and
    # leaves every id as it was; checks that need no warp (tests/test_warp_pipeline.py runs it)
    assert robot.NOMINAL.impl == robot.Physics().impl == robot.physics().impl == "jax"
    assert robot.physics(impl="jax") == robot.NOMINAL and robot.physics(0.008, impl="jax") == PHYS8
    for bad in ("bogus", "JAX", None, 1):
        with pytest.raises(ValueError, match=r"physics_impl must be one of \['jax', 'warp'\]"):
            robot.physics(impl=bad)
    import mujoco.mjx.warp as mjxw

    with monkeypatch.context() as mp:  # what a machine without warp-lang (CI) answers
        mp.setattr(mjxw, "WARP_INSTALLED", False)
        with pytest.raises(
            ValueError, match=r"physics_impl 'warp' cannot run here: .*pip install 'mujoco-mjx\[warp\]'"
        ):
            robot.physics(impl="warp")
    with monkeypatch.context() as mp:
        mp.setattr(mjxw, "WARP_INSTALLED", True)
        mp.setattr(mjxw, "mujoco_warp", None)
        with pytest.raises(ValueError, match="mujoco.mjx's Warp glue .* does not"):
            robot.physics(impl="warp")
    demo = REPO / "sweeps" / "demo.toml"
    res = sweep.resolved(sweep.load(demo, {"sweep.physics_impl": "jax"}))
    assert res["sweep_id"] == "069ebb003eed3ce7" and "physics_impl" not in res
    assert sweep.physics_from_resolved(res, with_impl=True) == robot.NOMINAL
    # a Warp sweep (built here without warp's import check) records and hashes its impl; its
    # evaluation and export replay on JAX, only its checkpoints need Warp
    sw = sweep.load(demo)
    resw = sweep.resolved(sw._replace(physics=robot.Physics(impl="warp")))
    assert resw["physics_impl"] == "warp" and resw["sweep_id"] != "069ebb003eed3ce7"
    assert sweep.physics_from_resolved(resw) == robot.NOMINAL
    with monkeypatch.context() as mp:
        mp.setattr(mjxw, "WARP_INSTALLED", False)
        with pytest.raises(ValueError, match="warp-lang package is not importable"):
            sweep.physics_from_resolved(resw, with_impl=True)
        with pytest.raises(ValueError, match=r"demo\.toml: \[sweep\] physics_impl 'warp' cannot run here"):
            sweep.load(demo, {"sweep.physics_impl": "warp"})
    with pytest.raises(ValueError, match=r"demo\.toml: \[sweep\] physics_impl must be one of"):
        sweep.load(demo, {"sweep.physics_impl": "cuda"})
    assert robot.lane_data(robot.load_model()[0], robot.NOMINAL, 3) is None  # JAX allocates its own


@pytest.fixture(scope="module")
def models():
    return {ph: robot.load_model(physics=ph) for ph in (robot.NOMINAL, PHYS8)}


def test_load_model_and_sweep_model_set_the_timestep(models):
    for ph, (mj, mx) in models.items():
        assert mj.opt.timestep == ph.physics_dt and float(mx.opt.timestep) == pytest.approx(ph.physics_dt, abs=1e-9)
    demo = REPO / "sweeps" / "demo.toml"
    for over, dt in (
        ({}, 0.004),
        ({"sweep.physics_dt": 0.008}, 0.008),
        ({"sweep.physics_dt": 0.008, "proxy.torque_limit": 4.8}, 0.008),
    ):
        sw = sweep.load(demo, over)
        mx, info = batch.sweep_model(sw)
        assert float(mx.opt.timestep) == pytest.approx(dt, abs=1e-9) and info["physics_dt"] == dt
        assert (info["proxy"] is not None) == ("proxy.torque_limit" in over)


def _one_step(physics=None):
    """f(model): reset + one robot.step with a5 = 0.2; physics None: step's default."""
    p = robot.env_params()

    def run(m):
        st = robot.reset(m, p, jax.random.PRNGKey(0))
        return robot.step(m, p, st, 0.2) if physics is None else robot.step(m, p, st, 0.2, physics)

    return run


def test_nominal_step_is_the_default_and_an_8ms_step_is_two_physics_steps(models):
    nominal = models[robot.NOMINAL][1]
    # the default is the 4 ms physics: the same program (compared as jaxprs, which costs no compile)
    ja, jb = (str(jax.make_jaxpr(_one_step(ph))(nominal)) for ph in (None, robot.Physics(0.004, 0.001)))
    assert ja == jb
    assert ja != str(jax.make_jaxpr(_one_step(PHYS8))(nominal))
    a = jax.jit(_one_step())(nominal)
    assert float(a.data.time) == pytest.approx(0.016, abs=1e-7) and float(a.t) == pytest.approx(0.016, abs=1e-7)
    # 2 physics steps of 8 ms: data.time (MJX's own clock, opt.timestep per mjx.step) and the env's t
    e = jax.jit(_one_step(PHYS8))(models[PHYS8][1])
    assert float(e.data.time) == pytest.approx(0.016, abs=1e-7) and float(e.t) == pytest.approx(0.016, abs=1e-7)
    assert bool(e.fell) is False and np.all(np.isfinite(np.asarray(e.data.qpos)))
    # the same 16 ms with 8 ms steps is close to, not equal to, the 4 ms one
    assert not np.array_equal(np.asarray(e.data.qpos), np.asarray(a.data.qpos))
    np.testing.assert_allclose(np.asarray(e.data.qpos), np.asarray(a.data.qpos), atol=2e-3)


@pytest.fixture(scope="module")
def run8(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweep") / "mini8.toml"
    p.write_text(SWEEP)
    sw = sweep.load(p)
    out = tmp_path_factory.mktemp("run8")
    r = batch.run_sweep(sw, out, chunk_steps=CHUNK, checkpoint_every=3, progress=False)
    return sw, out, r


def test_an_8ms_sweep_runs_end_to_end(run8):
    sw, out, r = run8
    assert r.complete and r.trials > 0
    assert json.loads((out / "sweep.json").read_text())["physics_dt"] == 0.008
    assert json.loads((out / "run.json").read_text())[-1]["physics_dt"] == 0.008
    rows = rundata._read_csv(out / "trials.csv")
    lanes = json.loads((out / "lanes.json").read_text())
    assert len(rows) == sum(ln["trials"] for ln in lanes) == r.trials
    walk = [x for x in rows if not x["fell"]]
    assert walk, "no trial ran its full walk_time"
    for x in walk:  # trial.walk_time of 16 ms steps, whatever the physics step
        assert x["length"] == pytest.approx(1.2, abs=1e-4)
    for x in rows:
        assert x["switch_time"] / robot.LEARN_DT == pytest.approx(round(x["switch_time"] / robot.LEARN_DT), abs=1e-3)
    assert (out / "eval.csv").exists()
    # the lanes really stepped 2 x 8 ms per learning step: MJX's clock (opt.timestep per mjx.step)
    # agrees with the environment's time since reset (n_substeps x physics_dt per step)
    P = sweep.stacked(sw.params)
    template = jax.eval_shape(partial(batch.init_batch, n_delay=0), batch.sweep_model(sw)[0], P, sweep.lane_keys(sw))
    first = min(int(d.name) for d in (out / "checkpoints").iterdir() if d.name.isdigit())
    S, _, _ = checkpoint.restore(out / "checkpoints", template, first)  # mid-run: lanes mid-trial
    t, clock = np.asarray(S.env.t), np.asarray(S.env.data.time)
    assert np.any(t > 0.1)
    np.testing.assert_allclose(clock, t, atol=1e-4)


def test_a_model_of_another_timestep_is_refused(run8, models, tmp_path):
    sw, _, _ = run8
    with pytest.raises(ValueError, match=r"timestep 0\.004 s is not the sweep's physics_dt 0\.008 s"):
        batch.run_sweep(sw, tmp_path / "x", progress=False, model=models[robot.NOMINAL][1])
    assert not (tmp_path / "x").exists()  # refused before anything is written


def test_evaluation_and_export_use_the_runs_physics(run8, models, tmp_path):
    _, out, _ = run8
    pol = evaluate.policies_from_run(out, 1)[0]
    assert pol.physics == PHYS8 and evaluate.physics_of([pol, pol]) == PHYS8
    with pytest.raises(ValueError, match="share their physics timestep"):
        evaluate.physics_of([pol, evaluate.reference_policy(2.0)])
    net, lanes = evaluate.make_lanes([pol])
    with pytest.raises(ValueError, match=r"timestep 0\.004 s is not the policies' physics_dt 0\.008 s"):
        evaluate.simulate(models[robot.NOMINAL][1], net, lanes, 0.1, physics=pol.physics)
    f = tmp_path / "p8.npz"
    assert cli.main(["export", str(out), "--lane", "1", "--latest", "--out", str(f)]) == 0
    pf = read_policy_file(f)
    c = pf.metadata["controller"]
    assert (c["physics_dt"], c["n_substeps"], c["cpg_dt"], c["cpg_substeps"]) == (0.008, 2, 0.001, 8)
    assert pf.metadata["model"]["opt"]["timestep"] == 0.008
    assert evaluate.policy_from_file(f).physics == PHYS8
    env = numpy_controller.NativeEnv(pf)  # native replay at the policy's 8 ms
    assert env.model.opt.timestep == 0.008
    env.reset()
    s = env.step(0.0)
    assert env.data.time == pytest.approx(0.016, abs=1e-12) and s.t == pytest.approx(0.016, abs=1e-12)
