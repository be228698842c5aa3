"""Heading drift of the straight walk, measured in native MuJoCo, and the interventions that test
each candidate cause (reports/fidelity_drift.md).

Unlike the other analysis modules this one runs the robot: it walks the start-up controller
(cpgjax/startup.py, a5 = a5_max g(k5 roll rate / a5_max), no learning) or a policy file's learned
mean on the native engine's environment (`cpgjax.numpy_controller.NativeEnv`, float64, MuJoCo's C
`mj_step`); a 25 s walk takes about 0.2 s on one core of the development VM.

What it measures (units):

- heading: the pelvis yaw about the world z axis, psi = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))
  of the free joint's quaternion (w, x, y, z), unwrapped, in degrees; > 0 is a turn to the left
  (counter-clockwise seen from above), < 0 to the right.
- `heading_per_20s`: the least-squares slope of the heading over the window [t0, t1] s (default
  [5, 25] s after reset: the 0.3 s settle, the 1 s CPG ramp and the start-up transient left out)
  times 20 s, in degrees per 20 s. The fit averages out the heading's swing within each step
  (about +-1.5 deg per cycle).
- `heading_delta`: heading(t1) - heading(t0) over the window, degrees (noisier by the swing).
- heading at T (`heading_at`): the heading averaged over the gait cycle (0.8 s) ending at T, deg;
  the tables' "heading change 0-20 s" is heading_at(20 s) minus the heading at reset (0).
- `mirror_gap`: for a walk and the walk from the mirror-image start (legs swapped: CPG units
  1 <-> 2, 3 <-> 4, 5 <-> 6), max over time of |psi(t) + psi_mirror(t)| (deg) and of
  |y(t) + y_mirror(t)| (m): zero for a controller, model and solver that are exactly mirror
  symmetric; its growth shows where an asymmetry enters and how the gait amplifies it.

A "setup" (`SETUPS`) is one intervention on the standard straight walk (reference_k2.npz's
parameters: h_ER 0.2, h_VSR 1.8, k5 1, 4 ms, Newton 2 iterations, start-up controller throughout):
the other leg first, a mirrored sole contact order, the right leg first in the kinematic tree,
smaller time steps, a converged solver, other start-up gains, a slower ramp, and planted
asymmetries of known sign (a turn radius, a trunk COM offset, an a5 bias, a one-sided hip yaw).
`POLICY_SETUPS` walk a learned policy (`--policy`): as learned, from the other leg, its mirror
image, and its mirror-symmetric part alone (`policy_parts`: mu's odd and even parts in the roll
rate). A "start" is a CPG start: seed 0 is cpgjax.oscillator.init_state, z = (0.1, 0, 0.1, 0, 0, 0),
seed s > 0 adds `noise` N(0, 1) from numpy's default_rng(s) to z (as robot.reset's reset_noise).

`symmetry_report` checks each piece of the controller and the model for mirror symmetry directly
(mapper, IK, reflexes, CPG, start-up feedback, the MJCF's left/right bodies, one physics step).
`learn_policy` / `learned_rows` learn policies from scratch on the native engine (cpgjax.native.Lane)
and walk them.

    .venv/bin/python -m analysis.heading                          # every setup, seeds 0-7
    .venv/bin/python -m analysis.heading --setup baseline --setup other-leg-first --seeds 16
    .venv/bin/python -m analysis.heading --seeds 16 --window 25 65  # 65 s walks, fitted over 25-65 s
    .venv/bin/python -m analysis.heading --timeline --seeds 16    # heading at 1, 2, ... 25 s
    .venv/bin/python -m analysis.heading --symmetry               # the piece-by-piece checks
    .venv/bin/python -m analysis.heading --mirror --seeds 4       # mirror_gap of every setup
    .venv/bin/python -m analysis.heading --policy sweeps/policies/tables_gpu_kS10_lane448.npz [--dose]
    .venv/bin/python -m analysis.heading --learn 12 --k-s 2       # 12 policies learned from scratch

Prints markdown tables (reports/fidelity_drift.md).
"""

from __future__ import annotations

import argparse
import copy
import math
import re
import sys
from pathlib import Path
from typing import Callable, NamedTuple

import mujoco
import numpy as np

import cpgjax.native.kernel as kn
from cpgjax.native import perturb
from cpgjax.native.lane import Env, Lane
from cpgjax.numpy_controller import NativeEnv, startup_a5
from cpgjax.paths import data_path
from cpgjax.policy import Policy

REFERENCE = ("policies", "reference_k2.npz")  # under sweeps/: the standard straight-walk parameters
MIRROR_UNITS = np.array([1, 0, 3, 2, 5, 4])  # CPG unit j's mirror image (units 1 <-> 2, 3 <-> 4, 5 <-> 6)
# per leg joint (hip yaw, roll, pitch, knee, ankle pitch, roll): the sign a mirror image gives the angle
JOINT_MIRROR = np.array([-1.0, -1.0, 1.0, 1.0, 1.0, -1.0])
WINDOW = (5.0, 25.0)  # s after reset over which the heading is fitted


# ----------------------------------------------------------------------------------------------
# the measurement
# ----------------------------------------------------------------------------------------------


def yaw_of(quat: np.ndarray) -> np.ndarray:
    """Unwrapped heading (rad) of quaternions (n, 4) = (w, x, y, z): yaw about the world z axis."""
    return np.unwrap(perturb.yaw_of(quat))


