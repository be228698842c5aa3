"""Robustness of deployed policies in native MuJoCo: the robot and its gyro perturbed, walks measured.

A *perturbation* (`Perturbation`, built and validated by `perturbation`) changes one lane's robot or
sensor from the policy file's own; each field is named with its unit (`PERTURBATIONS` documents its
nominal value, its accepted range and the levels `cpgjax evaluate --what robustness` sweeps by
default):

- slope_deg (deg): floor inclination, > 0 uphill in +x: the policy's robot.RobotParams.slope, so
  gravity is rotated about y (cpgjax.native.params.build_model) and the kernel's roll, pitch and
  fall tests use the floor frame, as in learning on a slope;
- friction (coefficient): sliding friction of the floor and of the sole spheres, the only
  colliding geoms (MuJoCo takes the larger coefficient of the two geoms in contact, so both are set);
- trunk_mass_kg (kg): mass added to the trunk body (2.40 kg in mjcf/qrio_like.xml), its inertia
  scaled in proportion (the same body denser, centre of mass unchanged). The reflex's mg of eq 14
  stays the policy's own: the controller is not told of the load;
- torque_limit (N m): every servo's torque (current) limit, the policy's robot.RobotParams.torque_limit;
- gyro_delay (learning steps of 16 ms) and gyro_noise (rad/s, standard deviation per step and
  rate): the input that both the policy and the start-up controller read, x_k = obs_{k - delay} +
  noise n_k, n_k ~ N(0, I_2): the learning engine's sensor model (kernel.policy_input,
  kernel.push_input, kernel.set_input_noise; trial.SensorParams), applied by `PerturbedEnv`.

The model changes are made to a copy of the policy's model (`perturb_model`); every equation of the
controller is the native kernel's (cpgjax/native/kernel.py), stepped by
cpgjax.numpy_controller.run_policy's deployment protocol on `PerturbedEnv`.

A *walk* (`walk`) is one deterministic deployment: the start-up controller from the standing
start until the switch (settle + ramp + a start-up time in the file's [switch_min, switch_max]),
then `walk_time` s (20 s, a learning trial's length) of one of `CONTROLLERS`:

- "learned": the policy's mean, a5 = a5_max g(mu(x)) (eqs 15, 32), no exploration noise, no learning;
- "start-up": the hand-designed start-up controller goes on (cpgjax/startup.py), a5 = a5_max g(k5 x_roll / a5_max);
- "mu=0": the policy with w_mu = 0: a5 = 0, no feedback from the learner (the reflexes of eq 14 act).

Measured over the walk after the switch (`WalkResult`, `walk_metrics`): fall (or non-finite physics), time
walked, distance along the floor's x axis, speed = distance / time walked, lateral drift (pelvis y)
and heading change (pelvis yaw), each as the mean over the last gait cycle (`GAIT_CYCLE`) of the walk
minus the mean over the cycle before the switch, so that the sway within a step cancels. Drift
and heading are given for walks that did not fall.

`evaluate_robustness` runs every controller of every policy under every level of every
perturbation swept, one perturbation at a time (the others nominal), for `conditions` start
conditions per cell: condition i starts the controller after the start-up time
switch_min + (switch_max - switch_min) (i + 1/2) / conditions and draws its gyro noise (and CPG
reset noise, where the file has any) from its own generator, PCG64 of SeedSequence([seed, i]). The
result is JSON data; analysis/evaluations.py tabulates and plots it. Never imports JAX.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from cpgjax.numpy_controller import EnvState, NativeEnv, RolloutResult, run_policy
from cpgjax.policy import Policy
from cpgjax.proxy import TRUNK_BODY
import cpgjax.native.kernel as kn

CONTROLLERS = ("learned", "start-up", "mu=0")
GAIT_CYCLE = 0.8  # s, about one gait cycle (0.81 s, reports/robot.md): drift and heading average over it


class Spec(NamedTuple):
    """One perturbation: unit, nominal value (the nominal model's), accepted [lo, hi], default levels, meaning."""

    unit: str
    nominal: float
    lo: float
    hi: float
    levels: tuple
    doc: str


PERTURBATIONS = {
    "slope_deg": Spec(
        "deg",
        0.0,
        -17.0,
        17.0,
        (-6.0, -4.0, -3.0, -2.0, 0.0, 2.0, 3.0, 4.0, 6.0),
        "floor inclination, > 0 uphill (robot.RobotParams.slope; its range is +-0.3 rad)",
    ),
    "friction": Spec(
        "coefficient",
        1.0,
        0.05,
        3.0,
        (1.0, 0.6, 0.4, 0.3, 0.2, 0.15, 0.1),
        "sliding friction of the floor and the sole spheres",
    ),
    "trunk_mass_kg": Spec(
        "kg",
        0.0,
        -1.2,
        7.2,
        (-1.0, 0.0, 0.5, 1.0, 2.0, 3.0),
        "mass added to the 2.40 kg trunk, inertia scaled with it; eq 14's mg unchanged",
    ),
    "torque_limit": Spec(
        "N m",
        6.0,
        0.1,
        100.0,
        (6.0, 5.5, 5.0, 4.5, 4.0, 3.5, 3.0),
        "every servo's torque limit (robot.RobotParams.torque_limit)",
    ),
    "gyro_delay": Spec(
        "learning steps (16 ms)",
        0,
        0,
        kn.MAX_DELAY,
        (0, 1, 2, 3, 4, 6),
        "delay of the gyro rates the policy and the start-up controller read",
    ),
    "gyro_noise": Spec(
        "rad/s",
        0.0,
        0.0,
        5.0,
        (0.0, 0.05, 0.1, 0.2, 0.4, 0.8),
        "std of white noise added to each gyro rate read, per 16 ms step",
    ),
}


class Perturbation(NamedTuple):
    """The perturbed quantities (units and meaning: `PERTURBATIONS`); the defaults are nominal."""

    slope_deg: float = 0.0
    friction: float = 1.0
    trunk_mass_kg: float = 0.0
    torque_limit: float = 6.0
    gyro_delay: int = 0
    gyro_noise: float = 0.0


def check_level(name: str, value) -> float | int:
    """`value` of perturbation `name` checked against `PERTURBATIONS` (gyro_delay: an integer);
    ValueError naming the perturbation, its unit and range otherwise."""
    if name not in PERTURBATIONS:
        raise ValueError(f"unknown perturbation {name!r}; known: {', '.join(PERTURBATIONS)}")
    s = PERTURBATIONS[name]
    if name == "gyro_delay":
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) and s.lo <= value <= s.hi
        if not ok:
            raise ValueError(f"gyro_delay must be an integer number of learning steps in [0, {s.hi}], got {value!r}")
        return int(value)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not s.lo <= value <= s.hi:
        raise ValueError(f"{name} must be a number in [{s.lo:g}, {s.hi:g}] ({s.unit}), got {value!r}")
    return float(value)


