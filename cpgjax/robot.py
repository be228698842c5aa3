"""The QRIO-like humanoid in MJX as a pure environment: `reset` and `step` over an `EnvState`.

One `step` is one 16 ms learning interval (`LEARN_DT`) made of `Physics.n_substeps` physics steps
of `Physics.physics_dt` (nominal `PHYSICS_DT` = 4 ms, 4 per learning step). In every physics step
(paper Fig. 2, sec. 2, 4.1):

  sensors -> a1 = eq 14 reflexes -> CPG (eqs 1-3, 13; Euler at CPG_DT = 1 ms) -> mapper (eqs 4-12)
  -> analytic IK (foot parallel to the pelvis, yawed by p_yaw) -> PD position targets -> mjx.step

with the learner's a5 held over the 16 ms. After the substeps the learner's observation (the
low-pass filtered pelvis gyro), the reward inputs (pelvis height, forward velocity) and the fall and
NaN flags are computed.

Timestep (`Physics`, a static argument of `load_model` and `step`; a sweep's `[sweep]
physics_dt`): the paper does not give its simulator's step. The nominal 4 ms is ours, chosen by
measurement (reports/robot.md); 8 ms (2 physics steps per learning step) is the measured faster
option (reports/performance.md: 1.77x on an H100, gait within ~1 %). The CPG keeps its own Euler
step (`cpg_dt`, 1 ms) whatever the physics step. The model's `opt.timestep` must be the
`Physics`'s (`load_model` builds it so); `step` takes its step count and intervals from the
`Physics`; `reset` needs none. The module constants PHYSICS_DT, N_SUBSTEPS, CPG_DT, CPG_SUBSTEPS
are the nominal values (`NOMINAL`).

Implementation (`Physics.impl`; a sweep's `[sweep] physics_impl`): MJX's JAX implementation
("jax", the default) or MuJoCo Warp through MJX ("warp", needs the warp-lang package; faster on a
GPU, benchmarks/warp_speed.py). The same functions serve both; what differs is Warp's data layout:
- contacts are one pool shared by every lane of a vmap (`_impl.contact__*`, no lane axis;
  vmap over lanes steps them as one Warp launch of nworld = L lanes) of `naconmax` contacts, sized
  N_CONTACTS per lane: the Data must know the batch size, so Warp lanes start from
  `lane_data(mj_model, physics, n_lanes)` (built on the host from the MjModel: Warp cannot allocate
  inside jit), and `reset(..., like=)` reuses a Data's buffers instead of allocating. A batch of L
  lanes needs n_lanes >= L (`check_lanes`); contacts past the pool would be dropped silently.
- the foot forces come from each lane's constraint rows (`_impl.efc__*`) and the pool's geoms.
- merging lanes' states (`select`) leaves the shared pool to one side: it is scratch, rebuilt by
  the collision pass of every physics step.

Solver loop (`Physics.solver_loop`, JAX implementation only): "while" steps with mjx.step, whose
constraint solver iterates in a data-dependent while loop; "fixed" steps with cpgjax.mjx_step,
the same arithmetic in a loop of opt.iterations guarded trips, which on a GPU spares the host
round trip the while loop makes before each iteration (bit-identical on the CPU,
tests/test_mjx_step.py; its speed: reports/performance.md "Other levers").

Everything is a pure function of (model, params, state[, a5]); `model` (an mjx.Model) is always an
argument, so one compiled program serves lanes that differ in any `EnvParams` value (vmap over
params and state with in_axes=(None, 0, 0, 0)). Per-lane physics parameters (slope, PD gains,
torque limit) are applied by replacing the corresponding model arrays inside the step, so the
vmapped model is batched only in those few arrays.

Sensor model (paper sec. 4.1 "a sensor model with a digital filter"; the coefficients are not
given):
- gyro: the pelvis angular velocity in the pelvis frame (free joint qvel[3:6]), through a
  first-order digital low-pass (`gyro_cutoff`, Hz) updated every physics step. obs = (roll rate,
  pitch rate) of the filtered gyro, rad/s.
- theta_roll: pelvis roll with respect to the true vertical (gravity), atan2(R21, R22) of the
  pelvis rotation in the gravity-aligned frame; positive leaning right (README conventions).
- f_z: per-foot normal ground reaction, the sum of the normal forces of the foot's four contact
  spheres, read from the constraint forces (pyramidal cone decoded), N. On a slope it is the force
  normal to the floor.
- h1: pelvis origin height above the floor (along the floor normal), m.
- v_x: forward pelvis velocity over the floor (floor x axis), averaged over the 16 ms step, m/s.
- v_x_stance: for the turning walk (sec. 4.5): minus the velocity of the stance foot (the one with
  the larger f_z at the end of the step) relative to the pelvis along pelvis x, averaged over the
  step, m/s (positive when the body moves forward over its stance foot).
"""

from __future__ import annotations

