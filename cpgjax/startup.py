"""The hand-designed feedback that starts every learning trial (paper sec. 4.2: "a hand-designed
feedback controller to initiate walking gait for several steps"; its form is not given).

Choice (docs/design-notes.md, 'Start-up controller'; measured on this model in reports/robot.md): a5
proportional to the filtered pelvis roll rate, saturated like the learned feedback (eq 15),

    a5 = a5_max g(k5 * roll_rate / a5_max),   g(v) = (2/pi) arctan(pi/2 v),

so a5 ~= k5 * roll_rate for small rates and |a5| < a5_max. It puts (q5 - q6) about pi/2 ahead of
the stepping rhythm, which walks forward; k5 < 0 walks backward, a5 = 0 steps back and forth
(reports/robot.md). The learned policies end up with the same shape (paper Fig. 10;
docs/design-notes.md, 'The learner': mu about 2 x roll rate).
"""

from __future__ import annotations

from typing import NamedTuple

import jax

from cpgjax import checks
from cpgjax.feedback import FeedbackParams, saturate


class StartupParams(NamedTuple):
    """k5: small-signal gain from the roll rate (rad/s) to a5 (dimensionless), s/rad.
    1.0 walks this model forward at a steady pace (reports/robot.md); on the prototype of
    docs/design-notes.md ('Start-up controller') k5 = 1 walked at 0.098 m/s and larger k5 faster."""

    k5: float = 1.0


def startup_params(**kw) -> StartupParams:
    """StartupParams with defaults replaced by `kw`; k5 finite in [-10, 10] (ValueError)."""
    fields = checks.with_defaults(StartupParams, kw)
    arr = checks.in_range("k5", fields["k5"], -10.0, 10.0)
    return StartupParams(k5=checks.param_value(arr))


def startup_a5(params: StartupParams, feedback_params: FeedbackParams, obs: jax.Array) -> jax.Array:
    """a5 of the start-up controller from obs = (roll rate, pitch rate) in rad/s (the learner's x)."""
    a_max = feedback_params.a5_max
    return saturate(params.k5 * obs[..., 0] / a_max, a_max)  # eq 15's saturation, slope k5 at 0


def switched_a5(
    on_policy: jax.Array, v: jax.Array, params: StartupParams, feedback_params: FeedbackParams, obs: jax.Array
) -> jax.Array:
    """a5 of a step (eq 15): the policy's action v saturated at a5_max where on_policy (after the
    switch), else the start-up controller's `startup_a5` on obs (rad/s). on_policy: bool, v: the
    learner's sample (eq 17) or mean."""
    return jax.numpy.where(on_policy, saturate(v, feedback_params.a5_max), startup_a5(params, feedback_params, obs))
