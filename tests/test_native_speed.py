"""benchmarks/native_speed.py: the NumPy learner against cpgjax.learner, the lane-batched controller
against numpy_controller (per lane and NativeEnv rollouts), in-place resets, and a tiny timed run
through the real worker processes."""
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import learner
from cpgjax import numpy_controller as nc
from conftest import load_benchmark

ns = load_benchmark("native_speed")
LP = learner.kimura_params(rate_scale=0.1)  # the benchmark's learning parameters (Table 1 sweep)


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory):
    return ns.write_benchmark_policy(tmp_path_factory.mktemp("native_speed") / "policy.npz")


@pytest.fixture(scope="module")
def policy(policy_path):
    return nc.Policy.from_file(policy_path)


def _random_state(rng, B, K):
    return ns.LearnerArrays(
        w_c=rng.normal(0, 1, (B, K)), w_mu=rng.normal(0, 1, (B, K)), w_sigma=rng.normal(-1, 0.5, B),
        e_c=rng.normal(0, 0.1, (B, K)), e_mu=rng.normal(0, 0.1, (B, K)), e_sigma=rng.normal(0, 0.1, B),
        b_prev=rng.dirichlet(np.ones(K), B), has_prev=np.array([True, False, True, True]), delta=np.zeros(B))


def test_numpy_learner_equals_jax_learner_on_one_step():
    rng = np.random.default_rng(1)
    B, K = 4, 225
    s = ns.LearnerArrays(*(x.astype(np.float32).astype(x.dtype) for x in _random_state(rng, B, K)))
    b, b2 = (rng.dirichlet(np.ones(K) * 0.3, B).astype(np.float32).astype(np.float64) for _ in range(2))
    noise, r = (rng.normal(0, 1, B).astype(np.float32).astype(np.float64) for _ in range(2))
    terminal = np.array([False, False, True, False])
    acted, v = ns.act(LP, s, b, noise)
    got = ns.update(LP, acted, b2, r, terminal)
    got_direct = ns.update(LP, s, b2, r, terminal)  # update without act: lane 1 has no previous step

    sj = learner.LearnerState(*(jnp.asarray(x) if x.dtype == bool else jnp.asarray(x, jnp.float32) for x in s))
    v_upd = jax.vmap(learner.update, in_axes=(None, 0, 0, 0, 0))
    b2j, rj, tj = jnp.asarray(b2, jnp.float32), jnp.asarray(r, jnp.float32), jnp.asarray(terminal)
    aj, vj = jax.vmap(learner.act, in_axes=(None, 0, 0, 0))(LP, sj, jnp.asarray(b, jnp.float32),
                                                             jnp.asarray(noise, jnp.float32))
    np.testing.assert_allclose(v, vj, rtol=1e-5, atol=1e-6)
    for mine, want in ((acted, aj), (got, v_upd(LP, aj, b2j, rj, tj)), (got_direct, v_upd(LP, sj, b2j, rj, tj))):
        for name, a, c in zip(ns.LearnerArrays._fields, mine, want):
            c = np.asarray(c, np.float64)
            np.testing.assert_allclose(a, c, rtol=1e-5, atol=1e-5 * max(np.abs(c).max(), 1e-6), err_msg=name)
    assert np.all(got.delta != 0) and not np.allclose(got.w_c, s.w_c)  # the update did something
    assert got_direct.delta[1] == 0.0 and np.array_equal(got_direct.w_mu[1], s.w_mu[1])


def test_numpy_learner_equals_jax_over_steps_with_terminals():
    err = ns.check_learner(LP, n_lanes=4, steps=6)
    assert err["max"] < ns.LEARNER_TOL, err  # a dropped (1 - dt/kappa) or rate_scale gives > 1e-2


