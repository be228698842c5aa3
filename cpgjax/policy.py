"""Policy files: the versioned `cpgjax-policy` format, its validating reader and its writer (NumPy only).

A learned policy leaves the batch engine as ONE self-contained ``.npz`` file (NumPy's zip of
``.npy`` arrays, readable with ``numpy.load(path, allow_pickle=False)``) that holds everything
needed to rebuild the controller -- in JAX (`cpgjax.export.load_policy`) or in NumPy with native
MuJoCo (`cpgjax.numpy_controller`) -- without the run directory or the sweep file. The engine's
per-lane policy snapshots in a run directory (`read_snapshot`, `latest_snapshot`) hold the same
arrays without the metadata.

Usage::

    cpgjax export runs/table1 --lane 5 --latest --out kS1_lane5.npz --check 20
    python -c "from cpgjax.numpy_controller import run_policy; print(run_policy('kS1_lane5.npz'))"

    from cpgjax.export import load_policy      # JAX side: NGnet, LearnerState, LaneParams
    pol = load_policy("kS1_lane5.npz")          # pol.lane_params.env.cpg.tau_cpg, pol.controller, ...

Format ``cpgjax-policy``, version 1
-----------------------------------
Arrays (float32 unless noted; K = number of NGnet basis functions, 225 for the paper's 15 x 15):

=============  =======  =====================================================================
key            shape    meaning
=============  =======  =====================================================================
``centres``    (K, 2)   NGnet centres c_k over (roll rate, pitch rate), rad/s (eq 31)
``scales``     (K, 2)   NGnet per-axis inverse widths s_k, s/rad (eq 31)
``x_low``      (2,)     lower corner of the NGnet input box, rad/s (inputs are clipped to it)
``x_high``     (2,)     upper corner of the NGnet input box, rad/s
``w_mu``       (K,)     policy-mean weights (eq 32); the deployed (deterministic) action is
                        a5 = a5_max g(mu(x)) (eq 15)
``w_sigma``    ()       exploration weight, sigma = 1 / (1 + exp(-w_sigma)) (eq 33)
``w_c``        (K,)     critic weights (eq 30); not needed to act, kept for analysis/resuming
``metadata``   ()       unicode string: the JSON document below (UTF-8 text)
``model_xml``  ()       unicode string: the MJCF text of the robot model the policy learned on
=============  =======  =====================================================================

``metadata`` (JSON object):

- ``format``: ``"cpgjax-policy"``; ``version``: 1 (an integer; readers refuse newer versions);
- ``cpgjax_version``: the package version that wrote the file; ``created_utc``: ISO 8601 time;
- ``a5_max``: eq 15's saturation bound of the learned feedback a5 (also inside ``params``);
- ``policy``: ``{"n_basis": K, "inputs": ["roll_rate", "pitch_rate"], "input_units": "rad/s",
  "output": "a5", "sigma": eq 33's sigma of w_sigma (informative)}``;
- ``params``: every parameter of the lane it came from (a ``cpgjax.trial.LaneParams`` without
  its NGnet, which is in the arrays): ``{"env", "startup", "reward", "trial", "learner"}``, each
  a serialised NamedTuple tree -- ``env`` is ``cpgjax.robot.EnvParams`` (CPG ``cpg``, mapper
  ``mapper``, reflexes ``feedback``, robot/sensor ``robot``). A NamedTuple is
  ``{"__type__": "module.Class", "fields": {name: value}}``; a value is a JSON number / bool /
  string, ``{"__float__": "inf"}`` or ``"-inf"`` (e.g. a straight walk's R_desired), a nested
  NamedTuple, or an array ``{"__array__": nested lists, "dtype": "float32", "shape": [...]}``;
- ``controller``: module constants the controller needs that are not parameters: ``learn_dt``,
  ``physics_dt``, ``n_substeps``, ``cpg_dt``, ``cpg_substeps`` (s, counts; the robot.Physics the
  policy learned with, its run's ``[sweep] physics_dt``; the embedded XML's own timestep is the
  nominal 4 ms, and the recorded ``model.opt.timestep`` is ``physics_dt``),
  ``pelvis_body``, ``foot_bodies`` (model body indices), ``kinematics`` (the leg
  geometry of cpgjax/kinematics.py: HIP_Y, HIP_DROP, L_THIGH, L_SHANK, ANKLE_H in m, KNEE_MIN,
  KNEE_MAX in rad);
- ``model``: ``{"file": name of the MJCF file, "sha256": hex digest of model_xml's UTF-8 bytes,
  "nq", "nv", "nu": sizes of the compiled model, "opt": the simulation options actually used
  (timestep, iterations, ls_iterations, solver, integrator, ...), "proxy": the hardware-proxy
  parameters (cpgjax/proxy.py ProxyParams fields) of a policy learned on the proxy, whose model is
  then the embedded XML with ``proxy.proxy_mj_model`` applied (masses, joint friction, contacts),
  else null (absent in version-1 files written before the key existed: read as null)}``. The lane's slope, kp,
  kv and torque limit are applied on top of it from ``params.env.robot``, as cpgjax/robot.py does;
- ``source``: where the policy came from (JSON data; `cpgjax export` writes ``run_dir``,
  ``sweep``, ``sweep_id``, ``lane``, ``experiment``, ``group``, ``index``, ``replicate``,
  ``seed``, ``values`` (the lane's swept values), ``trial`` (trials completed when the policy was
  saved) and ``from`` (the snapshot file or ``checkpoints/<step>``)).

Writing is atomic (a temporary file in the same directory, fsync, ``os.replace``:
`cpgjax.rundir.atomic_write`), so a crash never leaves a half-written policy. The file gets the mode
ordinary file creation gives (0666 less the umask: 0644, readable by others, under the usual umask
022). A write that fails (read-only or full disk, no permission) raises one OSError naming the file
and the cause, and leaves no temporary file behind.

Every ``.npz`` this module reads (policy files, the engine's snapshots) goes through `read_npz`
(``allow_pickle=False``): a truncated, corrupt or foreign file is a `PolicyFileError` ``"FILE: not a
readable .npz (truncated or corrupt: CAUSE)"``. The reader (`read_policy_file`) refuses, with a
`PolicyFileError` (a ValueError) naming the file and the problem: a missing file, a file that is not
an npz archive, a wrong format name, a missing, non-integer or newer version, missing metadata keys
or arrays, wrong shapes or dtypes, NaN or infinite numbers (arrays and parameters), an embedded
model whose hash does not match, and an a5_max that disagrees with ``params.env.feedback.a5_max``.
`cpgjax.export.load_policy` also refuses parameter sets whose fields do not match this cpgjax's
NamedTuples.

This module needs NumPy, MuJoCo's hardware-proxy parameters (cpgjax/proxy.py) and the run
directory's atomic writer, never JAX: `read_policy_file` is what the NumPy controller uses, so
deployment never imports JAX. The JAX side (writing from a learner state, loading as NamedTuples)
is cpgjax/export.py.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

import cpgjax.native.kernel as kn
from cpgjax import rundir
from cpgjax.proxy import ProxyParams

FORMAT_NAME = "cpgjax-policy"
FORMAT_VERSION = 1

# array key -> shape with "K" for the number of basis functions
ARRAY_SHAPES: dict[str, tuple] = {
    "centres": ("K", 2),
    "scales": ("K", 2),
    "x_low": (2,),
    "x_high": (2,),
    "w_mu": ("K",),
    "w_sigma": (),
    "w_c": ("K",),
}
METADATA_KEYS = (
    "format",
    "version",
    "cpgjax_version",
    "created_utc",
    "a5_max",
    "policy",
    "params",
    "controller",
    "model",
    "source",
)
MODEL_KEYS = ("file", "sha256", "nq", "nv", "nu", "opt")
# metadata["params"]: the lane's parameter sets (cpgjax.trial.LaneParams without the NGnet, which
# is in the arrays), each a serialised NamedTuple tree.
PARAM_GROUPS = ("env", "startup", "reward", "trial", "learner")
CONTROLLER_KEYS = (
    "learn_dt",
    "physics_dt",
    "n_substeps",
    "cpg_dt",
    "cpg_substeps",
    "pelvis_body",
    "foot_bodies",
    "kinematics",
)
KINEMATICS_KEYS = ("HIP_Y", "HIP_DROP", "L_THIGH", "L_SHANK", "ANKLE_H", "KNEE_MIN", "KNEE_MAX")
# MjOption fields recorded in metadata["model"]["opt"]; the NumPy controller checks that the
# embedded XML still compiles to these values (e.g. under another MuJoCo version).
OPT_FIELDS = (
    "timestep",
    "iterations",
    "ls_iterations",
    "solver",
    "integrator",
    "cone",
    "jacobian",
    "disableflags",
    "enableflags",
    "tolerance",
    "ls_tolerance",
    "impratio",
    "noslip_iterations",
    "ccd_iterations",
    "gravity",
)


class PolicyFileError(ValueError):
    """A policy file that cannot be read: the message names the file and what is wrong."""


# ----------------------------------------------------------------------------------------------
# parameter trees <-> JSON
# ----------------------------------------------------------------------------------------------


def _is_namedtuple(x) -> bool:
    return isinstance(x, tuple) and hasattr(type(x), "_fields")


def tree_to_json(tree, where: str = "params"):
    """A NamedTuple tree of numbers/arrays as JSON-ready data (see the module docstring).

    0-d arrays (what a lane slice of stacked parameters gives) become JSON numbers of their dtype's
    kind; +-inf (e.g. a straight walk's R_desired) becomes ``{"__float__": "inf"}``; n-d arrays
    become ``{"__array__", "dtype", "shape"}``. ValueError names the path of a value that cannot be
    written (an unknown type, a NaN, a non-finite array).
    """
    if _is_namedtuple(tree):
        cls = type(tree)
        return {
            "__type__": f"{cls.__module__}.{cls.__qualname__}",
            "fields": {k: tree_to_json(v, f"{where}.{k}") for k, v in zip(cls._fields, tree)},
        }
    if isinstance(tree, (bool, np.bool_)):
        return bool(tree)
    if isinstance(tree, str):
        return tree
    try:
        arr = np.asarray(tree)
    except Exception as exc:
        raise ValueError(f"{where}: cannot export a value of type {type(tree).__name__}") from exc
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{where}: cannot export a value of type {type(tree).__name__} ({arr.dtype})")
    if arr.ndim == 0:
        if arr.dtype.kind == "f":
            v = float(arr)
            if math.isnan(v):
                raise ValueError(f"{where}: NaN cannot be exported")
            return v if math.isfinite(v) else {"__float__": "inf" if v > 0 else "-inf"}
        return bool(arr) if arr.dtype.kind == "b" else int(arr)
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ValueError(f"{where}: non-finite values cannot be exported in an array")
    return {"__array__": arr.tolist(), "dtype": str(arr.dtype), "shape": list(arr.shape)}


def _leaf_from_json(value, where: str, fname: str):
    """One decoded leaf (number, bool, string, +-inf, array), validated: PolicyFileError otherwise."""
    if isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise PolicyFileError(f"{fname}: {where} is {value!r} (NaN and infinite numbers are not allowed)")
        return value
    if isinstance(value, dict) and set(value) == {"__float__"}:
        if value["__float__"] not in ("inf", "-inf"):
            raise PolicyFileError(
                f"{fname}: {where} is {value['__float__']!r}; only 'inf' and '-inf' may be written as strings"
            )
        return float(value["__float__"])
    if isinstance(value, dict) and "__array__" in value:
        try:
            arr = np.asarray(value["__array__"], dtype=np.dtype(value["dtype"]))
            shape = tuple(value["shape"])
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"{fname}: {where} is a malformed array ({exc})") from exc
        if arr.shape != shape:
            raise PolicyFileError(f"{fname}: {where} has shape {arr.shape}, metadata says {shape}")
        if arr.dtype.kind not in "biuf" or (arr.dtype.kind == "f" and not np.isfinite(arr).all()):
            raise PolicyFileError(f"{fname}: {where} holds NaN, infinite or non-numeric values")
        return arr
    raise PolicyFileError(f"{fname}: {where} is not a number, string, array or parameter set: {value!r:.80}")


# Fields added to a parameter set after policy files existed, each with the value that behaves as
# the files written before it did: a file without the field reads as that value.
ADDED_FIELDS = {"cpgjax.reward.RewardParams": {"fall_on_reward": 0.0}}


def tree_from_json(data, build, where: str = "params", fname: str = "?"):
    """Rebuild a tree written by `tree_to_json`.

    build(type_name, fields, where) makes one node from its already-rebuilt fields (a NamedTuple
    class for the JAX side, a `Params` namespace for the NumPy side), with the ADDED_FIELDS a file
    older than them lacks. Arrays come back as NumPy arrays. PolicyFileError names the file and the
    path of a malformed value.
    """
    if isinstance(data, dict) and "__type__" in data:
        if not isinstance(data.get("fields"), dict) or not isinstance(data["__type__"], str):
            raise PolicyFileError(f"{fname}: {where} is a malformed parameter set (needs '__type__' and 'fields')")
        fields = {k: tree_from_json(v, build, f"{where}.{k}", fname) for k, v in data["fields"].items()}
        fields = {**ADDED_FIELDS.get(data["__type__"], {}), **fields}
        return build(data["__type__"], fields, where)
    return _leaf_from_json(data, where, fname)


class Params:
    """Read-only attribute view of a parameter set for NumPy code: ``p.cpg.tau_cpg``.

    `type_name` is the JAX-side class it mirrors (e.g. ``cpgjax.oscillator.MatsuokaParams``);
    `fields` are its values (floats, ints, NumPy arrays or nested `Params`).
    """

    def __init__(self, type_name: str, fields: dict[str, Any]):
        object.__setattr__(self, "type_name", type_name)
        object.__setattr__(self, "fields", dict(fields))

    def __getattr__(self, name):
        try:
            return self.fields[name]
        except KeyError:
            raise AttributeError(f"{self.type_name} has no field {name!r}") from None

    def __setattr__(self, name, value):
        raise AttributeError("Params is read-only")

    def __repr__(self):
        return f"Params({self.type_name}, {self.fields!r})"


def _build_params(type_name: str, fields: dict, where: str) -> Params:
    return Params(type_name, fields)


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------


def model_record(model, model_xml: str, model_file: str) -> dict:
    """metadata["model"] for a compiled mujoco.MjModel built from `model_xml` (file `model_file`)."""
    opt = {}
    for name in OPT_FIELDS:
        v = np.asarray(getattr(model.opt, name))
        opt[name] = v.tolist() if v.ndim else v.item()
    return {
        "file": Path(model_file).name,
        "sha256": sha256_text(model_xml),
        "nq": int(model.nq),
        "nv": int(model.nv),
        "nu": int(model.nu),
        "opt": opt,
    }


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_policy_file(path, arrays: dict[str, np.ndarray], metadata: dict, model_xml: str) -> Path:
    """Write the policy file atomically and return its path. Validates before writing: the
    arrays' shapes (`ARRAY_SHAPES`), finiteness, and the metadata keys (`METADATA_KEYS`)."""
    path = Path(path)
    missing = [k for k in METADATA_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"policy metadata lacks {missing}")
    arrays = {k: np.asarray(arrays[k], np.float32) for k in ARRAY_SHAPES}
    check_arrays(arrays, str(path), exc=ValueError)
    if sha256_text(model_xml) != metadata["model"]["sha256"]:
        raise ValueError("metadata['model']['sha256'] does not match the model XML being written")
    text = json.dumps(metadata, indent=1, sort_keys=True, allow_nan=False)
    buf = io.BytesIO()
    np.savez(buf, metadata=np.array(text), model_xml=np.array(model_xml), **arrays)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        rundir.atomic_write(path, buf.getvalue())
    except OSError as exc:
        err = OSError(f"{path}: cannot write the policy file: {exc.strerror or exc}")
        err.errno = exc.errno
        raise err from None
    return path


def check_arrays(arrays: dict, fname: str, exc=PolicyFileError) -> int:
    """Shapes and finiteness of the policy arrays; returns K."""
    missing = [k for k in ARRAY_SHAPES if k not in arrays]
    if missing:
        raise exc(f"{fname}: missing arrays {missing}")
    K = arrays["centres"].shape[0] if arrays["centres"].ndim == 2 else None
    for key, spec in ARRAY_SHAPES.items():
        want = tuple(K if d == "K" else d for d in spec)
        got = arrays[key].shape
        if K is None or got != want:
            raise exc(
                f"{fname}: array {key!r} has shape {got}, expected {spec} (K basis functions)"
                + ("" if K is not None else "; 'centres' must be (K, 2)")
            )
        if arrays[key].dtype.kind != "f":
            raise exc(f"{fname}: array {key!r} has dtype {arrays[key].dtype}, expected float")
        if not np.isfinite(arrays[key]).all():
            raise exc(f"{fname}: array {key!r} holds NaN or infinite values")
    if K < 1:
        raise exc(f"{fname}: the NGnet has no basis functions")
    return K


# ----------------------------------------------------------------------------------------------
# reading (NumPy only)
# ----------------------------------------------------------------------------------------------


class Policy:
    """One policy: the validated contents of a `cpgjax-policy` file and the deployed policy's
    arithmetic (eqs 31-33 and 15, the native kernel's one implementation). `Policy.load(path)` reads
    and validates a file (`read_policy_file`), `policy.save(path)` writes it back (atomically).

    path, arrays (key of ARRAY_SHAPES -> float32 array), metadata (JSON data), model_xml: the file.
    centres, scales (K, 2); x_low, x_high (2,); w_mu, w_c (K,): float64 copies of the arrays;
    w_sigma (float); a5_max (float); params (`Params` tree: env, startup, reward, trial, learner);
    consts (the file's controller constants: time steps, model indices, kinematics); net (K, 4):
    the NGnet layout as the kernel reads it.
    """

    def __init__(self, path, arrays: dict, metadata: dict, model_xml: str):
        self.path, self.arrays, self.metadata, self.model_xml = Path(path), arrays, metadata, model_xml
        f64 = {k: np.asarray(v, np.float64) for k, v in arrays.items()}
        self.centres, self.scales, self.x_low, self.x_high = (f64[k] for k in ("centres", "scales", "x_low", "x_high"))
        self.w_mu, self.w_c, self.w_sigma = f64["w_mu"], f64["w_c"], float(arrays["w_sigma"])
        self.params = numpy_params(self)  # validates every parameter value (NaN, malformed arrays)
        self.consts = metadata["controller"]
        self.a5_max = float(metadata["a5_max"])
        self.net = np.ascontiguousarray(np.concatenate([self.centres, self.scales], axis=1))

    @classmethod
    def load(cls, path) -> Policy:
        """Read and validate a policy file (PolicyFileError, a ValueError, if it is malformed)."""
        return read_policy_file(path)

    def save(self, path) -> Path:
        """Write this policy as a `cpgjax-policy` file at `path` (atomically) and return the path."""
        return write_policy_file(path, self.arrays, self.metadata, self.model_xml)

    def basis(self, obs) -> np.ndarray:
        """b(x) (K,) of eq 31 for obs = (roll rate, pitch rate), rad/s (clipped to the box)."""
        b = np.empty(self.centres.shape[0])
        kn.basis(
            self.net, self.x_low[0], self.x_low[1], self.x_high[0], self.x_high[1], float(obs[0]), float(obs[1]), b
        )
        return b

    def mean(self, obs) -> float:
        """mu(x) of eq 32 for obs = (roll rate, pitch rate), rad/s (before saturation)."""
        return float(kn.dot(np.ascontiguousarray(self.w_mu), self.basis(obs)))

    def sigma(self) -> float:
        """sigma of eq 33."""
        return float(kn.sigmoid(self.w_sigma))

    def act(self, obs, rng: np.random.Generator | None = None, noise_scale: float = 1.0) -> float:
        """a5 = a5_max g(v) (eq 15): v = mu(x) (deterministic, rng None) or mu + noise_scale sigma n
        with n ~ N(0, 1) from `rng` (eq 17, exploration as in learning)."""
        v = self.mean(obs)
        if rng is not None:
            v += noise_scale * self.sigma() * float(rng.standard_normal())
        return float(kn.saturate(v, self.a5_max))


# what a damaged or foreign .npz raises inside np.load / NpzFile (zipfile, zlib, numpy's .npy reader)
_NPZ_ERRORS = (
    zipfile.BadZipFile,
    zlib.error,
    ValueError,
    EOFError,
    OSError,
    KeyError,
    NotImplementedError,
    RuntimeError,
)


def read_npz(path, what: str = "cpgjax policy file") -> dict[str, np.ndarray]:
    """Every array of the .npz file `path`, read with ``allow_pickle=False`` (NumPy only).

    PolicyFileError (a ValueError) naming the file: ``"FILE: not a readable .npz (truncated or
    corrupt: CAUSE)"`` for a file that is not a zip archive or has a damaged entry, ``"FILE: not a
    WHAT (entry K is not a .npy array)"`` for a zip of other files. The OSError of opening it
    (missing file, no permission) passes through; it names the file.
    """
    fname = str(path)
    with open(path, "rb") as f:
        head = f.read(4)
        f.seek(0)
        if head not in (b"PK\x03\x04", b"PK\x05\x06"):  # the signatures np.load takes for a zip
            cause = (
                "empty file"
                if not head
                else "a single .npy array, not an .npz archive"
                if head == b"\x93NUM"
                else "not a zip archive"
            )
            raise PolicyFileError(f"{fname}: not a readable .npz (truncated or corrupt: {cause})")
        try:
            with np.load(f, allow_pickle=False) as z:
                contents = {k: z[k] for k in z.files}
        except _NPZ_ERRORS as exc:
            kind = (
                type(exc).__name__
                if type(exc).__module__ == "builtins"
                else f"{type(exc).__module__}.{type(exc).__name__}"
            )
            cause = " ".join(f"{kind}: {exc}".split())[:300]
            raise PolicyFileError(f"{fname}: not a readable .npz (truncated or corrupt: {cause})") from None
    for k, v in contents.items():
        if not isinstance(v, np.ndarray):
            raise PolicyFileError(f"{fname}: not a {what} (entry {k!r} is not a .npy array)")
    return contents


SNAPSHOT_KEYS = ("lane", "trial", "w_mu", "w_c", "w_sigma", "centres", "scales", "x_low", "x_high")


def read_snapshot(path, lane: int | None = None) -> dict[str, np.ndarray]:
    """The arrays of a run directory's policy snapshot (cpgjax/batch.py `SnapshotWriter.save`), validated:
    `SNAPSHOT_KEYS` present, integer scalars ``lane`` and ``trial``, the policy arrays of
    `ARRAY_SHAPES` well shaped and finite, and (unless None) of lane `lane`. PolicyFileError
    naming the file otherwise (`read_npz` for unreadable files)."""
    fname = str(path)
    snap = read_npz(path, "policy snapshot")
    missing = [k for k in SNAPSHOT_KEYS if k not in snap]
    if missing:
        raise PolicyFileError(f"{fname}: policy snapshot lacks {missing}")
    for k in ("lane", "trial"):
        if snap[k].shape != () or snap[k].dtype.kind not in "iu":
            raise PolicyFileError(
                f"{fname}: policy snapshot's {k!r} is {snap[k].dtype}{list(snap[k].shape)}, expected an integer"
            )
    check_arrays({k: snap[k] for k in ARRAY_SHAPES}, f"{fname} (policy snapshot)")
    if lane is not None and int(snap["lane"]) != lane:
        raise PolicyFileError(f"{fname}: snapshot of lane {int(snap['lane'])}, expected lane {lane}")
    return snap


def latest_snapshot(run_dir: Path, lane: int):
    """(path, description) of the lane's final policy, else its last, else its newest snapshot;
    (None, None) when the lane saved none."""
    d = Path(run_dir) / "snapshots" / f"lane_{lane:03d}"
    for name, what in (("final.npz", "final policy"), ("last.npz", "latest policy")):
        if (d / name).exists():
            return d / name, what
    snaps = sorted(d.glob("trial_*.npz"))
    return (snaps[-1], "latest snapshot") if snaps else (None, None)


def read_policy_file(path) -> Policy:
    """Read and validate a `cpgjax-policy` file (NumPy only). Raises PolicyFileError on any problem."""
    path = Path(path)
    fname = str(path)
    if not path.is_file():
        raise PolicyFileError(f"{fname}: no such policy file")
    contents = read_npz(path)
    if "metadata" not in contents:
        raise PolicyFileError(f"{fname}: not a cpgjax policy file (no 'metadata' entry)")
    for k in ("metadata", "model_xml"):
        if k in contents and (contents[k].shape != () or contents[k].dtype.kind != "U"):
            raise PolicyFileError(
                f"{fname}: {k!r} must be a unicode string, got {contents[k].dtype}{list(contents[k].shape)}"
            )
    try:
        metadata = json.loads(str(contents["metadata"]))
    except ValueError as exc:
        raise PolicyFileError(f"{fname}: metadata is not valid JSON ({exc})") from exc
    if not isinstance(metadata, dict):
        raise PolicyFileError(f"{fname}: metadata is not a JSON object")
    fmt = metadata.get("format")
    if fmt != FORMAT_NAME:
        raise PolicyFileError(f"{fname}: format is {fmt!r}, expected {FORMAT_NAME!r}")
    version = metadata.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise PolicyFileError(f"{fname}: format version {version!r} is not an integer")
    if version > FORMAT_VERSION:
        raise PolicyFileError(
            f"{fname}: format version {version} is newer than this cpgjax reads ({FORMAT_VERSION}); upgrade cpgjax"
        )
    if version != FORMAT_VERSION:
        raise PolicyFileError(f"{fname}: unsupported format version {version} (this cpgjax reads {FORMAT_VERSION})")
    missing = [k for k in METADATA_KEYS if k not in metadata]
    if missing:
        raise PolicyFileError(f"{fname}: metadata lacks keys {missing}")
    for key, keys in (
        ("model", MODEL_KEYS),
        ("controller", CONTROLLER_KEYS),
        ("params", PARAM_GROUPS),
        ("policy", ("n_basis",)),
        ("source", ()),
    ):
        if not isinstance(metadata[key], dict):
            raise PolicyFileError(f"{fname}: metadata {key!r} is not a JSON object")
        missing = [k for k in keys if k not in metadata[key]]
        if missing:
            raise PolicyFileError(f"{fname}: metadata {key!r} lacks keys {missing}")
    prox = metadata["model"].setdefault("proxy", None)  # older version-1 files lack it: the nominal model
    if prox is not None:
        if (
            not isinstance(prox, dict)
            or sorted(prox) != sorted(ProxyParams._fields)
            or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in prox.values()
            )
        ):
            raise PolicyFileError(
                f"{fname}: metadata model.proxy must be null or hold the numbers "
                f"{list(ProxyParams._fields)} (cpgjax/proxy.py)"
            )
    kin = metadata["controller"]["kinematics"]
    if not isinstance(kin, dict) or [k for k in KINEMATICS_KEYS if k not in kin]:
        raise PolicyFileError(f"{fname}: metadata controller.kinematics must hold {list(KINEMATICS_KEYS)}")
    for name, v in list(metadata["controller"].items()) + [(f"kinematics.{k}", kin[k]) for k in KINEMATICS_KEYS]:
        if name == "kinematics":
            continue
        vals = v if isinstance(v, list) else [v]
        if not vals or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in vals
        ):
            raise PolicyFileError(f"{fname}: metadata controller.{name} must be finite number(s), got {v!r}")
    a5_max = metadata["a5_max"]
    if not isinstance(a5_max, (int, float)) or isinstance(a5_max, bool) or not math.isfinite(a5_max) or a5_max <= 0:
        raise PolicyFileError(f"{fname}: a5_max must be a finite number > 0, got {a5_max!r}")
    if "model_xml" not in contents:
        raise PolicyFileError(f"{fname}: missing the embedded model ('model_xml')")
    model_xml = str(contents["model_xml"])
    if sha256_text(model_xml) != metadata["model"]["sha256"]:
        raise PolicyFileError(f"{fname}: the embedded model's sha256 does not match metadata['model']['sha256']")
    arrays = {k: contents[k] for k in ARRAY_SHAPES if k in contents}
    K = check_arrays(arrays, fname)
    if metadata["policy"]["n_basis"] != K:
        raise PolicyFileError(
            f"{fname}: metadata says {metadata['policy']['n_basis']!r} basis functions, the arrays hold {K}"
        )
    pf = Policy(path, {k: v.astype(np.float32) for k, v in arrays.items()}, metadata, model_xml)
    fb_a5 = pf.params.env.feedback.a5_max
    if abs(fb_a5 - a5_max) > 1e-6 * max(1.0, abs(a5_max)):
        raise PolicyFileError(f"{fname}: a5_max = {a5_max} but params.env.feedback.a5_max = {fb_a5}")
    return pf


def numpy_params(policy_file: Policy) -> Params:
    """The lane's parameter sets of a policy file's metadata as `Params` of NumPy values:
    ``p.env.cpg.tau_cpg``, ``p.startup``, ``p.reward``, ``p.trial``, ``p.learner``."""
    fname = str(policy_file.path)
    groups = policy_file.metadata["params"]
    return Params("params", {g: tree_from_json(groups[g], _build_params, f"params.{g}", fname) for g in PARAM_GROUPS})


def lane_slice(tree, lane: int):
    """Lane `lane` of a tree stacked along a leading lane axis (arrays; NumPy, no JAX needed)."""
    if _is_namedtuple(tree):
        return type(tree)(*(lane_slice(v, lane) for v in tree))
    return np.asarray(tree)[lane]
