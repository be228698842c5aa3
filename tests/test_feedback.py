"""Reflex feedback eq 14 and saturation eq 15."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import feedback as fb

MG = 7.0 * 9.81


def test_eq14_value_and_signs():
    p = fb.feedback_params()
    a1 = jax.jit(fb.a1_reflex)
    assert float(a1(p, 50.0, 20.0, MG, 0.1)) == pytest.approx(0.4 * 30.0 / MG + 1.8 * 0.1, rel=1e-6)
    assert float(a1(p, 60.0, 10.0, MG, 0.0)) > 0  # more load on the right -> extend the right leg
    assert float(a1(p, 10.0, 60.0, MG, 0.0)) < 0
    assert float(a1(p, 35.0, 35.0, MG, 0.05)) > 0  # leaning right -> extend the right leg
    assert float(a1(p, 35.0, 35.0, MG, -0.05)) < 0
    assert float(a1(p, 35.0, 35.0, MG, 0.0)) == 0.0


def test_saturation_bounds_and_unit_slope():
    sat = jax.jit(fb.saturate)
    a_max = 2.0
    v = jnp.linspace(-1e3, 1e3, 2001)
    a = np.asarray(sat(v, a_max))
    assert np.all(np.abs(a) <= a_max) and np.all(np.diff(a) > 0)
    assert float(sat(1e3, a_max)) == pytest.approx(a_max, abs=2e-3)
    assert float(sat(-1e3, a_max)) == pytest.approx(-a_max, abs=2e-3)
    assert float(sat(0.0, a_max)) == 0.0
    # a = a_max g(v) with g'(0) = 1
    assert float(jax.grad(fb.saturate)(0.0, a_max)) == pytest.approx(a_max, rel=1e-6)
    assert float(sat(1.0, a_max)) == pytest.approx(a_max * 2 / np.pi * np.arctan(np.pi / 2), rel=1e-6)


def test_vmap_over_gains_equals_loop():
    sets = [fb.feedback_params(), fb.feedback_params(h_ER=0.0, h_VSR=1.0), fb.feedback_params(h_VSR=-0.5)]
    stacked = jax.tree.map(lambda *x: jnp.array(x, jnp.float32), *sets)
    f_r, f_l, roll = jnp.array([40.0, 10.0, 30.0]), jnp.array([20.0, 50.0, 30.0]), jnp.array([0.1, -0.2, 0.3])
    batch = jax.jit(jax.vmap(fb.a1_reflex, in_axes=(0, 0, 0, None, 0)))(stacked, f_r, f_l, MG, roll)
    for i, p in enumerate(sets):
        assert float(batch[i]) == pytest.approx(float(fb.a1_reflex(p, f_r[i], f_l[i], MG, roll[i])), rel=1e-6)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(a5_max=0.0), "a5_max"),
        (dict(a5_max=-1.0), "a5_max"),
        (dict(h_ER=float("nan")), "NaN"),
        (dict(h_VSR=float("inf")), "h_VSR"),
        (dict(k_S=1.0), "k_S"),
    ],
)
def test_invalid_parameters_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        fb.feedback_params(**kw)
