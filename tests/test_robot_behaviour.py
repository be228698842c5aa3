"""benchmarks/robot_behaviour.py limits (a short run): the rows it reports (stepping, walking, and the
learner's trials on Table 1's 27 lanes) summarise the trace, and
the trace's joint-range margins are the leg joints' distances to their ranges (against the reset
pose, from which the robot barely moves in one 16 ms learning step)."""

import jax
import numpy as np

from cpgjax import robot, startup
from conftest import load_benchmark

rb = load_benchmark("robot_behaviour")


def test_limits_rows_summarise_the_run():
    m, mx = robot.load_model()
    rows, cols, _ = rb.exp_limits(mx, m, duration=0.5, seeds=1)
    n = round(0.5 / robot.LEARN_DT)
    assert [r["run"] for r in rows[:2]] == ["stepping", "walking k5=1"] and set(cols) <= set(rows[0])
    assert rows[2]["run"].startswith("learning (Table 1 lanes; ") and set(cols) <= set(rows[2])
    assert [r["survived"] for r in rows] == ["1/1", "1/1", "-"]
    assert [r["steps"] for r in rows] == [n, n, 27 * n]
    names = [m.joint(j).name for j in range(1, m.njnt)]
    for r in rows:
        assert r["at_limit_share"] == 0.0
        assert len(r["margins_deg"]) == 12 and min(r["margins_deg"]) == r["closest_margin_deg"] > 0
        assert names[int(np.argmin(r["margins_deg"]))] == r["closest_joint"]


def test_the_margin_trace_is_each_joints_distance_to_its_range():
    """On the lanes and horizon of the limits run above (the same compiled rollout, loaded from the
    test run's compilation cache): the first step's margins against the reset pose."""
    m, mx = robot.load_model()
    p = robot.env_params(A_x=0.0, reset_noise=0.0)  # exp_limits' "stepping" lane, seed 0
    P = rb.stack([p, robot.env_params(reset_noise=0.0)])
    S = rb.stack([startup.startup_params(k5=0.0), startup.startup_params(k5=1.0)])
    tr, _ = rb.rollout(mx, m, P, S, round(0.5 / robot.LEARN_DT))
    q = np.asarray(jax.jit(robot.reset)(mx, p, jax.random.PRNGKey(0)).data.qpos)[m.jnt_qposadr[1:]]
    expected = np.minimum(q - m.jnt_range[1:, 0], m.jnt_range[1:, 1] - q)
    assert tr["margin"].shape == (2, round(0.5 / robot.LEARN_DT), 12)
    np.testing.assert_allclose(tr["margin"][0, 0], expected, atol=np.radians(1.0))
    assert np.ptp(expected) > np.radians(10.0)  # the joints' margins differ, so the order is checked
