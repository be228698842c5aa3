"""mjcf/qrio_like.xml: loads, and has the size, masses, contacts and options the spec asks for."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cpgjax import kinematics as K
from cpgjax import robot


@pytest.fixture(scope="module")
def models():
    return robot.load_model()


@pytest.fixture(scope="module")
def stance(models):
    """Native MuJoCo data at the nominal stance of robot.reset (pelvis at Z0, legs at the IK)."""
    m, _ = models
    d = mujoco.MjData(m)
    p = robot.env_params()
    pose = jnp.array([[p.mapper.X0, p.mapper.Y0_l, p.mapper.Z0, 0.0], [p.mapper.X0, p.mapper.Y0_r, p.mapper.Z0, 0.0]])
    d.qpos[:3] = [0.0, 0.0, p.mapper.Z0]
    d.qpos[3:7] = [1, 0, 0, 0]
    d.qpos[7:] = np.asarray(K.ik(pose))
    mujoco.mj_forward(m, d)
    return m, d


def test_loads_with_the_expected_structure(models):
    m, mx = models
    assert (m.nq, m.nv, m.nu) == (19, 18, 12)
    assert m.opt.timestep == pytest.approx(robot.PHYSICS_DT)
    assert robot.N_SUBSTEPS * robot.PHYSICS_DT == pytest.approx(robot.LEARN_DT)
    assert robot.CPG_SUBSTEPS * robot.CPG_DT == pytest.approx(robot.PHYSICS_DT)
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and m.opt.iterations == 2
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    for name in ("trunk", "head", "arm_l", "arm_r"):  # upper body present, welded (no joints)
        assert m.body_jntnum[m.body(name).id] == 0


def test_total_mass_and_distribution(models):
    m, _ = models
    assert m.body_mass.sum() == pytest.approx(7.0, abs=1e-6)
    mass = {m.body(i).name: m.body_mass[i] for i in range(m.nbody)}
    leg_l = sum(v for k, v in mass.items() if k.endswith("_l") and k != "arm_l")
    leg_r = sum(v for k, v in mass.items() if k.endswith("_r") and k != "arm_r")
    assert leg_l == pytest.approx(1.10) and leg_r == pytest.approx(1.10)
    assert mass["pelvis"] + mass["trunk"] + mass["head"] + mass["arm_l"] + mass["arm_r"] == pytest.approx(4.80)


def test_height_and_pelvis_at_the_nominal_stance(stance):
    m, d = stance
    head = m.body("head").id
    top = d.xpos[head][2] + m.geom_size[m.body_geomadr[head], 0]
    assert top == pytest.approx(0.58, abs=0.005)
    assert d.xpos[robot.PELVIS_BODY][2] == pytest.approx(0.272)
    # the lowest sole sphere touches the floor: sole plane at z = 0
    sole = [m.geom(f"sole_{s}_{c}").id for s in "lr" for c in ("fl", "fr", "bl", "br")]
    bottoms = d.geom_xpos[sole, 2] - m.geom_size[sole, 0]
    assert np.abs(bottoms).max() < 1e-6
    # hips at y = +-0.04 (the paper's Y0) and each sole directly under its hip
    assert d.site_xpos[list(robot.SOLE_SITES), 1] == pytest.approx([0.04, -0.04], abs=1e-6)


def test_standing_centre_of_mass_is_over_mid_sole(stance):
    m, d = stance
    com = d.subtree_com[robot.PELVIS_BODY]
    mid_sole_x = d.site_xpos[list(robot.SOLE_SITES), 0].mean() + 0.01  # spheres span -0.045..+0.065
    assert com[0] == pytest.approx(mid_sole_x, abs=1e-3)
    assert com[1] == pytest.approx(0.0, abs=1e-9)


def test_only_the_eight_sole_spheres_can_touch(models):
    m, mx = models
    collide = [i for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
    names = sorted(m.geom(i).name for i in collide)
    assert names == sorted(["floor"] + [f"sole_{s}_{c}" for s in "lr" for c in ("fl", "fr", "bl", "br")])
    for i in collide:
        if m.geom(i).name != "floor":
            assert m.geom_type[i] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_size[i, 0] == pytest.approx(0.005)
    assert robot._contact_feet(m) == (0, 0, 0, 0, 1, 1, 1, 1)
    d = robot.mjx.make_data(mx)
    assert d._impl.contact.geom.shape[0] == 8  # MJX allocates exactly 8 contacts


def test_sole_spheres_sit_at_the_sole_corners(models):
    m, _ = models
    for s in "lr":
        pos = np.array([m.geom(f"sole_{s}_{c}").pos for c in ("fl", "fr", "bl", "br")])
        assert np.allclose(
            pos, [[0.065, 0.03, -0.03], [0.065, -0.03, -0.03], [-0.045, 0.03, -0.03], [-0.045, -0.03, -0.03]]
        )


def test_actuator_model(models):
    m, _ = models
    assert np.allclose(m.actuator_gainprm[:, 0], 100.0) and np.allclose(m.actuator_biasprm[:, 1:3], [-100.0, -2.0])
    assert np.allclose(m.actuator_forcerange, [[-6.0, 6.0]] * 12) and m.actuator_forcelimited.all()
    legs = slice(6, 18)
    assert np.allclose(m.dof_damping[legs], 0.05) and np.allclose(m.dof_frictionloss[legs], 0.05)
    assert np.allclose(m.dof_armature[legs], 0.01)
    rp = robot.robot_params()
    assert (rp.kp, rp.kv, rp.torque_limit) == (100.0, 2.0, 6.0)  # RobotParams defaults = the XML


def test_load_model_rejects_a_wrong_timestep(tmp_path):
    xml = robot.DEFAULT_XML.read_text().replace('timestep="0.004"', 'timestep="0.002"')
    (tmp_path / "bad.xml").write_text(xml)
    with pytest.raises(ValueError, match="timestep"):
        robot.load_model(tmp_path / "bad.xml")
    with pytest.raises(FileNotFoundError):
        robot.load_model(tmp_path / "missing.xml")
