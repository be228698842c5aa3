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
                                 # paper; beyond it: cpgjax/trial.py share_weights, issue 6)
    worker_update = "sum"        # how a team's increments combine: "sum" (default) or "mean"
    physics_dt = 0.004           # s, MuJoCo timestep (default 0.004, chosen by measurement,
                                 # reports/robot.md; 0.008 = 2 physics steps per 16 ms learning
                                 # step, the measured faster option, reports/performance.md; the
                                 # paper does not give its simulator's step). Must divide 0.016
                                 # (cpgjax/robot.py Physics); the CPG keeps its 1 ms Euler step.
    physics_impl = "jax"         # MJX's implementation: "jax" (default) or "warp" (MuJoCo Warp,
                                 # needs warp-lang; one device; faster on a GPU,
                                 # benchmarks/warp_speed.py; cpgjax/robot.py "Implementation")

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
``cpgjax-policy`` file (`cpgjax export`, cpgjax/export.py) or a policy snapshot of a run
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
lanes, each with its own seed, sharing one learner). Everything is validated here, before anything is traced: unknown sections or keys,
values of the wrong type (a number where a number is expected, an integer for counts, a string
for names) and values outside a constructor's range raise one ValueError naming the file, the
experiment, the key and the allowed range.

Identity (`resolved`'s sweep_id): a hash of every lane's parameters and seed, the NGnet, the
initial policies' weights, the proxy, the workers, the physics timestep and implementation.
Parameters and sections added after run directories existed (sensor.obs_delay and
sensor.obs_noise at their default 0, no init_policy, no [proxy], workers = 1, physics_dt at the
nominal 0.004, physics_impl "jax") are left out of the hash, so a sweep that does not use them
keeps the id it had before and its run directory still resumes. sweep.json records physics_dt
always (absent in older ones: nominal), physics_impl when it is not "jax" (like workers: absent =
"jax"; a Warp run's batch state, hence its checkpoints, differs from a JAX one's).
"""
from __future__ import annotations

import hashlib
import itertools
import json
import re
import tomllib
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

SWEEP_KEYS = {"name", "description", "seed", "seeds", "eval_trials", "init_policy", "workers",
              "worker_update", "physics_dt", "physics_impl"}
EXPERIMENT_KEYS = {"name", "count", "grid", "init_policy"}
SECTIONS = ("sweep", "proxy", "defaults", "experiment")
_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
# [proxy] field -> the lane parameter it sets (cpgjax/proxy.py: proxy_env and the controller's
# input corruption); tests/test_proxy_learning.py checks this against proxy.proxy_env.
PROXY_LANE_KEYS = {"torque_limit": "env.robot.torque_limit", "gyro_cutoff": "env.robot.gyro_cutoff",
                   "gyro_delay": "sensor.obs_delay", "gyro_noise": "sensor.obs_noise"}
# Parameters left out of sweep_id while at these values (module docstring, "Identity").
_ID_OPTIONAL = {"sensor.obs_delay": 0, "sensor.obs_noise": 0.0}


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
    it; robot.NOMINAL when both keys are absent)."""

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

    @property
    def n_lanes(self) -> int:
        return len(self.lanes)


# Builders: each takes its group's {field: value} dict and calls the validating constructor.
def _build_learner(kw):
    from cpgjax.learner import kimura_params
    return kimura_params(**kw)


def _build_reward(kw):
    from cpgjax.reward import reward_params
    return reward_params(**kw)


def _build_trial(kw):
    from cpgjax.trial import trial_params
    return trial_params(**kw)


def _build_startup(kw):
    from cpgjax.startup import startup_params
    return startup_params(**kw)


def _build_ngnet(kw):
    from cpgjax.ngnet import ngnet_grid
    return ngnet_grid(**kw)


def _build_sensor(kw):
    from cpgjax.trial import sensor_params
    return sensor_params(**kw)


def _build_env(kw):
    from cpgjax.robot import env_params
    flat = {k.split(".", 1)[1]: v for k, v in kw.items() if "." in k}
    return env_params(kw.get("cpg_set", "walking"), **flat)


def _defaults_table() -> dict[str, Any]:
    """{dotted key: default value} of every settable parameter (the allowed keys and their types)."""
    from cpgjax import learner, reward, robot, startup, trial
    table: dict[str, Any] = {}
    for group, nt in (("learner", learner.KimuraParams()), ("reward", reward.RewardParams()),
                      ("trial", trial.TrialParams()), ("startup", startup.startup_params()),
                      ("sensor", trial.SensorParams())):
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


_BUILDERS = {"learner": _build_learner, "reward": _build_reward, "trial": _build_trial,
             "startup": _build_startup, "env": _build_env, "ngnet": _build_ngnet,
             "sensor": _build_sensor}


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
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list"}.get(type(v), type(v).__name__)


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
        ok = (arr is not None and arr.shape == shape
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in arr.ravel()))
        want = f"a list of numbers of shape {list(shape)}"
        value = np.asarray(value, dtype=np.float64) if ok else value
    if not ok:
        raise ValueError(f"{where}: {key} must be {want}, got {_type_name(value)} {value!r}")
    return value


