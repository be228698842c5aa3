"""Sweep files (TOML) -> a validated `Sweep`: one lane per experiment, stacked `LaneParams`.

File format (see sweeps/table1_straight.toml for a commented example)::

    [sweep]
    name = "table1_straight"     # required, [A-Za-z0-9_.-]+
    description = "..."          # optional
    seed = 0                     # base seed (default 0): lane i uses jax.random.PRNGKey(seed + i)
    seeds = 1                    # replicates per experiment (default 1), each with its own seed
    eval_trials = 3              # noise-free trials of the final policy and of the start-up
                                 # controller run after learning (default 3; 0 = none)
    init_policy = "policies/p.npz"   # optional: every lane starts from this policy (below)
    workers = 1                  # lanes per experiment sharing one learner (default 1 = the
                                 # paper; beyond it: cpgjax/trial.py share_weights)
    worker_update = "sum"        # how a team's increments combine: "sum" (default) or "mean"
    physics_dt = 0.004           # s, MuJoCo timestep (default 0.004, chosen by measurement,
                                 # reports/robot.md; 0.008 = 2 physics steps per 16 ms learning
                                 # step, the measured faster option, reports/performance.md; the
                                 # paper does not give its simulator's step). Must divide 0.016
                                 # (cpgjax/robot.py Physics); the CPG keeps its 1 ms Euler step.
    physics_impl = "jax"         # MJX's implementation: "jax" (default) or "warp" (MuJoCo Warp,
                                 # needs warp-lang; one device; faster on a GPU,
                                 # benchmarks/warp_speed.py; cpgjax/robot.py "Implementation")
    backend = "auto"             # the engine: "mjx" (cpgjax/batch.py), "native" (native MuJoCo on
                                 # the CPU's cores, cpgjax/native/engine.py) or "auto" (default:
                                 # cpgjax/backend.py); `cpgjax sweep --backend` overrides it. Not
                                 # part of the sweep's identity: it decides how, not what, to run

    [proxy]                      # optional: learn on the hardware proxy (below); alone = defaults
    torque_limit = 4.8           # any cpgjax.proxy.ProxyParams field

    [defaults]                   # parameter values for every experiment (optional)
    learner.rate_scale = 0.1

    [[experiment]]               # one or more
    name = "kS0"                 # required, unique
    count = 4                    # experiments with these values (default 1; Table 1's column)
    init_policy = "other.npz"    # optional: this experiment's initial policy (overrides [sweep]'s)
    reward.k_S = 0.0             # parameter values (override [defaults])
    [experiment.grid]            # optional: a Cartesian product of values, one group per point
    "learner.rate_scale" = [1.0, 0.1]

Parameter keys are dotted paths, written either as TOML dotted keys (``reward.k_S = 1``) or as
quoted keys (``"reward.k_S" = 1``); they name one field of the lane parameters:

    learner.<KimuraParams field>      cpgjax/learner.py (eqs 20-28)
    reward.<RewardParams field>       cpgjax/reward.py (eq 29)
    startup.<StartupParams field>     cpgjax/startup.py (the hand-designed start-up controller)
    trial.<TrialParams field>         cpgjax/trial.py (the sec. 4.2 protocol)
    env.cpg_set                       name of the Matsuoka parameter set (cpgjax/oscillator.py)
    env.cpg.<MatsuokaParams field>    env.mapper.<MapperParams field>
    env.feedback.<FeedbackParams field>   env.robot.<RobotParams field>   (cpgjax/robot.py)
    sensor.obs_delay, sensor.obs_noise    delay (learning steps) and noise (rad/s) of the policy's
                                      input (cpgjax/trial.py SensorParams; default none)
    ngnet.n, ngnet.low, ngnet.high, ngnet.overlap   the NGnet grid (cpgjax/ngnet.py; same in all lanes)

Initial policy (``init_policy``, sec. 4.6's online learning "with an initial policy"): a path,
relative to the sweep file's directory (or absolute; given on the command line,
``--set 'sweep.init_policy="PATH"'``, relative to the current directory), of either a
``cpgjax-policy`` file (`cpgjax export`, cpgjax/policy.py) or a policy snapshot of a run
directory (``snapshots/lane_LLL/*.npz``, cpgjax/batch.py). Its lanes start with the file's
w_mu, w_c and w_sigma (traces at zero) instead of `learner.init`'s zeros and ``trial.w_sigma0``
(setting trial.w_sigma0 as well is an error). The file's NGnet (centres, scales, box) must be
the sweep's. The file is read and checked here; a missing or malformed file, or another layout,
is a ValueError naming it. The weights (a hash of their bytes) are part of the sweep's identity,
so a run directory cannot be resumed with a changed file; sweep.json records the file's path,
hash and source. An experiment's own init_policy wins over [sweep]'s; ``--set
sweep.init_policy`` wins over both. Resume a run with the original sweep file: a relative path
does not resolve from the run directory's copy (the error says so when the file sits beside a
sweep.json).

Hardware proxy (``[proxy]``, cpgjax/proxy.py): the lanes learn on the proxy model (its masses,
joint friction and carpet-like contacts; `batch.sweep_model`) instead of mjcf/qrio_like.xml, and
its per-lane effects become every lane's values: torque_limit -> env.robot.torque_limit,
gyro_cutoff -> env.robot.gyro_cutoff, gyro_delay -> sensor.obs_delay, gyro_noise ->
sensor.obs_noise (these four act like a level under [defaults]: [defaults], an experiment, a grid
or --set may still set the lane keys, e.g. a grid over sensor.obs_noise on the proxy). Keys are
ProxyParams fields, validated by `proxy.proxy_params`; omitted ones take its defaults, so a bare
``[proxy]`` is the documented proxy. ``--set proxy.FIELD=VALUE`` sets one (and turns the proxy
on). The proxy parameters are recorded in sweep.json and are part of the sweep's identity.

Lanes are ordered experiment by experiment (file order), then grid point, then count, then
seed replicate, then worker (with `workers` = M > 1 every experiment is a team of M consecutive
lanes, each with its own seed, sharing one learner); a sweep has at most MAX_LANES lanes.
Everything is validated here, before anything is traced: unknown sections or keys, values of the
wrong type (a number where a number is expected, an integer for counts, a string for names) and
values outside a constructor's range raise one ValueError naming the file, the experiment, the
key and the allowed range. So do values the engine cannot hold: a float parameter outside
float32 (the lanes run in it), and a lane whose step counts do not fit its int32 counters
(`trial.lane_steps`: walk_time of at least one 16 ms learning step; the longest possible run,
trials x (start-up + walk) steps, within the lane step counter; the evaluation's trials too).
`cpgjax sweep` also checks its own numbers (`check_arguments`), the chunk length against the
policy-snapshot ring (`check_chunk`), and what the run needs against the host, the devices and
the disk (`footprint`, `check_footprint`), before anything is compiled.

sweep.json (`resolved`) is compact: parameter values all lanes share are written once and the
lanes come in points (a grid point's count x seeds x workers lanes), so its size and the time to
write it grow with the points, not the lanes' parameters; `lane_entries` gives every lane's
entry, of this form and of the per-lane one that run directories written before it hold.

Identity (`resolved`'s sweep_id, `sweep_id`): a hash of every lane's parameters and seed, the
NGnet, the initial policies' weights, the proxy, the workers, the physics timestep and
implementation, taken over the per-lane form (streamed, linear in the lanes), so a run directory
written before sweep.json was compact keeps its id.
Parameters and sections added after run directories existed (sensor.obs_delay and
sensor.obs_noise at their default 0, reward.fall_on_reward at 0, no init_policy, no [proxy],
workers = 1, physics_dt at the nominal 0.004, physics_impl "jax") are left out of the hash, so a
sweep that does not use them keeps the id it had before and its run directory still resumes.
sweep.json records physics_dt always (absent in older ones: nominal), physics_impl when it is not
"jax" (like workers: absent = "jax"; a Warp run's batch state, hence its checkpoints, differs from
a JAX one's).
"""

