"""Online learning on the hardware proxy from an initial policy (sec. 4.6): a sweep's init_policy,
its [proxy] section and the learner's input delay and noise (cpgjax/sweep.py, trial.py, batch.py).

Every compiled program here has 2 lanes and 1-step chunks, so the module compiles four: the
initialiser and the step for a batch without an input ring (D = 0) and with one (D = 1)."""

import hashlib
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import batch, checkpoint, export, learner, ngnet, proxy, reward, robot, startup
from cpgjax import sweep, trial
from cpgjax.evaluate import fit_roll_gain_weights
from conftest import SHORT_TRIALS

ROOT = Path(__file__).resolve().parent.parent
CHUNK = 1  # one learning step per chunk: the per-step test and the sweeps share one program


# sec. 4.6 shrunk: both experiments from an initial policy, on the default proxy, k_S = k_H = 10,
# h' = 0.275, a few trials each
ONLINE = (
    """
[sweep]
name = "online_tiny"
eval_trials = 1
init_policy = "policy.npz"
[proxy]
[defaults]
reward.k_S = 10.0
reward.k_H = 10.0
reward.h_prime = 0.275
trial.max_trials = 3
"""
    + SHORT_TRIALS
    + """
[[experiment]]
name = "straight"
[[experiment]]
name = "circle"
init_policy = "snapshot.npz"
env.mapper.R_desired = 0.3
env.mapper.lateral_correction = 0.0
reward.v_x_source = 1.0
"""
)

# the tests/test_batch.py protocol with 2 lanes and no new keys (the pre-existing program)
PLAIN = (
    """
[sweep]
name = "plain"
eval_trials = 1
[defaults]
trial.success_trials = 2
trial.trials_after_success = 1
trial.max_trials_without_success = 3
"""
    + SHORT_TRIALS
    + """
[[experiment]]
name = "kS1"
reward.k_S = 1.0
[[experiment]]
name = "kS10"
reward.k_S = 10.0
"""
)


def lane_params():
    return trial.LaneParams(
        env=robot.env_params(),
        learner=learner.kimura_params(rate_scale=0.1),
        reward=reward.reward_params(),
        startup=startup.startup_params(),
        trial=trial.trial_params(),
        net=ngnet.ngnet_grid(),
    )


