"""cpgjax/native: the kernel held to the JAX pieces function by function, one lane following the MJX
lane over its first 2 s, the protocol's stop rules and snapshots, seeding, and save/restore."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import export, feedback, kinematics, learner, mapper, native, ngnet, reward, robot, startup, trial
from cpgjax import oscillator as osc
from cpgjax.native import kernel as kn
from cpgjax.native.lane import CTR_DIVERGED, CTR_FALLS, CTR_STEP, CTR_SUCCESS, CTR_TRIAL, TRIAL_COLUMNS

LP = learner.kimura_params(rate_scale=0.1)


def lane_params(trial_kw=None, **env_kw):
    return trial.LaneParams(
        env=robot.env_params(**env_kw),
        learner=LP,
        reward=reward.reward_params(k_S=1.0),
        startup=startup.startup_params(),
        trial=trial.trial_params(**(trial_kw or {})),
        net=ngnet.ngnet_grid(),
    )


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    return export.policy_from_lane_params(tmp_path_factory.mktemp("nk") / "p.npz", lane_params())


# Short trials (the switch 0-0.5 s after the 1.3 s settle and ramp, then 0.5 s of walking) and tiny
# rules, so that a lane ends trials and stops within a few hundred steps.
SHORT = dict(
    switch_min=0.0,
    switch_max=0.5,
    walk_time=0.5,
    success_trials=2,
    trials_after_success=1,
    max_trials_without_success=4,
    snapshot_every=2,
)


@pytest.fixture(scope="module")
def short_policy(tmp_path_factory):
    return export.policy_from_lane_params(tmp_path_factory.mktemp("nk") / "short.npz", lane_params(SHORT))


# ----------------------------------------------------------------------------------------------
# the kernel against the JAX pieces
# ----------------------------------------------------------------------------------------------


def test_cpg_euler_follows_oscillator_step(policy):
    cp = robot.env_params().cpg
    rng = np.random.default_rng(1)
    a_seq = rng.normal(0.0, 0.5, (2000, 6)).astype(np.float32)  # 2 s
    _, q_jax = jax.jit(osc.rollout)(cp, osc.init_state(), jnp.asarray(a_seq), 1e-3)
    W = np.asarray(osc.weight_matrix(cp), np.float64)
    z, zp = native.lane.cpg_init()
    q = []
    for a in a_seq:
        kn.cpg_euler(
            W,
            float(cp.tau_cpg),
            float(cp.tau_prime_cpg),
            float(cp.c),
            float(cp.gamma),
            z,
            zp,
            a.astype(np.float64),
            1e-3,
            1,
        )
        q.append(np.maximum(z, 0.0))
    q_jax = np.asarray(q_jax)
    assert np.ptp(q_jax[:, 0] - q_jax[:, 1]) > 1.0  # it oscillates
    np.testing.assert_allclose(np.array(q), q_jax, rtol=0, atol=1e-5)
    z4, zp4 = native.lane.cpg_init()  # n steps in one call = n calls of one
    kn.cpg_euler(
        W, float(cp.tau_cpg), float(cp.tau_prime_cpg), float(cp.c), float(cp.gamma), z4, zp4, np.full(6, 0.3), 1e-3, 4
    )
    z1, zp1 = native.lane.cpg_init()
    for _ in range(4):
        kn.cpg_euler(
            W,
            float(cp.tau_cpg),
            float(cp.tau_prime_cpg),
            float(cp.c),
            float(cp.gamma),
            z1,
            zp1,
            np.full(6, 0.3),
            1e-3,
            1,
        )
    assert np.array_equal(z4, z1) and np.array_equal(zp4, zp1)


@pytest.mark.parametrize("R", [float("inf"), 0.3, -0.5])
def test_mapper_and_ik_follow_jax(policy, R):
    mp_j = mapper.mapper_params(R_desired=R, X0=-0.004, A_x=0.02)
    cst = policy_constants(policy, R_desired=R, X0=-0.004, A_x=0.02)
    f, ik_j = jax.jit(mapper.foot_targets), jax.jit(kinematics.ik)
    rng = np.random.default_rng(2)
    for dq_z, dq_x in rng.normal(0.0, 1.5, (30, 2)):
        got = np.array([kn.foot_pose(cst, s, dq_z, dq_x) for s in (0, 1)])
        want = np.asarray(f(mp_j, jnp.float32(dq_z), jnp.float32(dq_x)))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
        pose = got + rng.normal(0.0, [0.01, 0.01, 0.02, 0.2], (2, 4))  # yawed feet, some out of reach
        q = np.empty(12)
        for s in (0, 1):
            kn.leg_ik(cst, s, *pose[s], q, 6 * s)
        np.testing.assert_allclose(q, np.asarray(ik_j(jnp.asarray(pose, jnp.float32))), rtol=0, atol=5e-6)
        kn.leg_targets(cst, dq_z, dq_x, q)
        want = ik_j(f(mp_j, jnp.float32(dq_z), jnp.float32(dq_x)))
        np.testing.assert_allclose(q, np.asarray(want), rtol=0, atol=5e-6)


def policy_constants(policy, **mapper_kw):
    """The kernel constants of `policy` with the mapper's slots from mapper.mapper_params(**mapper_kw)."""
    mp = mapper.mapper_params(**mapper_kw)
    cst = native.Lane(policy, 0).cst.copy()
    for slot, v in (
        (kn.C_X0, mp.X0),
        (kn.C_Z0, mp.Z0),
        (kn.C_A_X, mp.A_x),
        (kn.C_A_Z, mp.A_z),
        (kn.C_Y0_L, mp.Y0_l),
        (kn.C_Y0_R, mp.Y0_r),
        (kn.C_KAPPA, 1.0 / np.float64(mp.R_desired)),
        (kn.C_LAT_CORR, mp.lateral_correction),
    ):
        cst[slot] = float(v)
    return cst


