"""Evaluations of a policy (paper secs. 4.2-4.5): velocity, stability, slopes, transfer, turning paths.

Every evaluation is one batch of lanes run by ONE jitted program (`simulate`: vmap over lanes of a
scan of `CHUNK` 16 ms steps of cpgjax/robot.py, driven by a host loop of chunks), followed by
host-side NumPy analysis. Lanes differ only in parameter values (policy weights, env parameters,
start-up gain, perturbation, sensor corruption), so every evaluation of a given batch size reuses
the same compiled program, and the proxy model (cpgjax/proxy.py, same shapes) too.

The controller of a lane (what a deployed policy does; sec. 4.2's trial without learning):

- from reset until `switch_time` (default settle 0.3 s + CPG ramp 1 s + `STARTUP_TIME` = 2 s of
  walking; the learning trials draw U(2, 4) s, cpgjax/trial.py) the hand-designed start-up
  feedback (cpgjax/startup.py) drives a5;
- then the policy's mean: a5 = a5_max g(mu(x)) (eqs 15, 32), no exploration noise (sigma is not
  used: a deployed policy acts with its mean);
- x is the filtered gyro (roll, pitch rate) of the environment, optionally delayed by `obs_delay`
  learning steps and corrupted by white noise of std `obs_noise` rad/s (the hardware proxy);
- the stability evaluation's perturbation (sec. 4.4: "We perturbed the target trajectory on
  (q5 - q6) to change the step length at random timings"): from lane time `perturb_start` the
  target trajectory of (q5 - q6) seen by the mapper is scaled by `perturb_scale`, implemented as
  the mapper's A_x times perturb_scale (eqs 6-10: p_x - X0 = -+ A_x (q5 - q6), so scaling A_x is
  scaling the target (q5 - q6) exactly, the CPG's own state untouched). The perturbation ends at
  the first left touchdown (below) after it has lasted `perturb_min` s, or at `perturb_end`,
  whichever comes first: so the step it changes ends exactly at the touchdown d_n is measured at,
  and the step from d_n to d_{n+1} is unperturbed. perturb_min = inf gives a plain time window
  [perturb_start, perturb_end).

What a lane evaluates (`Subject`): a policy's NGnet with w_mu (K,) and w_sigma, in the JAX form the
batched rollouts take, plus the env and start-up parameters it runs with. Subjects come from an
exported `cpgjax-policy` file (`policy_from_file`, cpgjax/policy.py's loader), from a run
directory's snapshots (`policies_from_run`), or are the documented *reference policy*
(`reference_policy`): w_mu fitted by least squares so that mu(x) = k * roll rate on the NGnet box,
the shape the learned policies took (paper Fig. 10; on the prototype of docs/design-notes.md,
'The learner': mu about 2.0-2.4 x roll rate, flat in pitch rate). a5 = a5_max g(k roll rate)
equals the start-up controller with k5 = k a5_max (cpgjax/startup.py),
so reference k = 0.5 is the start-up controller's k5 = 1.

Definitions used by the analyses (host side, from the per-step `Trace`):

- distance walked: pelvis displacement along the floor's x axis since the switch, m; for a
  turning policy (R_desired finite) the length of its path instead: the sum of the pelvis's
  floor-plane displacements between samples `PATH_SAMPLE` = 0.8 s apart (one gait cycle, the
  0.81 s period of reports/robot.md, so the sideways sway of a step cancels within a sample and
  stepping in place adds almost nothing), since the switch. "Walks 3 m without falling" (sec.
  4.2's hardware criterion): reaches 3 m within `max_walk_time` after the switch and does not fall
  before. (Displacement along x could never reach 3 m on circles of R_desired < 1.5 m.)
- speed (sec. 4.3): pelvis displacement along floor x over `SPEED_WINDOW` = 10 s of steady walking
  (starting `TRANSIENT` = 4 s after the switch) / 10 s, m/s.
- left touchdown: a 16 ms step k at which the left foot's normal force f_z crosses
  `TOUCHDOWN_FRAC` x mg upward (f_z[k-1] < thr <= f_z[k]) after at least `MIN_SWING` s below it.
- step length at left touchdown: (left sole point - right sole point) projected on the pelvis
  heading (the pelvis x axis projected on the floor) at step k, m; > 0 when the left foot lands
  ahead of the right.
- return map (sec. 4.4): d_n = the step length at the left touchdown that ended the perturbation
  (the first at or after its last perturbed step), d_{n+1} = at the next left touchdown;
  d* = mean of `N_FIXED` = 100 unperturbed left-touchdown step lengths (every lane
  before its perturbation, after the transient); eigenvalue = least-squares slope of
  (d_{n+1} - d*) against (d_n - d*) through the origin (the fixed point); the slope of a line
  with a free intercept is reported beside it.
- turning path (Fig. 14): the whole-body centre of mass in the floor plane; its radius is the
  algebraic (Kasa) least-squares circle through the path from `TRANSIENT` after the switch on.

CLI: `cpgjax evaluate --what {velocity,stability,slope,transfer,turning-paths} ...`
(cpgjax/commands/evaluate.py) writes OUT/<what>.json and its figure via analysis/evaluations.py.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import (
    export,
    mapper,
    ngnet,
    oscillator as osc,
    proxy,
    robot,
    startup as startup_mod,
    sweep as sweep_mod,
    trial,
)
from cpgjax.policy import latest_snapshot, read_snapshot

CHUNK = 64  # learning steps per jitted call (1.024 s); any duration reuses the same program
STARTUP_TIME = 2.0  # s of start-up walking after the settle and ramp, before the policy acts
TRANSIENT = 4.0  # s after the switch before walking counts as steady
SPEED_WINDOW = 10.0  # s, sec. 4.3: "averaging steady walking velocity for 10 s"
TOUCHDOWN_FRAC = 0.1  # of mg: the left-touchdown threshold on f_z (about 6.9 N on 7 kg)
MIN_SWING = 0.1  # s below the threshold before a touchdown counts (no chatter)
N_FIXED = 100  # unperturbed steps for the fixed point d* (sec. 4.4)
WALK_DISTANCE = 3.0  # m, sec. 4.2: "steady walking on the carpet floor for 3 m without falling"
PATH_SAMPLE = 0.8  # s, sampling of a turning path's length: one gait cycle (module docstring)
OBS_BUF = proxy.MAX_DELAY + 1
_MIN_SWING_STEPS = max(1, int(round(MIN_SWING / robot.LEARN_DT)))


# ------------------------------------------------------------------------------------------------
# policies
# ------------------------------------------------------------------------------------------------
class Subject(NamedTuple):
    """A policy to evaluate, as the batched MJX rollouts take it (the JAX side of a
    cpgjax.policy.Policy file, of a run's snapshot or of a hand-set reference policy).

    net: ngnet.NGnet; w_mu (K,); w_sigma (); env: robot.EnvParams (one lane); startup:
    startup.StartupParams; label: str; meta: dict (k_S, R_desired, trial, source: whatever is
    known; JSON data); physics: the robot.Physics it learned with and is evaluated with (its run's
    `[sweep] physics_dt`, its file's controller physics_dt; nominal otherwise)."""

    net: ngnet.NGnet
    w_mu: np.ndarray
    w_sigma: float
    env: object
    startup: object
    label: str
    meta: dict
    physics: robot.Physics = robot.NOMINAL


def fit_roll_gain_weights(net: ngnet.NGnet, k: float, n_fit: int = 61) -> tuple[np.ndarray, float]:
    """(w_mu (K,), rms error) with mu(x) = sum_k w_mu[k] b_k(x) closest (least squares over an
    n_fit x n_fit grid of the net's box) to mu = k * roll rate (rad/s -> dimensionless)."""
    lo, hi = np.asarray(net.x_low), np.asarray(net.x_high)
    g = [np.linspace(lo[d], hi[d], n_fit) for d in range(2)]
    x = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    b = np.asarray(ngnet.basis(net, jnp.asarray(x)), np.float64)
    target = k * x[:, 0].astype(np.float64)
    w, *_ = np.linalg.lstsq(b, target, rcond=None)
    rms = float(np.sqrt(np.mean((b @ w - target) ** 2)))
    return w.astype(np.float32), rms


def reference_policy(k: float = 2.0, env=None, net=None, label: str | None = None) -> Subject:
    """The hand-set reference policy mu(x) = k * roll rate (see the module docstring), on the
    paper's 15 x 15 NGnet over [-2, 2]^2 rad/s unless `net` is given, with the model's default env
    (`robot.env_params()`) unless `env` is given. w_sigma = 0 (sigma 0.5, unused: mean acts)."""
    net = net if net is not None else ngnet.ngnet_grid()
    env = env if env is not None else robot.env_params()
    w, rms = fit_roll_gain_weights(net, k)
    return Subject(
        net,
        w,
        0.0,
        env,
        startup_mod.startup_params(),
        label or f"reference k={k:g}",
        {"reference_k": float(k), "fit_rms": rms, "source": "reference (hand-set)", "R_desired": _radius(env)},
    )


def _radius(env) -> float | None:
    r = float(np.asarray(env.mapper.R_desired))
    return r if math.isfinite(r) else None


def with_radius(policy: Subject, R_desired: float, lateral_correction: float = 0.0) -> Subject:
    """The policy with the turning controller set to R_desired (m, > 0 right turn) and eq 12's
    second term dropped as in sec. 4.5 (lateral_correction = 0), validated by mapper_params."""
    mp = mapper.mapper_params(
        **{**policy.env.mapper._asdict(), "R_desired": R_desired, "lateral_correction": lateral_correction}
    )
    return policy._replace(
        env=policy.env._replace(mapper=mp),
        label=f"{policy.label} R={R_desired:g}",
        meta={**policy.meta, "R_desired": float(R_desired)},
    )


def policy_from_file(path) -> Subject:
    """A `cpgjax-policy` file (cpgjax/policy.py) as a Subject (its env, start-up and source)."""
    lp = export.load_policy(path)
    src = lp.metadata.get("source", {})
    p = lp.lane_params
    meta = {
        "source": str(path),
        "k_S": float(np.asarray(p.reward.k_S)),
        "R_desired": _radius(p.env),
        "trial": src.get("trial"),
        "lane": src.get("lane"),
        "experiment": src.get("experiment"),
    }
    return Subject(
        lp.net,
        np.asarray(lp.learner_state.w_mu, np.float32),
        float(np.asarray(lp.learner_state.w_sigma)),
        p.env,
        p.startup,
        f"{Path(path).name}",
        meta,
        robot.physics(lp.metadata["controller"]["physics_dt"], lp.metadata["controller"]["cpg_dt"]),
    )


def policies_from_run(run_dir, lane: int, which: str = "latest") -> list[Subject]:
    """Policies of one lane of a run directory (cpgjax/batch.py's files): which = "latest" (the
    final, else last, else newest snapshot: one policy) or "snapshots" (every trial_*.npz, in
    trial order: the series the transfer evaluation walks through)."""
    d = Path(run_dir)
    res, entries = sweep_mod.read_resolved(d)
    if not 0 <= lane < len(entries):
        raise ValueError(f"{d}: lane must be in [0, {len(entries) - 1}], got {lane}")
    lp = sweep_mod.params_from_resolved(res, lane)
    phys = sweep_mod.physics_from_resolved(res)
    ld = d / "snapshots" / f"lane_{lane:03d}"
    if which == "snapshots":
        files = sorted(ld.glob("trial_*.npz"))
    elif which == "latest":
        f, _ = latest_snapshot(d, lane)
        files = [f] if f is not None else []
    else:
        raise ValueError(f"which must be 'latest' or 'snapshots', got {which!r}")
    if not files:
        raise ValueError(f"{d}: lane {lane} has no saved policy in {ld}")
    ln = entries[lane]
    out = []
    for f in files:
        z = read_snapshot(f, lane)
        w_mu, w_sigma, n_trial = z["w_mu"].astype(np.float32), float(z["w_sigma"]), int(z["trial"])
        meta = {
            "source": str(f),
            "run_dir": str(d),
            "lane": lane,
            "experiment": ln["experiment"],
            "group": ln["group"],
            "trial": n_trial,
            "k_S": float(np.asarray(lp.reward.k_S)),
            "R_desired": _radius(lp.env),
        }
        out.append(
            Subject(
                lp.net,
                w_mu,
                w_sigma,
                lp.env,
                lp.startup,
                f"lane {lane} ({ln['experiment']}) trial {n_trial}",
                meta,
                phys,
            )
        )
    return out


# ------------------------------------------------------------------------------------------------
# the batched rollout
# ------------------------------------------------------------------------------------------------
class Controller(NamedTuple):
    """Per-lane evaluation controller (see the module docstring). Times in s after reset."""

    w_mu: jax.Array  # (K,)
    switch_time: jax.Array
    obs_delay: jax.Array  # int32, learning steps, 0..OBS_BUF-1
    obs_noise: jax.Array  # rad/s
    perturb_start: jax.Array
    perturb_end: jax.Array  # latest end, s after reset
    perturb_min: jax.Array  # s of perturbation before a left touchdown may end it (inf: never)
    perturb_scale: jax.Array


class Lane(NamedTuple):
    env: object  # robot.EnvParams
    startup: object  # startup.StartupParams
    ctrl: Controller


class Carry(NamedTuple):
    env: object  # robot.EnvState
    buf: jax.Array  # (OBS_BUF, 2) recent filtered gyro inputs, newest first
    key: jax.Array
    swing: jax.Array  # int32, consecutive steps with the left foot below the touchdown threshold
    pert_done: jax.Array  # bool, the lane's perturbation has ended


class Trace(NamedTuple):
    """Per-step log, arrays (L, T, ...) on the host (T = steps run). Positions in the floor frame
    (m), times in s."""

    t: np.ndarray  # time after reset at the end of the step
    com: np.ndarray  # (3,) whole-body centre of mass
    pelvis: np.ndarray  # (3,) pelvis origin
    yaw: np.ndarray  # pelvis heading about the floor normal, rad
    soles: np.ndarray  # (2, 3) [left, right] sole reference points
    f_z: np.ndarray  # (2,) [left, right] normal foot forces, N
    fell: np.ndarray  # bool, sticky
    v_x: np.ndarray
    v_x_stance: np.ndarray
    h1: np.ndarray
    a5: np.ndarray
    perturbing: np.ndarray  # bool, the target (q5 - q6) was scaled during this step
    qpos: np.ndarray  # (nq,) MuJoCo qpos (free joint, then the joints; for video replay)
    roll: np.ndarray  # pelvis roll wrt gravity (robot.EnvState.theta_roll), rad
    dqz: np.ndarray  # CPG output q1 - q2 (leg length, eqs 4-5)
    dqx: np.ndarray  # CPG output q5 - q6 (fore-aft, eqs 6-10)


def _lane_step(model, net, lane: Lane, c: Carry, physics: robot.Physics):
    env = c.env
    ctl = lane.ctrl
    key, k = jax.random.split(c.key)
    x = trial.policy_input(trial.SensorParams(ctl.obs_delay, ctl.obs_noise), c.buf, env.obs, k)
    buf = trial.push_input(c.buf, env.obs)
    mu = ngnet.policy_mean(ctl.w_mu, ngnet.basis(net, x))  # eq 32
    a5 = startup_mod.switched_a5(env.t >= ctl.switch_time, mu, lane.startup, lane.env.feedback, x)  # eq 15
    win = (env.t >= ctl.perturb_start) & (env.t < ctl.perturb_end) & ~c.pert_done
    mp = lane.env.mapper
    mp = mp._replace(A_x=jnp.where(win, ctl.perturb_scale, 1.0) * mp.A_x)  # target (q5 - q6) scaled
    env2 = robot.step(model, lane.env._replace(mapper=mp), env, a5, physics)
    thr = TOUCHDOWN_FRAC * robot.total_weight(model)
    below = env2.f_z[0] < thr
    touchdown = ~below & (c.swing >= _MIN_SWING_STEPS)
    ends = win & ((touchdown & (env.t >= ctl.perturb_start + ctl.perturb_min)) | (env2.t >= ctl.perturb_end))
    swing = jnp.where(below, c.swing + 1, 0)
    d = env2.data
    r = d.xmat[robot.PELVIS_BODY]
    log = dict(
        t=env2.t,
        com=d.subtree_com[0],
        pelvis=d.xpos[robot.PELVIS_BODY],
        yaw=jnp.arctan2(r[1, 0], r[0, 0]),
        soles=d.site_xpos[jnp.array(robot.SOLE_SITES)],
        f_z=env2.f_z,
        fell=env2.fell,
        v_x=env2.v_x,
        v_x_stance=env2.v_x_stance,
        h1=env2.h1,
        a5=a5,
        perturbing=win,
        qpos=d.qpos,
        roll=env2.theta_roll,
        dqz=osc.pair_output(env2.cpg),
        dqx=osc.quad_outputs(env2.cpg)[1],
    )
    return Carry(env2, buf, key, swing, c.pert_done | ends), log


def _chunk(model, net, lanes: Lane, carry: Carry, physics: robot.Physics = robot.NOMINAL):
    def one(lane, c):
        def body(cc, _):
            return _lane_step(model, net, lane, cc, physics)

        return jax.lax.scan(body, c, None, length=CHUNK)

    return jax.vmap(one)(lanes, carry)


run_chunk = jax.jit(_chunk, static_argnames=("physics",))


@jax.jit
def _reset(model, lanes: Lane, keys):
    def one(lane, key):
        k_env, k_ctl = jax.random.split(key)
        env = robot.reset(model, lane.env, k_env)
        return Carry(env, jnp.zeros((OBS_BUF, 2), jnp.float32), k_ctl, jnp.int32(0), jnp.bool_(False))

    return jax.vmap(one)(lanes, keys)


def make_lanes(
    policies: list[Subject],
    *,
    switch_time: float | None = None,
    obs_delay=0,
    obs_noise=0.0,
    perturb_start=None,
    perturb_end=None,
    perturb_min=None,
    perturb_scale=None,
) -> tuple[ngnet.NGnet, Lane]:
    """(shared NGnet, stacked Lane) for one lane per policy. Scalars or per-lane sequences for the
    controller fields; no perturbation unless given (start = inf)."""
    n = len(policies)
    if n == 0:
        raise ValueError("no policies to evaluate")
    K = policies[0].w_mu.shape[0]
    for p in policies:
        if p.w_mu.shape != (K,) or not np.allclose(np.asarray(p.net.centres), np.asarray(policies[0].net.centres)):
            raise ValueError(f"all policies of one batch need the same NGnet; {p.label} differs")
    per = lambda v, default: np.broadcast_to(np.asarray(default if v is None else v, np.float64), (n,))  # noqa: E731
    sw = [float(p.env.robot.settle_time) + float(p.env.robot.ramp_time) + STARTUP_TIME for p in policies]
    sw = per(switch_time, 0.0) if switch_time is not None else np.asarray(sw)
    delay = np.broadcast_to(np.asarray(obs_delay), (n,)).astype(np.int32)
    if delay.min() < 0 or delay.max() >= OBS_BUF:
        raise ValueError(f"obs_delay must be in [0, {OBS_BUF - 1}] learning steps, got {obs_delay!r}")
    lanes = []
    ps, pe, pm = per(perturb_start, np.inf), per(perturb_end, np.inf), per(perturb_min, np.inf)
    sc, noise = per(perturb_scale, 1.0), per(obs_noise, 0.0)
    for i, p in enumerate(policies):
        ctl = Controller(
            np.asarray(p.w_mu, np.float32),
            float(sw[i]),
            int(delay[i]),
            float(noise[i]),
            float(ps[i]),
            float(pe[i]),
            float(pm[i]),
            float(sc[i]),
        )
        lanes.append(Lane(p.env, p.startup, ctl))
    L = sweep_mod.stacked(lanes)
    L = L._replace(ctrl=L.ctrl._replace(obs_delay=jnp.asarray(delay, jnp.int32)))
    return policies[0].net, L


def simulate(
    model, net, lanes: Lane, duration: float, seed: int = 0, stop=None, physics: robot.Physics = robot.NOMINAL
) -> Trace:
    """Run every lane for `duration` s (rounded up to whole CHUNKs of 16 ms steps) from reset.

    stop(trace_so_far) -> bool, checked on the host after each chunk, ends the run early (e.g.
    every lane has fallen or reached its distance). physics: the lanes' robot.Physics (static;
    `model` must have its timestep: ValueError otherwise). Returns the host-side Trace (L, T, ...)."""
    if abs(float(model.opt.timestep) - physics.physics_dt) > 1e-7:  # float32 in MJX
        raise ValueError(
            f"the model's timestep {float(model.opt.timestep):.6g} s is not the policies' physics_dt "
            f"{physics.physics_dt} s (build it with robot.load_model(physics=...))"
        )
    L = int(np.shape(lanes.ctrl.switch_time)[0])
    keys = jax.random.split(jax.random.PRNGKey(seed), L)
    carry = _reset(model, lanes, keys)
    n_chunks = max(1, math.ceil(duration / robot.LEARN_DT / CHUNK))
    parts = []
    for _ in range(n_chunks):
        carry, log = run_chunk(model, net, lanes, carry, physics=physics)
        parts.append(jax.tree.map(np.asarray, log))
        if stop is not None and stop(_trace(parts)):
            break
    return _trace(parts)


def _trace(parts) -> Trace:
    return Trace(**{k: np.concatenate([p[k] for p in parts], axis=1) for k in Trace._fields})


# ------------------------------------------------------------------------------------------------
# host-side analysis
# ------------------------------------------------------------------------------------------------
def _index_at(tr: Trace, t) -> np.ndarray:
    """(L,) index of the first step ending at or after time t (per lane t, s)."""
    t = np.broadcast_to(np.asarray(t, np.float64), (tr.t.shape[0],))
    return np.array([min(int(np.searchsorted(tr.t[i], t[i] - 1e-6)), tr.t.shape[1] - 1) for i in range(len(t))])


def fall_time(tr: Trace) -> np.ndarray:
    """(L,) time of the first fallen step, s (inf where it never fell)."""
    f = tr.fell
    idx = np.argmax(f, axis=1)
    return np.where(f.any(axis=1), tr.t[np.arange(f.shape[0]), idx], np.inf)


def distance_after(tr: Trace, t0) -> np.ndarray:
    """(L, T) pelvis displacement along floor x since time t0 (per lane), m."""
    i0 = _index_at(tr, t0)
    return tr.pelvis[..., 0] - tr.pelvis[np.arange(len(i0)), i0, 0][:, None]


def path_length_after(tr: Trace, t0, sample: float = PATH_SAMPLE) -> np.ndarray:
    """(L, T) length of the pelvis's floor-plane path since t0 (per lane, s), m: the sum of the
    displacements between samples `sample` s apart (t0, t0 + sample, ...), held constant between
    samples (0 before t0)."""
    t0 = np.broadcast_to(np.asarray(t0, np.float64), (tr.t.shape[0],))
    L, T = tr.t.shape
    dt = float(tr.t[0, 1] - tr.t[0, 0]) if T > 1 else 1.0
    n = max(int(round(sample / dt)), 1)
    out = np.zeros((L, T))
    i0 = _index_at(tr, t0)
    for lane in range(L):
        idx = np.arange(i0[lane], T, n)
        xy = tr.pelvis[lane, idx, :2]
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        seg = np.searchsorted(idx, np.arange(T), side="right") - 1  # last sample at or before k
        out[lane] = np.where(seg >= 0, cum[np.maximum(seg, 0)], 0.0)
    return out


def walks_distance(tr: Trace, t0, distance: float = WALK_DISTANCE, along_path=False) -> tuple[np.ndarray, np.ndarray]:
    """(walked: (L,) bool, time_to_distance: (L,) s after t0, inf if not reached): the lane reached
    `distance` m after t0 (per lane, s) before falling (sec. 4.2's 3 m criterion), measured along
    floor x, or along the path (`path_length_after`) where `along_path` ((L,) bool or a bool)."""
    t0 = np.broadcast_to(np.asarray(t0, np.float64), (tr.t.shape[0],))
    along = np.broadcast_to(np.asarray(along_path, bool), (tr.t.shape[0],))
    d = distance_after(tr, t0)
    if along.any():
        d = np.where(along[:, None], path_length_after(tr, t0), d)
    reached = (d >= distance) & (tr.t >= t0[:, None]) & ~tr.fell
    any_r = reached.any(axis=1)
    first = np.argmax(reached, axis=1)
    tt = np.where(any_r, tr.t[np.arange(len(first)), first] - t0, np.inf)
    return any_r, tt


def mean_speed(tr: Trace, t0, window: float = SPEED_WINDOW) -> np.ndarray:
    """(L,) pelvis displacement along floor x over [t0, t0 + window] / window, m/s (NaN where the
    lane fell before t0 + window or the trace is too short)."""
    t0 = np.broadcast_to(np.asarray(t0, np.float64), (tr.t.shape[0],))
    i0, i1 = _index_at(tr, t0), _index_at(tr, t0 + window)
    ok = (tr.t[np.arange(len(i1)), i1] >= t0 + window - 1e-6) & ~tr.fell[np.arange(len(i1)), i1]
    dx = tr.pelvis[np.arange(len(i1)), i1, 0] - tr.pelvis[np.arange(len(i0)), i0, 0]
    return np.where(ok, dx / window, np.nan)


def left_touchdowns(tr: Trace, lane: int, mg: float) -> np.ndarray:
    """Step indices of left touchdowns of one lane (module docstring), before any fall."""
    thr = TOUCHDOWN_FRAC * mg
    f = tr.f_z[lane, :, 0]
    below = f < thr
    min_steps = _MIN_SWING_STEPS
    out = []
    run = 0
    for k in range(len(f)):
        if tr.fell[lane, k]:
            break
        if below[k]:
            run += 1
        else:
            if run >= min_steps and k > 0:
                out.append(k)
            run = 0
    return np.asarray(out, int)


def step_length(tr: Trace, lane: int, k) -> np.ndarray:
    """Left minus right sole point along the pelvis heading at step(s) k, m."""
    k = np.asarray(k, int)
    d = tr.soles[lane, k, 0, :2] - tr.soles[lane, k, 1, :2]
    yaw = tr.yaw[lane, k]
    return d[..., 0] * np.cos(yaw) + d[..., 1] * np.sin(yaw)


def return_map_eigenvalue(d_n, d_n1, d_star: float) -> dict:
    """Least-squares slope of (d_{n+1} - d*) against (d_n - d*): through the fixed point
    ("eigenvalue") and with a free intercept ("slope_free", "intercept_free"), m/m."""
    x = np.asarray(d_n, np.float64) - d_star
    y = np.asarray(d_n1, np.float64) - d_star
    if x.size < 2 or not np.any(x != 0):
        return {
            "eigenvalue": float("nan"),
            "slope_free": float("nan"),
            "intercept_free": float("nan"),
            "n": int(x.size),
        }
    lam = float(np.dot(x, y) / np.dot(x, x))
    A = np.stack([x, np.ones_like(x)], -1)
    (s, c), *_ = np.linalg.lstsq(A, y, rcond=None)
    return {"eigenvalue": lam, "slope_free": float(s), "intercept_free": float(c), "n": int(x.size)}


def fit_circle(xy) -> dict:
    """Algebraic (Kasa) least-squares circle through points xy (N, 2): centre, radius, rms
    residual of the distance to the centre, m."""
    xy = np.asarray(xy, np.float64)
    A = np.column_stack([xy, np.ones(len(xy))])
    b = -(xy**2).sum(1)
    (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    c = np.array([-D / 2, -E / 2])
    R = float(np.sqrt(max(c @ c - F, 0.0)))
    res = float(np.sqrt(np.mean((np.linalg.norm(xy - c, axis=1) - R) ** 2)))
    return {"centre": c.tolist(), "radius": R, "rms": res}


def physics_of(policies: list[Subject]) -> robot.Physics:
    """The one robot.Physics of a batch of policies (ValueError if they learned with several: one
    batch is one compiled program on one model)."""
    found = sorted({p.physics for p in policies})
    if len(found) != 1:
        raise ValueError(
            f"policies of one evaluation must share their physics timestep, got physics_dt "
            f"{[f.physics_dt for f in found]}: evaluate them separately"
        )
    return found[0]


def _mg(model) -> float:
    return float(robot.total_weight(model))


# ------------------------------------------------------------------------------------------------
# the evaluations
# ------------------------------------------------------------------------------------------------
def _switch_times(lanes: Lane) -> np.ndarray:
    return np.asarray(lanes.ctrl.switch_time, np.float64)


def evaluate_velocity(model, policies: list[Subject], *, seed: int = 0, x_key: str = "reference_k") -> dict:
    """Sec. 4.3 / Fig. 12: mean steady speed (SPEED_WINDOW s from TRANSIENT after the switch) of
    each policy, with a least-squares line of speed against meta[x_key] (k_S for learned policies,
    the gain k for reference ones). Lanes that fell are reported and left out of the fit."""
    net, lanes = make_lanes(policies)
    sw = _switch_times(lanes)
    t0 = sw + TRANSIENT
    tr = simulate(model, net, lanes, float(np.max(t0)) + SPEED_WINDOW + 0.1, seed, physics=physics_of(policies))
    v = mean_speed(tr, t0)
    ft = fall_time(tr)
    rows = [
        {
            "label": p.label,
            "x": p.meta.get(x_key),
            "speed": None if np.isnan(v[i]) else float(v[i]),
            "fell_at": None if np.isinf(ft[i]) else float(ft[i]),
            "a5_rms": float(np.sqrt(np.mean(tr.a5[i, _index_at(tr, t0)[i] :] ** 2))),
        }
        for i, p in enumerate(policies)
    ]
    ok = [(r["x"], r["speed"]) for r in rows if r["speed"] is not None and r["x"] is not None]
    fit = None
    if len(ok) >= 2:
        xs, ys = np.array(ok, np.float64).T
        s, c = np.polyfit(xs, ys, 1)
        r2 = 1 - np.sum((ys - (s * xs + c)) ** 2) / max(np.sum((ys - ys.mean()) ** 2), 1e-30)
        fit = {"slope": float(s), "intercept": float(c), "r2": float(r2)}
    return {
        "what": "velocity",
        "x_key": x_key,
        "rows": rows,
        "fit": fit,
        "window_s": SPEED_WINDOW,
        "transient_s": TRANSIENT,
        "paper": "Fig. 12: speed rises with k_S in 0-5 (no numbers printed);"
        " intrinsic speed 0.075 m/s; Fig. 11: 0.077 m/s",
    }


def evaluate_stability(
    model,
    policy: Subject,
    *,
    n_perturb: int = 50,
    seed: int = 0,
    scale_range=(0.3, 1.7),
    min_duration: float = 0.2,
    max_duration: float = 1.0,
    start_range=(6.0, 10.0),
    reset_noise: float = 0.05,
) -> dict:
    """Sec. 4.4 / Fig. 13: return map of the step length at left touchdown.

    n_perturb lanes of the same policy, each perturbed once: the target (q5 - q6) scaled by a
    factor drawn from U(scale_range) (documented choice: 0.3-1.7 moves the perturbed step from
    about half to about 1.5 times the nominal one, the paper's "even if step length was reduced to
    half of the nominal step length") from a time drawn from U(start_range) s after the switch
    until the first left touchdown after `min_duration` s (so the perturbation covers most of the
    left swing that ends at d_n), at most `max_duration` s (min_duration + one 0.8 s cycle, so a
    touchdown normally ends it). Lanes start from CPG
    states perturbed by `reset_noise` (robot.RobotParams) so their unperturbed steps are not copies.
    Returns d*, the (d_n, d_{n+1}) pairs and the eigenvalue."""
    rng = np.random.default_rng(seed)
    env = policy.env._replace(robot=policy.env.robot._replace(reset_noise=reset_noise))
    pol = policy._replace(env=env)
    sw = float(env.robot.settle_time) + float(env.robot.ramp_time) + STARTUP_TIME
    start = sw + rng.uniform(*start_range, n_perturb)
    scale = rng.uniform(*scale_range, n_perturb)
    net, lanes = make_lanes(
        [pol] * n_perturb,
        perturb_start=start,
        perturb_end=start + max_duration,
        perturb_min=min_duration,
        perturb_scale=scale,
    )
    tr = simulate(model, net, lanes, float(start.max()) + max_duration + 2.0, seed, physics=policy.physics)
    mg = _mg(model)
    fixed, pairs, lost = [], [], 0
    for i in range(n_perturb):
        td = left_touchdowns(tr, i, mg)
        t_td = tr.t[i, td] if td.size else np.zeros(0)
        pre = td[(t_td >= sw + TRANSIENT) & (t_td < start[i])]
        fixed.extend(step_length(tr, i, pre).tolist())
        pert = np.nonzero(tr.perturbing[i])[0]
        post = td[td >= pert[-1]] if pert.size else td[:0]
        if post.size >= 2:
            dn, dn1 = step_length(tr, i, post[:2])
            pairs.append(
                (
                    float(scale[i]),
                    float(dn),
                    float(dn1),
                    float(tr.t[i, post[0]]),
                    float((pert[-1] - pert[0] + 1) * robot.LEARN_DT),
                )
            )
        else:
            lost += 1
    fixed = np.asarray(fixed[:N_FIXED])
    d_star = float(fixed.mean()) if fixed.size else float("nan")
    p = np.asarray(pairs).reshape(-1, 5)
    fit = return_map_eigenvalue(p[:, 1], p[:, 2], d_star)
    ft = fall_time(tr)
    return {
        "what": "stability",
        "label": policy.label,
        "d_star": d_star,
        "d_star_std": float(fixed.std()) if fixed.size else None,
        "n_fixed": int(fixed.size),
        "pairs": [dict(zip(("scale", "d_n", "d_n1", "t_n", "duration"), q)) for q in p.tolist()],
        "n_lost": lost,
        "n_fell": int(np.isfinite(ft).sum()),
        **fit,
        "scale_range": list(scale_range),
        "min_duration_s": min_duration,
        "max_duration_s": max_duration,
        "paper_eigenvalue": -0.0101,
    }


def evaluate_slopes(
    model,
    policy: Subject,
    *,
    slopes_deg=tuple(range(-8, 9)),
    seeds: int = 3,
    seed: int = 0,
    max_walk_time: float = 60.0,
    distance: float = WALK_DISTANCE,
    reset_noise: float = 0.05,
) -> dict:
    """Sec. 4.2: the floor inclinations on which the policy walks `distance` m (along the floor)
    within max_walk_time s after the switch without falling; `seeds` lanes per slope differing in
    their initial CPG state (reset_noise). > 0 uphill. The walkable range is the contiguous run of
    slopes around 0 where every seed walks."""
    pols, meta = [], []
    for s in slopes_deg:
        env = policy.env._replace(robot=policy.env.robot._replace(slope=float(np.deg2rad(s)), reset_noise=reset_noise))
        for j in range(seeds):
            pols.append(policy._replace(env=env))
            meta.append((s, j))
    net, lanes = make_lanes(pols)
    sw = _switch_times(lanes)

    def done(tr):
        ok, _ = walks_distance(tr, sw, distance)
        return bool(np.all(ok | tr.fell[:, -1]))

    tr = simulate(model, net, lanes, float(sw.max()) + max_walk_time, seed, stop=done, physics=policy.physics)
    ok, tt = walks_distance(tr, sw, distance)
    ft = fall_time(tr)
    rows = []
    for s in slopes_deg:
        idx = [i for i, (ss, _) in enumerate(meta) if ss == s]
        rows.append(
            {
                "slope_deg": s,
                "walked": int(ok[idx].sum()),
                "lanes": len(idx),
                "fell": int(np.isfinite(ft[idx]).sum()),
                "time_to_distance": [None if np.isinf(tt[i]) else float(tt[i]) for i in idx],
            }
        )
    full = {r["slope_deg"]: r["walked"] == r["lanes"] for r in rows}
    lo = hi = None
    if full.get(0):
        lo = hi = 0
        while full.get(lo - 1):
            lo -= 1
        while full.get(hi + 1):
            hi += 1
    return {
        "what": "slope",
        "label": policy.label,
        "rows": rows,
        "range_deg": [lo, hi],
        "distance_m": distance,
        "max_walk_time_s": max_walk_time,
        "paper_range_deg": [-4, 3],
    }


def evaluate_transfer(
    model_nominal_mj,
    experiments: dict[str, list[Subject]],
    p: proxy.ProxyParams | None = None,
    *,
    seed: int = 0,
    max_walk_time: float = 60.0,
    distance: float = WALK_DISTANCE,
) -> dict:
    """Sec. 4.2 / Tables 1-2, hardware columns, on the proxy: for each experiment (name -> its
    policies in trial order, e.g. the snapshots saved every 50 trials) the first policy that walks
    `distance` m on the hardware proxy without falling. Every policy of every experiment is one
    lane of one batch. model_nominal_mj: the nominal mujoco.MjModel (robot.load_model()[0])."""
    p = p if p is not None else proxy.proxy_params()
    pols, owner = [], []
    for name, ps in experiments.items():
        for j, pol in enumerate(ps):
            pols.append(pol._replace(env=proxy.proxy_env(pol.env, p)))
            owner.append((name, j))
    setup = proxy.apply_proxy(model_nominal_mj, pols[0].env, p)
    net, lanes = make_lanes(pols, obs_delay=setup.obs_delay, obs_noise=setup.obs_noise)
    sw = _switch_times(lanes)
    along = np.array([_radius(pol.env) is not None for pol in pols])  # turning: along the path

    def done(tr):
        ok, _ = walks_distance(tr, sw, distance, along)
        return bool(np.all(ok | tr.fell[:, -1]))

    tr = simulate(setup.model, net, lanes, float(sw.max()) + max_walk_time, seed, stop=done, physics=physics_of(pols))
    ok, tt = walks_distance(tr, sw, distance, along)
    ft = fall_time(tr)
    out = {}
    for name, ps in experiments.items():
        idx = [i for i, (n, _) in enumerate(owner) if n == name]
        first = next((j for j, i in enumerate(idx) if ok[i]), None)
        out[name] = {
            "policies": [
                {
                    "label": ps[j].label,
                    "trial": ps[j].meta.get("trial"),
                    "x": ps[j].meta.get("reference_k"),
                    "walked": bool(ok[i]),
                    "fell_at": None if np.isinf(ft[i]) else float(ft[i] - sw[i]),
                    "time_to_distance": None if np.isinf(tt[i]) else float(tt[i]),
                }
                for j, i in enumerate(idx)
            ],
            "first": first,
            "first_label": None if first is None else ps[first].label,
            "first_trial": None if first is None else ps[first].meta.get("trial"),
        }
    return {
        "what": "transfer",
        "experiments": out,
        "proxy": proxy.describe(p),
        "distance_m": distance,
        "max_walk_time_s": max_walk_time,
    }


def evaluate_turning(model, policies: list[Subject], *, seed: int = 0, duration_after_switch: float = 20.0) -> dict:
    """Fig. 14: centre-of-mass paths of policies whose env sets R_desired (see `with_radius`), the
    fitted circle of each path from TRANSIENT after the switch, and the turn direction (right =
    centre on the right of the heading)."""
    net, lanes = make_lanes(policies)
    sw = _switch_times(lanes)
    tr = simulate(model, net, lanes, float(sw.max()) + duration_after_switch, seed, physics=physics_of(policies))
    ft = fall_time(tr)
    rows = []
    for i, pol in enumerate(policies):
        i0 = _index_at(tr, sw[i] + TRANSIENT)[i]
        end = tr.t.shape[1] if np.isinf(ft[i]) else int(np.argmax(tr.fell[i]))
        path = tr.com[i, :, :2]
        row = {
            "label": pol.label,
            "R_desired": pol.meta.get("R_desired"),
            "fell_at": None if np.isinf(ft[i]) else float(ft[i]),
            "path": path[::4].tolist(),
            "switch_index": int(_index_at(tr, sw[i])[i] // 4),
        }
        if end - i0 >= 20:
            fit = fit_circle(path[i0:end])
            c = np.asarray(fit["centre"])
            h = np.array([np.cos(tr.yaw[i, i0]), np.sin(tr.yaw[i, i0])])
            rel = c - path[i0]
            row.update(
                fit,
                turn="right" if h[0] * rel[1] - h[1] * rel[0] < 0 else "left",
                heading_change_deg=float(np.degrees(np.unwrap(tr.yaw[i, i0:end])[-1] - tr.yaw[i, i0])),
                fit_from_s=float(tr.t[i, i0]),
                fit_to_s=float(tr.t[i, end - 1]),
            )
        rows.append(row)
    return {
        "what": "turning-paths",
        "rows": rows,
        "transient_s": TRANSIENT,
        "paper": "Fig. 14: paths follow the circles R = 0.3, 0.5, 1.0 m 'nicely' (no numbers printed)",
    }
