"""cpgjax.robot in MJX: sign conventions of the sensors, stepping and walking (shortened), NaN
safety, and lanes with different parameters in one batch equal to the same lanes one by one.

Compiles once per function via module fixtures: reset, step, and a 1 s chunk (62 steps) with and
without vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import oscillator as osc
from cpgjax import robot, startup

CHUNK = 62  # learning steps per compiled chunk (0.992 s)


@pytest.fixture(scope="module")
def model():
    return robot.load_model()[1]


@pytest.fixture(scope="module")
def fns(model):
    reset = jax.jit(robot.reset)
    step = jax.jit(robot.step)

    def chunk(params, s_par, state):
        def body(st, _):
            a5 = startup.startup_a5(s_par, params.feedback, st.obs)
            st = robot.step(model, params, st, a5)
            rec = (
                st.h1,
                st.theta_roll,
                st.f_z,
                st.v_x,
                osc.pair_output(st.cpg),
                st.data.qpos,
                st.fell,
                st.nan,
                st.v_x_stance,
            )
            return st, rec

        return jax.lax.scan(body, state, None, length=CHUNK)

    return dict(
        reset=reset,
        step=step,
        chunk=jax.jit(chunk),
        vchunk=jax.jit(jax.vmap(chunk)),
        vreset=jax.jit(jax.vmap(robot.reset, in_axes=(None, 0, 0))),
    )


def f32(tree):
    """Parameters as float32 arrays (one jit signature for every call, whatever the values)."""
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), tree)


def run(fns, model, params, s_par, n_chunks, vmapped=False):
    params, s_par = f32(params), f32(s_par)
    keys = jax.random.PRNGKey(0)
    if vmapped:
        keys = jax.random.split(keys, jax.tree.leaves(params)[0].shape[0])
        state = fns["vreset"](model, params, keys)
    else:
        state = fns["reset"](model, params, keys)
    recs = []
    for _ in range(n_chunks):
        state, rec = (fns["vchunk"] if vmapped else fns["chunk"])(params, s_par, state)
        recs.append(rec)
    axis = 1 if vmapped else 0
    return state, [np.concatenate([np.asarray(r[i]) for r in recs], axis=axis) for i in range(len(recs[0]))]


def test_standing_forces_sum_to_the_weight(fns, model):
    p = f32(robot.env_params(settle_time=5.0))  # CPG outputs held at zero: standing still
    st = fns["reset"](model, p, jax.random.PRNGKey(0))
    for _ in range(20):
        st = fns["step"](model, p, st, 0.0)
    mg = float(robot.total_weight(model))
    assert float(st.f_z.sum()) == pytest.approx(mg, rel=0.02)
    assert float(st.f_z[0]) == pytest.approx(float(st.f_z[1]), rel=0.05)
    assert abs(float(st.theta_roll)) < 0.005 and abs(float(st.v_x)) < 0.005
    assert float(st.h1) == pytest.approx(0.272, abs=0.004)
    assert np.abs(np.asarray(st.obs)).max() < 0.05


def _with(st, **data_fields):
    return st._replace(data=st.data.replace(**data_fields))


def _quat_x(angle):
    return jnp.array([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0], jnp.float32)


def test_leaning_right_gives_positive_roll(fns, model):
    p = f32(robot.env_params(settle_time=5.0))
    st = fns["reset"](model, p, jax.random.PRNGKey(0))
    for angle in (0.1, -0.1):  # rotation about +x by +0.1: the right (-y) side goes down
        qpos = st.data.qpos.at[3:7].set(_quat_x(angle)).at[2].add(0.01)
        s1 = fns["step"](model, p, _with(st, qpos=qpos), 0.0)
        assert float(s1.theta_roll) == pytest.approx(angle, abs=0.02)
    # rolling right (positive rate about pelvis x) shows in the filtered gyro as obs[0] > 0
    qvel = st.data.qvel.at[3].set(0.5)
    s1 = fns["step"](model, p, _with(st, qvel=qvel), 0.0)
    assert float(s1.obs[0]) > 0.1


def test_more_load_on_the_right_foot_gives_larger_right_force(fns, model):
    p = f32(robot.env_params(settle_time=5.0))
    st = fns["reset"](model, p, jax.random.PRNGKey(0))
    for _ in range(10):
        st = fns["step"](model, p, st, 0.0)
    push = jnp.zeros_like(st.data.xfrc_applied).at[robot.FOOT_BODIES[1], 2].set(-30.0)  # 30 N down on the right foot
    s1 = st
    for _ in range(5):
        s1 = fns["step"](model, p, _with(s1, xfrc_applied=push), 0.0)
    assert float(s1.f_z[1] - s1.f_z[0]) == pytest.approx(30.0, abs=4.0)
    # and eq 14 then lengthens the right leg: a1 > 0
    a1 = robot.fb.a1_reflex(p.feedback, s1.f_z[1], s1.f_z[0], robot.total_weight(model), s1.theta_roll)
    assert float(a1) > 0.05


def test_forward_motion_gives_positive_v_x(fns, model):
    p = f32(robot.env_params(settle_time=5.0))
    st = fns["reset"](model, p, jax.random.PRNGKey(0))
    push = jnp.zeros_like(st.data.xfrc_applied).at[robot.PELVIS_BODY, 0].set(40.0)  # forward push
    s1 = fns["step"](model, p, _with(st, xfrc_applied=push), 0.0)
    s1 = fns["step"](model, p, s1, 0.0)
    assert float(s1.v_x) > 0.02
    assert float(s1.v_x) == pytest.approx(float(s1.data.qvel[0]), abs=0.05)


def test_slope_tilts_gravity_not_the_roll(fns, model):
    p = f32(robot.env_params(settle_time=5.0, slope=0.05))
    st = fns["reset"](model, p, jax.random.PRNGKey(0))
    for _ in range(10):
        st = fns["step"](model, p, st, 0.0)
    assert abs(float(st.theta_roll)) < 0.005
    # standing on an uphill slope, the normal forces carry mg cos(slope)
    assert float(st.f_z.sum()) == pytest.approx(float(robot.total_weight(model)) * np.cos(0.05), rel=0.02)


def test_nan_lane_is_flagged_and_made_safe(fns, model):
    p = f32(robot.env_params())
    st = fns["reset"](model, p, jax.random.PRNGKey(0))
    bad = _with(st, qvel=st.data.qvel.at[0].set(jnp.nan))
    s1 = fns["step"](model, p, bad, 0.0)
    assert bool(s1.nan) and bool(s1.fell)
    for leaf in jax.tree.leaves(s1):
        assert np.all(np.isfinite(np.asarray(leaf)))
    s2 = fns["step"](model, p, s1, 0.0)  # stepping the placeholder stays finite and flagged
    assert bool(s2.nan) and np.all(np.isfinite(np.asarray(s2.data.qpos)))


def test_steps_in_place_for_five_seconds(fns, model):
    p = robot.env_params(A_x=0.0)
    _, (h1, roll, f_z, v_x, dqz, qpos, fell, nan, _) = run(fns, model, p, startup.startup_params(k5=0.0), 5)
    assert not fell.any() and not nan.any()
    assert np.all(np.isfinite(qpos))
    t = (np.arange(len(h1)) + 1) * robot.LEARN_DT
    late = t > 2.5
    assert np.degrees(0.5 * (roll[late].max() - roll[late].min())) > 2.0  # it really rocks
    assert (f_z[late] < 1.0).any(axis=0).all()  # each foot leaves the floor
    up = t[1:][(dqz[:-1] < 0) & (dqz[1:] >= 0) & late[1:]]
    assert np.diff(up).mean() == pytest.approx(0.81, abs=0.05)  # entrained period (20 s run: 0.811 s)
    assert h1[late].min() > 0.26 and abs(qpos[-1, 0]) < 0.1


def test_walks_forward_with_the_startup_feedback(fns, model):
    p = robot.env_params()
    _, (h1, roll, f_z, v_x, dqz, qpos, fell, nan, v_st) = run(fns, model, p, startup.startup_params(k5=1.0), 5)
    assert not fell.any() and not nan.any()
    t = (np.arange(len(h1)) + 1) * robot.LEARN_DT
    k0 = np.argmax(t > 3.0)
    speed = (qpos[-1, 0] - qpos[k0, 0]) / (t[-1] - t[k0])
    assert speed > 0.06  # 20 s runs: 0.095 m/s
    assert v_x[k0:].mean() == pytest.approx(speed, rel=0.05)  # v_x is the per-step pelvis velocity
    # sec. 4.5's stance-foot speed relative to the pelvis agrees in sign and roughly in size
    assert v_st[k0:].mean() == pytest.approx(speed, abs=0.03)


def test_batch_of_different_lanes_equals_lanes_one_by_one(fns, model):
    lanes = [
        (robot.env_params(), 1.0),
        (robot.env_params(h_ER=0.1, slope=0.03, kp=80.0, R_desired=0.5), 2.0),
        (robot.env_params(A_x=0.0, h_VSR=1.2, gyro_cutoff=8.0, torque_limit=5.0), 0.0),
    ]
    P = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *[p for p, _ in lanes])
    S = startup.StartupParams(k5=jnp.array([k for _, k in lanes], jnp.float32))
    sb, recb = run(fns, model, P, S, 1, vmapped=True)
    for i, (p, k5) in enumerate(lanes):
        si, reci = run(fns, model, p, startup.StartupParams(k5=k5), 1)
        assert np.abs(recb[5][i] - reci[5]).max() < 1e-4  # qpos over the whole second
        assert np.abs(np.asarray(sb.cpg.z[i] - si.cpg.z)).max() < 1e-4
    # and the lanes really differ
    assert np.abs(recb[5][0, -1] - recb[5][1, -1]).max() > 1e-3


def test_env_params_routes_and_validates():
    p = robot.env_params(h_ER=0.3, slope=0.02, R_desired=0.5, tau_cpg=0.11)
    assert (p.feedback.h_ER, p.robot.slope, p.mapper.R_desired, p.cpg.tau_cpg) == (0.3, 0.02, 0.5, 0.11)
    assert (p.mapper.X0, p.mapper.Z0, p.feedback.h_VSR) == (robot.X0_MODEL, robot.Z0_MODEL, 1.8)
    with pytest.raises(ValueError, match="unknown"):
        robot.env_params(nonsense=1.0)
    with pytest.raises(ValueError, match="slope"):
        robot.env_params(slope=1.0)
    with pytest.raises(ValueError, match="gyro_cutoff"):
        robot.robot_params(gyro_cutoff=200.0)


def test_startup_feedback_is_saturated_and_signed():
    fp = robot.fb.feedback_params(a5_max=2.0)
    sp = startup.startup_params(k5=1.0)
    assert float(startup.startup_a5(sp, fp, jnp.array([0.01, 0.0]))) == pytest.approx(0.01, rel=1e-3)
    assert float(startup.startup_a5(sp, fp, jnp.array([-100.0, 0.0]))) == pytest.approx(-2.0, abs=0.03)
    assert float(startup.startup_a5(sp, fp, jnp.array([0.0, 5.0]))) == 0.0
    with pytest.raises(ValueError, match="k5"):
        startup.startup_params(k5=50.0)