def test_basis_reflex_saturation_startup_reward_follow_jax(policy):
    net = ngnet.ngnet_grid()
    rng = np.random.default_rng(3)
    out = np.empty(225)
    lo, hi = policy.x_low, policy.x_high
    for x in rng.normal(0.0, 1.5, (50, 2)):  # many outside the [-2, 2]^2 box
        kn.basis(policy.net, lo[0], lo[1], hi[0], hi[1], x[0], x[1], out)
        np.testing.assert_allclose(out, np.asarray(ngnet.basis(net, jnp.asarray(x, jnp.float32))), atol=1e-6)
    fb, sp = robot.env_params().feedback, startup.startup_params(k5=1.7)
    rw = {src: reward.reward_params(k_S=3.0, v_x_source=src) for src in (0.0, 1.0)}
    cst = native.Lane(policy, 0).cst.copy()
    for f_r, f_l, roll, v, h1, v_x, v_st in rng.normal(0.0, [30.0, 30.0, 0.1, 3.0, 0.01, 0.1, 0.1], (30, 7)):
        assert kn.a1_reflex(float(fb.h_ER), float(fb.h_VSR), f_r, f_l, 68.6, roll) == pytest.approx(
            float(feedback.a1_reflex(fb, jnp.float32(f_r), jnp.float32(f_l), jnp.float32(68.6), jnp.float32(roll))),
            abs=1e-5,
        )
        assert kn.saturate(v, 2.0) == pytest.approx(float(feedback.saturate(jnp.float32(v), 2.0)), abs=1e-6)
        assert kn.startup_a5(1.7, float(fb.a5_max), v) == pytest.approx(
            float(startup.startup_a5(sp, fb, jnp.asarray([v, -v], jnp.float32))), abs=1e-6
        )
        h1 += 0.272
        for src, rp in rw.items():
            cst[kn.C_K_S], cst[kn.C_VX_SRC] = 3.0, src
            for fell in (False, True):
                want = float(reward.reward(rp, jnp.float32(h1), jnp.float32(v_x), fell, jnp.float32(v_st)))
                assert kn.reward(cst, h1, v_x, v_st, fell) == pytest.approx(want, abs=1e-6)
    for rule in (0.0, 1.0):
        cst[kn.C_FALL_RULE], cst[kn.C_FALL_R] = rule, -0.5
        rp = reward.reward_params(fall_reward=-0.5, fall_on_reward=rule)
        for r in (-0.7, -0.5, -0.4999, 0.2):
            assert kn.reward_fall(cst, r) == bool(reward.reward_fall(rp, jnp.float32(r)))


