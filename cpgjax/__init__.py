"""cpgjax: Endo et al. (IJRR 2008) CPG-based biped learning, batched in JAX and MJX.

The public API, each name imported on first use (so that `import cpgjax.numpy_controller`, the
deployment side, never imports JAX)::

    import cpgjax
    sw = cpgjax.load_sweep("sweeps/demo.toml", {"sweep.seeds": 2})  # cpgjax.sweep.load: a validated Sweep
    result = cpgjax.run_sweep(sw, "runs/demo")        # cpgjax.backend.run_sweep: run or resume, mjx or native
    run = cpgjax.load_run("runs/demo")                # analysis.rundata.load_run: lanes, trials, evaluations
    lanes = cpgjax.lane_results(run)                  # analysis.rundata.lane_results: success, trials per lane
    policy = cpgjax.load_policy("policy.npz")         # cpgjax.policy.Policy: a `cpgjax export` file, NumPy side
    walk = cpgjax.run_policy(policy, walk_time=10.0)  # cpgjax.numpy_controller.run_policy: walk it in MuJoCo
"""

from importlib import import_module as _import_module
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("cpgjax")  # pyproject.toml's [project] version, as installed
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

# public name -> (module, attribute)
_API = {
    "load_sweep": ("cpgjax.sweep", "load"),
    "Sweep": ("cpgjax.sweep", "Sweep"),
    "run_sweep": ("cpgjax.backend", "run_sweep"),
    "load_run": ("analysis.rundata", "load_run"),
    "lane_results": ("analysis.rundata", "lane_results"),
    "Policy": ("cpgjax.policy", "Policy"),
    "load_policy": ("cpgjax.policy", "read_policy_file"),  # = Policy.load
    "run_policy": ("cpgjax.numpy_controller", "run_policy"),
}
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'cpgjax' has no attribute {name!r}")
    module, attr = _API[name]
    value = getattr(_import_module(module), attr)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
