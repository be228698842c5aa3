"""Exported policies (cpgjax/export.py) and the NumPy controller (cpgjax/numpy_controller.py).

- round trip: export then load gives identical arrays and parameter sets (JAX and NumPy side);
- the NumPy controller's pieces equal the JAX modules' for the same inputs (CPG over 2000 Euler
  steps, mapper, reflex, saturation, NGnet mean and sigma, start-up controller, IK);
- a whole trial in native MuJoCo (NumPy controller) against the same trial in MJX (trial.advance):
  start-up controller, switch, then 20 s of a fixed policy of the learned shape (mu = 2 x roll rate,
  docs/design-notes.md, 'The learner');
- every malformed-file error, and `cpgjax export` on a run directory in the batch engine's format.
"""

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import batch, cli, feedback, kinematics, learner, mapper, ngnet, numpy_controller as nc
from cpgjax import oscillator as osc
from cpgjax import reward, robot, rundir, startup, sweep, trial
from cpgjax.export import export_policy, load_policy
from cpgjax.policy import FORMAT_VERSION, PolicyFileError, lane_slice, read_policy_file

SWITCH_STEP = 150  # learning steps of start-up before the policy drives (2.4 s: settle, ramp, 1.1 s walk)
WALK_STEPS = 1250  # 20 s of policy walking (the trial length of sec. 4.2)
FALL_TIME_TOL = 1.0  # s, native vs MJX fall time of a falling policy (measured: see the test)
GAIN = 2.0  # policy mean mu(x) = GAIN * roll rate on the grid (the learned shape: docs/design-notes.md, 'The learner')


def make_lane_params(**trial_kw):
    return trial.LaneParams(
        env=robot.env_params(),
        learner=learner.kimura_params(rate_scale=0.1),
        reward=reward.reward_params(k_S=1.0),
        startup=startup.startup_params(),
        trial=trial.trial_params(**trial_kw),
        net=ngnet.ngnet_grid(),
    )


def make_learner_state(net, seed=0):
    rng = np.random.default_rng(seed)
    K = net.centres.shape[0]
    return learner.init(net)._replace(
        w_mu=GAIN * net.centres[:, 0] + jnp.asarray(rng.normal(0, 1e-3, K), jnp.float32),
        w_sigma=jnp.float32(-1.7),
        w_c=jnp.asarray(rng.normal(0, 0.1, K), jnp.float32),
    )


@pytest.fixture(scope="module")
def lane_params():
    return make_lane_params(noise_scale=0.0, learn=0.0, walk_time=WALK_STEPS * 0.016)


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory, lane_params):
    path = tmp_path_factory.mktemp("export") / "policy.npz"
    export_policy(
        path,
        make_learner_state(lane_params.net),
        lane_params,
        {"run_dir": "/nowhere", "sweep": "test", "lane": 3, "trial": 150},
    )
    return path


@pytest.fixture(scope="module")
def loaded(policy_path):
    return load_policy(policy_path)


# ------------------------------------------------------------------------------------------------
# round trip
# ------------------------------------------------------------------------------------------------


def _same_tree(a, b):
    """Identical structure, types and values (compared as float32, what the JAX side uses)."""
    assert type(a) is type(b)
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x, np.float32), np.asarray(y, np.float32))


def test_round_trip_identical(loaded, lane_params, policy_path):
    ls = make_learner_state(lane_params.net)
    for k in ("w_mu", "w_sigma", "w_c"):
        np.testing.assert_array_equal(np.asarray(getattr(loaded.learner_state, k)), np.asarray(getattr(ls, k)))
    _same_tree(loaded.net, lane_params.net)
    for group in ("env", "learner", "reward", "startup", "trial"):
        _same_tree(getattr(loaded.lane_params, group), getattr(lane_params, group))
    # scalars come back as Python scalars of the same kind (ints stay ints: trial counts)
    assert loaded.lane_params.trial.success_trials == 20 and isinstance(loaded.lane_params.trial.success_trials, int)
    assert loaded.lane_params.env.mapper.R_desired == float("inf")
    assert loaded.a5_max == lane_params.env.feedback.a5_max == 2.0
    md = loaded.metadata
    assert (md["format"], md["version"]) == ("cpgjax-policy", FORMAT_VERSION)
    assert md["source"] == {"run_dir": "/nowhere", "sweep": "test", "lane": 3, "trial": 150}
    assert md["model"]["file"] == "qrio_like.xml"
    assert md["model"]["sha256"] == hashlib.sha256(robot.DEFAULT_XML.read_text().encode()).hexdigest()
    assert md["controller"]["n_substeps"] == robot.N_SUBSTEPS
    # the NumPy side reads the same numbers
    c = loaded.controller
    np.testing.assert_array_equal(c.w_mu, np.asarray(ls.w_mu, np.float64))
    assert c.params.env.cpg.tau_cpg == lane_params.env.cpg.tau_cpg
    assert c.params.trial.walk_time == pytest.approx(20.0)