def test_learner_follows_jax_with_terminals(policy):
    K, steps = 225, 8
    rng = np.random.default_rng(0)
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731  (equal starting values)
    cst = native.Lane(policy, 0).cst
    lw, st = np.zeros((kn.N_LW, K)), np.zeros(kn.N_STATE)
    lw[kn.L_W_C], lw[kn.L_W_MU] = f32(rng.normal(0, 1, K)), f32(rng.normal(0, 1, K))
    lw[kn.L_E_C], lw[kn.L_E_MU] = f32(rng.normal(0, 0.1, K)), f32(rng.normal(0, 0.1, K))
    st[kn.S_W_SIGMA], st[kn.S_E_SIGMA] = f32(-1.0), f32(0.05)
    j32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    sj = learner.LearnerState(
        w_c=j32(lw[kn.L_W_C]),
        w_mu=j32(lw[kn.L_W_MU]),
        w_sigma=j32(-1.0),
        e_c=j32(lw[kn.L_E_C]),
        e_mu=j32(lw[kn.L_E_MU]),
        e_sigma=j32(0.05),
        b_prev=jnp.zeros(K, jnp.float32),
        has_prev=jnp.asarray(False),
        delta=j32(0),
    )
    j_act, j_upd = jax.jit(learner.act), jax.jit(learner.update)
    j_begin = jax.jit(learner.begin_trial_where)
    fields = {
        "w_c": lambda: lw[kn.L_W_C],
        "w_mu": lambda: lw[kn.L_W_MU],
        "w_sigma": lambda: st[kn.S_W_SIGMA],
        "e_c": lambda: lw[kn.L_E_C],
        "e_mu": lambda: lw[kn.L_E_MU],
        "e_sigma": lambda: st[kn.S_E_SIGMA],
        "b_prev": lambda: lw[kn.L_B_PREV],
        "has_prev": lambda: st[kn.S_HAS_PREV],
        "delta": lambda: st[kn.S_DELTA],
    }
    moved = 0.0
    for k in range(steps):
        b, b2 = (f32(rng.dirichlet(np.ones(K) * 0.3)) for _ in range(2))
        noise, r = f32(rng.normal()), f32(rng.normal())
        terminal = k in (3, 6)
        mu = kn.dot(lw[kn.L_W_MU], b)
        v = mu + kn.sigmoid(st[kn.S_W_SIGMA]) * noise  # eq 17 as kernel.act computes it
        w_before = lw[kn.L_W_MU].copy()
        kn.learner_act(cst, st, lw, b, v)
        kn.learner_update(cst, st, lw, kn.td_error(cst, st, lw, b2, r, terminal))
        moved = max(moved, np.abs(lw[kn.L_W_MU] - w_before).max())
        if terminal:
            kn.begin_trial(st, lw)
        sj, vj = j_act(LP, sj, jnp.asarray(b, jnp.float32), jnp.float32(noise))
        assert v == pytest.approx(float(vj), rel=1e-5, abs=1e-5)
        sj = j_begin(
            jnp.asarray(terminal), j_upd(LP, sj, jnp.asarray(b2, jnp.float32), jnp.float32(r), jnp.asarray(terminal))
        )
        for name, get in fields.items():
            want = np.asarray(getattr(sj, name), np.float64)
            np.testing.assert_allclose(get(), want, rtol=1e-4, atol=1e-4 * max(np.abs(want).max(), 1e-3), err_msg=name)
    assert moved > 1e-3  # the updates did something


def test_a_learner_whose_sigma_reaches_zero_diverges_instead_of_raising(policy):
    """eq 27 divides by sigma^2, sigma = sigmoid(w_sigma) (eq 33), which underflows to 0 below
    w_sigma of about -372 (sigma itself is 0 below about -745, as here); under numba's default
    error model that raised ZeroDivisionError inside a worker and ended the sweep. As in JAX, the
    traces become non-finite and the update is refused (update_finite): the lane stops as diverged."""
    K = 225
    cst = native.Lane(policy, 0).cst
    lw, st = np.zeros((kn.N_LW, K)), np.zeros(kn.N_STATE)
    st[kn.S_W_SIGMA] = -800.0
    b = np.full(K, 1.0 / K)
    assert kn.sigmoid(st[kn.S_W_SIGMA]) == 0.0
    kn.learner_act(cst, st, lw, b, 0.5)
    assert not np.isfinite(st[kn.S_E_SIGMA]) and not np.isfinite(lw[kn.L_E_MU]).any()
    assert not kn.update_finite(cst, st, lw, 1.0)


