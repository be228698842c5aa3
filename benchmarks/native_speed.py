"""The native alternative of issue 6: the controller and the Kimura learner in NumPy, driving native
MuJoCo (not MJX) over many lanes on all host CPU cores, timed in lane-learning-steps per second.

    python benchmarks/native_speed.py --lanes-per-worker 1,8,64 --workers 1,2,16 --steps 200 --json out.json
    python benchmarks/native_speed.py --check        # fidelity checks only (NumPy vs JAX learner, vs NativeEnv)

Layout. W worker processes (`multiprocessing`, spawn) each hold B lanes (`LaneBatch`): one
`mujoco.MjModel` and B `mujoco.MjData`, and NumPy arrays with a lane axis for everything else --
CPG state z, z' (6, B) (lane axis last so `numpy_controller.cpg_step` runs on all lanes as it is),
gyro filter (B, 3), foot forces (B, 2), learner weights and traces (B, K) with K = 225 (the 15 x 15
NGnet of `ngnet.ngnet_grid()`), and the trial counters (B,). One learning step of a worker:

1. NGnet basis of all lanes' observations (`numpy_controller.basis`, (B, K)); the Kimura act
   (`act`: v = mu + sigma n, eq 17; traces, eqs 23, 27) and saturation (eq 15) for all lanes; the
   start-up controller's a5 for lanes before their switch;
2. 4 physics steps of 4 ms, each: eq 14 reflex, eq 13 feedback vector, 4 CPG Euler steps of 1 ms
   (eqs 1-3), ramp, mapper (eqs 4-12) and IK, servo targets -> `mujoco.mj_step` -> read qpos,
   qvel, pelvis xmat, sole normal forces, gyro low-pass. Up to SCALAR_MAX_LANES lanes per worker
   each lane runs these in Python floats (`lane_substeps`: `cpg_euler`, `leg_angles`), where
   NumPy's per-call cost would dominate. Beyond that they run for all lanes at once on arrays
   (`numpy_controller.cpg_step`, `ik_lanes`), with a Python loop over lanes only around `mj_step`
   and the sole-force reader (`sole_forces`, Python floats on both paths);
3. roll/pitch, v_x, h1, the fall and non-finite tests, reward (eq 29), the Kimura update (`update`:
   TD error eq 22, weights eqs 24, 28) for all lanes, committed where the lane is past its switch;
4. trial bookkeeping, and in-place reset (`mj_resetData` + stance + `mj_forward`) of the lanes
   whose trial ended (fall or 20 s after the switch), with fresh traces and a new switch time.

The timed part is N = `--steps` learning steps after `--warmup` (default 100) untimed ones, from
a barrier that all workers pass after loading the model and warming up to the last worker's
result; process start, model load and warm-up are excluded. lane_steps_per_s = W * B * N / wall;
realtime_x_per_lane = (lane_steps_per_s / (W * B)) * 0.016 s. Each worker is single-threaded
(BLAS thread counts set to 1 in the workers' environment unless already set), so W workers use W
cores. All lanes start together, so after the default warm-up (past the 1.3 s settle and ramp) a
window of a few hundred steps is start-up walking for most lanes (the switch comes at 3.3-5.3 s):
the per-step work is the same either side of the switch (the learner's act and update run for every
lane every step, as under vmap), and trial resets, one per trial, cost about one physics step.

The parent process writes the lane parameters as a cpgjax-policy file with JAX
(`write_benchmark_policy`, JAX_PLATFORMS=cpu unless set) and runs `--check` with JAX; the workers
read that file with numpy_controller and never import JAX.

What is the same as the JAX pipeline (cpgjax/trial.py `advance` + cpgjax/robot.py `step`, vmapped
in cpgjax/batch.py):

- the controller: `numpy_controller`'s CPG, reflex, feedback vector, saturation, mapper, basis and
  model set-up (`NativeEnv`'s MjModel with the lane's slope, kp, kv, torque limit; its mg, gyro
  filter gain and CPG weights), all validated against MJX in tests/test_export.py; `ik_lanes` is
  `numpy_controller.ik` with a lane axis, and `lane_substeps` the same steps in Python floats
  (`--check` and the tests compare them);
- the physics: the same MJCF (the policy file embeds mjcf/qrio_like.xml), timestep 4 ms, Newton,
  2 iterations -- native MuJoCo in float64 where MJX is float32, listing only active contacts;
- the learner: eqs 16-28 with cpgjax/learner.py's discretisation and order (act on x_k, physics,
  update with x_{k+1}; the fall step terminal with V = terminal_value; traces zeroed at each trial
  start), `rate_scale` = 0.1 as in sweeps/table1_straight.toml, k_S = 1 (its kS1 experiment);
  `--check` compares the NumPy learner with cpgjax.learner to float32 tolerance;
- the protocol: settle + ramp + U(2, 4) s start-up walking, then the learner for 20 s or to a fall
  (trial.py's defaults); the learner's act and update are computed for every lane every step and
  committed only after the switch, as under vmap; a non-finite update is discarded and ends the
  trial as a fall;
- the reward's velocity (eq 29): the pelvis v_x, or for the turning walk (v_x_source = 1) the
  stance sole's velocity relative to the pelvis, `v_x_stance`, both as robot.step computes them.

What differs (on purpose, all cheap next to the physics):

- randomness from one NumPy generator per worker (normal exploration noise, uniform switch
  times), not the JAX per-lane fold_in keys: statistically, not sample-for-sample, the same;
- no success/stop rule, no policy snapshot ring, no per-step trial records or host-side logging,
  no freezing of stopped lanes (nothing stops in a benchmark of hundreds of steps); the counters
  kept are trial, step, ret, speed, streak, falls and diverged. benchmarks/native_protocol.py runs
  a sweep's lanes to trial.py's success and stop rules on this LaneBatch;
- no pushes (xfrc_applied);
- a lane whose physics went non-finite is simply reset with the others that ended (MJX substitutes
  placeholder data first); native MuJoCo may itself reset such a lane with a warning;
- the NumPy code runs in float64.

`--check` (and tests/test_native_speed.py): the NumPy learner against cpgjax.learner over act ->
update -> begin_trial cycles with terminals (measured max relative error 3e-7, float32 rounding),
and a 3-lane LaneBatch over 150 learning steps (600 physics steps: settle, ramp, start-up walk,
two lanes under the noisy learner) against NativeEnv replaying each lane's a5, on both paths
(measured over 60 steps: the array path bit-identical in qpos, qvel, obs, f_z, roll, v_x; the
per-lane path within 7e-12 N in f_z and 5e-14 elsewhere, rounding of another order of operations).
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import queue as queue_mod
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from cpgjax import numpy_controller as nc

LEARN_DT = 0.016  # s, one learning step (cpgjax.robot.LEARN_DT); checked against the policy file
BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# ----------------------------------------------------------------------------------------------
# Kimura actor-critic in NumPy, lane axis first (cpgjax/learner.py, eqs 16-28)
# ----------------------------------------------------------------------------------------------

class LearnerArrays(NamedTuple):
    """cpgjax.learner.LearnerState with a leading lane axis (float64; B lanes, K basis functions).

    w_c, w_mu (B, K): critic and policy-mean weights (eqs 30, 32). w_sigma (B,): spread weight
    (eq 33). e_c, e_mu (B, K), e_sigma (B,): eligibility traces (eqs 23, 27). b_prev (B, K): basis
    of the previous step. has_prev (B,) bool. delta (B,): last TD error (0 where none).
    """

    w_c: np.ndarray
    w_mu: np.ndarray
    w_sigma: np.ndarray
    e_c: np.ndarray
    e_mu: np.ndarray
    e_sigma: np.ndarray
    b_prev: np.ndarray
    has_prev: np.ndarray
    delta: np.ndarray


def learner_init(n_lanes: int, K: int, w_sigma0: float = 0.0) -> LearnerArrays:
    """learner.init for B lanes: zero weights and traces, w_sigma = w_sigma0, no previous step."""
    zK, z = np.zeros((n_lanes, K)), np.zeros(n_lanes)
    return LearnerArrays(w_c=zK, w_mu=zK.copy(), w_sigma=np.full(n_lanes, float(w_sigma0)), e_c=zK.copy(),
                         e_mu=zK.copy(), e_sigma=z, b_prev=zK.copy(), has_prev=np.zeros(n_lanes, bool),
                         delta=z.copy())


def begin_trial_where(done: np.ndarray, s: LearnerArrays) -> LearnerArrays:
    """learner.begin_trial on the lanes where `done` (B,) is true: zero traces, b_prev, has_prev, delta."""
    fresh = s._replace(e_c=np.zeros_like(s.e_c), e_mu=np.zeros_like(s.e_mu), e_sigma=np.zeros_like(s.e_sigma),
                       b_prev=np.zeros_like(s.b_prev), has_prev=np.zeros_like(s.has_prev),
                       delta=np.zeros_like(s.delta))
    return where_lanes(done, fresh, s)


def where_lanes(cond: np.ndarray, a: LearnerArrays, b: LearnerArrays) -> LearnerArrays:
    """Per lane: `a` where cond (B,) else `b` (jnp.where over the tree)."""
    cond = np.asarray(cond, bool)
    return LearnerArrays(*(np.where(cond.reshape(cond.shape + (1,) * (x.ndim - 1)), x, y) for x, y in zip(a, b)))


def policy_sigma(w_sigma):
    """sigma = 1 / (1 + exp(-w_sigma)) (eq 33)."""
    return 1.0 / (1.0 + np.exp(-w_sigma))


def act(lp, s: LearnerArrays, b: np.ndarray, noise: np.ndarray) -> tuple[LearnerArrays, np.ndarray]:
    """learner.act for all lanes: v = mu(x) + sigma n (eq 17), then this step's gradients into the
    traces (eqs 23, 27), b stored as b_prev, has_prev set.

    lp: KimuraParams-like (attributes dt, kappa_c, kappa_mu, kappa_sigma). b (B, K) basis b(x_k).
    noise (B,) n_k ~ N(0, 1). Returns (state, v (B,)), v before the saturation of eq 15.
    """
    mu = np.sum(s.w_mu * b, axis=-1)  # eq 32
    sigma = policy_sigma(s.w_sigma)
    v = mu + sigma * noise  # eq 17
    g_mu = ((v - mu) / sigma**2)[..., None] * b
    g_sigma = ((v - mu) ** 2 - sigma**2) / sigma**2 * (1.0 - sigma)
    dt = lp.dt
    return s._replace(
        e_c=(1.0 - dt / lp.kappa_c) * s.e_c + dt * b,                       # eq 23
        e_mu=(1.0 - dt / lp.kappa_mu) * s.e_mu + dt * g_mu,                 # eq 27 (mu)
        e_sigma=(1.0 - dt / lp.kappa_sigma) * s.e_sigma + dt * g_sigma,     # eq 27 (sigma)
        b_prev=b, has_prev=np.ones_like(s.has_prev)), v


def update(lp, s: LearnerArrays, b: np.ndarray, r: np.ndarray, terminal: np.ndarray) -> LearnerArrays:
    """learner.update for all lanes: the TD error of the move k-1 -> k (eq 22, backward Euler;
    V(x_k) = terminal_value where terminal) applied with the traces of step k-1 (eqs 24, 28).

    lp: KimuraParams-like (tau, alpha, beta_mu, beta_sigma, dt, rate_scale, terminal_value).
    b (B, K) basis b(x_k); r (B,) reward r_k; terminal (B,) bool. No change but delta = 0 where
    has_prev is false.
    """
    v_now = np.where(terminal, lp.terminal_value, np.sum(s.w_c * b, axis=-1))
    v_prev = np.sum(s.w_c * s.b_prev, axis=-1)
    delta = np.where(s.has_prev, r + ((1.0 - lp.dt / lp.tau) * v_now - v_prev) / lp.dt, 0.0)  # eq 22
    step = lp.dt * lp.rate_scale * delta
    return s._replace(
        w_c=s.w_c + (step * lp.alpha)[..., None] * s.e_c,                   # eq 24
        w_mu=s.w_mu + (step * lp.beta_mu)[..., None] * s.e_mu,              # eq 28 (mu)
        w_sigma=s.w_sigma + step * lp.beta_sigma * s.e_sigma,               # eq 28 (sigma)
        delta=delta)


# ----------------------------------------------------------------------------------------------
# lane-batched pieces that numpy_controller has only per lane
# ----------------------------------------------------------------------------------------------

def ik_lanes(kin: nc.Kinematics, foot_pose: np.ndarray) -> np.ndarray:
    """numpy_controller.ik with leading lane axes: foot poses (..., 2, 4) -> joint angles (..., 12).

    The same steps as numpy_controller.ik, with its rotation matrices multiplied out by hand (the
    hip frame R_z(yaw) R_x(-ankle_roll) R_y(-(ankle_pitch + knee)) enters only through five of its
    entries): at one or two lanes per worker the matrices' small-array NumPy calls were 38 % of a
    learning step (profile of 2026-12-13), and this benchmark is meant to give the native path its
    best, not to time NumPy's call overhead. tests/test_native_speed.py holds it to nc.ik (1e-12).
    """
    d_min, d_max = kin.reach()
    foot_pose = np.asarray(foot_pose, np.float64)
    lead = foot_pose.shape[:-2]
    yaw = foot_pose[..., 3]
    cy, sy = np.cos(yaw), np.sin(yaw)
    # hip - ankle in the world frame, the sole at -p_z (hips at (0, +-HIP_Y, -HIP_DROP))
    r_x = -foot_pose[..., 0]
    r_y = np.array([kin.HIP_Y, -kin.HIP_Y]) - foot_pose[..., 1]
    r_z = foot_pose[..., 2] - kin.ANKLE_H - kin.HIP_DROP
    # in the foot's yawed frame: R_z(yaw)^T r
    f_x, f_y, f_z = cy * r_x + sy * r_y, cy * r_y - sy * r_x, r_z
    d = np.sqrt(f_x * f_x + f_y * f_y + f_z * f_z)
    d_c = np.clip(d, d_min, d_max)
    scale = d_c / np.maximum(d, 1e-9)
    tiny = d < 1e-9
    f_x, f_y, f_z = (np.where(tiny, 0.0, f_x * scale), np.where(tiny, 0.0, f_y * scale),
                     np.where(tiny, d_min, f_z * scale))
    cos_k = (d_c**2 - kin.L_THIGH**2 - kin.L_SHANK**2) / (2 * kin.L_THIGH * kin.L_SHANK)
    knee = np.arccos(np.clip(cos_k, -1.0, 1.0))
    ankle_roll = np.arctan2(f_y, f_z)
    w_z = np.sqrt(f_y * f_y + f_z * f_z)
    ankle_pitch = (np.arctan2(-kin.L_THIGH * np.sin(knee), kin.L_THIGH * np.cos(knee) + kin.L_SHANK)
                   - np.arctan2(f_x, w_z))
    ca, sa = np.cos(-ankle_roll), np.sin(-ankle_roll)
    b = -(ankle_pitch + knee)
    cb, sb = np.cos(b), np.sin(b)
    # entries (2,1), (2,0), (2,2), (0,1), (1,1) of R_z(yaw) R_x(-ankle_roll) R_y(b)
    hip_roll = np.arcsin(np.clip(sa, -1.0, 1.0))
    hip_pitch = np.arctan2(ca * sb, ca * cb)
    hip_yaw = np.arctan2(sy * ca, cy * ca)
    return np.stack([hip_yaw, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll], -1).reshape(lead + (12,))


def startup_a5_lanes(sp, fb, obs: np.ndarray) -> np.ndarray:
    """numpy_controller.startup_a5 for obs (B, 2): a5 = a5_max g(k5 roll_rate / a5_max), (B,)."""
    return nc.saturate(sp.k5 * obs[:, 0] / fb.a5_max, fb.a5_max)


def roll_pitch_lanes(slope: float, xmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NativeEnv.roll_pitch for pelvis xmat (B, 9): (roll, pitch) (B,) wrt gravity, rad. Only the
    last row of R_y(-slope) xmat is needed: sin(slope) xmat row 0 + cos(slope) xmat row 2."""
    x = xmat.reshape(-1, 3, 3)
    row = np.sin(slope) * x[:, 0] + np.cos(slope) * x[:, 2]
    return np.arctan2(row[:, 1], row[:, 2]), np.arcsin(np.clip(-row[:, 0], -1.0, 1.0))


