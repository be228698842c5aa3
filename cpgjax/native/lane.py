"""One native lane: the robot in native MuJoCo (`Env`) and the learning protocol of sec. 4.2 (`Lane`).

`Env` is cpgjax.robot's environment on one mujoco.MjModel/MjData: per 16 ms learning step,
n_substeps physics steps of reflexes -> CPG -> settle/ramp -> mapper -> IK -> PD targets -> mj_step
(kernel.control, kernel.mj_physics, kernel.sense), then v_x, v_x_stance, the non-finite and fall
tests (kernel.end_env_step), all in one compiled call (kernel.env_physics). `Lane` adds the
Kimura learner and trial.advance's protocol: act on x_k, physics, reward, TD update with x_{k+1}
(kernel.act, kernel.learn), trial ends, success streak, stop rule, snapshots and in-place resets.
`Lane.run` runs the learning steps up to the next trial end in one compiled call
(kernel.run_steps); the trial's end and the reset are Python.

State (`Lane.get_state` / `set_state`, bit-for-bit resumable): the MjData's mjSTATE_INTEGRATION
(the full physics state plus controls and the solver's warm start, which the next mj_step reads);
`st` (kernel.S_*: CPG z, z', gyro filter, the sole forces and roll the next physics step's reflex
reads, time, flags, the soles' and pelvis x at the step's start, the trial's sums, the learner's
scalars); `lw` (kernel.L_*: weights, traces, b_prev); `ctr` (the protocol counters, CTR_*); and
the random generator's bit_generator.state. The derived MjData fields are never read before the
next mj_step or mj_forward recomputes them.

Randomness: each lane owns one numpy Generator, `lane_rng(seed)` = PCG64 seeded by
SeedSequence([seed, LEARN_STREAM]) (the evaluation phases use EVAL_STREAM), so its draws follow
from the lane's seed alone, whichever process runs it. Per learning step one standard normal (the
exploration noise n_k, drawn every step, before the switch too, as the JAX engine keys it), then
where obs_noise > 0 two (the next step's input noise; two more when the lane is built, for its
first step); at each trial start one uniform (the switch time) and, where reset_noise > 0, 6
normals (the CPG's z).
Statistically, not sample for sample, the JAX engine's per-lane keys.

Differences from the JAX engine, on purpose: float64 physics and controller (MJX: float32),
native MuJoCo's active contacts only (forces of inactive ones are 0 in both); the sole forces f_z
are the floor-normal component of each foot body's contact force (mj_rnePostConstraint's
cfrc_ext): the soles collide with the floor only (the model's contype/conaffinity), so it is the
sum of their contacts' normal forces that MJX adds up (to rounding); the switch step is
round((U(switch_min, switch_max) + settle + ramp) / dt) and the walk round(walk_time / dt) in
float64 (JAX: float32, the same except within float32 rounding of a half step); no pushes (teams
of workers sharing a learner: cpgjax.native.team); where the physics turns non-finite,
MuJoCo may reset the MjData itself (with a warning) before the non-finite test sees it: the trial
then ends as a fall (MJX substitutes placeholder data and flags it non-finite).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import mujoco
import numpy as np

import cpgjax.native.kernel as kn
from cpgjax.native.kernel import (
    CTR_DIVERGED,
    CTR_FALLS,
    CTR_NANS,
    CTR_SNAPS,
    CTR_STEP,
    CTR_STOPPED,
    CTR_STREAK,
    CTR_SUCCESS,
    CTR_SWITCH,
    CTR_TRIAL,
    CTR_TRIAL_STEP,
    N_CTR,
)
from cpgjax.native.params import build_model, constants, weight_matrix
from cpgjax.policy import Policy

LEARN_STREAM, EVAL_STREAM = 0, 2
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


# one record per ended trial: cpgjax.batch.TRIAL_COLUMNS
TRIAL_COLUMNS = ("lane", "trial", "step", "return", "length", "switch_time", "fell", "nan", "speed", "sigma")


def lane_rng(seed: int, stream: int = LEARN_STREAM) -> np.random.Generator:
    """The lane's generator: PCG64 of SeedSequence([seed, stream]) (module docstring)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(stream)])))


def cpg_init() -> tuple[np.ndarray, np.ndarray]:
    """(z, z') of cpgjax.oscillator.init_state: z = (0.1, 0, 0.1, 0, 0, 0), z' = 0."""
    return np.array([0.1, 0.0, 0.1, 0.0, 0.0, 0.0]), np.zeros(6)


