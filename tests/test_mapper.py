"""Trajectory mapper and turning controller, eqs 4-12, against an independent float64 NumPy
transcription of the paper's equations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import mapper as mp

_targets = jax.jit(mp.foot_targets)
DQ = [(-0.9, -1.0), (0.0, 0.0), (0.3, 0.5), (0.85, 1.0)]  # (q1-q2, q5-q6) samples


def paper_eqs(p: mp.MapperParams, dq_z, dq_x):
    """Eqs 4-12 exactly as printed, in float64 (finite R only)."""
    R = float(p.R_desired)
    out = []
    for sign, Y0 in ((-1.0, p.Y0_l), (1.0, p.Y0_r)):
        p_z = p.Z0 + sign * p.A_z * dq_z  # (4), (5)
        A_x = (R + Y0) / R * p.A_x  # (8)
        p_x = p.X0 + sign * A_x * dq_x  # (9), (10)
        p_yaw = -(p_x - p.X0) / (R + Y0)  # (11)
        p_y = Y0 - (1 - np.cos(p_yaw)) * (R + Y0)  # (12)
        out.append([p_x, p_y, p_z, p_yaw])
    return np.array(out)


@pytest.mark.parametrize("R", [0.3, 0.5, 1.0, -0.3, -1.0])
@pytest.mark.parametrize("dq", DQ)
def test_matches_paper_equations_at_finite_R(R, dq):
    p = mp.mapper_params(R_desired=R, X0=0.01, Z0=0.26, A_x=0.03)  # larger A_x: yaw ~ 0.1 rad
    got = np.asarray(_targets(p, *dq), np.float64)
    np.testing.assert_allclose(got, paper_eqs(p, *dq), rtol=2e-6, atol=1e-8)


def test_right_turn_shortens_right_step_by_eq8():
    R = 0.3
    p = mp.mapper_params(R_desired=R)
    dq_x = 1.0
    f = np.asarray(_targets(p, 0.0, dq_x))
    step_l, step_r = abs(f[0, 0] - p.X0), abs(f[1, 0] - p.X0)
    assert step_r < p.A_x < step_l  # right leg inner for R > 0
    assert step_r == pytest.approx(p.A_x * (R - 0.04) / R, rel=1e-6)
    assert step_l == pytest.approx(p.A_x * (R + 0.04) / R, rel=1e-6)
    # the foot ahead of the pelvis yaws to the right (negative) in a right turn, and every
    # foot is drawn towards the centre of the turn (-y)
    left_ahead = np.asarray(_targets(p, 0.0, -1.0))
    assert left_ahead[0, 0] > p.X0 and left_ahead[0, 3] < 0
    assert np.all(f[:, 1] < np.array([p.Y0_l, p.Y0_r]))
    # left turn: mirror image
    q = mp.mapper_params(R_desired=-R)
    g = np.asarray(_targets(q, 0.0, dq_x))
    assert abs(g[0, 0] - q.X0) < q.A_x < abs(g[1, 0] - q.X0)


def test_vertical_is_antisymmetric():
    p = mp.mapper_params()
    f = np.asarray(_targets(p, 0.8, 0.0))
    assert f[0, 2] == pytest.approx(p.Z0 - p.A_z * 0.8)  # (4)
    assert f[1, 2] == pytest.approx(p.Z0 + p.A_z * 0.8)  # (5)


@pytest.mark.parametrize("dq", DQ)
def test_straight_walk_is_the_infinite_radius(dq):
    p = mp.mapper_params()  # R_desired = inf
    f = np.asarray(_targets(p, *dq), np.float64)
    assert np.all(np.isfinite(f))
    np.testing.assert_allclose(f[:, 0], [p.X0 - p.A_x * dq[1], p.X0 + p.A_x * dq[1]], rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(f[:, 1], np.float32([p.Y0_l, p.Y0_r]))
    np.testing.assert_array_equal(f[:, 3], 0.0)
    # a huge radius converges to it; the deviation shrinks like 1/R
    errs = []
    for R in (1e2, 1e4, 1e6):
        g = np.asarray(_targets(mp.mapper_params(R_desired=R), *dq), np.float64)
        errs.append(np.abs(g - f).max())
    assert errs[-1] < 1e-7
    if dq[1] != 0.0:
        assert errs[0] > 50 * errs[1]


def test_gradients_finite_at_straight_walk_and_zero_swing():
    def loss(p, dq_z, dq_x):
        return jnp.sum(mp.foot_targets(p, dq_z, dq_x) ** 2)

    grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))
    for R in (float("inf"), 0.5):
        for dq_x in (0.0, 0.7):  # dq_x = 0 puts p_x at X0, p_yaw at 0
            p = mp.mapper_params(R_desired=R)
            g = grad(p, 0.3, dq_x)
            leaves = jax.tree.leaves(g)
            assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves), (R, dq_x, g)
    # at R = inf the curvature gradient is exactly zero; at finite R it is not
    assert float(grad(mp.mapper_params(), 0.3, 0.7)[0].R_desired) == 0.0
    assert float(grad(mp.mapper_params(R_desired=0.5), 0.3, 0.7)[0].R_desired) != 0.0


def test_lateral_correction_drops_eq12_second_term():
    p = mp.mapper_params(R_desired=0.3, lateral_correction=0.0)
    f = np.asarray(_targets(p, 0.0, 1.0))
    np.testing.assert_array_equal(f[:, 1], np.float32([p.Y0_l, p.Y0_r]))
    full = np.asarray(_targets(p._replace(lateral_correction=1.0), 0.0, 1.0))
    assert np.all(full[:, 1] < f[:, 1] - 1e-5)


def test_vmap_over_mapper_params_equals_loop():
    sets = [
        mp.mapper_params(),
        mp.mapper_params(R_desired=0.3),
        mp.mapper_params(R_desired=-0.5, A_x=0.02),
        mp.mapper_params(R_desired=1.0, lateral_correction=0.0, Z0=0.25),
    ]
    stacked = jax.tree.map(lambda *x: jnp.array(x, jnp.float32), *sets)
    dq_z, dq_x = jnp.array([0.1, -0.5, 0.9, 0.3]), jnp.array([0.7, -1.0, 0.2, 0.0])
    batch = jax.jit(jax.vmap(mp.foot_targets))(stacked, dq_z, dq_x)
    assert batch.shape == (4, 2, 4)
    for i, p in enumerate(sets):
        np.testing.assert_allclose(batch[i], _targets(p, dq_z[i], dq_x[i]), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(R_desired=0.04), "Y0_l"),
        (dict(R_desired=-0.03), "Y0_l"),
        (dict(Y0_r=-0.5, R_desired=0.5), "Y0_r"),
        (dict(R_desired=0.0), "R_desired"),
        (dict(R_desired=float("nan")), "NaN"),
        (dict(A_x=-0.01), "A_x"),
        (dict(A_z=float("inf")), "A_z"),
        (dict(Z0=0.0), "Z0"),
        (dict(lateral_correction=1.5), "lateral_correction"),
        (dict(X0=float("nan")), "X0"),
        (dict(A_y=1.0), "A_y"),
    ],
)
def test_invalid_parameters_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        mp.mapper_params(**kw)
