"""Trajectory mapper with the turning controller, eqs 4-12: CPG outputs -> foot poses.

Input: dq_z = q1 - q2 (the pair, eqs 4-5) and dq_x = q5 - q6 (the quad element, eqs 6-10).
Output: (2, 4) array, rows [left, right], columns (p_x, p_y, p_z, p_yaw) of the sole reference
point in the pelvis frame (README conventions: x forward, y left, p_z = leg length positive down,
yaw about +z, m and rad).

Turning (sec. 2.3): R_desired > 0 is a right turn (centre of the turn at y = -R_desired), so the
right leg (Y0_r < 0) is the inner one. The straight walk is the limit R_desired -> inf and is not a
special case: everything is written with the curvature kappa = 1 / R_desired (1/inf = 0 in float)
and 1 / (R_desired + Y0) = kappa / (1 + kappa Y0), and eq 12's second term
(1 - cos p_yaw)(R + Y0) is rewritten exactly as

    2 sin^2(p_yaw / 2) (R + Y0) = (p_x - X0)^2 / (2 (R + Y0)) * sinc^2(p_yaw / 2)

(using R + Y0 = -(p_x - X0) / p_yaw from eq 11 and sin(y/2) = (y/2) sinc(y/2)), which is finite,
exact, and has finite gradients at kappa = 0 and at p_x = X0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import checks


class MapperParams(NamedTuple):
    """Mapper and turning-controller parameters (m; floats or arrays with a leading lane axis)."""

    X0: float = 0.0  # eqs 6-7, fore-aft foot offset; placeholder, set by the robot model
    Z0: float = 0.275  # eqs 4-5, standing leg length; placeholder, set by the robot model
    A_x: float = 0.015  # eqs 6-8, nominal step amplitude (sec. 4.5: 0.015 m)
    A_z: float = 0.005  # eqs 4-5, stepping amplitude
    Y0_l: float = 0.04  # eqs 8, 11, 12, lateral offset of the left foot (sec. 4.5)
    Y0_r: float = -0.04  # lateral offset of the right foot (sec. 4.5)
    R_desired: float = float("inf")  # sec. 2.3, turn radius; > 0 right turn, inf straight
    # 1 = eq 12 in full; 0 = the sec. 4.5 abbreviation that drops eq 12's second term
    # ("as p_yaw is small"); values between interpolate.
    lateral_correction: float = 1.0


def mapper_params(**kw) -> MapperParams:
    """MapperParams with defaults replaced by `kw`, validated on concrete values.

    A_x, A_z finite >= 0; Z0 finite > 0; X0, Y0_l, Y0_r finite; R_desired nonzero (+-inf allowed);
    |Y0_l|, |Y0_r| < |R_desired| (eq 8); lateral_correction in [0, 1]; no NaN. ValueError otherwise.
    """
    fields = checks.with_defaults(MapperParams, kw)
    arr = {k: checks.as_array(k, v) for k, v in fields.items()}
    for name in ("X0", "Y0_l", "Y0_r", "A_x", "A_z"):
        checks.finite(name, fields[name])
    for name in ("A_x", "A_z"):
        checks.require(arr[name] >= 0, f"{name} must be a finite number >= 0, got {fields[name]!r}")
    checks.positive("Z0", fields["Z0"])
    R = arr["R_desired"]
    checks.require(R != 0, f"R_desired must be nonzero (+-inf for a straight walk), got {fields['R_desired']!r}")
    for name in ("Y0_l", "Y0_r"):
        checks.require(
            np.abs(arr[name]) < np.abs(R),
            f"|{name}| must be < |R_desired| (eq 8), got {name}={fields[name]!r}, R_desired={fields['R_desired']!r}",
        )
    checks.in_range("lateral_correction", fields["lateral_correction"], 0.0, 1.0)
    return MapperParams(**{k: checks.param_value(v) for k, v in arr.items()})


def foot_targets(params: MapperParams, dq_z, dq_x) -> jax.Array:
    """(2, 4) foot poses [left, right] x (p_x, p_y, p_z, p_yaw) from dq_z = q1-q2, dq_x = q5-q6."""
    side = jnp.array([-1.0, 1.0])  # eqs 4-5, 9-10: left takes -, right takes +
    Y0 = jnp.stack([jnp.asarray(params.Y0_l, jnp.float32), jnp.asarray(params.Y0_r, jnp.float32)])
    kappa = 1.0 / jnp.asarray(params.R_desired, jnp.float32)  # curvature, 0 for a straight walk
    one_plus = 1.0 + kappa * Y0  # (R + Y0) / R, > 0 since |Y0| < |R|
    rho = kappa / one_plus  # 1 / (R + Y0)
    p_z = params.Z0 + side * params.A_z * dq_z  # eqs 4-5
    A_x_lr = one_plus * params.A_x  # eq 8
    d = side * A_x_lr * dq_x  # p_x - X0, eqs 9-10
    p_x = params.X0 + d
    p_yaw = -d * rho  # eq 11
    # eq 12: (1 - cos p_yaw)(R + Y0) = d^2 rho / 2 * sinc^2(p_yaw / 2); jnp.sinc(x) = sin(pi x)/(pi x)
    shift = 0.5 * d * d * rho * jnp.sinc(p_yaw / (2.0 * jnp.pi)) ** 2
    p_y = Y0 - params.lateral_correction * shift
    return jnp.stack([p_x, p_y, p_z, p_yaw], axis=-1)