class Env:
    """cpgjax.robot's environment for one lane on native MuJoCo (model from `build_model`).

    st: the kernel's state vector (a `Lane` shares its own); the environment owns its slots
    S_Z .. S_SOLE0_R and S_A5 (the a5 held over the step). model_edit: None, or a function of the
    built model returning the model to step (a changed copy: cpgjax.native.perturb); eq 14's mg
    stays the built model's, the weight the controller was given."""

    def __init__(
        self,
        policy: Policy,
        st: np.ndarray | None = None,
        model_edit: Callable[[mujoco.MjModel], mujoco.MjModel] | None = None,
    ):
        c = policy.consts
        self.policy = policy
        self.model, self.mg = build_model(policy)
        if model_edit is not None:
            self.model = model_edit(self.model)
        self.cst = constants(policy, self.model, self.mg)
        self.W = weight_matrix(policy.params.env.cpg)
        self.learn_dt, self.physics_dt = float(c["learn_dt"]), float(c["physics_dt"])
        self.n_substeps, self.cpg_substeps = int(c["n_substeps"]), int(c["cpg_substeps"])
        self.cpg_dt = float(c["cpg_dt"])
        self.pelvis, self.feet = int(c["pelvis_body"]), tuple(c["foot_bodies"])
        m = self.model
        self.data = d = mujoco.MjData(m)
        self.st = np.zeros(kn.N_STATE) if st is None else st
        # fixed-size MjData fields: their views never move
        self._views = (d.ctrl, d.qpos, d.qvel, d.xmat, d.site_xpos, d.xpos, d.cfrc_ext)
        self._addr = (m._address, d._address)  # the mjModel*, mjData* the kernel steps
        self.q_stand = np.empty(12)  # robot.reset's stance: the IK of the mapper's zero-output pose
        kn.leg_targets(self.cst, 0.0, 0.0, self.q_stand)

    def reset(self, z_noise: np.ndarray | None = None) -> None:
        """Standing start as robot.reset: legs at q_stand, pelvis at (0, 0, Z0) upright, servo
        targets = q_stand, one mj_forward; CPG at init_state (+ z_noise (6,)), filter, time, flags 0."""
        m, d, st = self.model, self.data, self.st
        ctrl, qpos, qvel, xmat, site_xpos, xpos, cfrc_ext = self._views
        mujoco.mj_resetData(m, d)
        qpos[:3] = (0.0, 0.0, self.cst[kn.C_Z0])
        qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        qpos[7:19] = self.q_stand
        ctrl[:] = self.q_stand
        mujoco.mj_forward(m, d)
        kn.rne_post(*self._addr)
        z, zp = cpg_init()
        st[kn.S_Z : kn.S_Z + 6] = z if z_noise is None else z + z_noise
        st[kn.S_ZP : kn.S_ZP + 6] = zp
        st[kn.S_FILT : kn.S_FILT + 3] = 0.0
        kn.sense(self.cst, st, qvel, xmat, cfrc_ext, False)
        st[[kn.S_T, kn.S_FELL, kn.S_NAN, kn.S_V_X, kn.S_V_X_ST]] = 0.0
        st[kn.S_X0] = qpos[0]
        st[kn.S_SOLE0_L : kn.S_SOLE0_R + 1] = kn.soles_x(self.cst, site_xpos, xpos, xmat)

    def physics(self) -> None:
        """One learning step's physics with the a5 in st[S_A5] (eq 15 applied)."""
        kn.env_physics(*self._addr, self.n_substeps, self.cst, self.W, self.st, *self._views)


class Snapshot(NamedTuple):
    """The policy at a snapshot point (every trial.snapshot_every trials): trials completed, weights."""

    trial: int
    w_mu: np.ndarray
    w_c: np.ndarray
    w_sigma: float


class RunResult(NamedTuple):
    """What `Lane.run` did: the records of the trials that ended (TRIAL_COLUMNS tuples), the
    snapshots taken, the learning steps run, and whether the lane has stopped by its rule."""

    records: list
    snapshots: list
    steps: int
    stopped: bool


