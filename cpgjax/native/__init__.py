"""Native-MuJoCo backend: the controller, the Kimura learner and the sec. 4.2 protocol of one lane,
in float64 on a native mujoco.MjModel/MjData, compiled with numba where it is installed.

- `kernel`: the arithmetic (eqs 1-33), the one NumPy/native implementation of each equation;
- `params`: a lane's parameters from its policy file (`Policy`; a sweep lane's LaneParams go
  through the same file, cpgjax.export.policy_from_lane_params), its model and the kernel's
  constant vector;
- `lane`: `Env` (cpgjax.robot's learning step) and `Lane` (trial.advance's protocol, `run`,
  `get_state` / `set_state`).

cpgjax/numpy_controller.py (deployment of exported policies) is built on these. Never imports JAX.
"""

from cpgjax.native.kernel import COMPILED
from cpgjax.native.lane import EVAL_STREAM, LEARN_STREAM, TRIAL_COLUMNS, Env, Lane, RunResult, Snapshot, lane_rng
from cpgjax.native.params import IMPLEMENTED_FIELDS, Kinematics, Policy

__all__ = [
    "COMPILED",
    "EVAL_STREAM",
    "LEARN_STREAM",
    "TRIAL_COLUMNS",
    "Env",
    "Lane",
    "RunResult",
    "Snapshot",
    "lane_rng",
    "IMPLEMENTED_FIELDS",
    "Kinematics",
    "Policy",
]