from __future__ import annotations

import bisect
import hashlib
import itertools
import json
import math
import re
import tomllib
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import learner, ngnet, policy, proxy, reward, robot, startup, trial

SWEEP_KEYS = {
    "name",
    "description",
    "seed",
    "seeds",
    "eval_trials",
    "init_policy",
    "workers",
    "worker_update",
    "physics_dt",
    "physics_impl",
    "backend",
}
BACKENDS = ("auto", "mjx", "native")  # `[sweep] backend` / `cpgjax sweep --backend`
EXPERIMENT_KEYS = {"name", "count", "grid", "init_policy"}
SECTIONS = ("sweep", "proxy", "defaults", "experiment")
_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
# [proxy] field -> the lane parameter it sets (cpgjax/proxy.py: proxy_env and the controller's
# input corruption); tests/test_proxy_learning.py checks this against proxy.proxy_env.
PROXY_LANE_KEYS = {
    "torque_limit": "env.robot.torque_limit",
    "gyro_cutoff": "env.robot.gyro_cutoff",
    "gyro_delay": "sensor.obs_delay",
    "gyro_noise": "sensor.obs_noise",
}
# Parameters left out of sweep_id while at these values (module docstring, "Identity").
_ID_OPTIONAL = {"sensor.obs_delay": 0, "sensor.obs_noise": 0.0, "reward.fall_on_reward": 0.0}
# Most lanes of one sweep. `parse` holds a Lane per lane on the host (about 0.1 ms and a few hundred
# bytes each), and every lane holds a LaneState (32 KB with the 15 x 15 NGnet, `footprint`): 10^7
# lanes are 320 GB of state, beyond a host of 8 80-GB devices.
MAX_LANES = 10_000_000
# Largest ngnet.n: the grid's K = n^2 basis functions are built when the sweep is read, and a lane
# holds about 70 bytes per basis function (weights, traces, snapshot ring, NGnet arrays; `footprint`),
# 70 MB per lane at n = 1000 (the paper's n is 15).
MAX_NGNET_N = 1000


class Lane(NamedTuple):
    """One lane: which experiment it belongs to, its seed and its parameter values.

    experiment: the experiment's name, with the grid point appended (``name[key=value,...]``).
    group: the [[experiment]] name. index: 0..count-1. replicate: 0..seeds-1. seed: PRNGKey seed.
    values: {dotted key: value} as given (the [proxy]'s lane values, defaults merged with the
    experiment's own and its grid point), before defaults of the constructors.
    init: the lane's InitPolicy, or None (learner.init).
    worker: 0..workers-1, the lane's place in its experiment's team (`[sweep] workers`).
    """

    lane: int
    experiment: str
    group: str
    index: int
    replicate: int
    seed: int
    values: dict
    init: Any = None
    worker: int = 0


class InitPolicy(NamedTuple):
    """An initial policy read from a file (module docstring, "Initial policy").

    path: absolute path (str). kind: "cpgjax-policy" or "snapshot". w_mu (K,), w_c (K,),
    w_sigma (): float32 NumPy arrays. file_sha256, weights_sha256: hex digests of the file and of
    the three arrays' bytes (the part of the sweep's identity). source: JSON data on where the
    policy came from (a policy file's metadata source; a snapshot's lane and trial).
    """

    path: str
    kind: str
    w_mu: np.ndarray
    w_c: np.ndarray
    w_sigma: np.ndarray
    file_sha256: str
    weights_sha256: str
    source: dict


class Sweep(NamedTuple):
    """A validated sweep. params: LaneParams of every lane (unstacked); see `stacked`.
    proxy: cpgjax.proxy.ProxyParams of the [proxy] section, or None (the nominal model).
    workers, worker_update: lanes per experiment sharing one learner and how their increments
    combine (`[sweep] workers`, cpgjax/trial.py share_weights); 1 = the paper's protocol.
    physics: the robot.Physics of `[sweep] physics_dt` and `physics_impl` (`parse` always sets
    it; robot.NOMINAL when both keys are absent). backend: `[sweep] backend` (BACKENDS; not part of
    the identity)."""

    name: str
    description: str
    path: str
    source: str
    eval_trials: int
    lanes: list
    params: list
    proxy: Any = None
    workers: int = 1
    worker_update: str = "sum"
    physics: Any = None
    backend: str = "auto"

    @property
    def n_lanes(self) -> int:
        return len(self.lanes)


# Builders: each takes its group's {field: value} dict and calls the validating constructor.
def _build_learner(kw):
    return learner.kimura_params(**kw)


def _build_reward(kw):
    return reward.reward_params(**kw)


def _build_trial(kw):
    return trial.trial_params(**kw)


def _build_startup(kw):
    return startup.startup_params(**kw)


def _build_ngnet(kw):
    n = kw.get("n", 15)
    if isinstance(n, int) and n > MAX_NGNET_N:
        raise ValueError(f"n must be an integer in [2, {MAX_NGNET_N}] (points per axis of the NGnet grid), got {n!r}")
    return ngnet.ngnet_grid(**kw)


