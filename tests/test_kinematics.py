"""Analytic leg IK/FK of cpgjax.kinematics against itself and against MuJoCo's own kinematics."""

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cpgjax import kinematics as K
from cpgjax import robot


@pytest.fixture(scope="module")
def mj():
    m, _ = robot.load_model()
    return m, mujoco.MjData(m)


def _grid():
    """Reachable poses around the stance: both feet, x, y, leg length, yaw (the mapper's range and
    well beyond it: steps of +-0.04 m, lateral +-0.02 m, leg length 0.22-0.30 m, yaw +-0.4 rad)."""
    xs = (-0.04, -0.004, 0.04)
    dys = (-0.02, 0.0, 0.02)
    zs = (0.22, 0.26, 0.275, 0.30)
    yaws = (-0.4, 0.0, 0.4)
    poses = []
    for x, dy, z, yaw in itertools.product(xs, dys, zs, yaws):
        poses.append([[x, 0.04 + dy, z, yaw], [x + 0.01, -0.04 - dy, z - 0.01, -yaw]])
    return jnp.array(poses, jnp.float32)


def _mujoco_soles(mj, q):
    m, d = mj
    d.qpos[:] = 0
    d.qpos[3] = 1.0  # pelvis at the origin, upright: world frame = pelvis frame
    d.qpos[7:] = np.asarray(q, np.float64)
    mujoco.mj_kinematics(m, d)
    sites = list(robot.SOLE_SITES)
    return d.site_xpos[sites].copy(), d.site_xmat[sites].reshape(2, 3, 3).copy()


def test_geometry_constants_match_the_xml(mj):
    m, _ = mj
    assert np.allclose(m.body("hip_yaw_l").pos, [0, K.HIP_Y, -K.HIP_DROP])
    assert np.allclose(m.body("hip_yaw_r").pos, [0, -K.HIP_Y, -K.HIP_DROP])
    assert np.allclose(m.body("shank_l").pos, [0, 0, -K.L_THIGH])
    assert np.allclose(m.body("ankle_l").pos, [0, 0, -K.L_SHANK])
    assert np.allclose(m.site("sole_l").pos, [0, 0, -K.ANKLE_H])
    axes = [
        m.jnt_axis[m.joint(f"{j}_l").id]
        for j in ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
    ]
    assert np.allclose(axes, [[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [1, 0, 0]])
    # actuator i drives leg joint i (qpos 7 + i) in the order of kinematics.ik
    assert [int(m.jnt_qposadr[m.actuator_trnid[i, 0]]) for i in range(12)] == list(range(7, 19))
    names = [
        f"{j}_{s}" for s in "lr" for j in ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
    ]
    assert [m.joint(int(m.actuator_trnid[i, 0])).name for i in range(12)] == names


def test_fk_of_ik_returns_the_commanded_pose():
    poses = _grid()
    q = jax.vmap(K.ik)(poses)
    got = jax.vmap(K.foot_pose_of)(q)
    assert np.abs(np.asarray(got[..., :3] - poses[..., :3])).max() < 1e-4
    assert np.abs(np.asarray(got[..., 3] - poses[..., 3])).max() < 1e-4
    # sole parallel to the pelvis: R_foot = Rz(p_yaw) exactly
    _, r = jax.vmap(K.fk)(q)
    assert np.abs(np.asarray(r - K._rz(poses[..., 3]))).max() < 1e-5


def test_ik_agrees_with_mujoco_forward_kinematics(mj):
    poses = _grid()[::7]
    q = np.asarray(jax.vmap(K.ik)(poses))
    for pose, qi in zip(np.asarray(poses), q):
        pos, mat = _mujoco_soles(mj, qi)
        target = np.stack([pose[:, 0], pose[:, 1], -pose[:, 2]], -1)
        assert np.abs(pos - target).max() < 1e-4
        assert np.abs(mat - np.asarray(K._rz(jnp.asarray(pose[:, 3])))).max() < 1e-5


def test_stance_pose_is_within_joint_ranges(mj):
    m, _ = mj
    q = np.asarray(K.ik(jnp.array([[-0.004, 0.04, 0.272, 0.0], [-0.004, -0.04, 0.272, 0.0]])))
    lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
    assert np.all(q >= lo) and np.all(q <= hi)
    assert q[3] == pytest.approx(1.140, abs=2e-3)  # knee bend at Z0 = 0.272 m


@pytest.mark.parametrize(
    "pose",
    [
        [[0.0, 0.04, 0.40, 0.0], [0.0, -0.04, 0.40, 0.0]],  # too long: beyond the straight leg
        [[0.0, 0.04, 0.05, 0.0], [0.0, -0.04, 0.05, 0.0]],  # too short: beyond the knee limit
        [[0.3, 0.04, 0.275, 0.2], [-0.3, -0.04, 0.275, 0.0]],  # far out of reach
        [[0.0, 0.04, -0.035, 0.0], [0.0, -0.04, -0.035, 0.0]],  # ankle exactly at the hip (d = 0)
    ],
)
def test_unreachable_poses_are_clamped_never_nan(pose):
    pose = jnp.array(pose, jnp.float32)
    q = K.ik(pose)
    assert np.all(np.isfinite(np.asarray(q)))
    knee = np.asarray(q).reshape(2, 6)[:, 3]
    assert np.all(knee >= K.KNEE_MIN - 1e-5) and np.all(knee <= K.KNEE_MAX + 1e-5)
    # the clamped ankle lies on the hip-ankle line at the reachable distance, foot orientation kept
    sole, r = K.fk(q)
    ankle = sole + jnp.array([0.0, 0.0, K.ANKLE_H])
    d = np.linalg.norm(np.asarray(K.hip_points() - ankle), axis=-1)
    assert np.all(d >= K.D_MIN - 1e-4) and np.all(d <= K.D_MAX + 1e-4)
    assert np.abs(np.asarray(r - K._rz(pose[:, 3]))).max() < 1e-5


def test_ik_is_jittable_and_vmappable():
    poses = _grid()
    a = jax.jit(jax.vmap(K.ik))(poses)
    b = jnp.stack([K.ik(p) for p in poses[:5]])
    assert np.allclose(np.asarray(a[:5]), np.asarray(b), atol=1e-6)