def test_round_trip_of_a_stacked_batch_lane(tmp_path):
    lanes = [make_lane_params(), make_lane_params()._replace(reward=reward.reward_params(k_S=5.0))]
    stacked = sweep.stacked(lanes)
    lp = lane_slice(stacked, 1)
    path = export_policy(tmp_path / "lane1.npz", make_learner_state(lanes[1].net, seed=1), lp)
    back = load_policy(path).lane_params
    _same_tree(back.reward, lanes[1].reward)
    _same_tree(back.trial, lanes[1].trial)
    _same_tree(back.env, lanes[1].env)


def test_write_is_atomic_and_validated(tmp_path, lane_params, policy_path):
    path = tmp_path / "p.npz"
    export_policy(path, make_learner_state(lane_params.net), lane_params)
    before = path.read_bytes()
    bad = make_learner_state(lane_params.net)._replace(w_mu=jnp.full((225,), jnp.nan))
    with pytest.raises(ValueError, match="w_mu.*NaN"):
        export_policy(path, bad, lane_params)
    with pytest.raises(ValueError, match="source.*JSON"):
        export_policy(path, make_learner_state(lane_params.net), lane_params, {"x": object()})
    assert path.read_bytes() == before  # the old file is untouched ...
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.npz"]  # ... and no temp file is left