def _build_sensor(kw):
    return trial.sensor_params(**kw)


def _build_env(kw):
    flat = {k.split(".", 1)[1]: v for k, v in kw.items() if "." in k}
    return robot.env_params(kw.get("cpg_set", "walking"), **flat)


def _defaults_table() -> dict[str, Any]:
    """{dotted key: default value} of every settable parameter (the allowed keys and their types)."""
    table: dict[str, Any] = {}
    for group, nt in (
        ("learner", learner.KimuraParams()),
        ("reward", reward.RewardParams()),
        ("trial", trial.TrialParams()),
        ("startup", startup.startup_params()),
        ("sensor", trial.SensorParams()),
    ):
        for f in nt._fields:
            table[f"{group}.{f}"] = getattr(nt, f)
    env = robot.env_params()
    for sub in env._fields:
        nt = getattr(env, sub)
        for f in nt._fields:
            table[f"env.{sub}.{f}"] = getattr(nt, f)
    table["env.cpg_set"] = "walking"
    table.update({"ngnet.n": 15, "ngnet.low": -2.0, "ngnet.high": 2.0, "ngnet.overlap": 1.0})
    return table


_BUILDERS = {
    "learner": _build_learner,
    "reward": _build_reward,
    "trial": _build_trial,
    "startup": _build_startup,
    "env": _build_env,
    "ngnet": _build_ngnet,
    "sensor": _build_sensor,
}


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _type_name(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list"}.get(
        type(v), type(v).__name__
    )


def _check_type(where: str, key: str, value, default) -> Any:
    """`value` converted to the default's kind, or ValueError saying what was expected."""
    if isinstance(default, bool):
        ok, want = isinstance(value, bool), "a boolean (true/false)"
    elif isinstance(default, int):
        ok, want = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        want = "a number"
        value = float(value) if ok else value
    elif isinstance(default, str):
        ok, want = isinstance(value, str), "a string"
    else:  # array-valued default
        shape = np.shape(default)
        arr = np.asarray(value, dtype=object) if isinstance(value, list) else None
        ok = (
            arr is not None
            and arr.shape == shape
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in arr.ravel())
        )
        want = f"a list of numbers of shape {list(shape)}"
        value = np.asarray(value, dtype=np.float64) if ok else value
    if not ok:
        raise ValueError(f"{where}: {key} must be {want}, got {_type_name(value)} {value!r}")
    return value


_F32 = np.finfo(np.float32)


def _check_float32(where: str, group: str, built) -> None:
    """Every float field of a built parameter group must survive the float32 the lanes run in
    (`stacked`): a finite value beyond float32's range would become inf, a nonzero one below its
    smallest normal 0 (or a denormal, flushed to 0 by XLA)."""
    for key, v in flat_params(built, group + ".").items():
        for x in v if isinstance(v, list) else [v]:
            if isinstance(x, float) and np.isfinite(x) and x != 0 and not float(_F32.tiny) <= abs(x) <= float(_F32.max):
                raise ValueError(
                    f"{where}: {key}: {v!r} does not fit float32 (the lanes' parameters "
                    f"are float32): its magnitude must be 0 or in [{_F32.tiny:.4g}, "
                    f"{_F32.max:.4g}]"
                )


def _build_group(where: str, group: str, kw: dict, cache: dict | None):
    """One group's NamedTuple from its {field: value}, by its validating constructor, float32-checked;
    `cache` (a dict, or None) remembers groups already built from the same values (the groups a grid
    point does not change are built once per sweep)."""
    key = (group, repr(sorted((k, type(v).__name__, _freeze(v)) for k, v in kw.items())))  # repr: -0.0
    if cache is not None and key in cache:
        return cache[key]
    try:
        built = _BUILDERS[group](dict(kw))
    except ValueError as exc:
        names = [k for k in kw if k.rsplit(".", 1)[-1] in str(exc)] or sorted(kw)
        keys = ", ".join(f"{group}.{k}" for k in names) or f"{group} defaults"
        raise ValueError(f"{where}: {keys}: {exc}") from None
    if group != "ngnet":
        _check_float32(where, group, built)
    if cache is not None:
        cache[key] = built
    return built


def _freeze(v):
    """A parameter value with arrays and lists as tuples of Python numbers."""
    if isinstance(v, (np.ndarray, list)):
        return tuple(np.asarray(v, dtype=object).ravel().tolist()) + (np.shape(v),)
    return v


def _build_lane(where: str, values: dict[str, Any], workers: int = 1, eval_trials: int = 0, cache: dict | None = None):
    """LaneParams from {dotted key: value}, via each group's validating constructor (`_build_group`),
    then the lane's step counts checked against the engine's int32 counters (`trial.lane_steps`, for
    teams of `workers`; and its `eval_trials` evaluation trials of the longest trial)."""
    per: dict[str, dict] = {g: {} for g in _BUILDERS}
    for key, v in values.items():
        group, field = key.split(".", 1)
        per[group][field] = v
    built = {group: _build_group(where, group, kw, cache) for group, kw in per.items()}
    lp = trial.LaneParams(
        env=built["env"],
        learner=built["learner"],
        reward=built["reward"],
        startup=built["startup"],
        trial=built["trial"],
        net=built["ngnet"],
        sensor=built["sensor"],
    )
    key = ("steps", id(lp.trial), id(lp.env), id(lp.learner))  # the groups it reads, alive in cache
    steps = cache.get(key) if cache is not None else None
    if steps is None:
        try:
            steps = trial.lane_steps(lp, workers)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        if cache is not None:
            cache[key] = steps
    if eval_trials * steps.trial_max > trial.MAX_LANE_STEPS:
        raise ValueError(
            f"{where}: [sweep] eval_trials, trial.walk_time, trial.switch_max: the "
            f"evaluation runs {eval_trials} trials of up to {steps.trial_max} learning steps, "
            f"{eval_trials * steps.trial_max} steps, more than the int32 lane step counter "
            f"holds ({trial.MAX_LANE_STEPS})"
        )
    return lp


