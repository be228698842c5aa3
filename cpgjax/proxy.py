"""The "hardware-proxy" model: the nominal simulation plus the effects the paper says its simulator
left out or could not match (sec. 4.1-4.2), each a documented parameter.

The paper transferred the policies learned in simulation to QRIO walking "on the carpet floor for
3 m" (sec. 4.2) and explains the failures by an effect its simulator lacked: "the leg movement
exceeded the current limit of the actuator of the robot, which was not modeled in the dynamics
simulator". Its simulator did model PD servos with gear-head friction, a tuned sensor filter and
CAD masses; what remains between any such model and a robot is a weaker actuator at speed, sensor
noise and delay, mass and friction errors, and a floor that is not the rigid plane of the model.
`ProxyParams` collects those, with values chosen as plausible *errors* of a small humanoid's model
(none of them is measured: the paper gives no hardware numbers beyond its own simulator), and
`apply_proxy` turns them into the three things the evaluation needs:

- a modified MuJoCo model (mass, joint friction, contact friction, contact softness), compiled to
  an mjx.Model with the same shapes as the nominal one (so the same compiled rollout serves both);
- modified `EnvParams` (torque limit, gyro filter), applied per lane by cpgjax/robot.py;
- the policy-input corruption (delay, noise), applied by the evaluation controller
  (`cpgjax.evaluate`) and, for learning on the proxy (a sweep's `[proxy]` section), by the trial
  loop (`cpgjax.trial.SensorParams`), because the robot environment's observation is the filtered
  gyro and its sensor model has no delay or noise.

The reflex of eq 14 keeps using the *model's* total weight mg (cpgjax/robot.py computes it from the
model it is given); on the proxy that is the proxy's mass, a difference of 1.6 % of mg with the
defaults, smaller than the f_z noise a real foot sensor has (see report).
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import mujoco
import numpy as np

from cpgjax import checks

# Body names of mjcf/qrio_like.xml the proxy changes (checked in proxy_mj_model).
TRUNK_BODY = "trunk"
PELVIS_BODY = "pelvis"


class ProxyParams(NamedTuple):
    """Hardware-proxy parameters (units; nominal model value; reason).

    torque_limit:     N m, servo torque ("current") limit. Nominal 6.0. Sec. 4.2 names the actuator
                      current limit as what the simulator did not model; a current limit caps the
                      torque, and at speed the back-EMF lowers what the driver can deliver, so the
                      proxy caps at 4.8 N m (80 %): the nominal walk reaches 6 N m at the knee
                      (reports/robot.md), so this bites exactly where fast leg movements need torque.
    gyro_cutoff:      Hz, the gyro's first-order low-pass. Nominal 15 Hz. The hardware filter's
                      coefficients are unknown (sec. 4.1: "carefully tuned"); 10 Hz is a 60 %
                      longer lag (16 ms vs 11 ms time constant), a plausible tuning error.
    gyro_delay:       learning steps (16 ms each) of transport delay of the policy's input (roll,
                      pitch rate) beyond the filter. Nominal 0. One 16 ms cycle: on a robot the
                      sensor is read, sent and processed before the next control cycle uses it.
    gyro_noise:       rad/s, standard deviation of white noise added to each rate the policy and the
                      start-up controller read, per 16 ms step. Nominal 0. 0.03 rad/s (1.7 deg/s) is
                      a MEMS rate gyro's noise over a 10-15 Hz bandwidth; it is about 5 % of the
                      walking roll-rate amplitude (0.6 rad/s).
    trunk_mass_scale: factor on the trunk body's mass and inertia. Nominal 1. CAD masses miss cables,
                      connectors and battery variation; +5 % of the trunk = +0.12 kg (+1.7 % total).
    pelvis_com_x:     m, shift of the pelvis body's centre of mass along x (forward). Nominal 0.
                      A 10 mm CAD-vs-real offset of the 0.9 kg pelvis (battery, boards, cables)
                      moves the whole robot's centre of mass 1.3 mm forward of the standing
                      support point. The pelvis is used rather than the trunk because its inertial
                      frame is already offset from its body frame in the model: shifting it keeps
                      every static field of the mjx.Model (body_sameframe), so the proxy runs in
                      the nominal model's compiled program (tests/test_proxy.py checks).
    joint_friction_scale: factor on every joint's Coulomb frictionloss and viscous damping
                      (gear-head friction). Nominal 1 (0.05 N m, 0.05 N m s/rad). Gear-head
                      friction varies between units and with temperature; x 1.5.
    friction:         sliding friction coefficient of the sole spheres on the floor. Nominal 1.0.
                      Carpet under a hard plastic sole: 0.6 (MuJoCo takes the larger of the two
                      geoms' coefficients, so both are set).
    solref_timeconst: s, contact stiffness as MuJoCo's solref time constant (larger = softer;
                      stiffness ~ 1 / timeconst^2). Nominal 0.02 (MuJoCo default). Carpet pile
                      compresses under the foot: 0.1 s sinks the standing robot 2.2 mm deeper
                      than the nominal floor (tests/test_proxy.py measures it), the compression
                      of a short-pile carpet under 7 kg on two 12 x 7 cm soles.
    solref_dampratio: contact damping ratio (solref[1]). Nominal 1.0 (critical). Carpet is
                      dissipative (the pile does not spring back): 1.5.
    solimp_dmin:      solimp[0], the impedance at zero penetration (lower = softer at first touch).
                      Nominal 0.9 (MuJoCo default); 0.8 makes the first millimetre of the pile
                      softer than the rest (solimp[1] stays 0.95).
    """

    torque_limit: float = 4.8
    gyro_cutoff: float = 10.0
    gyro_delay: int = 1
    gyro_noise: float = 0.03
    trunk_mass_scale: float = 1.05
    pelvis_com_x: float = 0.01
    joint_friction_scale: float = 1.5
    friction: float = 0.6
    solref_timeconst: float = 0.1
    solref_dampratio: float = 1.5
    solimp_dmin: float = 0.8


# The nominal model's values of the same quantities (what `nominal_proxy()` returns): applying it
# changes nothing (tests/test_proxy.py checks).
NOMINAL = dict(
    torque_limit=6.0,
    gyro_cutoff=15.0,
    gyro_delay=0,
    gyro_noise=0.0,
    trunk_mass_scale=1.0,
    pelvis_com_x=0.0,
    joint_friction_scale=1.0,
    friction=1.0,
    solref_timeconst=0.02,
    solref_dampratio=1.0,
    solimp_dmin=0.9,
)

MAX_DELAY = 7  # learning steps; the evaluation controller keeps a buffer of MAX_DELAY + 1 inputs

_RANGES = {
    "torque_limit": (0.1, 100.0),
    "gyro_cutoff": (0.1, 125.0),  # below the 4 ms physics step's Nyquist frequency
    "gyro_delay": (0, MAX_DELAY),
    "gyro_noise": (0.0, 5.0),
    "trunk_mass_scale": (0.5, 2.0),
    "pelvis_com_x": (-0.05, 0.05),
    "joint_friction_scale": (0.0, 10.0),
    "friction": (0.05, 3.0),
    "solref_timeconst": (0.008, 0.5),  # MuJoCo needs >= 2 physics steps (4 ms)
    "solref_dampratio": (0.1, 10.0),
    "solimp_dmin": (0.0, 0.95),  # below solimp[1] = 0.95 of the model
}


def proxy_params(**kw) -> ProxyParams:
    """ProxyParams with defaults replaced by `kw`, each validated in its range (ValueError)."""
    f = checks.with_defaults(ProxyParams, kw)
    out = {}
    for k, v in f.items():
        if k == "gyro_delay":
            checks.require(
                isinstance(v, (int, np.integer)) and not isinstance(v, bool) and _RANGES[k][0] <= v <= _RANGES[k][1],
                f"gyro_delay must be an integer in [0, {MAX_DELAY}] (learning steps), got {v!r}",
            )
            out[k] = int(v)
        else:
            out[k] = float(checks.in_range(k, v, *_RANGES[k]))
    return ProxyParams(**out)


def nominal_proxy() -> ProxyParams:
    """The ProxyParams that reproduce the nominal model exactly."""
    return proxy_params(**NOMINAL)


class ProxySetup(NamedTuple):
    """What `apply_proxy` gives: mj_model (mujoco.MjModel), model (mjx.Model, same shapes as the
    nominal), env (robot.EnvParams with the proxy's torque limit and gyro cutoff), obs_delay (int,
    learning steps) and obs_noise (rad/s) for the evaluation controller, params (the ProxyParams)."""

    mj_model: mujoco.MjModel
    model: object
    env: object
    obs_delay: int
    obs_noise: float
    params: ProxyParams


def proxy_mj_model(m: mujoco.MjModel, p: ProxyParams) -> mujoco.MjModel:
    """A copy of `m` with the proxy's mass, joint-friction and contact changes (derived constants
    such as subtree masses recomputed with mj_setConst)."""
    m = copy.copy(m)  # MjModel's copy is a deep copy of its arrays
    tb = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TRUNK_BODY)
    pb = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, PELVIS_BODY)
    if tb < 0 or pb < 0:
        raise ValueError(f"model lacks body {TRUNK_BODY!r} or {PELVIS_BODY!r}")
    m.body_mass[tb] *= p.trunk_mass_scale
    m.body_inertia[tb] *= p.trunk_mass_scale
    m.body_ipos[pb, 0] += p.pelvis_com_x
    m.dof_frictionloss[6:] *= p.joint_friction_scale  # leg joints (dofs 0-5 are the free joint)
    m.dof_damping[6:] *= p.joint_friction_scale
    colliding = np.nonzero((m.geom_contype | m.geom_conaffinity) > 0)[0]
    m.geom_friction[colliding, 0] = p.friction
    m.geom_solref[colliding] = (p.solref_timeconst, p.solref_dampratio)
    m.geom_solimp[colliding, 0] = p.solimp_dmin
    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)
    return m


def proxy_env(env, p: ProxyParams):
    """robot.EnvParams `env` with the proxy's torque limit and gyro cutoff (RobotParams fields)."""
    return env._replace(robot=env.robot._replace(torque_limit=p.torque_limit, gyro_cutoff=p.gyro_cutoff))


def apply_proxy(m: mujoco.MjModel, env, p: ProxyParams) -> ProxySetup:
    """The proxy of nominal model `m` (mujoco.MjModel from cpgjax.robot.load_model) and nominal
    per-lane `env` (robot.EnvParams, one lane): see ProxySetup."""
    from mujoco import mjx

    mp = proxy_mj_model(m, p)
    return ProxySetup(mp, mjx.put_model(mp), proxy_env(env, p), int(p.gyro_delay), float(p.gyro_noise), p)


def describe(p: ProxyParams) -> list[tuple[str, float, float]]:
    """[(name, nominal value, proxy value)] for a report table."""
    return [(k, float(NOMINAL[k]), float(getattr(p, k))) for k in ProxyParams._fields]
