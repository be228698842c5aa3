"""Normalised Gaussian network (NGnet) over the pelvis rates, eqs 30-33 of Endo et al. (2008).

The learner's input is x = (roll rate, pitch rate) of the pelvis in rad/s (sec. 3; the appendix
writes theta for the grid's axes, but the inputs are the angular *rates*). Value and policy mean
are linear in the normalised basis b(x); the policy spread is a sigmoid of one scalar weight:

    V(x)    = sum_k w_c[k]  b_k(x)                                        (eq 30)
    b_k(x)  = phi_k(x) / sum_l phi_l(x),  phi_k(x) = exp(-||s_k * (x - c_k)||^2)   (eq 31)
    mu(x)   = sum_k w_mu[k] b_k(x)                                        (eq 32)
    sigma   = 1 / (1 + exp(-w_sigma))                                     (eq 33)

Two readings of eq 31, both documented choices:

- **Squared norm.** The paper prints exp(-||s_k^T (x - c_k)||) without the square. Its cited source
  (Doya 2000) uses the squared norm, i.e. Gaussian bases; the unsquared form would be a
  Laplacian (cone-shaped, non-differentiable at the centre), so we read it as a typo.
- **Diagonal s_k.** s_k^T (x - c_k) is read as the elementwise product of a per-axis inverse width
  s_k (units s/rad) with x - c_k, i.e. a diagonal scaling matrix, as in Doya (2000).

Width rule (the paper gives none): on a grid with spacing h = (high - low)/(n - 1) per axis,
s = overlap / h, so that a basis function falls to phi = exp(-overlap^2) at its neighbours' centres.
`overlap = 1` (the default) makes neighbours meet at exp(-1) -- the customary choice
(docs/design-notes.md, 'NGnet'); on the paper's 15 x 15 grid over [-2, 2]^2 rad/s,
h = 4/14 = 0.286 rad/s and s = 3.5 s/rad.

Inputs are clipped to the grid's box [x_low, x_high] before the basis is computed, so the network
extrapolates as a constant beyond the grid (the normalised basis would in any case saturate on the
outermost functions).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import checks


class NGnet(NamedTuple):
    """Basis layout of the NGnet (eq 31). Shapes for K basis functions over a 2-D input.

    centres: (K, 2) c_k in rad/s, ordered with the roll-rate index slowest (row-major over the grid).
    scales:  (K, 2) s_k, per-axis inverse widths in s/rad.
    x_low:   (2,) lower corner of the input box, rad/s; inputs are clipped to [x_low, x_high].
    x_high:  (2,) upper corner of the input box, rad/s.
    """

    centres: jax.Array
    scales: jax.Array
    x_low: jax.Array
    x_high: jax.Array


def ngnet_grid(n: int = 15, low=-2.0, high=2.0, overlap: float = 1.0) -> NGnet:
    """An n x n grid of basis functions evenly spaced over [low, high] on each axis (appendix).

    n:       basis functions per axis (>= 2); K = n * n. The paper uses 15 (225 functions).
    low:     lower bound of both rates, rad/s (scalar or (2,) for (roll rate, pitch rate)); paper -2.
    high:    upper bound, rad/s (scalar or (2,)); paper 2. Must exceed `low` on each axis.
    overlap: s_k * spacing, dimensionless (> 0): phi_k = exp(-overlap^2) at a neighbouring centre.
             1.0 (neighbours meet at exp(-1)) is the customary choice; the paper gives no width.
    Returns float32 arrays; the centre index k = i * n + j has roll rate index i, pitch rate index j.
    """
    n_arr = checks.as_array("n", n)
    checks.require(
        n_arr.shape == () and float(n_arr) == int(n_arr) and int(n_arr) >= 2, f"n must be an integer >= 2, got {n!r}"
    )
    n = int(n_arr)
    lo = np.broadcast_to(checks.finite("low", low), (2,)).astype(np.float64)
    hi = np.broadcast_to(checks.finite("high", high), (2,)).astype(np.float64)
    checks.require(lo < hi, f"low must be < high on each axis, got low={low!r}, high={high!r}")
    ov = float(checks.positive("overlap", overlap))

    axes = [np.linspace(lo[d], hi[d], n) for d in range(2)]
    g_roll, g_pitch = np.meshgrid(axes[0], axes[1], indexing="ij")
    centres = np.stack([g_roll.ravel(), g_pitch.ravel()], axis=-1)  # (K, 2)
    spacing = (hi - lo) / (n - 1)  # (2,) rad/s
    scales = np.broadcast_to(ov / spacing, centres.shape)  # s_k, s/rad
    f32 = lambda a: jnp.asarray(a, dtype=jnp.float32)  # noqa: E731
    return NGnet(f32(centres), f32(scales), f32(lo), f32(hi))


def basis(net: NGnet, x: jax.Array) -> jax.Array:
    """Normalised basis b(x) (eq 31), shape (..., K) for x of shape (..., 2) in rad/s.

    x is clipped to the net's box; the largest exponent is subtracted before exp, so b sums to one
    (to float rounding) for any finite x.
    """
    x = jnp.clip(x, net.x_low, net.x_high)
    z = -jnp.sum(jnp.square(net.scales * (x[..., None, :] - net.centres)), axis=-1)  # (..., K)
    phi = jnp.exp(z - jnp.max(z, axis=-1, keepdims=True))  # eq 31
    return phi / jnp.sum(phi, axis=-1, keepdims=True)


def value(w_c: jax.Array, b: jax.Array) -> jax.Array:
    """V(x; w_c) = sum_k w_c[k] b_k(x) (eq 30). w_c (K,), b (..., K) -> (...)."""
    return jnp.sum(w_c * b, axis=-1)


def policy_mean(w_mu: jax.Array, b: jax.Array) -> jax.Array:
    """mu(x; w_mu) = sum_k w_mu[k] b_k(x) (eq 32). w_mu (K,), b (..., K) -> (...)."""
    return jnp.sum(w_mu * b, axis=-1)


def policy_sigma(w_sigma: jax.Array) -> jax.Array:
    """sigma(w_sigma) = 1 / (1 + exp(-w_sigma)) (eq 33), in (0, 1)."""
    return jax.nn.sigmoid(w_sigma)
