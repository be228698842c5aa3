"""Analytic inverse and forward kinematics of the two 6-DoF legs of mjcf/qrio_like.xml.

Joint order per leg (and in the model's actuators, left leg first):
hip yaw (z), hip roll (x), hip pitch (y), knee (y), ankle pitch (y), ankle roll (x).
The three hip axes meet at the hip point, the two ankle axes at the ankle point, so the IK is
closed form (Kajita-style): knee from the hip-ankle distance, ankle roll and pitch from the
hip seen in the foot frame, hip yaw/roll/pitch from the remaining rotation.

Foot pose (README conventions): `(p_x, p_y, p_z, p_yaw)` of the sole reference point (on the sole
plane, under the ankle axis) in the pelvis frame, `p_z` the leg length positive down, the sole
kept parallel to the pelvis and yawed by `p_yaw` about the pelvis z axis. Rows `[left, right]`.

The geometry constants equal the numbers in the XML (tests/test_kinematics.py checks them
against MuJoCo's own forward kinematics).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

HIP_Y = 0.040  # m, lateral offset of each hip point from the pelvis mid-line (left +, right -)
HIP_DROP = 0.035  # m, hip points below the pelvis origin
L_THIGH = 0.120  # m, hip point to knee axis
L_SHANK = 0.120  # m, knee axis to ankle point
ANKLE_H = 0.035  # m, ankle point above the sole plane
KNEE_MIN = 0.05  # rad, smallest knee bend the IK returns (keeps away from the straight-leg singularity)
KNEE_MAX = 2.2  # rad, largest knee bend the IK returns (XML range is [0, 2.4])
LEG_SIGN = np.array([1.0, -1.0])  # [left, right]: sign of the hip's y offset

# reachable hip-to-ankle distance, from the knee limits (law of cosines), in float32 as the JAX core
# computes; NumPy, so that importing the package starts no JAX backend (a native worker process
# imports it, and on a GPU host each backend would claim most of the GPU's memory)
_f32 = np.float32
D_MAX = float(np.sqrt(_f32(L_THIGH**2 + L_SHANK**2) + _f32(2 * L_THIGH * L_SHANK) * np.cos(_f32(KNEE_MIN))))
D_MIN = float(np.sqrt(_f32(L_THIGH**2 + L_SHANK**2) + _f32(2 * L_THIGH * L_SHANK) * np.cos(_f32(KNEE_MAX))))


def _rx(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([o, z, z], -1), jnp.stack([z, c, -s], -1), jnp.stack([z, s, c], -1)], -2)


def _ry(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1), jnp.stack([-s, z, c], -1)], -2)


def _rz(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2)


def hip_points():
    """(2, 3) hip points [left, right] in the pelvis frame, m."""
    return jnp.stack([jnp.zeros(2), LEG_SIGN * HIP_Y, -HIP_DROP * jnp.ones(2)], -1)


def ik(foot_pose):
    """Joint angles that put each sole at `foot_pose`, sole parallel to the pelvis, yawed by p_yaw.

    foot_pose: (2, 4) rows [left, right], cols (p_x, p_y, p_z, p_yaw) in m, m, m (leg length,
    positive down), rad. Returns (12,) joint angles in rad, left leg then right leg, each in the
    order hip yaw, roll, pitch, knee, ankle pitch, roll.

    Unreachable poses are clamped: the hip-to-ankle distance is limited to [D_MIN, D_MAX] (knee in
    [KNEE_MIN, KNEE_MAX]) by moving the ankle along the hip-ankle line, the foot orientation is
    kept; the result is always finite.
    """
    foot_pose = jnp.asarray(foot_pose)
    p_yaw = foot_pose[:, 3]
    sole = jnp.stack([foot_pose[:, 0], foot_pose[:, 1], -foot_pose[:, 2]], -1)
    ankle = sole + jnp.array([0.0, 0.0, ANKLE_H])  # foot parallel to the pelvis: ankle straight above
    r = hip_points() - ankle  # ankle -> hip, pelvis frame
    rf = jnp.einsum("lji,lj->li", _rz(p_yaw), r)  # ... in the foot frame (R_foot^T r)
    d = jnp.linalg.norm(rf, axis=-1)
    d_c = jnp.clip(d, D_MIN, D_MAX)
    rf = rf * (d_c / jnp.maximum(d, 1e-9))[:, None]
    rf = jnp.where((d < 1e-9)[:, None], jnp.array([0.0, 0.0, D_MIN]), rf)
    cos_k = (d_c**2 - L_THIGH**2 - L_SHANK**2) / (2 * L_THIGH * L_SHANK)
    knee = jnp.arccos(jnp.clip(cos_k, -1.0, 1.0))
    ankle_roll = jnp.arctan2(rf[:, 1], rf[:, 2])
    w_z = jnp.sqrt(rf[:, 1] ** 2 + rf[:, 2] ** 2)
    # hip as seen from the ankle, after undoing ankle roll: atan2(u_x, u_z) - ankle_pitch = atan2(w_x, w_z)
    u_x = -L_THIGH * jnp.sin(knee)
    u_z = L_THIGH * jnp.cos(knee) + L_SHANK
    ankle_pitch = jnp.arctan2(u_x, u_z) - jnp.arctan2(rf[:, 0], w_z)
    # hip rotation R_hip = Rz(yaw) Rx(roll) Ry(pitch) = R_foot Rx(-ankle_roll) Ry(-(ankle_pitch + knee))
    rh = _rz(p_yaw) @ _rx(-ankle_roll) @ _ry(-(ankle_pitch + knee))
    hip_roll = jnp.arcsin(jnp.clip(rh[:, 2, 1], -1.0, 1.0))
    hip_pitch = jnp.arctan2(-rh[:, 2, 0], rh[:, 2, 2])
    hip_yaw = jnp.arctan2(-rh[:, 0, 1], rh[:, 1, 1])
    q = jnp.stack([hip_yaw, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll], -1)
    return q.reshape(12)


def fk(q):
    """Sole reference points and foot rotations of joint angles `q` (12,) [left 6, right 6], rad.

    Returns (sole (2, 3) in m, R_foot (2, 3, 3)), both in the pelvis frame; sole is the sole-plane
    point under the ankle axis (so `-sole[:, 2]` is the leg length p_z).
    """
    q = jnp.asarray(q).reshape(2, 6)
    rh = _rz(q[:, 0]) @ _rx(q[:, 1]) @ _ry(q[:, 2])
    down = jnp.array([0.0, 0.0, -1.0])
    knee = hip_points() + jnp.einsum("lij,j->li", rh, L_THIGH * down)
    r_shank = rh @ _ry(q[:, 3])
    ankle = knee + jnp.einsum("lij,j->li", r_shank, L_SHANK * down)
    r_foot = r_shank @ _ry(q[:, 4]) @ _rx(q[:, 5])
    sole = ankle + jnp.einsum("lij,j->li", r_foot, ANKLE_H * down)
    return sole, r_foot


def foot_pose_of(q):
    """(2, 4) foot pose (p_x, p_y, p_z, p_yaw) of joint angles q (12,), from fk (yaw of the sole)."""
    sole, r_foot = fk(q)
    yaw = jnp.arctan2(r_foot[:, 1, 0], r_foot[:, 0, 0])
    return jnp.stack([sole[:, 0], sole[:, 1], -sole[:, 2], yaw], -1)