def weights(seed: int):
    """Policy weights of the learned shape (mu = 2 x roll rate) with a random critic and ripple."""
    net = ngnet.ngnet_grid()
    rng = np.random.default_rng(seed)
    w_mu, _ = fit_roll_gain_weights(net, 2.0)
    K = w_mu.shape[0]
    return trial.PolicyWeights(
        w_mu=(w_mu + rng.normal(0, 0.01, K)).astype(np.float32),
        w_c=rng.normal(0, 0.1, K).astype(np.float32),
        w_sigma=np.float32(-1.0 - seed),
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A cpgjax-policy file (cpgjax export's writer) and an engine snapshot (batch's writer),
    with different weights, next to the tiny sweep files."""
    d = tmp_path_factory.mktemp("online")
    export.export_policy(d / "policy.npz", weights(1), lane_params(), {"test": "policy"})
    batch.SnapshotWriter(ngnet.ngnet_grid()).save(d / "snapshot.npz", 7, 150, *weights(2))
    (d / "online.toml").write_text(ONLINE)
    return d


@pytest.fixture(scope="module")
def online(files):
    return sweep.load(files / "online.toml")


@pytest.fixture(scope="module")
def nominal():
    return robot.load_model()


def _lane_rows(out: Path, name: str, lane: int) -> list[str]:
    return [
        r
        for r in (out / name).read_text().splitlines()[1:]
        if r.split(",")[1 if name == "eval.csv" else 0] == str(lane)
    ]


# ------------------------------------------------------------------ initial policy (parse only)
def test_init_policy_weights_reach_the_sweep_and_its_identity(files, online, monkeypatch):
    assert [ln.init.kind for ln in online.lanes] == ["cpgjax-policy", "snapshot"]
    for ln, seed in zip(online.lanes, (1, 2)):
        w = weights(seed)
        for k in ("w_mu", "w_c", "w_sigma"):
            np.testing.assert_array_equal(getattr(ln.init, k), getattr(w, k))
    res = sweep.resolved(online)
    assert sweep.lane_entries(res)[0]["init_policy"]["path"] == str((files / "policy.npz").resolve())
    assert sweep.lane_entries(res)[1]["init_policy"]["source"] == {"lane": 7, "trial": 150}
    assert res["proxy"] == proxy.proxy_params()._asdict()
    # the same weights in a re-written file (another created_utc): the same sweep
    d2 = files / "same"
    d2.mkdir()
    export.export_policy(d2 / "policy.npz", weights(1), lane_params(), {"test": "again"})
    shutil.copy(files / "snapshot.npz", d2 / "snapshot.npz")
    again = sweep.parse(ONLINE, str(d2 / "online.toml"))
    assert again.lanes[0].init.file_sha256 != online.lanes[0].init.file_sha256
    assert sweep.resolved(again)["sweep_id"] == res["sweep_id"]
    # one changed weight: another sweep, and its run directory refuses the old one
    d3 = files / "changed"
    d3.mkdir()
    w = weights(1)
    w_c = w.w_c.copy()
    w_c[0] += 1e-3
    export.export_policy(d3 / "policy.npz", w._replace(w_c=w_c), lane_params())
    shutil.copy(files / "snapshot.npz", d3 / "snapshot.npz")
    changed = sweep.parse(ONLINE, str(d3 / "online.toml"))
    assert sweep.resolved(changed)["sweep_id"] != res["sweep_id"]
    run_dir = files / "run_of_changed"
    run_dir.mkdir()
    (run_dir / "sweep.json").write_text(json.dumps(sweep.resolved(changed)))
    with pytest.raises(ValueError, match="holds a different sweep"):
        batch.run_sweep(online, run_dir, progress=False)
    # --set sweep.init_policy (relative to the current directory) replaces every lane's
    monkeypatch.chdir(files / "same")
    over = sweep.parse(
        ONLINE, str(files / "online.toml"), sweep.parse_overrides(['sweep.init_policy="../snapshot.npz"'])
    )
    assert [ln.init.weights_sha256 for ln in over.lanes] == [online.lanes[1].init.weights_sha256] * 2
    assert over.lanes[0].init.path == str((files / "snapshot.npz").resolve())
    monkeypatch.undo()
    # lanes without an init_policy start from learner.init's weights
    mixed = sweep.parse(
        ONLINE.replace('init_policy = "policy.npz"\n', "").replace(
            '[[experiment]]\nname = "straight"', '[[experiment]]\nname = "straight"\ntrial.w_sigma0 = 0.5'
        ),
        str(files / "online.toml"),
    )
    W = sweep.init_weights(mixed)
    np.testing.assert_array_equal(np.asarray(W.w_mu[0]), 0.0)
    np.testing.assert_array_equal(np.asarray(W.w_c[0]), 0.0)
    assert float(W.w_sigma[0]) == 0.5 and float(W.w_sigma[1]) == float(weights(2).w_sigma)


def test_proxy_online_file_is_sec_4_6():
    """sweeps/proxy_online.toml: k_S = k_H = 10, h' = 0.275, 20 s trials, 200 trials, straight and
    R = 0.3 m (Table 2's settings), the default proxy, each experiment from its shipped policy
    learned in simulation (sweeps/policies/tables_gpu_*.npz, exported from the GPU run)."""
    from cpgjax import export

    sw = sweep.load(ROOT / "sweeps" / "proxy_online.toml")
    assert sw.proxy == proxy.proxy_params() and sw.n_lanes == 10
    assert sorted({ln.group for ln in sw.lanes}) == ["circle_R0.3", "straight"]
    files = {"straight": "tables_gpu_kS10_lane448.npz", "circle_R0.3": "tables_gpu_R0.3_lane541.npz"}
    for ln, p in zip(sw.lanes, sw.params):
        assert (p.reward.k_S, p.reward.k_H, p.reward.h_prime) == (10.0, 10.0, 0.275)
        assert (p.trial.walk_time, p.trial.max_trials, p.learner.rate_scale) == (20.0, 200, 0.1)
        assert p.sensor == trial.SensorParams(1, 0.03) and float(p.env.robot.torque_limit) == 4.8
        turning = ln.group == "circle_R0.3"
        assert float(p.env.mapper.R_desired) == (0.3 if turning else np.inf)
        assert (p.reward.v_x_source, p.env.mapper.lateral_correction) == ((1.0, 0.0) if turning else (0.0, 1.0))
        path = ROOT / "sweeps" / "policies" / files[ln.group]
        assert ln.init.path == str(path)
        lp = export.load_policy(path)  # the lane starts from exactly the file's learner weights
        np.testing.assert_array_equal(ln.init.w_mu, lp.learner_state.w_mu)
        np.testing.assert_array_equal(ln.init.w_c, lp.learner_state.w_c)
        assert float(ln.init.w_sigma) == float(lp.learner_state.w_sigma)
        # the learned policy's turning controller matches the experiment's
        assert float(lp.lane_params.env.mapper.R_desired) == float(p.env.mapper.R_desired)


def test_shipped_reference_policy_is_mu_2_roll_rate():
    """sweeps/policies/reference_k2.npz (make_reference.py): w_mu of mu = 2 x roll rate, no critic."""
    from cpgjax import export
    from cpgjax.evaluate import reference_policy

    lp = export.load_policy(ROOT / "sweeps" / "policies" / "reference_k2.npz")
    np.testing.assert_allclose(lp.learner_state.w_mu, reference_policy(2.0).w_mu, atol=1e-5)
    assert not np.any(lp.learner_state.w_c) and float(lp.learner_state.w_sigma) == 0.0


NEW_KEYS = ("reward.fall_on_reward",)  # lane parameters added after these sweeps' run directories


def test_sweep_ids_without_the_new_keys_are_the_old_formula():
    """Old run directories resume: without init_policy, [proxy], sensor keys, reward.fall_on_reward
    or physics_dt at non-defaults, sweep_id hashes exactly what it hashed before those existed."""
    for f in ("table1_straight", "table2_turning", "tables_gpu"):
        res = sweep.resolved(sweep.load(ROOT / "sweeps" / f"{f}.toml"))
        assert res["physics_dt"] == 0.004  # recorded always, hashed only when not the nominal step
        old = {
            k: v
            for k, v in res.items()  # the per-lane form sweep.json had: its keys but the compact ones
            if k not in ("sweep_id", "physics_dt", "n_lanes", "common", "points")
        }
        old["lanes"] = [
            {
                **e,
                "params": {k: v for k, v in e["params"].items() if not (k.startswith("sensor.") or k in NEW_KEYS)},
            }
            for e in sweep.lane_entries(res)
        ]
        assert hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()[:16] == res["sweep_id"]
    plain = sweep.parse(PLAIN, "x.toml")
    delayed = sweep.parse(PLAIN + "sensor.obs_delay = 1\n", "x.toml")
    assert sweep.resolved(plain)["sweep_id"] != sweep.resolved(delayed)["sweep_id"]
    paper_rule = sweep.parse(PLAIN + "reward.fall_on_reward = 1\n", "x.toml")
    assert sweep.resolved(plain)["sweep_id"] != sweep.resolved(paper_rule)["sweep_id"]


def _err(text, path):
    with pytest.raises(ValueError) as exc:
        sweep.parse(text, str(path))
    return str(exc.value)


def test_init_policy_errors_name_the_file(files, tmp_path):
    toml = tmp_path / "x.toml"
    one = ONLINE.replace('init_policy = "snapshot.npz"\n', "")
    # missing
    msg = _err(one, toml)
    assert str(tmp_path / "policy.npz") in msg and "no such policy file" in msg and "x.toml" in msg
    assert "run directory's copy" not in msg
    (tmp_path / "sweep.json").write_text("{}")  # the same file as a run directory's copy: say why
    msg = _err(one, toml)
    assert "no such policy file" in msg and "run directory's copy" in msg and "original sweep file" in msg
    (tmp_path / "sweep.json").unlink()
    # not an npz
    (tmp_path / "policy.npz").write_text("not a zip")
    msg = _err(one, toml)
    assert str(tmp_path / "policy.npz") in msg and "not a readable .npz" in msg
    # a snapshot lacking an array, one with NaN, one with wrong shapes
    good = dict(np.load(files / "snapshot.npz"))
    for edit, needle in (
        (lambda d: d.pop("w_c"), "missing arrays ['w_c']"),
        (lambda d: d.__setitem__("w_mu", d["w_mu"] * np.nan), "NaN"),
        (lambda d: d.__setitem__("w_mu", d["w_mu"][:10]), "shape"),
    ):
        bad = dict(good)
        edit(bad)
        np.savez(tmp_path / "policy.npz", **bad)
        msg = _err(one, toml)
        assert str(tmp_path / "policy.npz") in msg and needle in msg, msg
    # a cpgjax-policy file whose metadata is broken: the export reader's error
    with np.load(files / "policy.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["metadata"] = np.array("{not json")
    np.savez(tmp_path / "policy.npz", **arrays)
    msg = _err(one, toml)
    assert str(tmp_path / "policy.npz") in msg and "metadata is not valid JSON" in msg
    # another NGnet layout (5 x 5 basis functions) than the sweep's 15 x 15
    lp = lane_params()._replace(net=ngnet.ngnet_grid(n=5))
    export.export_policy(
        tmp_path / "policy.npz",
        trial.PolicyWeights(np.zeros(25, np.float32), np.zeros(25, np.float32), np.float32(0)),
        lp,
    )
    msg = _err(one, toml)
    assert "25 basis functions" in msg and "225" in msg and "ngnet.n" in msg
    five = one.replace("[defaults]\n", "[defaults]\nngnet.n = 5\n")
    assert sweep.parse(five, str(toml)).lanes[0].init.w_mu.shape == (25,)
    # a non-string path, and w_sigma0 beside an initial policy
    assert "init_policy must be a path" in _err(one.replace('"policy.npz"', "3"), toml)
    shutil.copy(files / "policy.npz", tmp_path / "policy.npz")
    msg = _err(
        one.replace('[[experiment]]\nname = "straight"', '[[experiment]]\nname = "straight"\ntrial.w_sigma0 = 1.0'),
        toml,
    )
    assert "'straight'" in msg and "trial.w_sigma0 has no effect" in msg


# ------------------------------------------------------------------ the proxy section (parse only)
def _same(a, b) -> bool:
    """Two parameter trees with equal structure and leaves."""
    return jax.tree.structure(a) == jax.tree.structure(b) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))
    )


def test_proxy_section_model_and_lane_values(files, online, nominal, tmp_path):
    mj, mx = nominal
    pp = proxy.proxy_params()
    model, info = batch.sweep_model(online)
    assert info["proxy"] == pp._asdict()
    col = np.nonzero((mj.geom_contype | mj.geom_conaffinity) > 0)[0]
    np.testing.assert_allclose(np.asarray(model.geom_friction)[col, 0], pp.friction, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(mx.geom_friction)[col, 0], 1.0)
    assert float(np.sum(model.body_mass)) == pytest.approx(7.12, rel=1e-6)
    assert float(np.sum(mx.body_mass)) == pytest.approx(7.0, rel=1e-6)
    np.testing.assert_allclose(np.asarray(model.dof_damping)[6:], 1.5 * np.asarray(mx.dof_damping)[6:])
    assert jax.tree.structure(model) == jax.tree.structure(mx)  # the same compiled program serves both
    # every lane's env is proxy.proxy_env of its nominal env; its input is delayed and noisy
    where = str(files / "x.toml")  # the policy files' directory
    nom = sweep.parse(ONLINE.replace("[proxy]\n", ""), where)
    for p, q in zip(online.params, nom.params):
        assert p.env == proxy.proxy_env(q.env, pp) and p.env != q.env
        assert p.sensor == trial.SensorParams(pp.gyro_delay, pp.gyro_noise)
        assert q.sensor == trial.SensorParams()
        assert _same(p._replace(env=None, sensor=None), q._replace(env=None, sensor=None))
    P = sweep.stacked(online.params)
    np.testing.assert_array_equal(np.asarray(P.env.robot.torque_limit), np.float32(4.8))
    assert batch.delay_slots(P) == 1 and batch.delay_slots(sweep.stacked(nom.params)) == 0
    # fields set, a lane key still wins over [proxy], --set proxy.* turns it on
    sw = sweep.parse(
        ONLINE.replace("[proxy]\n", "[proxy]\ntorque_limit = 3.5\ngyro_delay = 2\n").replace(
            'name = "circle"', 'name = "circle"\nsensor.obs_noise = 0.1'
        ),
        where,
    )
    assert [float(p.env.robot.torque_limit) for p in sw.params] == [3.5, 3.5]
    assert [p.sensor for p in sw.params] == [trial.SensorParams(2, 0.03), trial.SensorParams(2, 0.1)]
    on = sweep.parse(ONLINE.replace("[proxy]\n", ""), where, {"proxy.friction": 0.8})
    assert on.proxy == proxy.proxy_params(friction=0.8)
    ids = {sweep.resolved(s)["sweep_id"] for s in (online, nom, on)}
    assert len(ids) == 3
    with pytest.raises(ValueError, match="does not take another model"):
        batch.run_sweep(online, tmp_path / "run", model=mx, progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "section, needles",
    [
        ("[proxy]\nbogus = 1.0\n", ["[proxy]", "unknown key 'bogus'", "torque_limit"]),
        ("[proxy]\nfriction = 0.0\n", ["[proxy]", "friction", "[0.05, 3.0]"]),
        ("[proxy]\ngyro_delay = 1.5\n", ["[proxy]", "gyro_delay must be an integer"]),
        ('[proxy]\ntorque_limit = "weak"\n', ["[proxy]", "torque_limit must be a number"]),
        ("proxy = 1\n", ["[proxy]", "must be a table"]),
    ],
)
def test_proxy_section_errors(section, needles, tmp_path):
    text = (
        ONLINE.replace("[proxy]\n", "")
        .replace('init_policy = "policy.npz"\n', "")
        .replace('init_policy = "snapshot.npz"\n', "")
    )
    msg = _err(section + text, tmp_path / "x.toml")  # a section first, or a top-level key
    for n in needles:
        assert n in msg, (n, msg)


@pytest.mark.parametrize(
    "body, needle",
    [
        ("sensor.obs_delay = 8\n", "obs_delay must be an integer in [0, 7]"),
        ("sensor.obs_delay = 1.0\n", "sensor.obs_delay must be an integer"),
        ("sensor.obs_noise = -0.1\n", "obs_noise must be in [0.0, 5.0]"),
    ],
)
def test_sensor_errors(body, needle):
    with pytest.raises(ValueError) as exc:
        sweep.parse(PLAIN + body, "x.toml")
    assert "x.toml" in str(exc.value) and needle in str(exc.value)


# ------------------------------------------------------------------ the engine (compiled)
def _sweep_files_equal(a: Path, b: Path) -> None:
    assert (a / "trials.csv").read_text() == (b / "trials.csv").read_text()
    assert (a / "eval.csv").read_text() == (b / "eval.csv").read_text()
    snaps = sorted(p.relative_to(a) for p in (a / "snapshots").rglob("*.npz"))
    assert snaps == sorted(p.relative_to(b) for p in (b / "snapshots").rglob("*.npz")) and snaps
    for f in snaps:
        with np.load(a / f) as x, np.load(b / f) as y:
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{f}:{k}")


@pytest.fixture(scope="module")
def online_full(online, tmp_path_factory):
    out = tmp_path_factory.mktemp("online_full")
    r = batch.run_sweep(online, out, chunk_steps=CHUNK, checkpoint_every=100, progress=False)
    return out, r


def test_init_policy_lanes_start_with_the_files_weights(online, nominal):
    P = sweep.stacked(online.params)
    S = batch.init_batch(
        nominal[1], P, sweep.lane_keys(online), sweep.init_weights(online), n_delay=batch.delay_slots(P)
    )
    for i, seed in enumerate((1, 2)):
        w = weights(seed)
        for k in ("w_mu", "w_c", "w_sigma"):
            np.testing.assert_array_equal(np.asarray(getattr(S.learner, k))[i], getattr(w, k))
        for k in ("e_c", "e_mu", "e_sigma", "b_prev"):
            assert not np.any(np.asarray(getattr(S.learner, k))[i])
    assert S.obs_buf.shape == (2, 1, 2) and not np.any(np.asarray(S.obs_buf))


def test_online_sweep_end_to_end_on_the_proxy(online, online_full):
    out, r = online_full
    assert r.complete
    lanes = json.loads((out / "lanes.json").read_text())
    assert [ln["trials"] for ln in lanes] == [3, 3]  # the max_trials stop rule
    res = json.loads((out / "sweep.json").read_text())
    lanes = sweep.lane_entries(res)
    assert res["proxy"]["torque_limit"] == 4.8 and lanes[1]["init_policy"]["kind"] == "snapshot"
    assert lanes[0]["params"]["sensor.obs_delay"] == 1
    assert lanes[0]["params"]["reward.h_prime"] == 0.275
    run = json.loads((out / "run.json").read_text())[-1]
    assert run["proxy"] == proxy.proxy_params()._asdict() and run["model_sha256"]
    rows = (out / "trials.csv").read_text().splitlines()[1:]
    assert len(rows) == 6
    ev = (out / "eval.csv").read_text().splitlines()[1:]
    assert sorted(r.split(",")[:2] for r in ev) == [[p, str(n)] for p in ("final", "reference") for n in (0, 1)]
    # the policies learned on from the files' weights (|w_mu| up to 4): after 2 trials most
    # weights are still the file's, the visited ones have moved
    for lane, seed in ((0, 1), (1, 2)):
        with np.load(out / "snapshots" / f"lane_{lane:03d}" / "trial_000002.npz") as z:
            d = np.abs(z["w_mu"] - weights(seed).w_mu)
        assert np.median(d) < 1e-3 and d.max() > 0.01 and np.all(np.isfinite(d))


def test_export_of_a_proxy_lane_records_the_proxy(online_full, tmp_path):
    """`cpgjax export` of a lane learned on the proxy writes the run's ProxyParams into the file,
    so the NumPy side replays it on the proxy's model, not on the embedded nominal XML alone."""
    from cpgjax import cli, numpy_controller

    out, _ = online_full
    assert cli.main(["export", str(out), "--lane", "0", "--latest", "--out", str(tmp_path / "p.npz")]) == 0
    pol = numpy_controller.Policy.load(tmp_path / "p.npz")
    assert pol.metadata["model"]["proxy"] == proxy.proxy_params()._asdict()
    m = numpy_controller.NativeEnv(pol).model
    assert float(m.geom_friction[:, 0].min()) == pytest.approx(proxy.proxy_params().friction)


def test_the_proxy_lanes_learn_on_the_proxy_model(files, online, online_full, tmp_path):
    """The same lane values on the nominal model (no [proxy], its four lane values set by hand)
    give other trials: the proxy's model, not only its lane values, is what the lanes walk on."""
    pp = proxy.proxy_params()
    by_hand = "".join(f"{k} = {getattr(pp, f)!r}\n" for f, k in sweep.PROXY_LANE_KEYS.items())
    nom = sweep.parse(
        ONLINE.replace("[proxy]\n", "").replace("[defaults]\n", "[defaults]\n" + by_hand), str(files / "online.toml")
    )
    assert all(_same(p, q) for p, q in zip(nom.params, online.params))
    out = tmp_path / "nominal"
    batch.run_sweep(nom, out, chunk_steps=CHUNK, checkpoint_every=1000, progress=False)
    assert json.loads((out / "run.json").read_text())[-1]["proxy"] is None
    a = (online_full[0] / "trials.csv").read_text().splitlines()
    b = (out / "trials.csv").read_text().splitlines()
    assert a[0] == b[0] and a[1:] != b[1:]


def test_online_sweep_resumes_bit_identically(online, online_full, nominal, tmp_path):
    out_full, _ = online_full
    out = tmp_path / "resumed"
    r1 = batch.run_sweep(online, out, chunk_steps=CHUNK, max_steps=150, checkpoint_every=50, progress=False)
    assert not r1.complete and r1.steps == 150
    ck = out / "checkpoints"
    shutil.rmtree(ck / "150")  # "killed" after step 150 was logged, before its checkpoint
    assert checkpoint.latest_step(ck) == 100
    r2 = batch.run_sweep(online, out, chunk_steps=CHUNK, checkpoint_every=50, progress=False)
    assert r2.complete and r2.resumed_from == 100
    _sweep_files_equal(out_full, out)
    P = sweep.stacked(online.params)
    template = jax.eval_shape(
        lambda m, p, k: batch.init_batch(m, p, k, n_delay=1), nominal[1], P, sweep.lane_keys(online)
    )
    sa, _, _ = checkpoint.restore(out_full / "checkpoints", template)
    sb, _, _ = checkpoint.restore(ck, template)
    for a, b in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)):
        np.testing.assert_array_equal(a, b)
    assert sa.obs_buf.shape == (2, 1, 2)  # the ring is in the checkpoints


