"""Reward of eq 29 with the fall penalty of sec. 3.3 (Endo et al. 2008).

    r = k_H (h_1 - h') + k_S v_x      while walking                       (eq 29)
    r = fall_reward (= -1)            at the step the robot falls over    (sec. 3.3)

A fall is the robot's rule (`cpgjax.robot.RobotParams` fall_height, fall_tilt: the pelvis low or
tilted). Sec. 4.2 ends a trial "if the immediate reward is -1 and below"; `RewardParams.fall_on_reward`
= 1 adds that rule (`reward_fall`): a step whose eq 29 reward is at or below fall_reward is a fall.

h_1 is the pelvis height (m), h' a threshold just under the walking pelvis height (the paper's
0.272 m "is determined by Z0": set it a few mm under the model's nominal pelvis height), v_x the
forward velocity (m/s): for straight walking the pelvis velocity over the ground (sec. 3.3); for
the turning walk, sec. 4.5: "we used the relative velocity of the stance leg with respect to the
pelvis in the X direction" (`cpgjax.robot.EnvState.v_x_stance`). `RewardParams.v_x_source`
selects which one eq 29 uses; `reward` takes both. The trial ends at the fall; what the learner does with that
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
    v_x_source:  which velocity is eq 29's v_x: 0 = the pelvis velocity over the ground
                 (`EnvState.v_x`, straight walking, sec. 3.3), 1 = the stance leg's velocity
                 relative to the pelvis along the pelvis X axis (`EnvState.v_x_stance`, the
                 turning walk, sec. 4.5: on a circle the pelvis' ground velocity along the world
                 x axis turns away from "forward", the stance foot's motion under the pelvis does
                 not). A float so that lanes with either choice stack into one batch.
    fall_on_reward: 1 = a step whose eq 29 reward is <= fall_reward is a fall as well (sec. 4.2's
                 end of a trial), 0 = the robot's height/tilt rule alone (default: at k_S > 0 the
                 paper's rule also ends a trial on a backward sway, v_x <= -1/k_S m/s with the pelvis at
                 h'; reports/fidelity_ablation.md measures both). A float, as v_x_source. It acts in
                 learning and in a sweep's evaluation trials; deployment (cpgjax.numpy_controller
                 run_policy, `cpgjax evaluate`) judges falls by the robot's rule.
    """

    k_H: float = 10.0
    h_prime: float = 0.272
    k_S: float = 1.0
    fall_reward: float = -1.0
    v_x_source: float = 0.0
    fall_on_reward: float = 0.0


def reward_params(**kw) -> RewardParams:
    """RewardParams with validated values: k_H > 0, h_prime > 0, k_S >= 0 (finite), fall_reward < 0,
    v_x_source 0 or 1, fall_on_reward 0 or 1."""
    p = RewardParams(**kw)
    k_H = float(checks.positive("k_H", p.k_H))
    h_prime = float(checks.positive("h_prime", p.h_prime))
    k_S = float(checks.finite("k_S", p.k_S))
    checks.require(k_S >= 0, f"k_S must be a finite number >= 0, got {p.k_S!r}")
    fall = float(checks.finite("fall_reward", p.fall_reward))
    checks.require(fall < 0, f"fall_reward must be a finite number < 0, got {p.fall_reward!r}")
    src = float(checks.finite("v_x_source", p.v_x_source))
    checks.require(
        src in (0.0, 1.0),
        f"v_x_source must be 0 (pelvis ground velocity) or 1 (stance leg"
        f" relative to the pelvis, sec. 4.5), got {p.v_x_source!r}",
    )
    rule = float(checks.finite("fall_on_reward", p.fall_on_reward))
    checks.require(
        rule in (0.0, 1.0),
        f"fall_on_reward must be 0 (the robot's fall rule) or 1 (also r <= fall_reward, sec. 4.2),"
        f" got {p.fall_on_reward!r}",
    )
    return RewardParams(k_H, h_prime, k_S, fall, src, rule)


def reward_velocity(params: RewardParams, v_x: jax.Array, v_x_stance: jax.Array) -> jax.Array:
    """Eq 29's v_x, m/s: the pelvis velocity over the ground (v_x_source 0, sec. 3.3) or the stance
    leg's velocity relative to the pelvis (v_x_source 1, the turning walk of sec. 4.5)."""
    return jnp.where(jnp.asarray(params.v_x_source) > 0.5, v_x_stance, v_x)


def reward(
    params: RewardParams, h1: jax.Array, v_x: jax.Array, fell: jax.Array, v_x_stance: jax.Array | None = None
) -> jax.Array:
    """Immediate reward r (eq 29), or `fall_reward` where `fell` is true.

    h1: pelvis height, m. v_x: pelvis forward velocity over the ground, m/s (`EnvState.v_x`).
    fell: bool, the robot fell at this step. v_x_stance: the stance leg's velocity relative to the
    pelvis along pelvis X, m/s (`EnvState.v_x_stance`); used where `params.v_x_source` is 1.
    Callers that may run turning lanes must pass it; when it is omitted, v_x is used for both
    (so a lane with v_x_source = 1 would silently get the pelvis velocity).
    Broadcasts over leading axes; jit/vmap-safe (no Python branching on traced values).
    """
    v = reward_velocity(params, v_x, v_x if v_x_stance is None else v_x_stance)
    r = params.k_H * (h1 - params.h_prime) + params.k_S * v  # eq 29
    return jnp.where(fell, params.fall_reward, r)


def reward_fall(params: RewardParams, r: jax.Array) -> jax.Array:
    """Sec. 4.2: "Each trial is terminated if the immediate reward is -1 and below": r <= fall_reward,
    where `params.fall_on_reward` is 1 (False elsewhere). r: eq 29's reward of the step, as
    `reward` gives it with fell = False. Broadcasts; jit/vmap-safe."""
    return (jnp.asarray(params.fall_on_reward) > 0.5) & (r <= params.fall_reward)