def perturbation(**levels) -> Perturbation:
    """A validated Perturbation: the fields given replace the nominal values (`check_level`)."""
    return Perturbation(**{k: check_level(k, v) for k, v in levels.items()})


def check_sweep(levels: Mapping[str, Sequence]) -> dict[str, tuple]:
    """{perturbation: levels} validated (known names, at least one level each, each level in range)."""
    if not levels:
        raise ValueError("no perturbation to sweep")
    out = {}
    for name, vals in levels.items():
        vals = tuple(vals)
        if not vals:
            raise ValueError(f"perturbation {name!r} has no levels")
        out[name] = tuple(check_level(name, v) for v in vals)
    return out


# ----------------------------------------------------------------------------------------------
# the perturbed robot, policy and sensor
# ----------------------------------------------------------------------------------------------


def perturb_model(m: mujoco.MjModel, p: Perturbation) -> mujoco.MjModel:
    """A copy of `m` with p's friction on every colliding geom (floor and sole spheres) and
    p.trunk_mass_kg added to the trunk body (its inertia scaled by the same factor); derived
    constants (subtree masses, ...) recomputed with mj_setConst. Slope and torque limit are the
    policy's parameters (`perturbed_policy`), the gyro the environment's (`PerturbedEnv`)."""
    m = copy.copy(m)  # MjModel's copy is a deep copy of its arrays
    tb = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TRUNK_BODY)
    if tb < 0:
        raise ValueError(f"model lacks body {TRUNK_BODY!r}")
    colliding = np.nonzero((m.geom_contype | m.geom_conaffinity) > 0)[0]
    m.geom_friction[colliding, 0] = p.friction
    scale = (m.body_mass[tb] + p.trunk_mass_kg) / m.body_mass[tb]
    m.body_mass[tb] *= scale
    m.body_inertia[tb] *= scale
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def perturbed_policy(policy: Policy, p: Perturbation, controller: str = "learned") -> Policy:
    """`policy` with the floor slope and torque limit of p in its robot parameters and, for
    controller "mu=0", w_mu = 0 (the same file otherwise; validated as any policy file)."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    meta = json.loads(json.dumps(policy.metadata))
    meta["params"]["env"]["fields"]["robot"]["fields"].update(
        slope=math.radians(p.slope_deg), torque_limit=p.torque_limit
    )
    arrays = dict(policy.arrays)
    if controller == "mu=0":
        arrays["w_mu"] = np.zeros_like(arrays["w_mu"])
    return Policy(policy.path, arrays, meta, policy.model_xml)


class PerturbedEnv(NativeEnv):
    """NativeEnv of `perturbed_policy(policy, p)` on `perturb_model`'s model whose observation is
    the perturbed gyro input x_k (module docstring): EnvState.obs is x_k, what run_policy hands to
    the policy and the start-up controller. rng: the generator of the gyro noise (two normals per
    step and at reset, drawn whatever the noise level) and of the CPG reset noise where the file
    has any."""

    def __init__(self, policy: Policy, p: Perturbation, rng: np.random.Generator, controller: str = "learned"):
        super().__init__(perturbed_policy(policy, p, controller), model_edit=lambda m: perturb_model(m, p))
        self.cst[kn.C_OBS_DELAY], self.cst[kn.C_OBS_NOISE] = p.gyro_delay, p.gyro_noise
        self.rng = rng

    def _sensed(self, state: EnvState) -> EnvState:
        o0, o1 = (kn.finite_or_zero(float(v)) for v in state.obs)
        return state._replace(obs=np.array(kn.policy_input(self.cst, self.st, o0, o1)))

    def reset(self, rng: np.random.Generator | None = None) -> EnvState:
        self.st[kn.S_XN :] = 0.0  # no noise yet, obs_j = 0 before the first step (a learning trial's start)
        state = super().reset(self.rng if rng is None else rng)
        kn.set_input_noise(self.cst, self.st, *self.rng.standard_normal(2))
        return self._sensed(state)

    def step(self, a5: float) -> EnvState:
        o0, o1 = (kn.finite_or_zero(float(v)) for v in self.st[kn.S_FILT : kn.S_FILT + 2])  # obs_k
        state = super().step(a5)
        kn.push_input(self.cst, self.st, o0, o1)
        kn.set_input_noise(self.cst, self.st, *self.rng.standard_normal(2))
        return self._sensed(state)


# ----------------------------------------------------------------------------------------------
# walks
# ----------------------------------------------------------------------------------------------


class WalkResult(NamedTuple):
    """One walk after the switch (m, s, m/s, deg; module docstring). fell_in_startup: it fell
    before the switch (walk_time 0). lateral_drift, heading_change_deg: None where it fell.
    distance and speed: None where the physics went non-finite."""

    fell: bool
    fell_in_startup: bool
    nan: bool
    walk_time: float
    distance: float | None
    speed: float | None
    lateral_drift: float | None
    heading_change_deg: float | None


def yaw_of(quat: np.ndarray) -> np.ndarray:
    """(n,) heading (rad) of the pelvis x axis in the floor plane for quaternions (n, 4) (w, x, y,
    z): atan2(R[1, 0], R[0, 0]), as cpgjax.evaluate's trace."""
    w, x, y, z = quat.T
    return np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