def _build_lane(where: str, values: dict[str, Any]):
    """LaneParams from {dotted key: value}, via each group's validating constructor."""
    from cpgjax.trial import LaneParams
    per: dict[str, dict] = {g: {} for g in _BUILDERS}
    for key, v in values.items():
        group, field = key.split(".", 1)
        per[group][field] = v
    built = {}
    for group, kw in per.items():
        try:
            built[group] = _BUILDERS[group](kw)
        except ValueError as exc:
            names = [k for k in kw if k.rsplit(".", 1)[-1] in str(exc)] or sorted(kw)
            keys = ", ".join(f"{group}.{k}" for k in names) or f"{group} defaults"
            raise ValueError(f"{where}: {keys}: {exc}") from None
    return LaneParams(env=built["env"], learner=built["learner"], reward=built["reward"],
                      startup=built["startup"], trial=built["trial"], net=built["ngnet"],
                      sensor=built["sensor"])


def _check_lane_consistency(where: str, lanes_params) -> None:
    """Lanes must agree where the compiled program needs one value (dt, NGnet size)."""
    from cpgjax import robot
    ref = lanes_params[0]
    for p in lanes_params:
        if p.net.centres.shape != ref.net.centres.shape:
            raise ValueError(f"{where}: ngnet.n must be the same in every experiment "
                             f"(the lanes share one compiled program), got {ref.net.centres.shape[0]}"
                             f" and {p.net.centres.shape[0]} basis functions")
        if abs(float(p.learner.dt) - robot.LEARN_DT) > 1e-9:
            raise ValueError(f"{where}: learner.dt must equal the environment's learning step "
                             f"{robot.LEARN_DT} s, got {p.learner.dt}")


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
            raise ValueError(f"--set {item!r}: VALUE must be a TOML value (a number, true/false, "
                             f"a quoted string or a list)") from None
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
    import zipfile

    from cpgjax import export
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
        pf = export.read_policy_file(path)
        arrays, kind = pf.arrays, "cpgjax-policy"
        source = {"format": export.FORMAT_NAME, "created_utc": pf.metadata["created_utc"],
                  "source": pf.metadata["source"]}
    else:  # a snapshot of a run directory (cpgjax/batch.py _Policy.save)
        arrays = {k: snap[k] for k in export.ARRAY_SHAPES if k in snap}
        export._check_arrays(arrays, f"{fname} (policy snapshot)", exc=ValueError)
        arrays, kind = {k: v.astype(np.float32) for k, v in arrays.items()}, "snapshot"
        source = {k: int(snap[k]) for k in ("lane", "trial") if k in snap and np.shape(snap[k]) == ()}
    for k in ("centres", "scales", "x_low", "x_high"):
        mine, theirs = np.asarray(getattr(net, k), np.float32), arrays[k]
        if mine.shape != theirs.shape or not np.allclose(mine, theirs, rtol=0, atol=1e-6):
            box = lambda lo, hi: f"{np.asarray(lo).tolist()}..{np.asarray(hi).tolist()} rad/s"  # noqa: E731
            raise ValueError(f"{fname}: the policy's NGnet ({arrays['centres'].shape[0]} basis functions "
                             f"over {box(arrays['x_low'], arrays['x_high'])}) is not the sweep's "
                             f"({net.centres.shape[0]} over {box(net.x_low, net.x_high)}; they differ "
                             f"in {k}): set ngnet.n, ngnet.low, ngnet.high, ngnet.overlap to the "
                             "policy's layout")
    w = {k: np.asarray(arrays[k], np.float32) for k in ("w_mu", "w_c", "w_sigma")}
    digest = hashlib.sha256(b"".join(w[k].tobytes() for k in ("w_mu", "w_c", "w_sigma"))).hexdigest()
    return InitPolicy(str(path.resolve()), kind, w["w_mu"], w["w_c"], w["w_sigma"],
                      _sha256_file(path), digest, source)


