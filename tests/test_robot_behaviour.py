"""benchmarks/robot_behaviour.py limits (a short run): the rows it reports (stepping, walking, and the
learner's trials on Table 1's 27 lanes) summarise the trace, and
the trace's joint-range margins are the leg joints' distances to their ranges (against the reset
pose, from which the robot barely moves in one 16 ms learning step). One limits run serves both
tests: its rollout's trace is kept as rollout returns it."""

import jax
import numpy as np
import pytest

from cpgjax import robot
from conftest import load_benchmark

rb = load_benchmark("robot_behaviour")
N = round(0.5 / robot.LEARN_DT)  # learning steps of the 0.5 s run


@pytest.fixture(scope="module")
def limits():
    """(MjModel, mjx.Model, rows, columns, the trace of exp_limits' rollout) of a 0.5 s, 1-seed
    limits run."""
    m, mx = robot.load_model()
    traces, rollout = [], rb.rollout

    def kept(*args, **kw):
        out = rollout(*args, **kw)
        traces.append(out[0])
        return out

    rb.rollout = kept
    try:
        rows, cols, _ = rb.exp_limits(mx, m, duration=0.5, seeds=1)
    finally:
        rb.rollout = rollout
    assert len(traces) == 1
    return m, mx, rows, cols, traces[0]


def test_limits_rows_summarise_the_run(limits):
    m, _, rows, cols, _ = limits
    assert [r["run"] for r in rows[:2]] == ["stepping", "walking k5=1"] and set(cols) <= set(rows[0])
    assert rows[2]["run"].startswith("learning (Table 1 lanes; ") and set(cols) <= set(rows[2])
    assert [r["survived"] for r in rows] == ["1/1", "1/1", "-"]
    assert [r["steps"] for r in rows] == [N, N, 27 * N]
    names = [m.joint(j).name for j in range(1, m.njnt)]
    for r in rows:
        assert r["at_limit_share"] == 0.0
        assert len(r["margins_deg"]) == 12 and min(r["margins_deg"]) == r["closest_margin_deg"] > 0
        assert names[int(np.argmin(r["margins_deg"]))] == r["closest_joint"]


def test_the_margin_trace_is_each_joints_distance_to_its_range(limits):
    """The limits run's trace (lane 0: "stepping", seed 0, no reset noise): the first step's
    margins against the reset pose."""
    m, mx, _, _, tr = limits
    p = robot.env_params(A_x=0.0, reset_noise=0.0)
    q = np.asarray(jax.jit(robot.reset)(mx, p, jax.random.PRNGKey(0)).data.qpos)[m.jnt_qposadr[1:]]
    expected = np.minimum(q - m.jnt_range[1:, 0], m.jnt_range[1:, 1] - q)
    assert tr["margin"].shape == (2, N, 12)
    np.testing.assert_allclose(tr["margin"][0, 0], expected, atol=np.radians(1.0))
    assert np.ptp(expected) > np.radians(10.0)  # the joints' margins differ, so the order is checked
