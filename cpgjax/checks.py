"""Validation of concrete parameter values, run when parameters are built (never under jit).

Every parameter constructor calls these so a bad value fails with a clear ValueError naming the
parameter and the allowed range, instead of a NaN deep inside a traced program.
"""

from __future__ import annotations

import numpy as np


def as_array(name: str, value) -> np.ndarray:
    """`value` as a float64 NumPy array; ValueError if it is not numeric or holds a NaN."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number or array of numbers, got {value!r}") from exc
    if np.isnan(arr).any():
        raise ValueError(f"{name}: NaN is not allowed (got {value!r})")
    return arr


def require(ok, message: str) -> None:
    """Raise ValueError(message) unless every element of `ok` is true."""
    if not bool(np.all(ok)):
        raise ValueError(message)


def positive(name: str, value) -> np.ndarray:
    arr = as_array(name, value)
    require(np.isfinite(arr) & (arr > 0), f"{name} must be a finite number > 0, got {value!r}")
    return arr


def finite(name: str, value) -> np.ndarray:
    arr = as_array(name, value)
    require(np.isfinite(arr), f"{name} must be finite, got {value!r}")
    return arr


def in_range(name: str, value, lo: float, hi: float) -> np.ndarray:
    arr = as_array(name, value)
    require((arr >= lo) & (arr <= hi), f"{name} must be in [{lo}, {hi}], got {value!r}")
    return arr


def param_value(arr: np.ndarray):
    """A validated value as stored in a parameter NamedTuple: a Python float for a scalar (one lane),
    a float32 jax array for stacked lanes."""
    import jax.numpy as jnp  # only here: the NumPy side (cpgjax/proxy.py's ranges) validates without JAX

    arr = np.asarray(arr)
    return float(arr) if arr.ndim == 0 else jnp.asarray(arr, dtype=jnp.float32)


def with_defaults(cls, kw: dict) -> dict:
    """{field: value} of the NamedTuple class `cls` with its defaults replaced by `kw`; ValueError
    naming the unknown fields (and the known ones) if `kw` has any."""
    unknown = set(kw) - set(cls._fields)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}; known: {list(cls._fields)}")
    return cls()._replace(**kw)._asdict()