def test_max_delay_is_the_proxys():
    from cpgjax import proxy

    assert kn.MAX_DELAY == proxy.MAX_DELAY


@pytest.mark.parametrize("delay", [0, 1, 3, kn.MAX_DELAY])
def test_policy_input_and_its_ring_follow_jax(delay):
    """x_k = obs_{k - delay} (+ the step's noise) and the ring's push, against trial.policy_input
    and trial.push_input over 10 steps of a ring longer than the delay (as a batch's ring is)."""
    cst, st = np.zeros(kn.N_CONST), np.zeros(kn.N_STATE)
    cst[kn.C_OBS_DELAY] = delay
    sp = trial.sensor_params(obs_delay=delay)
    buf = jnp.zeros((kn.MAX_DELAY, 2), jnp.float32)
    rng = np.random.default_rng(5)
    for _ in range(10):
        obs = rng.normal(size=2).astype(np.float32)
        x_j = np.asarray(trial.policy_input(sp, buf, jnp.asarray(obs), jax.random.PRNGKey(0)))
        np.testing.assert_array_equal(kn.policy_input(cst, st, float(obs[0]), float(obs[1])), x_j)
        buf = trial.push_input(buf, jnp.asarray(obs))
        kn.push_input(cst, st, float(obs[0]), float(obs[1]))
        ring = st[kn.S_RING : kn.S_RING + 2 * delay].reshape(-1, 2)
        np.testing.assert_array_equal(ring, np.asarray(buf)[:delay])
    st[kn.S_XN], st[kn.S_XN + 1] = 0.25, -0.5  # the drawn noise is added as it is
    x0, x1 = kn.policy_input(cst, st, 1.0, 2.0)
    base = (1.0, 2.0) if delay == 0 else tuple(st[kn.S_RING + 2 * (delay - 1) : kn.S_RING + 2 * delay])
    assert (x0, x1) == (base[0] + 0.25, base[1] - 0.5)


def test_input_noise_draws_two_normals_per_step_only_where_asked(short_policy):
    """The lane's input noise: obs_noise n_k with n_k from the lane's generator; at obs_noise 0 the
    generator's stream is that of a lane without a sensor (the nominal lanes' numbers stay)."""
    quiet, plain = native.Lane(short_policy, seed=3, sensor=(0, 0.0)), native.Lane(short_policy, seed=3)
    assert quiet.run(150).records == plain.run(150).records
    noisy = native.Lane(short_policy, seed=3, sensor=(0, 0.03))
    g = native.lane_rng(3)
    g.uniform()  # the first trial's switch time
    n0 = 0.03 * g.standard_normal(2)
    assert np.array_equal(noisy.st[kn.S_XN : kn.S_XN + 2], n0)
    with pytest.raises(ValueError, match="sensor"):
        native.Lane(short_policy, seed=3, sensor=(kn.MAX_DELAY + 1, 0.0))


def test_startup_a5_of_the_kernel_drives_before_the_switch(policy):
    lane = native.Lane(policy, 0)
    lane.st[kn.S_NOISE] = 0.7
    kn.act(lane.cst, lane.st, lane.lw, lane.net, 0.4, -0.2, False)
    assert lane.st[kn.S_A5] == pytest.approx(
        float(startup.startup_a5(startup.startup_params(), robot.env_params().feedback, jnp.asarray([0.4, -0.2]))),
        abs=1e-6,
    )
    kn.act(lane.cst, lane.st, lane.lw, lane.net, 0.4, -0.2, True)  # w_mu = 0: mu = 0, a5 = g(sigma n)
    assert lane.st[kn.S_A5] == pytest.approx(kn.saturate(0.5 * lane.st[kn.S_NOISE], 2.0), abs=1e-12)


