"""Policies out of and back into JAX: `export_policy` writes one lane's learner state and
parameters as a `cpgjax-policy` file (format: cpgjax/policy.py), `load_policy` rebuilds a file as
the JAX side's NamedTuples (NGnet, LearnerState, LaneParams) beside its NumPy controller.

    from cpgjax.export import load_policy      # JAX side: NGnet, LearnerState, LaneParams
    pol = load_policy("kS1_lane5.npz")          # pol.lane_params.env.cpg.tau_cpg, pol.controller, ...

`cpgjax export` (cpgjax/commands/export.py) writes such a file from a run directory.
"""

from __future__ import annotations

import datetime
import importlib
import json
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np

from cpgjax import __version__, kinematics, learner, ngnet, robot, trial
from cpgjax.policy import (
    FORMAT_NAME,
    FORMAT_VERSION,
    KINEMATICS_KEYS,
    PARAM_GROUPS,
    PolicyFileError,
    model_record,
    Policy,
    read_policy_file,
    tree_from_json,
    tree_to_json,
    write_policy_file,
)


def _build_namedtuple(fname: str):
    """A `tree_from_json` builder that imports the recorded cpgjax class and fills it."""

    def build(type_name: str, fields: dict, where: str):
        module, _, qualname = type_name.rpartition(".")
        if not module.startswith("cpgjax."):
            raise PolicyFileError(f"{fname}: {where} has type {type_name!r}, not a cpgjax parameter set")
        try:
            cls = getattr(importlib.import_module(module), qualname)
        except (ImportError, AttributeError) as exc:
            raise PolicyFileError(f"{fname}: {where} has type {type_name!r}, which this cpgjax lacks") from exc
        if not (isinstance(cls, type) and issubclass(cls, tuple) and hasattr(cls, "_fields")):
            raise PolicyFileError(f"{fname}: {where} has type {type_name!r}, not a cpgjax parameter set")
        missing = [f for f in cls._fields if f not in fields]
        unknown = [f for f in fields if f not in cls._fields]
        if missing or unknown:
            raise PolicyFileError(
                f"{fname}: {where} ({type_name}) does not match this cpgjax:"
                f" missing fields {missing}, unknown fields {unknown}"
            )
        vals = {k: (jnp.asarray(v) if isinstance(v, np.ndarray) else v) for k, v in fields.items()}
        return cls(**vals)

    return build


def controller_constants(physics=None) -> dict:
    """metadata["controller"]: the time steps (of `physics`, a robot.Physics; None = robot.NOMINAL),
    model indices and leg geometry of cpgjax.robot and cpgjax.kinematics that the NumPy controller
    needs (they are not lane parameters)."""
    ph = robot.NOMINAL if physics is None else physics
    return {
        "learn_dt": robot.LEARN_DT,
        "physics_dt": ph.physics_dt,
        "n_substeps": ph.n_substeps,
        "cpg_dt": ph.cpg_dt,
        "cpg_substeps": ph.cpg_substeps,
        "pelvis_body": robot.PELVIS_BODY,
        "foot_bodies": list(robot.FOOT_BODIES),
        "kinematics": {k: float(getattr(kinematics, k)) for k in KINEMATICS_KEYS},
    }