import contextlib
import io
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# Without warp-lang, mujoco.mjx prints "Failed to import warp: ..." on stdout when it is imported.
# That is news only where Warp is asked for: `warp_missing` says it then, with what to install.
with contextlib.redirect_stdout(io.StringIO()) as _mjx_import_output:
    from mujoco import mjx
    from mujoco.mjx.warp import types as _mjxw_types  # importable without warp
from mujoco.mjx._src import collision_driver as _mjx_collision
from mujoco.mjx._src import support as _mjx_support
from mujoco.mjx._src.types import tree_path_to_attr_str as _mjx_field_name

from cpgjax import checks, kinematics, mjx_step
from cpgjax import feedback as fb
from cpgjax import mapper as mp
from cpgjax import oscillator as osc
from cpgjax.paths import data_path

_MJX_WARP_IMPORT = _mjx_import_output.getvalue().splitlines()  # what mujoco.mjx printed

LEARN_DT = 0.016  # s, the learning interval of the paper (sec. 4.1)
PHYSICS_DT = 0.004  # s, physics step; must equal the XML's timestep (chosen by measurement, reports/robot.md)
N_SUBSTEPS = 4  # physics steps per learning step, LEARN_DT / PHYSICS_DT
CPG_DT = 0.001  # s, Euler step of the CPG (within 0.1 % of 0.1 ms: docs/design-notes.md, 'Matsuoka oscillator')
CPG_SUBSTEPS = 4  # CPG steps per physics step, PHYSICS_DT / CPG_DT


IMPLS = ("jax", "warp")  # MJX implementations (module docstring, "Implementation")
# How the JAX implementation runs the constraint solver's iterations: "fixed", opt.iterations
# guarded trips (cpgjax.mjx_step, no host round trip on a GPU) or "while", mjx.step's own
# data-dependent while loop. The same numbers either way (tests/test_mjx_step.py). "fixed" always
# computes opt.iterations trips: right for this model's 2, where walking lanes use both on 99 % of
# steps; a model of many iterations that usually stops early by its tolerance may want "while".
SOLVER_LOOPS = ("fixed", "while")


class Physics(NamedTuple):
    """The integration steps of one learning step (module docstring, "Timestep"), the MJX
    implementation that runs them ("Implementation") and how the JAX one loops its constraint
    solver ("Solver loop"). Python floats and strs: a static, hashable argument (jit
    static_argnames). Build it with `physics` (validated)."""

    physics_dt: float = PHYSICS_DT  # s, MuJoCo timestep; LEARN_DT / physics_dt must be an integer
    cpg_dt: float = CPG_DT  # s, CPG Euler step; physics_dt / cpg_dt must be an integer
    impl: str = "jax"  # MJX implementation, one of IMPLS
    solver_loop: str = "fixed"  # one of SOLVER_LOOPS; the JAX implementation's only (Warp has its own)

    @property
    def n_substeps(self) -> int:
        """Physics steps per learning step, LEARN_DT / physics_dt."""
        return int(round(LEARN_DT / self.physics_dt))

    @property
    def cpg_substeps(self) -> int:
        """CPG Euler steps per physics step, physics_dt / cpg_dt."""
        return int(round(self.physics_dt / self.cpg_dt))


def _whole_ratio(num: float, den: float) -> bool:
    r = num / den
    return round(r) >= 1 and abs(r - round(r)) < 1e-9 * max(1.0, r)


def warp_missing() -> str | None:
    """Why MJX's Warp implementation cannot be imported here, with what to install; None if it can."""
    import mujoco.mjx.warp as mjxw

    def said(what: str) -> str:  # mujoco.mjx's reason, e.g. " (No module named 'warp')"
        prefix = f"Failed to import {what}:"
        why = next((ln[len(prefix) :].strip() for ln in _MJX_WARP_IMPORT if ln.startswith(prefix)), "")
        return f" ({why})" if why else ""

    if not mjxw.WARP_INSTALLED:
        return (
            f"the warp-lang package is not importable{said('warp')}: pip install 'mujoco-mjx[warp]' "
            "(the warp-lang this mujoco-mjx pins)"
        )
    if mjxw.mujoco_warp is None:
        return (
            f"warp imports but mujoco.mjx's Warp glue (mujoco.mjx.third_party.mujoco_warp) does "
            f"not{said('mujoco_warp')}: install the warp-lang this mujoco-mjx pins, pip install "
            "'mujoco-mjx[warp]'"
        )
    return None