def _check_lane_consistency(where: str, lanes_params) -> None:
    """Lanes must agree where the compiled program needs one value (dt, NGnet size)."""
    ref = lanes_params[0]
    for p in {id(p): p for p in lanes_params}.values():  # lanes of a grid point share one LaneParams
        if p.net.centres.shape != ref.net.centres.shape:
            raise ValueError(
                f"{where}: ngnet.n must be the same in every experiment "
                f"(the lanes share one compiled program), got {ref.net.centres.shape[0]}"
                f" and {p.net.centres.shape[0]} basis functions"
            )
        if abs(float(p.learner.dt) - robot.LEARN_DT) > 1e-9:
            raise ValueError(
                f"{where}: learner.dt must equal the environment's learning step {robot.LEARN_DT} s, got {p.learner.dt}"
            )


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """`--set KEY=VALUE` items -> {KEY: value}, each VALUE read as a TOML value (1, 0.1, "a", [1, 2]).

    KEY is a [sweep] key written `sweep.KEY` (e.g. sweep.seeds=10, sweep.init_policy="p.npz"), a
    [proxy] field written `proxy.FIELD` (e.g. proxy.friction=0.8) or a parameter key
    (e.g. trial.trials_after_success=100); parameter overrides win over [defaults], the experiments'
    own values and grids (a key swept by a grid cannot be overridden)."""
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. trial.trials_after_success=100")
        try:
            out[key] = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise ValueError(
                f"--set {item!r}: VALUE must be a TOML value (a number, true/false, a quoted string or a list)"
            ) from None
    return out


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_init_policy(path, net) -> InitPolicy:
    """The initial policy in file `path` (a cpgjax-policy file or an engine snapshot, module
    docstring) for a sweep whose NGnet is `net`. ValueError naming the file when it is missing,
    unreadable, malformed (missing arrays, wrong shapes, NaN) or of another NGnet layout."""

    path = Path(path)
    fname = str(path)
    if not path.is_file():
        raise ValueError(f"{fname}: no such policy file")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = list(z.files)
            snap = {k: z[k] for k in files if k != "metadata"}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{fname}: not a policy file (not a readable .npz archive: {exc})") from exc
    if "metadata" in files:  # a cpgjax-policy file: its own validating reader
        pf = policy.read_policy_file(path)
        arrays, kind = pf.arrays, "cpgjax-policy"
        source = {
            "format": policy.FORMAT_NAME,
            "created_utc": pf.metadata["created_utc"],
            "source": pf.metadata["source"],
        }
    else:  # a snapshot of a run directory (cpgjax/batch.py SnapshotWriter.save)
        arrays = {k: snap[k] for k in policy.ARRAY_SHAPES if k in snap}
        policy.check_arrays(arrays, f"{fname} (policy snapshot)", exc=ValueError)
        arrays, kind = {k: v.astype(np.float32) for k, v in arrays.items()}, "snapshot"
        source = {k: int(snap[k]) for k in ("lane", "trial") if k in snap and np.shape(snap[k]) == ()}
    for k in ("centres", "scales", "x_low", "x_high"):
        mine, theirs = np.asarray(getattr(net, k), np.float32), arrays[k]
        if mine.shape != theirs.shape or not np.allclose(mine, theirs, rtol=0, atol=1e-6):
            box = lambda lo, hi: f"{np.asarray(lo).tolist()}..{np.asarray(hi).tolist()} rad/s"  # noqa: E731
            raise ValueError(
                f"{fname}: the policy's NGnet ({arrays['centres'].shape[0]} basis functions "
                f"over {box(arrays['x_low'], arrays['x_high'])}) is not the sweep's "
                f"({net.centres.shape[0]} over {box(net.x_low, net.x_high)}; they differ "
                f"in {k}): set ngnet.n, ngnet.low, ngnet.high, ngnet.overlap to the "
                "policy's layout"
            )
    w = {k: np.asarray(arrays[k], np.float32) for k in ("w_mu", "w_c", "w_sigma")}
    digest = hashlib.sha256(b"".join(w[k].tobytes() for k in ("w_mu", "w_c", "w_sigma"))).hexdigest()
    return InitPolicy(str(path.resolve()), kind, w["w_mu"], w["w_c"], w["w_sigma"], _sha256_file(path), digest, source)