# ----------------------------------------------------------------------------------------------
# one lane end to end against the MJX lane
# ----------------------------------------------------------------------------------------------

E2E_STEPS = 125  # 2 s: settle, ramp, 0.4 s start-up walking, then 0.3 s of the learner (with updates)
TRACK_STEPS = 94  # 1.5 s over which the two trajectories are held together (float32 vs float64)


def _mjx_lane(mx, lp, key):
    """E2E_STEPS of one MJX lane from init_lane: (final state, (qpos[:7], CPG z, ended) per step).
    The input ring holds 2 steps whatever lp's delay (traced): one program for both delays."""
    s = trial.init_lane(mx, lp, key, n_delay=2)

    def body(s, _):
        s2, rec, _ = trial.advance(mx, lp, s)
        return s2, (s2.env.data.qpos[:7], s2.env.cpg.z, rec.ended)

    return jax.lax.scan(body, s, None, length=E2E_STEPS)


_mjx_lane_jit = jax.jit(_mjx_lane)


@pytest.mark.parametrize("delay", [0, 2])
def test_lane_follows_the_mjx_lane(tmp_path, delay):
    lp = lane_params(dict(switch_min=0.4, switch_max=0.4, noise_scale=0.0))._replace(
        sensor=trial.sensor_params(obs_delay=delay)
    )
    pol = export.policy_from_lane_params(tmp_path / "e2e.npz", lp)
    _, mx = robot.load_model()
    s_j, (qpos_j, z_j, ended_j) = _mjx_lane_jit(mx, lp, jax.random.PRNGKey(0))
    lane = native.Lane(pol, seed=0, sensor=(delay, 0.0))
    qpos_n, z_n = [], []
    for _ in range(E2E_STEPS):
        assert not lane.run(1).records
        qpos_n.append(lane.env.data.qpos[:7].copy())
        z_n.append(lane.st[kn.S_Z : kn.S_Z + 6].copy())
    assert not np.asarray(ended_j).any()
    assert int(lane.ctr[native.lane.CTR_SWITCH]) == int(s_j.switch_step) == round(1.7 / 0.016)
    qpos_j, qpos_n = np.asarray(qpos_j, np.float64), np.array(qpos_n)
    err = np.abs(qpos_n[:, :3] - qpos_j[:, :3])[:TRACK_STEPS]
    # measured at requirements.lock's mujoco 4.0.1 / mujoco-mjx 3.17.0 (float64 native vs float32
    # MJX) over the first 1.5 s: pelvis position within 0.27 mm (at the first contacts), CPG z within
    # 1.9e-3. The two then drift apart (1.9 s: 0.58 mm, z 5.6e-3; 2 s: z 1.7e-2). A wrong reflex
    # sign, ramp or IK is centimetres.
    # With a 2-step input delay (the delayed roll rate drives the start-up feedback) the rounding
    # grows faster: measured at mujoco 4.1.0, pelvis 0.28 mm, CPG z 4.2e-3, critic 2.2 %; the JAX
    # delay against a native one a step shorter or longer: pelvis 3.7 mm, z 0.14-0.15, critic 17-31 %.
    z_tol, wc_tol = (3e-3, 0.025) if delay == 0 else (1.5e-2, 0.08)
    assert err.max() < 5e-4, err.max()
    assert np.abs(np.array(z_n) - np.asarray(z_j))[:TRACK_STEPS].max() < z_tol
    assert np.ptp(qpos_j[:, 1]) > 3e-3  # it really steps sideways (the comparison is not of a standing robot)
    # the learner ran after the switch and learned the same: the critic within 1.8 % of its largest
    # weight at 2 s (at the pinned versions; 0.1 % at mujoco 4.1.0), where the trajectories have begun
    # to drift; the learner's equations are held to JAX exactly in test_learner_follows_jax_with_terminals
    w_c_j, w_mu_j = np.asarray(s_j.learner.w_c), np.asarray(s_j.learner.w_mu)
    assert np.abs(w_c_j).max() > 1e-4
    np.testing.assert_allclose(lane.lw[kn.L_W_C], w_c_j, rtol=0, atol=wc_tol * np.abs(w_c_j).max())
    # without noise v = mu: the mean's gradient (v - mu) b / sigma^2 is 0 on both sides
    np.testing.assert_array_equal(lane.lw[kn.L_W_MU], 0.0)
    assert not np.asarray(w_mu_j).any()


