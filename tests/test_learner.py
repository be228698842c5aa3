"""Kimura actor-critic (eqs 16-28): exact update arithmetic, terminal rule, critic fixed point,
vmap over parameter sets, validation, and learning on a small partially observed control task."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import learner, ngnet, reward

update_j = jax.jit(learner.update)
act_j = jax.jit(learner.act)


def _state(K=4, seed=0):
    """A mid-trial state with non-trivial weights and traces."""
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)  # noqa: E731
    b_prev = jnp.asarray(rng.dirichlet(np.ones(K)), jnp.float32)
    return learner.LearnerState(
        w_c=f(K),
        w_mu=f(K),
        w_sigma=jnp.asarray(-0.3, jnp.float32),
        e_c=f(K) * 0.1,
        e_mu=f(K) * 0.1,
        e_sigma=jnp.asarray(0.05, jnp.float32),
        b_prev=b_prev,
        has_prev=jnp.asarray(True),
        delta=jnp.asarray(0.0, jnp.float32),
    )


def test_init_and_begin_trial():
    st = learner.init(ngnet.ngnet_grid(5))
    assert st.w_c.shape == st.w_mu.shape == st.e_c.shape == st.e_mu.shape == st.b_prev.shape == (25,)
    assert st.w_sigma.shape == st.e_sigma.shape == st.delta.shape == ()
    assert not bool(st.has_prev) and float(jnp.abs(st.w_c).sum()) == 0.0
    np.testing.assert_allclose(float(ngnet.policy_sigma(st.w_sigma)), 0.5)
    np.testing.assert_allclose(float(learner.init(7, w_sigma0=-2.0).w_sigma), -2.0)
    s = _state()
    s2 = learner.begin_trial(s)
    for name in ("w_c", "w_mu", "w_sigma"):
        np.testing.assert_array_equal(np.asarray(getattr(s2, name)), np.asarray(getattr(s, name)))
    for name in ("e_c", "e_mu", "e_sigma", "b_prev", "delta"):
        assert float(jnp.abs(getattr(s2, name)).sum()) == 0.0
    assert not bool(s2.has_prev)
    s3 = jax.jit(learner.begin_trial_where)(jnp.asarray(False), s)
    np.testing.assert_array_equal(np.asarray(s3.e_c), np.asarray(s.e_c))
    assert bool(s3.has_prev)


def test_update_arithmetic():
    p = learner.kimura_params(rate_scale=0.3, tau=0.8)
    s = _state()
    b = jnp.asarray([0.1, 0.2, 0.3, 0.4], jnp.float32)
    r = 0.7
    s2 = update_j(p, s, b, r, False)
    w = np.asarray(s.w_c, np.float64)
    v_now, v_prev = w @ np.asarray(b, np.float64), w @ np.asarray(s.b_prev, np.float64)
    delta = r + ((1 - p.dt / p.tau) * v_now - v_prev) / p.dt  # eq 22, backward Euler
    np.testing.assert_allclose(float(s2.delta), delta, rtol=2e-5)
    k = p.dt * p.rate_scale * delta
    np.testing.assert_allclose(np.asarray(s2.w_c), w + k * p.alpha * np.asarray(s.e_c), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(s2.w_mu), np.asarray(s.w_mu) + k * p.beta_mu * np.asarray(s.e_mu), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(float(s2.w_sigma), float(s.w_sigma) + k * p.beta_sigma * float(s.e_sigma), rtol=1e-5)
    # update leaves traces and the previous basis alone (they move in `act`)
    for name in ("e_c", "e_mu", "e_sigma", "b_prev"):
        np.testing.assert_array_equal(np.asarray(getattr(s2, name)), np.asarray(getattr(s, name)))


@pytest.mark.parametrize("v_term", [0.0, -1.0, 2.5])
def test_terminal_step_uses_terminal_value(v_term):
    p = learner.kimura_params(terminal_value=v_term)
    s = _state(seed=3)
    v_prev = float(np.asarray(s.w_c, np.float64) @ np.asarray(s.b_prev, np.float64))
    for b in (jnp.asarray([1.0, 0, 0, 0]), jnp.asarray([0, 0, 0.5, 0.5])):  # V(x_k) must not matter
        s2 = update_j(p, s, b, -1.0, True)
        expect = -1.0 + ((1 - p.dt / p.tau) * v_term - v_prev) / p.dt
        np.testing.assert_allclose(float(s2.delta), expect, rtol=2e-5)
        k = p.dt * expect
        np.testing.assert_allclose(
            np.asarray(s2.w_c), np.asarray(s.w_c) + k * p.alpha * np.asarray(s.e_c), rtol=1e-5, atol=1e-5
        )


def test_no_update_on_first_step():
    p = learner.kimura_params()
    s = learner.begin_trial(_state())._replace(e_c=jnp.ones(4), e_mu=jnp.ones(4))  # has_prev False
    s2 = update_j(p, s, jnp.asarray([0.25] * 4), 5.0, False)
    s3 = update_j(p, s, jnp.asarray([0.25] * 4), -1.0, True)
    for t in (s2, s3):
        for name in ("w_c", "w_mu", "w_sigma"):
            np.testing.assert_array_equal(np.asarray(getattr(t, name)), np.asarray(getattr(s, name)))
        assert float(t.delta) == 0.0
    # after one act the next update does change the weights
    s4, _ = act_j(p, s, jnp.asarray([0.25] * 4), 0.3)
    assert bool(s4.has_prev)
    s5 = update_j(p, s4, jnp.asarray([0.25] * 4), 5.0, False)
    assert float(jnp.abs(s5.w_c - s4.w_c).max()) > 1e-3


def test_act_sample_and_traces():
    p = learner.kimura_params()
    s = _state(seed=5)
    b = jnp.asarray([0.4, 0.3, 0.2, 0.1], jnp.float32)
    n = 1.3
    s2, v = act_j(p, s, b, n)
    mu = float(np.asarray(s.w_mu, np.float64) @ np.asarray(b, np.float64))
    sig = 1 / (1 + math.exp(-float(s.w_sigma)))
    np.testing.assert_allclose(float(v), mu + sig * n, rtol=1e-5)  # eq 17
    bn = np.asarray(b, np.float64)
    np.testing.assert_allclose(
        np.asarray(s2.e_c), (1 - p.dt / p.kappa_c) * np.asarray(s.e_c) + p.dt * bn, rtol=1e-5, atol=1e-7
    )  # eq 23
    np.testing.assert_allclose(
        np.asarray(s2.e_mu), (1 - p.dt / p.kappa_mu) * np.asarray(s.e_mu) + p.dt * n / sig * bn, rtol=1e-5, atol=1e-7
    )  # eq 27
    np.testing.assert_allclose(
        float(s2.e_sigma), (1 - p.dt / p.kappa_sigma) * float(s.e_sigma) + p.dt * (n**2 - 1) * (1 - sig), rtol=1e-5
    )  # eq 27
    np.testing.assert_array_equal(np.asarray(s2.b_prev), np.asarray(b))
    assert bool(s2.has_prev)
    # weights do not move in act
    np.testing.assert_array_equal(np.asarray(s2.w_c), np.asarray(s.w_c))


def _critic_run(p, bs, r):
    """Alternate update/act along the basis sequence bs (T, K) with constant reward r, noise 0."""

    def step(s, b):
        s = learner.update(p, s, b, r, False)
        s, _ = learner.act(p, s, b, 0.0)
        return s, (ngnet.value(s.w_c, b), s.delta)

    return jax.lax.scan(step, learner.init(bs.shape[1]), bs)


def test_critic_learns_discounted_value_of_constant_reward():
    # Fixed point: delta = r + ((1 - dt/tau) V - V)/dt = r - V/tau = 0  =>  V = r * tau exactly.
    p = learner.kimura_params(tau=0.5)
    r = 0.3
    bs = jnp.ones((1500, 1), jnp.float32)  # one basis function, the state never changes
    s, (vs, ds) = jax.jit(_critic_run)(p, bs, r)
    np.testing.assert_allclose(float(vs[-1]), r * p.tau, rtol=1e-5)
    assert abs(float(ds[-1])) < 1e-4
    # the first steps against a float64 re-implementation of the same recursion
    w, e, vs64 = 0.0, 0.0, []
    for k in range(40):
        if k > 0:
            w += p.dt * p.alpha * (r + ((1 - p.dt / p.tau) * w - w) / p.dt) * e
        e = (1 - p.dt / p.kappa_c) * e + p.dt
        vs64.append(w)
    np.testing.assert_allclose(np.asarray(vs[:40]), vs64, rtol=1e-4, atol=1e-6)


def test_critic_fixed_point_on_a_moving_state():
    # On a normalised basis V = r tau everywhere (w_c = r tau) gives delta = 0 for every move;
    # from w_c = 0 the critic (rates x 0.3) converges there along a random walk over the grid.
    net = ngnet.ngnet_grid(3, overlap=1.0)
    p = learner.kimura_params(rate_scale=0.3)
    r = -0.4
    xs = jnp.cumsum(jax.random.normal(jax.random.key(2), (12000, 2)) * 0.15, axis=0)
    xs = 2.0 * jnp.sin(xs)  # wander over [-2, 2]^2
    bs = ngnet.basis(net, xs)
    s, (vs, ds) = jax.jit(_critic_run)(p, bs, r)
    np.testing.assert_allclose(np.asarray(s.w_c), r * p.tau, atol=4e-3)
    np.testing.assert_allclose(np.asarray(vs[-500:]), r * p.tau, atol=2e-3)
    s0 = learner.init(9)._replace(w_c=jnp.full(9, r * p.tau), b_prev=bs[0], has_prev=jnp.asarray(True))
    d = jax.jit(jax.vmap(lambda b, bp: learner.update(p, s0._replace(b_prev=bp), b, r, False).delta))(
        bs[1:200], bs[:199]
    )
    assert float(jnp.abs(d).max()) < 1e-4


def _sequence(p, seed, T=40, K=6):
    keys = jax.random.split(jax.random.key(seed), 3)
    bs = jax.nn.softmax(jax.random.normal(keys[0], (T, K)) * 2, axis=-1)
    rs = jax.random.normal(keys[1], (T,)) * 0.2
    ns = jax.random.normal(keys[2], (T,))
    term = jnp.arange(T) == 25

    def step(s, inp):
        b, r, n, t = inp
        s = learner.update(p, s, b, r, t)
        s, v = learner.act(p, s, b, n)
        s = learner.begin_trial_where(t, s)
        return s, (v, s.delta)

    return jax.lax.scan(step, learner.init(K), (bs, rs, ns, term))


def test_vmap_over_params_equals_loop():
    ps = [
        learner.kimura_params(),
        learner.kimura_params(alpha=30.0, tau=0.7, rate_scale=0.1, terminal_value=-1.0),
        learner.kimura_params(beta_mu=50.0, beta_sigma=20.0, kappa_sigma=0.05, dt=0.008),
    ]
    stacked = jax.tree.map(lambda *a: jnp.asarray(a, jnp.float32), *ps)
    batched = jax.jit(jax.vmap(_sequence, in_axes=(0, None)))(stacked, 7)
    run1 = jax.jit(_sequence, static_argnums=1)
    for i, p in enumerate(ps):
        one = run1(jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), p), 7)
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(batched)):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(a), rtol=1e-5, atol=1e-6)
    # the three parameter sets really differ
    assert float(jnp.abs(batched[0].w_c[0] - batched[0].w_c[1]).max()) > 1e-3


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(tau=0.0), "tau"),
        (dict(tau=-1.0), "tau"),
        (dict(alpha=float("nan")), "alpha"),
        (dict(beta_mu=float("inf")), "beta_mu"),
        (dict(beta_sigma=0.0), "beta_sigma"),
        (dict(kappa_c=-0.5), "kappa_c"),
        (dict(rate_scale=0.0), "rate_scale"),
        (dict(dt=0.0), "dt"),
        (dict(dt=0.1), "kappa_sigma"),
        (dict(kappa_mu=0.01), "kappa_mu"),
        (dict(terminal_value=float("nan")), "terminal_value"),
    ],
)
def test_invalid_params_raise(kw, name):
    with pytest.raises(ValueError, match=name):
        learner.kimura_params(**kw)


# ---------------------------------------------------------------------------------------------
# A small partially observed continuous-time control task (defined here, pure JAX).
#
# "Roll" is a negatively damped oscillator at the 0.8 s walking rhythm, driven by the saturated
# learned feedback u = a_max g(v) (eq 15): phi'' = -w0^2 phi + c phi' + k_u u + noise. Left alone
# (u = 0) its amplitude grows as exp(c t / 2) and it "falls" (|phi| > 0.3 rad) within a few
# seconds. "Pitch" is a stable noise-driven oscillator the action does not touch. The agent sees
# only the two rates (phi', psi') through a 5 x 5 NGnet over [-2, 2]^2 rad/s; the angles, and so
# the oscillators' phases, are hidden. A policy that damps the roll, v ~ -k phi' with k u > c,
# keeps it up; it must also learn to ignore the pitch rate. Reward: eq 29 with pelvis height
# h1 = l cos(phi) (l = 0.28 m, h' = 0.272 m), v_x = 0.1 m/s while up (k_S = 1), r = -1 at the
# fall. Trials last at most 5 s (312 learning steps of 16 ms, physics at 4 ms, semi-implicit
# Euler); the initial amplitude and phase are random. Rates x 0.1 (rate_scale;
# docs/design-notes.md, 'The learner').
W0, C_NEG, K_U, A_MAX = 2 * math.pi / 0.8, 1.5, 5.0, 1.0
W1, D_PITCH, NOISE = 2 * math.pi / 0.6, 1.0, 0.5
L, PHI_FALL, V_WALK, T_STEPS, SUB = 0.28, 0.3, 0.1, 312, 4
N_TRIALS, N_SEEDS, N_CMP = 200, 4, 25
TOY_NET = ngnet.ngnet_grid(5)


def _trial(kp, rp, st, key):
    """One trial; returns (state, (accumulated reward sum r dt, learning steps until the fall))."""
    k0, k1, k2 = jax.random.split(key, 3)
    amp = jax.random.uniform(k0, (2,), minval=0.03, maxval=0.1)
    ph = jax.random.uniform(k1, (2,), maxval=2 * math.pi)
    om = jnp.array([W0, W1])
    q, qd = amp * jnp.cos(ph), -amp * om * jnp.sin(ph)
    st = learner.begin_trial(st)

    def step(c, kk):
        st, q, qd, alive, ret, n = c
        kn, kw = jax.random.split(kk)
        b = ngnet.basis(TOY_NET, qd)  # the agent sees only the rates
        fell = jnp.abs(q[0]) > PHI_FALL
        r = reward.reward(rp, L * jnp.cos(q[0]), V_WALK, fell)  # eq 29, -1 at the fall
        st_u = learner.update(kp, st, b, r, fell)
        st_a, v = learner.act(kp, st_u, b, jax.random.normal(kn))
        go = alive & ~fell
        st = jax.tree.map(lambda a, u_, o: jnp.where(go, a, jnp.where(alive, u_, o)), st_a, st_u, st)
        u = A_MAX * 2 / math.pi * jnp.arctan(math.pi / 2 * v)  # eq 15
        w = jax.random.normal(kw, (2,)) * NOISE
        h = kp.dt / SUB

        def sub(_, s):
            q, qd = s
            acc = jnp.array(
                [-(W0**2) * q[0] + C_NEG * qd[0] + K_U * u + w[0], -(W1**2) * q[1] - D_PITCH * qd[1] + w[1]]
            )
            qd = qd + h * acc
            return q + h * qd, qd

        q2, qd2 = jax.lax.fori_loop(0, SUB, sub, (q, qd))
        q, qd = jnp.where(go, q2, q), jnp.where(go, qd2, qd)
        ret = ret + jnp.where(alive, r * kp.dt, 0.0)
        return (st, q, qd, go, ret, n + alive), None

    init = (st, q, qd, jnp.asarray(True), jnp.asarray(0.0), jnp.asarray(0))
    (st, *_, ret, n), _ = jax.lax.scan(step, init, jax.random.split(k2, T_STEPS))
    return st, (ret, n)


def _learn(key):
    kp = learner.kimura_params(rate_scale=0.1)
    rp = reward.reward_params()
    return jax.lax.scan(lambda s, k: _trial(kp, rp, s, k), learner.init(TOY_NET), jax.random.split(key, N_TRIALS))


_learn_seeds = jax.jit(jax.vmap(_learn))


@pytest.fixture(scope="module")
def toy():
    keys = jax.random.split(jax.random.key(2008), N_SEEDS)
    return keys, _learn_seeds(keys)


def test_toy_task_learning_raises_reward(toy):
    _, (st, (ret, n)) = toy
    ret, n = np.asarray(ret), np.asarray(n)
    first, last = ret[:, :N_CMP].mean(1), ret[:, -N_CMP:].mean(1)
    # no-fall trial: about 312 * 0.016 * 0.18 = 0.9; early trials fall after 1-3 s
    assert np.all(first < 0.65), first
    assert np.all(last > 0.84), last
    assert np.all(last - first > 0.25), (first, last)
    falls_first = (n[:, :N_CMP] < T_STEPS).sum(1)
    falls_last = (n[:, -N_CMP:] < T_STEPS).sum(1)
    assert np.all(falls_first >= 15) and np.all(falls_last <= 2), (falls_first, falls_last)
    # the learned mean damps the roll (v opposes phi') and is nearly flat along the pitch rate
    mu = lambda x: ngnet.policy_mean(st.w_mu, ngnet.basis(TOY_NET, jnp.asarray(x)))  # (seeds,)  # noqa: E731
    # (some seeds also learn an offset, which shifts the roll's centre without harm)
    roll_span = np.asarray(mu([-1.0, 0.0]) - mu([1.0, 0.0]))  # > 0: v opposes phi'
    pitch_span = np.abs(np.asarray(mu([0.0, 1.0]) - mu([0.0, -1.0])))
    assert np.all(roll_span > 0.5), roll_span
    assert np.all(pitch_span < 0.25 * roll_span), (pitch_span, roll_span)
    assert np.all(np.isfinite(np.asarray(st.w_mu)))


def test_toy_task_identical_seeds_identical_results(toy):
    keys, out = toy
    again = _learn_seeds(keys)
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    ret = np.asarray(out[1][0])
    assert not np.array_equal(ret[0], ret[1])  # different seeds do differ