def _proxy_section(where: str, table) -> Any:
    """ProxyParams of a [proxy] table (field = value; omitted fields take the defaults)."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: must be a table of ProxyParams fields")
    defaults = proxy.ProxyParams()
    kw = {}
    for key, v in table.items():
        if key not in defaults._fields:
            raise ValueError(f"{where}: unknown key {key!r}; ProxyParams fields: {', '.join(defaults._fields)}")
        kw[key] = _check_type(where, key, v, getattr(defaults, key))
    try:
        return proxy.proxy_params(**kw)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def parse(text: str, path: str = "<string>", overrides: dict[str, Any] | None = None) -> Sweep:
    """Validate a sweep given as TOML text (see the module docstring), with optional `overrides`
    (see `parse_overrides`). ValueError on any problem; relative init_policy paths are relative to
    `path`'s directory (the current directory for a string)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    overrides = dict(overrides or {})
    head_over = {k.split(".", 1)[1]: overrides.pop(k) for k in list(overrides) if k.startswith("sweep.")}
    proxy_over = {k.split(".", 1)[1]: overrides.pop(k) for k in list(overrides) if k.startswith("proxy.")}
    unknown = set(doc) - set(SECTIONS)
    if unknown:
        raise ValueError(
            f"{path}: unknown section(s) {sorted(unknown)}; allowed: [sweep], [proxy], [defaults], [[experiment]]"
        )
    head = doc.get("sweep")
    if not isinstance(head, dict):
        raise ValueError(f'{path}: missing [sweep] table (with at least name = "...")')
    base = Path(path).parent  # init_policy paths in the file are relative to it
    if isinstance(head_over.get("init_policy"), str):  # ... and on the command line to the cwd
        head_over["init_policy"] = str(Path.cwd() / head_over["init_policy"])
    head = {**head, **head_over}
    bad = set(head) - SWEEP_KEYS
    if bad:
        raise ValueError(f"{path}: [sweep]: unknown key(s) {sorted(bad)}; allowed: {sorted(SWEEP_KEYS)}")
    name = head.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{path}: [sweep] name must be a string of letters, digits, '_', '.', '-', got {name!r}")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{path}: [sweep] description must be a string, got {description!r}")
    ints = {}
    for key, default, lo, hi in (
        ("seed", 0, 0, 2**31 - 1),
        ("seeds", 1, 1, 100_000),
        ("eval_trials", 3, 0, 1000),
        ("workers", 1, 1, 1024),
    ):
        v = head.get(key, default)
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise ValueError(f"{path}: [sweep] {key} must be an integer in [{lo}, {hi}], got {v!r}")
        ints[key] = v
    worker_update = head.get("worker_update", "sum")
    if worker_update not in ("sum", "mean"):
        raise ValueError(f'{path}: [sweep] worker_update must be "sum" or "mean", got {worker_update!r}')
    backend = head.get("backend", "auto")
    if backend not in BACKENDS:
        raise ValueError(f"{path}: [sweep] backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
    try:
        phys = robot.physics(head.get("physics_dt", robot.PHYSICS_DT), impl=head.get("physics_impl", "jax"))
    except ValueError as exc:
        raise ValueError(f"{path}: [sweep] {exc}") from None

    def policy_path(where: str, v) -> Path | None:
        if v is None:
            return None
        if not isinstance(v, str) or not v:
            raise ValueError(f"{where}: init_policy must be a path (a string), got {v!r}")
        return base / v  # an absolute v stays absolute

    head_policy = policy_path(f"{path}: [sweep]", head.get("init_policy"))

    proxy_p = None
    if "proxy" in doc or proxy_over:
        table = doc.get("proxy", {})
        if not isinstance(table, dict):
            raise ValueError(f"{path}: [proxy]: must be a table of ProxyParams fields")
        proxy_p = _proxy_section(f"{path}: [proxy]", {**table, **proxy_over})
    proxy_values = {key: getattr(proxy_p, f) for f, key in PROXY_LANE_KEYS.items()} if proxy_p is not None else {}

    allowed = _defaults_table()

    def check_values(where: str, table: dict) -> dict:
        out = {}
        for key, v in _flatten(table).items():
            if key not in allowed:
                group = key.split(".", 1)[0]
                near = sorted(k for k in allowed if k.startswith(group + "."))
                hint = (
                    f"; keys of {group!r}: {', '.join(near)}"
                    if near
                    else f"; parameter groups: {', '.join(sorted(_BUILDERS))}"
                )
                raise ValueError(f"{where}: unknown key {key!r}{hint}")
            out[key] = _check_type(where, key, v, allowed[key])
        return out

    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ValueError(f"{path}: [defaults] must be a table")
    defaults = check_values(f"{path}: [defaults]", defaults)
    forced = check_values(f"{path}: --set", overrides)

    experiments = doc.get("experiment")
    if not isinstance(experiments, list) or not experiments:
        raise ValueError(f"{path}: no [[experiment]] tables (need at least one)")
    lanes, params, seen, where_of = [], [], set(), []
    n_total, cache = 0, {}
    for i, exp in enumerate(experiments):
        ename = exp.get("name")
        where = f"{path}: experiment {i + 1}"
        if not isinstance(ename, str) or not _NAME.match(ename):
            raise ValueError(f"{where}: name must be a string of letters, digits, '_', '.', '-', got {ename!r}")
        where = f"{path}: experiment {ename!r}"
        if ename in seen:
            raise ValueError(f"{where}: duplicate experiment name")
        seen.add(ename)
        count = exp.get("count", 1)
        if not isinstance(count, int) or isinstance(count, bool) or not 1 <= count <= 100_000:
            raise ValueError(f"{where}: count must be an integer in [1, 100000], got {count!r}")
        grid = exp.get("grid", {})
        if not isinstance(grid, dict):
            raise ValueError(f"{where}: grid must be a table of lists")
        own_policy = policy_path(where, exp.get("init_policy"))
        init_path = head_policy if "init_policy" in head_over else own_policy or head_policy
        own = check_values(where, {k: v for k, v in exp.items() if k not in EXPERIMENT_KEYS})
        axes = []
        for key, vals in _flatten(grid).items():
            if not isinstance(vals, list) or not vals:
                raise ValueError(f"{where}: grid {key} must be a non-empty list of values, got {vals!r}")
            if key in own:
                raise ValueError(f"{where}: {key} is given both as a value and in the grid")
            if key in forced:
                raise ValueError(f"{where}: --set {key} would override the grid that sweeps it")
            axes.append([(key, v) for v in vals])
        n_total += math.prod(len(a) for a in axes) * count * ints["seeds"] * ints["workers"]
        if n_total > MAX_LANES:
            raise ValueError(
                f"{where}: the sweep has {n_total} lanes or more (grid points x count x "
                f"seeds x workers, summed over experiments), more than {MAX_LANES}"
            )
        for point in itertools.product(*axes):
            pvals = check_values(where, {k: v for k, v in point}) if point else {}
            values = {**proxy_values, **defaults, **own, **pvals, **forced}
            label = ename + (("[" + ",".join(f"{k}={v}" for k, v in pvals.items()) + "]") if pvals else "")
            if init_path is not None and "trial.w_sigma0" in values:
                raise ValueError(
                    f"{path}: experiment {label!r}: trial.w_sigma0 has no effect on lanes "
                    f"that start from init_policy (the file's w_sigma is used)"
                )
            lp = _build_lane(f"{path}: experiment {label!r}", values, ints["workers"], ints["eval_trials"], cache)
            given = {k: _jsonable(v) for k, v in values.items()}  # one dict for the point's lanes
            for c in range(count):
                for s in range(ints["seeds"]):
                    for w in range(ints["workers"]):
                        lane = len(lanes)
                        lanes.append(Lane(lane, label, ename, c, s, ints["seed"] + lane, given, init_path, w))
                        params.append(lp)
                        where_of.append(where)
    _check_lane_consistency(path, params)
    # initial policies: read once per file, checked against the (common) NGnet, before any compile
    read: dict[Path, InitPolicy] = {}
    for i, ln in enumerate(lanes):
        if ln.init is not None:
            if ln.init not in read:
                try:
                    read[ln.init] = read_init_policy(ln.init, params[0].net)
                except ValueError as exc:
                    hint = ""
                    if not Path(ln.init).is_file() and (base / "sweep.json").is_file():
                        hint = (
                            " (this file is a run directory's copy, and relative init_policy paths are"
                            " relative to the file: resume with the original sweep file, or give the"
                            " policy's absolute path)"
                        )
                    raise ValueError(f"{where_of[i]}: init_policy: {exc}{hint}") from None
            lanes[i] = ln._replace(init=read[ln.init])
    return Sweep(
        name,
        description,
        str(path),
        text,
        ints["eval_trials"],
        lanes,
        params,
        proxy_p,
        ints["workers"],
        worker_update,
        phys,
        backend,
    )


def load(path, overrides: dict[str, Any] | None = None) -> Sweep:
    """Read and validate a sweep file, with optional `overrides` (ValueError naming the file on any
    problem)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"sweep file not found: {p}")
    return parse(p.read_text(), str(p), overrides)


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def flat_params(tree, prefix: str = "") -> dict[str, Any]:
    """{dotted field: value} of a LaneParams (NGnet arrays left out: see `resolved`)."""
    out = {}
    for f in tree._fields:
        v = getattr(tree, f)
        key = f"{prefix}{f}"
        if hasattr(v, "_fields"):
            if f != "net":
                out.update(flat_params(v, key + "."))
        elif type(v) in (float, int, bool, str):
            out[key] = v
        else:
            out[key] = _jsonable(np.asarray(v).item() if np.ndim(v) == 0 else np.asarray(v))
    return out


_COMPACT_KEYS = ("n_lanes", "common", "points")  # resolved()'s layout, not part of sweep_id


def _same(a, b) -> bool:
    """a and b are the same JSON value (0.0 and -0.0, 1 and 1.0 and True told apart)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    if isinstance(a, (list, dict)):
        return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    return a == b


def _split_common(dicts: list[dict]) -> tuple[dict, list[dict]]:
    """({key: value} shared by every dict of `dicts`, each dict's remaining items). Dicts that
    are the same object are compared once."""
    first = dicts[0]
    common = dict(first)
    for d in {id(d): d for d in dicts[1:]}.values():
        if d is not first:
            for k in [k for k in common if k not in d or not _same(d[k], common[k])]:
                del common[k]
    rest: dict = {}
    for d in dicts:
        if id(d) not in rest:
            rest[id(d)] = {k: v for k, v in d.items() if k not in common}
    return common, [rest[id(d)] for d in dicts]


def resolved(sw: Sweep) -> dict:
    """The sweep as JSON-able data (a run directory's sweep.json), compact: linear in the lanes,
    with each parameter value written once where lanes share it.

    Lanes come in points: runs of consecutive lanes with one experiment label (grid point),
    LaneParams and initial policy, ordered count, then seed replicate, then worker (`parse`). Keys:
    name, description, eval_trials, the shared NGnet layout (ngnet), n_lanes, the [proxy]
    parameters (proxy), workers and worker_update (when workers > 1), physics_dt, physics_impl
    (when not "jax"); common: {"params": every lane's full parameter values (constructor defaults
    included) where all lanes agree, "values": the values as given (Lane.values) where all
    agree}; points: [{"lane": first lane, "lanes": how many, "experiment", "group", "count",
    "seeds", "seed": the first lane's seed (lane i of the point has seed + i), "params" and
    "values": the point's own where lanes differ, "init_policy": path, kind, hashes, source (if
    any)}]. `lane_entries` gives the per-lane view every reader uses.

    sweep_id (`sweep_id`): a hash of every lane's parameters and seed, the NGnet, the proxy, ... but
    not the initial policies' paths, file hashes and sources (their weights' hash is in it) nor the
    optional keys of the module docstring's "Identity" at their defaults (chunking and checkpoint
    settings are not part of it either: they do not change results). It is the hash of the
    per-lane form sweep.json had before it was compact, so existing run directories resume."""
    net = sw.params[0].net
    W = sw.workers
    runs = []  # [first lane, last lane + 1] of each point
    for i, (ln, p) in enumerate(zip(sw.lanes, sw.params)):
        prev = sw.lanes[i - 1] if i else None
        if (
            prev is None
            or ln.experiment != prev.experiment
            or p is not sw.params[i - 1]
            or ln.init is not prev.init
            or ln.values is not prev.values
        ):
            runs.append([i, i + 1])
        else:
            runs[-1][1] = i + 1
    heads = [sw.params[a] for a, _ in runs]
    common_p, varying, memo = {}, {}, {}

    def flat(p, f):  # one group's {dotted key: value}, once per group object
        g = getattr(p, f)
        if id(g) not in memo:
            memo[id(g)] = (g, flat_params(g, f + "."))
        return memo[id(g)][1]

    for f in (f for f in heads[0]._fields if f != "net"):  # group by group: most are one object
        c, _ = _split_common([flat(p, f) for p in {id(getattr(p, f)): p for p in heads}.values()])
        common_p.update(c)
        varying[f] = [k for k in flat(heads[0], f) if k not in c]
    own_p = [{k: flat(p, f)[k] for f, ks in varying.items() for k in ks} for p in heads]
    common_v, own_v = _split_common([sw.lanes[a].values for a, _ in runs])
    points = []
    for (a, b), pp, vv in zip(runs, own_p, own_v):
        ln = sw.lanes[a]
        count = max(x.index for x in sw.lanes[a:b]) + 1
        seeds = max(x.replicate for x in sw.lanes[a:b]) + 1
        want = ((j // (W * seeds), j // W % seeds, j % W, ln.seed + j) for j in range(b - a))
        if b - a != count * seeds * W or any(
            (x.index, x.replicate, x.worker, x.seed) != w for x, w in zip(sw.lanes[a:b], want)
        ):
            raise ValueError(
                f"{sw.path}: lanes {a}..{b - 1} are not in parse's order (count, seed "
                "replicate, worker; consecutive seeds)"
            )
        pt = {
            "lane": a,
            "lanes": b - a,
            "experiment": ln.experiment,
            "group": ln.group,
            "count": count,
            "seeds": seeds,
            "seed": ln.seed,
            "params": pp,
            "values": vv,
        }
        if ln.init is not None:
            pt["init_policy"] = {
                "path": ln.init.path,
                "kind": ln.init.kind,
                "file_sha256": ln.init.file_sha256,
                "weights_sha256": ln.init.weights_sha256,
                "source": ln.init.source,
            }
        points.append(pt)
    body = {
        "name": sw.name,
        "description": sw.description,
        "eval_trials": sw.eval_trials,
        "ngnet": {k: np.asarray(getattr(net, k)).tolist() for k in net._fields},
        "n_lanes": sw.n_lanes,
        "common": {"params": common_p, "values": common_v},
        "points": points,
    }
    if sw.proxy is not None:
        body["proxy"] = sw.proxy._asdict()
    if W > 1:  # absent at 1, so the ids of sweeps written before workers existed stay
        body["workers"], body["worker_update"] = W, sw.worker_update
    body["physics_dt"] = sw.physics.physics_dt
    if sw.physics.impl != "jax":  # absent for "jax", so the ids of sweeps written before it stay
        body["physics_impl"] = sw.physics.impl
    body["sweep_id"] = sweep_id(body)
    return body


class _LaneView(Sequence):
    """The per-lane entries of compact `resolved()` data, built on access (`lane_entries`)."""

    def __init__(self, res: dict):
        self._points, self._n = res["points"], int(res["n_lanes"])
        self._workers = int(res.get("workers", 1))
        self._first = [pt["lane"] for pt in self._points]
        self._common = res["common"]
        self._merged = (-1, None, None)  # the last point's (index, params, values): lanes come in runs

    def __len__(self) -> int:
        return self._n

    def ints(self, k: int, i: int) -> dict:
        """Lane i's integer fields (lane, index, replicate, seed, worker), i in point k."""
        pt, W = self._points[k], self._workers
        j = i - pt["lane"]
        return {
            "lane": i,
            "index": j // (W * pt["seeds"]),
            "replicate": j // W % pt["seeds"],
            "seed": pt["seed"] + j,
            "worker": j % W,
        }

    def entry(self, k: int, i: int) -> dict:
        """Lane i's entry, i in point k."""
        pt = self._points[k]
        if self._merged[0] != k:
            self._merged = (k, {**self._common["params"], **pt["params"]}, {**self._common["values"], **pt["values"]})
        e = self.ints(k, i)
        entry = {
            "lane": i,
            "experiment": pt["experiment"],
            "group": pt["group"],
            "index": e["index"],
            "replicate": e["replicate"],
            "seed": e["seed"],
            "values": self._merged[2],
            "params": self._merged[1],
        }
        if self._workers > 1:
            entry["worker"] = e["worker"]
        if "init_policy" in pt:
            entry["init_policy"] = pt["init_policy"]
        return entry

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self._n))]
        i = int(i) + (self._n if i < 0 else 0)
        if not 0 <= i < self._n:
            raise IndexError(f"lane {i} out of range (the sweep has {self._n} lanes)")
        return self.entry(bisect.bisect_right(self._first, i) - 1, i)

    def __iter__(self):
        for k, pt in enumerate(self._points):
            for i in range(pt["lane"], pt["lane"] + pt["lanes"]):
                yield self.entry(k, i)