def test_the_papers_fall_rule_ends_the_trial_alike_on_both_engines(tmp_path):
    # reward.fall_on_reward = 1 (sec. 4.2: a trial ends where r <= fall_reward). With k_S = 10 and
    # fall_reward = -0.12, eq 29's r of this lane crosses it at its 4th step (the settle's dip:
    # measured r = 0.035, 0.023, -0.087, -0.152, ...); with the robot's rule alone it walks on.
    # The same program as test_lane_follows_the_mjx_lane (the same shapes): no new compile.
    rw = reward.reward_params(k_S=10.0, fall_reward=-0.12, fall_on_reward=1.0)
    lp = lane_params(dict(switch_min=0.4, switch_max=0.4, noise_scale=0.0))._replace(
        reward=rw, sensor=trial.sensor_params(obs_delay=0)
    )
    ends = {}
    for rule in (1.0, 0.0):
        lpr = lp._replace(reward=rw._replace(fall_on_reward=rule))
        lane = native.Lane(export.policy_from_lane_params(tmp_path / f"r{rule}.npz", lpr), seed=0)
        recs = [lane.run(1).records for _ in range(20)]
        ends[rule] = next((k for k, r in enumerate(recs) if r), None)
        if rule:
            assert recs[3][0][TRIAL_COLUMNS.index("fell")] == 1
    assert ends == {1.0: 3, 0.0: None}
    _, mx = robot.load_model()
    _, (_, _, ended_j) = _mjx_lane_jit(mx, lp, jax.random.PRNGKey(0))
    assert int(np.argmax(np.asarray(ended_j))) == 3 and bool(np.asarray(ended_j)[3])


# ----------------------------------------------------------------------------------------------
# protocol, seeding, state
# ----------------------------------------------------------------------------------------------


def _run_to_stop(lane, chunk=97):
    recs, snaps = [], []
    while not lane.stopped:
        r = lane.run(chunk)
        recs += r.records
        snaps += r.snapshots
    return recs, snaps


def test_lane_runs_to_its_stop_rule_with_records_and_snapshots(short_policy):
    lane = native.Lane(short_policy, seed=3, lane=7)
    recs, snaps = _run_to_stop(lane)
    assert len(recs[0]) == len(TRIAL_COLUMNS)
    ctr = lane.ctr
    n = int(ctr[CTR_TRIAL])
    assert [r[1] for r in recs] == list(range(1, n + 1)) and all(r[0] == 7 for r in recs)
    fell = [r[6] for r in recs]
    first = next((i + 1 for i in range(1, n) if not fell[i] and not fell[i - 1]), -1)
    assert int(ctr[CTR_SUCCESS]) == first
    assert n == (first + 1 if first >= 0 else 4)  # trials_after_success 1, max_trials_without_success 4
    assert int(ctr[CTR_FALLS]) == sum(fell) and recs[-1][2] == int(ctr[CTR_STEP])
    full = round(0.5 / 0.016) * 0.016
    for r in recs:
        assert (not r[6]) == (abs(r[4] - full) < 1e-9) and 1.3 - 1e-9 <= r[5] <= 1.8 + 0.016 and 0 < r[9] < 1
    assert [s.trial for s in snaps] == list(range(2, n + 1, 2))
    assert lane.run(10).steps == 0  # a stopped lane takes no step


def test_a_non_finite_update_is_discarded_and_the_lane_stops_diverged(tmp_path):
    pol = export.policy_from_lane_params(tmp_path / "d.npz", lane_params(dict(switch_min=0.0, switch_max=0.0)))
    lane = native.Lane(pol, seed=0)
    w_c = lane.lw[kn.L_W_C].copy()
    recs = lane.run(round(1.3 / 0.016)).records  # up to the switch
    assert not recs and not lane.stopped
    lane.lw[kn.L_W_MU, :] = np.inf  # v turns non-finite: the update must be discarded
    r = lane.run(5)
    assert r.steps == 1 and r.stopped and int(lane.ctr[CTR_DIVERGED]) == 1
    (rec,) = r.records
    assert rec[6] and rec[7]  # the trial ended as a non-finite fall
    assert np.array_equal(lane.lw[kn.L_W_C], w_c)  # the critic kept its weights, not the update's