def walk_metrics(r: RolloutResult, switch_step: int, dt: float) -> WalkResult:
    """The measures of one `run_policy(..., record=True)` rollout whose switch (or, for the start-up
    controller, the start of the measured window) is learning step `switch_step` (>= one gait cycle),
    at dt s per step."""
    pos, yaw = r.trace["pos"], np.unwrap(yaw_of(r.trace["quat"]))
    n_walk = len(pos) - switch_step
    fell = bool(r.fell or r.nan)
    if n_walk <= 0:
        return WalkResult(True, True, bool(r.nan), 0.0, 0.0, 0.0, None, None)
    distance = float(pos[-1, 0] - pos[switch_step - 1, 0])
    finite = bool(np.isfinite(pos).all()) and not r.nan
    cyc = max(1, int(round(GAIT_CYCLE / dt)))
    before, end = slice(switch_step - cyc, switch_step), slice(max(switch_step, len(pos) - cyc), len(pos))
    ok = finite and not fell
    return WalkResult(
        fell=fell,
        fell_in_startup=False,
        nan=bool(r.nan),
        walk_time=n_walk * dt,
        distance=distance if finite else None,
        speed=distance / (n_walk * dt) if finite else None,
        lateral_drift=float(pos[end, 1].mean() - pos[before, 1].mean()) if ok else None,
        heading_change_deg=float(np.degrees(yaw[end].mean() - yaw[before].mean())) if ok else None,
    )


