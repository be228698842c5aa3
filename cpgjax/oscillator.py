"""Six-unit Matsuoka CPG of Endo et al. (2008), eqs 1-3 and the feedback symmetry of eq 13.

Units are numbered 1..6 as in the paper and stored at index 0..5:

- units 1, 2: the coupled pair (Figs 3, 5) whose output q1 - q2 sets the leg lengths (eqs 4-5);
- units 3..6: the quad-element oscillator (Fig. 6): two pairs (3, 4) and (5, 6) joined by a
  uni-directional inhibitory ring; q5 - q6 sets the fore-aft foot position (eqs 6-10).

Weight convention (the paper's own, sec. 2.1: "w_jk ... from the kth neuron to the jth neuron"):
``W[j, k]`` is the inhibitory weight FROM unit k+1 TO unit j+1. The ring weights
w35 = w63 = w46 = w54 = ``w_ring`` therefore mean: 5 inhibits 3, 3 inhibits 6, 6 inhibits 4 and
4 inhibits 5, i.e. the inhibition runs round the ring 3 -> 6 -> 4 -> 5 -> 3. With this reading,
free-running, (q5 - q6) LAGS (q3 - q4) by about pi/2: tests/test_oscillator.py measures
+0.50 pi (delay of q5 - q6's upward zero crossing after q3 - q4's, as a fraction of the
period), as docs/design-notes.md ('Matsuoka oscillator') has it (0.501 pi). Read the other way
round, it would lead.

The equations are integrated with explicit Euler at the physics step (1-4 ms): Euler at 1 ms is
within 0.1 % (period) and 0.5 % (amplitude) of 0.1 ms (docs/design-notes.md,
'Matsuoka oscillator').

Shapes: state vectors are (6,); parameters are scalars per lane (stack them along a leading lane
axis and vmap). Time in s, all signals dimensionless.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cpgjax import checks


class MatsuokaParams(NamedTuple):
    """Parameters of eqs 1-3 (floats, or arrays with a leading lane axis when stacked)."""

    tau_cpg: float  # eq 1, time constant of the membrane potential z (s)
    tau_prime_cpg: float  # eq 2, time constant of the self-inhibition z' (s)
    c: float  # eq 1, tonic input; the amplitude is proportional to it
    gamma: float  # eq 1, weight of self-inhibition (adaptation)
    w_pair: float = 2.0  # w12 = w21 (sec. 2.2)
    w_quad: float = 2.0  # w34 = w43 = w56 = w65 (sec. 2.2)
    w_ring: float = 0.5  # w35 = w63 = w46 = w54 (sec. 2.2)


# name -> (tau_cpg, tau_prime_cpg, c, gamma). "walking": the set of sec. 4 used on the robot;
# "fig4": the caption of Fig. 4 (the entrainment demonstration).
PARAM_SETS: dict[str, tuple[float, float, float, float]] = {
    "walking": (0.105, 0.132, 2.08, 2.5),
    "fig4": (0.224, 0.280, 2.36, 2.5),
}


def matsuoka_params(name: str = "walking", **overrides) -> MatsuokaParams:
    """The named parameter set of `PARAM_SETS`, with any field replaced by `overrides`.

    Validates concrete values: tau_cpg, tau_prime_cpg finite > 0; c finite > 0; gamma finite
    >= 0; w_quad finite > 0; w_ring finite >= 0; and Matsuoka's (1985) oscillation condition for
    the pair, 1 + tau_cpg/tau_prime_cpg < w_pair < 1 + gamma. Raises ValueError otherwise.
    """
    if name not in PARAM_SETS:
        raise ValueError(f"unknown Matsuoka parameter set {name!r}; known: {sorted(PARAM_SETS)}")
    fields = dict(zip(("tau_cpg", "tau_prime_cpg", "c", "gamma"), PARAM_SETS[name]))
    fields.update(w_pair=2.0, w_quad=2.0, w_ring=0.5)
    unknown = set(overrides) - set(MatsuokaParams._fields)
    if unknown:
        raise ValueError(f"unknown MatsuokaParams fields {sorted(unknown)}; known: {list(MatsuokaParams._fields)}")
    fields.update(overrides)

    tau = checks.positive("tau_cpg", fields["tau_cpg"])
    tau_p = checks.positive("tau_prime_cpg", fields["tau_prime_cpg"])
    checks.positive("c", fields["c"])
    gamma = checks.finite("gamma", fields["gamma"])
    checks.require(gamma >= 0, f"gamma must be a finite number >= 0, got {fields['gamma']!r}")
    w = checks.finite("w_pair", fields["w_pair"])
    checks.positive("w_quad", fields["w_quad"])
    w_ring = checks.finite("w_ring", fields["w_ring"])
    checks.require(w_ring >= 0, f"w_ring must be a finite number >= 0, got {fields['w_ring']!r}")
    lo, hi = 1.0 + tau / tau_p, 1.0 + gamma
    checks.require(
        (lo < w) & (w < hi),
        "oscillation condition violated (Matsuoka 1985): need 1 + tau_cpg/tau_prime_cpg < w_pair"
        f" < 1 + gamma, got {lo} < {w} < {hi}",
    )
    return MatsuokaParams(**{k: checks.param_value(checks.as_array(k, v)) for k, v in fields.items()})


def weight_matrix(params: MatsuokaParams) -> jax.Array:
    """(6, 6) inhibitory weights, W[j, k] from unit k+1 to unit j+1 (eq 1; see module docstring).

    For one lane (scalar fields); vmap over stacked parameters.
    """
    zero = jnp.zeros_like(jnp.asarray(params.w_pair, dtype=jnp.float32))
    wp = zero + params.w_pair
    wq = zero + params.w_quad
    wr = zero + params.w_ring
    W = jnp.zeros((6, 6), dtype=zero.dtype)
    W = W.at[0, 1].set(wp).at[1, 0].set(wp)  # w12 = w21
    W = W.at[2, 3].set(wq).at[3, 2].set(wq).at[4, 5].set(wq).at[5, 4].set(wq)  # w34 w43 w56 w65
    W = W.at[2, 4].set(wr).at[5, 2].set(wr).at[3, 5].set(wr).at[4, 3].set(wr)  # w35 w63 w46 w54
    return W


class CPGState(NamedTuple):
    z: jax.Array  # (6,) membrane potentials, eq 1
    z_prime: jax.Array  # (6,) self-inhibition, eq 2


def init_state(dtype=jnp.float32) -> CPGState:
    """Deterministic asymmetric start: z = (0.1, 0, 0.1, 0, 0, 0), z' = 0.

    Unit 1 (and its duplicate, unit 3, which receives the same feedback a3 = a1) starts ahead of
    its partner so the symmetric (non-oscillating) equilibrium is left at once; units 5, 6 start
    at rest and are pulled into the ring's phase by the inhibition from units 3, 4.
    """
    z = jnp.array([0.1, 0.0, 0.1, 0.0, 0.0, 0.0], dtype=dtype)
    return CPGState(z=z, z_prime=jnp.zeros(6, dtype=dtype))


def feedback_vector(a1, a5) -> jax.Array:
    """(..., 6) feedback a_j = (a1, -a1, a1, -a1, a5, -a5): eq 13 (a_2m = -a_2m-1) and a3 = a1.

    a1 and a5 are scalars or arrays of any shapes that broadcast together.
    """
    a1, a5 = jnp.broadcast_arrays(jnp.asarray(a1), jnp.asarray(a5))
    return jnp.stack([a1, -a1, a1, -a1, a5, -a5], axis=-1)


def outputs(state: CPGState) -> jax.Array:
    """(..., 6) firing rates q_j = max(0, z_j), eq 3."""
    return jnp.maximum(state.z, 0.0)


def pair_output(state: CPGState) -> jax.Array:
    """q1 - q2, the pair's output (drives p_z, eqs 4-5)."""
    q = outputs(state)
    return q[..., 0] - q[..., 1]


