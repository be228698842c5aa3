"""analysis/heading.py: the heading measurement (units, sign, unwrapping), the mirror symmetry it
relies on, and a planted asymmetry of known sign. Native MuJoCo only (no MJX compile), a few s."""

import math

import numpy as np
import pytest

from analysis import heading as hd
from cpgjax.paths import data_path
from cpgjax.policy import Policy


def _quat_of_yaw(yaw):
    """Quaternions (w, x, y, z) of a pure rotation by yaw (rad) about z, tilted a little about x."""
    tilt = 0.05
    qz = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)
    qx = np.array([math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0])
    w1, x1, y1, z1 = (qz[..., i] for i in range(4))  # qz * qx: yaw of the product is still `yaw`
    w2, x2, y2, z2 = qx
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        -1,
    )


def test_heading_rate_of_a_known_turn():
    """A steady left turn of 30 deg/s (600 deg in 20 s, so the yaw wraps) with a +-2 deg swing per
    0.8 s step reads +600 deg per 20 s; the negated turn reads -600; the cycle mean removes the swing."""
    t = np.arange(0, 25.3, 0.016)
    swing = np.radians(2.0) * np.sin(2 * np.pi * t / 0.8)
    for sign in (1.0, -1.0):
        yaw = sign * np.radians(30.0) * t + swing
        measured = hd.yaw_of(_quat_of_yaw(yaw))
        assert np.allclose(measured, yaw, atol=1e-9)
        assert hd.heading_per_20s(t, measured) == pytest.approx(sign * 600.0, abs=0.5)
        assert hd.heading_at(t, measured, 10.0) == pytest.approx(sign * 30.0 * 9.6, abs=0.3)


def test_mirror_start_mirrors_the_walk():
    """The controller, model and solver are mirror symmetric: the walk from the mirrored CPG start
    (the other leg first) is the mirror image of the baseline's to rounding over the first 4 s."""
    a = hd.Walker(hd.SETUPS["baseline"])
    b = hd.Walker(hd.SETUPS["other-leg-first"])
    ra, rb = a.walk(a.start(3, 0.05), duration=4.0), b.walk(b.start(3, 0.05), duration=4.0)
    assert not ra.fell and not rb.fell
    assert np.abs(np.degrees(ra.yaw)).max() > 1.0  # the start turns the robot by degrees ...
    assert np.abs(np.degrees(ra.yaw + rb.yaw)).max() < 1e-6  # ... and the mirror start the other way
    assert np.abs(ra.pos[:, 1] + rb.pos[:, 1]).max() < 1e-9
    assert np.abs(ra.pos[:, 0] - rb.pos[:, 0]).max() < 1e-9


def test_planted_right_turn_reads_right_from_either_start():
    """R_desired = +2 m (the turning controller's right turn) turns right whichever leg starts,
    at roughly v / R (0.1 m/s / 2 m = 57 deg per 20 s)."""
    for name in ("planted R=+2m",):
        setup = hd.SETUPS[name]
        row = hd.summarise(
            [hd.Walker(s).walk(hd.Walker(s).start(0, 0.05)) for s in (setup, setup._replace(mirror_start=True))], name
        )
        assert row.fell == 0
        assert -90.0 < row.rate.hi < -25.0 and row.rate.lo > -90.0


def test_symmetry_report_pieces_are_symmetric():
    rows = hd.symmetry_report(trials=20)
    assert len(rows) == 8
    for name, err, _ in rows:
        assert err < 1e-9, name


def test_policy_parts_and_the_mirror_policy():
    """w_mu = odd + even with mu_odd(-r, p) = -mu_odd(r, p), mu_even(-r, p) = mu_even(r, p); the mirror
    policy from the mirrored start walks the mirror image of the learned policy's walk (6 s: 2 s of it
    on the policy)."""
    p = Policy.load(data_path("sweeps", "policies", "tables_gpu_kS10_lane448.npz"))
    odd, even = hd.policy_parts(p)
    assert np.allclose(odd + even, p.w_mu)
    for x in ((0.3, -0.2), (-1.1, 0.7), (0.05, 1.5)):
        b, bm = p.basis(x), p.basis((-x[0], x[1]))
        assert odd @ b == pytest.approx(-(odd @ bm), abs=1e-12)
        assert even @ b == pytest.approx(even @ bm, abs=1e-12)
    assert np.linalg.norm(even) > 0.1 * np.linalg.norm(p.w_mu)  # this learned policy is not symmetric
    a = hd.Walker(hd.POLICY_SETUPS["learned"], p, learned=True)
    m = hd.Walker(hd.POLICY_SETUPS["learned, mirror policy"]._replace(mirror_start=True), p, learned=True)
    ra, rm = a.walk(a.start(1, 0.05), duration=6.0), m.walk(m.start(1, 0.05), duration=6.0)
    assert np.abs(np.degrees(ra.yaw + rm.yaw)).max() < 1e-5
