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

# public name -> the module that holds it. Imported on first use: `cpgjax.native.kernel`, the core
# arithmetic that cpgjax/policy.py computes with, must import without the lanes (which read policies).
_API = {
    "COMPILED": "cpgjax.native.kernel",
    "IMPLEMENTED_FIELDS": "cpgjax.native.params",
    "Kinematics": "cpgjax.native.params",
    "EVAL_STREAM": "cpgjax.native.lane",
    "LEARN_STREAM": "cpgjax.native.lane",
    "TRIAL_COLUMNS": "cpgjax.native.lane",
    "Env": "cpgjax.native.lane",
    "Lane": "cpgjax.native.lane",
    "RunResult": "cpgjax.native.lane",
    "Snapshot": "cpgjax.native.lane",
    "lane_rng": "cpgjax.native.lane",
    "Policy": "cpgjax.policy",  # the one policy type, which the lanes run
}
__all__ = list(_API)


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'cpgjax.native' has no attribute {name!r}")
    value = getattr(_import_module(_API[name]), name)
    globals()[name] = value
    return value
