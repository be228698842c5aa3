"""The whole controller in NumPy, driving native MuJoCo: deploy an exported policy without JAX.

Imports only NumPy, MuJoCo, `cpgjax.export`'s reader (itself NumPy-only) and the native backend
(cpgjax/native, numba-compiled where numba is installed), never JAX, so an exported policy (see
cpgjax/policy.py for the file format) runs anywhere MuJoCo runs. Every equation is the native
backend's one implementation (cpgjax/native/kernel.py, float64); this module gives it the
per-piece interface of the MJX side, which tests/test_export.py compares function by function and
over a rollout:

- Matsuoka CPG, explicit Euler (eqs 1-3; `cpg_step`), feedback symmetry a3 = a1 (eq 13;
  `feedback_vector`), reflexes (eq 14; `a1_reflex`), saturation (eq 15; `saturate`) --
  cpgjax/oscillator.py, cpgjax/feedback.py;
- mapper with the turning controller (eqs 4-12; `foot_targets`) -- cpgjax/mapper.py;
- analytic leg IK (`ik`) -- cpgjax/kinematics.py (its constants are read from the policy file);
- NGnet policy mean and sigma (eqs 31-33; `basis`, `Policy.mean`, `Policy.act`) -- cpgjax/ngnet.py;
- the hand-designed start-up controller (`startup_a5`) -- cpgjax/startup.py;
- the environment step (`NativeEnv.step`, cpgjax.native.Env): per 16 ms learning step,
  `n_substeps` physics steps of reflexes -> CPG (at cpg_dt) -> settle/ramp -> mapper -> IK -> PD
  targets -> mj_step, the gyro low-pass, roll/pitch/height/velocity and the fall test --
  cpgjax/robot.py, with the lane's slope, PD gains and torque limit written into the native model;
- the trial protocol for deployment (`run_policy`): start-up controller until the switch, then the
  policy (deterministic mean by default) for `walk_time` seconds or until a fall -- cpgjax/trial.py.
  Learning natively is cpgjax.native.Lane.

Differences that remain, on purpose: native MuJoCo integrates in float64 where MJX uses float32,
so rollouts agree closely at first and drift slowly apart (tests/test_export.py states the measured
tolerance); native MuJoCo lists only active contacts where MJX keeps all 8 (forces of inactive ones
are 0 in both); the optional CPG reset noise and the exploration noise use NumPy's generator, so
noisy runs are statistically, not sample-for-sample, the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from cpgjax.policy import Params, Policy
import cpgjax.native.kernel as kn
from cpgjax.native.lane import Env, cpg_init
from cpgjax.native.params import IMPLEMENTED_FIELDS, Kinematics, weight_matrix

__all__ = [
    "IMPLEMENTED_FIELDS",
    "EnvState",
    "Kinematics",
    "NativeEnv",
    "Policy",
    "RolloutResult",
    "a1_reflex",
    "basis",
    "cpg_init",
    "cpg_step",
    "feedback_vector",
    "foot_targets",
    "ik",
    "run_policy",
    "saturate",
    "startup_a5",
    "weight_matrix",
]


# ----------------------------------------------------------------------------------------------
# the pieces (eqs 1-15, 31), scalar interfaces to cpgjax.native.kernel
# ----------------------------------------------------------------------------------------------


def cpg_step(cpg: Params, W: np.ndarray, z: np.ndarray, z_prime: np.ndarray, a: np.ndarray, dt: float):
    """One explicit-Euler step of eqs 1-3 over dt (s) with feedback a (6,): returns (z, z')."""
    z, z_prime = np.array(z, np.float64), np.array(z_prime, np.float64)
    kn.cpg_euler(
        np.ascontiguousarray(W, np.float64),
        float(cpg.tau_cpg),
        float(cpg.tau_prime_cpg),
        float(cpg.c),
        float(cpg.gamma),
        z,
        z_prime,
        np.asarray(a, np.float64),
        float(dt),
        1,
    )
    return z, z_prime


def feedback_vector(a1: float, a5: float) -> np.ndarray:
    """(6,) a = (a1, -a1, a1, -a1, a5, -a5): eq 13 with a3 = a1."""
    a = np.empty(6)
    kn.feedback_vector(float(a1), float(a5), a)
    return a


def a1_reflex(fb: Params, f_z_r: float, f_z_l: float, mg: float, theta_roll: float) -> float:
    """Eq 14: a1 = h_ER (f_z_r - f_z_l)/mg + h_VSR theta_roll (N, N, N, rad)."""
    return float(
        kn.a1_reflex(float(fb.h_ER), float(fb.h_VSR), float(f_z_r), float(f_z_l), float(mg), float(theta_roll))
    )


def saturate(v: float, a_max: float) -> float:
    """Eq 15: a = a_max (2/pi) arctan(pi/2 v)."""
    return float(kn.saturate(float(v), float(a_max)))


def startup_a5(sp: Params, fb: Params, obs) -> float:
    """a5 = a5_max g(k5 roll_rate / a5_max): cpgjax.startup.startup_a5 for obs = (roll, pitch rate)."""
    return float(kn.startup_a5(float(sp.k5), float(fb.a5_max), float(obs[0])))


def _cst(mp: Params | None = None, kin: Kinematics | None = None) -> np.ndarray:
    """A kernel constant vector with the mapper's and/or the leg geometry's slots filled."""
    cst = np.zeros(kn.N_CONST)
    if mp is not None:
        for i, v in (
            (kn.C_X0, mp.X0),
            (kn.C_Z0, mp.Z0),
            (kn.C_A_X, mp.A_x),
            (kn.C_A_Z, mp.A_z),
            (kn.C_Y0_L, mp.Y0_l),
            (kn.C_Y0_R, mp.Y0_r),
            (kn.C_KAPPA, 1.0 / np.float64(mp.R_desired)),
            (kn.C_LAT_CORR, mp.lateral_correction),
        ):
            cst[i] = float(v)
    if kin is not None:
        d_min, d_max = kin.reach()
        for i, v in (
            (kn.C_HIP_Y, kin.HIP_Y),
            (kn.C_HIP_DROP, kin.HIP_DROP),
            (kn.C_L_THIGH, kin.L_THIGH),
            (kn.C_L_SHANK, kin.L_SHANK),
            (kn.C_ANKLE_H, kin.ANKLE_H),
            (kn.C_D_MIN, d_min),
            (kn.C_D_MAX, d_max),
        ):
            cst[i] = float(v)
    return cst


def foot_targets(mp: Params, dq_z: float, dq_x: float) -> np.ndarray:
    """(2, 4) foot poses [left, right] x (p_x, p_y, p_z, p_yaw), as cpgjax.mapper.foot_targets."""
    cst = _cst(mp=mp)
    return np.array([kn.foot_pose(cst, side, float(dq_z), float(dq_x)) for side in (0, 1)])


def ik(kin: Kinematics, foot_pose: np.ndarray) -> np.ndarray:
    """(12,) joint angles [left 6, right 6] for foot poses (2, 4); cpgjax.kinematics.ik."""
    cst, out = _cst(kin=kin), np.empty(12)
    for side in (0, 1):
        p_x, p_y, p_z, p_yaw = (float(v) for v in foot_pose[side])
        kn.leg_ik(cst, side, p_x, p_y, p_z, p_yaw, out, 6 * side)
    return out


def basis(centres, scales, x_low, x_high, x) -> np.ndarray:
    """Normalised Gaussian basis b(x) (K,) for x (2,) in rad/s, clipped to the box (eq 31)."""
    net = np.ascontiguousarray(np.concatenate([np.asarray(centres, np.float64), np.asarray(scales, np.float64)], 1))
    out = np.empty(net.shape[0])
    kn.basis(net, float(x_low[0]), float(x_low[1]), float(x_high[0]), float(x_high[1]), float(x[0]), float(x[1]), out)
    return out


# ----------------------------------------------------------------------------------------------
# native MuJoCo environment (cpgjax.robot on cpgjax.native.Env)
# ----------------------------------------------------------------------------------------------


class EnvState(NamedTuple):
    """What `NativeEnv` exposes after reset/step (float64; same meaning as cpgjax.robot.EnvState)."""

    obs: np.ndarray  # (2,) filtered (roll rate, pitch rate), rad/s
    theta_roll: float  # rad, > 0 leaning right
    f_z: np.ndarray  # (2,) [left, right] N
    h1: float  # m
    v_x: float  # m/s, over the last 16 ms
    t: float  # s since reset
    fell: bool
    nan: bool


class NativeEnv(Env):
    """cpgjax.robot's environment on a native mujoco.MjModel/MjData built from the policy's XML.

    model: built from `policy.model_xml` (with cpgjax.proxy.proxy_mj_model applied when the file
    records the hardware proxy it learned on) with opt.timestep = the file's controller physics_dt (the
    XML's own is the nominal 4 ms; a policy learned at `[sweep] physics_dt` = 8 ms replays at 8
    ms); its options are checked against the file's record and the lane's slope (gravity), kp, kv
    and torque limit are written into it, as robot._lane_model does in MJX
    (cpgjax.native.params.build_model). model_edit: as cpgjax.native.Env's (a changed copy of
    that model to step; cpgjax.native.perturb).
    """

    def __init__(self, policy: Policy, model_edit=None):
        super().__init__(policy, model_edit=model_edit)
        self.p = policy.params.env
        self.kin = Kinematics(**policy.consts["kinematics"])
        self.alpha = float(self.cst[kn.C_GYRO_ALPHA])

    def foot_forces(self) -> np.ndarray:
        """(2,) [left, right] normal sole forces of the last physics step (or reset), N."""
        return self.st[kn.S_F_L : kn.S_F_R + 1].copy()

    def roll_pitch(self) -> tuple[float, float]:
        """Pelvis roll (> 0 leaning right) and pitch wrt gravity, from the (pre-step) xmat."""
        roll, pitch = kn.roll_pitch(self.cst, self.data.xmat[self.pelvis])
        return float(roll), float(pitch)

    def ramp(self, t: float) -> float:
        """CPG output multiplier (robot.cpg_ramp): 0 while settling, then linear to 1."""
        return float(kn.cpg_ramp(self.cst, float(t)))

    def _state(self) -> EnvState:
        st = self.st
        return EnvState(
            obs=st[kn.S_FILT : kn.S_FILT + 2].copy(),
            theta_roll=float(st[kn.S_ROLL]),
            f_z=self.foot_forces(),
            h1=float(self.data.qpos[2]),
            v_x=float(st[kn.S_V_X]),
            t=float(st[kn.S_T]),
            fell=bool(st[kn.S_FELL] > 0),
            nan=bool(st[kn.S_NAN] > 0),
        )

    def reset(self, rng: np.random.Generator | None = None) -> EnvState:
        """Standing start as robot.reset: legs at the IK of the mapper's zero-output pose, pelvis at
        (0, 0, Z0) upright, servo targets = that pose, CPG at init_state (z + reset_noise N(0, 1)
        from `rng` when reset_noise > 0)."""
        noise = None
        if self.p.robot.reset_noise > 0:
            if rng is None:
                raise ValueError("reset_noise > 0 needs an rng")
            noise = self.p.robot.reset_noise * rng.standard_normal(6)
        super().reset(noise)
        return self._state()

    def step(self, a5: float) -> EnvState:
        """One learning step (n_substeps physics steps) with the feedback a5 (eq 15 applied)."""
        self.st[kn.S_A5] = float(a5)
        self.physics()
        return self._state()


# ----------------------------------------------------------------------------------------------
# deployment
# ----------------------------------------------------------------------------------------------


class RolloutResult(NamedTuple):
    """Outcome of `run_policy` (m, s, m/s).

    distance:      pelvis x travelled while the policy drove (switch to end), m (forward > 0).
    distance_total: pelvis x travelled since reset, m.
    mean_speed:    mean v_x over the policy's steps, m/s (what the trial log calls speed).
    fell:          the robot fell (or the physics went non-finite) before the end.
    nan:           the physics went non-finite.
    walk_time:     time the policy drove before the end or the fall, s.
    switch_time:   time after reset at which the policy took over, s.
    ret:           accumulated reward of eq 29 over the policy's steps (fall step -1; the lane's
                   reward velocity, reward.v_x_source).
    lateral:       pelvis y at the end, m (drift).
    trace:         dict of per-step arrays when record=True (t, pelvis xyz, quat, obs, a5, f_z), else None.
    """

    distance: float
    distance_total: float
    mean_speed: float
    fell: bool
    nan: bool
    walk_time: float
    switch_time: float
    ret: float
    lateral: float
    trace: dict | None


def run_policy(
    policy: Policy | str | Path,
    walk_time: float | None = None,
    startup_time: float | None = None,
    switch_step: int | None = None,
    rng: np.random.Generator | None = None,
    noise_scale: float = 1.0,
    record: bool = False,
    env: NativeEnv | None = None,
) -> RolloutResult:
    """Run an exported policy in native MuJoCo as one trial of cpgjax.trial, without learning.

    walk_time:    seconds the policy walks after the switch (default: the file's trial.walk_time, 20 s).
    startup_time: start-up walking before the switch, s (default: the middle of the file's
                  [switch_min, switch_max]); the switch comes after settle_time + ramp_time +
                  startup_time, rounded to learning steps, as in trial._draw_switch_step.
    switch_step:  the switch as a learning-step index instead (0 = the policy from the first step).
    rng:          None = deterministic policy mean (deployment); a Generator = exploration noise
                  noise_scale * sigma * N(0, 1) as in learning (and the CPG reset noise if any).
    record:       keep a per-step trace (RolloutResult.trace).
    """
    if not isinstance(policy, Policy):
        policy = Policy.load(policy)
    env = env or NativeEnv(policy)
    P = policy.params
    dt = env.learn_dt
    if switch_step is None:
        if startup_time is None:
            startup_time = 0.5 * (P.trial.switch_min + P.trial.switch_max)
        switch_step = int(round((startup_time + P.env.robot.settle_time + P.env.robot.ramp_time) / dt))
    walk_time = P.trial.walk_time if walk_time is None else walk_time
    n_walk = int(round(walk_time / dt))
    st = env.reset(rng)
    x_start = float(env.data.qpos[0])
    x_switch = x_start
    ret, speed_sum, n_done = 0.0, 0.0, 0
    trace = {k: [] for k in ("t", "pos", "quat", "obs", "a5", "f_z")} if record else None
    for k in range(switch_step + n_walk):
        learning = k >= switch_step
        if k == switch_step:
            x_switch = float(env.data.qpos[0])
        obs = np.where(np.isfinite(st.obs), st.obs, 0.0)
        a5 = policy.act(obs, rng, noise_scale) if learning else startup_a5(P.startup, P.env.feedback, obs)
        st = env.step(a5)
        if learning:
            ret += kn.reward(env.cst, st.h1, st.v_x, float(env.st[kn.S_V_X_ST]), st.fell)  # eq 29
            speed_sum += st.v_x
            n_done += 1
        if record:
            for key, v in (
                ("t", st.t),
                ("pos", env.data.qpos[:3].copy()),
                ("quat", env.data.qpos[3:7].copy()),
                ("obs", st.obs),
                ("a5", a5),
                ("f_z", st.f_z),
            ):
                trace[key].append(v)
        if st.fell:
            break
    x_end = float(env.data.qpos[0]) if not st.nan else float("nan")
    if record:
        trace = {k: np.asarray(v) for k, v in trace.items()}
    return RolloutResult(
        distance=x_end - x_switch if n_done else 0.0,
        distance_total=x_end - x_start,
        mean_speed=speed_sum / n_done if n_done else 0.0,
        fell=st.fell,
        nan=st.nan,
        walk_time=n_done * dt,
        switch_time=switch_step * dt,
        ret=ret,
        lateral=float(env.data.qpos[1]),
        trace=trace,
    )