class Lane:
    """One learning experiment (trial.advance + the batch's reset) on native MuJoCo.

    policy: its parameters and starting weights (w_mu, w_c, w_sigma of the file). seed: the lane's
    seed (`lane_rng(seed, stream)`). lane: the index written in its records. sensor: (obs_delay,
    obs_noise) of the policy input (trial.SensorParams: learning steps, rad/s; the hardware proxy's
    gyro_delay and gyro_noise), n_k drawn after each step's physics for the next step (two normals
    per step where obs_noise > 0, none otherwise). Protocol (trial.py):
    learner after the switch (settle + ramp + U(switch_min, switch_max) s), a trial ends by a fall
    or walk_time after the switch; success = success_trials fall-free trials in a row; stop at
    max_trials, success + trials_after_success or max_trials_without_success without success, or
    a non-finite update (diverged: the update is discarded, the trial ends as a non-finite fall).
    """

    def __init__(
        self, policy: Policy, seed: int, lane: int = 0, stream: int = LEARN_STREAM, sensor: tuple[int, float] = (0, 0.0)
    ):
        P = policy.params
        self.policy, self.lane = policy, int(lane)
        self.st = np.zeros(kn.N_STATE)
        self.env = Env(policy, self.st)
        self.cst, self.net = self.env.cst, policy.net
        K = policy.centres.shape[0]
        self.lw = np.zeros((kn.N_LW, K))
        self.lw[kn.L_W_C], self.lw[kn.L_W_MU] = policy.w_c, policy.w_mu
        self.st[kn.S_W_SIGMA] = policy.w_sigma
        self._scratch = np.empty(K)
        self.ctr = np.zeros(N_CTR, np.int64)
        self.ctr[CTR_SUCCESS] = -1
        self.rng = lane_rng(seed, stream)
        tp, rp = P.trial, P.env.robot
        self.dt = float(P.learner.dt)
        self.walk_steps = int(round(float(tp.walk_time) / self.dt))
        self._switch = (float(tp.switch_min), float(tp.switch_max), float(rp.settle_time) + float(rp.ramp_time))
        self._rules = tuple(
            int(getattr(tp, k))
            for k in (
                "success_trials",
                "trials_after_success",
                "max_trials_without_success",
                "max_trials",
                "snapshot_every",
            )
        )
        self.noise_scale, self.reset_noise = float(tp.noise_scale), float(rp.reset_noise)
        delay, noise = sensor
        if not (isinstance(delay, (int, np.integer)) and 0 <= delay <= kn.MAX_DELAY) or not 0.0 <= noise < np.inf:
            raise ValueError(
                f"sensor (obs_delay, obs_noise) must be an integer in [0, {kn.MAX_DELAY}] and a "
                f"finite number >= 0, got {sensor!r}"
            )
        self.cst[kn.C_OBS_DELAY], self.cst[kn.C_OBS_NOISE] = int(delay), float(noise)
        env = self.env  # the kernel's arguments before the draws and after them: the state's objects
        self._args = (
            *env._addr,
            env.n_substeps,
            self.cst,
            env.W,
            self.st,
            self.lw,
            self.net,
            self._scratch,
            self.ctr,
            self.walk_steps,
        )
        self._views = env._views
        self._draws = kn.step_draws(self.cst)
        self._start_trial()
        kn.draw_input_noise(self.cst, self.st, self.rng)  # n_0 of the first step's input

    # state ------------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """The lane's whole state (module docstring): arrays and the generator's state dict."""
        m, d = self.env.model, self.env.data
        phys = np.empty(mujoco.mj_stateSize(m, STATE_SPEC))
        mujoco.mj_getState(m, d, phys, STATE_SPEC)
        return {
            "physics": phys,
            "st": self.st.copy(),
            "lw": self.lw.copy(),
            "ctr": self.ctr.copy(),
            "rng": self.rng.bit_generator.state,
        }

    def set_state(self, state: dict) -> None:
        """Restore `get_state`'s dict (of this lane's policy): the lane continues bit for bit."""
        m, d = self.env.model, self.env.data
        phys = np.asarray(state["physics"], np.float64)
        if phys.shape != (mujoco.mj_stateSize(m, STATE_SPEC),):
            raise ValueError(f"physics state of shape {phys.shape} does not fit this lane's model")
        for name in ("st", "lw", "ctr"):
            mine = getattr(self, name)
            got = np.asarray(state[name])
            if got.shape != mine.shape:
                raise ValueError(f"lane state {name!r} has shape {got.shape}, expected {mine.shape}")
            mine[...] = got
        mujoco.mj_setState(m, d, phys, STATE_SPEC)
        self.rng.bit_generator.state = state["rng"]

    @property
    def stopped(self) -> bool:
        return bool(self.ctr[CTR_STOPPED])

    # protocol ---------------------------------------------------------------------------------
    def _start_trial(self) -> None:
        self.st[kn.S_RING :] = 0.0  # obs_j = 0 before the trial's first step
        lo, hi, pre = self._switch
        self.ctr[CTR_SWITCH] = int(round((self.rng.uniform(lo, hi) + pre) / self.dt))
        noise = self.reset_noise * self.rng.standard_normal(6) if self.reset_noise > 0 else None
        self.env.reset(noise)

    def run(self, n_steps: int) -> RunResult:
        """Up to n_steps learning steps, fewer if the lane stops by its rule (none once stopped)."""
        ctr = self.ctr
        records, snaps, done = [], [], 0
        while done < n_steps and not ctr[CTR_STOPPED]:
            steps, code = kn.run_steps(*self._args, self.rng, n_steps - done, *self._views)
            done += steps
            if code != kn.STEP_GOES_ON:
                self._end_trial(int(ctr[CTR_TRIAL_STEP]) + 1, code == kn.STEP_ENDS_DIVERGED, records, snaps)
        return RunResult(records, snaps, done, bool(ctr[CTR_STOPPED]))

    def step(self, records: list, snaps: list) -> bool:
        """One learning step of a running lane, the same as `run`'s (cpgjax.native.team steps a
        team's lanes in lockstep), its trial's record and snapshot appended to records and snaps
        where it ended. Returns whether a trial ended. The step's normals are drawn here, in
        `run_steps`' order: a numba call handed the generator pays for unboxing it, once per step."""
        code = kn.learning_step(*self._args, self.rng.standard_normal(self._draws), *self._views)
        if code == kn.STEP_GOES_ON:
            return False
        self._end_trial(int(self.ctr[CTR_TRIAL_STEP]) + 1, code == kn.STEP_ENDS_DIVERGED, records, snaps)
        return True

    def _end_trial(self, trial_step: int, diverged: bool, records: list, snaps: list) -> None:
        """trial.advance's bookkeeping of a trial end, its record, then the next trial's start."""
        st, ctr = self.st, self.ctr
        success_trials, after, without, max_trials, every = self._rules
        fell, nan = bool(st[kn.S_FELL] > 0), bool(st[kn.S_NAN] > 0)
        n_walk = max(trial_step - int(ctr[CTR_SWITCH]), 0)
        trial = int(ctr[CTR_TRIAL]) + 1
        speed = float(st[kn.S_SPEED]) / n_walk if n_walk > 0 else 0.0
        sigma = float(kn.sigmoid(st[kn.S_W_SIGMA]))
        records.append(
            (
                self.lane,
                trial,
                int(ctr[CTR_STEP]),
                float(st[kn.S_RET]),
                n_walk * self.dt,
                int(ctr[CTR_SWITCH]) * self.dt,
                fell,
                nan,
                speed,
                sigma,
            )
        )
        ctr[CTR_TRIAL] = trial
        ctr[CTR_STREAK] = 0 if fell else ctr[CTR_STREAK] + 1
        if ctr[CTR_SUCCESS] < 0 and ctr[CTR_STREAK] >= success_trials:
            ctr[CTR_SUCCESS] = trial
        success = int(ctr[CTR_SUCCESS])
        stop = trial >= max_trials or (success >= 0 and trial >= success + after) or (success < 0 and trial >= without)
        ctr[CTR_FALLS] += fell
        ctr[CTR_NANS] += nan
        ctr[CTR_DIVERGED] |= diverged
        ctr[CTR_STOPPED] |= stop or diverged
        if trial % every == 0:
            lw = self.lw
            snaps.append(Snapshot(trial, lw[kn.L_W_MU].copy(), lw[kn.L_W_C].copy(), float(st[kn.S_W_SIGMA])))
            ctr[CTR_SNAPS] += 1
        kn.begin_trial(st, self.lw)
        st[kn.S_RET] = st[kn.S_SPEED] = 0.0
        ctr[CTR_TRIAL_STEP] = 0
        self._start_trial()

    # views ------------------------------------------------------------------------------------
    @property
    def weights(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(w_mu (K,), w_c (K,), w_sigma) now (copies)."""
        return self.lw[kn.L_W_MU].copy(), self.lw[kn.L_W_C].copy(), float(self.st[kn.S_W_SIGMA])

    def set_weights(self, w_mu, w_c, w_sigma) -> None:
        """Replace the learner's weights (e.g. a learned policy to evaluate)."""
        self.lw[kn.L_W_MU], self.lw[kn.L_W_C] = w_mu, w_c
        self.st[kn.S_W_SIGMA] = float(w_sigma)