def startup_times(policy: Policy, conditions: int) -> list[float]:
    """Start-up walking times (s) of the `conditions` start conditions, evenly inside the file's
    [switch_min, switch_max]: switch_min + (switch_max - switch_min) (i + 1/2) / conditions."""
    if conditions < 1:
        raise ValueError(f"conditions must be >= 1, got {conditions}")
    lo, hi = float(policy.params.trial.switch_min), float(policy.params.trial.switch_max)
    return [lo + (hi - lo) * (i + 0.5) / conditions for i in range(conditions)]


def walk(
    policy: Policy,
    controller: str,
    p: Perturbation,
    startup_time: float,
    rng: np.random.Generator,
    walk_time: float = 20.0,
) -> WalkResult:
    """One walk of `controller` (CONTROLLERS) of `policy` under perturbation p: start-up walking
    for `startup_time` s after the settle and ramp, then walk_time s measured (module docstring)."""
    if not (math.isfinite(walk_time) and walk_time > 0):
        raise ValueError(f"walk_time must be a finite number of seconds > 0, got {walk_time!r}")
    env = PerturbedEnv(policy, p, rng, controller)
    rp = env.policy.params.env.robot
    dt = env.learn_dt
    switch = int(round((startup_time + float(rp.settle_time) + float(rp.ramp_time)) / dt))
    if controller == "start-up":  # the policy never takes over: the measured window is the same steps
        r = run_policy(env.policy, walk_time=0.0, switch_step=switch + int(round(walk_time / dt)), record=True, env=env)
    else:
        r = run_policy(env.policy, walk_time=walk_time, switch_step=switch, record=True, env=env)
    return walk_metrics(r, switch, dt)


# ----------------------------------------------------------------------------------------------
# the evaluation
# ----------------------------------------------------------------------------------------------


def _env_key(policy: Policy) -> str:
    """What the baselines' walks depend on: the robot, the controller's constants and parameters,
    the start-up times (not the weights, the reward, the learner or the stop rules)."""
    m, c, t = policy.metadata, policy.metadata["params"], policy.params.trial
    walk = [float(t.switch_min), float(t.switch_max)]
    return json.dumps([m["model"], m["controller"], c["env"], c["startup"], walk], sort_keys=True)


