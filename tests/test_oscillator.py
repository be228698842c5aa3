"""Matsuoka CPG (eqs 1-3, 13): frequency formula, amplitude ~ c, Fig. 4 entrainment, quad phase,
vmap, validation. Explicit Euler at dt = 1 ms (docs/design-notes.md, 'Matsuoka
oscillator': within 0.1 % of 0.1 ms)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import oscillator as osc

DT = 1e-3
T_RUN = 20.0  # s, every rollout has this length so one compiled scan serves all
N_STEPS = int(round(T_RUN / DT))
TRANSIENT = 8.0  # s discarded before measuring free-running quantities

_rollout = jax.jit(osc.rollout)


def run(params, a_seq=None):
    """q (N_STEPS, 6) as float64 numpy; q[i] is the output at time (i + 1) * DT."""
    if a_seq is None:
        a_seq = jnp.zeros((N_STEPS, 6), jnp.float32)
    _, q = _rollout(params, osc.init_state(), a_seq, DT)
    return np.asarray(q, np.float64)


def times():
    return (np.arange(N_STEPS) + 1) * DT


def crossings(x, upward=True):
    """Linearly interpolated times of the upward (or downward) zero crossings of x (sampled as q)."""
    s = x if upward else -x
    i = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    return (i + 1 + s[i] / (s[i] - s[i + 1])) * DT


def after(t, t0):
    return t[t > t0]


@pytest.fixture(scope="module")
def free_runs():
    return {name: run(osc.matsuoka_params(name)) for name in osc.PARAM_SETS}


@pytest.mark.parametrize("name", sorted(osc.PARAM_SETS))
def test_free_period_matches_matsuoka_formula(free_runs, name):
    q = free_runs[name]
    up = after(crossings(q[:, 0] - q[:, 1]), TRANSIENT)
    assert len(up) >= 5
    period = np.diff(up).mean()
    expected = 2 * np.pi / float(osc.natural_frequency(osc.matsuoka_params(name)))
    assert period == pytest.approx(expected, rel=0.01)
    # the cycle is steady: every measured period equals the mean
    assert np.ptp(np.diff(up)) < 1e-3 * period


def test_formula_numbers():
    # docs/design-notes.md, 'Matsuoka oscillator': 0.615 s free-running for the walking set, 0.765 Hz
    # for Fig. 4's
    assert 2 * np.pi / float(osc.natural_frequency(osc.matsuoka_params("walking"))) == pytest.approx(0.6145, abs=5e-4)
    assert float(osc.natural_frequency(osc.matsuoka_params("fig4"))) / (2 * np.pi) == pytest.approx(0.7652, abs=5e-4)


def amplitude(q):
    y = (q[:, 0] - q[:, 1])[times() > TRANSIENT]
    return 0.5 * (y.max() - y.min())


def test_amplitude_proportional_to_c(free_runs):
    base = osc.matsuoka_params("walking")
    amp = amplitude(free_runs["walking"])
    assert amp == pytest.approx(0.855, abs=0.005)  # docs/design-notes.md, 'Matsuoka oscillator': 0.85
    for c in (1.0, 4.0):
        scaled = amplitude(run(osc.matsuoka_params("walking", c=c)))
        assert scaled / amp == pytest.approx(c / base.c, rel=1e-3)


@pytest.fixture(scope="module")
def fig4_entrained():
    """Fig. 4: a1 = -a2 = 0.4 sin(2 pi 0.4 (t - 4.1)) fed from 4.1 s for 10 s."""
    t_in = np.arange(N_STEPS) * DT  # a[i] acts over [i DT, (i + 1) DT)
    on = (t_in >= 4.1) & (t_in < 14.1)
    a1 = np.where(on, 0.4 * np.sin(2 * np.pi * 0.4 * (t_in - 4.1)), 0.0)
    a = osc.feedback_vector(jnp.asarray(a1, jnp.float32), 0.0)
    return run(osc.matsuoka_params("fig4"), a)


def test_fig4_entrainment_locks_frequency_and_phase(fig4_entrained):
    y = fig4_entrained[:, 0] - fig4_entrained[:, 1]

    def window(t):  # the last 2.4 input cycles
        return t[(t > 8.1) & (t < 14.1)]

    up, down = window(crossings(y)), window(crossings(y, upward=False))
    assert len(up) >= 2 and len(down) >= 2
    for t_cross in (up, down):
        assert 1.0 / np.diff(t_cross).mean() == pytest.approx(0.4, rel=0.01)
    # free-running it runs at 0.765 Hz: the forcing moved it
    free_freq = float(osc.natural_frequency(osc.matsuoka_params("fig4"))) / (2 * np.pi)
    assert abs(free_freq - 0.4) > 0.3
    # the input's phase at the output's upward (and, separately, downward) crossings is constant;
    # the forced waveform is not half-wave symmetric, so the two groups are not compared
    for t_cross in (up, down):
        phase = 2 * np.pi * 0.4 * (t_cross - 4.1)
        rel = np.angle(np.exp(1j * (phase - phase[0])))
        assert np.ptp(rel) < 0.05


def test_fig4_free_run_does_not_lock(free_runs):
    # the same phase measure on the unforced oscillator drifts: the test above can fail
    up = crossings(free_runs["fig4"][:, 0] - free_runs["fig4"][:, 1])
    up = up[(up > 8.1) & (up < 14.1)]
    rel = np.angle(np.exp(1j * 2 * np.pi * 0.4 * (up - up[0])))
    assert np.ptp(rel) > 1.0


@pytest.mark.parametrize("name", sorted(osc.PARAM_SETS))
def test_quad_q56_lags_q34_by_quarter_period(free_runs, name):
    """Sign convention: lag = delay from an upward zero crossing of q3-q4 to the next one of
    q5-q6, in radians of the quad's own period; positive = (q5-q6) lags (q3-q4)."""
    q = free_runs[name]
    up34 = after(crossings(q[:, 2] - q[:, 3]), TRANSIENT)
    up56 = after(crossings(q[:, 4] - q[:, 5]), TRANSIENT)
    period = np.diff(up34).mean()
    assert np.diff(up56).mean() == pytest.approx(period, rel=1e-3)
    lags = np.array([up56[up56 > t][0] - t for t in up34[:-1]]) * 2 * np.pi / period
    assert np.mean(lags) == pytest.approx(np.pi / 2, abs=0.02 * np.pi)  # docs/design-notes.md: 0.501 pi
    assert np.ptp(lags) < 0.01