# ----------------------------------------------------------------------------------------------
# one lane's physics steps in Python floats (the per-lane path of LaneBatch.env_step)
# ----------------------------------------------------------------------------------------------

# Lanes per worker up to which LaneBatch steps each lane's controller in Python floats
# (`lane_substeps`) instead of on NumPy arrays with a lane axis. NumPy's cost per call (about 1 us)
# on arrays of 1-12 numbers dominates the array path at few lanes, and it shrinks as the lanes
# share each call. Measured side by side on the 2-core development VM (session 12, one worker,
# lane-steps/s, per-lane / array path, both with the float sole-force reader): 2.47 x at 1 lane,
# 1.9 x at 2, 1.58 x at 4, 1.26 x at 8, 0.91 x at 16, 0.92 x at 32, 0.85 x at 64, 0.77 x at 128.
SCALAR_MAX_LANES = 8


class LaneConstants(NamedTuple):
    """The parameters `lane_substeps` reads, as Python floats (one policy file's)."""

    n_substeps: int
    cpg_substeps: int
    physics_dt: float  # s
    cpg_dt: float  # s
    tau_cpg: float  # eq 1, s
    tau_prime_cpg: float  # eq 2, s
    c: float  # eq 1
    gamma: float  # eq 1
    w_pair: float  # eq 1's weights (numpy_controller.weight_matrix)
    w_quad: float
    w_ring: float
    h_ER: float  # eq 14
    h_VSR: float  # eq 14
    mg: float  # eq 14, N
    sin_slope: float  # of the floor's slope (NativeEnv.roll_pitch)
    cos_slope: float
    settle_time: float  # s, cpg_ramp
    ramp_time: float  # s, max(ramp_time, 1e-6) as cpg_ramp
    alpha: float  # gyro filter gain
    X0: float  # eqs 9-10, m
    Z0: float  # eqs 4-5, m
    A_x: float  # eq 8
    A_z: float  # eqs 4-5
    Y0: tuple  # (left, right), m
    kappa: float  # 1 / R_desired, 1/m
    lateral_correction: float  # eq 12
    HIP_Y: float  # the leg geometry of numpy_controller.Kinematics, m
    HIP_DROP: float
    L_THIGH: float
    L_SHANK: float
    ANKLE_H: float
    d_min: float  # Kinematics.reach, m
    d_max: float


