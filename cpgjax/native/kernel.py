"""The compiled per-lane arithmetic of the native backend: controller, NGnet, learner, reward.

Every function here is the one NumPy/native implementation of its equation (cpgjax/numpy_controller.py
and cpgjax/native/lane.py call these, nothing else repeats them); tests/test_native_kernel.py holds
each to its JAX counterpart. They are compiled with numba (`numba.njit`, cached on disk) when numba
is importable and run as plain Python otherwise (same numbers, slower): the code is written for the
compiler, scalar loops over small arrays in float64.

Parameters travel in one float64 vector `cst` whose slots are the module constants below (built by
cpgjax.native.lane.constants from a policy file's parameters); the state of a lane in the float64
vector `st` (slots S_*), the learner's (6, K) array `lw` (rows L_*), the protocol counters in the
int64 vector `ctr` (slots CTR_*) and the NGnet layout `net` (K, 4): centres (roll, pitch), scales
(roll, pitch).

The physics steps are MuJoCo's own C functions (mj_step, mj_rnePostConstraint: `mj_physics`) of
the library the Python bindings load, called on the bindings' MjModel/MjData addresses
(`_address`): linked into the compiled code by numba (so that a whole run of learning steps,
`run_steps`, is one call with no Python in between), through ctypes otherwise.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os

import mujoco
import numpy as np

try:
    import numba
    from numba import njit as _njit

    def jit(f):
        # error_model="numpy": a float division by zero gives inf or nan, as in JAX (where the
        # lane's non-finite checks stop it and count it as diverged), instead of numba's default
        # Python semantics, which raise ZeroDivisionError and end the whole sweep (eq 27's sigma^2,
        # sigma of eq 33, underflows to 0 once w_sigma falls below about -372: seen in a sweep)
        return _njit(cache=True, nogil=True, error_model="numpy")(f)

    COMPILED = not numba.config.DISABLE_JIT
except ImportError:  # run as plain Python

    def jit(f):
        return f

    COMPILED = False


def _mujoco_library() -> str:
    """The MuJoCo shared library the Python bindings load (next to them in the mujoco package)."""
    here = os.path.dirname(mujoco.__file__)
    libs = sorted(
        p for pat in ("libmujoco*.so*", "libmujoco*.dylib", "mujoco*.dll") for p in glob.glob(os.path.join(here, pat))
    )
    if not libs:
        raise ImportError(f"cpgjax.native: no MuJoCo library (libmujoco) next to the bindings in {here}")
    return libs[0]


def _mujoco_functions(*names):
    """MuJoCo's C functions `names`, each (mjModel*, mjData*) -> void taking the two addresses:
    symbols numba links against (cacheable) when compiling, else ctypes functions."""
    if COMPILED:
        import llvmlite.binding as llvm
        from numba import types

        llvm.load_library_permanently(_mujoco_library())
        return tuple(types.ExternalFunction(n, types.void(types.uintp, types.uintp)) for n in names)
    lib = ctypes.CDLL(_mujoco_library())
    out = []
    for n in names:
        f = getattr(lib, n)
        f.argtypes, f.restype = [ctypes.c_size_t, ctypes.c_size_t], None
        out.append(f)
    return tuple(out)


_mj_step, _mj_rne_post = _mujoco_functions("mj_step", "mj_rnePostConstraint")


# cst slots: time steps, eq 1-3 (CPG; its 6 x 6 W is a separate argument), eq 14-15 (feedback),
# robot, eqs 4-12 (mapper), leg geometry, start-up controller, eq 29 (reward), eqs 16-28
# (learner), protocol switches, NGnet box.
(
    C_LEARN_DT,
    C_PHYS_DT,
    C_CPG_DT,
    C_N_CPG,
    C_TAU,
    C_TAU_P,
    C_C,
    C_GAMMA,
    C_H_ER,
    C_H_VSR,
    C_MG,
    C_A5_MAX,
    C_SIN_SLOPE,
    C_COS_SLOPE,
    C_SETTLE,
    C_RAMP,
    C_GYRO_ALPHA,
    C_FALL_H,
    C_FALL_TILT,
    C_X0,
    C_Z0,
    C_A_X,
    C_A_Z,
    C_Y0_L,
    C_Y0_R,
    C_KAPPA,
    C_LAT_CORR,
    C_HIP_Y,
    C_HIP_DROP,
    C_L_THIGH,
    C_L_SHANK,
    C_ANKLE_H,
    C_D_MIN,
    C_D_MAX,
    C_K5,
    C_K_H,
    C_H_PRIME,
    C_K_S,
    C_FALL_R,
    C_VX_SRC,
    C_FALL_RULE,
    C_L_TAU,
    C_L_ALPHA,
    C_KAPPA_C,
    C_BETA_MU,
    C_BETA_SIGMA,
    C_KAPPA_MU,
    C_KAPPA_SIGMA,
    C_RATE,
    C_TERMINAL,
    C_USE_POLICY,
    C_LEARN,
    C_NOISE_SCALE,
    C_X_LO0,
    C_X_LO1,
    C_X_HI0,
    C_X_HI1,
    C_PELVIS,
    C_SOLE_L,
    C_SOLE_R,
    C_FOOT_L,
    C_FOOT_R,
    C_OBS_DELAY,
    C_OBS_NOISE,
) = range(64)
N_CONST = 64
MAX_DELAY = 7  # most learning steps of input delay (cpgjax.proxy.MAX_DELAY; tests hold them equal)

# st slots: CPG z, z' (eqs 1-2), gyro filter, sole forces [left, right] (N), pelvis roll (rad) after
# the last physics step, time since reset (s), sticky fall / non-finite flags, the step's v_x and
# v_x_stance (m/s), pelvis x and the soles' x in the pelvis frame at the step's start (m), trial
# return and speed sum, learner scalars (w_sigma, e_sigma, has_prev, delta), the step's a5, v, noise;
# the policy input's noise obs_noise n_k of this step (2) and its delay ring (trial.py "Policy input":
# obs_{k-1}, ..., obs_{k-MAX_DELAY}, newest first, (roll, pitch) pairs).
S_Z, S_ZP, S_FILT = 0, 6, 12
(
    S_F_L,
    S_F_R,
    S_ROLL,
    S_T,
    S_FELL,
    S_NAN,
    S_V_X,
    S_V_X_ST,
    S_X0,
    S_SOLE0_L,
    S_SOLE0_R,
    S_RET,
    S_SPEED,
    S_W_SIGMA,
    S_E_SIGMA,
    S_HAS_PREV,
    S_DELTA,
    S_A5,
    S_V,
    S_NOISE,
    S_XN,
) = range(15, 36)
S_RING = 37
N_STATE = S_RING + 2 * MAX_DELAY

# lw rows: critic and policy-mean weights (eqs 30, 32), their traces (eqs 23, 27), the previous
# step's basis, and this step's basis b(x_k) (scratch between `act` and `learn`).
L_W_C, L_W_MU, L_E_C, L_E_MU, L_B_PREV, L_B = range(6)
N_LW = 6

# ctr slots: learning steps taken, trials completed, steps into the trial, the trial's switch step,
# success streak, success trial (-1 none), falls, non-finite trials, diverged, stopped, snapshots taken
(
    CTR_STEP,
    CTR_TRIAL,
    CTR_TRIAL_STEP,
    CTR_SWITCH,
    CTR_STREAK,
    CTR_SUCCESS,
    CTR_FALLS,
    CTR_NANS,
    CTR_DIVERGED,
    CTR_STOPPED,
    CTR_SNAPS,
) = range(11)
N_CTR = 11

# codes `learn` returns
STEP_GOES_ON, STEP_ENDS, STEP_ENDS_DIVERGED = 0, 1, 2


# ----------------------------------------------------------------------------------------------
# CPG, feedback (eqs 1-3, 13-15)
# ----------------------------------------------------------------------------------------------


@jit
def cpg_euler(W, tau, tau_p, c, gamma, z, zp, a, dt, n):
    """n explicit-Euler steps over dt (s) of eqs 1-3 in place on z, zp (6,) with feedback a (6,);
    W[j, k] the inhibition from unit k+1 to unit j+1."""
    q = np.empty(6)
    for _ in range(n):
        for j in range(6):
            q[j] = z[j] if z[j] > 0.0 else 0.0  # eq 3
        for j in range(6):
            wq = 0.0
            for k in range(6):
                wq += W[j, k] * q[k]
            z[j] = z[j] + dt * ((-z[j] - wq - gamma * zp[j] + c + a[j]) / tau)  # eq 1
            zp[j] = zp[j] + dt * ((-zp[j] + q[j]) / tau_p)  # eq 2


@jit
def feedback_vector(a1, a5, out):
    """Eq 13 with a3 = a1: out (6,) = (a1, -a1, a1, -a1, a5, -a5)."""
    out[0], out[1], out[2], out[3], out[4], out[5] = a1, -a1, a1, -a1, a5, -a5


@jit
def cpg_ramp(cst, t):
    """CPG output multiplier at t s after reset (robot.cpg_ramp): 0 while settling, then linear to 1."""
    return min(max((t - cst[C_SETTLE]) / cst[C_RAMP], 0.0), 1.0)


@jit
def a1_reflex(h_ER, h_VSR, f_z_r, f_z_l, mg, theta_roll):
    """Eq 14: a1 = h_ER (f_z_r - f_z_l)/mg + h_VSR theta_roll (N, N, N, rad)."""
    return h_ER * (f_z_r - f_z_l) / mg + h_VSR * theta_roll


@jit
def saturate(v, a_max):
    """Eq 15: a = a_max (2/pi) arctan(pi/2 v) (scalar)."""
    return a_max * (2.0 / math.pi) * math.atan(0.5 * math.pi * v)


@jit
def startup_a5(k5, a5_max, roll_rate):
    """The start-up controller (cpgjax.startup): a5_max g(k5 roll_rate / a5_max), roll rate in rad/s."""
    return saturate(k5 * roll_rate / a5_max, a5_max)


# ----------------------------------------------------------------------------------------------
# mapper (eqs 4-12) and leg IK (cpgjax.kinematics)
# ----------------------------------------------------------------------------------------------


@jit
def foot_pose(cst, side, dq_z, dq_x):
    """(p_x, p_y, p_z, p_yaw) of foot `side` (0 left, 1 right) for dq_z = q1 - q2, dq_x = q5 - q6."""
    sgn = -1.0 if side == 0 else 1.0
    Y0 = cst[C_Y0_L] if side == 0 else cst[C_Y0_R]
    kappa = cst[C_KAPPA]  # 1 / R_desired, 0 straight
    one_plus = 1.0 + kappa * Y0  # (R + Y0) / R
    rho = kappa / one_plus  # 1 / (R + Y0)
    p_z = cst[C_Z0] + sgn * cst[C_A_Z] * dq_z  # eqs 4-5
    d = sgn * (one_plus * cst[C_A_X]) * dq_x  # eq 8: p_x - X0 of eqs 9-10
    p_x = cst[C_X0] + d
    p_yaw = -d * rho  # eq 11
    half = 0.5 * p_yaw
    sinc = math.sin(half) / half if half != 0.0 else 1.0
    p_y = Y0 - cst[C_LAT_CORR] * (0.5 * d * d * rho * sinc * sinc)  # eq 12, (1 - cos p_yaw)(R + Y0)
    return p_x, p_y, p_z, p_yaw


@jit
def leg_ik(cst, side, p_x, p_y, p_z, p_yaw, out, at):
    """Joint angles of leg `side` (hip yaw, roll, pitch, knee, ankle pitch, roll; rad) into
    out[at:at + 6] for its foot pose: cpgjax.kinematics.ik, the hip rotation
    R_z(yaw) R_x(-ankle_roll) R_y(-(ankle_pitch + knee)) multiplied out. The hip-ankle distance
    is clamped to [D_MIN, D_MAX]."""
    cy, sy = math.cos(p_yaw), math.sin(p_yaw)
    r_x = -p_x  # hip - ankle in the pelvis frame: sole at -p_z, ankle ANKLE_H above it
    r_y = (cst[C_HIP_Y] if side == 0 else -cst[C_HIP_Y]) - p_y
    r_z = p_z - cst[C_ANKLE_H] - cst[C_HIP_DROP]
    f_x, f_y, f_z = cy * r_x + sy * r_y, cy * r_y - sy * r_x, r_z  # in the yawed foot frame
    dist = math.sqrt(f_x * f_x + f_y * f_y + f_z * f_z)
    d_c = min(max(dist, cst[C_D_MIN]), cst[C_D_MAX])
    if dist < 1e-9:
        f_x, f_y, f_z = 0.0, 0.0, cst[C_D_MIN]
    else:
        scale = d_c / dist
        f_x, f_y, f_z = f_x * scale, f_y * scale, f_z * scale
    L1, L2 = cst[C_L_THIGH], cst[C_L_SHANK]
    cos_k = (d_c * d_c - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
    knee = math.acos(min(max(cos_k, -1.0), 1.0))
    ankle_roll = math.atan2(f_y, f_z)
    w_z = math.sqrt(f_y * f_y + f_z * f_z)
    ankle_pitch = math.atan2(-L1 * math.sin(knee), L1 * math.cos(knee) + L2) - math.atan2(f_x, w_z)
    ca, sa = math.cos(-ankle_roll), math.sin(-ankle_roll)
    b = -(ankle_pitch + knee)
    cb, sb = math.cos(b), math.sin(b)
    out[at] = math.atan2(sy * ca, cy * ca)  # entries (0,1), (1,1) of the hip rotation
    out[at + 1] = math.asin(min(max(sa, -1.0), 1.0))  # (2,1)
    out[at + 2] = math.atan2(ca * sb, ca * cb)  # (2,0), (2,2)
    out[at + 3] = knee
    out[at + 4] = ankle_pitch
    out[at + 5] = ankle_roll


@jit
def leg_targets(cst, dq_z, dq_x, out):
    """The 12 servo targets [left 6, right 6] (rad) into out for the mapper inputs dq_z, dq_x."""
    for side in range(2):
        p_x, p_y, p_z, p_yaw = foot_pose(cst, side, dq_z, dq_x)
        leg_ik(cst, side, p_x, p_y, p_z, p_yaw, out, 6 * side)


# ----------------------------------------------------------------------------------------------
# one physics step's controller and sensors (cpgjax.robot.step's substep)
# ----------------------------------------------------------------------------------------------


@jit
def control(cst, W, st, ctrl):
    """Before a physics step: eq 14 a1 from the roll and sole forces of the last one, eq 13's
    feedback with the step's a5, C_N_CPG Euler steps of the CPG, the settle/ramp factor and the
    mapper + IK into ctrl (the servo targets)."""
    a1 = a1_reflex(cst[C_H_ER], cst[C_H_VSR], st[S_F_R], st[S_F_L], cst[C_MG], st[S_ROLL])  # eq 14
    a = np.empty(6)
    feedback_vector(a1, st[S_A5], a)  # eq 13
    z, zp = st[S_Z : S_Z + 6], st[S_ZP : S_ZP + 6]
    cpg_euler(W, cst[C_TAU], cst[C_TAU_P], cst[C_C], cst[C_GAMMA], z, zp, a, cst[C_CPG_DT], int(cst[C_N_CPG]))
    ramp = cpg_ramp(cst, st[S_T] + cst[C_PHYS_DT])
    q0, q1 = max(z[0], 0.0), max(z[1], 0.0)
    q4, q5 = max(z[4], 0.0), max(z[5], 0.0)
    leg_targets(cst, ramp * (q0 - q1), ramp * (q4 - q5), ctrl)


@jit
def roll_pitch(cst, xmat):
    """Pelvis (roll, pitch) wrt gravity from its floor-frame rotation (9,): the last row of
    R_y(-slope) R, roll > 0 leaning right."""
    s, c = cst[C_SIN_SLOPE], cst[C_COS_SLOPE]
    r20, r21, r22 = s * xmat[0] + c * xmat[6], s * xmat[1] + c * xmat[7], s * xmat[2] + c * xmat[8]
    return math.atan2(r21, r22), math.asin(min(max(-r20, -1.0), 1.0))


@jit
def mj_physics(model_address, data_address):
    """One MuJoCo physics step (mj_step), then mj_rnePostConstraint for the bodies' contact forces
    (cfrc_ext; the dynamics do not read them)."""
    _mj_step(model_address, data_address)
    _mj_rne_post(model_address, data_address)


@jit
def bare_steps(model_address, data_address, n):
    """n mj_step calls from compiled code: the bare physics a timing compares the kernel with."""
    for _ in range(n):
        _mj_step(model_address, data_address)


@jit
def rne_post(model_address, data_address):
    """mj_rnePostConstraint (the bodies' contact forces cfrc_ext, e.g. after mj_forward)."""
    _mj_rne_post(model_address, data_address)


@jit
def sense(cst, st, qvel, xmat, cfrc_ext, filt):
    """After a physics step (and mj_rnePostConstraint): the sole forces [left, right], N -- the
    floor-normal (world z: the slope tilts gravity, not the floor) component of each foot's
    contact force, which for floor contacts is the sum of their normal forces; the pelvis roll;
    the gyro low-pass and the time (if filt)."""
    st[S_F_L], st[S_F_R] = cfrc_ext[int(cst[C_FOOT_L]), 5], cfrc_ext[int(cst[C_FOOT_R]), 5]
    p = int(cst[C_PELVIS])
    st[S_ROLL] = roll_pitch(cst, xmat[p])[0]
    if filt:
        al = cst[C_GYRO_ALPHA]
        for j in range(3):
            st[S_FILT + j] += al * (qvel[3 + j] - st[S_FILT + j])  # first-order IIR
        st[S_T] += cst[C_PHYS_DT]


@jit
def soles_x(cst, site_xpos, xpos, xmat):
    """x of the sole reference points [left, right] in the pelvis frame, m ((site - pelvis) . R[:, 0])."""
    p = int(cst[C_PELVIS])
    out = np.empty(2)
    for s in range(2):
        site = int(cst[C_SOLE_L + s])
        out[s] = (
            (site_xpos[site, 0] - xpos[p, 0]) * xmat[p, 0]
            + (site_xpos[site, 1] - xpos[p, 1]) * xmat[p, 3]
            + (site_xpos[site, 2] - xpos[p, 2]) * xmat[p, 6]
        )
    return out


@jit
def end_env_step(cst, st, qpos, qvel, xmat, site_xpos, xpos):
    """After the learning step's physics steps (cpgjax.robot.step's end): v_x over the step, the
    stance sole's v_x_stance (the foot with the larger force), the sticky non-finite flag (qpos,
    qvel or the CPG) and fall flag; the pelvis x and soles' x are kept for the next step."""
    dt = cst[C_LEARN_DT]
    st[S_V_X] = (qpos[0] - st[S_X0]) / dt
    sx = soles_x(cst, site_xpos, xpos, xmat)
    stance = 1 if st[S_F_R] > st[S_F_L] else 0  # argmax: the left foot on a tie
    st[S_V_X_ST] = -(sx[stance] - st[S_SOLE0_L + stance]) / dt
    st[S_SOLE0_L], st[S_SOLE0_R] = sx[0], sx[1]
    roll, pitch = roll_pitch(cst, xmat[int(cst[C_PELVIS])])
    finite = True
    for v in st[S_Z : S_Z + 6]:
        finite = finite and math.isfinite(v)
    for v in qpos:
        finite = finite and math.isfinite(v)
    for v in qvel:
        finite = finite and math.isfinite(v)
    if not finite:
        st[S_NAN] = 1.0
    if st[S_NAN] > 0 or qpos[2] < cst[C_FALL_H] or abs(roll) > cst[C_FALL_TILT] or abs(pitch) > cst[C_FALL_TILT]:
        st[S_FELL] = 1.0
    st[S_X0] = qpos[0]


# ----------------------------------------------------------------------------------------------
# NGnet (eqs 30-33) and the Kimura learner (eqs 16-28; cpgjax/learner.py's discretisation)
# ----------------------------------------------------------------------------------------------


@jit
def basis(net, lo0, lo1, hi0, hi1, x0, x1, out):
    """Normalised Gaussian basis b(x) (eq 31) into out (K,) for x = (x0, x1) rad/s clipped to the box."""
    x0 = min(max(x0, lo0), hi0)
    x1 = min(max(x1, lo1), hi1)
    K = net.shape[0]
    zmax = -np.inf
    for k in range(K):
        u0, u1 = net[k, 2] * (x0 - net[k, 0]), net[k, 3] * (x1 - net[k, 1])
        out[k] = -(u0 * u0 + u1 * u1)
        zmax = max(zmax, out[k])
    total = 0.0
    for k in range(K):
        out[k] = math.exp(out[k] - zmax)
        total += out[k]
    for k in range(K):
        out[k] /= total


@jit
def dot(a, b):
    s = 0.0
    for k in range(a.shape[0]):
        s += a[k] * b[k]
    return s


@jit
def sigmoid(w):
    """sigma = 1 / (1 + exp(-w_sigma)) (eq 33)."""
    return 1.0 / (1.0 + math.exp(-w))


@jit
def finite_or_zero(v):
    return v if math.isfinite(v) else 0.0


@jit
def policy_input(cst, st, obs0, obs1):
    """x_k = obs_{k - obs_delay} + obs_noise n_k (trial.policy_input) for obs_k = (obs0, obs1): the
    ring's entry obs_delay - 1 where obs_delay > 0, plus the step's drawn noise st[S_XN:S_XN + 2]."""
    d = int(cst[C_OBS_DELAY])
    if d > 0:
        obs0, obs1 = st[S_RING + 2 * (d - 1)], st[S_RING + 2 * (d - 1) + 1]
    return obs0 + st[S_XN], obs1 + st[S_XN + 1]


@jit
def push_input(cst, st, obs0, obs1):
    """The ring after step k (trial.push_input): obs_k in front, the oldest of the lane's obs_delay dropped."""
    for j in range(int(cst[C_OBS_DELAY]) - 1, 0, -1):
        st[S_RING + 2 * j], st[S_RING + 2 * j + 1] = st[S_RING + 2 * (j - 1)], st[S_RING + 2 * (j - 1) + 1]
    if cst[C_OBS_DELAY] > 0:
        st[S_RING], st[S_RING + 1] = obs0, obs1


@jit
def set_input_noise(cst, st, n0, n1):
    """obs_noise n_k for the standard normals (n0, n1) into st[S_XN:S_XN + 2] (kept 0 at obs_noise 0)."""
    if cst[C_OBS_NOISE] > 0:
        st[S_XN] = cst[C_OBS_NOISE] * n0
        st[S_XN + 1] = cst[C_OBS_NOISE] * n1


@jit
def draw_input_noise(cst, st, rng):
    """`set_input_noise` with n_k ~ N(0, I_2) from rng; nothing drawn at obs_noise 0."""
    if cst[C_OBS_NOISE] > 0:
        n0 = rng.standard_normal()
        set_input_noise(cst, st, n0, rng.standard_normal())


@jit
def act(cst, st, lw, net, obs0, obs1, walking):
    """Before the physics of learning step k: b(x_k) into lw[L_B], v = mu + sigma n (eq 17, n =
    st[S_NOISE] already scaled by noise_scale), and the applied a5 (eq 15 of v where the learner
    drives, the start-up controller otherwise) into st[S_V], st[S_A5]. x_k = obs (non-finite -> 0)."""
    x0 = obs0 if math.isfinite(obs0) else 0.0
    x1 = obs1 if math.isfinite(obs1) else 0.0
    b = lw[L_B]
    basis(net, cst[C_X_LO0], cst[C_X_LO1], cst[C_X_HI0], cst[C_X_HI1], x0, x1, b)
    v = dot(lw[L_W_MU], b) + sigmoid(st[S_W_SIGMA]) * st[S_NOISE]  # eqs 17, 32, 33
    st[S_V] = v
    if walking and cst[C_USE_POLICY] > 0:
        st[S_A5] = saturate(v, cst[C_A5_MAX])  # eq 15
    else:
        st[S_A5] = startup_a5(cst[C_K5], cst[C_A5_MAX], x0)


@jit
def reward(cst, h1, v_x, v_x_stance, fell):
    """Eq 29: k_H (h1 - h') + k_S v (v: pelvis v_x, or v_x_stance where v_x_source = 1);
    fall_reward on a fall."""
    if fell:
        return cst[C_FALL_R]
    v = v_x_stance if cst[C_VX_SRC] > 0.5 else v_x
    return cst[C_K_H] * (h1 - cst[C_H_PRIME]) + cst[C_K_S] * v


@jit
def reward_fall(cst, r):
    """reward.reward_fall: r <= fall_reward where fall_on_reward is 1 (sec. 4.2's end of a trial)."""
    return cst[C_FALL_RULE] > 0.5 and r <= cst[C_FALL_R]


@jit
def trace_decay(cst):
    """(1 - dt/kappa_c, 1 - dt/kappa_mu, 1 - dt/kappa_sigma): the Euler trace factors of eqs 23, 27."""
    dt = cst[C_LEARN_DT]
    return 1.0 - dt / cst[C_KAPPA_C], 1.0 - dt / cst[C_KAPPA_MU], 1.0 - dt / cst[C_KAPPA_SIGMA]


@jit
def learner_act(cst, st, lw, b, v):
    """learner.act's trace step on lw/st in place for basis b, sampled v (eqs 23, 27); stores b as
    b_prev, sets has_prev."""
    dt = cst[C_LEARN_DT]
    dc, dm, ds = trace_decay(cst)
    mu = dot(lw[L_W_MU], b)
    sigma = sigmoid(st[S_W_SIGMA])
    gm = (v - mu) / (sigma * sigma)
    for k in range(b.shape[0]):
        lw[L_E_C, k] = dc * lw[L_E_C, k] + dt * b[k]  # eq 23
        lw[L_E_MU, k] = dm * lw[L_E_MU, k] + dt * (gm * b[k])  # eq 27 (mu)
        lw[L_B_PREV, k] = b[k]
    g_sigma = ((v - mu) ** 2 - sigma * sigma) / (sigma * sigma) * (1.0 - sigma)
    st[S_E_SIGMA] = ds * st[S_E_SIGMA] + dt * g_sigma  # eq 27 (sigma)
    st[S_HAS_PREV] = 1.0


@jit
def td_error(cst, st, lw, b, r, terminal):
    """delta_k of the move k-1 -> k (backward Euler of eq 22), V(x_k) = terminal_value if terminal;
    0 without a previous step."""
    if st[S_HAS_PREV] == 0.0:
        return 0.0
    dt = cst[C_LEARN_DT]
    v_now = cst[C_TERMINAL] if terminal else dot(lw[L_W_C], b)
    v_prev = dot(lw[L_W_C], lw[L_B_PREV])
    return r + ((1.0 - dt / cst[C_L_TAU]) * v_now - v_prev) / dt  # eq 22


@jit
def update_finite(cst, st, lw, delta):
    """Whether learner.update with TD error delta leaves every weight finite."""
    step = cst[C_LEARN_DT] * cst[C_RATE] * delta
    ok = math.isfinite(st[S_W_SIGMA] + step * cst[C_BETA_SIGMA] * st[S_E_SIGMA])
    for k in range(lw.shape[1]):
        ok = ok and math.isfinite(lw[L_W_C, k] + (step * cst[C_L_ALPHA]) * lw[L_E_C, k])
        ok = ok and math.isfinite(lw[L_W_MU, k] + (step * cst[C_BETA_MU]) * lw[L_E_MU, k])
    return ok


@jit
def learner_update(cst, st, lw, delta):
    """learner.update's weight step with TD error delta (eqs 24, 28) in place."""
    step = cst[C_LEARN_DT] * cst[C_RATE] * delta
    for k in range(lw.shape[1]):
        lw[L_W_C, k] += (step * cst[C_L_ALPHA]) * lw[L_E_C, k]  # eq 24
        lw[L_W_MU, k] += (step * cst[C_BETA_MU]) * lw[L_E_MU, k]  # eq 28 (mu)
    st[S_W_SIGMA] += step * cst[C_BETA_SIGMA] * st[S_E_SIGMA]  # eq 28 (sigma)
    st[S_DELTA] = delta


@jit
def begin_trial(st, lw):
    """learner.begin_trial: zero traces and b_prev, clear has_prev and delta."""
    lw[L_E_C, :] = 0.0
    lw[L_E_MU, :] = 0.0
    lw[L_B_PREV, :] = 0.0
    st[S_E_SIGMA] = 0.0
    st[S_HAS_PREV] = 0.0
    st[S_DELTA] = 0.0


@jit
def learn(cst, st, lw, net, scratch, qpos, walking, timeout_at, trial_step):
    """After the physics of learning step k (trial.advance from the reward on): the non-finite
    test, reward r_{k+1} (eq 29), and where the learner drives and learns, its act (traces of step
    k) and update with b(x_{k+1}) (terminal on a fall; x_{k+1} of the ring after `push_input` and
    the noise n_{k+1} already drawn), discarded if it would leave a weight or v
    non-finite; the trial's return and speed sums. Returns STEP_GOES_ON, STEP_ENDS (fall or
    timeout_at reached by trial_step + 1) or STEP_ENDS_DIVERGED (the update was discarded)."""
    obs0, obs1 = st[S_FILT], st[S_FILT + 1]
    h1, v_x, v_st = qpos[2], st[S_V_X], st[S_V_X_ST]
    nan = (
        st[S_NAN] > 0
        or not math.isfinite(obs0)
        or not math.isfinite(obs1)
        or not math.isfinite(h1)
        or not math.isfinite(v_x)
    )
    v_x = v_x if math.isfinite(v_x) else 0.0
    v_st = v_st if math.isfinite(v_st) else 0.0
    r_walk = reward(cst, h1, v_x, v_st, False)  # eq 29
    fell = st[S_FELL] > 0 or nan or reward_fall(cst, r_walk)  # sec. 4.2
    r = cst[C_FALL_R] if fell else r_walk  # sec. 3.3 (nan is a fall)
    diverged = False
    if walking and cst[C_USE_POLICY] > 0 and cst[C_LEARN] > 0:
        b2 = scratch
        x0, x1 = policy_input(cst, st, finite_or_zero(obs0), finite_or_zero(obs1))  # x_{k+1}
        basis(net, cst[C_X_LO0], cst[C_X_LO1], cst[C_X_HI0], cst[C_X_HI1], x0, x1, b2)
        # act's traces into a copy first: a discarded update leaves the learner as it was
        saved_e_c, saved_e_mu, saved_b = lw[L_E_C].copy(), lw[L_E_MU].copy(), lw[L_B_PREV].copy()
        saved = st[S_E_SIGMA], st[S_HAS_PREV]
        learner_act(cst, st, lw, lw[L_B], st[S_V])
        delta = td_error(cst, st, lw, b2, r, fell)
        if math.isfinite(st[S_V]) and update_finite(cst, st, lw, delta):
            learner_update(cst, st, lw, delta)
        else:
            lw[L_E_C, :] = saved_e_c
            lw[L_E_MU, :] = saved_e_mu
            lw[L_B_PREV, :] = saved_b
            st[S_E_SIGMA], st[S_HAS_PREV] = saved
            diverged = True
    if walking:
        st[S_RET] += r
        st[S_SPEED] += v_st if cst[C_VX_SRC] > 0.5 else v_x
    if diverged:
        st[S_NAN] = 1.0
        st[S_FELL] = 1.0
        return STEP_ENDS_DIVERGED
    if nan:
        st[S_NAN] = 1.0
    if fell:
        st[S_FELL] = 1.0
    return STEP_ENDS if fell or trial_step + 1 >= timeout_at else STEP_GOES_ON


# ----------------------------------------------------------------------------------------------
# learning steps in one compiled call
# ----------------------------------------------------------------------------------------------


@jit
def env_physics(ma, da, n_substeps, cst, W, st, ctrl, qpos, qvel, xmat, site_xpos, xpos, cfrc_ext):
    """One learning step's physics (cpgjax.robot.step) with the a5 in st[S_A5]: n_substeps times
    `control`, `mj_physics`, `sense`; then `end_env_step`. ma, da: the MjModel, MjData addresses."""
    for _ in range(n_substeps):
        control(cst, W, st, ctrl)
        mj_physics(ma, da)
        sense(cst, st, qvel, xmat, cfrc_ext, True)
    end_env_step(cst, st, qpos, qvel, xmat, site_xpos, xpos)


@jit
def learning_step(
    ma,
    da,
    n_substeps,
    cst,
    W,
    st,
    lw,
    net,
    scratch,
    ctr,
    walk_steps,
    z,
    ctrl,
    qpos,
    qvel,
    xmat,
    site_xpos,
    xpos,
    cfrc_ext,
):
    """One learning step of trial.advance (before the environment reset) with its standard normals
    z: the exploration noise noise_scale z[0], `act` on x_k (`policy_input`), `env_physics`, the
    ring's push, the next step's input noise obs_noise (z[1], z[2]) (none read at obs_noise 0),
    `learn`. Returns the step's code (STEP_GOES_ON, STEP_ENDS or STEP_ENDS_DIVERGED); ctr's step
    counter advances, and trial_step unless the trial ended."""
    trial_step, switch = ctr[CTR_TRIAL_STEP], ctr[CTR_SWITCH]
    walking = trial_step >= switch
    st[S_NOISE] = cst[C_NOISE_SCALE] * z[0]
    o0, o1 = finite_or_zero(st[S_FILT]), finite_or_zero(st[S_FILT + 1])
    x0, x1 = policy_input(cst, st, o0, o1)
    act(cst, st, lw, net, x0, x1, walking)
    env_physics(ma, da, n_substeps, cst, W, st, ctrl, qpos, qvel, xmat, site_xpos, xpos, cfrc_ext)
    push_input(cst, st, o0, o1)
    set_input_noise(cst, st, z[1], z[2])
    code = learn(cst, st, lw, net, scratch, qpos, walking, switch + walk_steps, trial_step)
    ctr[CTR_STEP] += 1
    if code == STEP_GOES_ON:
        ctr[CTR_TRIAL_STEP] = trial_step + 1
    return code


def step_draws(cst) -> int:
    """Standard normals a `learning_step` reads: the exploration noise, and the input noise's two
    where obs_noise > 0 (drawn in this order, as `run_steps` and `draw_input_noise` draw them)."""
    return 3 if cst[C_OBS_NOISE] > 0 else 1


@jit
def run_steps(
    ma,
    da,
    n_substeps,
    cst,
    W,
    st,
    lw,
    net,
    scratch,
    ctr,
    walk_steps,
    rng,
    n,
    ctrl,
    qpos,
    qvel,
    xmat,
    site_xpos,
    xpos,
    cfrc_ext,
):
    """Up to n `learning_step`s, each with its standard normals drawn from rng (one, then two
    more where obs_noise > 0); stops early at a trial end. Returns (steps taken, the last step's
    code)."""
    done, code = 0, STEP_GOES_ON
    z = np.zeros(3)
    noisy = cst[C_OBS_NOISE] > 0
    while done < n:
        z[0] = rng.standard_normal()
        if noisy:
            z[1] = rng.standard_normal()
            z[2] = rng.standard_normal()
        code = learning_step(
            ma,
            da,
            n_substeps,
            cst,
            W,
            st,
            lw,
            net,
            scratch,
            ctr,
            walk_steps,
            z,
            ctrl,
            qpos,
            qvel,
            xmat,
            site_xpos,
            xpos,
            cfrc_ext,
        )
        done += 1
        if code != STEP_GOES_ON:
            break
    return done, code