def heading_per_20s(t: np.ndarray, yaw: np.ndarray, window: tuple[float, float] = WINDOW) -> float:
    """Least-squares slope of yaw (rad, unwrapped) over t in [window] (s), times 20 s, in degrees."""
    sel = (t >= window[0]) & (t <= window[1])
    if sel.sum() < 2:
        return float("nan")
    slope = np.polyfit(t[sel], yaw[sel], 1)[0]
    return float(np.degrees(slope) * 20.0)


def heading_delta(t: np.ndarray, yaw: np.ndarray, window: tuple[float, float] = WINDOW) -> float:
    """yaw at the window's end minus at its start (nearest samples), degrees."""
    i0, i1 = int(np.argmin(np.abs(t - window[0]))), int(np.argmin(np.abs(t - window[1])))
    return float(np.degrees(yaw[i1] - yaw[i0]))


class Walk(NamedTuple):
    """One walk's trace, one sample per 16 ms learning step (after the step)."""

    t: np.ndarray  # (T,) s since reset
    pos: np.ndarray  # (T, 3) pelvis origin, world, m
    quat: np.ndarray  # (T, 4) pelvis orientation (w, x, y, z)
    z: np.ndarray  # (T, 6) CPG membrane potentials
    f_z: np.ndarray  # (T, 2) sole forces [left, right], N
    fell: bool

    @property
    def yaw(self) -> np.ndarray:
        return yaw_of(self.quat)


# ----------------------------------------------------------------------------------------------
# setups: the interventions
# ----------------------------------------------------------------------------------------------


class Setup(NamedTuple):
    """One intervention. xml: edits the MJCF text; timestep: physics step (s); cst: kernel constant
    slot -> value; mirror_start: start from the mirror image of the CPG start; hip_yaw_offset:
    a constant (left, right) added to the hip yaw servo targets (rad), a planted asymmetry."""

    name: str
    doc: str
    xml: Callable[[str], str] | None = None
    timestep: float | None = None
    cst: dict | None = None
    mirror_start: bool = False
    hip_yaw_offset: tuple[float, float] | None = None
    a5_bias: float = 0.0  # a constant added to the applied a5 (after eq 15), a planted even feedback term
    # a learned policy's transform: "odd" (its mirror-symmetric part), "mirror", or "even=LAMBDA" (odd + LAMBDA even)
    policy: str | None = None


def _sole_order_mirrored(xml: str) -> str:
    """Right foot's four sole spheres listed in the mirror order of the left foot's (outer first)."""

    def swap(m):
        return m.group(1) + ("-0.03" if m.group(2) == " 0.03" else " 0.03") + m.group(3)

    return re.sub(
        r'(<geom name="sole_r_\w+" class="sole" pos="\s?-?0\.0[0-9]+ +)(-0\.03| 0\.03)( -0\.03"/>)', swap, xml
    )


def _right_leg_first(xml: str) -> str:
    """The right leg's body subtree declared before the left one's (bodies, joints, contacts in
    that order; actuators unchanged, so the controls stay [left 6, right 6])."""
    i_l = xml.index("      <!-- LEFT LEG")
    i_r = xml.index("      <!-- RIGHT LEG")
    i_end = xml.index("    </body>\n  </worldbody>")
    return xml[:i_l] + xml[i_r:i_end] + xml[i_l:i_r] + xml[i_end:]


def _solver(iterations: int, ls_iterations: int) -> Callable[[str], str]:
    def edit(xml: str) -> str:
        xml = xml.replace(
            'iterations="2" ls_iterations="5"', f'iterations="{iterations}" ls_iterations="{ls_iterations}"'
        )
        return xml.replace('<option timestep="0.004"', '<option tolerance="1e-12" timestep="0.004"')

    return edit


def _trunk_com(dy: float) -> Callable[[str], str]:
    def edit(xml: str) -> str:
        old = '<inertial pos="0 0 0" mass="2.40"'
        if old not in xml:
            raise ValueError("no trunk inertial in the model")
        return xml.replace(old, f'<inertial pos="0 {dy!r} 0" mass="2.40"')

    return edit


SETUPS: dict[str, Setup] = {
    s.name: s
    for s in (
        Setup("baseline", "the standard walk: 4 ms, Newton 2 iterations, unit 1 starts (right leg lengthens first)"),
        Setup(
            "other-leg-first",
            "CPG start mirrored: z = (0, 0.1, 0, 0.1, 0, 0) (+ the mirrored noise)",
            mirror_start=True,
        ),
        Setup("sole-order-mirrored", "right sole spheres in the mirror order of the left's", xml=_sole_order_mirrored),
        Setup(
            "right-leg-first", "right leg first in the kinematic tree (and in the contact list)", xml=_right_leg_first
        ),
        Setup("dt-2ms", "physics step 2 ms (CPG 1 ms, 8 physics steps per learning step)", timestep=0.002),
        Setup("dt-1ms", "physics step 1 ms", timestep=0.001),
        Setup("solver-converged", "Newton 50 iterations, 50 line-search, tolerance 1e-12", xml=_solver(50, 50)),
        Setup("no-extensor-reflex", "h_ER = 0 (eq 14's load term off)", cst={kn.C_H_ER: 0.0}),
        Setup("k5=0.5", "start-up gain k5 = 0.5", cst={kn.C_K5: 0.5}),
        Setup("k5=2", "start-up gain k5 = 2", cst={kn.C_K5: 2.0}),
        Setup("ramp-3s", "CPG ramp 3 s instead of 1 s (a gentler start)", cst={kn.C_RAMP: 3.0}),
        Setup("planted R=+2m", "turning controller R_desired = +2 m (a right turn by design)", cst={kn.C_KAPPA: 0.5}),
        Setup("planted COM 2mm right", "trunk COM moved 2 mm to the right (-y)", xml=_trunk_com(-0.002)),
        Setup("planted a5 bias +0.05", "a5 + 0.05 (an even term in the feedback)", a5_bias=0.05),
        Setup("planted hip yaw", "left hip yaw target +0.01 rad (left toe out)", hip_yaw_offset=(0.01, 0.0)),
    )
}