def test_a_lanes_stream_follows_from_its_seed(short_policy):
    a, b, c = (native.Lane(short_policy, seed=s) for s in (5, 5, 6))
    ra, rb, rc = (x.run(600).records for x in (a, b, c))
    assert ra == rb and ra != rc
    want = np.random.Generator(np.random.PCG64(np.random.SeedSequence([5, native.LEARN_STREAM])))
    assert native.lane_rng(5).bit_generator.state == want.bit_generator.state


def test_save_and_restore_continue_bit_for_bit(short_policy):
    lane = native.Lane(short_policy, seed=11)
    lane.run(170)  # inside the second trial
    saved = lane.get_state()
    after = lane.run(330)
    assert after.records  # trials end (and the robot is reset) in the continued run
    other = native.Lane(short_policy, seed=99)  # another seed: everything comes from the state
    other.run(7)
    other.set_state(saved)
    again = other.run(330)
    assert again.records == after.records and again.steps == after.steps
    assert [s.trial for s in again.snapshots] == [s.trial for s in after.snapshots]
    s1, s2 = lane.get_state(), other.get_state()
    for k in ("physics", "st", "lw", "ctr"):
        assert np.array_equal(s1[k], s2[k]), k
    assert s1["rng"] == s2["rng"]
    with pytest.raises(ValueError, match="lw"):
        other.set_state({**saved, "lw": saved["lw"][:, :10]})


@pytest.mark.skipif(not kn.COMPILED, reason="numba is not installed: only the plain-Python kernel runs")
def test_the_plain_python_kernel_gives_the_compiled_numbers(short_policy, tmp_path):
    # the kernel without numba (NUMBA_DISABLE_JIT=1: every function runs as written) in a subprocess
    import os
    import subprocess
    import sys

    out = tmp_path / "plain.npy"
    code = (
        "import sys, numpy as np; from cpgjax import native;"
        f"ln = native.Lane(native.Policy.load({str(short_policy.path)!r}), seed=4); ln.run(200);"
        "np.save(sys.argv[1], np.concatenate([ln.st, ln.lw.ravel(), ln.get_state()['physics']]))"
    )
    subprocess.run(
        [sys.executable, "-c", code, str(out)],
        check=True,
        capture_output=True,
        env={**os.environ, "NUMBA_DISABLE_JIT": "1"},
    )
    ln = native.Lane(short_policy, seed=4)
    ln.run(200)
    mine = np.concatenate([ln.st, ln.lw.ravel(), ln.get_state()["physics"]])
    np.testing.assert_array_equal(np.load(out), mine)  # measured: bit-identical


def test_roll_pitch_on_a_slope_is_that_of_the_gravity_frame(policy):
    # R_y(-slope) R of robot._pelvis_rot_world, on tilted frames and a sloped floor
    def rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        return r

    cst = native.Lane(policy, 0).cst.copy()
    for a, b, c in np.random.default_rng(3).uniform(-0.6, 0.6, (6, 3)):
        R = rot(2, a) @ rot(0, b) @ rot(1, c)
        for slope in (0.0, 0.1, -0.25):
            cst[kn.C_SIN_SLOPE], cst[kn.C_COS_SLOPE] = np.sin(slope), np.cos(slope)
            g = rot(1, -slope) @ R
            roll, pitch = kn.roll_pitch(cst, R.ravel())
            assert roll == pytest.approx(np.arctan2(g[2, 1], g[2, 2]), abs=1e-14)
            assert pitch == pytest.approx(np.arcsin(-g[2, 0]), abs=1e-14)