def lane_entries(res: dict) -> Sequence:
    """Every lane's entry of `resolved()` data (a run directory's sweep.json, compact or written
    before it was): a sequence of n_lanes dicts {"lane", "experiment", "group", "index",
    "replicate", "seed", "values", "params" (every parameter's value), "worker" (teams only),
    "init_policy" (if any)}. Compact data's entries are built on access, and consecutive lanes of
    one point share their "params" and "values" dicts: read them, do not change them."""
    return res["lanes"] if "lanes" in res else _LaneView(res)


def _id_params(params: dict) -> dict:
    """`params` without the optional keys at their defaults (module docstring, "Identity")."""
    return {k: v for k, v in params.items() if not (k in _ID_OPTIONAL and v == _ID_OPTIONAL[k])}


def _json_items(d: dict) -> list[tuple[str, str]]:
    """[(key, 'json(key): json(value)')] of `d` in json.dumps(sort_keys=True)'s order."""
    return [(k, json.dumps(k) + ": " + json.dumps(v, sort_keys=True)) for k, v in sorted(d.items())]


def _lane_templates(res: dict):
    """(template, per-lane fields) of the identity's lane objects: template.format_map(fields) is
    json.dumps(lane, sort_keys=True) of the lane's entry (`lane_entries`) with init_policy replaced
    by its weights' hash and the optional parameters at their defaults dropped (`_id_params`). One
    template per point of compact data (its lanes differ only in the integer fields), one per lane
    of the per-lane form. A point's params text is spliced from the common parameters' JSON,
    serialised once, and the point's own."""

    def esc(text: str) -> str:  # literal text inside a str.format template
        return text.replace("{", "{{").replace("}", "}}")

    def template(entry: dict, varying: tuple, params_text: str) -> str:
        parts = {
            k: "{" + k + "}" if k in varying else esc(json.dumps(v, sort_keys=True))
            for k, v in entry.items()
            if k not in ("init_policy", "params")
        }
        if "init_policy" in entry:
            parts["init_policy"] = esc(json.dumps(entry["init_policy"]["weights_sha256"]))
        parts["params"] = esc(params_text)
        return "{{" + ", ".join(esc(json.dumps(k)) + ": " + p for k, p in sorted(parts.items())) + "}}"

    if "lanes" in res:
        for entry in res["lanes"]:
            yield template(entry, (), json.dumps(_id_params(entry["params"]), sort_keys=True)), ({},)
        return
    common = _json_items(_id_params(res["common"]["params"]))
    layouts: dict = {}  # own keys -> the common JSON between them

    def params_text(own: dict) -> str:
        mine = _json_items(_id_params(own))
        keys = tuple(k for k, _ in mine)
        if keys not in layouts:
            rest = [(k, s) for k, s in common if k not in own]
            cut = [bisect.bisect_left([k for k, _ in rest], k) for k in keys]
            layouts[keys] = [", ".join(s for _, s in rest[a:b]) for a, b in zip([0] + cut, cut + [len(rest)])]
        segs = layouts[keys]
        pieces = [segs[0]] + [p for (_, s), seg in zip(mine, segs[1:]) for p in (s, seg)]
        return "{" + ", ".join(p for p in pieces if p) + "}"

    view = _LaneView(res)
    varying = ("lane", "index", "replicate", "seed", "worker")
    for k, pt in enumerate(res["points"]):
        lanes = range(pt["lane"], pt["lane"] + pt["lanes"])
        yield (
            template(view.entry(k, pt["lane"]), varying, params_text(pt["params"])),
            (view.ints(k, i) for i in lanes),
        )