def test_numpy_side_never_imports_jax(policy_path):
    code = (
        f"import sys; from cpgjax import numpy_controller as nc; p = nc.Policy.load({str(policy_path)!r});"
        "r = nc.run_policy(p, walk_time=0.2, switch_step=5); assert not r.fell;"
        "assert not any(m == 'jax' or m.startswith('jax.') for m in sys.modules), 'jax imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


# ------------------------------------------------------------------------------------------------
# NumPy controller == JAX modules, piece by piece
# ------------------------------------------------------------------------------------------------


def test_cpg_trajectory_matches(loaded):
    P = loaded.controller.params.env.cpg
    rng = np.random.default_rng(1)
    a_seq = rng.normal(0.0, 0.5, (2000, 6)).astype(np.float32)
    _, q_jax = jax.jit(osc.rollout)(loaded.lane_params.env.cpg, osc.init_state(), jnp.asarray(a_seq), 1e-3)
    W = nc.weight_matrix(P)
    np.testing.assert_allclose(W, np.asarray(osc.weight_matrix(loaded.lane_params.env.cpg)), rtol=0, atol=0)
    z, zp = nc.cpg_init()
    q = []
    for a in a_seq:
        z, zp = nc.cpg_step(P, W, z, zp, a.astype(np.float64), 1e-3)
        q.append(np.maximum(z, 0.0))
    q_jax = np.asarray(q_jax)
    assert np.ptp(q_jax[:, 0] - q_jax[:, 1]) > 1.0  # it oscillates
    np.testing.assert_allclose(np.array(q), q_jax, rtol=0, atol=1e-5)  # measured 1.6e-6 over 2 s
    np.testing.assert_allclose(
        nc.feedback_vector(0.3, -0.7), np.asarray(osc.feedback_vector(0.3, -0.7)), rtol=0, atol=1e-7
    )


@pytest.mark.parametrize("R", [float("inf"), 0.3, -0.5])
def test_mapper_matches(R):
    mp_j = mapper.mapper_params(R_desired=R, X0=-0.004, A_x=0.02)
    from cpgjax.policy import _build_params, tree_from_json, tree_to_json

    mp_n = tree_from_json(tree_to_json(mp_j), _build_params)
    f = jax.jit(mapper.foot_targets)
    for dq_z, dq_x in np.random.default_rng(2).normal(0.0, 1.0, (50, 2)):
        np.testing.assert_allclose(
            nc.foot_targets(mp_n, dq_z, dq_x),
            np.asarray(f(mp_j, jnp.float32(dq_z), jnp.float32(dq_x))),
            rtol=0,
            atol=1e-7,
        )


def test_reflex_saturation_startup_match(loaded):
    fb_j, fb_n = loaded.lane_params.env.feedback, loaded.controller.params.env.feedback
    sp_j, sp_n = loaded.lane_params.startup, loaded.controller.params.startup
    for f_r, f_l, roll, v, rr in np.random.default_rng(3).normal(0.0, [30.0, 30.0, 0.1, 3.0, 2.0], (50, 5)):
        assert nc.a1_reflex(fb_n, f_r, f_l, 68.6, roll) == pytest.approx(
            float(feedback.a1_reflex(fb_j, jnp.float32(f_r), jnp.float32(f_l), jnp.float32(68.6), jnp.float32(roll))),
            abs=1e-5,
        )
        assert nc.saturate(v, 2.0) == pytest.approx(float(feedback.saturate(jnp.float32(v), 2.0)), abs=1e-6)
        obs = np.array([rr, -rr])
        assert nc.startup_a5(sp_n, fb_n, obs) == pytest.approx(
            float(startup.startup_a5(sp_j, fb_j, jnp.asarray(obs, jnp.float32))), abs=1e-6
        )


def test_ngnet_policy_matches(loaded):
    c, net, ls = loaded.controller, loaded.net, loaded.learner_state
    xs = np.random.default_rng(4).normal(0.0, 1.5, (200, 2))  # many outside the [-2, 2]^2 box
    mu_j = np.asarray(ngnet.policy_mean(ls.w_mu, ngnet.basis(net, jnp.asarray(xs, jnp.float32))))
    mu_n = np.array([c.mean(x) for x in xs])
    np.testing.assert_allclose(mu_n, mu_j, rtol=0, atol=2e-5)
    assert np.ptp(mu_n) > 4.0  # the policy is not trivial: about 2 x roll rate, clipped at +-2 rad/s
    a_j = np.asarray(feedback.saturate(jnp.asarray(mu_j), loaded.a5_max))
    np.testing.assert_allclose([c.act(x) for x in xs], a_j, rtol=0, atol=2e-5)
    assert c.sigma() == pytest.approx(float(ngnet.policy_sigma(ls.w_sigma)), abs=1e-7)
    # exploration: mu + sigma n with n from the given generator
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    n = rng_b.standard_normal()
    assert c.act(xs[0], rng_a) == pytest.approx(float(nc.saturate(mu_n[0] + c.sigma() * n, c.a5_max)), abs=1e-12)


def test_ik_matches(loaded):
    kin = nc.Kinematics(**loaded.metadata["controller"]["kinematics"])
    assert kin.reach() == pytest.approx((kinematics.D_MIN, kinematics.D_MAX), abs=1e-7)
    rng = np.random.default_rng(6)
    mp_n = loaded.controller.params.env.mapper
    poses = np.stack([nc.foot_targets(mp_n, a, b) for a, b in rng.normal(0.0, 2.0, (100, 2))])
    poses[:, :, 3] += rng.normal(0.0, 0.2, (100, 2))
    poses[:10, :, 2] += 0.1  # unreachable: clamped by both
    ik_j = jax.jit(kinematics.ik)
    for p in poses:
        np.testing.assert_allclose(nc.ik(kin, p), np.asarray(ik_j(jnp.asarray(p, jnp.float32))), rtol=0, atol=5e-6)


# ------------------------------------------------------------------------------------------------
# a whole trial: native MuJoCo + NumPy against MJX + JAX
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mjx_run(loaded):
    """(learner state, lane params) -> (pelvis qpos (N, 7), v_x (N,), ended (N,)) of trial.advance in
    MJX (noise and learning off, switch at SWITCH_STEP); compiled once for all parameter values."""
    _, mx = robot.load_model()

    def go(key, ls, P):
        s = trial.init_lane(mx, P, key)._replace(learner=ls, switch_step=jnp.int32(SWITCH_STEP))

        def body(s, _):
            s2, rec, _ = trial.advance(mx, P, s)
            return s2, (s2.env.data.qpos[:7], s2.env.v_x, rec.ended)

        return jax.lax.scan(body, s, None, length=SWITCH_STEP + WALK_STEPS)[1]

    compiled = jax.jit(go)
    return lambda ls, P=loaded.lane_params: tuple(np.asarray(a) for a in compiled(jax.random.PRNGKey(0), ls, P))


def test_native_rollout_follows_mjx(loaded, mjx_run):
    qpos_j, v_x_j, ended_j = mjx_run(loaded.learner_state)
    r = nc.run_policy(loaded.controller, switch_step=SWITCH_STEP, walk_time=WALK_STEPS * 0.016, record=True)
    qpos_n = np.concatenate([r.trace["pos"], r.trace["quat"]], axis=1)
    assert qpos_n.shape == qpos_j.shape  # neither fell: 22.4 s each
    assert not r.fell and not ended_j[:-1].any() and ended_j[-1]  # MJX ends the trial by the time limit
    err = np.abs(qpos_n[:, :3] - qpos_j[:, :3])  # (N, 3) m, per step
    # Same controller, different solvers and precision (native float64 vs MJX float32): 0.26 mm of
    # z at the very first contact step, decaying; then rounding-level drift that grows slowly, in
    # heading above all (nothing feeds the yaw back). Measured (Z0 = 0.272, h_ER = 0.2): < 0.3 mm
    # over the first 1 s; x 0.8, y 3.0, z 0.8 mm at 4 s; at 22.4 s x 1.6, z 0.8 mm but y 66 mm.
    assert err[:62].max() < 1e-3  # first second (settle + ramp): 1 mm
    assert err[:250, [0, 2]].max() < 3e-3 and err[:250, 1].max() < 0.01  # first 4 s
    assert err[:, [0, 2]].max() < 0.01  # whole trial: x (forward) and z within 10 mm on a 2.5 m walk
    assert err[:, 1].max() < 0.15  # lateral y: heading drift, see above
    assert np.abs(qpos_n[:, 3:] - qpos_j[:, 3:]).max() < 0.05  # quaternion components
    # it walks there as in MJX: the same distance and speed within 1 %
    dist_j = qpos_j[-1, 0] - qpos_j[SWITCH_STEP - 1, 0]
    assert dist_j > 2.0  # a real walk: > 0.1 m/s for 20 s (measured 2.514 m MJX, 2.514 m native)
    assert r.distance == pytest.approx(dist_j, rel=0.01)
    assert r.mean_speed == pytest.approx(v_x_j[SWITCH_STEP:].mean(), rel=0.01)
    assert r.walk_time == pytest.approx(20.0) and r.switch_time == pytest.approx(2.4)


def test_native_turning_walk_follows_mjx(tmp_path, loaded, mjx_run):
    # the turning controller (eqs 8-12) end to end: R_desired = 0.5 m, same policy
    lp = loaded.lane_params._replace(env=robot.env_params(R_desired=0.5))
    path = export_policy(tmp_path / "turn.npz", loaded.learner_state, lp)
    qpos_j, _, ended_j = mjx_run(loaded.learner_state, load_policy(path).lane_params)
    r = nc.run_policy(path, switch_step=SWITCH_STEP, walk_time=WALK_STEPS * 0.016, record=True)
    assert not r.fell and not ended_j[:-1].any()

    # both walk a right-hand circle: the heading turns by more than pi (yaw < 0 is a right turn) and
    # they end at the same point. Measured: turned -4.48 rad (native), end points 47 mm apart at 22.4 s.
    def turned(q):  # unwrapped pelvis yaw change over the trial, rad
        yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
        return np.unwrap(yaw)[-1] - yaw[0]

    assert turned(qpos_j[:, 3:]) < -np.pi and turned(r.trace["quat"]) < -np.pi
    assert turned(r.trace["quat"]) == pytest.approx(turned(qpos_j[:, 3:]), abs=0.1)
    assert np.linalg.norm(r.trace["pos"][-1, :2] - qpos_j[-1, :2]) < 0.1
    assert np.linalg.norm(qpos_j[-1, :2] - qpos_j[SWITCH_STEP - 1, :2]) > 0.5


def test_native_rollout_falls_where_mjx_falls(loaded, mjx_run, policy_path):
    # mu = -4 x roll rate (feedback of the wrong sign, twice as strong) falls soon after the switch in
    # both simulators. A fall amplifies small differences: measured fall times (s after the switch)
    # MJX / native 1.68 / 1.54 at gain -4, 1.74 / 2.61 at -2, 1.15 / 1.50 at -6.
    ls = loaded.learner_state
    _, _, ended_j = mjx_run(ls._replace(w_mu=-2.0 * ls.w_mu))
    pol = nc.Policy.load(policy_path)
    pol.w_mu = -2.0 * pol.w_mu
    r = nc.run_policy(pol, switch_step=SWITCH_STEP, walk_time=20.0)
    fall_step_j = int(np.argmax(ended_j))
    assert ended_j.any() and fall_step_j < SWITCH_STEP + WALK_STEPS - 1  # MJX: a fall, not the time limit
    assert r.fell and not r.nan
    assert 0.0 < r.walk_time < 5.0
    assert r.walk_time == pytest.approx((fall_step_j + 1 - SWITCH_STEP) * 0.016, abs=FALL_TIME_TOL)


# ------------------------------------------------------------------------------------------------
# malformed files
# ------------------------------------------------------------------------------------------------


def _contents(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write(path, contents, metadata=None):
    c = dict(contents)
    if metadata is not None:
        c["metadata"] = np.array(json.dumps(metadata))
    np.savez(path, **c)
    return path


def _meta(contents):
    return json.loads(str(contents["metadata"]))


def _edit(md, dotted, value):
    *head, last = dotted.split(".")
    d = md
    for k in head:
        d = d[k]
    if value is KeyError:
        del d[last]
    else:
        d[last] = value
    return md


@pytest.mark.parametrize(
    "dotted, value, message",
    [
        ("format", "something-else", r"format is 'something-else', expected 'cpgjax-policy'"),
        ("version", FORMAT_VERSION + 1, r"format version 2 is newer than this cpgjax reads \(1\); upgrade"),
        ("version", "1", r"format version '1' is not an integer"),
        ("version", 0, r"unsupported format version 0"),
        ("version", KeyError, r"format version None is not an integer"),
        ("params", KeyError, r"metadata lacks keys \['params'\]"),
        ("model.sha256", KeyError, r"metadata 'model' lacks keys \['sha256'\]"),
        ("controller.physics_dt", KeyError, r"metadata 'controller' lacks keys \['physics_dt'\]"),
        ("controller.kinematics.L_SHANK", KeyError, r"controller.kinematics must hold"),
        ("controller.physics_dt", "fast", r"controller.physics_dt must be finite number"),
        ("params.startup", KeyError, r"metadata 'params' lacks keys \['startup'\]"),
        ("a5_max", -1.0, r"a5_max must be a finite number > 0"),
        ("a5_max", 1.5, r"a5_max = 1.5 but params.env.feedback.a5_max = 2.0"),
        ("policy.n_basis", 100, r"metadata says 100 basis functions, the arrays hold 225"),
        ("params.env.fields.cpg.fields.tau_cpg", float("nan"), r"params.env.cpg.tau_cpg is nan"),
        ("params.env.fields.robot.fields.kp", float("inf"), r"params.env.robot.kp is inf"),
        ("params.env.fields.mapper.fields.R_desired", {"__float__": "nan"}, r"only 'inf' and '-inf'"),
        ("params.env.fields.robot.fields.kp", [1.0, 2.0], r"params.env.robot.kp is not a number"),
        ("params.env.fields.cpg", {"fields": {}}, r"params.env.cpg is not a number"),
        ("model.proxy", {"friction": 0.6}, r"model.proxy must be null or hold the numbers"),
        ("model.proxy", "carpet", r"model.proxy must be null or hold the numbers"),
    ],
)
def test_malformed_metadata_refused(tmp_path, policy_path, dotted, value, message):
    c = _contents(policy_path)
    bad = _write(tmp_path / "bad.npz", c, _edit(_meta(c), dotted, value))
    with pytest.raises(PolicyFileError, match=message) as err:
        read_policy_file(bad)
    assert str(bad) in str(err.value)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("w_mu", KeyError, r"missing arrays \['w_mu'\]"),
        ("w_mu", np.zeros(224, np.float32), r"array 'w_mu' has shape \(224,\), expected \('K',\)"),
        ("centres", np.zeros((225, 3), np.float32), r"array 'centres' has shape \(225, 3\)"),
        ("w_sigma", np.zeros(1, np.float32), r"array 'w_sigma' has shape \(1,\), expected \(\)"),
        ("w_c", np.full(225, np.nan, np.float32), r"array 'w_c' holds NaN or infinite values"),
        ("scales", np.full((225, 2), 7, np.int64), r"array 'scales' has dtype int64, expected float"),
        ("metadata", KeyError, r"not a cpgjax policy file \(no 'metadata' entry\)"),
        ("metadata", np.array("{not json"), r"metadata is not valid JSON"),
        ("metadata", np.array("[1, 2]"), r"metadata is not a JSON object"),
        ("metadata", np.array(5.0), r"'metadata' must be a unicode string, got float64\[\]"),
        ("model_xml", KeyError, r"missing the embedded model"),
        ("model_xml", np.array("<mujoco/>"), r"embedded model's sha256 does not match"),
    ],
)
def test_malformed_arrays_refused(tmp_path, policy_path, key, value, message):
    c = _contents(policy_path)
    if value is KeyError:
        del c[key]
    else:
        c[key] = value
    bad = _write(tmp_path / "bad.npz", c)
    with pytest.raises(PolicyFileError, match=message) as err:
        read_policy_file(bad)
    assert str(bad) in str(err.value)