def lane_constants(P, kin: nc.Kinematics, mg: float, alpha: float, n_substeps: int,
                   cpg_substeps: int, physics_dt: float, cpg_dt: float) -> LaneConstants:
    """LaneConstants of a policy file's parameters P and NativeEnv's kin, mg, alpha and steps."""
    cpg, mp_, fb, rp = P.env.cpg, P.env.mapper, P.env.feedback, P.env.robot
    d_min, d_max = kin.reach()
    return LaneConstants(
        n_substeps=int(n_substeps), cpg_substeps=int(cpg_substeps), physics_dt=float(physics_dt),
        cpg_dt=float(cpg_dt), tau_cpg=float(cpg.tau_cpg), tau_prime_cpg=float(cpg.tau_prime_cpg),
        c=float(cpg.c), gamma=float(cpg.gamma),
        w_pair=float(cpg.w_pair), w_quad=float(cpg.w_quad), w_ring=float(cpg.w_ring),
        h_ER=float(fb.h_ER), h_VSR=float(fb.h_VSR), mg=float(mg),
        sin_slope=float(np.sin(rp.slope)), cos_slope=float(np.cos(rp.slope)),
        settle_time=float(rp.settle_time), ramp_time=max(float(rp.ramp_time), 1e-6), alpha=float(alpha),
        X0=float(mp_.X0), Z0=float(mp_.Z0), A_x=float(mp_.A_x), A_z=float(mp_.A_z),
        Y0=(float(mp_.Y0_l), float(mp_.Y0_r)), kappa=float(1.0 / np.float64(mp_.R_desired)),
        lateral_correction=float(mp_.lateral_correction),
        HIP_Y=float(kin.HIP_Y), HIP_DROP=float(kin.HIP_DROP), L_THIGH=float(kin.L_THIGH),
        L_SHANK=float(kin.L_SHANK), ANKLE_H=float(kin.ANKLE_H), d_min=float(d_min), d_max=float(d_max))


def lane_roll(k: LaneConstants, x: list) -> float:
    """Pelvis roll wrt gravity, rad, from its xmat (9 floats): roll_pitch_lanes' roll."""
    return math.atan2(k.sin_slope * x[1] + k.cos_slope * x[7], k.sin_slope * x[2] + k.cos_slope * x[8])


