"""NGnet (eqs 30-33): normalisation, grid layout and widths, clipping, policy gradients."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import learner, ngnet

NET = ngnet.ngnet_grid()  # the paper's 15 x 15 grid over [-2, 2]^2 rad/s
basis_j = jax.jit(ngnet.basis)


def test_basis_sums_to_one_anywhere():
    key = jax.random.key(0)
    inside = jax.random.uniform(key, (200, 2), minval=-2.5, maxval=2.5)
    far = jnp.array([[1e6, -1e6], [-1e30, 3.0], [jnp.inf, -jnp.inf], [0.0, 50.0], [-7.0, -7.0]])
    for x in (inside, far):
        b = basis_j(NET, x)
        assert b.shape == (x.shape[0], 225)
        assert bool(jnp.all(jnp.isfinite(b))) and bool(jnp.all(b >= 0))
        np.testing.assert_allclose(np.asarray(b.sum(-1)), 1.0, rtol=0, atol=2e-6)


def test_grid_centres_and_widths():
    c = np.asarray(NET.centres)
    h = 4.0 / 14.0
    assert c.shape == (225, 2)
    np.testing.assert_allclose(c[0], [-2.0, -2.0], atol=1e-6)
    np.testing.assert_allclose(c[1], [-2.0, -2.0 + h], atol=1e-6)  # pitch rate index fastest
    np.testing.assert_allclose(c[15], [-2.0 + h, -2.0], atol=1e-6)  # roll rate index slowest
    np.testing.assert_allclose(c[-1], [2.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(c[112], [0.0, 0.0], atol=1e-6)  # centre of the grid
    np.testing.assert_allclose(np.asarray(NET.scales), 3.5, rtol=1e-6)  # s = overlap / spacing
    np.testing.assert_allclose(np.asarray(NET.x_low), -2.0)
    np.testing.assert_allclose(np.asarray(NET.x_high), 2.0)


@pytest.mark.parametrize("overlap", [1.0, 0.7])
def test_neighbour_meets_at_exp_minus_overlap_squared(overlap):
    net = ngnet.ngnet_grid(overlap=overlap)
    b = np.asarray(basis_j(net, net.centres[112]))
    # phi_k(c_k) = 1; the neighbours along each axis: exp(-overlap^2); diagonal: exp(-2 overlap^2).
    for k, expo in ((113, 1), (111, 1), (127, 1), (97, 1), (128, 2), (96, 2)):
        np.testing.assert_allclose(b[k] / b[112], math.exp(-expo * overlap**2), rtol=1e-5)
    assert int(np.argmax(b)) == 112


def test_gaussian_profile_is_squared_norm():
    # Along the roll axis at distance d from c_112 the ratio phi_113/phi_112 is exp(-s^2((h-d)^2-d^2)).
    d, s, h = 0.1, 3.5, 4.0 / 14.0
    b = np.asarray(basis_j(NET, jnp.array([0.0, d])))
    np.testing.assert_allclose(b[113] / b[112], math.exp(-(s**2) * ((h - d) ** 2 - d**2)), rtol=1e-5)


def test_inputs_are_clipped_to_the_box():
    x = jnp.array([[3.0, -0.5], [-9.0, 2.5], [0.3, -40.0]])
    np.testing.assert_array_equal(np.asarray(basis_j(NET, x)), np.asarray(basis_j(NET, jnp.clip(x, -2.0, 2.0))))


def test_value_mean_sigma():
    b = basis_j(NET, jnp.array([0.4, -1.1]))
    w = jnp.linspace(-1.0, 2.0, 225)
    np.testing.assert_allclose(float(ngnet.value(w, b)), float(np.dot(w, b)), rtol=1e-6)
    np.testing.assert_allclose(float(ngnet.policy_mean(w, b)), float(np.dot(w, b)), rtol=1e-6)
    # constant weights reproduce the constant, since b sums to one
    np.testing.assert_allclose(float(ngnet.value(jnp.full(225, 0.37), b)), 0.37, rtol=1e-6)
    np.testing.assert_allclose(float(ngnet.policy_sigma(0.0)), 0.5)
    np.testing.assert_allclose(float(ngnet.policy_sigma(2.0)), 1 / (1 + math.exp(-2.0)), rtol=1e-6)


def test_analytic_log_prob_gradient_equals_autodiff():
    keys = jax.random.split(jax.random.key(1), 4)
    n = 64
    w_mu = jax.random.normal(keys[0], (n, 225)) * 0.5
    w_sigma = jax.random.normal(keys[1], (n,)) * 1.5
    b = basis_j(NET, jax.random.uniform(keys[2], (n, 2), minval=-2.0, maxval=2.0))
    v = jax.random.normal(keys[3], (n,)) * 1.5
    auto = jax.jit(jax.vmap(jax.grad(learner.log_prob, argnums=(0, 1))))(w_mu, w_sigma, b, v)
    ana = jax.jit(jax.vmap(learner.grad_log_prob))(w_mu, w_sigma, b, v)
    np.testing.assert_allclose(np.asarray(ana[0]), np.asarray(auto[0]), rtol=2e-5, atol=2e-6)
    np.testing.assert_allclose(np.asarray(ana[1]), np.asarray(auto[1]), rtol=2e-5, atol=2e-6)
    assert float(jnp.max(jnp.abs(ana[1]))) > 0.5  # the points exercise non-trivial gradients


def test_act_uses_the_analytic_gradient():
    # The trace increment of `act` from zero traces is dt * d ln pi / dw at the sampled v.
    p = learner.kimura_params()
    st = learner.init(NET)._replace(w_mu=jnp.linspace(-1, 1, 225), w_sigma=jnp.asarray(-0.8))
    b = basis_j(NET, jnp.array([1.2, 0.3]))
    st2, v = jax.jit(learner.act)(p, st, b, jnp.asarray(0.9))
    g_mu, g_sigma = jax.grad(learner.log_prob, argnums=(0, 1))(st.w_mu, st.w_sigma, b, v)
    np.testing.assert_allclose(np.asarray(st2.e_mu), p.dt * np.asarray(g_mu), rtol=2e-5, atol=1e-8)
    np.testing.assert_allclose(float(st2.e_sigma), p.dt * float(g_sigma), rtol=2e-5)


@pytest.mark.parametrize(
    "kw",
    [
        dict(n=1),
        dict(n=2.5),
        dict(n=float("nan")),
        dict(low=2.0, high=2.0),
        dict(low=1.0, high=-1.0),
        dict(overlap=0.0),
        dict(overlap=-1.0),
        dict(overlap=float("inf")),
        dict(high=float("nan")),
    ],
)
def test_invalid_grid_raises(kw):
    with pytest.raises(ValueError):
        ngnet.ngnet_grid(**kw)
