"""A lane's parameters for the native backend: the exported policy file (`Policy`), its MuJoCo
model (`build_model`) and the kernel's constant vector (`constants`).

One path for every source: a sweep lane's LaneParams become a policy file (cpgjax.export.export_policy,
JAX side: `policy_from_lane_params`), and everything native reads that file. Imports only NumPy,
MuJoCo and cpgjax.export's reader, never JAX.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from cpgjax import proxy
from cpgjax.policy import Params, Policy
import cpgjax.native.kernel as kn

# The parameter fields the native backend implements, per parameter set. A file whose sets have
# other fields (a newer cpgjax with, say, a new robot parameter applied in MJX) is refused rather
# than run without them.
IMPLEMENTED_FIELDS = {
    "env.cpg": ("tau_cpg", "tau_prime_cpg", "c", "gamma", "w_pair", "w_quad", "w_ring"),
    "env.mapper": ("X0", "Z0", "A_x", "A_z", "Y0_l", "Y0_r", "R_desired", "lateral_correction"),
    "env.feedback": ("h_ER", "h_VSR", "a5_max"),
    "env.robot": (
        "slope",
        "fall_height",
        "fall_tilt",
        "gyro_cutoff",
        "settle_time",
        "ramp_time",
        "kp",
        "kv",
        "torque_limit",
        "reset_noise",
    ),
    "startup": ("k5",),
}


def check_implemented(params: Params, fname) -> None:
    """ValueError naming the file where a parameter set's fields are not `IMPLEMENTED_FIELDS`."""
    for dotted, fields in IMPLEMENTED_FIELDS.items():
        node = params
        for k in dotted.split("."):
            node = getattr(node, k)
        if set(node.fields) != set(fields):
            raise ValueError(
                f"{fname}: params.{dotted} has fields {sorted(node.fields)}; this NumPy"
                f" controller implements exactly {sorted(fields)}"
            )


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
        return (
            float(np.sqrt(a * a + b * b + 2 * a * b * np.cos(self.KNEE_MAX))),
            float(np.sqrt(a * a + b * b + 2 * a * b * np.cos(self.KNEE_MIN))),
        )


def weight_matrix(cpg: Params) -> np.ndarray:
    """(6, 6) inhibitory weights W[j, k] from unit k+1 to unit j+1 (eq 1; as cpgjax.oscillator)."""
    W = np.zeros((6, 6))
    W[0, 1] = W[1, 0] = cpg.w_pair  # w12 = w21
    W[2, 3] = W[3, 2] = W[4, 5] = W[5, 4] = cpg.w_quad  # w34 w43 w56 w65
    W[2, 4] = W[5, 2] = W[3, 5] = W[4, 3] = cpg.w_ring  # w35 w63 w46 w54
    return W


def build_model(policy: Policy) -> tuple[mujoco.MjModel, float]:
    """(model, mg) of a policy: its embedded XML (with cpgjax.proxy.proxy_mj_model applied when the
    file records the hardware proxy it learned on) at the file's physics_dt, checked against the
    file's record, with the lane's slope (gravity), kp, kv and torque limit written in as
    robot._lane_model does in MJX; mg of eq 14 from the level model, N. ValueError on a mismatch."""
    c = policy.consts
    m = mujoco.MjModel.from_xml_string(policy.model_xml)
    m.opt.timestep = float(c["physics_dt"])  # the policy's physics step (the XML's is the nominal 4 ms)
    rec = policy.metadata["model"]
    if rec.get("proxy") is not None:  # learned on the hardware proxy: its masses, friction, contacts
        m = proxy.proxy_mj_model(m, proxy.ProxyParams(**rec["proxy"]))
    for key in ("nq", "nv", "nu"):
        if int(getattr(m, key)) != int(rec[key]):
            raise ValueError(
                f"{policy.path}: the embedded model has {key} = {getattr(m, key)}, the file recorded {rec[key]}"
            )
    for key, v in rec["opt"].items():
        if not np.allclose(np.asarray(getattr(m.opt, key), np.float64), np.asarray(v, np.float64)):
            raise ValueError(
                f"{policy.path}: the embedded model's option {key} = {getattr(m.opt, key)}"
                f" differs from the recorded {v}"
            )
    pelvis, feet = int(c["pelvis_body"]), tuple(c["foot_bodies"])
    names = tuple(m.body(b).name for b in (pelvis, *feet))
    if names != ("pelvis", "foot_l", "foot_r"):  # as robot.load_model checks
        raise ValueError(
            f"{policy.path}: bodies {(pelvis, *feet)} of the embedded model are {names},"
            " expected ('pelvis', 'foot_l', 'foot_r')"
        )
    if m.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL or set(m.geom_condim.tolist()) != {3} or m.npair:
        raise ValueError(
            f"{policy.path}: the sole normal forces are decoded for pyramidal cones with"
            " condim 3 only (4 rows per contact), and no explicit contact pairs"
        )
    rp = policy.params.env.robot
    g = np.linalg.norm(m.opt.gravity)
    mg = float(np.sum(m.body_mass) * g)  # eq 14's mg
    m.opt.gravity[:] = g * np.array([-np.sin(rp.slope), 0.0, -np.cos(rp.slope)])
    m.actuator_gainprm[:, 0] = rp.kp
    m.actuator_biasprm[:, 1] = -rp.kp
    m.actuator_biasprm[:, 2] = -rp.kv
    m.actuator_forcerange[:, 0] = -rp.torque_limit
    m.actuator_forcerange[:, 1] = rp.torque_limit
    return m, mg