def sweep_id(res: dict) -> str:
    """The identity of `resolved()` data, compact or per-lane (a sweep.json written before it was
    compact): 16 hex digits of sha256(json.dumps(ident, sort_keys=True)), ident being the per-lane
    form (`_lane_templates`' lane objects under "lanes", and every other top-level key but sweep_id,
    the compact layout's keys and a nominal physics_dt). The JSON text is fed to the hash piece by
    piece, one template per point, so time is linear in the lanes and memory in the points."""
    head = {k: v for k, v in res.items() if k not in ("sweep_id", "lanes") + _COMPACT_KEYS}
    if head.get("physics_dt") == _nominal_physics_dt():
        del head["physics_dt"]
    h = hashlib.sha256(b"{")
    for n, k in enumerate(sorted([*head, "lanes"])):
        h.update((", " if n else "").encode() + json.dumps(k).encode() + b": ")
        if k != "lanes":
            h.update(json.dumps(head[k], sort_keys=True).encode())
            continue
        h.update(b"[")
        sep = b""
        for tmpl, rows in _lane_templates(res):
            for row in rows:
                h.update(sep + tmpl.format_map(row).encode())
                sep = b", "
        h.update(b"]")
    h.update(b"}")
    return h.hexdigest()[:16]


def read_resolved(run_dir) -> tuple[dict, Sequence]:
    """(resolved sweep, its lanes) of a run directory: ``RUN_DIR/sweep.json`` (`resolved`) and
    its per-lane entries (`lane_entries`). ValueError naming the directory
    when it has no sweep.json, naming the file when it is not such JSON."""
    run_dir = Path(run_dir)
    sj = run_dir / "sweep.json"
    if not sj.is_file():
        raise ValueError(f"{run_dir}: not a run directory of `cpgjax sweep` (no sweep.json)")
    try:
        res = json.loads(sj.read_text())  # UnicodeDecodeError and JSONDecodeError are ValueErrors
    except ValueError as exc:
        raise ValueError(f"{sj}: unreadable resolved sweep ({exc})") from None
    try:
        lanes = lane_entries(res)
        len(lanes)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{sj}: unreadable resolved sweep (no lanes: {type(exc).__name__} {exc})") from None
    return res, lanes


