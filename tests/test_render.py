"""`cpgjax render` (cpgjax/render.py) with a learned policy: the rollout is the deployed controller of
cpgjax/evaluate.py (start-up feedback until the switch, then the policy's mean), and bad choices
are one-line errors. The video needs an OpenGL backend, which the CI machine lacks: only the
figure and the traces are checked here."""
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import cli, evaluate, learner, ngnet, render, reward, robot, startup, trial
from cpgjax.export import export_policy

DURATION = 4.0  # s: the switch is at settle 0.3 + ramp 1.0 + evaluate.STARTUP_TIME 2.0 = 3.3 s


def _policy_file(tmp_path, w_mu_of):
    lp = trial.LaneParams(env=robot.env_params(), learner=learner.kimura_params(rate_scale=0.1),
                          reward=reward.reward_params(k_S=1.0), startup=startup.startup_params(),
                          trial=trial.trial_params(), net=ngnet.ngnet_grid())
    state = learner.init(lp.net)._replace(w_mu=jnp.asarray(w_mu_of(lp.net), jnp.float32))
    return export_policy(tmp_path / "policy.npz", state, lp, {"run_dir": "/nowhere", "lane": 0, "trial": 1})


@pytest.fixture(scope="module")
def zero_policy_rollout(tmp_path_factory):
    path = _policy_file(tmp_path_factory.mktemp("render"), lambda net: np.zeros(net.centres.shape[0]))
    return render.policy_rollout(evaluate.policy_from_file(path), DURATION, 0.0)


def test_policy_acts_from_the_switch(zero_policy_rollout):
    """w_mu = 0: the policy's mean is 0, so a5 = a5_max g(0) = 0 exactly after the switch, while the
    start-up controller drives a5 before it."""
    _, tr, switch = zero_policy_rollout
    assert switch == pytest.approx(3.3)
    n = int(round(DURATION / robot.LEARN_DT))
    assert {k: v.shape[0] for k, v in tr.items()} == {k: n for k in tr}
    start = tr["t"] - robot.LEARN_DT  # the logged t is the step's end; a5 is chosen at its start
    after, before = start > switch + 1e-4, start < switch - 1e-4
    assert after.sum() > 10 and before.sum() > 100
    np.testing.assert_array_equal(tr["a5"][after], 0.0)
    assert np.abs(tr["a5"][before]).max() > 0.1 and tr["a5"][before][-1] != 0.0
    assert not tr["fell"].any()


def test_traces_are_the_robot_state(zero_policy_rollout):
    """qpos is MuJoCo's (free joint first: the pelvis starts at the origin and stands), the CPG
    outputs oscillate, and the figure is written."""
    m, tr, switch = zero_policy_rollout
    assert tr["qpos"].shape[1] == m.nq
    np.testing.assert_allclose(tr["qpos"][0, :2], 0.0, atol=0.02)
    assert 0.1 < tr["qpos"][:, 2].min() < tr["qpos"][:, 2].max() < 0.6
    assert np.ptp(tr["dqz"]) > 0.5 and np.ptp(tr["dqx"]) > 0.5
    assert np.abs(tr["roll"]).max() > np.radians(1.0)


def test_figure_is_written(zero_policy_rollout, tmp_path):
    _, tr, switch = zero_policy_rollout
    render.write_figure(tr, tmp_path / "cpg.png", switch, "zero policy")
    assert (tmp_path / "cpg.png").stat().st_size > 20000


@pytest.mark.parametrize("argv, message", [
    (["--policy", "p.npz", "--run", "r", "--lane", "0"], "not both"),
    (["--run", "r"], "go together"),
    (["--lane", "0"], "go together"),
    (["--policy", "missing.npz"], "missing.npz: no such policy file"),
    (["--run", ".", "--lane", "0"], "not a run directory"),
    (["--policy", "p.npz", "--stepping"], "start-up controller"),
])
def test_bad_choices_are_one_line_errors(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.npz").write_bytes(b"")
    assert cli.main(["render", "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