def _proxy_section(where: str, table) -> Any:
    """ProxyParams of a [proxy] table (field = value; omitted fields take the defaults)."""
    from cpgjax import proxy
    if not isinstance(table, dict):
        raise ValueError(f"{where}: must be a table of ProxyParams fields")
    defaults = proxy.ProxyParams()
    kw = {}
    for key, v in table.items():
        if key not in defaults._fields:
            raise ValueError(f"{where}: unknown key {key!r}; ProxyParams fields: "
                             f"{', '.join(defaults._fields)}")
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
        raise ValueError(f"{path}: unknown section(s) {sorted(unknown)}; allowed: [sweep], [proxy], "
                         "[defaults], [[experiment]]")
    head = doc.get("sweep")
    if not isinstance(head, dict):
        raise ValueError(f"{path}: missing [sweep] table (with at least name = \"...\")")
    base = Path(path).parent  # init_policy paths in the file are relative to it
    if isinstance(head_over.get("init_policy"), str):  # ... and on the command line to the cwd
        head_over["init_policy"] = str(Path.cwd() / head_over["init_policy"])
    head = {**head, **head_over}
    bad = set(head) - SWEEP_KEYS
    if bad:
        raise ValueError(f"{path}: [sweep]: unknown key(s) {sorted(bad)}; allowed: {sorted(SWEEP_KEYS)}")
    name = head.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{path}: [sweep] name must be a string of letters, digits, '_', '.', '-', "
                         f"got {name!r}")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{path}: [sweep] description must be a string, got {description!r}")
    ints = {}
    for key, default, lo, hi in (("seed", 0, 0, 2**31 - 1), ("seeds", 1, 1, 100_000),
                                 ("eval_trials", 3, 0, 1000), ("workers", 1, 1, 1024)):
        v = head.get(key, default)
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise ValueError(f"{path}: [sweep] {key} must be an integer in [{lo}, {hi}], got {v!r}")
        ints[key] = v
    worker_update = head.get("worker_update", "sum")
    if worker_update not in ("sum", "mean"):
        raise ValueError(f"{path}: [sweep] worker_update must be \"sum\" or \"mean\", got {worker_update!r}")
    from cpgjax import robot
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
    proxy_values = ({key: getattr(proxy_p, f) for f, key in PROXY_LANE_KEYS.items()}
                    if proxy_p is not None else {})

    allowed = _defaults_table()

    def check_values(where: str, table: dict) -> dict:
        out = {}
        for key, v in _flatten(table).items():
            if key not in allowed:
                group = key.split(".", 1)[0]
                near = sorted(k for k in allowed if k.startswith(group + "."))
                hint = (f"; keys of {group!r}: {', '.join(near)}" if near else
                        f"; parameter groups: {', '.join(sorted(_BUILDERS))}")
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
    for i, exp in enumerate(experiments):
        ename = exp.get("name")
        where = f"{path}: experiment {i + 1}"
        if not isinstance(ename, str) or not _NAME.match(ename):
            raise ValueError(f"{where}: name must be a string of letters, digits, '_', '.', '-', "
                             f"got {ename!r}")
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
        init_path = (head_policy if "init_policy" in head_over else own_policy or head_policy)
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
        for point in itertools.product(*axes):
            pvals = check_values(where, {k: v for k, v in point}) if point else {}
            values = {**proxy_values, **defaults, **own, **pvals, **forced}
            label = ename + (("[" + ",".join(f"{k}={v}" for k, v in pvals.items()) + "]") if pvals else "")
            if init_path is not None and "trial.w_sigma0" in values:
                raise ValueError(f"{path}: experiment {label!r}: trial.w_sigma0 has no effect on lanes "
                                 f"that start from init_policy (the file's w_sigma is used)")
            lp = _build_lane(f"{path}: experiment {label!r}", values)
            for c in range(count):
                for s in range(ints["seeds"]):
                    for w in range(ints["workers"]):
                        lane = len(lanes)
                        lanes.append(Lane(lane, label, ename, c, s, ints["seed"] + lane,
                                          {k: _jsonable(v) for k, v in values.items()}, init_path, w))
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
                        hint = (" (this file is a run directory's copy, and relative init_policy paths are"
                                " relative to the file: resume with the original sweep file, or give the"
                                " policy's absolute path)")
                    raise ValueError(f"{where_of[i]}: init_policy: {exc}{hint}") from None
            lanes[i] = ln._replace(init=read[ln.init])
    return Sweep(name, description, str(path), text, ints["eval_trials"], lanes, params, proxy_p,
                 ints["workers"], worker_update, phys)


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
        else:
            out[key] = _jsonable(np.asarray(v).item() if np.ndim(v) == 0 else np.asarray(v))
    return out