def physics(
    physics_dt: float = PHYSICS_DT,
    cpg_dt: float = CPG_DT,
    impl: str = "jax",
    solver_loop: str = Physics._field_defaults["solver_loop"],
) -> Physics:
    """A validated `Physics`: 0 < cpg_dt <= physics_dt <= LEARN_DT, each dividing the next into a
    whole number of steps (e.g. 0.004, 0.008, 0.016; not 0.005); impl one of IMPLS, "warp" only
    where Warp imports (`warp_missing`); solver_loop one of SOLVER_LOOPS. ValueError otherwise."""
    if solver_loop not in SOLVER_LOOPS:
        raise ValueError(f"solver_loop must be one of {list(SOLVER_LOOPS)}, got {solver_loop!r}")
    if impl not in IMPLS:
        raise ValueError(f"physics_impl must be one of {list(IMPLS)} (MJX's implementation), got {impl!r}")
    if impl == "warp" and (why := warp_missing()):
        raise ValueError(f"physics_impl 'warp' cannot run here: {why}")
    for name, v in (("physics_dt", physics_dt), ("cpg_dt", cpg_dt)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
    if physics_dt > LEARN_DT + 1e-12 or not _whole_ratio(LEARN_DT, physics_dt):
        raise ValueError(
            f"physics_dt = {physics_dt} s must divide the {LEARN_DT} s learning step into "
            f"a whole number >= 1 of physics steps (e.g. 0.004, 0.008, 0.016)"
        )
    if cpg_dt > physics_dt + 1e-12 or not _whole_ratio(physics_dt, cpg_dt):
        raise ValueError(
            f"cpg_dt = {cpg_dt} s must divide physics_dt = {physics_dt} s into a whole number >= 1 of CPG steps"
        )
    return Physics(float(physics_dt), float(cpg_dt), impl, solver_loop)


NOMINAL = Physics()  # 4 ms physics, 1 ms CPG: the XML's timestep

DEFAULT_XML = data_path("mjcf", "qrio_like.xml")

# Static indices of mjcf/qrio_like.xml (load_model checks the names).
PELVIS_BODY = 1
FOOT_BODIES = (11, 17)  # [left, right]
SOLE_SITES = (1, 2)  # [left, right], the sole reference points
N_CONTACTS = 8  # 4 sole spheres per foot, sphere-plane: 1 contact each
CONTACT_FOOT = np.array([0, 0, 0, 0, 1, 1, 1, 1])  # foot of each MJX contact (load_model checks it)
LEG_QPOS = slice(7, 19)  # 12 leg joints after the free joint's 7 coordinates
LEG_QVEL = slice(6, 18)

# Nominal stance of this model (see env_params). Z0 = 0.272 m puts the pelvis origin at the paper's
# h' = 0.272 m standing (knee bent 1.14 rad); stepping and walking ride on the extended stance leg
# (p_z = Z0 + A_z |q1 - q2|), so the walking pelvis height is a few mm above h' (reports/robot.md),
# which is what sec. 3.3's "h' is determined by Z0" asks. X0 puts the standing centre of mass over
# the middle of the sole (tests/test_model.py checks it within 1 mm).
Z0_MODEL = 0.272  # m
X0_MODEL = -0.004  # m


class RobotParams(NamedTuple):
    """Per-lane physical and sensor parameters (floats, or arrays with a leading lane axis)."""

    slope: float = 0.0  # rad, floor inclination, > 0 uphill in +x (gravity is rotated about y)
    fall_height: float = 0.17  # m, fell when the pelvis is lower than this (nominal 0.272)
    fall_tilt: float = 0.5  # rad, fell when |roll| or |pitch| of the pelvis exceeds this
    gyro_cutoff: float = 15.0  # Hz, first-order gyro low-pass (10-20 Hz: docs/design-notes.md, 'The robot model')
    settle_time: float = 0.3  # s, CPG outputs held at zero after reset (the robot settles standing)
    ramp_time: float = 1.0  # s, then the CPG outputs ramp linearly to full amplitude
    kp: float = 100.0  # N m/rad, servo stiffness (XML value; applied per lane)
    kv: float = 2.0  # N m s/rad, servo damping (XML value; applied per lane)
    torque_limit: float = 6.0  # N m, servo torque (current) limit (XML value; applied per lane)
    reset_noise: float = 0.0  # std of a Gaussian perturbation of the initial CPG z (dimensionless)


_ROBOT_RANGES = {
    "slope": (-0.3, 0.3),
    "fall_height": (0.0, 0.3),
    "fall_tilt": (0.05, 1.5),
    "gyro_cutoff": (0.1, 0.5 / PHYSICS_DT),  # below the physics-rate Nyquist frequency
    "settle_time": (0.0, 10.0),
    "ramp_time": (0.0, 10.0),
    "kp": (1.0, 1000.0),
    "kv": (0.0, 100.0),
    "torque_limit": (0.1, 100.0),
    "reset_noise": (0.0, 1.0),
}


def robot_params(**kw) -> RobotParams:
    """RobotParams with defaults replaced by `kw`, each validated in its range (ValueError)."""
    fields = checks.with_defaults(RobotParams, kw)
    return RobotParams(**{k: checks.param_value(checks.in_range(k, v, *_ROBOT_RANGES[k])) for k, v in fields.items()})


class EnvParams(NamedTuple):
    cpg: osc.MatsuokaParams
    mapper: mp.MapperParams
    feedback: fb.FeedbackParams
    robot: RobotParams


# Our model's defaults where they differ from the modules' own (reports/robot.md):
# - X0, Z0: the nominal stance above.
# - h_ER = 0.2 instead of the paper's 0.4: with 0.4 the extensor response stalls the pair in
#   single support (a1 > 0.567 holds unit 1 on: c (1 - w/(1+gamma)) / (1 + w/(1+gamma)) with the
#   walking set) and the robot tips over the stance sole's outer edge within 4 s; 0.2 steps for
#   20 s with the entrained period 0.81 s (the paper's 0.8 s cycle). h_VSR = 1.8 as published.
_MODEL_DEFAULTS = {"X0": X0_MODEL, "Z0": Z0_MODEL, "h_ER": 0.2}


def env_params(cpg_set: str = "walking", **overrides) -> EnvParams:
    """Default EnvParams for mjcf/qrio_like.xml, with overrides.

    Each keyword is either a sub-parameter name (`cpg`, `mapper`, `feedback`, `robot`) with a built
    NamedTuple, or a field name of one of them (e.g. h_ER=0.2, slope=0.05, R_desired=0.5, kp=80),
    routed to the constructor that owns it and validated there. `cpg_set` names the Matsuoka set.
    """
    owners = {
        "cpg": (osc.MatsuokaParams._fields, lambda kw: osc.matsuoka_params(cpg_set, **kw)),
        "mapper": (mp.MapperParams._fields, lambda kw: mp.mapper_params(**kw)),
        "feedback": (fb.FeedbackParams._fields, lambda kw: fb.feedback_params(**kw)),
        "robot": (RobotParams._fields, lambda kw: robot_params(**kw)),
    }
    built = {name: overrides.pop(name) for name in list(overrides) if name in owners}
    per = {name: {} for name in owners}
    for key, value in {**_MODEL_DEFAULTS, **overrides}.items():
        holder = [name for name, (fields, _) in owners.items() if key in fields]
        if not holder:
            raise ValueError(f"unknown EnvParams field {key!r}")
        if holder[0] in built and key in overrides:
            raise ValueError(f"{key!r} given both alone and inside {holder[0]}=")
        per[holder[0]][key] = value
    for name, (_, make) in owners.items():
        if name not in built:
            built[name] = make(per[name])
    return EnvParams(**built)


class EnvState(NamedTuple):
    data: mjx.Data
    cpg: osc.CPGState
    gyro_filt: jax.Array  # (3,) filtered pelvis angular velocity, pelvis frame, rad/s
    obs: jax.Array  # (2,) filtered (roll rate, pitch rate) about pelvis x, y, rad/s: the learner's x
    #                 (> 0: rolling toward the right / pitching forward)
    theta_roll: jax.Array  # pelvis roll wrt gravity, rad, > 0 leaning right
    f_z: jax.Array  # (2,) [left, right] normal foot forces, N
    h1: jax.Array  # pelvis height above the floor, m
    v_x: jax.Array  # forward velocity over the floor, averaged over the step, m/s
    v_x_stance: jax.Array  # stance foot's velocity relative to the pelvis, -x pelvis, m/s
    t: jax.Array  # time since reset, s
    fell: jax.Array  # bool, sticky until reset; also True when nan
    nan: jax.Array  # bool, the physics produced non-finite values (data replaced by a safe one)


def load_model(path: str | Path | None = None, physics: Physics = NOMINAL) -> tuple[mujoco.MjModel, mjx.Model]:
    """(MjModel, mjx.Model) of `path` (default: the repo's mjcf/qrio_like.xml) with
    opt.timestep = physics.physics_dt, the mjx.Model of physics.impl (`put_model`).

    The XML's own timestep must be the nominal PHYSICS_DT (4 ms; the file is written for it); a
    non-nominal `physics` replaces it in the MjModel. Checks the invariants robot.py relies on
    (that timestep, body/site indices, 8 sole contacts, on MJX's JAX contact layout whatever the
    impl: they bound Warp's pool too); raises ValueError otherwise.
    """
    path = Path(path) if path is not None else DEFAULT_XML
    if not path.exists():
        raise FileNotFoundError(f"model file not found: {path}")
    m = mujoco.MjModel.from_xml_path(str(path))
    checks.require(
        abs(m.opt.timestep - PHYSICS_DT) < 1e-9, f"{path}: timestep must be {PHYSICS_DT}, got {m.opt.timestep}"
    )
    m.opt.timestep = physics.physics_dt
    names = (m.body(PELVIS_BODY).name, m.body(FOOT_BODIES[0]).name, m.body(FOOT_BODIES[1]).name)
    checks.require(names == ("pelvis", "foot_l", "foot_r"), f"{path}: unexpected body order {names}")
    sites = (m.site(SOLE_SITES[0]).name, m.site(SOLE_SITES[1]).name)
    checks.require(sites == ("sole_l", "sole_r"), f"{path}: unexpected site order {sites}")
    checks.require(m.nu == 12 and m.nq == 19, f"{path}: expected 12 actuated leg joints and a free joint")
    mx = mjx.put_model(m, impl="jax")
    d = mjx.make_data(mx)
    ncon = d._impl.contact.geom.shape[0]
    checks.require(ncon == N_CONTACTS, f"{path}: MJX allocates {ncon} contacts, expected {N_CONTACTS}")
    feet = _contact_feet(m)
    checks.require(
        feet == tuple(CONTACT_FOOT), f"{path}: contacts belong to feet {feet}, expected {tuple(CONTACT_FOOT)}"
    )
    return m, mx if physics.impl == "jax" else put_model(m, physics)


def put_model(m: mujoco.MjModel, physics: Physics = NOMINAL) -> mjx.Model:
    """The mjx.Model of MjModel `m` for physics.impl (opt.timestep is m's: `load_model` sets it).

    Warp: MJX's default CUDA graph mode, and Warp's per-lane printf on solver overflow off (the
    model's 2 Newton iterations always reach their limit, benchmarks/warp_speed.py); the foot
    forces are decoded for pyramidal cones only (ValueError otherwise)."""
    if physics.impl == "jax":
        return mjx.put_model(m, impl="jax")
    checks.require(m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL, "the Warp foot-force read-out needs a pyramidal cone")
    return mjx.put_model(m, impl="warp").tree_replace({"opt._impl.warn_overflow": 0})


def lane_data(m: mujoco.MjModel, physics: Physics, n_lanes: int) -> mjx.Data | None:
    """What `reset` starts the lanes of a batch of n_lanes from (its `like`): None for the JAX
    implementation (reset allocates with mjx.make_data); for Warp one lane's Data of MjModel `m`
    whose contact pool holds N_CONTACTS contacts for each of the n_lanes lanes (naconmax; all
    lanes of a vmap share it). Built on the host: Warp allocates only from an MjModel."""
    if not isinstance(n_lanes, int) or n_lanes < 1:
        raise ValueError(f"n_lanes must be an integer >= 1, got {n_lanes!r}")
    if physics.impl == "jax":
        return None
    return mjx.make_data(m, impl="warp", naconmax=N_CONTACTS * n_lanes)


def check_lanes(data: mjx.Data | None, n_lanes: int) -> None:
    """ValueError unless `data` (a lane's, or a batch's; None: JAX, nothing to check) can step a
    vmap of n_lanes lanes: Warp's shared contact pool needs N_CONTACTS per lane."""
    if data is not None and data.impl == mjx.Impl.WARP and data._impl.naconmax < N_CONTACTS * n_lanes:
        raise ValueError(
            f"the Warp Data's contact pool holds {data._impl.naconmax} contacts, fewer than the "
            f"{N_CONTACTS * n_lanes} of {n_lanes} lanes: build it with robot.lane_data(m, physics, "
            f"{n_lanes})"
        )


def _shared(path) -> bool:
    """Whether the Warp Data field at tree path `path` belongs to no lane (the contact pool)."""
    return _mjx_field_name(path) in _mjxw_types.DATA_NON_VMAP


# Data fields mjx.make_data zeroes that a step reads: MuJoCo's state, controls, applied forces and
# solver warm start (what mj_resetData resets, qpos aside).
_STATE_ZERO = (
    "time",
    "qvel",
    "act",
    "history",
    "plugin_state",
    "qacc_warmstart",
    "ctrl",
    "qfrc_applied",
    "xfrc_applied",
    "userdata",
)


def _fresh_data(model: mjx.Model, like: mjx.Data | None) -> mjx.Data:
    """A Data in mjx.make_data's state: qpos = qpos0, zero velocities, controls, applied forces,
    warm start and time.

    JAX: allocated (mjx.make_data). Warp: `like`'s buffers (any Data of the batch: a lane's own, or
    `lane_data`'s) with that state; its other fields (the shared contact pool, what the next
    mjx.forward / mjx.step recomputes, and the frames of the world body's geoms, the floor, which
    Warp sets in make_data and never writes again) are kept, non-finite values set to 0, its
    overflow bits cleared, so neither an earlier trial's state nor a NaN leaks."""
    if model.impl != mjx.Impl.WARP:
        return mjx.make_data(model)
    if like is None:
        raise ValueError(
            "a Warp lane resets from a Data of its batch: pass like=robot.lane_data(...) or the lane's current data"
        )

    def finite(path, x):
        if _shared(path) or not jnp.issubdtype(x.dtype, jnp.floating):
            return x
        return jnp.where(jnp.isfinite(x), x, 0.0)

    d = jax.tree_util.tree_map_with_path(finite, like)
    d = d.tree_replace({"_impl.overflow": jnp.zeros_like(d._impl.overflow)})  # Warp's sticky overflow bits
    return d.replace(qpos=model.qpos0, **{k: jnp.zeros_like(getattr(d, k)) for k in _STATE_ZERO})


def select(pred, on_true, on_false):
    """jnp.where(pred, on_true, on_false) leaf by leaf of two pytrees of lane values (EnvState,
    LaneState, ..., mjx.Data inside): pred () for one lane (inside vmap), or (L,) for trees whose
    leaves have a leading lane axis of L. Warp's shared contact pool belongs to no lane: on_false's."""

    def pick(x, y):
        p = pred if jnp.ndim(pred) == 0 else jnp.reshape(pred, jnp.shape(pred) + (1,) * (jnp.ndim(x) - jnp.ndim(pred)))
        return jnp.where(p, x, y)

    def node(x, y):
        if isinstance(x, mjx.Data) and x.impl == mjx.Impl.WARP:
            return jax.tree_util.tree_map_with_path(lambda path, a, b: b if _shared(path) else pick(a, b), x, y)
        return jax.tree.map(pick, x, y)

    return jax.tree.map(node, on_true, on_false, is_leaf=lambda x: isinstance(x, mjx.Data))


def _contact_feet(m: mujoco.MjModel) -> tuple[int, ...]:
    """Which foot (0 left, 1 right) each of MJX's static contacts belongs to, in MJX's order."""
    bodies = [int(max(m.geom_bodyid[g1], m.geom_bodyid[g2])) for g1, g2, _ in _mjx_collision.geom_pairs(m)]
    return tuple(FOOT_BODIES.index(b) if b in FOOT_BODIES else -1 for b in bodies)


def _lane_model(model: mjx.Model, rp: RobotParams) -> mjx.Model:
    """The model with this lane's gravity (slope), PD gains and torque limit."""
    g = jnp.linalg.norm(model.opt.gravity)
    s = jnp.asarray(rp.slope, jnp.float32)
    gravity = g * jnp.stack([-jnp.sin(s), jnp.zeros_like(s), -jnp.cos(s)])  # floor frame, uphill +x
    nu = model.nu
    kp = jnp.full((nu,), rp.kp, jnp.float32)
    kv = jnp.full((nu,), rp.kv, jnp.float32)
    gainprm = model.actuator_gainprm.at[:, 0].set(kp)
    biasprm = model.actuator_biasprm.at[:, 1].set(-kp).at[:, 2].set(-kv)
    lim = jnp.full((nu,), rp.torque_limit, jnp.float32)
    forcerange = jnp.stack([-lim, lim], -1)
    return model.replace(
        opt=model.opt.replace(gravity=gravity),
        actuator_gainprm=gainprm,
        actuator_biasprm=biasprm,
        actuator_forcerange=forcerange,
    )


def _foot_forces(model: mjx.Model, data: mjx.Data) -> jax.Array:
    """(2,) [left, right] sum of the normal contact forces of each sole's spheres, N."""
    if data.impl == mjx.Impl.WARP:
        return _foot_forces_warp(model, data)
    foot = CONTACT_FOOT
    normal = jnp.stack([_mjx_support.contact_force(model, data, i)[0] for i in range(N_CONTACTS)])
    return jnp.stack([jnp.sum(jnp.where(foot == k, normal, 0.0)) for k in range(2)])


def _foot_forces_warp(model: mjx.Model, data: mjx.Data) -> jax.Array:
    """`_foot_forces` of one lane's Warp data: the sum over the lane's active pyramidal contact rows
    (`efc__type`, first `nefc`) of `efc__force`, per foot; a row's contact (`efc__id`, an index into
    the shared pool) gives its geoms, hence the foot. The pyramid-edge forces of a contact sum to
    its normal force. The pool's order is dynamic (CONTACT_FOOT does not hold)."""
    impl = data._impl
    body = model.geom_bodyid
    geom_foot = jnp.where(body == FOOT_BODIES[0], 0, jnp.where(body == FOOT_BODIES[1], 1, -1))
    active = (jnp.arange(impl.efc__force.shape[-1]) < impl.nefc) & (
        impl.efc__type == int(mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL)
    )
    foot = jnp.max(geom_foot[impl.contact__geom[jnp.where(active, impl.efc__id, 0)]], -1)  # (njmax,)
    f = jnp.where(active, impl.efc__force, 0.0)
    return jnp.stack([jnp.sum(jnp.where(foot == k, f, 0.0)) for k in range(2)])


def _pelvis_rot_world(data: mjx.Data, slope) -> jax.Array:
    """(3, 3) pelvis rotation in the gravity-aligned frame (floor frame rotated by -slope about y)."""
    r_floor = data.xmat[PELVIS_BODY]
    return kinematics._ry(-jnp.asarray(slope, jnp.float32)) @ r_floor


def _roll_pitch(r: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Roll (about x, > 0 leaning right) and pitch (about y, > 0 leaning forward) of R = Rz Ry Rx."""
    roll = jnp.arctan2(r[2, 1], r[2, 2])
    pitch = jnp.arcsin(jnp.clip(-r[2, 0], -1.0, 1.0))
    return roll, pitch


def _soles_in_pelvis(data: mjx.Data) -> jax.Array:
    """(2, 3) sole reference points [left, right] in the pelvis frame, m."""
    r = data.xmat[PELVIS_BODY]
    rel = data.site_xpos[jnp.array(SOLE_SITES)] - data.xpos[PELVIS_BODY]
    return rel @ r  # rows: R^T rel


def _stance_pose(params: EnvParams) -> jax.Array:
    """(2, 4) nominal foot poses: the mapper at zero CPG output."""
    return mp.foot_targets(params.mapper, jnp.float32(0.0), jnp.float32(0.0))


def reset(model: mjx.Model, params: EnvParams, rng: jax.Array, like: mjx.Data | None = None) -> EnvState:
    """Standing start: legs at the IK of the nominal stance (X0, Y0, Z0), pelvis upright in the floor
    frame with the sole spheres touching the floor, zero velocity, servo targets = that pose.

    The settle procedure is inside `step`: for `settle_time` the CPG runs (with the reflexes) but its
    outputs are multiplied by 0, then by a ramp to 1 over `ramp_time` (docs/design-notes.md,
    'Start-up controller': 0.3 s settle, 1 s ramp). CPG from `init_state()`, z perturbed by
    `reset_noise` * N(0, 1) from `rng`.
    like: for a Warp model, a Data of the lane's batch whose buffers the new state reuses
    (`lane_data`, or the lane's current data; its state is discarded); required there, ignored by
    the JAX implementation. The same as `perturb_cpg(standing_start(model, params, like), params,
    rng)`: a batch computes the costly, rng-free part once per chunk (trial.standing_batch).
    """
    return perturb_cpg(standing_start(model, params, like), params, rng)


def perturb_cpg(standing: EnvState, params: EnvParams, rng: jax.Array) -> EnvState:
    """`reset`'s random part: the standing start with the CPG's z perturbed by `reset_noise` *
    N(0, 1) (6 draws from `rng`)."""
    cpg = standing.cpg
    noise = params.robot.reset_noise * jax.random.normal(rng, (6,), jnp.float32)
    return standing._replace(cpg=cpg._replace(z=cpg.z + noise))


def standing_start(model: mjx.Model, params: EnvParams, like: mjx.Data | None = None) -> EnvState:
    """`reset`'s state before its CPG perturbation (CPG at `init_state()`): a function of the lane's
    parameters alone, and the costly part of a reset (an IK and one mjx.forward). like: as `reset`."""
    rp = params.robot
    q_legs = kinematics.ik(_stance_pose(params))
    z0 = jnp.asarray(params.mapper.Z0, jnp.float32)
    qpos = jnp.concatenate([jnp.stack([0.0, 0.0, z0]), jnp.array([1.0, 0.0, 0.0, 0.0]), q_legs])
    m = _lane_model(model, rp)
    data = _fresh_data(model, like).replace(qpos=qpos, ctrl=q_legs)
    data = mjx.forward(m, data)
    roll, _ = _roll_pitch(_pelvis_rot_world(data, rp.slope))
    zero = jnp.float32(0.0)
    return EnvState(
        data=data,
        cpg=osc.init_state(),
        gyro_filt=jnp.zeros(3, jnp.float32),
        obs=jnp.zeros(2, jnp.float32),
        theta_roll=roll,
        f_z=_foot_forces(model, data),
        h1=data.qpos[2],
        v_x=zero,
        v_x_stance=zero,
        t=zero,
        fell=jnp.bool_(False),
        nan=jnp.bool_(False),
    )


def total_weight(model: mjx.Model) -> jax.Array:
    """mg of eq 14, N."""
    return jnp.sum(model.body_mass) * jnp.linalg.norm(model.opt.gravity)


def cpg_ramp(rp: RobotParams, t) -> jax.Array:
    """Multiplier of the CPG outputs at time t after reset: 0 while settling, then a linear ramp."""
    return jnp.clip((t - rp.settle_time) / jnp.maximum(rp.ramp_time, 1e-6), 0.0, 1.0)


def physics_step(physics: Physics = NOMINAL):
    """The (mjx.Model, mjx.Data) -> mjx.Data function that takes one physics step under `physics`:
    cpgjax.mjx_step.step for the JAX implementation with solver_loop "fixed" (where this
    mujoco-mjx has its pieces; otherwise mjx.step, with a warning), else mjx.step."""
    if physics.impl == "jax" and physics.solver_loop == "fixed":
        if why := mjx_step.missing():
            warnings.warn(f"solver_loop 'fixed' needs MJX pieces this mujoco-mjx lacks ({why}): stepping with mjx.step")
        else:
            return mjx_step.step
    return mjx.step


def step(model: mjx.Model, params: EnvParams, state: EnvState, a5, physics: Physics = NOMINAL) -> EnvState:
    """One 16 ms learning step with the learner's feedback a5 (scalar, eq 15 already applied).

    physics (static): the integration steps; `model` must have been built with it (`load_model`:
    opt.timestep = physics.physics_dt). physics.n_substeps physics steps, each: eq 14 a1 from this
    lane's sensors (roll now, foot forces of the previous physics step), physics.cpg_substeps Euler
    steps of the CPG with feedback_vector(a1, a5),
    mapper (outputs times `cpg_ramp`), IK, servo targets, mjx.step. External forces in
    `state.data.xfrc_applied` (pushes) act for the whole step and stay until the caller clears them.

    Returns the new state with the sensors of its last physics step, v_x / v_x_stance averaged over
    the step, and the sticky `fell` (pelvis below fall_height, |roll| or |pitch| above fall_tilt,
    or non-finite physics). A lane whose physics went non-finite gets `nan` = True and finite
    placeholder data (mjx.make_data's state, `_fresh_data`), CPG (init_state) and zero sensors, so
    nothing downstream sees a NaN; the caller resets it. physics.impl must be the model's MJX
    implementation (ValueError otherwise).
    """
    if (model.impl == mjx.Impl.WARP) != (physics.impl == "warp"):
        raise ValueError(
            f"physics.impl is {physics.impl!r} but the model is MJX's {model.impl.name} "
            "implementation: pass the Physics the model was built with"
        )
    rp = params.robot
    m = _lane_model(model, rp)
    mg = total_weight(model)
    dt = physics.physics_dt
    step_physics = physics_step(physics)
    alpha = 1.0 - jnp.exp(-2.0 * jnp.pi * rp.gyro_cutoff * dt)  # first-order IIR gain
    a5 = jnp.asarray(a5, jnp.float32)

    def substep(carry, _):
        data, cpg, filt, f_z, t = carry
        roll, _ = _roll_pitch(_pelvis_rot_world(data, rp.slope))
        a1 = fb.a1_reflex(params.feedback, f_z[1], f_z[0], mg, roll)  # eq 14
        a = osc.feedback_vector(a1, a5)  # eq 13, a3 = a1
        cpg = jax.lax.fori_loop(0, physics.cpg_substeps, lambda _, c: osc.step(params.cpg, c, a, physics.cpg_dt), cpg)
        ramp = cpg_ramp(rp, t + dt)
        dq_z = ramp * osc.pair_output(cpg)
        dq_x = ramp * osc.quad_outputs(cpg)[1]
        q_des = kinematics.ik(mp.foot_targets(params.mapper, dq_z, dq_x))
        data = step_physics(m, data.replace(ctrl=q_des))
        filt = filt + alpha * (data.qvel[3:6] - filt)
        return (data, cpg, filt, _foot_forces(m, data), t + dt), None

    soles0 = _soles_in_pelvis(state.data)
    x0 = state.data.qpos[0]
    carry = (state.data, state.cpg, state.gyro_filt, state.f_z, state.t)
    (data, cpg, filt, f_z, t), _ = jax.lax.scan(substep, carry, None, length=physics.n_substeps)

    v_x = (data.qpos[0] - x0) / LEARN_DT
    soles1 = _soles_in_pelvis(data)
    stance = jnp.argmax(f_z)
    v_x_stance = -(soles1[stance, 0] - soles0[stance, 0]) / LEARN_DT
    roll, pitch = _roll_pitch(_pelvis_rot_world(data, rp.slope))
    h1 = data.qpos[2]

    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)) & jnp.all(jnp.isfinite(cpg.z))
    nan = state.nan | ~finite
    fell = state.fell | nan | (h1 < rp.fall_height) | (jnp.abs(roll) > rp.fall_tilt) | (jnp.abs(pitch) > rp.fall_tilt)

    # a non-finite lane gets finite placeholder values (the engine resets it); nothing else changes
    data = select(nan, _fresh_data(model, data), data)
    cpg = jax.tree.map(lambda x, s: jnp.where(nan, s, x), cpg, osc.init_state())

    def clean(x):
        return jnp.where(nan, jnp.zeros_like(x), x)

    filt = clean(filt)
    return EnvState(
        data=data,
        cpg=cpg,
        gyro_filt=filt,
        obs=filt[:2],
        theta_roll=clean(roll),
        f_z=clean(f_z),
        h1=clean(h1),
        v_x=clean(v_x),
        v_x_stance=clean(v_x_stance),
        t=t,
        fell=fell,
        nan=nan,
    )