def test_a_proxy_learned_policy_replays_on_the_proxy_model(tmp_path, lane_params, policy_path):
    """A policy learned on the hardware proxy records its ProxyParams, and the NumPy side builds
    the proxy's model (masses, joint friction, contacts) from the embedded nominal XML; a policy
    without it (or a file written before the key existed) replays on the nominal model."""
    import mujoco

    from cpgjax import proxy

    p = proxy.proxy_params()
    path = export_policy(tmp_path / "proxy.npz", make_learner_state(lane_params.net), lane_params, proxy=p)
    pol = nc.Policy.load(path)
    assert pol.metadata["model"]["proxy"] == p._asdict()
    want = proxy.proxy_mj_model(mujoco.MjModel.from_xml_path(str(robot.DEFAULT_XML)), p)
    got, nominal = nc.NativeEnv(pol).model, nc.NativeEnv(nc.Policy.load(policy_path)).model
    for field in ("body_mass", "body_ipos", "dof_frictionloss", "dof_damping", "geom_friction", "geom_solref"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
        assert not np.array_equal(getattr(nominal, field), getattr(want, field)), field
    assert read_policy_file(policy_path).metadata["model"]["proxy"] is None
    c = _contents(policy_path)
    meta = _meta(c)
    del meta["model"]["proxy"]
    assert read_policy_file(_write(tmp_path / "old.npz", c, meta)).metadata["model"]["proxy"] is None


def test_missing_and_foreign_files_refused(tmp_path):
    with pytest.raises(PolicyFileError, match=r"nope.npz: no such policy file"):
        read_policy_file(tmp_path / "nope.npz")
    text = tmp_path / "policy.npz"
    text.write_text("hello")
    with pytest.raises(PolicyFileError, match=r"policy.npz: not a readable .npz \(truncated or corrupt: not"):
        read_policy_file(text)
    with zipfile.ZipFile(tmp_path / "broken.npz", "w") as z:
        z.writestr("metadata.npy", b"garbage")
    with pytest.raises(PolicyFileError, match=r"broken.npz: not a cpgjax policy file \(entry .metadata. is not a .npy"):
        read_policy_file(tmp_path / "broken.npz")


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda md: md["params"]["env"]["fields"]["cpg"]["fields"].update(w_extra=1.0),
            r"params.env.cpg \(cpgjax.oscillator.MatsuokaParams\) does not match this cpgjax: missing fields \[\], "
            r"unknown fields \['w_extra'\]",
        ),
        (lambda md: md["params"]["env"]["fields"]["cpg"]["fields"].pop("tau_cpg"), r"missing fields \['tau_cpg'\]"),
        (lambda md: md["params"]["reward"].update(__type__="os.system"), r"not a cpgjax parameter set"),
        (lambda md: md["params"]["reward"].update(__type__="cpgjax.reward.NoSuchParams"), r"which this cpgjax lacks"),
        (
            lambda md: md["params"]["reward"].update(__type__="cpgjax.reward.reward_params"),
            r"not a cpgjax parameter set",
        ),
        (lambda md: md["params"]["env"]["fields"]["cpg"]["fields"].pop("w_ring"), r"missing fields \['w_ring'\]"),
    ],
)
def test_load_policy_refuses_mismatched_parameter_sets(tmp_path, policy_path, edit, message):
    c = _contents(policy_path)
    md = _meta(c)
    edit(md)
    bad = _write(tmp_path / "bad.npz", c, md)
    with pytest.raises(PolicyFileError, match=message):
        load_policy(bad)