def resolved(sw: Sweep) -> dict:
    """The sweep as JSON-able data: every lane's full parameter values (constructor defaults
    included), seed and initial policy (path, kind, hashes, source), the shared NGnet layout, the
    [proxy] parameters, and `sweep_id`, a hash of all that but the initial policies' paths, file
    hashes and sources (their weights' hash is in it) and the optional keys of the module
    docstring's "Identity" at their defaults (chunking and checkpoint settings are not part of it
    either: they do not change results)."""
    net = sw.params[0].net
    lanes = []
    for ln, p in zip(sw.lanes, sw.params):
        entry = {"lane": ln.lane, "experiment": ln.experiment, "group": ln.group,
                 "index": ln.index, "replicate": ln.replicate, "seed": ln.seed,
                 "values": ln.values, "params": flat_params(p)}
        if sw.workers > 1:
            entry["worker"] = ln.worker
        if ln.init is not None:
            entry["init_policy"] = {"path": ln.init.path, "kind": ln.init.kind,
                                    "file_sha256": ln.init.file_sha256,
                                    "weights_sha256": ln.init.weights_sha256,
                                    "source": ln.init.source}
        lanes.append(entry)
    body = {
        "name": sw.name, "description": sw.description, "eval_trials": sw.eval_trials,
        "ngnet": {k: np.asarray(getattr(net, k)).tolist() for k in net._fields},
        "lanes": lanes,
    }
    if sw.proxy is not None:
        body["proxy"] = sw.proxy._asdict()
    if sw.workers > 1:  # absent at 1, so the ids of sweeps written before workers existed stay
        body["workers"], body["worker_update"] = sw.workers, sw.worker_update
    body["physics_dt"] = sw.physics.physics_dt
    if sw.physics.impl != "jax":  # absent for "jax", so the ids of sweeps written before it stay
        body["physics_impl"] = sw.physics.impl
    nominal_dt = sw.physics.physics_dt == _nominal_physics_dt()
    ident = {**{k: v for k, v in body.items() if not (k == "physics_dt" and nominal_dt)}, "lanes": [
        {**{k: v for k, v in e.items() if k != "init_policy"},
         "params": {k: v for k, v in e["params"].items()
                    if not (k in _ID_OPTIONAL and v == _ID_OPTIONAL[k])},
         **({"init_policy": e["init_policy"]["weights_sha256"]} if "init_policy" in e else {})}
        for e in lanes]}
    body["sweep_id"] = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]
    return body


def _nominal_physics_dt() -> float:
    from cpgjax import robot
    return robot.NOMINAL.physics_dt


def physics_from_resolved(res: dict, with_impl: bool = False):
    """The robot.Physics of `resolved()` data (a run directory's sweep.json); robot.NOMINAL when
    it records no physics_dt (written before the key existed). with_impl: with the run's MJX
    implementation (`physics_impl`, absent = "jax"), which its batch state and checkpoints depend
    on (ValueError where Warp is needed and missing); without, the JAX implementation, on which
    evaluation and export replay a run whatever it learned with (the same physics)."""
    from cpgjax import robot
    impl = res.get("physics_impl", "jax") if with_impl else "jax"
    return robot.physics(res.get("physics_dt", robot.PHYSICS_DT), impl=impl)