def _jsonable_source(meta: dict, where: str = "source") -> dict:
    try:
        return json.loads(json.dumps(meta, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: must be JSON data (strings, numbers, lists, objects): {exc}") from exc


def export_policy(
    path, learner_state, lane_params, meta: dict | None = None, *, model_path=None, physics=None, proxy=None
) -> Path:
    """Write one lane's policy as a `cpgjax-policy` file (atomically) and return its path.

    learner_state: anything with w_mu (K,), w_sigma (), w_c (K,) (a cpgjax.learner.LearnerState of
        ONE lane; use `lane_slice` on a batch).
    lane_params:   that lane's cpgjax.trial.LaneParams (env, learner, reward, startup, trial, net).
    meta:          where it came from, stored as metadata["source"]: run_dir, sweep, lane, trial, ...
    model_path:    the MJCF file the policy learned on (default cpgjax.robot.DEFAULT_XML); its text
                   is embedded and hashed.
    physics:       the robot.Physics it learned with (default robot.NOMINAL): the controller's time
                   steps and the recorded model timestep.
    proxy:         the cpgjax.proxy.ProxyParams of a run that learned on the hardware proxy (its
                   `[proxy]` section), else None: recorded as metadata["model"]["proxy"], so that
                   the policy's model is the embedded XML with proxy.proxy_mj_model applied.
    ValueError if a value cannot be written (NaN weights, wrong shapes, non-JSON meta).
    """
    net = lane_params.net
    arrays = {
        "centres": net.centres,
        "scales": net.scales,
        "x_low": net.x_low,
        "x_high": net.x_high,
        "w_mu": learner_state.w_mu,
        "w_sigma": learner_state.w_sigma,
        "w_c": learner_state.w_c,
    }
    arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items()}
    model_path = Path(model_path) if model_path is not None else robot.DEFAULT_XML
    model_xml = model_path.read_text()
    model = mujoco.MjModel.from_xml_string(model_xml)
    physics = robot.NOMINAL if physics is None else physics
    model.opt.timestep = physics.physics_dt  # as robot.load_model builds it
    params = {g: tree_to_json(getattr(lane_params, g), f"params.{g}") for g in PARAM_GROUPS}
    metadata = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "cpgjax_version": __version__,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "a5_max": float(np.asarray(lane_params.env.feedback.a5_max)),
        "policy": {
            "n_basis": int(arrays["centres"].shape[0]),
            "inputs": ["roll_rate", "pitch_rate"],
            "input_units": "rad/s",
            "output": "a5",
            "sigma": float(1.0 / (1.0 + np.exp(-float(arrays["w_sigma"])))),
        },
        "params": params,
        "controller": controller_constants(physics),
        "model": {
            **model_record(model, model_xml, model_path.name),
            "proxy": None if proxy is None else {k: np.asarray(v).item() for k, v in proxy._asdict().items()},
        },
        "source": _jsonable_source(dict(meta or {})),
    }
    return write_policy_file(path, arrays, metadata, model_xml)


class LoadedPolicy(NamedTuple):
    """A policy file rebuilt on the JAX side, plus its NumPy controller.

    net: cpgjax.ngnet.NGnet. learner_state: cpgjax.learner.LearnerState with the file's w_mu,
    w_sigma, w_c and fresh traces (ready to act, or to continue learning). lane_params:
    cpgjax.trial.LaneParams (env = robot.EnvParams of MatsuokaParams, MapperParams,
    FeedbackParams, RobotParams; learner, reward, startup, trial; net). a5_max: eq 15's bound.
    metadata: the JSON metadata. controller: the file as a cpgjax.policy.Policy (the NumPy side).
    """

    path: Path
    net: Any
    learner_state: Any
    lane_params: Any
    a5_max: float
    metadata: dict
    controller: Any


def load_policy(path) -> LoadedPolicy:
    """Read, validate and rebuild a `cpgjax-policy` file (PolicyFileError, a ValueError, if malformed
    or if its parameter sets do not match this cpgjax's NamedTuples)."""
    pf = read_policy_file(path)
    fname = str(pf.path)
    build = _build_namedtuple(fname)
    groups = {g: tree_from_json(pf.metadata["params"][g], build, f"params.{g}", fname) for g in PARAM_GROUPS}
    a = {k: jnp.asarray(v) for k, v in pf.arrays.items()}
    net = ngnet.NGnet(a["centres"], a["scales"], a["x_low"], a["x_high"])
    state = learner.init(net)._replace(w_mu=a["w_mu"], w_sigma=a["w_sigma"], w_c=a["w_c"])
    lane_params = trial.LaneParams(net=net, **groups)
    return LoadedPolicy(pf.path, net, state, lane_params, float(pf.metadata["a5_max"]), pf.metadata, pf)


def policy_from_lane_params(
    path, lane_params, meta: dict | None = None, physics=None, learner_state=None, proxy=None
) -> Policy:
    """A sweep lane's parameters (cpgjax.trial.LaneParams, e.g. `Sweep.params[i]`) as the policy
    file the native backend reads: written to `path` by `export_policy` with the
    learner's initial weights (or `learner_state`'s), the sweep's physics and its [proxy]
    (cpgjax.proxy.ProxyParams or None: the model is then the proxy's)."""
    state = learner_state
    if state is None:
        state = learner.init(lane_params.net, lane_params.trial.w_sigma0)
    return Policy.load(
        export_policy(Path(path), state, lane_params, json.loads(json.dumps(meta or {})), physics=physics, proxy=proxy)
    )