def controllers(policies: Sequence[Policy]) -> list[dict]:
    """Every policy's "learned" controller, then "start-up" and "mu=0" once per distinct robot and
    protocol (`_env_key`). Each: label, kind, group (the table's row: "k_S = K" for a learned
    policy, the gain for a hand-set reference one), policy index and what the file says of its
    origin (k_S, experiment, lane, trial, source file)."""
    out, baselines = [], {}
    for i, pol in enumerate(policies):
        src = pol.metadata.get("source", {})
        k_S = float(pol.params.reward.k_S)
        ref = src.get("reference_k")  # a hand-set reference policy (sweeps/policies/make_reference.py)
        out.append(
            dict(
                label=pol.path.name,
                kind="learned",
                group=f"k_S = {k_S:g}" if ref is None else f"reference mu = {ref:g} x roll rate",
                policy=i,
                k_S=k_S,
                experiment=src.get("experiment"),
                lane=src.get("lane"),
                trial=src.get("trial"),
                source=str(pol.path),
            )
        )
        baselines.setdefault(_env_key(pol), i)
    for n, i in enumerate(baselines.values()):
        tag = "" if len(baselines) == 1 else f" ({policies[i].path.name})"
        for kind, group in (("start-up", "start-up controller"), ("mu=0", "mu = 0")):
            out.append(dict(label=group + tag, kind=kind, group=group + tag, policy=i, source=str(policies[i].path)))
    return out


def _rng(seed: int, condition: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(condition)])))


def evaluate_robustness(
    policies: Sequence[Policy],
    levels: Mapping[str, Sequence] | None = None,
    conditions: int = 3,
    walk_time: float = 20.0,
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Walks of every controller (`controllers`) under every level of every perturbation of
    `levels` ({name: levels}; default every perturbation at its default levels), the others
    nominal, `conditions` walks per cell (module docstring). A perturbation set met twice (the
    nominal level of several perturbations) is walked once. Returns JSON data: what, the settings,
    perturbations (unit, nominal, range, meaning, levels), controllers, and cells (controller
    index, perturbation, level, walks: WalkResult dicts in condition order). log: called with a
    line per controller done."""
    if not policies:
        raise ValueError("robustness needs at least one policy file")
    sweep = check_sweep(levels if levels is not None else {k: s.levels for k, s in PERTURBATIONS.items()})
    ctrls = controllers(policies)
    t0 = time.time()
    cells = []
    for ci, c in enumerate(ctrls):
        pol = policies[c["policy"]]
        starts = c["startup_times_s"] = startup_times(pol, conditions)
        done: dict[Perturbation, list] = {}
        for name, vals in sweep.items():
            for v in vals:
                p = perturbation(**{name: v})
                if p not in done:
                    done[p] = [
                        walk(pol, c["kind"], p, t, _rng(seed, i), walk_time)._asdict() for i, t in enumerate(starts)
                    ]
                cells.append(dict(controller=ci, perturbation=name, level=v, walks=done[p]))
        if log is not None:
            log(f"robustness: {c['label']} ({c['kind']}) done, {ci + 1}/{len(ctrls)}, {time.time() - t0:.0f} s")
    return dict(
        what="robustness",
        engine="native MuJoCo (float64), NumPy controller (cpgjax.numpy_controller)",
        walk_time_s=float(walk_time),
        conditions=int(conditions),
        seed=int(seed),
        gait_cycle_s=GAIT_CYCLE,
        perturbations={
            k: dict(unit=s.unit, nominal=s.nominal, range=[s.lo, s.hi], doc=s.doc, levels=list(sweep[k]))
            for k, s in PERTURBATIONS.items()
            if k in sweep
        },
        controllers=ctrls,
        cells=cells,
    )
