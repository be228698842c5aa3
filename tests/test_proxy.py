"""The hardware-proxy model (cpgjax/proxy.py): differs from the nominal model exactly as documented,
keeps its shapes (one compiled program serves both), and the nominal ProxyParams change nothing."""

import jax
import mujoco
import numpy as np
import pytest

from cpgjax import kinematics, mapper, proxy, robot


@pytest.fixture(scope="module")
def nominal():
    m, mx = robot.load_model()
    return m, mx, robot.env_params()


def _colliding(m):
    return np.nonzero((m.geom_contype | m.geom_conaffinity) > 0)[0]


def test_nominal_proxy_changes_nothing(nominal):
    m, _, env = nominal
    s = proxy.apply_proxy(m, env, proxy.nominal_proxy())
    for name in (
        "body_mass",
        "body_inertia",
        "body_ipos",
        "dof_frictionloss",
        "dof_damping",
        "geom_friction",
        "geom_solref",
        "geom_solimp",
        "body_subtreemass",
    ):
        np.testing.assert_allclose(getattr(s.mj_model, name), getattr(m, name), rtol=0, atol=1e-12, err_msg=name)
    assert s.env == env
    assert (s.obs_delay, s.obs_noise) == (0, 0.0)


def test_default_proxy_is_as_documented(nominal):
    m, mx, env = nominal
    p = proxy.proxy_params()
    s = proxy.apply_proxy(m, env, p)
    mp = s.mj_model
    trunk = m.body("trunk").id
    # mass: trunk x 1.05 (2.4 -> 2.52 kg), 7.00 -> 7.12 kg in all; the pelvis COM 10 mm forward
    np.testing.assert_allclose(mp.body_mass[trunk], 2.52, rtol=1e-12)
    np.testing.assert_allclose(mp.body_mass.sum(), 7.12, rtol=1e-12)
    np.testing.assert_allclose(mp.body_subtreemass[1], 7.12, rtol=1e-12)  # derived constants recomputed
    pelvis = m.body("pelvis").id
    np.testing.assert_allclose(mp.body_ipos[pelvis, 0] - m.body_ipos[pelvis, 0], 0.01, atol=1e-12)
    np.testing.assert_allclose(mp.body_ipos[trunk], m.body_ipos[trunk])
    np.testing.assert_allclose(mp.body_inertia[trunk], 1.05 * m.body_inertia[trunk], rtol=1e-12)
    # gear-head friction x 1.5 on the 12 leg joints only
    np.testing.assert_allclose(mp.dof_frictionloss[6:], 0.075, rtol=1e-12)
    np.testing.assert_allclose(mp.dof_damping[6:], 0.075, rtol=1e-12)
    np.testing.assert_allclose(mp.dof_frictionloss[:6], m.dof_frictionloss[:6])
    # carpet: friction 0.6, solref (0.1, 1.5), solimp dmin 0.8 on the floor and the 8 sole spheres
    col = _colliding(m)
    assert len(col) == 9
    np.testing.assert_allclose(mp.geom_friction[col, 0], 0.6)
    np.testing.assert_allclose(mp.geom_solref[col], [[0.1, 1.5]] * 9)
    np.testing.assert_allclose(mp.geom_solimp[col, :2], [[0.8, 0.95]] * 9)
    # the nominal model is not modified in place
    assert m.geom_friction[col[0], 0] == 1.0 and abs(m.body_mass.sum() - 7.0) < 1e-12
    # per-lane parameters and the controller's input corruption
    assert float(s.env.robot.torque_limit) == 4.8 and float(s.env.robot.gyro_cutoff) == 10.0
    assert float(env.robot.torque_limit) == 6.0
    assert (s.obs_delay, s.obs_noise) == (1, 0.03)
    # same shapes and tree structure as the nominal mjx.Model: the same compiled rollout serves both
    assert jax.tree.structure(s.model) == jax.tree.structure(mx)
    assert [np.shape(a) for a in jax.tree.leaves(s.model)] == [np.shape(a) for a in jax.tree.leaves(mx)]


def _standing_height(m, env, seconds=0.6):
    """Pelvis height after standing still (servos holding the nominal stance) in native MuJoCo."""
    q = np.asarray(kinematics.ik(mapper.foot_targets(env.mapper, 0.0, 0.0)), np.float64)
    d = mujoco.MjData(m)
    d.qpos[:3] = (0, 0, float(env.mapper.Z0))
    d.qpos[3:7] = (1, 0, 0, 0)
    d.qpos[7:] = q
    d.ctrl[:] = q
    for _ in range(int(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
    return float(d.qpos[2])


def test_carpet_is_softer(nominal):
    """The carpet-like floor sinks the standing robot deeper: measured 0.27049 m nominal vs 0.26831 m
    on the proxy (2.2 mm more sink: solref 0.1 s is 25x softer, and the robot 1.7 % heavier)."""
    m, _, env = nominal
    h_nom = _standing_height(m, env)
    h_prx = _standing_height(proxy.proxy_mj_model(m, proxy.proxy_params()), env)
    sink = h_nom - h_prx
    np.testing.assert_allclose(sink, 0.00218, atol=0.0003)


@pytest.mark.parametrize(
    "kw,name",
    [
        (dict(friction=0.0), "friction"),
        (dict(torque_limit=-1.0), "torque_limit"),
        (dict(gyro_delay=8), "gyro_delay"),
        (dict(gyro_delay=1.5), "gyro_delay"),
        (dict(solref_timeconst=0.004), "solref_timeconst"),
        (dict(gyro_noise=float("nan")), "gyro_noise"),
        (dict(bogus=1.0), "bogus"),
    ],
)
def test_invalid_proxy_params_raise(kw, name):
    with pytest.raises(ValueError, match=name):
        proxy.proxy_params(**kw)