def test_ik_and_mapper_with_a_lane_axis_equal_per_lane(policy):
    rng = np.random.default_rng(2)
    mp = policy.params.env.mapper
    B = 5
    dq_z, dq_x = rng.uniform(-1, 1, B), rng.uniform(-1, 1, B)
    poses = nc.foot_targets(mp, dq_z[:, None], dq_x[:, None])
    assert poses.shape == (B, 2, 4)
    kin = ns.LaneBatch(policy, 1, rng).kin
    turned = poses + rng.normal(0, [0.01, 0.01, 0.01, 0.3], (B, 2, 4))  # yawed feet (a turning walk)
    q, q_turned = ns.ik_lanes(kin, poses), ns.ik_lanes(kin, turned)
    for i in range(B):
        np.testing.assert_allclose(poses[i], nc.foot_targets(mp, dq_z[i], dq_x[i]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(q[i], nc.ik(kin, poses[i]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(q_turned[i], nc.ik(kin, turned[i]), rtol=0, atol=1e-12)
    obs = rng.normal(0, 1, (B, 2))
    sp, fb = policy.params.startup, policy.params.env.feedback
    a5 = ns.startup_a5_lanes(sp, fb, obs)
    for i in range(B):
        assert a5[i] == pytest.approx(nc.startup_a5(sp, fb, obs[i]), abs=1e-15)


@pytest.mark.parametrize("per_lane", [True, False])
def test_lane_batch_follows_native_env(policy, per_lane):
    # 3 lanes (switches at steps 5, 13, never) over 60 steps: settle, ramp and the learner with noise
    res = ns.check_env(policy, steps=60, per_lane=per_lane)
    assert max(res["errors"].values()) < ns.ENV_TOL, res  # measured: arrays 0.0, per lane 7e-12 (f_z)
    assert res["fell_mismatch"] == 0
    assert res["lane_spread"] > 1e-4  # the lanes really differ, so mixing them up would show


def test_ended_lanes_reset_in_place(policy):
    batch = ns.LaneBatch(policy, 2, np.random.default_rng(3), walk_steps=3)
    batch.switch_step = np.array([0, 2])  # lane 0 learns from step 0 and ends at step 3, lane 1 at step 5
    for _ in range(2):
        assert not batch.learning_step().any()
    ended = batch.learning_step()
    assert ended.tolist() == [True, False]
    fresh = nc.NativeEnv(policy)
    st = fresh.reset()
    np.testing.assert_array_equal(batch.qpos[0], fresh.data.qpos)
    np.testing.assert_array_equal(batch.f_z[0], st.f_z)
    np.testing.assert_array_equal(batch.z[:, 0], nc.cpg_init()[0])
    assert batch.t.tolist() == [0.0, pytest.approx(3 * 0.016)]
    assert batch.trial.tolist() == [1, 0] and batch.trial_step.tolist() == [0, 3]
    L = batch.learner
    assert not L.has_prev[0] and L.has_prev[1]
    assert np.all(L.e_c[0] == 0) and np.abs(L.e_c[1]).max() > 0  # fresh traces only where ended
    assert np.abs(L.w_c[0]).max() > 0  # the weights learned in the ended trial carry over
    assert batch.switch_step[0] != 0  # a new switch time was drawn: settle + ramp + U(2, 4) s
    draws = batch.draw_switch_steps(2000)
    assert round(3.3 / 0.016) <= draws.min() <= 210 and 327 <= draws.max() <= round(5.3 / 0.016)
    for _ in range(2):
        batch.learning_step()
    assert batch.trial.tolist() == [1, 1]


def test_tiny_benchmark_through_worker_processes(policy_path):
    row = ns.run_config(policy_path, workers=1, lanes_per_worker=2, steps=20, warmup=2)
    for key in ("wall_s", "lane_steps_per_s", "physics_steps_per_s", "realtime_x_per_lane", "worker_seconds_max"):
        assert math.isfinite(row[key]) and row[key] > 0, key
    assert row["lanes"] == 2 and row["steps"] == 20 and row["finite"]
    assert row["lane_steps_min"] == row["lane_steps_max"] == 22  # every lane advanced warmup + steps
    assert row["t_since_reset_mean_s"] == pytest.approx(22 * 0.016)  # and its physics with it
    assert row["lane_steps_per_s"] == pytest.approx(2 * 20 / row["wall_s"])
    assert row["realtime_x_per_lane"] == pytest.approx(row["lane_steps_per_s"] / 2 * 0.016)
    assert row["cpu_count"] >= 1 and row["mujoco"]
    assert "| 1 | 2 | 2 | 20 |" in ns.markdown_table([row])


def test_worker_failure_is_reported_not_hung(tmp_path):
    with pytest.raises(RuntimeError, match="no such policy file"):
        ns.run_config(tmp_path / "missing.npz", workers=1, lanes_per_worker=1, steps=1, timeout_s=120)


def test_roll_pitch_lanes_equal_the_slope_rotation():
    # NativeEnv.roll_pitch's R_y(-slope) xmat, on tilted frames and a sloped floor (the benchmark's
    # lanes walk on the level, so check_env alone would not see a wrong slope term)
    rng = np.random.default_rng(3)
    xmat = np.stack([nc._rz(a) @ nc._rx(b) @ nc._ry(c) for a, b, c in rng.uniform(-0.6, 0.6, (6, 3))])
    for slope in (0.0, 0.1, -0.25):
        roll, pitch = ns.roll_pitch_lanes(slope, xmat.reshape(-1, 9))
        r = nc._ry(-np.float64(slope)) @ xmat
        np.testing.assert_allclose(roll, np.arctan2(r[:, 2, 1], r[:, 2, 2]), rtol=0, atol=1e-14)
        np.testing.assert_allclose(pitch, np.arcsin(-r[:, 2, 0]), rtol=0, atol=1e-14)


def test_per_lane_cpg_and_legs_equal_numpy_controller(policy):
    # lane_substeps' float pieces against numpy_controller's, on random states and on a curved
    # mapper (R_desired 0.5 m: yawed feet and eq 12's shift, which the benchmark's straight lanes lack)
    rng = np.random.default_rng(5)
    P = policy.params
    b = ns.LaneBatch(policy, 1, rng)
    k, W = b.k, nc.weight_matrix(P.env.cpg)
    for _ in range(5):
        z, zp, a1, a5 = rng.normal(0, 0.5, 6), rng.normal(0, 0.5, 6), rng.normal(), rng.normal()
        z2, zp2 = ns.cpg_euler(k, z.tolist(), zp.tolist(), a1, a5)
        a = nc.feedback_vector(a1, a5)
        for _ in range(k.cpg_substeps):
            z, zp = nc.cpg_step(P.env.cpg, W, z, zp, a, k.cpg_dt)
        np.testing.assert_allclose(z2, z, rtol=0, atol=1e-14)
        np.testing.assert_allclose(zp2, zp, rtol=0, atol=1e-14)
    fields = {f: getattr(P.env.mapper, f) for f in P.env.mapper.fields}
    for R in (float(P.env.mapper.R_desired), 0.5, -0.8):
        mp = SimpleNamespace(**{**fields, "R_desired": R})
        kR = k._replace(kappa=float(1.0 / np.float64(R)))
        for dq_z, dq_x in rng.uniform(-1, 1, (4, 2)):
            want = nc.ik(b.kin, nc.foot_targets(mp, dq_z, dq_x))
            got = ns.leg_angles(kR, 0, dq_z, dq_x) + ns.leg_angles(kR, 1, dq_z, dq_x)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    xmat = np.stack([nc._rz(a) @ nc._rx(c) @ nc._ry(d) for a, c, d in rng.uniform(-0.6, 0.6, (4, 3))])
    for slope in (0.0, 0.1, -0.25):
        ks = k._replace(sin_slope=math.sin(slope), cos_slope=math.cos(slope))
        want = ns.roll_pitch_lanes(slope, xmat.reshape(-1, 9))[0]
        np.testing.assert_allclose([ns.lane_roll(ks, x.ravel().tolist()) for x in xmat], want, rtol=0, atol=1e-14)


def test_lane_batch_picks_its_path_by_lanes_per_worker(policy):
    rng = np.random.default_rng(0)
    assert ns.LaneBatch(policy, ns.SCALAR_MAX_LANES, rng).per_lane
    assert not ns.LaneBatch(policy, ns.SCALAR_MAX_LANES + 1, rng).per_lane
    assert not ns.LaneBatch(policy, 1, rng, per_lane=False).per_lane


def test_a_non_finite_update_is_discarded_and_marks_the_lane_diverged(policy):
    batch = ns.LaneBatch(policy, 2, np.random.default_rng(4))
    batch.switch_step = np.array([0, 0])  # both learn from the first step
    w_mu, w_c = batch.learner.w_mu.copy(), batch.learner.w_c.copy()
    w_mu[1] = np.inf  # lane 1's mean turns non-finite: its update must be discarded
    batch.learner = batch.learner._replace(w_mu=w_mu)
    ended = batch.learning_step()
    assert ended.tolist() == [False, True] and batch.diverged.tolist() == [False, True]
    assert batch.n_falls.tolist() == [0, 1]  # the trial ended as a fall (trial.py)
    np.testing.assert_array_equal(batch.learner.w_c[1], w_c[1])  # lane 1 kept its weights, not the update's


def test_turning_walk_reward_velocity_follows_mjx(tmp_path):
    # v_x_stance (sec. 4.5's reward velocity, v_x_source = 1) of a turning lane (Table 2's mapper,
    # R = 0.5 m) against robot.step replaying the same a5 in MJX: the start-up controller drives
    # 150 steps (settle, ramp, walking), both LaneBatch paths
    from cpgjax import export, ngnet, reward, robot, startup, trial
    lp = trial.LaneParams(env=robot.env_params(R_desired=0.5, A_x=0.015, Y0_l=0.04, Y0_r=-0.04,
                                               lateral_correction=0.0),
                          learner=LP, reward=reward.reward_params(k_S=10.0, v_x_source=1.0),
                          startup=startup.startup_params(), trial=trial.trial_params(), net=ngnet.ngnet_grid())
    policy = nc.Policy.from_file(export.export_policy(tmp_path / "turn.npz", learner.init(lp.net), lp))
    runs = []
    for per_lane in (True, False):
        b = ns.LaneBatch(policy, 1, np.random.default_rng(0), per_lane=per_lane)
        b.switch_step = np.array([10**6])
        rows = []
        for _ in range(150):
            assert not b.learning_step()[0]
            rows.append((b.last_a5[0], b.v_x_stance[0], b.v_x[0]))
        runs.append(np.array(rows))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-9)
    a5, v_st, v_x = runs[0].T
    _, mx = robot.load_model()

    def body(s, a):
        s2 = robot.step(mx, lp.env, s, a)
        return s2, (s2.v_x_stance, s2.v_x)

    s0 = robot.reset(mx, lp.env, jax.random.PRNGKey(0))
    v_st_j, v_x_j = (np.asarray(x) for x in jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])(s0, jnp.asarray(a5, jnp.float32)))
    # measured: 0.0047 m/s at most over the first 100 steps (float32 MJX vs float64), against an
    # rms of 0.11 m/s while walking (steps 50-100); a sign or stance-foot error would be of that size
    assert np.abs(v_st[:100] - v_st_j[:100]).max() < 0.01
    assert np.sqrt(np.mean(v_st_j[50:100] ** 2)) > 0.05
    assert v_st[50:150].mean() == pytest.approx(v_st_j[50:150].mean(), abs=0.005)  # measured 0.074 both
    assert np.abs(v_x[:100] - v_x_j[:100]).max() < 2e-3