def cpg_euler(k: LaneConstants, z: list, zp: list, a1: float, a5: float) -> tuple[list, list]:
    """k.cpg_substeps explicit-Euler steps of eqs 1-3 for one lane with feedback
    a = (a1, -a1, a1, -a1, a5, -a5) (eq 13): numpy_controller.cpg_step in Python floats, the
    inhibition W q written out (W[j, k] of numpy_controller.weight_matrix). z, zp: 6 floats each."""
    dt, tau, tau_p, c, g = k.cpg_dt, k.tau_cpg, k.tau_prime_cpg, k.c, k.gamma
    wp, wq, wr = k.w_pair, k.w_quad, k.w_ring
    z0, z1, z2, z3, z4, z5 = z
    p0, p1, p2, p3, p4, p5 = zp
    for _ in range(k.cpg_substeps):
        q0, q1, q2 = (z0 if z0 > 0.0 else 0.0), (z1 if z1 > 0.0 else 0.0), (z2 if z2 > 0.0 else 0.0)  # eq 3
        q3, q4, q5 = (z3 if z3 > 0.0 else 0.0), (z4 if z4 > 0.0 else 0.0), (z5 if z5 > 0.0 else 0.0)
        z0, z1, z2, z3, z4, z5 = (  # eq 1
            z0 + dt * ((-z0 - wp * q1 - g * p0 + c + a1) / tau),
            z1 + dt * ((-z1 - wp * q0 - g * p1 + c - a1) / tau),
            z2 + dt * ((-z2 - (wq * q3 + wr * q4) - g * p2 + c + a1) / tau),
            z3 + dt * ((-z3 - (wq * q2 + wr * q5) - g * p3 + c - a1) / tau),
            z4 + dt * ((-z4 - (wr * q3 + wq * q5) - g * p4 + c + a5) / tau),
            z5 + dt * ((-z5 - (wr * q2 + wq * q4) - g * p5 + c - a5) / tau))
        p0, p1, p2 = p0 + dt * ((-p0 + q0) / tau_p), p1 + dt * ((-p1 + q1) / tau_p), p2 + dt * ((-p2 + q2) / tau_p)  # eq 2
        p3, p4, p5 = p3 + dt * ((-p3 + q3) / tau_p), p4 + dt * ((-p4 + q4) / tau_p), p5 + dt * ((-p5 + q5) / tau_p)
    return [z0, z1, z2, z3, z4, z5], [p0, p1, p2, p3, p4, p5]