def params_from_resolved(res: dict, lane: int):
    """The LaneParams of `lane`, rebuilt (and validated) from `resolved()` data (a run directory's
    sweep.json): every field from its recorded value (fields a sweep.json written before they
    existed lacks take their defaults), the NGnet from the recorded arrays."""
    import jax.numpy as jnp
    from cpgjax.ngnet import NGnet
    entry = res["lanes"][lane]
    vals = {k: v for k, v in entry["params"].items() if not k.startswith("ngnet.")}
    p = _build_lane(f"sweep.json lane {lane}", vals)
    net = NGnet(**{k: jnp.asarray(np.asarray(v, np.float32)) for k, v in res["ngnet"].items()})
    return p._replace(net=net)


def stacked(params: list):
    """Stack per-lane LaneParams along a leading lane axis (float32 / int32 / bool arrays)."""
    import jax
    import jax.numpy as jnp

    def stack(*xs):
        a = np.stack([np.asarray(x) for x in xs])
        if a.dtype.kind == "f":
            a = a.astype(np.float32)
        elif a.dtype.kind in "iu":
            a = a.astype(np.int32)
        elif a.dtype.kind != "b":
            raise ValueError(f"cannot stack a non-numeric parameter ({a.dtype})")
        return jnp.asarray(a)

    return jax.tree.map(stack, *params)


def init_weights(sw: Sweep):
    """trial.PolicyWeights of every lane, stacked (L, K), (L, K), (L,) float32: the lane's
    init_policy, or learner.init's w_mu = w_c = 0 and w_sigma = trial.w_sigma0."""
    import jax.numpy as jnp
    from cpgjax.trial import PolicyWeights
    K = int(sw.params[0].net.centres.shape[0])
    zero = np.zeros(K, np.float32)
    rows = [(ln.init.w_mu, ln.init.w_c, ln.init.w_sigma) if ln.init is not None
            else (zero, zero, np.float32(p.trial.w_sigma0)) for ln, p in zip(sw.lanes, sw.params)]
    return PolicyWeights(*(jnp.asarray(np.stack(col).astype(np.float32)) for col in zip(*rows)))


def lane_keys(sw: Sweep):
    """(L, 2) uint32 root keys, jax.random.PRNGKey(seed) per lane."""
    import jax
    import jax.numpy as jnp
    return jnp.stack([jax.random.PRNGKey(ln.seed) for ln in sw.lanes])


# `cpgjax sweep FILE --out DIR`: the command line (cpgjax/cli.py dispatches here).
def add_arguments(parser) -> None:
    parser.add_argument("file", help="sweep file (TOML), e.g. sweeps/table1_straight.toml")
    parser.add_argument("--out", required=True, help="run directory; resumed if it holds a "
                        "checkpoint of the same sweep, refused if it holds another sweep")
    parser.add_argument("--chunk-steps", type=int, default=500,
                        help="16 ms learning steps per jitted chunk (default 500 = 8 s)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="stop when the lanes reach this many learning steps (whole chunks)")
    parser.add_argument("--max-seconds", type=float, default=None,
                        help="stop (with a checkpoint) after this wall time; rerun to continue")
    parser.add_argument("--checkpoint-every", type=int, default=20,
                        help="chunks between Orbax checkpoints (default 20)")
    parser.add_argument("--keep", type=int, default=3, help="checkpoints kept (default 3)")
    parser.add_argument("--finish", action="store_true",
                        help="at the cap, evaluate every lane's current policy (eval.csv) even if "
                        "some lanes are still running; a later resume discards that evaluation")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter for every lane (e.g. trial.trials_after_success=100)"
                        " or a [sweep] key (sweep.seeds=10); repeatable; part of the sweep's identity")


def run(args) -> int:
    sw = load(args.file, parse_overrides(args.set))  # validated before anything is imported from the engine or compiled
    from cpgjax import batch
    r = batch.run_sweep(sw, args.out, chunk_steps=args.chunk_steps, max_steps=args.max_steps,
                        max_seconds=args.max_seconds, checkpoint_every=args.checkpoint_every,
                        keep=args.keep, progress=not args.quiet, finish=args.finish)
    state = "complete" if r.complete else "stopped early (rerun the same command to resume)"
    print(f"{sw.name}: {r.trials} trials, {r.steps} steps, {r.wall_s:.1f} s wall "
          f"(compile {r.compile_s:.1f} s): {state}; results in {r.out}")
    return 0