def _nominal_physics_dt() -> float:
    return robot.NOMINAL.physics_dt


def physics_from_resolved(res: dict, with_impl: bool = False):
    """The robot.Physics of `resolved()` data (a run directory's sweep.json); robot.NOMINAL when
    it records no physics_dt (written before the key existed). with_impl: with the run's MJX
    implementation (`physics_impl`, absent = "jax"), which its batch state and checkpoints depend
    on (ValueError where Warp is needed and missing); without, the JAX implementation, on which
    evaluation and export replay a run whatever it learned with (the same physics)."""
    impl = res.get("physics_impl", "jax") if with_impl else "jax"
    return robot.physics(res.get("physics_dt", robot.PHYSICS_DT), impl=impl)


def params_from_resolved(res: dict, lane: int):
    """The LaneParams of `lane`, rebuilt (and validated) from `resolved()` data (a run directory's
    sweep.json): every field from its recorded value (fields a sweep.json written before they
    existed lacks take their defaults), the NGnet from the recorded arrays."""
    entry = lane_entries(res)[lane]
    vals = {k: v for k, v in entry["params"].items() if not k.startswith("ngnet.")}
    p = _build_lane(f"sweep.json lane {lane}", vals, int(res.get("workers", 1)), int(res.get("eval_trials", 0)))
    net = ngnet.NGnet(**{k: jnp.asarray(np.asarray(v, np.float32)) for k, v in res["ngnet"].items()})
    return p._replace(net=net)


def stacked(params: list):
    """Stack per-lane LaneParams along a leading lane axis (float32 / int32 / bool arrays). Lanes
    holding the same LaneParams object (a grid point's, `parse`) are stacked once and repeated."""
    first: dict[int, int] = {}
    idx = np.fromiter((first.setdefault(id(p), len(first)) for p in params), np.int64, len(params))
    distinct = list({id(p): p for p in params}.values())  # in first-seen order, as `first` numbers them

    def stack(*xs):
        a = np.stack([np.asarray(x) for x in xs])
        if a.dtype.kind == "f":
            a = a.astype(np.float32)
        elif a.dtype.kind in "iu":
            a = a.astype(np.int32)
        elif a.dtype.kind != "b":
            raise ValueError(f"cannot stack a non-numeric parameter ({a.dtype})")
        return jnp.asarray(a[idx])

    return jax.tree.map(stack, *distinct)


def init_weights(sw: Sweep):
    """trial.PolicyWeights of every lane, stacked (L, K), (L, K), (L,) float32: the lane's
    init_policy, or learner.init's w_mu = w_c = 0 and w_sigma = trial.w_sigma0."""
    K, L = int(sw.params[0].net.centres.shape[0]), sw.n_lanes
    w_mu, w_c = np.zeros((L, K), np.float32), np.zeros((L, K), np.float32)
    w_sigma = np.fromiter((p.trial.w_sigma0 for p in sw.params), np.float32, L)
    for i, ln in enumerate(sw.lanes):
        if ln.init is not None:
            w_mu[i], w_c[i], w_sigma[i] = ln.init.w_mu, ln.init.w_c, ln.init.w_sigma
    return trial.PolicyWeights(jnp.asarray(w_mu), jnp.asarray(w_c), jnp.asarray(w_sigma))


def lane_keys(sw: Sweep):
    """(L, 2) uint32 root keys, jax.random.PRNGKey(seed) per lane (vmapped: one dispatch, not one per
    lane; seeds are below 2**32, `parse`'s seed and lane bounds)."""
    seeds = np.fromiter((ln.seed for ln in sw.lanes), np.uint32, sw.n_lanes)
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))


def check_chunk(sw: Sweep, chunk_steps: int) -> None:
    """ValueError naming the option and the keys when chunks of `chunk_steps` steps would give a
    lane more policy snapshots than the engine's ring holds (trial.SNAPSHOT_SLOTS, emptied after
    each chunk): fall-free trials of at least settle + ramp + switch_min + walk_time steps end at
    most ceil(chunk_steps / that) times per chunk, with a snapshot every snapshot_every of them
    (a run of falls can still be shorter: the engine stops then, batch.run_sweep)."""
    for p in {id(p): p for p in sw.params}.values():
        st = trial.lane_steps(p, sw.workers)
        shortest, every = st.switch_min + st.walk, int(p.trial.snapshot_every)
        snaps = (-(-chunk_steps // shortest) - 1) // every + 1
        if snaps > trial.SNAPSHOT_SLOTS:
            raise ValueError(
                f"{sw.path}: --chunk-steps {chunk_steps}: with fall-free trials of "
                f"{shortest} learning steps (env.robot.settle_time + env.robot.ramp_time + "
                f"trial.switch_min, then trial.walk_time) and a snapshot every "
                f"trial.snapshot_every = {every} trials, a lane takes up to {snaps} policy "
                f"snapshots per chunk, more than the engine's {trial.SNAPSHOT_SLOTS} slots: use "
                f"--chunk-steps <= {trial.SNAPSHOT_SLOTS * every * shortest} or a larger "
                "trial.snapshot_every"
            )