def leg_angles(k: LaneConstants, side: int, dq_z: float, dq_x: float) -> list:
    """The 6 joint angles of one leg (side 0 left, 1 right) for the mapper's inputs dq_z, dq_x:
    numpy_controller.foot_targets (eqs 4-12) then ik_lanes' steps, in Python floats."""
    sgn, Y0 = (-1.0, 1.0)[side], k.Y0[side]
    one_plus = 1.0 + k.kappa * Y0
    rho = k.kappa / one_plus
    p_z = k.Z0 + sgn * k.A_z * dq_z  # eqs 4-5
    d = sgn * (one_plus * k.A_x) * dq_x  # eq 8
    p_x = k.X0 + d  # eqs 9-10
    p_yaw = -d * rho  # eq 11
    half = 0.5 * p_yaw  # np.sinc(p_yaw / 2 pi) = sin(p_yaw / 2) / (p_yaw / 2)
    sinc = math.sin(half) / half if half != 0.0 else 1.0
    p_y = Y0 - k.lateral_correction * (0.5 * d * d * rho * sinc * sinc)  # eq 12
    cy, sy = math.cos(p_yaw), math.sin(p_yaw)
    r_x = -p_x
    r_y = (k.HIP_Y if side == 0 else -k.HIP_Y) - p_y
    r_z = p_z - k.ANKLE_H - k.HIP_DROP
    f_x, f_y, f_z = cy * r_x + sy * r_y, cy * r_y - sy * r_x, r_z
    dist = math.sqrt(f_x * f_x + f_y * f_y + f_z * f_z)
    d_c = min(max(dist, k.d_min), k.d_max)
    if dist < 1e-9:
        f_x, f_y, f_z = 0.0, 0.0, k.d_min
    else:
        scale = d_c / dist
        f_x, f_y, f_z = f_x * scale, f_y * scale, f_z * scale
    L1, L2 = k.L_THIGH, k.L_SHANK
    cos_k = (d_c * d_c - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    knee = math.acos(min(max(cos_k, -1.0), 1.0))
    ankle_roll = math.atan2(f_y, f_z)
    w_z = math.sqrt(f_y * f_y + f_z * f_z)
    ankle_pitch = math.atan2(-L1 * math.sin(knee), L1 * math.cos(knee) + L2) - math.atan2(f_x, w_z)
    ca, sa = math.cos(-ankle_roll), math.sin(-ankle_roll)
    b = -(ankle_pitch + knee)
    cb, sb = math.cos(b), math.sin(b)
    return [math.atan2(sy * ca, cy * ca), math.asin(min(max(sa, -1.0), 1.0)), math.atan2(ca * sb, ca * cb),
            knee, ankle_pitch, ankle_roll]


# ----------------------------------------------------------------------------------------------
# B lanes: environment, learner, protocol
# ----------------------------------------------------------------------------------------------

class LaneBatch:
    """B lanes of one policy file's parameters in one process (see the module docstring).

    policy: numpy_controller.Policy (parameters, NGnet layout, model XML). rng: NumPy Generator
    for the exploration noise, switch times and CPG reset noise. walk_steps: learning steps after
    the switch that end a fall-free trial (default round(trial.walk_time / dt), 1250 = 20 s).
    per_lane: step each lane's controller in Python floats (`lane_substeps`) rather than on arrays
    with a lane axis; None (default): when n_lanes <= SCALAR_MAX_LANES. The same numbers either way
    to rounding (tests/test_native_speed.py). record_trials: append one row per ended trial to
    `trial_rows`, the columns of cpgjax.batch.TRIAL_COLUMNS with trial.TrialRecord's meaning (lane
    is the index in this batch); off for the speed rows.

    Environment arrays after `reset_lanes` / `env_step` (meaning as numpy_controller.EnvState):
    z, z_prime (6, B); filt (B, 3) filtered gyro; f_z (B, 2) [left, right] N; qpos (B, nq),
    qvel (B, nv), xmat (B, 9) pelvis; roll, v_x, v_x_stance (the turning walk's reward velocity,
    robot.EnvState.v_x_stance; computed only where reward.v_x_source = 1, else 0), t (B,); fell,
    nan (B,) bool. Learner: `learner`
    (LearnerArrays). Protocol (B,): step, trial, trial_step, switch_step, ret, speed_sum, streak,
    n_falls, diverged (the learner's update turned non-finite at least once; as in trial.py the
    update was discarded and the trial ended as a fall); `last_a5` (B,) the a5 applied at the last step.
    """

    def __init__(self, policy: nc.Policy, n_lanes: int, rng: np.random.Generator, walk_steps: int | None = None,
                 per_lane: bool | None = None, record_trials: bool = False):
        if n_lanes < 1:
            raise ValueError(f"n_lanes must be >= 1, got {n_lanes}")
        P = policy.params
        ref = nc.NativeEnv(policy)  # builds and checks the lane's MjModel exactly as the NumPy controller does
        if abs(ref.learn_dt - LEARN_DT) > 1e-12 or abs(P.learner.dt - ref.learn_dt) > 1e-9:
            raise ValueError(f"learn_dt {ref.learn_dt} and learner.dt {P.learner.dt} must both be {LEARN_DT}")
        m = ref.model
        if m.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL or set(m.geom_condim.tolist()) != {3} or m.npair:
            raise ValueError("the sole normal forces are decoded for pyramidal cones with condim 3 only (4 rows"
                             " per contact), and no explicit contact pairs")
        self.policy, self.P, self.rng, self.B = policy, P, rng, int(n_lanes)
        self.model, self.kin, self.W, self.mg, self.alpha = m, ref.kin, ref.W, ref.mg, ref.alpha
        self.n_substeps, self.cpg_substeps = ref.n_substeps, ref.cpg_substeps
        self.physics_dt, self.cpg_dt, self.learn_dt = ref.physics_dt, ref.cpg_dt, ref.learn_dt
        self.pelvis = ref.pelvis
        self.sole_sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("sole_l", "sole_r")]
        if min(self.sole_sites) < 0:
            raise ValueError("the policy's model has no sites sole_l, sole_r (robot.SOLE_SITES)")
        self.per_lane = self.B <= SCALAR_MAX_LANES if per_lane is None else bool(per_lane)
        self.stance_velocity = float(P.reward.v_x_source) > 0.5  # reward.reward_velocity's choice
        self.k = lane_constants(P, ref.kin, ref.mg, ref.alpha, ref.n_substeps, ref.cpg_substeps,
                                ref.physics_dt, ref.cpg_dt)
        foot_of_geom = np.array([ref.feet.index(b) if b in ref.feet else -1 for b in m.geom_bodyid])
        # (ngeom, ngeom) nested lists: the sole (0 left, 1 right) of a contact between two geoms, -1 none
        self._foot_of_pair = np.maximum(foot_of_geom[:, None], foot_of_geom[None, :]).tolist()
        self.datas = [mujoco.MjData(m) for _ in range(self.B)]
        # per lane: (data, ctrl, qpos, qvel, pelvis xmat), views into the MjData buffers (fixed-size
        # fields; they never move), so the per-lane loop does no attribute look-ups for them
        self._lanes = [(d, d.ctrl, d.qpos, d.qvel, d.xmat[self.pelvis]) for d in self.datas]
        self.q_stand = nc.ik(self.kin, nc.foot_targets(P.env.mapper, 0.0, 0.0))  # robot.reset's stance
        self.walk_steps = int(round(P.trial.walk_time / P.learner.dt)) if walk_steps is None else int(walk_steps)
        B = self.B
        self.z, self.z_prime = np.zeros((6, B)), np.zeros((6, B))
        self.filt, self.f_z = np.zeros((B, 3)), np.zeros((B, 2))
        self.qpos, self.qvel, self.xmat = np.zeros((B, m.nq)), np.zeros((B, m.nv)), np.zeros((B, 9))
        self.roll, self.v_x, self.v_x_stance, self.t = np.zeros(B), np.zeros(B), np.zeros(B), np.zeros(B)
        self.fell, self.nan = np.zeros(B, bool), np.zeros(B, bool)
        K = policy.centres.shape[0]
        self.learner = learner_init(B, K, float(P.trial.w_sigma0))
        i0 = lambda: np.zeros(B, np.int64)  # noqa: E731
        self.step, self.trial, self.trial_step, self.streak, self.n_falls = i0(), i0(), i0(), i0(), i0()
        self.ret, self.speed_sum, self.last_a5 = np.zeros(B), np.zeros(B), np.zeros(B)
        self.diverged = np.zeros(B, bool)
        self.trial_rows: list[tuple] | None = [] if record_trials else None
        self.switch_step = self.draw_switch_steps(B)
        self.reset_lanes(np.arange(B))

    # sensors ----------------------------------------------------------------------------------
    def sole_forces(self, d: mujoco.MjData) -> tuple[float, float]:
        """(left, right) normal contact forces of one lane, N: a pyramidal contact's normal force is
        the sum of its 2 (condim - 1) = 4 pyramid rows' forces (what mj_contactForce decodes),
        summed per sole (a contact's sole: the foot body of either geom). In Python floats: it runs
        once per lane per physics step on both paths of env_step."""
        f = [0.0, 0.0]
        con, efc, foot_of_pair = d.contact, d.efc_force.tolist(), self._foot_of_pair
        for adr, (ga, gb) in zip(con.efc_address.tolist(), con.geom.tolist()):
            foot = foot_of_pair[ga][gb]
            if foot >= 0:
                f[foot] += efc[adr] + efc[adr + 1] + efc[adr + 2] + efc[adr + 3]
        return f[0], f[1]

    def _read(self, i: int) -> None:
        d, _, qpos, qvel, xmat = self._lanes[i]
        self.qpos[i] = qpos
        self.qvel[i] = qvel
        self.xmat[i] = xmat
        self.f_z[i] = self.sole_forces(d)

    @property
    def obs(self) -> np.ndarray:
        """(B, 2) filtered (roll rate, pitch rate), rad/s: the learner's x."""
        return self.filt[:, :2]

    # reset / step -----------------------------------------------------------------------------
    def draw_switch_steps(self, n: int) -> np.ndarray:
        """(n,) switch times in learning steps: settle + ramp + U(switch_min, switch_max) s (trial.py)."""
        tp, rp = self.P.trial, self.P.env.robot
        t = self.rng.uniform(tp.switch_min, tp.switch_max, n) + rp.settle_time + rp.ramp_time
        return np.round(t / self.P.learner.dt).astype(np.int64)

    def reset_lanes(self, idx: np.ndarray) -> None:
        """NativeEnv.reset on lanes idx (int array): standing stance, CPG at init (+ reset noise)."""
        idx = np.asarray(idx, np.int64)
        if idx.size == 0:
            return
        m, Z0 = self.model, self.P.env.mapper.Z0
        for i in idx:
            d = self.datas[i]
            mujoco.mj_resetData(m, d)
            d.qpos[:3] = (0.0, 0.0, Z0)
            d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
            d.qpos[7:19] = self.q_stand
            d.ctrl[:] = self.q_stand
            mujoco.mj_forward(m, d)
            self._read(i)
        z0, zp0 = nc.cpg_init()
        z = np.repeat(z0[:, None], idx.size, axis=1)
        noise = self.P.env.robot.reset_noise
        if noise > 0:
            z = z + noise * self.rng.standard_normal(z.shape)
        self.z[:, idx], self.z_prime[:, idx] = z, zp0[:, None]
        self.filt[idx] = 0.0
        self.roll[idx] = roll_pitch_lanes(self.P.env.robot.slope, self.xmat[idx])[0]
        self.v_x[idx], self.v_x_stance[idx], self.t[idx] = 0.0, 0.0, 0.0
        self.fell[idx], self.nan[idx] = False, False

    def lane_substeps(self, i: int, a5: float) -> None:
        """Lane i's n_substeps physics steps with feedback a5, the controller in Python floats: the
        same steps as env_step's array path (eqs 1-3, 13-14, cpg_ramp, leg_angles, mj_step, sole
        forces, gyro filter), then lane i's rows of the batch arrays written back."""
        k, m = self.k, self.model
        d, ctrl, qpos, qvel, xmat = self._lanes[i]
        z, zp = self.z[:, i].tolist(), self.z_prime[:, i].tolist()
        f_l, f_r = self.f_z[i].tolist()
        g0, g1, g2 = self.filt[i].tolist()
        t = float(self.t[i])
        for _ in range(k.n_substeps):
            a1 = k.h_ER * (f_r - f_l) / k.mg + k.h_VSR * lane_roll(k, xmat.tolist())  # eq 14
            z, zp = cpg_euler(k, z, zp, a1, a5)
            ramp = min(max((t + k.physics_dt - k.settle_time) / k.ramp_time, 0.0), 1.0)
            q = [v if v > 0.0 else 0.0 for v in z]
            dq_z, dq_x = ramp * (q[0] - q[1]), ramp * (q[4] - q[5])
            ctrl[:] = leg_angles(k, 0, dq_z, dq_x) + leg_angles(k, 1, dq_z, dq_x)
            mujoco.mj_step(m, d)
            f_l, f_r = self.sole_forces(d)
            v = qvel[3:6].tolist()
            g0, g1, g2 = g0 + k.alpha * (v[0] - g0), g1 + k.alpha * (v[1] - g1), g2 + k.alpha * (v[2] - g2)
            t += k.physics_dt
        self.z[:, i], self.z_prime[:, i] = z, zp
        self.f_z[i] = f_l, f_r
        self.filt[i] = g0, g1, g2
        self.t[i] = t
        self.qpos[i] = qpos
        self.qvel[i] = qvel
        self.xmat[i] = xmat

    def soles_in_pelvis(self) -> np.ndarray:
        """(B, 2, 3) sole reference points [left, right] in each lane's pelvis frame, m (robot._soles_in_pelvis)."""
        out = np.empty((self.B, 2, 3))
        for i, d in enumerate(self.datas):
            out[i] = (d.site_xpos[self.sole_sites] - d.xpos[self.pelvis]) @ d.xmat[self.pelvis].reshape(3, 3)
        return out

    def env_step(self, a5: np.ndarray) -> None:
        """NativeEnv.step for all lanes with feedback a5 (B,) (eq 15 applied): n_substeps physics
        steps, per lane in Python floats (`lane_substeps`) or on arrays with a lane axis (`per_lane`)."""
        p, rp, m = self.P.env, self.P.env.robot, self.model
        x0 = self.qpos[:, 0].copy()
        soles0 = self.soles_in_pelvis() if self.stance_velocity else None
        for i in range(self.B if self.per_lane else 0):
            self.lane_substeps(i, float(a5[i]))
        for _ in range(0 if self.per_lane else self.n_substeps):
            roll = roll_pitch_lanes(rp.slope, self.xmat)[0]
            a = nc.feedback_vector(nc.a1_reflex(p.feedback, self.f_z[:, 1], self.f_z[:, 0], self.mg, roll), a5)
            for _ in range(self.cpg_substeps):  # eqs 1-3 on (6, B)
                self.z, self.z_prime = nc.cpg_step(p.cpg, self.W, self.z, self.z_prime, a, self.cpg_dt)
            ramp = np.clip((self.t + self.physics_dt - rp.settle_time) / max(rp.ramp_time, 1e-6), 0.0, 1.0)
            q = np.maximum(self.z, 0.0)
            dq_z, dq_x = ramp * (q[0] - q[1]), ramp * (q[4] - q[5])
            q_des = ik_lanes(self.kin, nc.foot_targets(p.mapper, dq_z[:, None], dq_x[:, None]))  # (B, 12)
            for i, (d, ctrl, qpos, qvel, xmat) in enumerate(self._lanes):
                ctrl[:] = q_des[i]
                mujoco.mj_step(m, d)
                self.qpos[i] = qpos
                self.qvel[i] = qvel
                self.xmat[i] = xmat
                self.f_z[i] = self.sole_forces(d)
            self.filt += self.alpha * (self.qvel[:, 3:6] - self.filt)
            self.t += self.physics_dt
        self.v_x = (self.qpos[:, 0] - x0) / self.learn_dt
        if self.stance_velocity:
            stance = np.argmax(self.f_z, axis=1)  # robot.step: the foot with the larger f_z at the step's end
            lanes = np.arange(self.B)
            self.v_x_stance = -(self.soles_in_pelvis()[lanes, stance, 0] - soles0[lanes, stance, 0]) / self.learn_dt
        roll, pitch = roll_pitch_lanes(rp.slope, self.xmat)
        self.roll = roll
        finite = (np.isfinite(self.qpos).all(1) & np.isfinite(self.qvel).all(1) & np.isfinite(self.z).all(0))
        self.nan |= ~finite
        h1 = self.qpos[:, 2]
        with np.errstate(invalid="ignore"):
            self.fell |= (self.nan | (h1 < rp.fall_height) | (np.abs(roll) > rp.fall_tilt)
                          | (np.abs(pitch) > rp.fall_tilt))

    def learning_step(self) -> np.ndarray:
        """One 16 ms learning step of every lane (trial.advance + batch reset); returns `ended` (B,)."""
        P, pol = self.P, self.policy
        walking = self.trial_step >= self.switch_step
        learning = walking & (P.trial.use_policy > 0)
        commit = learning & (P.trial.learn > 0)

        obs = np.where(np.isfinite(self.obs), self.obs, 0.0)
        b = nc.basis(pol.centres, pol.scales, pol.x_low, pol.x_high, obs)
        noise = P.trial.noise_scale * self.rng.standard_normal(self.B)
        acted, v = act(P.learner, self.learner, b, noise)
        a5 = np.where(learning, nc.saturate(v, pol.a5_max), startup_a5_lanes(P.startup, P.env.feedback, obs))
        self.last_a5 = a5

        self.env_step(a5)
        obs2, h1 = self.obs, self.qpos[:, 2]
        nan = self.nan | ~np.isfinite(obs2).all(1) | ~np.isfinite(h1) | ~np.isfinite(self.v_x)
        fell = self.fell | nan
        v_x = np.where(np.isfinite(self.v_x), self.v_x, 0.0)
        v_st = np.where(np.isfinite(self.v_x_stance), self.v_x_stance, 0.0)
        rw = P.reward
        v_r = v_st if self.stance_velocity else v_x  # reward.reward_velocity (sec. 3.3, 4.5)
        r = np.where(fell, rw.fall_reward, rw.k_H * (h1 - rw.h_prime) + rw.k_S * v_r)  # eq 29

        b2 = nc.basis(pol.centres, pol.scales, pol.x_low, pol.x_high, np.where(np.isfinite(obs2), obs2, 0.0))
        upd = update(P.learner, acted, b2, r, fell)
        finite = (np.isfinite(upd.w_c).all(1) & np.isfinite(upd.w_mu).all(1) & np.isfinite(upd.w_sigma)
                  & np.isfinite(v))
        lrn = where_lanes(commit & finite, upd, self.learner)
        fell = fell | (commit & ~finite)
        self.diverged |= commit & ~finite

        self.step += 1
        trial_step = self.trial_step + 1
        ended = fell | (trial_step >= self.switch_step + self.walk_steps)
        ret = self.ret + np.where(walking, r, 0.0)
        speed_sum = self.speed_sum + np.where(walking, v_r, 0.0)
        self.ret = np.where(ended, 0.0, ret)
        self.speed_sum = np.where(ended, 0.0, speed_sum)
        self.trial += ended
        self.streak = np.where(ended, np.where(fell, 0, self.streak + 1), self.streak)
        self.n_falls += ended & fell
        idx = np.flatnonzero(ended)
        if idx.size and self.trial_rows is not None:
            self._record(idx, ret, speed_sum, trial_step, fell, nan | (commit & ~finite), lrn.w_sigma)
        self.learner = begin_trial_where(ended, lrn)
        self.trial_step = np.where(ended, 0, trial_step)
        if idx.size:
            self.switch_step[idx] = self.draw_switch_steps(idx.size)
            self.reset_lanes(idx)
        return ended

    def _record(self, idx, ret, speed_sum, trial_step, fell, nan, w_sigma) -> None:
        """Rows of the trials that ended at this step (lanes idx), as trial.py's TrialRecord."""
        dt = float(self.P.learner.dt)
        n_walk = np.maximum(trial_step - self.switch_step, 0)
        speed = np.where(n_walk > 0, speed_sum / np.maximum(n_walk, 1), 0.0)
        sigma = policy_sigma(w_sigma)
        for i in idx.tolist():
            self.trial_rows.append((i, int(self.trial[i]), int(self.step[i]), float(ret[i]), float(n_walk[i]) * dt,
                                    float(self.switch_step[i]) * dt, bool(fell[i]), bool(nan[i]),
                                    float(speed[i]), float(sigma[i])))