def quad_outputs(state: CPGState) -> tuple[jax.Array, jax.Array]:
    """(q3 - q4, q5 - q6), the quad-element outputs; q5 - q6 drives p_x (eqs 6-10)."""
    q = outputs(state)
    return q[..., 2] - q[..., 3], q[..., 4] - q[..., 5]


def step(params: MatsuokaParams, state: CPGState, a: jax.Array, dt) -> CPGState:
    """One explicit-Euler step of eqs 1-3 over dt seconds with feedback a (6,)."""
    q = outputs(state)
    W = weight_matrix(params)
    dz = (-state.z - W @ q - params.gamma * state.z_prime + params.c + a) / params.tau_cpg  # eq 1
    dz_prime = (-state.z_prime + q) / params.tau_prime_cpg  # eq 2
    return CPGState(z=state.z + dt * dz, z_prime=state.z_prime + dt * dz_prime)


def rollout(params: MatsuokaParams, state: CPGState, a_seq: jax.Array, dt) -> tuple[CPGState, jax.Array]:
    """Integrate over a feedback sequence a_seq (T, 6): returns (final state, q of every step (T, 6)).

    q[t] is the output after step t, i.e. at time (t + 1) * dt.
    """

    def body(s, a):
        s = step(params, s, a, dt)
        return s, outputs(s)

    return jax.lax.scan(body, state, a_seq)


def natural_frequency(params: MatsuokaParams) -> jax.Array:
    """Natural angular frequency (rad/s) of the free pair (Matsuoka 2011; docs/design-notes.md,
    'Matsuoka oscillator'): w_n = (1/tau') sqrt(((tau + tau') gamma - tau w) / (tau w)), with w = w_pair."""
    tau, tau_p, w = params.tau_cpg, params.tau_prime_cpg, params.w_pair
    return jnp.sqrt(((tau + tau_p) * params.gamma - tau * w) / (tau * w)) / tau_p