def test_delay_and_noise_zero_leave_a_lane_bit_for_bit(tmp_path):
    """Lane 0 without delay or noise gives the same trials and evaluation whether or not the batch
    holds an input ring (lane 1 delayed: D = 1) as in the program without one (no new keys). The
    pre-existing program's results equal those of the code before these keys existed (checked
    by hand when they were added: the trials.csv, eval.csv and snapshots of PLAIN, byte for byte)."""
    plain = sweep.parse(PLAIN, "plain.toml")
    mixed = sweep.parse(
        PLAIN.replace("reward.k_S = 10.0", "reward.k_S = 10.0\nsensor.obs_delay = 1").replace(
            "reward.k_S = 1.0", "reward.k_S = 1.0\nsensor.obs_delay = 0\nsensor.obs_noise = 0.0"
        ),
        "mixed.toml",
    )
    P = sweep.stacked(mixed.params)
    assert batch.delay_slots(P) == 1 and batch.delay_slots(sweep.stacked(plain.params)) == 0
    a, b = tmp_path / "plain", tmp_path / "mixed"
    batch.run_sweep(plain, a, chunk_steps=CHUNK, checkpoint_every=1000, progress=False)
    batch.run_sweep(mixed, b, chunk_steps=CHUNK, checkpoint_every=1000, progress=False)
    for name in ("trials.csv", "eval.csv"):
        ra, rb = _lane_rows(a, name, 0), _lane_rows(b, name, 0)
        assert ra and ra == rb, name
        assert _lane_rows(a, name, 1) != _lane_rows(b, name, 1), name  # lane 1's delay acts