def test_quad_period_differs_from_pair(free_runs):
    # docs/design-notes.md, 'Matsuoka oscillator': quad 0.514 s vs pair 0.615 s (walking set)
    q = free_runs["walking"]
    up34 = after(crossings(q[:, 2] - q[:, 3]), TRANSIENT)
    assert np.diff(up34).mean() == pytest.approx(0.514, abs=0.002)


def test_weight_matrix_convention():
    W = np.asarray(osc.weight_matrix(osc.matsuoka_params("walking")))
    expected = np.zeros((6, 6))
    for j, k, w in [
        (1, 2, 2.0),
        (2, 1, 2.0),
        (3, 4, 2.0),
        (4, 3, 2.0),
        (5, 6, 2.0),
        (6, 5, 2.0),
        (3, 5, 0.5),
        (6, 3, 0.5),
        (4, 6, 0.5),
        (5, 4, 0.5),
    ]:
        expected[j - 1, k - 1] = w  # w_jk: from unit k to unit j
    np.testing.assert_array_equal(W, expected)


def test_feedback_vector_symmetry():
    np.testing.assert_allclose(osc.feedback_vector(0.3, -0.7), [0.3, -0.3, 0.3, -0.3, -0.7, 0.7])
    batched = jax.vmap(osc.feedback_vector)(jnp.array([1.0, 2.0]), jnp.array([3.0, 4.0]))
    np.testing.assert_allclose(batched, [[1, -1, 1, -1, 3, -3], [2, -2, 2, -2, 4, -4]])


