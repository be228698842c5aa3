"""Shared pytest set-up: float32 CPU jax; one persistent compilation cache per test run.

Every run of the suite (`pytest -n 2` in `make test`: two worker processes) compiles into one
fresh directory that its processes share, so a program that several tests or modules build with the
same shapes is compiled once (an MJX chunk takes 40-50 s to compile on the 2-core machine) and
loaded from disk after that. The controlling process makes the directory and removes it at the end;
its workers find it in $CPGJAX_TEST_RUN_CACHE. CPGJAX_TEST_CACHE=DIR keeps the cache in DIR
instead, across runs (repeated local runs skip most compiles); CPGJAX_TEST_CACHE=0 turns it off.
`_release_compiled` below drops the compiled executables after each module: each holds memory
mappings, and a process that compiles the whole suite otherwise reaches vm.max_map_count.

The suite compiles with jax_disable_most_optimizations: XLA's CPU optimisation passes are most of
a program's compile time, and compiling is most of the suite's time. Measured on the 2-core
machine (tests/conftest.py MINI_SWEEP, 3 lanes): the batch initialiser 19 -> 11 s, a 40-step chunk
46 -> 29 s, while a chunk runs about 3.5 x slower (0.06 -> 0.23 s), which the tests' short runs
barely feel. The programs compute the same thing (floats may differ in the last bits from an
optimised build; every comparison in the suite is between programs built the same way or within
a stated tolerance). Runs of the product (`cpgjax sweep`, the benchmarks) compile with XLA's
defaults. (XLA's older CPU fusion emitter, --xla_cpu_use_fusion_emitters=false, would take
another 30 % off the initialiser and 12 % off the chunk, but programs that must agree bit for bit,
mjx.step and cpgjax.mjx_step, a batch with and without an input ring, then differ: not used.)
"""

import gc
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path

# before jax is imported, and inherited by the suite's subprocesses (the CLI runs), so that they
# build the same programs as the tests in this process: see the module docstring
os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"

import jax
import pytest

_CACHE = os.environ.get("CPGJAX_TEST_CACHE", "") or os.environ.get("CPGJAX_TEST_RUN_CACHE", "")
if not _CACHE:  # the controlling (or only) process: a fresh directory for this run
    _CACHE = os.environ["CPGJAX_TEST_RUN_CACHE"] = tempfile.mkdtemp(prefix="cpgjax-test-xla-")
    _OWN_CACHE = True
else:
    _OWN_CACHE = False
jax.config.update("jax_disable_most_optimizations", True)  # if a plugin imported jax first
if _CACHE != "0":
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
# the CLI's own cache (cpgjax/cli.py) follows: tests never write the user's ~/.cache/cpgjax
os.environ["CPGJAX_COMPILATION_CACHE"] = _CACHE


def pytest_unconfigure(config):
    if _OWN_CACHE and not os.environ.get("PYTEST_XDIST_WORKER"):
        shutil.rmtree(_CACHE, ignore_errors=True)


# [defaults] lines of ~2 s trials (short settle, ramp and switch times), shared by the tiny sweeps.
SHORT_TRIALS = """
learner.rate_scale = 0.1
env.robot.settle_time = 0.1
env.robot.ramp_time = 0.3
trial.switch_min = 0.2
trial.switch_max = 0.5
trial.walk_time = 1.2
trial.snapshot_every = 2
"""

# The tiny 3-lane protocol of tests/test_batch.py and tests/test_physics.py (SHORT_TRIALS, success
# after 2 fall-free trials, stop 1 trial after it or after 4).
MINI_SWEEP = (
    """
[sweep]
name = "mini"
eval_trials = 1
[defaults]
trial.success_trials = 2
trial.trials_after_success = 1
trial.max_trials_without_success = 4
"""
    + SHORT_TRIALS
    + """
[[experiment]]
name = "kS0"
reward.k_S = 0.0
[[experiment]]
name = "kS1"
count = 2
reward.k_S = 1.0
"""
)


def load_benchmark(name: str):
    """benchmarks/NAME.py as the module NAME (benchmarks/ holds scripts, not a package). It is
    registered in sys.modules under NAME: native_speed's spawned workers import it by that name."""
    spec = importlib.util.spec_from_file_location(
        name, Path(__file__).resolve().parent.parent / "benchmarks" / f"{name}.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(autouse=True, scope="module")
def _release_compiled():
    """After each test module, drop jax's compiled executables and the engine's chunk programs
    (batch.release_compiled): each holds memory mappings, and one process running the whole suite
    otherwise reaches vm.max_map_count (Makefile, `test`). It also keeps a module's compile times
    its own (a benchmark test that reports compile seconds sees its own compile)."""
    yield
    from cpgjax import batch

    batch.release_compiled()
    jax.clear_caches()
    gc.collect()
