"""Reward of eq 29 with the fall penalty of sec. 3.3 (Endo et al. 2008).

    r = k_H (h_1 - h') + k_S v_x      while walking                       (eq 29)
    r = fall_reward (= -1)            at the step the robot falls over    (sec. 3.3)

h_1 is the pelvis height (m), h' a threshold just under the walking pelvis height (the paper's
0.272 m "is determined by Z0": set it a few mm under the model's nominal pelvis height), v_x the
forward velocity over the ground (m/s). The trial ends at the fall; what the learner does with that
terminal step is `KimuraParams.terminal_value` in cpgjax/learner.py.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cpgjax import checks


class RewardParams(NamedTuple):
    """Parameters of eq 29.

    k_H:         height gain, 1/m (paper 10.0).
    h_prime:     height threshold h', m (paper 0.272).
    k_S:         forward-velocity gain, s/m (paper: 0.0 to 10.0 across Table 1).
    fall_reward: reward at the fall step, dimensionless like r (paper -1).
    """

    k_H: float = 10.0
    h_prime: float = 0.272
    k_S: float = 1.0
    fall_reward: float = -1.0


def reward_params(**kw) -> RewardParams:
    """RewardParams with validated values: k_H > 0, h_prime > 0, k_S >= 0 (finite), fall_reward < 0."""
    p = RewardParams(**kw)
    k_H = float(checks.positive("k_H", p.k_H))
    h_prime = float(checks.positive("h_prime", p.h_prime))
    k_S = float(checks.finite("k_S", p.k_S))
    checks.require(k_S >= 0, f"k_S must be a finite number >= 0, got {p.k_S!r}")
    fall = float(checks.finite("fall_reward", p.fall_reward))
    checks.require(fall < 0, f"fall_reward must be a finite number < 0, got {p.fall_reward!r}")
    return RewardParams(k_H, h_prime, k_S, fall)


def reward(params: RewardParams, h1: jax.Array, v_x: jax.Array, fell: jax.Array) -> jax.Array:
    """Immediate reward r (eq 29), or `fall_reward` where `fell` is true.

    h1: pelvis height, m. v_x: forward velocity, m/s. fell: bool, the robot fell at this step.
    Broadcasts over leading axes; jit/vmap-safe (no Python branching on traced values).
    """
    r = params.k_H * (h1 - params.h_prime) + params.k_S * v_x  # eq 29
    return jnp.where(fell, params.fall_reward, r)
