"""Reward eq 29 and the fall penalty of sec. 3.3."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import reward

reward_j = jax.jit(reward.reward)


def test_eq29_numbers():
    p = reward.reward_params()  # k_H = 10, h' = 0.272, k_S = 1, fall -1
    assert p == reward.RewardParams(10.0, 0.272, 1.0, -1.0)
    h1 = jnp.array([0.280, 0.272, 0.262, 0.280])
    v_x = jnp.array([0.10, 0.20, 0.00, -0.05])
    r = reward_j(p, h1, v_x, jnp.zeros(4, bool))
    np.testing.assert_allclose(np.asarray(r), [0.18, 0.20, -0.10, 0.03], rtol=1e-5, atol=1e-6)
    p3 = reward.reward_params(k_S=3.0, h_prime=0.275)
    np.testing.assert_allclose(float(reward_j(p3, 0.28, 0.1, False)), 0.05 + 0.3, rtol=1e-5)


def test_fall_penalty():
    p = reward.reward_params(k_S=10.0)
    fell = jnp.array([False, True, True])
    r = reward_j(p, jnp.array([0.28, 0.28, 0.10]), jnp.array([0.5, 0.5, 0.0]), fell)
    np.testing.assert_allclose(np.asarray(r), [5.08, -1.0, -1.0], rtol=1e-5)
    np.testing.assert_allclose(float(reward_j(reward.reward_params(fall_reward=-2.5), 0.3, 0.1, True)), -2.5)


def test_the_papers_fall_rule_is_r_at_or_below_the_fall_reward():
    """Sec. 4.2: "Each trial is terminated if the immediate reward is -1 and below", where asked."""
    r = jnp.array([-1.5, -1.0, -0.999, 0.3])
    on, off = reward.reward_params(fall_on_reward=1.0), reward.reward_params()
    fall = jax.jit(reward.reward_fall)
    np.testing.assert_array_equal(np.asarray(fall(on, r)), [True, True, False, False])
    np.testing.assert_array_equal(np.asarray(fall(off, r)), [False] * 4)
    np.testing.assert_array_equal(
        np.asarray(fall(reward.reward_params(fall_on_reward=1.0, fall_reward=-0.5), r)), [True, True, True, False]
    )
    # per lane: a stacked pair of lanes, one with the rule and one without
    both = jax.tree.map(lambda *a: jnp.asarray(a), on, off)
    out = jax.vmap(reward.reward_fall)(both, jnp.array([-2.0, -2.0]))
    np.testing.assert_array_equal(np.asarray(out), [True, False])


def test_vmap_over_reward_params():
    ps = jax.tree.map(lambda *a: jnp.asarray(a), *[reward.reward_params(k_S=k) for k in (0.0, 1.0, 10.0)])
    r = jax.jit(jax.vmap(reward.reward, in_axes=(0, None, None, None)))(ps, 0.28, 0.1, False)
    np.testing.assert_allclose(np.asarray(r), [0.08, 0.18, 1.08], rtol=1e-5)


@pytest.mark.parametrize(
    "kw",
    [
        dict(k_H=0.0),
        dict(k_H=float("nan")),
        dict(h_prime=-0.1),
        dict(k_S=-1.0),
        dict(k_S=float("inf")),
        dict(fall_reward=0.0),
        dict(fall_reward=float("nan")),
        dict(fall_on_reward=0.5),
        dict(fall_on_reward=float("nan")),
    ],
)
def test_invalid_params_raise(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        reward.reward_params(**kw)


def test_v_x_source_selects_stance_velocity():
    """v_x_source = 0: eq 29 with the pelvis ground velocity (sec. 3.3); 1: the stance leg's velocity
    relative to the pelvis (sec. 4.5, turning). Lanes with either choice stack and vmap."""
    h1, v_pelvis, v_stance = jnp.float32(0.28), jnp.float32(0.10), jnp.float32(0.25)
    straight = reward.reward_params(k_S=2.0)
    turning = reward.reward_params(k_S=2.0, v_x_source=1.0)
    assert straight.v_x_source == 0.0 and turning.v_x_source == 1.0
    np.testing.assert_allclose(float(reward_j(straight, h1, v_pelvis, False, v_stance)), 0.08 + 0.20, rtol=1e-5)
    np.testing.assert_allclose(float(reward_j(turning, h1, v_pelvis, False, v_stance)), 0.08 + 0.50, rtol=1e-5)
    # omitted stance velocity: the pelvis velocity (existing 4-argument calls unchanged)
    np.testing.assert_allclose(float(reward_j(turning, h1, v_pelvis, False)), 0.08 + 0.20, rtol=1e-5)
    np.testing.assert_allclose(float(reward_j(turning, h1, v_pelvis, True, v_stance)), -1.0)
    ps = jax.tree.map(lambda *a: jnp.asarray(a), straight, turning)
    r = jax.jit(jax.vmap(reward.reward, in_axes=(0, None, None, None, None)))(ps, h1, v_pelvis, False, v_stance)
    np.testing.assert_allclose(np.asarray(r), [0.28, 0.58], rtol=1e-5)


@pytest.mark.parametrize("bad", [0.5, -1.0, 2.0, float("nan")])
def test_invalid_v_x_source_raises(bad):
    with pytest.raises(ValueError, match="v_x_source"):
        reward.reward_params(v_x_source=bad)