def kinematics_of(policy: Policy) -> Kinematics:
    return Kinematics(**policy.consts["kinematics"])


def constants(policy: Policy, model: mujoco.MjModel, mg: float) -> np.ndarray:
    """The kernel's float64 constant vector (kernel.C_* slots) of a policy on its built model."""
    P, c = policy.params, policy.consts
    check_implemented(P, policy.path)
    cpg, mp, fb, rp = P.env.cpg, P.env.mapper, P.env.feedback, P.env.robot
    kin = kinematics_of(policy)
    d_min, d_max = kin.reach()
    phys_dt = float(c["physics_dt"])
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("sole_l", "sole_r")]
    if min(sites) < 0:
        raise ValueError(f"{policy.path}: the policy's model has no sites sole_l, sole_r (robot.SOLE_SITES)")
    lp, rw, tp = P.learner, P.reward, P.trial
    vals = {
        kn.C_LEARN_DT: c["learn_dt"],
        kn.C_PHYS_DT: phys_dt,
        kn.C_CPG_DT: c["cpg_dt"],
        kn.C_N_CPG: c["cpg_substeps"],
        kn.C_TAU: cpg.tau_cpg,
        kn.C_TAU_P: cpg.tau_prime_cpg,
        kn.C_C: cpg.c,
        kn.C_GAMMA: cpg.gamma,
        kn.C_H_ER: fb.h_ER,
        kn.C_H_VSR: fb.h_VSR,
        kn.C_MG: mg,
        kn.C_A5_MAX: fb.a5_max,
        kn.C_SIN_SLOPE: np.sin(rp.slope),
        kn.C_COS_SLOPE: np.cos(rp.slope),
        kn.C_SETTLE: rp.settle_time,
        kn.C_RAMP: max(float(rp.ramp_time), 1e-6),  # robot.cpg_ramp's guard
        kn.C_GYRO_ALPHA: 1.0 - np.exp(-2.0 * np.pi * rp.gyro_cutoff * phys_dt),  # first-order IIR gain
        kn.C_FALL_H: rp.fall_height,
        kn.C_FALL_TILT: rp.fall_tilt,
        kn.C_X0: mp.X0,
        kn.C_Z0: mp.Z0,
        kn.C_A_X: mp.A_x,
        kn.C_A_Z: mp.A_z,
        kn.C_Y0_L: mp.Y0_l,
        kn.C_Y0_R: mp.Y0_r,
        kn.C_KAPPA: 1.0 / np.float64(mp.R_desired),
        kn.C_LAT_CORR: mp.lateral_correction,
        kn.C_HIP_Y: kin.HIP_Y,
        kn.C_HIP_DROP: kin.HIP_DROP,
        kn.C_L_THIGH: kin.L_THIGH,
        kn.C_L_SHANK: kin.L_SHANK,
        kn.C_ANKLE_H: kin.ANKLE_H,
        kn.C_D_MIN: d_min,
        kn.C_D_MAX: d_max,
        kn.C_K5: P.startup.k5,
        kn.C_K_H: rw.k_H,
        kn.C_H_PRIME: rw.h_prime,
        kn.C_K_S: rw.k_S,
        kn.C_FALL_R: rw.fall_reward,
        kn.C_VX_SRC: rw.v_x_source,
        kn.C_FALL_RULE: rw.fall_on_reward,
        kn.C_L_TAU: lp.tau,
        kn.C_L_ALPHA: lp.alpha,
        kn.C_KAPPA_C: lp.kappa_c,
        kn.C_BETA_MU: lp.beta_mu,
        kn.C_BETA_SIGMA: lp.beta_sigma,
        kn.C_KAPPA_MU: lp.kappa_mu,
        kn.C_KAPPA_SIGMA: lp.kappa_sigma,
        kn.C_RATE: lp.rate_scale,
        kn.C_TERMINAL: lp.terminal_value,
        kn.C_USE_POLICY: tp.use_policy,
        kn.C_LEARN: tp.learn,
        kn.C_NOISE_SCALE: tp.noise_scale,
        kn.C_X_LO0: policy.x_low[0],
        kn.C_X_LO1: policy.x_low[1],
        kn.C_X_HI0: policy.x_high[0],
        kn.C_X_HI1: policy.x_high[1],
        kn.C_PELVIS: c["pelvis_body"],
        kn.C_SOLE_L: sites[0],
        kn.C_SOLE_R: sites[1],
        kn.C_FOOT_L: c["foot_bodies"][0],
        kn.C_FOOT_R: c["foot_bodies"][1],
        kn.C_OBS_DELAY: 0,
        kn.C_OBS_NOISE: 0.0,  # the sensor is the lane's, not the file's (native.Lane)
    }
    if abs(float(lp.dt) - float(c["learn_dt"])) > 1e-9:
        raise ValueError(f"{policy.path}: learner.dt = {lp.dt} differs from the controller's learn_dt {c['learn_dt']}")
    cst = np.full(kn.N_CONST, np.nan)
    for i, v in vals.items():
        cst[i] = float(v)
    return cst