def test_numpy_controller_refuses_parameters_it_does_not_implement(tmp_path, policy_path):
    c = _contents(policy_path)
    md = _meta(c)
    md["params"]["env"]["fields"]["robot"]["fields"]["foot_friction"] = 0.8
    bad = _write(tmp_path / "newer.npz", c, md)
    read_policy_file(bad)  # a well-formed file ...
    with pytest.raises(
        ValueError,
        match=r"newer.npz: params.env.robot has fields .*'foot_friction'.*; this NumPy "
        r"controller implements exactly",
    ):
        nc.NativeEnv(nc.Policy.load(bad))  # ... that this controller cannot run faithfully


# ------------------------------------------------------------------------------------------------
# `cpgjax export` on a run directory
# ------------------------------------------------------------------------------------------------

SWEEP = """
[sweep]
name = "export_test"
[defaults]
learner.rate_scale = 0.1
[[experiment]]
name = "kS1"
count = 2
reward.k_S = 1.0
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run directory in cpgjax/batch.py's format, written with its own writers."""
    out = tmp_path_factory.mktemp("run")
    sw = sweep.parse(SWEEP, "export_test.toml")
    (out / "sweep.toml").write_text(SWEEP)
    rundir.write_json(out / "sweep.json", sweep.resolved(sw))
    pol = batch.SnapshotWriter(sw.params[0].net)
    K = sw.params[0].net.centres.shape[0]
    for lane in range(2):
        for n_trial in (50, 100):
            w = np.full(K, 0.01 * n_trial + lane, np.float32)
            pol.save(batch.lane_dir(out, lane) / f"trial_{n_trial:06d}.npz", lane, n_trial, w, -w, np.float32(-1.0))
    w = np.full(K, 9.0, np.float32)
    pol.save(batch.lane_dir(out, 1) / "last.npz", 1, 120, w, -w, np.float32(-2.0))
    return out


