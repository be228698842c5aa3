"""Sensory feedback into the CPG, eqs 14-15 (sec. 2.4).

- a1: the hand-designed reflexes for the stepping pair, eq 14: extensor response (load difference)
  plus vestibulospinal reflex (roll). With the README sign conventions, more load on the right foot
  or a lean to the right (theta_roll > 0) gives a1 > 0, which raises q1 - q2 and so lengthens the
  right leg (eq 5): the loaded / lower side pushes, a negative feedback on the centre of pressure
  and on the roll.
- a5: the learned feedback for the propulsive quad element, eq 15: a5 = a5_max g(v5) with
  g(v) = (2/pi) arctan(pi/2 v), a saturation with g(0) = 0, g'(0) = 1 and |g| < 1.

The symmetric distribution of a1 and a5 over the six units (eq 13, a3 = a1) is
`cpgjax.oscillator.feedback_vector`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cpgjax import checks


class FeedbackParams(NamedTuple):
    """Feedback gains (floats, or arrays with a leading lane axis when stacked)."""

    h_ER: float = 0.4  # eq 14, extensor-response gain (sec. 2.4, tuned on the hardware)
    h_VSR: float = 1.8  # eq 14, vestibulospinal-reflex gain (1/rad; sec. 2.4)
    # eq 15, bound on the learned a5. The paper gives no value; 2.0 is the bound with which the
    # prototype learned to walk (and about the oscillator's own drive, c = 2.08): docs/design-notes.md,
    # 'Reflexes and the learned feedback'.
    a5_max: float = 2.0


def feedback_params(**kw) -> FeedbackParams:
    """FeedbackParams with defaults replaced by `kw`: h_ER, h_VSR finite; a5_max finite > 0."""
    fields = checks.with_defaults(FeedbackParams, kw)
    checks.finite("h_ER", fields["h_ER"])
    checks.finite("h_VSR", fields["h_VSR"])
    checks.positive("a5_max", fields["a5_max"])
    return FeedbackParams(**{k: checks.param_value(checks.as_array(k, v)) for k, v in fields.items()})


def a1_reflex(params: FeedbackParams, f_z_r, f_z_l, mg, theta_roll) -> jax.Array:
    """Eq 14: a1 = h_ER (f_z_r - f_z_l) / mg + h_VSR theta_roll.

    f_z_r, f_z_l: vertical ground reaction on the right / left foot (N); mg: total weight (N);
    theta_roll: pelvis roll (rad), positive leaning right (README conventions).
    """
    return params.h_ER * (f_z_r - f_z_l) / mg + params.h_VSR * theta_roll


def saturate(v, a_max) -> jax.Array:
    """Eq 15: a = a_max g(v), g(v) = (2/pi) arctan(pi/2 v); |a| < a_max, da/dv = a_max at v = 0."""
    return a_max * (2.0 / jnp.pi) * jnp.arctan(0.5 * jnp.pi * v)