def test_an_ended_trial_resets_the_robot_and_the_traces_in_place(short_policy):
    from cpgjax import numpy_controller as nc

    lane = native.Lane(short_policy, seed=2)
    while not (recs := lane.run(1).records):
        pass
    fresh = nc.NativeEnv(short_policy)
    st = fresh.reset()
    np.testing.assert_array_equal(lane.env.data.qpos, fresh.data.qpos)
    np.testing.assert_array_equal(lane.st[kn.S_F_L : kn.S_F_R + 1], st.f_z)
    np.testing.assert_array_equal(lane.st[kn.S_Z : kn.S_Z + 6], native.lane.cpg_init()[0])
    assert lane.st[kn.S_T] == 0.0 and lane.st[kn.S_RET] == 0.0 and lane.st[kn.S_HAS_PREV] == 0.0
    assert not lane.lw[[kn.L_E_C, kn.L_E_MU, kn.L_B_PREV]].any() and lane.st[kn.S_E_SIGMA] == 0.0
    assert np.abs(lane.lw[kn.L_W_C]).max() > 0  # the weights learned in the ended trial carry over
    assert int(lane.ctr[CTR_TRIAL]) == 1 and int(lane.ctr[native.lane.CTR_TRIAL_STEP]) == 0
    assert round(1.3 / 0.016) <= int(lane.ctr[native.lane.CTR_SWITCH]) <= round(1.8 / 0.016)  # a new draw
    assert recs[0][1] == 1


def test_native_env_replays_a_lanes_robot(policy):
    # numpy_controller.NativeEnv (deployment) and Lane (learning) step the same robot
    from cpgjax import numpy_controller as nc

    lane = native.Lane(policy, seed=8)
    lane.ctr[native.lane.CTR_SWITCH] = 90  # the noisy learner drives from step 90
    env = nc.NativeEnv(policy)
    env.reset()
    for _ in range(120):
        lane.run(1)
        st = env.step(lane.st[kn.S_A5])
        np.testing.assert_array_equal(env.data.qpos, lane.env.data.qpos)
        np.testing.assert_array_equal(st.obs, lane.st[kn.S_FILT : kn.S_FILT + 2])
    assert np.abs(lane.lw[kn.L_W_MU]).max() > 0  # the learner did drive and learn


def test_turning_walk_reward_velocity_follows_mjx(tmp_path):
    # v_x_stance (sec. 4.5's reward velocity, v_x_source = 1) of a turning lane (Table 2's mapper,
    # R = 0.5 m) against robot.step replaying the same a5 in MJX: the start-up controller drives
    # 150 steps (settle, ramp, walking)
    lp = trial.LaneParams(
        env=robot.env_params(R_desired=0.5, A_x=0.015, Y0_l=0.04, Y0_r=-0.04, lateral_correction=0.0),
        learner=LP,
        reward=reward.reward_params(k_S=10.0, v_x_source=1.0),
        startup=startup.startup_params(),
        trial=trial.trial_params(),
        net=ngnet.ngnet_grid(),
    )
    lane = native.Lane(export.policy_from_lane_params(tmp_path / "turn.npz", lp), seed=0)
    lane.ctr[native.lane.CTR_SWITCH] = 10**6
    rows = []
    for _ in range(150):
        assert not lane.run(1).records
        rows.append((lane.st[kn.S_A5], lane.st[kn.S_V_X_ST], lane.st[kn.S_V_X]))
    a5, v_st, v_x = np.array(rows).T
    _, mx = robot.load_model()

    def body(s, a):
        s2 = robot.step(mx, lp.env, s, a)
        return s2, (s2.v_x_stance, s2.v_x)

    s0 = jax.jit(robot.reset)(mx, lp.env, jax.random.PRNGKey(0))  # eagerly: hundreds of op compiles
    scan = jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])
    v_st_j, v_x_j = (np.asarray(x) for x in scan(s0, jnp.asarray(a5, jnp.float32)))
    # measured: 0.0047 m/s at most over the first 100 steps (float32 MJX vs float64), against an
    # rms of 0.11 m/s while walking (steps 50-100); a sign or stance-foot error would be of that size
    assert np.abs(v_st[:100] - v_st_j[:100]).max() < 0.01
    assert np.sqrt(np.mean(v_st_j[50:100] ** 2)) > 0.05
    assert v_st[50:150].mean() == pytest.approx(v_st_j[50:150].mean(), abs=0.005)  # measured 0.074 both
    assert np.abs(v_x[:100] - v_x_j[:100]).max() < 2e-3
