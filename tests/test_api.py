"""The public API of `cpgjax` (cpgjax/__init__.py): every name resolves, importing the package or
loading and running a policy imports no JAX, and a policy saves and loads back unchanged."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cpgjax

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "sweeps" / "policies" / "reference_k2.npz"


def test_every_public_name_resolves():
    for name in cpgjax.__all__:
        assert getattr(cpgjax, name) is not None, name
    assert set(cpgjax.__all__) <= set(dir(cpgjax))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        cpgjax.nope


def test_the_deployment_side_imports_no_jax():
    code = (
        "import sys, cpgjax; p = cpgjax.load_policy(sys.argv[1]); r = cpgjax.run_policy(p, walk_time=0.3);"
        "assert not r.fell; assert isinstance(p, cpgjax.Policy);"
        "assert not any(m == 'jax' or m.startswith('jax.') for m in sys.modules), 'jax imported'"
    )
    subprocess.run([sys.executable, "-c", code, str(REFERENCE)], check=True, capture_output=True)


def test_a_policy_saves_and_loads_back_unchanged(tmp_path):
    p = cpgjax.load_policy(REFERENCE)
    q = cpgjax.Policy.load(p.save(tmp_path / "copy.npz"))
    assert q.path == tmp_path / "copy.npz"
    assert q.metadata == p.metadata and q.model_xml == p.model_xml
    assert sorted(q.arrays) == sorted(p.arrays)
    for k, v in p.arrays.items():
        np.testing.assert_array_equal(q.arrays[k], v)
    for obs in ((0.3, -0.2), (-1.5, 0.7)):
        assert q.act(obs) == p.act(obs) and q.mean(obs) != 0.0