def test_vmap_over_parameter_sets_equals_loop():
    sets = [
        osc.matsuoka_params("walking"),
        osc.matsuoka_params("fig4"),
        osc.matsuoka_params("walking", c=1.5, tau_cpg=0.09),
    ]
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.float32(v) for v in x]), *sets)
    n = 2000
    t = jnp.arange(n) * DT
    a = osc.feedback_vector(0.3 * jnp.sin(2 * jnp.pi * 1.25 * t), 0.2 * jnp.cos(2 * jnp.pi * 1.25 * t))
    roll = jax.jit(jax.vmap(osc.rollout, in_axes=(0, None, None, None)))
    _, q_batch = roll(stacked, osc.init_state(), a, DT)
    one = jax.jit(osc.rollout)
    for i, p in enumerate(sets):
        _, q = one(p, osc.init_state(), a, DT)
        np.testing.assert_allclose(q_batch[i], q, rtol=1e-5, atol=1e-5)
    freqs = jax.vmap(osc.natural_frequency)(stacked)
    np.testing.assert_allclose(freqs, [float(osc.natural_frequency(p)) for p in sets], rtol=1e-6)


def test_stacked_constructor_validates_arrays():
    p = osc.matsuoka_params("walking", c=np.array([1.0, 2.0]))
    assert p.c.shape == (2,)
    with pytest.raises(ValueError, match="c"):
        osc.matsuoka_params("walking", c=np.array([1.0, -2.0]))


@pytest.mark.parametrize(
    "overrides, match",
    [
        (dict(tau_cpg=0.0), "tau_cpg"),
        (dict(tau_cpg=-0.1), "tau_cpg"),
        (dict(tau_prime_cpg=float("inf")), "tau_prime_cpg"),
        (dict(c=float("nan")), "NaN"),
        (dict(c=0.0), "c"),
        (dict(gamma=-1.0), "gamma"),
        (dict(w_pair=3.6), "oscillation condition"),  # w >= 1 + gamma
        (dict(w_pair=1.5), "oscillation condition"),  # w <= 1 + tau/tau'
        (dict(tau_cpg=0.2), "oscillation condition"),  # 1 + 0.2/0.132 > 2
        (dict(w_ring=-0.5), "w_ring"),
        (dict(bogus=1.0), "bogus"),
    ],
)
def test_invalid_parameters_raise(overrides, match):
    with pytest.raises(ValueError, match=match):
        osc.matsuoka_params("walking", **overrides)


def test_unknown_set_lists_names():
    with pytest.raises(ValueError, match="fig4.*walking"):
        osc.matsuoka_params("running")


@pytest.mark.parametrize("dt", [2e-3, 4e-3])
def test_physics_step_keeps_period_and_amplitude(free_runs, dt):
    """At the physics step (2-4 ms) Euler stays within 1 % (period) and 3 % (amplitude) of 1 ms."""
    n = int(round(T_RUN / dt))
    _, q = _rollout(osc.matsuoka_params("walking"), osc.init_state(), jnp.zeros((n, 6), jnp.float32), dt)
    y = np.asarray(q[:, 0] - q[:, 1], np.float64)
    i = np.nonzero((y[:-1] < 0) & (y[1:] >= 0))[0]
    up = (i + 1 + y[i] / (y[i] - y[i + 1])) * dt
    period = np.diff(up[up > TRANSIENT]).mean()
    expected = 2 * np.pi / float(osc.natural_frequency(osc.matsuoka_params("walking")))
    assert period == pytest.approx(expected, rel=0.01)
    amp = 0.5 * np.ptp(y[(np.arange(n) + 1) * dt > TRANSIENT])
    assert amp == pytest.approx(amplitude(free_runs["walking"]), rel=0.03)