def test_cli_exports_a_snapshot(run_dir, tmp_path, capsys):
    out = tmp_path / "lane1_t50.npz"
    assert cli.main(["export", str(run_dir), "--lane", "1", "--trial", "50", "--out", str(out), "--check", "0.5"]) == 0
    said = capsys.readouterr().out
    assert f"wrote {out}: lane 1 (kS1, seed 1), after 50 trials (trial_000050.npz)" in said
    assert re.search(
        r"native MuJoCo, NumPy controller, noise off: walked 0\.\d\d s after the switch at 4\.\d\d s,"
        r" distance [+-]\d\.\d{3} m, mean speed [+-]\d\.\d{4} m/s",
        said,
    )
    pf = read_policy_file(out)
    np.testing.assert_array_equal(pf.arrays["w_mu"], np.full(225, 1.5, np.float32))
    np.testing.assert_array_equal(pf.arrays["w_c"], np.full(225, -1.5, np.float32))
    src = pf.metadata["source"]
    assert (src["lane"], src["trial"], src["from"], src["sweep"], src["seed"]) == (
        1,
        50,
        "trial_000050.npz",
        "export_test",
        1,
    )
    assert src["values"] == {"learner.rate_scale": 0.1, "reward.k_S": 1.0}
    assert load_policy(out).lane_params.learner.rate_scale == pytest.approx(0.1)