POLICY_SETUPS: dict[str, Setup] = {
    s.name: s
    for s in (
        Setup("learned", "the policy's mean after 3 s of start-up, unit 1 starts"),
        Setup("learned, other leg first", "the same, mirrored CPG start", mirror_start=True),
        Setup("learned, mirror policy", "mu'(r, p) = -mu(-r, p): the mirror image of the policy", policy="mirror"),
        Setup("learned, odd part only", "mu_odd(r, p) = (mu(r, p) - mu(-r, p)) / 2: its symmetric part", policy="odd"),
        Setup(
            "learned, odd part, other leg first",
            "the symmetric part, mirrored CPG start",
            policy="odd",
            mirror_start=True,
        ),
    )
}


def roll_mirror_index(policy: Policy) -> np.ndarray:
    """(K,) index of each NGnet basis function's mirror image (roll rate negated, pitch rate kept):
    b_k(-r, p) = b_{index[k]}(r, p). ValueError where the grid, widths or box are not symmetric."""
    c, s = policy.centres, policy.scales
    idx = np.empty(len(c), int)
    for k in range(len(c)):
        hit = np.nonzero((np.abs(c[:, 0] + c[k, 0]) < 1e-6) & (np.abs(c[:, 1] - c[k, 1]) < 1e-6))[0]
        if hit.size != 1 or np.abs(s[hit[0]] - s[k]).max() > 1e-9:
            raise ValueError(f"basis function {k} at {c[k]} has no mirror image in the NGnet grid")
        idx[k] = hit[0]
    if abs(policy.x_low[0] + policy.x_high[0]) > 1e-9:
        raise ValueError("the NGnet box is not symmetric in the roll rate")
    return idx


def policy_parts(policy: Policy) -> tuple[np.ndarray, np.ndarray]:
    """(w_odd, w_even): the weights of mu's odd and even parts in the roll rate, w = w_odd + w_even.
    The odd part is the mirror-symmetric policy (a5 -> -a5 when the roll rate flips); the even part
    breaks the left-right symmetry."""
    w, m = policy.w_mu, roll_mirror_index(policy)
    return 0.5 * (w - w[m]), 0.5 * (w + w[m])


def learn_policy(seed: int, k_S: float = 2.0, after: int = 20, max_trials: int = 300, base: Policy | None = None):
    """A policy learned from scratch on the native engine (cpgjax.native.Lane, the paper's protocol,
    the base file's parameters with reward k_S): zero weights, sigma 0.5, run until `after` trials
    past success or `max_trials`. Returns (policy with the final weights, success trial or -1, trials)."""
    base = base or Policy.load(data_path("sweeps", *REFERENCE))
    p = copy.copy(base)
    p.w_mu, p.w_c, p.w_sigma = np.zeros_like(base.w_mu), np.zeros_like(base.w_c), 0.0
    lane = Lane(p, seed)
    lane.cst[kn.C_K_S] = float(k_S)
    while not lane.stopped:
        lane.run(2000)
        trials, success = int(lane.ctr[kn.CTR_TRIAL]), int(lane.ctr[kn.CTR_SUCCESS])
        if (success >= 0 and trials >= success + after) or trials >= max_trials:
            break
    out = copy.copy(p)
    out.w_mu, out.w_c, out.w_sigma = lane.weights
    return out, int(lane.ctr[kn.CTR_SUCCESS]), int(lane.ctr[kn.CTR_TRIAL])


def variant_policy(base: Policy, xml: str | None = None, timestep: float | None = None) -> Policy:
    """A copy of `base` with another MJCF text and/or physics step: the controller constants (model
    indices, substeps) and the recorded options follow the new model."""
    p = copy.copy(base)
    p.consts, p.metadata = copy.deepcopy(base.consts), copy.deepcopy(base.metadata)
    if xml is not None:
        p.model_xml = xml
    m = mujoco.MjModel.from_xml_string(p.model_xml)
    if timestep is not None:
        c = p.consts
        c["physics_dt"] = float(timestep)
        c["n_substeps"] = int(round(c["learn_dt"] / timestep))
        c["cpg_substeps"] = int(round(timestep / c["cpg_dt"]))
        if abs(c["n_substeps"] * timestep - c["learn_dt"]) > 1e-12 or c["cpg_substeps"] < 1:
            raise ValueError(f"timestep {timestep} must divide the learning step {c['learn_dt']} and be >= cpg_dt")
    m.opt.timestep = float(p.consts["physics_dt"])
    rec = p.metadata["model"]
    for key in rec["opt"]:
        v = np.asarray(getattr(m.opt, key))
        rec["opt"][key] = v.tolist() if v.shape else v.item()
    p.consts["pelvis_body"] = m.body("pelvis").id
    p.consts["foot_bodies"] = [m.body("foot_l").id, m.body("foot_r").id]
    return p


