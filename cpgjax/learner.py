"""Kimura & Kobayashi (1998) actor-critic with Doya's (2000) continuous-time TD, eqs 16-28.

Optax-style: a NamedTuple state and small pure functions (`init`, `begin_trial`, `update`, `act`),
all jit- and vmap-safe (no Python branching on traced values). The caller owns the random keys:
`act` takes the standard normal sample n of eq 17.

Continuous-time rules (paper numbering) and their discretisation at the learning step dt = 16 ms:

    delta(t) = r(t) - V(t)/tau + dV/dt                                    (eq 22)
      -> delta_k = r_k + [(1 - dt/tau) V(x_k) - V(x_{k-1})] / dt          (backward Euler)
    de/dt = -e/kappa + grad                                               (eqs 23, 27)
      -> e_k = (1 - dt/kappa) e_{k-1} + dt * grad_k                       (Euler)
    dw/dt = rate * delta * e                                              (eqs 24, 28)
      -> w_k = w_{k-1} + dt * rate * delta_k * e_{k-1}                    (Euler)

with grad = b(x) for the critic (dV/dw_c), and for the Gaussian policy of eq 16
d ln pi/d w_mu = (v - mu)/sigma^2 * b(x) and d ln pi/d w_sigma = ((v - mu)^2 - sigma^2)/sigma^2
* (1 - sigma) (sigma = sigmoid(w_sigma), eq 33). v is the sampled output of eq 17, *before* the
saturation of eq 15. The TD error is discrete TD with gamma = 1 - dt/tau on rewards scaled by dt:
dt * delta_k = dt r_k + gamma V_k - V_{k-1}.

**Where dt goes (an inference; the paper states only the continuous laws).** The Euler steps put
one dt in each trace increment and one in each weight increment, so a trace settles near
kappa * grad and a weight step is about dt * rate * kappa * delta * grad. With the paper's values
that is a critic step of dt alpha kappa_c = 0.62 times delta b(x), a mean step of
dt beta_mu kappa_mu = 3.1 times delta (v - mu)/sigma^2 b(x) and a spread step of
dt beta_sigma kappa_sigma = 0.31 times delta times its gradient. In discrete TD(lambda) terms the
critic is w += eta * delta_d * e_d with eta = alpha dt = 1.25, delta_d = dt delta,
lambda gamma = 1 - dt/kappa_c and a trace e_d = e/dt of size kappa_c/dt = 31 times b, so the
effective gain eta * b.e_d = alpha kappa_c |b|^2 is about 6.4 inside the 15 x 15 grid
(|b|^2 = 0.16) and 13.6 at its corners (|b|^2 = 0.35) whenever the state moves between steps;
discrete TD is stable only below about 1-2. On a prototype robot the paper's rates diverged and a
factor 0.1 learned (docs/design-notes.md, 'The learner'), hence `rate_scale`, which multiplies
alpha, beta_mu and beta_sigma so the paper's values stay visible.

**Order within one learning step k** (observe x_k, r_k; then act):

1. `update(params, state, b_k, r_k, terminal_k)`: delta_k scores the move from step k-1 to step k.
   It is applied with the traces as they stood after step k-1 (holding grad V(x_{k-1}) and
   grad ln pi(v_{k-1}|x_{k-1}) and older), before the step-k gradients are added. At the first step
   of a trial (or after the switch from the hand-designed controller) there is no previous step:
   `has_prev` is False and nothing is updated.
2. `act(params, state, b_k, n_k)`: v_k = mu(x_k) + sigma n_k (eq 17), then the step-k gradients
   enter the traces, and b_k is stored as the previous basis for the next `update`.

**Terminal rule (a fall).** When `terminal` is true, V(x_k) in delta_k is replaced by
`terminal_value` (default 0): the fall ends the trial, so no further reward accrues and the integral
of eq 20 stops there. The fall step's own reward (r = -1, sec. 3.3) enters delta_k as usual, so
delta_k = r_fall + [(1 - dt/tau) V_terminal - V(x_{k-1})]/dt. Treating -1 itself as the terminal
value costs an extra -1/dt = -62 in delta; on the prototype that made the learner settle on stepping
in place (docs/design-notes.md, 'The learner'). A trial that ends by the time limit is *not*
terminal: its last `update` bootstraps on V(x_k) as usual, then the caller calls `begin_trial`.

`begin_trial` zeroes all traces and clears `has_prev`; the weights carry over between trials.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cpgjax import checks
from cpgjax.ngnet import NGnet, policy_mean, policy_sigma, value


class KimuraParams(NamedTuple):
    """Learning parameters (sec. 3.1-3.2). Times in s; rates in the units that make w dimensionless.

    tau:            discount time constant of eq 20 (paper 1.0 s).
    alpha:          critic learning rate, eq 24 (paper 78).
    kappa_c:        critic trace time constant, eq 23 (paper 0.5 s).
    beta_mu:        policy-mean learning rate, eq 28 (paper 195).
    beta_sigma:     policy-spread learning rate, eq 28 (paper 195).
    kappa_mu:       policy-mean trace time constant, eq 27 (paper 1.0 s).
    kappa_sigma:    policy-spread trace time constant, eq 27 (paper 0.1 s).
    dt:             learning step, s (paper 16 ms, sec. 4.1).
    rate_scale:     factor on alpha, beta_mu and beta_sigma (not in the paper; 1.0 = as printed).
                    The literal Euler discretisation at the paper's rates diverged on a prototype;
                    0.1 learned (docs/design-notes.md, 'The learner'). See the module docstring.
    terminal_value: V of the fallen state used in the TD error of the fall step, in reward * s
                    (not in the paper; 0 = nothing accrues after the trial ends). See the module
                    docstring for why not -1.
    """

    tau: float = 1.0
    alpha: float = 78.0
    kappa_c: float = 0.5
    beta_mu: float = 195.0
    beta_sigma: float = 195.0
    kappa_mu: float = 1.0
    kappa_sigma: float = 0.1
    dt: float = 0.016
    rate_scale: float = 1.0
    terminal_value: float = 0.0


def kimura_params(**kw) -> KimuraParams:
    """KimuraParams with validated values (ValueError naming the parameter otherwise).

    Every field but terminal_value must be finite and > 0; terminal_value finite. dt must be smaller
    than tau, kappa_c, kappa_mu and kappa_sigma, so that each Euler decay factor 1 - dt/T lies in
    (0, 1) (a larger dt makes the discrete traces and discount flip sign).
    """
    p = KimuraParams(**kw)
    vals = {}
    for name in KimuraParams._fields:
        if name == "terminal_value":
            vals[name] = float(checks.finite(name, getattr(p, name)))
        else:
            vals[name] = float(checks.positive(name, getattr(p, name)))
    dt = vals["dt"]
    for name in ("tau", "kappa_c", "kappa_mu", "kappa_sigma"):
        checks.require(
            dt < vals[name],
            f"{name} must be > dt = {dt} (Euler decay 1 - dt/{name} must be in (0, 1)), got {vals[name]!r}",
        )
    return KimuraParams(**vals)


class LearnerState(NamedTuple):
    """Weights, eligibility traces and the previous step's basis. K basis functions.

    w_c (K,): critic weights (eq 30). w_mu (K,): policy-mean weights (eq 32).
    w_sigma (): policy-spread weight (eq 33). e_c, e_mu (K,), e_sigma (): eligibility traces
    (eqs 23, 27). b_prev (K,): basis at the previous learning step. has_prev (): bool, False at
    the first step of a trial. delta (): the last TD error (0 where no update happened), for logs.
    """

    w_c: jax.Array
    w_mu: jax.Array
    w_sigma: jax.Array
    e_c: jax.Array
    e_mu: jax.Array
    e_sigma: jax.Array
    b_prev: jax.Array
    has_prev: jax.Array
    delta: jax.Array


def init(net_or_K: NGnet | int, w_sigma0: float = 0.0) -> LearnerState:
    """Initial state: w_c = w_mu = 0, w_sigma = w_sigma0, zero traces, no previous step.

    The paper gives no initial weights. w_mu = 0 starts from no learned feedback (a5 = 0, the CPG
    with its reflexes alone); w_c = 0 is the neutral value guess; w_sigma0 = 0 gives sigma = 0.5,
    the midpoint of eq 33's range (0, 1), where its sigmoid is steepest.
    """
    K = net_or_K.centres.shape[0] if isinstance(net_or_K, NGnet) else int(net_or_K)
    zK = jnp.zeros((K,), jnp.float32)
    z = jnp.zeros((), jnp.float32)
    return LearnerState(
        w_c=zK,
        w_mu=zK,
        w_sigma=jnp.asarray(w_sigma0, jnp.float32),
        e_c=zK,
        e_mu=zK,
        e_sigma=z,
        b_prev=zK,
        has_prev=jnp.asarray(False),
        delta=z,
    )


def begin_trial(state: LearnerState) -> LearnerState:
    """Start of a trial (or the switch to the learned controller): zero traces, clear has_prev."""
    return state._replace(
        e_c=jnp.zeros_like(state.e_c),
        e_mu=jnp.zeros_like(state.e_mu),
        e_sigma=jnp.zeros_like(state.e_sigma),
        b_prev=jnp.zeros_like(state.b_prev),
        has_prev=jnp.zeros_like(state.has_prev),
        delta=jnp.zeros_like(state.delta),
    )


def begin_trial_where(done: jax.Array, state: LearnerState) -> LearnerState:
    """`begin_trial(state)` where `done` (a bool scalar) is true, else `state`: for lanes under vmap."""
    fresh = begin_trial(state)
    return jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, state)


def td_error(params: KimuraParams, state: LearnerState, b: jax.Array, r: jax.Array, terminal: jax.Array) -> jax.Array:
    """delta_k for the move k-1 -> k (backward Euler of eq 22), V(x_k) = terminal_value if terminal."""
    v_now = jnp.where(terminal, params.terminal_value, value(state.w_c, b))
    v_prev = value(state.w_c, state.b_prev)
    return r + ((1.0 - params.dt / params.tau) * v_now - v_prev) / params.dt  # eq 22


def update(params: KimuraParams, state: LearnerState, b: jax.Array, r: jax.Array, terminal: jax.Array) -> LearnerState:
    """Apply the TD error of the move k-1 -> k to all weights (eqs 22, 24, 28).

    b: (K,) basis b(x_k) of this step's observation. r: reward r_k of this step (eq 29).
    terminal: bool, this step is a fall (V(x_k) := terminal_value). Traces are those after step
    k-1; nothing changes but `delta` (set to 0) when has_prev is False.
    """
    delta = jnp.where(state.has_prev, td_error(params, state, b, r, terminal), 0.0)
    step = params.dt * params.rate_scale * delta
    return state._replace(
        w_c=state.w_c + step * params.alpha * state.e_c,  # eq 24
        w_mu=state.w_mu + step * params.beta_mu * state.e_mu,  # eq 28 (mu)
        w_sigma=state.w_sigma + step * params.beta_sigma * state.e_sigma,  # eq 28 (sigma)
        delta=delta.astype(state.delta.dtype),
    )


def grad_log_prob(w_mu: jax.Array, w_sigma: jax.Array, b: jax.Array, v: jax.Array):
    """Analytic (d ln pi/d w_mu (K,), d ln pi/d w_sigma ()) of the policy of eqs 16, 32, 33."""
    mu = policy_mean(w_mu, b)
    sigma = policy_sigma(w_sigma)
    g_mu = (v - mu) / sigma**2 * b
    g_sigma = ((v - mu) ** 2 - sigma**2) / sigma**2 * (1.0 - sigma)
    return g_mu, g_sigma


def act(params: KimuraParams, state: LearnerState, b: jax.Array, noise: jax.Array):
    """Sample v_k (eq 17) and add this step's gradients to the traces (eqs 23, 27).

    b: (K,) basis b(x_k). noise: n_k ~ N(0, 1), drawn by the caller. Returns (state, v); v is before
    the saturation of eq 15. Stores b as b_prev and sets has_prev.
    """
    v = policy_mean(state.w_mu, b) + policy_sigma(state.w_sigma) * noise  # eq 17
    g_mu, g_sigma = grad_log_prob(state.w_mu, state.w_sigma, b, v)
    dt = params.dt
    state = state._replace(
        e_c=(1.0 - dt / params.kappa_c) * state.e_c + dt * b,  # eq 23
        e_mu=(1.0 - dt / params.kappa_mu) * state.e_mu + dt * g_mu,  # eq 27 (mu)
        e_sigma=(1.0 - dt / params.kappa_sigma) * state.e_sigma + dt * g_sigma,  # eq 27 (sigma)
        b_prev=b,
        has_prev=jnp.ones_like(state.has_prev),
    )
    return state, v


def log_prob(w_mu: jax.Array, w_sigma: jax.Array, b: jax.Array, v: jax.Array) -> jax.Array:
    """ln pi(v | x) of the Gaussian policy (eq 16) with mu from eq 32 and sigma from eq 33."""
    mu = policy_mean(w_mu, b)
    sigma = policy_sigma(w_sigma)
    return -0.5 * ((v - mu) / sigma) ** 2 - jnp.log(sigma) - 0.5 * jnp.log(2.0 * jnp.pi)  # eq 16