def test_cli_exports_from_an_orbax_checkpoint(run_dir, tmp_path, capsys):
    # a batch checkpoint of the engine's structure (zeros but for the weights and trial counters),
    # written by cpgjax.checkpoint.save
    sw = sweep.parse(SWEEP, "export_test.toml")
    _, mx = robot.load_model()
    shapes = jax.eval_shape(batch.init_batch, mx, sweep.stacked(sw.params), sweep.lane_keys(sw))
    S = jax.tree.map(lambda a: np.zeros(a.shape, a.dtype), shapes)
    K = sw.params[0].net.centres.shape[0]
    w_mu = np.stack([np.full(K, 0.5, np.float32), np.linspace(-1, 1, K, dtype=np.float32)])
    S = S._replace(
        trial=np.array([11, 13], np.int32),
        learner=S.learner._replace(w_mu=w_mu, w_sigma=np.array([-1.0, -3.0], np.float32)),
    )
    ckdir = tmp_path / "run"
    (ckdir / "checkpoints").mkdir(parents=True)
    for name in ("sweep.toml", "sweep.json"):
        (ckdir / name).write_bytes((run_dir / name).read_bytes())
    from cpgjax import checkpoint

    checkpoint.save(ckdir / "checkpoints", 640, S, {"sweep_id": "-"})
    out = tmp_path / "ck.npz"
    assert cli.main(["export", str(ckdir), "--lane", "1", "--checkpoint", "--out", str(out)]) == 0
    pf = read_policy_file(out)
    np.testing.assert_array_equal(pf.arrays["w_mu"], w_mu[1])
    assert float(pf.arrays["w_sigma"]) == -3.0
    assert (pf.metadata["source"]["trial"], pf.metadata["source"]["from"]) == (13, "checkpoints/640")
    assert cli.main(["export", str(ckdir), "--lane", "0", "--checkpoint", "9", "--out", str(out)]) == 2
    assert "no checkpoint 9; saved steps: [640]" in capsys.readouterr().err