# ----------------------------------------------------------------------------------------------
# the policy file the workers read (JAX side, parent process only)
# ----------------------------------------------------------------------------------------------

def write_benchmark_policy(path) -> Path:
    """Write the benchmark's lane parameters as a cpgjax-policy file and return its path: the
    Table 1 sweep's lane (robot.env_params(), rate_scale 0.1, k_S 1, trial.py's protocol, the
    15 x 15 NGnet) with learner.init's weights. Imports JAX (the workers never do)."""
    from cpgjax import export, learner, ngnet, reward, robot, startup, trial

    lp = trial.LaneParams(env=robot.env_params(), learner=learner.kimura_params(rate_scale=0.1),
                          reward=reward.reward_params(k_S=1.0), startup=startup.startup_params(),
                          trial=trial.trial_params(), net=ngnet.ngnet_grid())
    return export.export_policy(path, learner.init(lp.net), lp, {"benchmark": "benchmarks/native_speed.py"})


# ----------------------------------------------------------------------------------------------
# workers and timing
# ----------------------------------------------------------------------------------------------

def _worker(rank: int, policy_path: str, n_lanes: int, steps: int, warmup: int, seed: int, barrier, out) -> None:
    """One worker: build B lanes, warm up, wait at the barrier, run `steps` learning steps, report."""
    try:
        batch = LaneBatch(nc.Policy.from_file(policy_path), n_lanes, np.random.default_rng([seed, rank]))
        for _ in range(warmup):
            batch.learning_step()
        barrier.wait(timeout=600)
        t0 = time.perf_counter()
        for _ in range(steps):
            batch.learning_step()
        seconds = time.perf_counter() - t0
        out.put({"rank": rank, "seconds": seconds, "n_substeps": batch.n_substeps,
                 "lane_steps": batch.step.tolist(), "t": batch.t.tolist(),
                 "trials_ended": int(batch.trial.sum()), "falls": int(batch.n_falls.sum()),
                 "finite": bool(np.isfinite(batch.qpos).all() and np.isfinite(batch.learner.w_mu).all())})
    except BaseException:  # noqa: BLE001 - report any failure to the parent, never hang it
        barrier.abort()
        out.put({"rank": rank, "error": traceback.format_exc()})


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_config(policy_path, workers: int, lanes_per_worker: int, steps: int, warmup: int = 20,
               seed: int = 0, timeout_s: float = 1800.0) -> dict:
    """Time W = `workers` processes of B = `lanes_per_worker` lanes for `steps` learning steps each.

    Returns one result row (see the module docstring and `main`). wall_s runs from the release of
    the barrier (all workers loaded and warmed up) to the last worker's result.
    """
    if workers < 1 or lanes_per_worker < 1 or steps < 1 or warmup < 0:
        raise ValueError(f"need workers, lanes_per_worker, steps >= 1 and warmup >= 0, got"
                         f" {workers}, {lanes_per_worker}, {steps}, {warmup}")
    here = str(Path(__file__).resolve().parent)  # spawned workers import this module by name
    if here not in sys.path:
        sys.path.insert(0, here)
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(workers + 1), ctx.Queue()
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARS}
    for k in BLAS_THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        procs = [ctx.Process(target=_worker, args=(r, str(policy_path), lanes_per_worker, steps, warmup, seed,
                                                   barrier, out), daemon=True) for r in range(workers)]
        for p in procs:
            p.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    results, errors = [], []
    try:
        try:
            barrier.wait(timeout=timeout_s)
        except Exception:  # noqa: BLE001 - a worker failed before the barrier: collect its error below
            pass
        t0 = time.perf_counter()
        while len(results) + len(errors) < workers:
            try:
                res = out.get(timeout=timeout_s)
            except queue_mod.Empty:
                errors.append(f"no result within {timeout_s} s")
                break
            (errors if "error" in res else results).append(res.get("error", res))
        wall = time.perf_counter() - t0
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
    if errors:
        raise RuntimeError("native_speed worker failed:\n" + "\n".join(map(str, errors)))
    lanes = workers * lanes_per_worker
    rate = lanes * steps / wall
    return {
        "workers": workers, "lanes_per_worker": lanes_per_worker, "lanes": lanes, "steps": steps,
        "warmup": warmup, "wall_s": wall, "worker_seconds_max": max(r["seconds"] for r in results),
        "lane_steps_per_s": rate, "physics_steps_per_s": rate * results[0]["n_substeps"],
        "realtime_x_per_lane": rate / lanes * LEARN_DT,
        "lane_steps_min": min(min(r["lane_steps"]) for r in results),
        "lane_steps_max": max(max(r["lane_steps"]) for r in results),
        "t_since_reset_mean_s": float(np.mean([t for r in results for t in r["t"]])),
        "trials_ended": sum(r["trials_ended"] for r in results), "falls": sum(r["falls"] for r in results),
        "finite": all(r["finite"] for r in results),
        "host": platform.node(), "cpu_model": _cpu_model(), "cpu_count": os.cpu_count(),
        "cpus_available": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "mujoco": mujoco.__version__, "numpy": np.__version__, "python": platform.python_version(),
    }