class Walker:
    """Walks one setup from chosen CPG starts: its environment is built once and reset per walk."""

    def __init__(self, setup: Setup, policy: Policy | None = None, learned: bool = False):
        base = policy or Policy.load(data_path("sweeps", *REFERENCE))
        self.setup, self.learned = setup, learned
        self.policy = variant_policy(base, setup.xml(base.model_xml) if setup.xml else None, setup.timestep)
        if setup.policy is not None:
            odd, even = policy_parts(self.policy)
            if setup.policy.startswith("even="):  # the symmetric part plus a multiple of the even part
                self.policy.w_mu = odd + float(setup.policy[5:]) * even
            else:
                self.policy.w_mu = {"odd": odd, "mirror": odd - even}[setup.policy]
        self.env = env = NativeEnv(self.policy)
        for slot, v in (setup.cst or {}).items():
            env.cst[slot] = float(v)
        if setup.cst and kn.C_KAPPA in setup.cst:  # the standing pose follows the mapper
            kn.leg_targets(env.cst, 0.0, 0.0, env.q_stand)
        m = env.model
        # qpos addresses and actuator index of the 12 leg joints, [left 6, right 6] in IK order
        names = [
            f"{j}_{s}" for s in "lr" for j in ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
        ]
        self.qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in names])
        self.act = np.array([m.actuator(n).id for n in names])
        if sorted(self.act.tolist()) != self.act.tolist():
            raise ValueError("actuators must be in IK order [left 6, right 6]")

    def start(self, seed: int, noise: float) -> np.ndarray:
        """CPG z at reset for `seed` (seed 0: init_state; else + noise N(0, 1)), mirrored if the setup says so."""
        z = np.array([0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
        if seed:
            z = z + noise * np.random.default_rng(seed).standard_normal(6)
        return z[MIRROR_UNITS] if self.setup.mirror_start else z

    def _reset(self, z: np.ndarray) -> None:
        env, m, d = self.env, self.env.model, self.env.data
        Env.reset(env, z - np.array([0.1, 0.0, 0.1, 0.0, 0.0, 0.0]))  # adds its argument to init_state
        mujoco.mj_resetData(m, d)  # the same standing start by joint name (the tree order may differ)
        d.qpos[:3] = (0.0, 0.0, env.cst[kn.C_Z0])
        d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        d.qpos[self.qadr] = env.q_stand
        d.ctrl[:] = env.q_stand
        mujoco.mj_forward(m, d)
        kn.rne_post(*env._addr)
        kn.sense(env.cst, env.st, d.qvel, d.xmat, d.cfrc_ext, False)
        env.st[kn.S_X0] = d.qpos[0]
        env.st[kn.S_SOLE0_L : kn.S_SOLE0_R + 1] = kn.soles_x(env.cst, d.site_xpos, d.xpos, d.xmat)

    def walk(self, z0: np.ndarray, duration: float = WINDOW[1]) -> Walk:
        """Walk from CPG start z0 for `duration` s: the start-up controller throughout, or (learned)
        the start-up controller for 3 s after the ramp and then the policy's mean (as run_policy)."""
        env, P = self.env, self.policy.params
        self._reset(np.asarray(z0, np.float64))
        n = int(round(duration / env.learn_dt))
        switch = int(round((3.0 + P.env.robot.settle_time + P.env.robot.ramp_time) / env.learn_dt))
        out = {k: np.empty((n, w)) for k, w in (("pos", 3), ("quat", 4), ("z", 6), ("f_z", 2))}
        t = np.empty(n)
        fell = False
        offset = self.setup.hip_yaw_offset
        for k in range(n):
            obs = np.where(np.isfinite(env.st[kn.S_FILT : kn.S_FILT + 2]), env.st[kn.S_FILT : kn.S_FILT + 2], 0.0)
            if self.learned and k >= switch:
                a5 = self.policy.act(obs)
            else:
                a5 = startup_a5(P.startup, P.env.feedback, obs)
                if self.setup.cst and kn.C_K5 in self.setup.cst:
                    a5 = float(kn.startup_a5(env.cst[kn.C_K5], env.cst[kn.C_A5_MAX], obs[0]))
            a5 += self.setup.a5_bias
            if offset is None:
                st = env.step(a5)
            else:
                st = self._step_offset(a5, offset)
            t[k] = st.t
            out["pos"][k], out["quat"][k] = env.data.qpos[:3], env.data.qpos[3:7]
            out["z"][k], out["f_z"][k] = env.st[kn.S_Z : kn.S_Z + 6], st.f_z
            if st.fell:
                fell = True
                n = k + 1
                break
        return Walk(t[:n], *(out[k][:n] for k in ("pos", "quat", "z", "f_z")), fell)

    def _step_offset(self, a5: float, offset: tuple[float, float]):
        """One learning step with hip yaw offsets added to the servo targets each physics step."""
        env = self.env
        env.st[kn.S_A5] = float(a5)
        d, st, cst = env.data, env.st, env.cst
        for _ in range(env.n_substeps):
            kn.control(cst, env.W, st, d.ctrl)
            d.ctrl[0] += offset[0]
            d.ctrl[6] += offset[1]
            kn.mj_physics(*env._addr)
            kn.sense(cst, st, d.qvel, d.xmat, d.cfrc_ext, True)
        kn.end_env_step(cst, st, d.qpos, d.qvel, d.xmat, d.site_xpos, d.xpos)
        return env._state()


# ----------------------------------------------------------------------------------------------
# summaries
# ----------------------------------------------------------------------------------------------


def heading_at(t: np.ndarray, yaw: np.ndarray, T: float, span: float = 0.8) -> float:
    """Mean heading (deg) over (T - span, T]: one gait cycle (0.8 s), so the in-step swing averages out."""
    sel = (t > T - span - 1e-9) & (t <= T + 1e-9)
    return float(np.degrees(yaw[sel].mean())) if sel.any() else float("nan")


class Stat(NamedTuple):
    mean: float
    std: float
    lo: float
    hi: float
    right: int  # values < 0 (a right turn)
    n: int

    @classmethod
    def of(cls, vals) -> Stat:
        ok = np.array([v for v in vals if math.isfinite(v)])
        if not ok.size:
            return cls(math.nan, math.nan, math.nan, math.nan, 0, 0)
        sd = float(ok.std(ddof=1)) if ok.size > 1 else 0.0
        return cls(float(ok.mean()), sd, float(ok.min()), float(ok.max()), int((ok < 0).sum()), int(ok.size))


class Row(NamedTuple):
    """One setup over its walks (the walks that fell are counted, not averaged)."""

    setup: str
    walks: int
    fell: int
    rate: Stat  # heading_per_20s over WINDOW, deg per 20 s
    start: Stat  # heading_at(WINDOW[0]): the heading the walk has when the window starts, deg
    total: Stat  # heading_at(20 s) - heading at reset: the whole first 20 s, deg
    v_x: float  # mean forward speed over the window, m/s
    per_seed: tuple  # rate of each walk (nan: fell)


def summarise(walks: list[Walk], name: str, window: tuple[float, float] = WINDOW) -> Row:
    rate, start, total, speeds, fell = [], [], [], [], 0
    for r in walks:
        if r.fell or r.t[-1] < window[1] - 0.02:
            fell += 1
            rate.append(math.nan)
            continue
        yaw = r.yaw
        rate.append(heading_per_20s(r.t, yaw, window))
        start.append(heading_at(r.t, yaw, window[0]))
        total.append(heading_at(r.t, yaw, 20.0))
        sel = (r.t >= window[0]) & (r.t <= window[1])
        speeds.append((r.pos[sel][-1, 0] - r.pos[sel][0, 0]) / (r.t[sel][-1] - r.t[sel][0]))
    v = float(np.mean(speeds)) if speeds else math.nan
    return Row(name, len(walks), fell, Stat.of(rate), Stat.of(start), Stat.of(total), v, tuple(rate))


def measure(
    setup: Setup, seeds, noise: float = 0.05, policy: Policy | None = None, learned: bool = False, window=WINDOW
) -> Row:
    """`summarise` of `setup`'s walks from the CPG starts `seeds` over `window` (module docstring)."""
    w = Walker(setup, policy, learned)
    return summarise([w.walk(w.start(int(s), noise), duration=window[1]) for s in seeds], setup.name, window)


def mirror_gap(seed: int = 0, noise: float = 0.05, setup: Setup = SETUPS["baseline"], policy=None, learned=False):
    """A walk and its mirror image (module docstring: the mirrored CPG start and, for a learned
    policy, the mirror policy): the heading of each, and max |psi + psi_m| (deg) and |y + y_m| (m)
    up to 2, 5, 10, 25 s, and the first time the heading gap exceeds 1e-9, 1e-6, 1e-3 deg (dict)."""
    w = Walker(setup, policy, learned)
    transform = {None: "mirror", "mirror": None, "odd": "odd"}[setup.policy] if learned else setup.policy
    mirrored = Walker(setup._replace(mirror_start=not setup.mirror_start, policy=transform), policy, learned)
    a, b = w.walk(w.start(seed, noise)), mirrored.walk(mirrored.start(seed, noise))
    n = min(len(a.t), len(b.t))
    gy = np.abs(np.degrees(a.yaw[:n] + b.yaw[:n]))
    gl = np.abs(a.pos[:n, 1] + b.pos[:n, 1])
    out = {"seed": seed, "heading": heading_per_20s(a.t, a.yaw), "heading_mirror": heading_per_20s(b.t, b.yaw)}
    for T in (2.0, 5.0, 10.0, 25.0):
        sel = a.t[:n] <= T + 1e-9
        out[f"yaw_gap_{T:g}s"], out[f"y_gap_{T:g}s"] = float(gy[sel].max()), float(gl[sel].max())
    for eps in (1e-9, 1e-6, 1e-3):
        hit = np.nonzero(gy > eps)[0]
        out[f"t_yaw_gap>{eps:g}"] = float(a.t[hit[0]]) if hit.size else None
    return out


# ----------------------------------------------------------------------------------------------
# piece-by-piece symmetry
# ----------------------------------------------------------------------------------------------


def _mirror_state(m: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, qadr, dadr):
    """The mirror image (y -> -y) of a free-floating state with the 12 leg joints at qadr/dadr."""
    qp, qv = qpos.copy(), qvel.copy()
    qp[1] = -qpos[1]
    qp[3:7] = qpos[3:7] * np.array([1.0, -1.0, 1.0, -1.0])  # reflected rotation M R M
    qv[:3] = qvel[:3] * np.array([1.0, -1.0, 1.0])
    qv[3:6] = qvel[3:6] * np.array([-1.0, 1.0, -1.0])  # angular velocity: a pseudovector
    sgn = np.concatenate([JOINT_MIRROR, JOINT_MIRROR])
    swap = np.r_[6:12, 0:6]
    qp[qadr] = sgn * qpos[qadr][swap]
    qv[dadr] = sgn * qvel[dadr][swap]
    return qp, qv


def symmetry_report(policy: Policy | None = None, trials: int = 200, seed: int = 0) -> list[tuple[str, float, str]]:
    """(piece, largest mirror error, unit) for each piece, over `trials` random inputs."""
    base = policy or Policy.load(data_path("sweeps", *REFERENCE))
    w = Walker(SETUPS["baseline"], base)
    env, cst, m = w.env, w.env.cst, w.env.model
    rng = np.random.default_rng(seed)
    rows = []
    # mapper (eqs 4-12): left(dq) vs right(-dq) with p_y, p_yaw negated
    err = 0.0
    for _ in range(trials):
        dz, dx = rng.uniform(-1, 1, 2)
        left = np.array(kn.foot_pose(cst, 0, dz, dx))
        right = np.array(kn.foot_pose(cst, 1, -dz, -dx))
        err = max(err, np.abs(left * np.array([1, -1, 1, -1]) - right).max())
    rows.append(("mapper foot_pose, straight (left vs mirrored right)", err, "m / rad"))
    # IK: left leg for a pose vs right leg for the mirrored pose
    err = 0.0
    ql, qr = np.empty(6), np.empty(6)
    for _ in range(trials):
        px, py, pz, yaw = (
            rng.uniform(-0.03, 0.03),
            0.04 + rng.uniform(-0.02, 0.02),
            rng.uniform(0.25, 0.29),
            rng.uniform(-0.3, 0.3),
        )
        kn.leg_ik(cst, 0, px, py, pz, yaw, ql, 0)
        kn.leg_ik(cst, 1, px, -py, pz, -yaw, qr, 0)
        err = max(err, np.abs(JOINT_MIRROR * ql - qr).max())
    rows.append(("IK leg_ik (left vs mirrored right)", err, "rad"))
    # MuJoCo FK of the model: mirrored joint angles put the sole sites at mirrored points
    d = mujoco.MjData(m)
    sl, sr = m.site("sole_l").id, m.site("sole_r").id
    err_fk, err_ik = 0.0, 0.0
    for _ in range(trials):
        q = env.q_stand + rng.uniform(-0.2, 0.2, 12)
        d.qpos[:] = 0.0
        d.qpos[3] = 1.0
        d.qpos[w.qadr] = q
        mujoco.mj_kinematics(m, d)
        a_l, a_r = d.site_xpos[sl].copy(), d.site_xpos[sr].copy()
        d.qpos[w.qadr] = np.concatenate([JOINT_MIRROR * q[6:], JOINT_MIRROR * q[:6]])
        mujoco.mj_kinematics(m, d)
        err_fk = max(
            err_fk, np.abs(a_l * [1, -1, 1] - d.site_xpos[sr]).max(), np.abs(a_r * [1, -1, 1] - d.site_xpos[sl]).max()
        )
    for _ in range(trials):  # IK then MuJoCo FK: the sole lands where the mapper asked, either leg
        dz, dx = rng.uniform(-1, 1, 2)
        tgt = np.empty(12)
        kn.leg_targets(cst, dz, dx, tgt)
        d.qpos[:] = 0.0
        d.qpos[3] = 1.0
        d.qpos[w.qadr] = tgt
        mujoco.mj_kinematics(m, d)
        for side, site in ((0, sl), (1, sr)):
            px, py, pz, _ = kn.foot_pose(cst, side, dz, dx)
            err_ik = max(err_ik, np.abs(d.site_xpos[site] - np.array([px, py, -pz])).max())
    rows.append(("MuJoCo FK of mirrored joint angles (sole sites)", err_fk, "m"))
    rows.append(("IK -> MuJoCo FK round trip, both legs", err_ik, "m"))
    # the model: every left body, joint, geom against its right twin
    err_m = 0.0
    for b in range(m.nbody):
        name = m.body(b).name
        if not name.endswith("_l"):
            continue
        r = m.body(name[:-2] + "_r").id
        err_m = max(err_m, abs(m.body_mass[b] - m.body_mass[r]), np.abs(m.body_inertia[b] - m.body_inertia[r]).max())
        err_m = max(err_m, np.abs(m.body_pos[b] * [1, -1, 1] - m.body_pos[r]).max())
        err_m = max(err_m, np.abs(m.body_ipos[b] * [1, -1, 1] - m.body_ipos[r]).max())
    for j in range(m.njnt):
        name = m.joint(j).name
        if not name.endswith("_l"):
            continue
        r = m.joint(name[:-2] + "_r").id
        s = -1.0 if abs(m.jnt_axis[j][1]) < 0.5 else 1.0  # x, z axes: the angle flips
        rng_l = np.sort(s * m.jnt_range[j])
        err_m = max(err_m, np.abs(rng_l - m.jnt_range[r]).max(), np.abs(m.jnt_axis[j] - m.jnt_axis[r]).max())
        for f in ("dof_damping", "dof_frictionloss", "dof_armature"):
            err_m = max(err_m, abs(getattr(m, f)[m.jnt_dofadr[j]] - getattr(m, f)[m.jnt_dofadr[r]]))
    for g in range(m.ngeom):
        name = m.geom(g).name
        if not name.startswith("sole_l"):
            continue
        twin = {"fl": "fr", "fr": "fl", "bl": "br", "br": "bl"}[name[-2:]]
        r = m.geom(f"sole_r_{twin}").id
        err_m = max(
            err_m, np.abs(m.geom_pos[g] * [1, -1, 1] - m.geom_pos[r]).max(), abs(m.geom_size[g, 0] - m.geom_size[r, 0])
        )
        err_m = max(err_m, np.abs(m.geom_friction[g] - m.geom_friction[r]).max())
    rows.append(("MJCF left vs right: masses, inertias, positions, axes, ranges, sole spheres", err_m, "SI"))
    # reflexes, start-up feedback, CPG
    err = 0.0
    for _ in range(trials):
        fr, fl, mg, roll = rng.uniform(0, 70), rng.uniform(0, 70), 68.7, rng.uniform(-0.2, 0.2)
        err = max(err, abs(kn.a1_reflex(0.2, 1.8, fr, fl, mg, roll) + kn.a1_reflex(0.2, 1.8, fl, fr, mg, -roll)))
        rr = rng.uniform(-2, 2)
        err = max(err, abs(kn.startup_a5(1.0, 2.0, rr) + kn.startup_a5(1.0, 2.0, -rr)))
    rows.append(("reflex a1 (eq 14), start-up a5 (odd in the mirror)", err, "1"))
    err = 0.0
    for _ in range(trials):
        z, zp, a = rng.uniform(-1, 1, 6), rng.uniform(0, 1, 6), rng.uniform(-1, 1, 2)
        fa, fb = np.empty(6), np.empty(6)
        kn.feedback_vector(a[0], a[1], fa)
        kn.feedback_vector(-a[0], -a[1], fb)
        z1, zp1, z2, zp2 = z.copy(), zp.copy(), z[MIRROR_UNITS].copy(), zp[MIRROR_UNITS].copy()
        kn.cpg_euler(env.W, cst[kn.C_TAU], cst[kn.C_TAU_P], cst[kn.C_C], cst[kn.C_GAMMA], z1, zp1, fa, 0.001, 50)
        kn.cpg_euler(env.W, cst[kn.C_TAU], cst[kn.C_TAU_P], cst[kn.C_C], cst[kn.C_GAMMA], z2, zp2, fb, 0.001, 50)
        err = max(err, np.abs(z1[MIRROR_UNITS] - z2).max(), np.abs(zp1[MIRROR_UNITS] - zp2).max())
    rows.append(("CPG, 50 Euler steps with eq 13 feedback (units swapped)", err, "1"))
    # one learning step of physics (4 mj_step) from a walking state and from its mirror image
    r = w.walk(w.start(0, 0.0), duration=6.0)
    if not r.fell:
        d0 = env.data
        qpos, qvel, ctrl = d0.qpos.copy(), d0.qvel.copy(), d0.ctrl.copy()
        dadr = np.array([m.jnt_dofadr[m.jnt_qposadr.tolist().index(a)] for a in w.qadr])
        da, db = mujoco.MjData(m), mujoco.MjData(m)
        da.qpos[:], da.qvel[:], da.ctrl[:] = qpos, qvel, ctrl
        qm, vm = _mirror_state(m, qpos, qvel, w.qadr, dadr)
        db.qpos[:], db.qvel[:] = qm, vm
        db.ctrl[:] = np.concatenate([JOINT_MIRROR * ctrl[6:], JOINT_MIRROR * ctrl[:6]])
        for _ in range(env.n_substeps):
            mujoco.mj_step(m, da)
            mujoco.mj_step(m, db)
        qa, _ = _mirror_state(m, da.qpos, da.qvel, w.qadr, dadr)
        rows.append(
            ("physics: 16 ms of mj_step from a walking state vs its mirror", float(np.abs(qa - db.qpos).max()), "qpos")
        )
    return rows


def learned_rows(n: int, k_S: float, seeds: int = 8, noise: float = 0.05) -> list[dict]:
    """`learn_policy` for learning seeds 0..n-1, then each final policy's heading per 20 s (mean over
    `seeds` CPG starts) as learned, from the other leg, and with only its mirror-symmetric part; and
    the share of its weights in the symmetry-breaking (even) part, |w_even| / |w_mu|."""
    out = []
    for s in range(n):
        p, success, trials = learn_policy(s, k_S)
        odd, even = policy_parts(p)
        row = {
            "seed": s,
            "success": success,
            "trials": trials,
            "even_share": float(np.linalg.norm(even) / np.linalg.norm(p.w_mu)),
        }
        for key, name in (
            ("learned", "learned"),
            ("other", "learned, other leg first"),
            ("odd", "learned, odd part only"),
        ):
            r = measure(POLICY_SETUPS[name], range(seeds), noise, p, learned=True)
            row[key], row[key + "_fell"] = r.rate.mean, r.fell
        out.append(row)
    return out


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def _fmt(v, spec="+.2f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def rows_markdown(rows: list[Row], window: tuple[float, float] = WINDOW) -> str:
    """Each setup's heading rate over the window, its heading at the window's start and over the
    first 20 s: mean +- std [min, max] over the walks, and how many turned right."""

    def cell(s: Stat) -> str:
        return f"{_fmt(s.mean)} +- {_fmt(s.std, '.2f')} [{_fmt(s.lo)}, {_fmt(s.hi)}]"

    w0, w1 = window
    out = [
        f"| setup | walks | fell | heading per 20 s over {w0:g}-{w1:g} s (deg) | right | heading at {w0:g} s (deg)"
        " | right | heading change 0-20 s (deg) | v_x (m/s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r.setup} | {r.walks} | {r.fell} | {cell(r.rate)} | {r.rate.right}/{r.rate.n} | {cell(r.start)}"
            f" | {r.start.right}/{r.start.n} | {cell(r.total)} | {_fmt(r.v_x, '.3f')} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.heading", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--setup", action="append", choices=sorted({**SETUPS, **POLICY_SETUPS}), help="setups (default: all)"
    )
    ap.add_argument("--seeds", type=int, default=8, help="CPG starts 0..N-1 per setup (default 8)")
    ap.add_argument("--noise", type=float, default=0.05, help="std of the CPG start noise for seeds > 0")
    ap.add_argument("--policy", type=Path, help="walk this policy file's learned mean after 3 s of start-up")
    ap.add_argument("--symmetry", action="store_true", help="the piece-by-piece mirror checks only")
    ap.add_argument("--mirror", action="store_true", help="mirror_gap of each chosen setup's walks only")
    ap.add_argument("--per-seed", action="store_true", help="also print every walk's heading")
    ap.add_argument("--window", type=float, nargs=2, default=WINDOW, metavar=("T0", "T1"), help="fit window, s")
    ap.add_argument(
        "--timeline", action="store_true", help="cycle-mean heading (deg) at 1, 2, ... 25 s: mean and range over seeds"
    )
    ap.add_argument("--learn", type=int, metavar="N", help="learn N policies from scratch and walk each (learned_rows)")
    ap.add_argument(
        "--dose",
        action="store_true",
        help="with --policy: the odd part plus LAMBDA times the even part, LAMBDA -1..1.5",
    )
    ap.add_argument("--k-s", type=float, default=2.0, help="reward k_S of --learn (default 2)")
    a = ap.parse_args(argv)
    policy = Policy.load(a.policy) if a.policy else None
    if a.learn:
        print(
            f"| k_S = {a.k_s:g}, learning seed | success trial | trials | even share of w_mu | heading per 20 s,"
            " learned | other leg first | odd part only |\n|---|---|---|---|---|---|---|"
        )
        rows = learned_rows(a.learn, a.k_s, a.seeds, a.noise)
        for r in rows:
            print(
                f"| {r['seed']} | {r['success']} | {r['trials']} | {r['even_share']:.3f} | {_fmt(r['learned'])}"
                f" ({r['learned_fell']} fell) | {_fmt(r['other'])} ({r['other_fell']})"
                f" | {_fmt(r['odd'])} ({r['odd_fell']}) |"
            )
        for key in ("learned", "other", "odd"):
            v = np.array([r[key] for r in rows if r["success"] >= 0 and math.isfinite(r[key])])
            print(
                f"{key}: mean {v.mean():+.2f} deg per 20 s, mean of |.| {np.abs(v).mean():.2f},"
                f" right {int((v < 0).sum())}/{v.size}"
            )
        return 0
    if a.symmetry:
        print("| piece | largest mirror error | unit |\n|---|---|---|")
        for name, err, unit in symmetry_report(policy):
            print(f"| {name} | {err:.1e} | {unit} |")
        return 0
    setups = {**SETUPS, **POLICY_SETUPS}
    if a.dose:
        for lam in (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5):
            setups[f"odd + {lam:g} x even"] = Setup(f"odd + {lam:g} x even", "dose", policy=f"even={lam!r}")
    names = (
        a.setup or [k for k in setups if k.startswith("odd + ")]
        if a.dose
        else a.setup or list(POLICY_SETUPS if policy else SETUPS)
    )
    if a.mirror:
        for name in names:
            for s in range(a.seeds):
                g = mirror_gap(s, a.noise, setups[name], policy, learned=policy is not None)
                print(name, " ".join(f"{k}={_fmt(v, '.3g') if isinstance(v, float) else v}" for k, v in g.items()))
        return 0
    if a.timeline:
        times = [1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 25]
        print("| setup | " + " | ".join(f"{T} s" for T in times) + " |\n|---|" + "---|" * len(times))
        for name in names:
            w = Walker(setups[name], policy, learned=policy is not None)
            walks = [w.walk(w.start(s, a.noise)) for s in range(a.seeds)]
            walks = [r for r in walks if not r.fell]
            cells = []
            for T in times:
                v = np.array([heading_at(r.t, r.yaw, T) for r in walks])
                cells.append(f"{_fmt(v.mean())} [{_fmt(v.min())}, {_fmt(v.max())}]")
            print(f"| {name} | " + " | ".join(cells) + " |")
        return 0
    rows = []
    for name in names:
        rows.append(measure(setups[name], range(a.seeds), a.noise, policy, policy is not None, tuple(a.window)))
        if a.per_seed:
            print(name, " ".join(_fmt(v) for v in rows[-1].per_seed), file=sys.stderr)
    print(rows_markdown(rows, tuple(a.window)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