def test_cli_latest_picks_the_newest(run_dir, tmp_path):
    for lane, trial_n, w in ((1, 120, 9.0), (0, 100, 1.0)):
        out = tmp_path / f"lane{lane}.npz"
        assert cli.main(["export", str(run_dir), "--lane", str(lane), "--latest", "--out", str(out)]) == 0
        pf = read_policy_file(out)
        assert pf.metadata["source"]["trial"] == trial_n
        assert float(pf.arrays["w_mu"][0]) == pytest.approx(w)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--lane", "2", "--latest"], r"--lane must be in \[0, 1\], got 2"),
        (["--lane", "0", "--trial", "75"], r"lane 0 has no snapshot after 75 trials; saved: \[50, 100\]"),
        (["--lane", "0", "--final"], r"lane 0 has no final policy"),
    ],
)
def test_cli_errors(run_dir, tmp_path, capsys, args, message):
    assert cli.main(["export", str(run_dir), *args, "--out", str(tmp_path / "x.npz")]) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "x.npz").exists()


def test_cli_refuses_a_run_of_another_model(run_dir, tmp_path, capsys):
    d = tmp_path / "run"
    d.mkdir()
    (d / "sweep.json").write_bytes((run_dir / "sweep.json").read_bytes())
    (d / "run.json").write_text(json.dumps([{"wall_s": 1.0, "model_sha256": "0" * 64}]))
    assert cli.main(["export", str(d), "--lane", "0", "--latest", "--out", str(tmp_path / "x.npz")]) == 2
    assert f"the run used a model with sha256 {'0' * 64}" in capsys.readouterr().err


def test_cli_refuses_a_non_run_directory(tmp_path, capsys):
    assert cli.main(["export", str(tmp_path), "--lane", "0", "--latest", "--out", str(tmp_path / "x.npz")]) == 2
    assert "not a run directory of `cpgjax sweep` (no sweep.json)" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, damaged, how",
    [
        (["--lane", "1", "--latest"], "lane_001/last.npz", "truncated"),  # the newest: what --latest reads
        (["--lane", "1", "--latest"], "lane_001/trial_000050.npz", "random"),  # any candidate could be newest
        (["--lane", "0", "--trial", "100"], "lane_000/trial_000100.npz", "truncated"),
    ],
)
def test_cli_names_a_damaged_snapshot(run_dir, tmp_path, capsys, args, damaged, how):
    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    snap = d / "snapshots" / damaged
    data = snap.read_bytes()
    bad = data[: len(data) // 2] if how == "truncated" else np.random.default_rng(0).bytes(len(data))
    snap.write_bytes(bad)
    out = tmp_path / "x.npz"
    assert cli.main(["export", str(d), *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cpgjax export: error: {snap}: not a readable .npz (truncated or corrupt: ")
    assert err.count("\n") == 1 and not out.exists()


@pytest.fixture()
def read_only_dir(tmp_path):
    """An empty directory nobody can write: chmod where that binds, else (root) a read-only tmpfs."""
    d = tmp_path / "ro"
    d.mkdir()
    if os.geteuid() != 0:
        d.chmod(0o555)
        yield d
        d.chmod(0o755)
        return
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"root ignores chmod, and mounting a read-only tmpfs is not permitted: {r.stderr}")
    yield d
    subprocess.run(["umount", "-l", str(d)], check=True)


def test_cli_out_into_a_read_only_directory(run_dir, read_only_dir, capsys):
    out = read_only_dir / "x.npz"
    assert cli.main(["export", str(run_dir), "--lane", "0", "--latest", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cpgjax export: error: {out}: cannot write the policy file: ")
    assert err.count("\n") == 1
    assert list(read_only_dir.iterdir()) == []  # no temporary file either
