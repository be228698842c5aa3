"""The whole controller in NumPy, driving native MuJoCo: deploy an exported policy without JAX.

Imports only NumPy, MuJoCo and `cpgjax.export`'s reader (itself NumPy-only), never JAX, so an
exported policy (see cpgjax/export.py for the file format) runs anywhere MuJoCo runs. It repeats,
in float64, exactly what the MJX side computes (tests/test_export.py compares them function by
function and over a rollout):

- Matsuoka CPG, explicit Euler (eqs 1-3; `cpg_step`), feedback symmetry a3 = a1 (eq 13;
  `feedback_vector`), reflexes (eq 14; `a1_reflex`), saturation (eq 15; `saturate`) --
  cpgjax/oscillator.py, cpgjax/feedback.py;
- mapper with the turning controller (eqs 4-12; `foot_targets`) -- cpgjax/mapper.py;
- analytic leg IK (`ik`) -- cpgjax/kinematics.py (its constants are read from the policy file);
- NGnet policy mean and sigma (eqs 31-33; `basis`, `Policy.mean`, `Policy.act`) -- cpgjax/ngnet.py;
- the hand-designed start-up controller (`startup_a5`) -- cpgjax/startup.py;
- the environment step (`NativeEnv.step`): per 16 ms learning step, `n_substeps` physics steps of
  reflexes -> CPG (at cpg_dt) -> settle/ramp -> mapper -> IK -> PD targets -> mj_step, the gyro
  low-pass, roll/pitch/height/velocity and the fall test -- cpgjax/robot.py, with the lane's slope,
  PD gains and torque limit written into the native model;
- the trial protocol for deployment (`run_policy`): start-up controller until the switch, then the
  policy (deterministic mean by default) for `walk_time` seconds or until a fall -- cpgjax/trial.py.

Differences that remain, on purpose: native MuJoCo integrates in float64 where MJX uses float32,
so rollouts agree closely at first and drift slowly apart (tests/test_export.py states the measured
tolerance); native MuJoCo lists only active contacts where MJX keeps all 8 (forces of inactive ones
are 0 in both); the optional CPG reset noise and the exploration noise use NumPy's generator, so
noisy runs are statistically, not sample-for-sample, the same.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from cpgjax import proxy
from cpgjax.export import Params, PolicyFile, numpy_params, read_policy_file


# ----------------------------------------------------------------------------------------------
# CPG, feedback, saturation (eqs 1-3, 13-15)
# ----------------------------------------------------------------------------------------------

def weight_matrix(cpg: Params) -> np.ndarray:
    """(6, 6) inhibitory weights W[j, k] from unit k+1 to unit j+1 (eq 1; as cpgjax.oscillator)."""
    W = np.zeros((6, 6))
    W[0, 1] = W[1, 0] = cpg.w_pair  # w12 = w21
    W[2, 3] = W[3, 2] = W[4, 5] = W[5, 4] = cpg.w_quad  # w34 w43 w56 w65
    W[2, 4] = W[5, 2] = W[3, 5] = W[4, 3] = cpg.w_ring  # w35 w63 w46 w54
    return W


def cpg_init() -> tuple[np.ndarray, np.ndarray]:
    """(z, z') of cpgjax.oscillator.init_state: z = (0.1, 0, 0.1, 0, 0, 0), z' = 0."""
    return np.array([0.1, 0.0, 0.1, 0.0, 0.0, 0.0]), np.zeros(6)


def cpg_step(cpg: Params, W: np.ndarray, z: np.ndarray, z_prime: np.ndarray, a: np.ndarray, dt: float):
    """One explicit-Euler step of eqs 1-3 over dt (s) with feedback a (6,): returns (z, z')."""
    q = np.maximum(z, 0.0)  # eq 3
    dz = (-z - W @ q - cpg.gamma * z_prime + cpg.c + a) / cpg.tau_cpg  # eq 1
    dz_prime = (-z_prime + q) / cpg.tau_prime_cpg  # eq 2
    return z + dt * dz, z_prime + dt * dz_prime


def feedback_vector(a1: float, a5: float) -> np.ndarray:
    """(6,) a = (a1, -a1, a1, -a1, a5, -a5): eq 13 with a3 = a1."""
    return np.array([a1, -a1, a1, -a1, a5, -a5])


def a1_reflex(fb: Params, f_z_r: float, f_z_l: float, mg: float, theta_roll: float) -> float:
    """Eq 14: a1 = h_ER (f_z_r - f_z_l)/mg + h_VSR theta_roll (N, N, N, rad)."""
    return fb.h_ER * (f_z_r - f_z_l) / mg + fb.h_VSR * theta_roll


def saturate(v, a_max):
    """Eq 15: a = a_max (2/pi) arctan(pi/2 v)."""
    return a_max * (2.0 / np.pi) * np.arctan(0.5 * np.pi * v)


# ----------------------------------------------------------------------------------------------
# mapper (eqs 4-12) and IK
# ----------------------------------------------------------------------------------------------

def foot_targets(mp: Params, dq_z: float, dq_x: float) -> np.ndarray:
    """(2, 4) foot poses [left, right] x (p_x, p_y, p_z, p_yaw), as cpgjax.mapper.foot_targets."""
    side = np.array([-1.0, 1.0])  # eqs 4-5, 9-10
    Y0 = np.array([mp.Y0_l, mp.Y0_r], dtype=np.float64)
    kappa = 1.0 / np.float64(mp.R_desired)  # curvature, 0 straight
    one_plus = 1.0 + kappa * Y0  # (R + Y0) / R
    rho = kappa / one_plus  # 1 / (R + Y0)
    p_z = mp.Z0 + side * mp.A_z * dq_z  # eqs 4-5
    d = side * (one_plus * mp.A_x) * dq_x  # eq 8, p_x - X0 of eqs 9-10
    p_x = mp.X0 + d
    p_yaw = -d * rho  # eq 11
    shift = 0.5 * d * d * rho * np.sinc(p_yaw / (2.0 * np.pi)) ** 2  # eq 12, (1 - cos)(R + Y0) exactly
    p_y = Y0 - mp.lateral_correction * shift
    return np.stack([p_x, p_y, p_z, p_yaw], axis=-1)


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


class Kinematics(NamedTuple):
    """Leg geometry of cpgjax.kinematics (m, rad), as recorded in the policy file."""

    HIP_Y: float
    HIP_DROP: float
    L_THIGH: float
    L_SHANK: float
    ANKLE_H: float
    KNEE_MIN: float
    KNEE_MAX: float

    def reach(self) -> tuple[float, float]:
        """(D_MIN, D_MAX): reachable hip-to-ankle distance from the knee limits."""
        a, b = self.L_THIGH, self.L_SHANK
        return (float(np.sqrt(a * a + b * b + 2 * a * b * np.cos(self.KNEE_MAX))),
                float(np.sqrt(a * a + b * b + 2 * a * b * np.cos(self.KNEE_MIN))))


def ik(kin: Kinematics, foot_pose: np.ndarray) -> np.ndarray:
    """(12,) joint angles [left 6, right 6] for foot poses (2, 4); cpgjax.kinematics.ik in NumPy."""
    d_min, d_max = kin.reach()
    foot_pose = np.asarray(foot_pose, np.float64)
    p_yaw = foot_pose[:, 3]
    sole = np.stack([foot_pose[:, 0], foot_pose[:, 1], -foot_pose[:, 2]], -1)
    ankle = sole + np.array([0.0, 0.0, kin.ANKLE_H])
    hips = np.array([[0.0, kin.HIP_Y, -kin.HIP_DROP], [0.0, -kin.HIP_Y, -kin.HIP_DROP]])
    r = hips - ankle
    rf = np.einsum("lji,lj->li", _rz(p_yaw), r)
    d = np.linalg.norm(rf, axis=-1)
    d_c = np.clip(d, d_min, d_max)
    rf = rf * (d_c / np.maximum(d, 1e-9))[:, None]
    rf = np.where((d < 1e-9)[:, None], np.array([0.0, 0.0, d_min]), rf)
    cos_k = (d_c**2 - kin.L_THIGH**2 - kin.L_SHANK**2) / (2 * kin.L_THIGH * kin.L_SHANK)
    knee = np.arccos(np.clip(cos_k, -1.0, 1.0))
    ankle_roll = np.arctan2(rf[:, 1], rf[:, 2])
    w_z = np.sqrt(rf[:, 1] ** 2 + rf[:, 2] ** 2)
    u_x = -kin.L_THIGH * np.sin(knee)
    u_z = kin.L_THIGH * np.cos(knee) + kin.L_SHANK
    ankle_pitch = np.arctan2(u_x, u_z) - np.arctan2(rf[:, 0], w_z)
    rh = _rz(p_yaw) @ _rx(-ankle_roll) @ _ry(-(ankle_pitch + knee))
    hip_roll = np.arcsin(np.clip(rh[:, 2, 1], -1.0, 1.0))
    hip_pitch = np.arctan2(-rh[:, 2, 0], rh[:, 2, 2])
    hip_yaw = np.arctan2(-rh[:, 0, 1], rh[:, 1, 1])
    return np.stack([hip_yaw, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll], -1).reshape(12)


# ----------------------------------------------------------------------------------------------
# NGnet policy (eqs 31-33)
# ----------------------------------------------------------------------------------------------

def basis(centres, scales, x_low, x_high, x) -> np.ndarray:
    """Normalised Gaussian basis b(x) (K,) for x (2,) in rad/s, clipped to the box (eq 31)."""
    x = np.clip(np.asarray(x, np.float64), x_low, x_high)
    z = -np.sum(np.square(scales * (x[..., None, :] - centres)), axis=-1)
    phi = np.exp(z - np.max(z, axis=-1, keepdims=True))
    return phi / np.sum(phi, axis=-1, keepdims=True)


# The parameter fields this NumPy controller implements, per parameter set. A file whose sets have
# other fields (a newer cpgjax with, say, a new robot parameter applied in MJX) is refused rather
# than run without them.
IMPLEMENTED_FIELDS = {
    "env.cpg": ("tau_cpg", "tau_prime_cpg", "c", "gamma", "w_pair", "w_quad", "w_ring"),
    "env.mapper": ("X0", "Z0", "A_x", "A_z", "Y0_l", "Y0_r", "R_desired", "lateral_correction"),
    "env.feedback": ("h_ER", "h_VSR", "a5_max"),
    "env.robot": ("slope", "fall_height", "fall_tilt", "gyro_cutoff", "settle_time", "ramp_time", "kp", "kv",
                  "torque_limit", "reset_noise"),
    "startup": ("k5",),
}


def _check_implemented(params: Params, fname) -> None:
    for dotted, fields in IMPLEMENTED_FIELDS.items():
        node = params
        for k in dotted.split("."):
            node = getattr(node, k)
        if set(node.fields) != set(fields):
            raise ValueError(f"{fname}: params.{dotted} has fields {sorted(node.fields)}; this NumPy controller"
                             f" implements exactly {sorted(fields)}")


class Policy:
    """An exported policy in NumPy (float64 copies of the file's float32 arrays).

    Attributes: centres, scales (K, 2); x_low, x_high (2,); w_mu, w_c (K,); w_sigma (float);
    a5_max (float); params (`Params` tree: env, startup, reward, trial, learner); consts (the
    controller constants of the file: time steps, model indices, kinematics); metadata; model_xml.
    """

    def __init__(self, pf: PolicyFile):
        a = pf.arrays
        f64 = lambda k: np.asarray(a[k], np.float64)  # noqa: E731
        self.centres, self.scales, self.x_low, self.x_high = (f64(k) for k in ("centres", "scales", "x_low", "x_high"))
        self.w_mu, self.w_c = f64("w_mu"), f64("w_c")
        self.w_sigma = float(a["w_sigma"])
        self.path = pf.path
        self.metadata = pf.metadata
        self.model_xml = pf.model_xml
        self.params = numpy_params(pf)
        _check_implemented(self.params, pf.path)
        self.consts = pf.metadata["controller"]
        self.a5_max = float(pf.metadata["a5_max"])

    @classmethod
    def from_file(cls, path) -> "Policy":
        """Read and validate a policy file (PolicyFileError, a ValueError, if it is malformed)."""
        return cls(read_policy_file(path))

    def basis(self, obs) -> np.ndarray:
        return basis(self.centres, self.scales, self.x_low, self.x_high, obs)

    def mean(self, obs) -> float:
        """mu(x) of eq 32 for obs = (roll rate, pitch rate), rad/s (before saturation)."""
        return float(self.basis(obs) @ self.w_mu)

    def sigma(self) -> float:
        """sigma of eq 33."""
        return float(1.0 / (1.0 + np.exp(-self.w_sigma)))

    def act(self, obs, rng: np.random.Generator | None = None, noise_scale: float = 1.0) -> float:
        """a5 = a5_max g(v) (eq 15): v = mu(x) (deterministic, rng None) or mu + noise_scale sigma n
        with n ~ N(0, 1) from `rng` (eq 17, exploration as in learning)."""
        v = self.mean(obs)
        if rng is not None:
            v += noise_scale * self.sigma() * float(rng.standard_normal())
        return float(saturate(v, self.a5_max))


# ----------------------------------------------------------------------------------------------
# start-up controller
# ----------------------------------------------------------------------------------------------

def startup_a5(sp: Params, fb: Params, obs) -> float:
    """a5 = a5_max g(k5 roll_rate / a5_max): cpgjax.startup.startup_a5 for obs = (roll, pitch rate)."""
    return float(saturate(sp.k5 * obs[0] / fb.a5_max, fb.a5_max))


# ----------------------------------------------------------------------------------------------
# native MuJoCo environment (cpgjax.robot in NumPy)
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


class NativeEnv:
    """cpgjax.robot's environment on a native mujoco.MjModel/MjData built from the policy's XML.

    model: built from `policy.model_xml` (with cpgjax.proxy.proxy_mj_model applied when the file
    records the hardware proxy it learned on) with opt.timestep = the file's controller physics_dt (the
    XML's own is the nominal 4 ms; a policy learned at `[sweep] physics_dt` = 8 ms replays at 8
    ms); its options are checked against the file's record and
    the lane's slope (gravity), kp, kv and torque limit are written into it, as robot._lane_model
    does in MJX.
    """

    def __init__(self, policy: Policy):
        c = policy.consts
        self.p = policy.params.env
        self.kin = Kinematics(**c["kinematics"])
        self.learn_dt, self.physics_dt = float(c["learn_dt"]), float(c["physics_dt"])
        self.n_substeps, self.cpg_dt, self.cpg_substeps = int(c["n_substeps"]), float(c["cpg_dt"]), int(c["cpg_substeps"])
        self.pelvis, self.feet = int(c["pelvis_body"]), tuple(c["foot_bodies"])
        m = mujoco.MjModel.from_xml_string(policy.model_xml)
        m.opt.timestep = self.physics_dt  # the policy's physics step (the XML's is the nominal 4 ms)
        rec = policy.metadata["model"]
        if rec.get("proxy") is not None:  # learned on the hardware proxy: its masses, friction, contacts
            m = proxy.proxy_mj_model(m, proxy.ProxyParams(**rec["proxy"]))
        for key in ("nq", "nv", "nu"):
            if int(getattr(m, key)) != int(rec[key]):
                raise ValueError(f"{policy.path}: the embedded model has {key} = {getattr(m, key)}, the file"
                                 f" recorded {rec[key]}")
        for key, v in rec["opt"].items():
            if not np.allclose(np.asarray(getattr(m.opt, key), np.float64), np.asarray(v, np.float64)):
                raise ValueError(f"{policy.path}: the embedded model's option {key} = {getattr(m.opt, key)}"
                                 f" differs from the recorded {v}")
        names = tuple(m.body(b).name for b in (self.pelvis, *self.feet))
        if names != ("pelvis", "foot_l", "foot_r"):  # as robot.load_model checks
            raise ValueError(f"{policy.path}: bodies {(self.pelvis, *self.feet)} of the embedded model are {names},"
                             " expected ('pelvis', 'foot_l', 'foot_r')")
        rp = self.p.robot
        self.mg = float(np.sum(m.body_mass) * np.linalg.norm(m.opt.gravity))  # eq 14's mg
        g = np.linalg.norm(m.opt.gravity)
        m.opt.gravity[:] = g * np.array([-np.sin(rp.slope), 0.0, -np.cos(rp.slope)])
        m.actuator_gainprm[:, 0] = rp.kp
        m.actuator_biasprm[:, 1] = -rp.kp
        m.actuator_biasprm[:, 2] = -rp.kv
        m.actuator_forcerange[:, 0] = -rp.torque_limit
        m.actuator_forcerange[:, 1] = rp.torque_limit
        self.model = m
        self.data = mujoco.MjData(m)
        self.W = weight_matrix(self.p.cpg)
        self.alpha = 1.0 - np.exp(-2.0 * np.pi * rp.gyro_cutoff * self.physics_dt)  # first-order IIR gain
        geom_body = m.geom_bodyid
        self._foot_of_geom = np.array([self.feet.index(b) if b in self.feet else -1 for b in geom_body])
        self._f6 = np.zeros(6)

    # sensors ----------------------------------------------------------------------------------
    def foot_forces(self) -> np.ndarray:
        """(2,) [left, right] sums of the normal contact forces on each sole's spheres, N."""
        m, d = self.model, self.data
        f = np.zeros(2)
        for i in range(d.ncon):
            con = d.contact[i]
            foot = max(self._foot_of_geom[con.geom1], self._foot_of_geom[con.geom2])
            if foot >= 0:
                mujoco.mj_contactForce(m, d, i, self._f6)
                f[foot] += self._f6[0]
        return f

    def roll_pitch(self) -> tuple[float, float]:
        """Pelvis roll (> 0 leaning right) and pitch wrt gravity, from the (pre-step) xmat."""
        r = _ry(-np.float64(self.p.robot.slope)) @ self.data.xmat[self.pelvis].reshape(3, 3)
        return float(np.arctan2(r[2, 1], r[2, 2])), float(np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)))

    def _state(self) -> EnvState:
        return EnvState(obs=self.filt[:2].copy(), theta_roll=self.roll, f_z=self.f_z.copy(),
                        h1=float(self.data.qpos[2]), v_x=self.v_x, t=self.t, fell=self.fell, nan=self.nan)

    # reset / step -----------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator | None = None) -> EnvState:
        """Standing start as robot.reset: legs at the IK of the mapper's zero-output pose, pelvis at
        (0, 0, Z0) upright, servo targets = that pose, CPG at init_state (z + reset_noise N(0, 1)
        from `rng` when reset_noise > 0)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q_legs = ik(self.kin, foot_targets(self.p.mapper, 0.0, 0.0))
        d.qpos[:3] = (0.0, 0.0, self.p.mapper.Z0)
        d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        d.qpos[7:19] = q_legs
        d.ctrl[:] = q_legs
        mujoco.mj_forward(m, d)
        self.z, self.z_prime = cpg_init()
        if self.p.robot.reset_noise > 0:
            if rng is None:
                raise ValueError("reset_noise > 0 needs an rng")
            self.z = self.z + self.p.robot.reset_noise * rng.standard_normal(6)
        self.filt = np.zeros(3)
        self.roll, _ = self.roll_pitch()
        self.f_z = self.foot_forces()
        self.v_x, self.t, self.fell, self.nan = 0.0, 0.0, False, False
        return self._state()

    def ramp(self, t: float) -> float:
        """CPG output multiplier (robot.cpg_ramp): 0 while settling, then linear to 1."""
        rp = self.p.robot
        return float(np.clip((t - rp.settle_time) / max(rp.ramp_time, 1e-6), 0.0, 1.0))

    def step(self, a5: float) -> EnvState:
        """One learning step (n_substeps physics steps) with the feedback a5 (eq 15 applied)."""
        m, d, p = self.model, self.data, self.p
        x0 = float(d.qpos[0])
        for _ in range(self.n_substeps):
            roll, _ = self.roll_pitch()
            a = feedback_vector(a1_reflex(p.feedback, self.f_z[1], self.f_z[0], self.mg, roll), a5)  # eqs 13-14
            for _ in range(self.cpg_substeps):
                self.z, self.z_prime = cpg_step(p.cpg, self.W, self.z, self.z_prime, a, self.cpg_dt)
            ramp = self.ramp(self.t + self.physics_dt)
            q = np.maximum(self.z, 0.0)
            d.ctrl[:] = ik(self.kin, foot_targets(p.mapper, ramp * (q[0] - q[1]), ramp * (q[4] - q[5])))
            mujoco.mj_step(m, d)
            self.filt = self.filt + self.alpha * (d.qvel[3:6] - self.filt)
            self.f_z = self.foot_forces()
            self.t += self.physics_dt
        self.v_x = (float(d.qpos[0]) - x0) / self.learn_dt
        roll, pitch = self.roll_pitch()
        self.roll = roll
        rp = p.robot
        finite = bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)) and np.all(np.isfinite(self.z)))
        self.nan = self.nan or not finite
        self.fell = bool(self.fell or self.nan or d.qpos[2] < rp.fall_height or abs(roll) > rp.fall_tilt
                         or abs(pitch) > rp.fall_tilt)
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
    ret:           accumulated reward of eq 29 over the policy's steps (fall step -1).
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


def run_policy(policy: Policy | str | Path, walk_time: float | None = None, startup_time: float | None = None,
               switch_step: int | None = None, rng: np.random.Generator | None = None,
               noise_scale: float = 1.0, record: bool = False, env: NativeEnv | None = None) -> RolloutResult:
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
        policy = Policy.from_file(policy)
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
            r = P.reward.k_H * (st.h1 - P.reward.h_prime) + P.reward.k_S * st.v_x  # eq 29
            ret += P.reward.fall_reward if st.fell else r
            speed_sum += st.v_x
            n_done += 1
        if record:
            for key, v in (("t", st.t), ("pos", env.data.qpos[:3].copy()), ("quat", env.data.qpos[3:7].copy()),
                           ("obs", st.obs), ("a5", a5), ("f_z", st.f_z)):
                trace[key].append(v)
        if st.fell:
            break
    x_end = float(env.data.qpos[0]) if not st.nan else float("nan")
    if record:
        trace = {k: np.asarray(v) for k, v in trace.items()}
    return RolloutResult(
        distance=x_end - x_switch if n_done else 0.0, distance_total=x_end - x_start,
        mean_speed=speed_sum / n_done if n_done else 0.0, fell=st.fell, nan=st.nan,
        walk_time=n_done * dt, switch_time=switch_step * dt, ret=ret,
        lateral=float(env.data.qpos[1]), trace=trace)