def markdown_table(rows: list[dict]) -> str:
    """The result rows as a markdown table."""
    lines = ["| workers | lanes/worker | lanes | steps | wall (s) | lane-steps/s | physics steps/s |"
             " x real time per lane |", "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['workers']} | {r['lanes_per_worker']} | {r['lanes']} | {r['steps']} | {r['wall_s']:.2f} |"
                     f" {r['lane_steps_per_s']:,.0f} | {r['physics_steps_per_s']:,.0f} |"
                     f" {r['realtime_x_per_lane']:.2f} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# fidelity checks
# ----------------------------------------------------------------------------------------------

def check_learner(lp, n_lanes: int = 4, K: int = 225, steps: int = 6, seed: int = 0) -> dict:
    """Max relative error per LearnerState field of the NumPy learner against cpgjax.learner (JAX,
    float32, vmapped) over `steps` act -> update -> begin_trial-on-terminal cycles from random
    weights and traces, with random bases, rewards, noise and one terminal per lane.

    lp: a cpgjax.learner.KimuraParams (both sides use it). Returns {field: error, ..., "max": e};
    error = max |numpy - jax| / max(max |jax|, 1e-6) over all steps.
    """
    import jax
    import jax.numpy as jnp

    from cpgjax import learner as jl

    rng = np.random.default_rng(seed)
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731  (equal starting values)
    s_np = LearnerArrays(w_c=f32(rng.normal(0, 1, (n_lanes, K))), w_mu=f32(rng.normal(0, 1, (n_lanes, K))),
                         w_sigma=f32(rng.normal(-1, 0.5, n_lanes)), e_c=f32(rng.normal(0, 0.1, (n_lanes, K))),
                         e_mu=f32(rng.normal(0, 0.1, (n_lanes, K))), e_sigma=f32(rng.normal(0, 0.1, n_lanes)),
                         b_prev=f32(rng.dirichlet(np.ones(K), n_lanes)), has_prev=rng.random(n_lanes) < 0.75,
                         delta=np.zeros(n_lanes))
    s_j = jl.LearnerState(*(jnp.asarray(x, jnp.bool_ if x.dtype == bool else jnp.float32) for x in s_np))
    v_act = jax.vmap(jl.act, in_axes=(None, 0, 0, 0))
    v_upd = jax.vmap(jl.update, in_axes=(None, 0, 0, 0, 0))
    v_begin = jax.vmap(jl.begin_trial_where, in_axes=(0, 0))
    term_at = rng.integers(1, steps, n_lanes)
    err = {f: 0.0 for f in LearnerArrays._fields}
    err["v"] = 0.0
    for k in range(steps):
        b = f32(rng.dirichlet(np.ones(K) * 0.3, n_lanes))
        b2 = f32(rng.dirichlet(np.ones(K) * 0.3, n_lanes))
        noise, r = f32(rng.normal(0, 1, n_lanes)), f32(rng.normal(0, 1, n_lanes))
        term = term_at == k
        s_np, v_n = act(lp, s_np, b, noise)
        s_np = update(lp, s_np, b2, r, term)
        s_np = begin_trial_where(term, s_np)
        s_j, v_j = v_act(lp, s_j, jnp.asarray(b, jnp.float32), jnp.asarray(noise, jnp.float32))
        s_j = v_upd(lp, s_j, jnp.asarray(b2, jnp.float32), jnp.asarray(r, jnp.float32), jnp.asarray(term))
        s_j = v_begin(jnp.asarray(term), s_j)
        for name, a, c in list(zip(LearnerArrays._fields, s_np, s_j)) + [("v", v_n, v_j)]:
            c = np.asarray(c, np.float64)
            err[name] = max(err[name], float(np.max(np.abs(a - c)) / max(np.max(np.abs(c)), 1e-6)))
    err["max"] = max(err.values())
    return err


def check_env(policy: nc.Policy, steps: int = 25, switch_steps=(5, 13, 10**6), seed: int = 0,
              per_lane: bool | None = None) -> dict:
    """One LaneBatch of len(switch_steps) lanes (the start-up controller until each lane's switch,
    then the learner with noise, so the lanes differ) against numpy_controller.NativeEnv replaying
    each lane's applied a5, for `steps` learning steps (4 physics steps each).

    Returns {"errors": max abs errors over all lanes and steps of qpos, qvel (vs NativeEnv.data),
    obs, f_z, theta_roll, v_x (vs its EnvState) and a5_startup (the batch's a5 before the switch vs
    numpy_controller.startup_a5 of NativeEnv's observation); "fell_mismatch": steps at which
    NativeEnv fell (the batch did not: it raises ValueError if a lane ends); "lane_spread": max
    |qpos| difference between the lanes at the end (> 0: the lanes really differ)}.
    """
    batch = LaneBatch(policy, len(switch_steps), np.random.default_rng(seed), per_lane=per_lane)
    batch.switch_step = np.asarray(switch_steps, np.int64)
    applied, qpos, qvel, obs, f_z, roll, v_x = ([] for _ in range(7))
    for _ in range(steps):
        ended = batch.learning_step()
        if ended.any():
            raise ValueError("check_env: a lane ended its trial; use fewer steps")
        applied.append(batch.last_a5.copy())
        for lst, x in ((qpos, batch.qpos), (qvel, batch.qvel), (obs, batch.obs), (f_z, batch.f_z), (roll, batch.roll),
                       (v_x, batch.v_x)):
            lst.append(x.copy())
    P = policy.params
    err = {k: 0.0 for k in ("qpos", "qvel", "obs", "f_z", "theta_roll", "v_x", "a5_startup")}
    fell = 0
    for i, sw in enumerate(switch_steps):
        env = nc.NativeEnv(policy)
        st = env.reset()
        for k in range(steps):
            if k < sw:
                err["a5_startup"] = max(err["a5_startup"],
                                        abs(applied[k][i] - nc.startup_a5(P.startup, P.env.feedback, st.obs)))
            st = env.step(float(applied[k][i]))
            for name, mine, ref in (("qpos", qpos[k][i], env.data.qpos), ("qvel", qvel[k][i], env.data.qvel),
                                    ("obs", obs[k][i], st.obs), ("f_z", f_z[k][i], st.f_z),
                                    ("theta_roll", roll[k][i], st.theta_roll), ("v_x", v_x[k][i], st.v_x)):
                err[name] = max(err[name], float(np.max(np.abs(np.asarray(mine) - np.asarray(ref)))))
            fell += int(st.fell)
    spread = float(np.max(np.abs(qpos[-1][:, None, :] - qpos[-1][None, :, :])))
    return {"errors": err, "fell_mismatch": fell, "lane_spread": spread}


LEARNER_TOL = 1e-4  # relative, float32 JAX vs float64 NumPy (measured about 1e-6)
ENV_TOL = 1e-9  # absolute, same float64 operations on both sides (measured at rounding level)


def check(policy_path, env_steps: int = 25) -> dict:
    """The fidelity checks on the benchmark's parameters: the learner, and the environment on both
    paths of LaneBatch; {"learner": ..., "env_per_lane": ..., "env_arrays": ..., "ok": bool}."""
    from cpgjax import learner as jl

    policy = nc.Policy.from_file(policy_path)
    lp = jl.KimuraParams(**policy.params.learner.fields)
    res = {"learner": check_learner(lp), "env_steps": env_steps}
    ok = res["learner"]["max"] < LEARNER_TOL
    for name, per_lane in (("env_per_lane", True), ("env_arrays", False)):
        r = res[name] = check_env(policy, env_steps, per_lane=per_lane)
        ok = ok and r["fell_mismatch"] == 0 and r["lane_spread"] > 0 and max(r["errors"].values()) < ENV_TOL
    return {**res, "ok": ok}


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------

def _ints(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1, got {text!r}")
    return vals


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=_ints, default=[1], help="comma-separated worker-process counts")
    ap.add_argument("--lanes-per-worker", type=_ints, default=[1, 8], help="comma-separated lanes per worker")
    ap.add_argument("--steps", type=int, default=200, help="timed learning steps (16 ms each) per worker")
    ap.add_argument("--warmup", type=int, default=100,
                    help="untimed learning steps before the timed ones (100: past the 1.3 s settle and ramp)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="write the result rows here")
    ap.add_argument("--check", action="store_true", help="run the fidelity checks only")
    ap.add_argument("--check-steps", type=int, default=150, help="learning steps of the environment check")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")  # the parent writes the policy file with JAX; keep it off the GPU
    with tempfile.TemporaryDirectory(prefix="native_speed_") as tmp:
        policy_path = write_benchmark_policy(Path(tmp) / "policy.npz")
        if args.check:
            res = check(policy_path, args.check_steps)
            print(json.dumps(res, indent=1))
            print("fidelity checks", "passed" if res["ok"] else "FAILED")
            return 0 if res["ok"] else 1
        rows = []
        for w in args.workers:
            for b in args.lanes_per_worker:
                row = run_config(policy_path, w, b, args.steps, args.warmup, args.seed)
                rows.append(row)
                print(f"workers {w} lanes/worker {b}: {row['lane_steps_per_s']:,.0f} lane-steps/s,"
                      f" {row['realtime_x_per_lane']:.2f} x real time per lane", flush=True)
    print(f"\nhost {rows[0]['host']} ({rows[0]['cpu_model']}), os.cpu_count() = {rows[0]['cpu_count']},"
          f" {rows[0]['cpus_available']} available, mujoco {rows[0]['mujoco']}, numpy {rows[0]['numpy']}\n")
    print(markdown_table(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
