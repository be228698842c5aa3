"""The trial protocol of sec. 4.2 as per-lane state: one lane = one learning experiment.

Protocol (paper sec. 4.2; every number is a `TrialParams` default):

- Each trial starts from the robot standing as `robot.reset` gives it; the robot settles and ramps
  its CPG up (`RobotParams.settle_time` + `ramp_time`, 0.3 + 1 s), then the hand-designed
  controller (`cpgjax.startup.startup_a5`, which also acts during the settle and ramp) walks for a
  start-up time drawn per trial from U(switch_min, switch_max) = U(2, 4) s ("several steps":
  2.5-5 cycles of the 0.8 s gait). Then
  control switches to the learner (eq 17 sample, saturated by eq 15). The paper switches "at
  random in order to generate various initial state inputs" without a range; 2-4 s is a guess
  (docs/design-notes.md, 'Start-up controller').
- Learning runs only after the switch: the learner acts, is rewarded and updated only on
  post-switch steps, and the trial's accumulated reward (`ret`, the sum of r_k over post-switch
  16 ms steps, eq 29) counts only those steps. The hand-designed phase is set-up, not experience.
- A trial ends when the robot falls (reward -1: `EnvState.fell`), when its physics goes
  non-finite (counted as a fall and in `n_nan`), or after `walk_time` = 20 s of walking **counted
  from the switch**, so every trial gives the learner the same 20 s whatever its random start-up
  time (the paper's "the robot walks for 20 s" reads as the learned walk). A fall in the start-up
  phase (before the switch) also ends the trial and counts as a fall: the paper's criterion is
  about the robot not falling; the report can tell these apart by `length == 0`.
- Success: `success_trials` = 20 successive trials without a fall. `success_trial` is the number of
  trials completed when that happens (the 20th fall-free trial; Table 1's "trials").
- Stop: `trials_after_success` = 3000 trials after success, or `max_trials_without_success` =
  5000 trials without success. A team of workers sharing one learner (`step_batch` with workers
  > 1) counts success and stops as one experiment (`team_protocol`). A stopped lane keeps
  stepping inside the batch (vmap runs every lane) but its state is frozen by `where()`, so its
  results do not change; the physics of a stopped lane is wasted work (see cpgjax/batch.py for
  the measured cost and why lanes are not compacted).
- A learner whose weights turn non-finite (the update diverged: sigma collapsing to 0 blows up the
  1/sigma^2 of the mean's gradient; docs/design-notes.md, 'The learner') cannot act again: the
  step's update is discarded (the lane keeps its last finite weights), the trial ends as a counted
  fall with the NaN flag, and the lane stops with `diverged` set, so a diverged experiment is
  reported as a failure instead of logging a fall every 16 ms until its trial cap.
- The policy (w_mu, w_sigma, w_c) is copied into a small ring buffer whenever the number of
  completed trials reaches a multiple of `snapshot_every` = 50; the host writes it out after each
  chunk.

- Initial policy: a fresh lane's learner has w_mu = w_c = 0 and w_sigma = `w_sigma0`
  (`learner.init`), unless `init_lane` is given `PolicyWeights` (a sweep's `init_policy`, e.g. the
  policy learned in simulation that sec. 4.6's online learning starts from; cpgjax/sweep.py).

Policy input (`SensorParams`): the learner and the start-up controller read x_k, the
environment's filtered gyro obs_k (roll, pitch rate) delayed by `obs_delay` learning steps and
corrupted by white noise of std `obs_noise` rad/s (the hardware proxy's sensor, cpgjax/proxy.py;
the same corruption as cpgjax/evaluate.py's controller):

    x_k = obs_{k - obs_delay} + obs_noise * n_k,   n_k ~ N(0, I_2),

with obs_j = 0 for j before the trial's first step (the robot stands still at reset, as the
gyro filter starts at 0). The past inputs live in a ring of the lane state (`LaneState.obs_buf`,
newest first) whose length is the batch's largest obs_delay (`init_lane`'s n_delay: a static
shape, 0 = no ring, the program of a sweep without delay). The TD update of the move k -> k+1
uses x_{k+1}, the very input the policy acts on at step k+1 within the trial (same delay, same
noise draw; after a trial's last step the next one starts from a reset robot and an empty ring).
With obs_delay = 0 and obs_noise = 0 (the defaults) x_k = obs_k exactly.

Randomness: each lane has one root key; step k of the lane (its global step counter `step`) uses
fold_in(fold_in(key, 1), step), split into the exploration noise, the reset key and the next
switch time, and fold_in(fold_in(key, 3), step) for the input noise n_k. A resumed lane therefore
draws exactly what an uninterrupted one draws.

Order inside one 16 ms learning step k (cpgjax/learner.py's order: update then act, for x_k):
observe b_k = basis(x_k); act (policy after the switch, start-up controller before) -> a5_k;
physics step -> obs_{k+1}, h1, v_x, fell; reward r_{k+1}; `learner.update` with b_{k+1} =
basis(x_{k+1}), r_{k+1} (the TD error of the move k -> k+1, terminal on a fall); then, if the trial
ended, record it and reset (environment by the batch, learner traces by `begin_trial`, input
ring cleared, next switch time drawn).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import checks, learner, ngnet, robot, startup
from cpgjax.learner import KimuraParams, LearnerState
from cpgjax.proxy import MAX_DELAY
from cpgjax.reward import RewardParams, reward, reward_fall, reward_velocity

# Slots of the per-lane policy snapshot ring buffer. The host empties it after every chunk, so a
# chunk may hold at most this many snapshots per lane (batch.py checks and says so otherwise).
SNAPSHOT_SLOTS = 4


class TrialParams(NamedTuple):
    """The sec. 4.2 protocol (times in s, counts in trials), plus evaluation switches.

    switch_min, switch_max: range of the start-up time before the switch, s (guess 2-4 s).
    walk_time:        walking time after the switch that ends a fall-free trial, s (paper 20 s).
    success_trials:   successive fall-free trials that make a success (paper 20).
    trials_after_success: trials run after success before the lane stops (paper 3000).
    max_trials_without_success: trials after which a lane without success stops (paper 5000).
    max_trials:       hard cap on trials (stop rule for evaluation runs; default = 5000 + 3000).
    snapshot_every:   the policy is saved every this many trials (paper 50).
    w_sigma0:         initial policy-spread weight (sigma = 0.5); learner.init's documented guess.
    use_policy:       1 = the learner drives a5 after the switch; 0 = the start-up controller drives
                      it for the whole trial (a reference run measuring its speed).
    learn:            1 = learner weights are updated; 0 = they stay fixed (evaluation).
    noise_scale:      factor on the eq 17 noise n_k; 1 = as published, 0 = the mean policy.
    """

    switch_min: float = 2.0
    switch_max: float = 4.0
    walk_time: float = 20.0
    success_trials: int = 20
    trials_after_success: int = 3000
    max_trials_without_success: int = 5000
    max_trials: int = 8000
    snapshot_every: int = 50
    w_sigma0: float = 0.0
    use_policy: float = 1.0
    learn: float = 1.0
    noise_scale: float = 1.0


_INT_FIELDS = ("success_trials", "trials_after_success", "max_trials_without_success", "max_trials", "snapshot_every")


def trial_params(**kw) -> TrialParams:
    """TrialParams with validated values (ValueError naming the field and its allowed range).

    0 <= switch_min <= switch_max (finite); walk_time > 0; counts are integers with
    success_trials, max_trials_without_success, max_trials, snapshot_every >= 1 and
    trials_after_success >= 0; w_sigma0 finite; use_policy, learn in {0, 1}; noise_scale >= 0.
    What these mean in learning steps with the learner's dt and the robot's start-up (walk_time
    of at least one step, runs that fit the int32 counters) is `lane_steps`' check.
    """
    f = checks.with_defaults(TrialParams, kw)
    out = {}
    for name in ("switch_min", "switch_max"):
        out[name] = float(checks.finite(name, f[name]))
        checks.require(out[name] >= 0, f"{name} must be a finite number >= 0 (s), got {f[name]!r}")
    checks.require(
        out["switch_min"] <= out["switch_max"],
        f"switch_min must be <= switch_max, got {f['switch_min']!r} > {f['switch_max']!r}",
    )
    out["walk_time"] = float(checks.positive("walk_time", f["walk_time"]))
    for name in _INT_FIELDS:
        v = f[name]
        lo = 0 if name == "trials_after_success" else 1
        checks.require(
            isinstance(v, int) and not isinstance(v, bool) and lo <= v < 2**31,
            f"{name} must be an integer in [{lo}, {2**31 - 1}], got {v!r}",
        )
        out[name] = int(v)
    out["w_sigma0"] = float(checks.finite("w_sigma0", f["w_sigma0"]))
    for name in ("use_policy", "learn"):
        checks.require(
            f[name] in (0, 1, 0.0, 1.0) and not isinstance(f[name], str), f"{name} must be 0 or 1, got {f[name]!r}"
        )
        out[name] = float(f[name])
    out["noise_scale"] = float(checks.finite("noise_scale", f["noise_scale"]))
    checks.require(out["noise_scale"] >= 0, f"noise_scale must be a finite number >= 0, got {f['noise_scale']!r}")
    return TrialParams(**out)


class SensorParams(NamedTuple):
    """Corruption of the policy input x (module docstring), per lane.

    obs_delay: learning steps (16 ms each) by which x lags the filtered gyro, integer in
               [0, proxy.MAX_DELAY]; 0 = none (the default).
    obs_noise: rad/s, standard deviation of the white noise added to each rate of x per step,
               >= 0; 0 = none (the default).
    """

    obs_delay: int = 0
    obs_noise: float = 0.0


def sensor_params(**kw) -> SensorParams:
    """SensorParams with validated values (ValueError naming the field and its range):
    obs_delay an integer in [0, proxy.MAX_DELAY], obs_noise finite in [0, 5] rad/s (the proxy's
    ranges, cpgjax/proxy.py)."""
    f = checks.with_defaults(SensorParams, kw)
    d = f["obs_delay"]
    checks.require(
        isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= MAX_DELAY,
        f"obs_delay must be an integer in [0, {MAX_DELAY}] (learning steps), got {d!r}",
    )
    noise = float(checks.in_range("obs_noise", f["obs_noise"], 0.0, 5.0))
    return SensorParams(int(d), noise)


class LaneParams(NamedTuple):
    """Everything one lane needs; stacked along a leading lane axis for the batch.

    env: robot.EnvParams (CPG, mapper, feedback, robot). learner: KimuraParams.
    reward: RewardParams. startup: startup.StartupParams. trial: TrialParams.
    net: ngnet.NGnet (the same layout in every lane: K must agree for stacking).
    sensor: SensorParams (policy-input delay and noise; default none). Not part of an exported
    policy file's parameters (cpgjax/policy.py PARAM_GROUPS): files written before it existed
    load unchanged.
    """

    env: object
    learner: KimuraParams
    reward: RewardParams
    startup: object
    trial: TrialParams
    net: ngnet.NGnet
    sensor: SensorParams = SensorParams()


INT32_MAX = 2**31 - 1
# The most learning steps one lane may take: LaneState.step is int32, keys the lane's randomness
# and `advance` also keys step + 1 (the next input's noise).
MAX_LANE_STEPS = INT32_MAX - 1


class LaneSteps(NamedTuple):
    """A lane's step and trial counts as the engine computes them (`lane_steps`).

    walk: learning steps of a fall-free trial after the switch (`_walk_steps`), >= 1.
    switch_min, switch_max: fewest and most steps from reset to the switch (`_draw_switch_step`:
    settle_time + ramp_time + U(switch_min, switch_max) s).
    trial_max: most steps of one trial, switch_max + walk (LaneState.trial_step's bound).
    trials: most trials the lane runs under the stop rules (a team of `workers` may end up to
    workers - 1 trials past its rule, `team_protocol`).
    longest: most learning steps the lane runs, trials * trial_max (<= MAX_LANE_STEPS).
    """

    walk: int
    switch_min: int
    switch_max: int
    trial_max: int
    trials: int
    longest: int


def _engine_steps(seconds: tuple[float, ...], dt: float) -> int:
    """round(sum(seconds) / dt) as the engine takes it in float32 (`_walk_steps`,
    `_draw_switch_step`: left to right, then divided), or as float64 gives it: the larger."""
    s64 = round(sum(seconds) / dt)
    if s64 > MAX_LANE_STEPS:  # beyond any bound; float32 might not even hold it
        return s64
    t = np.float32(0.0)
    for s in seconds:
        t = np.float32(t + np.float32(s))
    return max(s64, int(np.round(np.float32(t / np.float32(dt)))))


def lane_steps(p: LaneParams, workers: int = 1) -> LaneSteps:
    """The LaneSteps of one lane's (scalar) parameters, checked against what the int32 counters
    of `LaneState` hold; ValueError naming the keys (as a sweep file writes them) and the bound.

    trial.walk_time must be at least one learning step (learner.dt); the trial counts must keep
    the engine's int32 sums (success trial + trials_after_success) in range; and a lane's longest
    possible run, `trials` trials of `trial_max` steps each, must fit MAX_LANE_STEPS (else the
    step counter wraps, the trial lengths turn negative or zero and the stop rules misfire).
    workers: lanes per team sharing one learner (`step_batch`), 1 = the paper's.
    """
    t, r = p.trial, p.env.robot
    dt = float(p.learner.dt)
    wt = float(t.walk_time)
    checks.require(
        wt >= dt, f"trial.walk_time: must be at least one learning step (learner.dt = {dt} s), got {t.walk_time!r}"
    )
    walk = _engine_steps((wt,), dt)
    pre = (float(r.settle_time), float(r.ramp_time))
    lo = _engine_steps((float(t.switch_min),) + pre, dt)
    hi = _engine_steps((float(t.switch_max),) + pre, dt)
    mt, mtws, tas = int(t.max_trials), int(t.max_trials_without_success), int(t.trials_after_success)
    over = workers - 1
    checks.require(
        min(mt, mtws) + over + tas <= INT32_MAX,
        f"trial.max_trials, trial.max_trials_without_success, trial.trials_after_success: the "
        f"engine adds the success trial (up to min(max_trials, max_trials_without_success)"
        f"{' + workers - 1' if over else ''} = {min(mt, mtws) + over}) and trials_after_success "
        f"({tas}) in int32: the sum must be at most {INT32_MAX}",
    )
    trials = min(mt, mtws + tas) + over
    trial_max = hi + walk
    longest = trials * trial_max
    if longest > MAX_LANE_STEPS:
        room = MAX_LANE_STEPS // trials - hi
        hint = (
            f"walk_time of about {room * dt:.4g} s at most with these trial counts, or fewer trials"
            if room >= 1
            else "fewer trials or a shorter start-up"
        )
        n = lambda x: f"{x}" if x < 10**12 else f"{x:.3g}"  # noqa: E731
        raise ValueError(
            "trial.walk_time, trial.switch_max, env.robot.settle_time, env.robot.ramp_time, "
            "trial.max_trials, trial.max_trials_without_success, trial.trials_after_success: a lane's "
            f"longest run, {n(trials)} trials (min(max_trials, max_trials_without_success + "
            f"trials_after_success){' + workers - 1' if over else ''}) of up to {n(hi)} + {n(walk)} learning "
            f"steps (to the switch, then walk_time; learner.dt = {dt} s), is {n(longest)} steps, more than "
            f"the int32 lane step counter holds ({MAX_LANE_STEPS}): {hint}"
        )
    return LaneSteps(walk, lo, hi, trial_max, trials, longest)


class PolicyWeights(NamedTuple):
    """A lane's learner weights: its initial ones (`init_lane`) or those read back from a run
    (`cpgjax export`): w_mu (K,), w_c (K,), w_sigma () float32."""

    w_mu: jax.Array
    w_c: jax.Array
    w_sigma: jax.Array


class LaneState(NamedTuple):
    """Per-lane state (shapes for one lane; the batch adds a leading lane axis).

    env: robot.EnvState. learner: LearnerState. key: (2,) uint32 root key of the lane.
    step: int32 learning steps taken (the lane clock that keys the randomness).
    trial: int32 trials completed. trial_step: int32 steps into the current trial.
    switch_step: int32 trial_step at which the learner takes over in this trial.
    ret: float32 accumulated post-switch reward of the current trial.
    speed_sum: float32 sum of eq 29's v_x (m/s, `reward.reward_velocity`) over its post-switch steps.
    streak: int32 successive fall-free trials. success_trial: int32 trials completed at success
    (-1 before). stopped: bool. n_falls, n_nan: int32 counts over the lane's trials.
    In a team of workers (`step_batch` with workers > 1, while the team learns) `trial`, `n_falls`,
    `n_nan` and the snapshot ring stay the worker's own (trials.csv rows and snapshot files count
    the worker's trials; a snapshot is taken every snapshot_every of the worker's own trials),
    while `streak` and `success_trial` are the team's (`team_protocol`): its streak over its
    trials in the order they ended, and its success trial numbered in team trials, the same on
    every running worker; the team's trial count is the sum of its workers' `trial`. A stopped
    worker keeps the values it had when it stopped.
    diverged: bool, the learner's weights turned non-finite and the lane stopped (trial.py docstring).
    snap_w_mu (S, K), snap_w_c (S, K), snap_w_sigma (S,): policy ring buffer, slot = count % S.
    snap_trial (S,) int32: trials completed at each snapshot. snap_count: int32 snapshots taken.
    obs_buf (D, 2) float32: the last D filtered-gyro observations obs_{k-1}, ..., obs_{k-D}, newest
    first, for the input delay (D = the batch's largest obs_delay; D = 0: an empty array, which
    checkpoints store as nothing, so a batch without delay has the leaves it had before the ring
    existed). Last field on purpose: a zero-size leaf at the end leaves the other leaves' order.
    """

    env: object
    learner: LearnerState
    key: jax.Array
    step: jax.Array
    trial: jax.Array
    trial_step: jax.Array
    switch_step: jax.Array
    ret: jax.Array
    speed_sum: jax.Array
    streak: jax.Array
    success_trial: jax.Array
    stopped: jax.Array
    n_falls: jax.Array
    n_nan: jax.Array
    diverged: jax.Array
    snap_w_mu: jax.Array
    snap_w_c: jax.Array
    snap_w_sigma: jax.Array
    snap_trial: jax.Array
    snap_count: jax.Array
    obs_buf: jax.Array


class TrialRecord(NamedTuple):
    """What one lane reports at one step; meaningful only where `ended` (per-step scan output).

    ended: bool, a trial ended at this step. trial: int32 1-based index of that trial.
    ret: accumulated post-switch reward. length: post-switch walking time, s (0 = fell before the
    switch). switch_time: time of the switch after reset, s (settle + ramp + start-up walking).
    fell: bool (falls include NaN).
    nan: bool, the physics went non-finite. speed: mean post-switch v_x of eq 29, m/s (0 if none):
    the pelvis velocity over the ground, or for a turning lane (reward.v_x_source = 1) the stance
    leg's velocity relative to the pelvis, its speed along its path.
    sigma: exploration sigma (eq 33) at the end of the trial. step: int32 lane clock after it.
    """

    ended: jax.Array
    trial: jax.Array
    ret: jax.Array
    length: jax.Array
    switch_time: jax.Array
    fell: jax.Array
    nan: jax.Array
    speed: jax.Array
    sigma: jax.Array
    step: jax.Array


def _physics(physics):
    """The robot.Physics to use: `physics`, or robot.NOMINAL for None (the XML's 4 ms)."""
    return robot.NOMINAL if physics is None else physics


def _step_keys(key: jax.Array, step: jax.Array):
    """(noise, reset, switch) keys of lane step `step`: fold_in(fold_in(key, 1), step)."""
    k = jax.random.fold_in(jax.random.fold_in(key, 1), step)
    return jax.random.split(k, 3)


def _input_key(key: jax.Array, step: jax.Array) -> jax.Array:
    """Key of the input noise n_k of lane step `step`: fold_in(fold_in(key, 3), step)."""
    return jax.random.fold_in(jax.random.fold_in(key, 3), step)


def policy_input(sp: SensorParams, obs_buf: jax.Array, obs: jax.Array, key: jax.Array) -> jax.Array:
    """x_k (2,), rad/s: obs_{k - obs_delay} + obs_noise * n_k (module docstring).

    obs_buf: (D, 2) obs_{k-1}, ..., obs_{k-D} (newest first; D >= obs_delay, D = 0 allowed when
    obs_delay = 0). obs: (2,) obs_k. key: the step's input-noise key. Exactly obs_k when
    obs_delay = 0 and obs_noise = 0.
    """
    if obs_buf.shape[0]:  # static: a ring exists in this batch
        x = jnp.concatenate([obs[None], obs_buf])[sp.obs_delay]
    else:
        x = obs
    noisy = x + sp.obs_noise * jax.random.normal(key, (2,), jnp.float32)
    return jnp.where(sp.obs_noise > 0, noisy, x)


def push_input(obs_buf: jax.Array, obs: jax.Array) -> jax.Array:
    """The ring after step k: obs_k in front, the oldest entry dropped."""
    return jnp.concatenate([obs[None], obs_buf[:-1]]) if obs_buf.shape[0] else obs_buf


def _draw_switch_step(p: LaneParams, key: jax.Array) -> jax.Array:
    """Switch time in learning steps after reset: the robot's settle and CPG ramp
    (robot.settle_time + robot.ramp_time) plus U(switch_min, switch_max) s of start-up walking."""
    t = jax.random.uniform(key, (), jnp.float32, p.trial.switch_min, p.trial.switch_max)
    t = t + p.env.robot.settle_time + p.env.robot.ramp_time
    return jnp.round(t / p.learner.dt).astype(jnp.int32)


def _walk_steps(p: LaneParams) -> jax.Array:
    return jnp.round(p.trial.walk_time / p.learner.dt).astype(jnp.int32)


def init_lane(
    model, p: LaneParams, key: jax.Array, init: PolicyWeights | None = None, n_delay: int = 0, like=None
) -> LaneState:
    """Fresh lane: reset robot, initial learner, first switch time drawn, empty input ring.

    key: (2,) uint32 root key (jax.random.PRNGKey(seed)). Initial draws use fold_in(key, 0).
    init: the learner's initial weights; None = `learner.init` (w_mu = w_c = 0) with
    w_sigma = trial.w_sigma0. Traces start at zero either way. n_delay: length D of the input
    ring (static; >= every lane's sensor.obs_delay, see `LaneState.obs_buf`). The reset depends
    on no timestep (the model carries its own), so it takes no robot.Physics. like: the Data a
    Warp model's lanes start from (robot.lane_data, sized for the batch); None for JAX.
    """
    k_env, k_switch = jax.random.split(jax.random.fold_in(key, 0))
    K = p.net.centres.shape[0]
    lrn = learner.init(K, 0.0)._replace(w_sigma=jnp.asarray(p.trial.w_sigma0, jnp.float32))
    if init is not None:
        f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        lrn = lrn._replace(w_mu=f32(init.w_mu), w_c=f32(init.w_c), w_sigma=f32(init.w_sigma))
    i32 = lambda v: jnp.asarray(v, jnp.int32)  # noqa: E731
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    S = SNAPSHOT_SLOTS
    return LaneState(
        env=robot.reset(model, p.env, k_env, like),
        learner=lrn,
        key=key,
        step=i32(0),
        trial=i32(0),
        trial_step=i32(0),
        switch_step=_draw_switch_step(p, k_switch),
        ret=f32(0.0),
        speed_sum=f32(0.0),
        streak=i32(0),
        success_trial=i32(-1),
        stopped=jnp.asarray(False),
        n_falls=i32(0),
        n_nan=i32(0),
        diverged=jnp.asarray(False),
        snap_w_mu=jnp.zeros((S, K), jnp.float32),
        snap_w_c=jnp.zeros((S, K), jnp.float32),
        snap_w_sigma=jnp.zeros((S,), jnp.float32),
        snap_trial=jnp.full((S,), -1, jnp.int32),
        snap_count=i32(0),
        obs_buf=jnp.zeros((n_delay, 2), jnp.float32),
    )


def _finite_or(x, fallback):
    return jnp.where(jnp.isfinite(x), x, fallback)


def advance(model, p: LaneParams, s: LaneState, physics=None):
    """One 16 ms learning step of one lane, up to (not including) the environment reset.

    Returns (state, record, reset_key). Where `record.ended`, the returned state already holds the
    next trial's counters, switch time and fresh learner traces, but its `env` is still the final
    state of the ended trial: the batch resets it (`reset_where`, from the standing start it
    computed once per chunk). Stopped lanes are not frozen here (see `step_batch`).
    The success streak and stop rule here are the lane's own; in a team of workers `step_batch`
    replaces them by the team's (`team_protocol`). physics (static): robot.Physics the model was
    built with (None = robot.NOMINAL).
    """
    k_noise, k_reset, k_switch = _step_keys(s.key, s.step)
    env = s.env
    walking = s.trial_step >= s.switch_step  # post-switch: the measured part of a trial
    learning = walking & (p.trial.use_policy > 0)  # the learner drives a5
    commit = learning & (p.trial.learn > 0)  # ... and its weights are updated

    # Act on x_k (eq 17 after the switch, the hand-designed controller before it).
    obs = _finite_or(env.obs, 0.0)
    x = policy_input(p.sensor, s.obs_buf, obs, _input_key(s.key, s.step))
    b = ngnet.basis(p.net, x)
    noise = p.trial.noise_scale * jax.random.normal(k_noise, (), jnp.float32)
    lrn_acted, v = learner.act(p.learner, s.learner, b, noise)
    a5 = startup.switched_a5(learning, v, p.startup, p.env.feedback, x)  # eq 15

    env2 = robot.step(model, p.env, env, a5, _physics(physics))
    nan = env2.nan | ~jnp.all(jnp.isfinite(env2.obs)) | ~jnp.isfinite(env2.h1) | ~jnp.isfinite(env2.v_x)
    v_x, v_st = _finite_or(env2.v_x, 0.0), _finite_or(env2.v_x_stance, 0.0)
    r_walk = reward(p.reward, env2.h1, v_x, False, v_st)  # eq 29
    fell = env2.fell | nan | reward_fall(p.reward, r_walk)  # sec. 4.2
    r = jnp.where(fell, p.reward.fall_reward, r_walk)  # sec. 3.3 (nan is a fall)

    # TD error of the move k -> k+1 and the weight update (terminal on a fall), on x_{k+1}.
    obs_buf = push_input(s.obs_buf, obs)
    x2 = policy_input(p.sensor, obs_buf, _finite_or(env2.obs, 0.0), _input_key(s.key, s.step + 1))
    b2 = ngnet.basis(p.net, x2)
    lrn_upd = learner.update(p.learner, lrn_acted, b2, r, fell)
    finite = (
        jnp.all(jnp.isfinite(lrn_upd.w_c))
        & jnp.all(jnp.isfinite(lrn_upd.w_mu))
        & jnp.isfinite(lrn_upd.w_sigma)
        & jnp.isfinite(v)
    )
    diverged = commit & ~finite
    lrn = jax.tree.map(lambda a, c: jnp.where(commit & finite, a, c), lrn_upd, s.learner)
    nan = nan | diverged
    fell = fell | diverged

    trial_step = s.trial_step + 1
    timeout = trial_step >= s.switch_step + _walk_steps(p)
    ended = fell | timeout
    ret = s.ret + jnp.where(walking, r, 0.0)
    speed_sum = s.speed_sum + jnp.where(walking, reward_velocity(p.reward, v_x, v_st), 0.0)
    n_walk = jnp.maximum(trial_step - s.switch_step, 0)
    t = p.trial
    record = TrialRecord(
        ended=ended,
        trial=s.trial + 1,
        ret=ret,
        length=n_walk.astype(jnp.float32) * p.learner.dt,
        switch_time=s.switch_step.astype(jnp.float32) * p.learner.dt,
        fell=fell,
        nan=nan,
        speed=jnp.where(n_walk > 0, speed_sum / jnp.maximum(n_walk, 1), 0.0),
        sigma=ngnet.policy_sigma(lrn.w_sigma),
        step=s.step + 1,
    )

    # Trial bookkeeping: success streak, success, stop rule, snapshot ring.
    trial = s.trial + ended.astype(jnp.int32)
    streak = jnp.where(ended, jnp.where(fell, 0, s.streak + 1), s.streak)
    new_success = ended & (s.success_trial < 0) & (streak >= t.success_trials)
    success_trial = jnp.where(new_success, trial, s.success_trial)
    stop = ended & (
        (trial >= t.max_trials)
        | ((success_trial >= 0) & (trial >= success_trial + t.trials_after_success))
        | ((success_trial < 0) & (trial >= t.max_trials_without_success))
    )
    snap = ended & (trial % t.snapshot_every == 0)
    slot = s.snap_count % SNAPSHOT_SLOTS
    put = lambda buf, val: _put_slot(buf, val, slot, snap)  # noqa: E731

    new = LaneState(
        env=env2,
        learner=learner.begin_trial_where(ended, lrn),
        key=s.key,
        step=s.step + 1,
        trial=trial,
        trial_step=jnp.where(ended, 0, trial_step),
        switch_step=jnp.where(ended, _draw_switch_step(p, k_switch), s.switch_step),
        ret=jnp.where(ended, 0.0, ret),
        speed_sum=jnp.where(ended, 0.0, speed_sum),
        streak=streak,
        success_trial=success_trial,
        stopped=s.stopped | stop | diverged,
        n_falls=s.n_falls + (ended & fell).astype(jnp.int32),
        n_nan=s.n_nan + (ended & nan).astype(jnp.int32),
        diverged=s.diverged | diverged,
        snap_w_mu=put(s.snap_w_mu, lrn.w_mu),
        snap_w_c=put(s.snap_w_c, lrn.w_c),
        snap_w_sigma=put(s.snap_w_sigma, lrn.w_sigma),
        snap_trial=put(s.snap_trial, trial),
        snap_count=s.snap_count + snap.astype(jnp.int32),
        obs_buf=jnp.where(ended, jnp.zeros_like(obs_buf), obs_buf),
    )
    return new, record, k_reset


def _put_slot(buf: jax.Array, val: jax.Array, slot: jax.Array, take: jax.Array) -> jax.Array:
    """One lane's snapshot ring `buf` (S, ...) with slot `slot` set to `val` where `take`. The
    choice is made on the one slot, so the step writes one slot in place, not the whole ring."""
    return buf.at[slot].set(jnp.where(take, val, buf[slot]))


def standing_batch(model, P: LaneParams, S: LaneState) -> robot.EnvState:
    """Every lane's standing start (`robot.standing_start`, leading lane axis; a Warp lane's in its
    own buffers, `like=` its data): the costly, rng-free part of a reset. It depends only on the
    lanes' parameters, so a chunk computes it once (batch.run_chunk) and each step's resets select
    it (`reset_where`)."""
    return jax.vmap(lambda p, d: robot.standing_start(model, p.env, d))(P, S.env.data)


def reset_where(p: LaneParams, s: LaneState, standing: robot.EnvState, ended: jax.Array, key: jax.Array) -> LaneState:
    """The lane's environment replaced by `robot.reset(model, p.env, key)` where `ended`: its
    standing start (`standing_batch`'s, for this lane) with the CPG perturbed from `key`
    (robot.perturb_cpg). Where not `ended`, the lane keeps its state bit for bit."""
    return s._replace(env=robot.select(ended, robot.perturb_cpg(standing, p.env, key), s.env))


def step_batch(
    model,
    P: LaneParams,
    S: LaneState,
    workers: int = 1,
    worker_update: str = "sum",
    physics=None,
    standing: robot.EnvState | None = None,
):
    """One learning step of every lane (leading lane axis on P and S); model is shared.

    Lanes whose trial ended restart from `robot.reset`'s state, selected per lane (no branch: a
    batch-level `lax.cond` made the host read its predicate every step). standing: the lanes'
    `standing_batch(model, P, S)` of any earlier step of this batch (it depends only on P); None
    computes it here, one mjx.forward per lane per step. Lanes that had already stopped keep
    their state exactly (`where`) and report no trial ends.

    workers, worker_update (static): with workers = M > 1 the lanes form teams of M consecutive
    lanes that share one learner (`share_weights`) and count success and stop as one experiment
    (`team_protocol`); M = 1 is the paper's one learner per lane (neither function runs).
    physics (static): robot.Physics the model was built with (None = robot.NOMINAL).
    """
    if standing is None:
        standing = standing_batch(model, P, S)
    new, rec, k_reset = jax.vmap(partial(advance, physics=physics), in_axes=(None, 0, 0))(model, P, S)
    need = rec.ended & ~S.stopped
    new = jax.vmap(reset_where)(P, new, standing, need, k_reset)
    new = robot.select(S.stopped, S, new)
    if workers > 1:
        new = team_protocol(P.trial, S, new, need, rec.fell, workers)
        new = share_weights(S, new, workers, worker_update)
    return new, rec._replace(ended=need)


WORKER_UPDATES = ("sum", "mean")


def share_weights(S: LaneState, new: LaneState, workers: int, worker_update: str = "sum") -> LaneState:
    """Several workers per experiment (beyond the paper; reports/performance.md, "Teams of
    workers sharing one learner"): teams of `workers` = M consecutive lanes share the learner's
    weights (w_c, w_mu, w_sigma).

    Each lane of a team runs its own robot, trial protocol, random draws and eligibility traces,
    and computes its own TD error with the shared critic, as a single learner would. The team's
    weights then move by the sum ("sum": every worker's experience counts as much as in the
    sequential protocol, so the weights move about M times as fast per step) or the mean ("mean":
    the step size of one learner, averaged over M experiences) of its workers' increments of this step; every
    worker of the team holds the result. A stopped lane contributes nothing and keeps its weights;
    a lane whose own update diverged contributes nothing (trial.advance discarded it). A policy
    snapshot taken at this step holds the shared weights. The team is synchronous: one update per
    16 ms step, the A2C arrangement rather than A3C's. A worker whose update diverged stops alone
    (its team goes on) holding the team's finite weights of that step; the team's success and
    stop rule are `team_protocol`'s.

    S: the state before the step, new: after it (both (L, ...), L a multiple of M).
    """
    if worker_update not in WORKER_UPDATES:
        raise ValueError(f"worker_update must be one of {WORKER_UPDATES}, got {worker_update!r}")
    L = S.stopped.shape[0]
    if L % workers:
        raise ValueError(f"{L} lanes do not form teams of {workers} workers")

    def combine(old, nw):
        d = (nw - old).reshape((L // workers, workers) + old.shape[1:])
        tot = d.mean(1) if worker_update == "mean" else d.sum(1)
        shared = old + jnp.repeat(tot, workers, axis=0)
        return jnp.where(S.stopped.reshape((L,) + (1,) * (old.ndim - 1)), old, shared)

    lrn = new.learner._replace(
        **{k: combine(getattr(S.learner, k), getattr(new.learner, k)) for k in ("w_c", "w_mu", "w_sigma")}
    )
    took = new.snap_count > S.snap_count  # re-take this step's snapshot with the shared weights
    slot = S.snap_count % SNAPSHOT_SLOTS
    put = jax.vmap(_put_slot)
    return new._replace(
        learner=lrn,
        snap_w_mu=put(new.snap_w_mu, lrn.w_mu, slot, took),
        snap_w_c=put(new.snap_w_c, lrn.w_c, slot, took),
        snap_w_sigma=put(new.snap_w_sigma, lrn.w_sigma, slot, took),
    )


def team_counters(
    ended: jax.Array,
    fell: jax.Array,
    streak: jax.Array,
    success_trial: jax.Array,
    n_trials: jax.Array,
    success_trials: jax.Array,
):
    """A team's success bookkeeping over one step's trial ends (`team_protocol`).

    The team's trials are its workers' trials in the order they ended: learning step, then lane
    (analysis/rundata.py `_team_rows`). This step's ends are taken in lane order: a fall resets the
    streak to 0, a fall-free end adds 1; the team succeeds at the first end where the streak
    reaches `success_trials`, and its success trial is the team's trial count at that end.

    ended, fell: (T, M) bool, T teams of M workers in lane order; which workers ended a trial at
    this step and whether it was a fall (fell is read only where ended).
    streak, success_trial, n_trials: (T,) int32, the team's streak, success trial (-1 = none yet)
    and trial count before this step. success_trials: (T,) int32, the success criterion.
    Returns the (T,) int32 streak, success_trial and n_trials after this step.
    """
    M = ended.shape[1]
    ok = ended & ~fell
    n = n_trials[:, None] + jnp.cumsum(ended, 1, dtype=jnp.int32)  # team trial number of each end
    ok_cum = jnp.cumsum(ok, 1, dtype=jnp.int32)  # fall-free ends up to each worker
    last_fall = jax.lax.cummax(jnp.where(ended & fell, jnp.arange(M), -1), axis=1)
    since = ok_cum - jnp.take_along_axis(ok_cum, jnp.maximum(last_fall, 0), 1)
    run = jnp.where(last_fall >= 0, since, streak[:, None] + ok_cum)  # streak after each worker
    hit = ended & (run >= success_trials[:, None])
    first = jnp.argmax(hit, 1)[:, None]
    new_success = (success_trial < 0) & jnp.any(hit, 1)
    success_trial = jnp.where(new_success, jnp.take_along_axis(n, first, 1)[:, 0], success_trial)
    return run[:, -1], success_trial, n[:, -1]


def team_protocol(
    t: TrialParams, S: LaneState, new: LaneState, ended: jax.Array, fell: jax.Array, workers: int
) -> LaneState:
    """The success and stop rule of sec. 4.2 for teams of `workers` = M consecutive lanes sharing
    one learner (beyond the paper; `share_weights`): a team is one experiment.

    The team's trials are its workers' trials in the order they ended (learning step, then lane),
    numbered 1, 2, ...: the analysis's definition (analysis/rundata.py `_team_rows`). Its trial
    count is the sum of its workers' `trial`; its streak and success trial are `team_counters`'.
    Every worker of the team stops at the step where the team's count reaches max_trials,
    success_trial + trials_after_success, or max_trials_without_success without success (the
    workers that end a trial at the same step may carry the count up to M - 1 past it). A worker
    whose learner diverged still stops alone (trial.advance). Each running worker holds the
    team's streak and success_trial, its own trial count (`LaneState`). The team's parameters are
    its first worker's (a sweep gives every worker of an experiment the same).

    The rule applies to teams that learn (trial.learn = 1). With learn = 0 nothing is shared (the
    weights do not move) and each lane keeps its own counters and stop rule: the evaluation
    phases (cpgjax/batch.py `_evaluate`) run each lane's eval_trials trials.

    t: TrialParams (L,). S: state before the step; new: after `advance`, the reset and the freeze
    of stopped lanes (both (L, ...), L a multiple of M). ended: (L,) bool, trials that ended at
    this step in lanes that were running; fell: (L,) bool, whether each was a fall.
    Returns `new` with the team's streak, success_trial and stopped on its running workers.
    """
    L = S.stopped.shape[0]
    if L % workers:
        raise ValueError(f"{L} lanes do not form teams of {workers} workers")
    team = lambda x: x.reshape(L // workers, workers)  # noqa: E731
    lead = lambda x: team(x)[:, 0]  # noqa: E731
    # before the step every running worker holds the team's values: take its first running one's
    first = jnp.argmax(team(~S.stopped), 1)[:, None]
    pick = lambda x: jnp.take_along_axis(team(x), first, 1)[:, 0]  # noqa: E731
    streak, success, n = team_counters(
        team(ended), team(fell), pick(S.streak), pick(S.success_trial), team(S.trial).sum(1), lead(t.success_trials)
    )
    stop = team(ended).any(1) & (
        (n >= lead(t.max_trials))
        | ((success >= 0) & (n >= success + lead(t.trials_after_success)))
        | ((success < 0) & (n >= lead(t.max_trials_without_success)))
    )
    rep = lambda x: jnp.repeat(x, workers)  # noqa: E731
    on = rep(lead(t.learn) > 0) & ~S.stopped
    return new._replace(
        streak=jnp.where(on, rep(streak), new.streak),
        success_trial=jnp.where(on, rep(success), new.success_trial),
        stopped=jnp.where(on, new.diverged | rep(stop), new.stopped),
    )
