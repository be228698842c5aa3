"""Native-MuJoCo backend: the controller, the Kimura learner and the sec. 4.2 protocol of one lane,
in float64 on a native mujoco.MjModel/MjData, compiled with numba where it is installed.

- `kernel`: the arithmetic (eqs 1-33), the one NumPy/native implementation of each equation;
- `params`: a lane's parameters from its policy (cpgjax.policy.Policy; a sweep lane's LaneParams
  go through the same file, cpgjax.export.policy_from_lane_params), its model and the kernel's
  constant vector;
- `lane`: `Env` (cpgjax.robot's learning step) and `Lane` (trial.advance's protocol, `run`,
  `get_state` / `set_state`).

cpgjax/numpy_controller.py (deployment of exported policies) is built on these. Never imports JAX.
"""

from importlib import import_module as _import_module

# public name -> submodule. Imported on first use: `cpgjax.native.kernel`, the core arithmetic that
# cpgjax/policy.py computes with, must import without the lanes (which read policies) behind it.
_API = {
    "COMPILED": "kernel",
    "IMPLEMENTED_FIELDS": "params",
    "Kinematics": "params",
    "EVAL_STREAM": "lane",
    "LEARN_STREAM": "lane",
    "TRIAL_COLUMNS": "lane",
    "Env": "lane",
    "Lane": "lane",
    "RunResult": "lane",
    "Snapshot": "lane",
    "lane_rng": "lane",
}
__all__ = [*_API, "Policy"]


def __getattr__(name: str):
    if name == "Policy":  # the one policy type (cpgjax/policy.py), which the lanes run
        value = _import_module("cpgjax.policy").Policy
    elif name in _API:
        value = getattr(_import_module(f"cpgjax.native.{_API[name]}"), name)
    else:
        raise AttributeError(f"module 'cpgjax.native' has no attribute {name!r}")
    globals()[name] = value
    return value