def test_policy_and_td_inputs_are_delayed_and_noisy(files, nominal):
    """Step by step: the basis the policy acted on (learner.b_prev) is that of obs_{k-1} with
    sensor.obs_delay = 1 and of obs_k + noise with obs_noise > 0, and the TD error of the step
    bootstraps on the next input corrupted the same way."""
    text = (
        ONLINE.replace("[proxy]\n", "")
        .replace('name = "straight"', 'name = "straight"\nsensor.obs_noise = 0.05')
        .replace('name = "circle"', 'name = "circle"\nsensor.obs_delay = 1')
    )
    sw = sweep.parse(text, str(files / "online.toml"))
    assert [p.sensor for p in sw.params] == [trial.SensorParams(0, 0.05), trial.SensorParams(1, 0.0)]
    model = nominal[1]
    P = sweep.stacked(sw.params)
    S = batch.init_batch(model, P, sweep.lane_keys(sw), sweep.init_weights(sw), n_delay=1)
    step, _ = batch.compiled_chunk(model, P, S, CHUNK, physics=sw.physics)  # online_full's program
    net, lp = sw.params[0].net, sw.params[0].learner
    noise = jax.jit(lambda key, k: 0.05 * jax.random.normal(trial._input_key(key, k), (2,)))
    checked, second, delayed_differs, ends = [0, 0], [0, 0], 0, 0
    prev_obs = np.zeros((2, 2), np.float32)
    for _ in range(200):  # settle, ramp, switch (<= 0.9 s), 1.2 s walking; then a 2nd trial's walk
        S2, rec = step(model, P, S)
        obs, obs2 = np.asarray(S.env.obs), np.asarray(S2.env.obs)
        for i in range(2):
            if bool(rec.ended[0, i]):  # a new trial starts with an empty input ring
                assert not np.any(np.asarray(S2.obs_buf[i])) and np.any(np.asarray(S.obs_buf[i]))
                ends += 1
            walking = int(S.trial_step[i]) >= int(S.switch_step[i])
            if not walking or bool(rec.ended[0, i]) or int(S.trial_step[i]) == 0:
                continue
            if i == 0:
                x = obs[0] + np.asarray(noise(S.key[0], S.step[0]))
                x2 = obs2[0] + np.asarray(noise(S.key[0], S.step[0] + 1))
            else:
                x, x2 = prev_obs[1], obs[1]
                delayed_differs += not np.allclose(
                    np.asarray(S2.learner.b_prev[1]), np.asarray(ngnet.basis(net, jnp.asarray(obs[1]))), atol=1e-4
                )
            b = np.asarray(ngnet.basis(net, jnp.asarray(x)))
            np.testing.assert_allclose(np.asarray(S2.learner.b_prev[i]), b, atol=2e-6)
            # delta_k = r + ((1 - dt/tau) V(x_{k+1}) - V(x_k)) / dt with the weights before the step
            w_c = np.asarray(S.learner.w_c[i], np.float64)
            r = float(S2.ret[i] - S.ret[i])
            v2 = w_c @ np.asarray(ngnet.basis(net, jnp.asarray(x2)), np.float64)
            delta = r + ((1 - lp.dt / lp.tau) * v2 - w_c @ b) / lp.dt
            assert float(S2.learner.delta[i]) == pytest.approx(delta, abs=2e-3 + 1e-4 * abs(delta))
            checked[i] += 1
            second[i] += int(S.trial[i]) >= 1
        prev_obs = obs
        S = S2
    # both lanes walked, ended a trial and walked in the next (where step != trial_step)
    assert min(checked) >= 20 and ends >= 2 and min(second) >= 5, (checked, second, ends)
    assert delayed_differs >= 0.8 * checked[1]  # the delayed input is not the current one
