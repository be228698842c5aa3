"""Sweep files: the Table 1 sweep, replicates and grids, and every validation error (no compile)."""

from pathlib import Path

import jax
import numpy as np
import pytest

from cpgjax import cli, sweep

ROOT = Path(__file__).resolve().parent.parent
HEAD = '[sweep]\nname = "t"\n'
ONE = '[[experiment]]\nname = "a"\n'


def test_table1_file_defines_the_papers_27_experiments():
    sw = sweep.load(ROOT / "sweeps" / "table1_straight.toml")
    assert sw.n_lanes == 27
    ks = [float(p.reward.k_S) for p in sw.params]
    counts = {k: ks.count(k) for k in sorted(set(ks))}
    assert counts == {0.0: 4, 1.0: 3, 2.0: 3, 3.0: 4, 4.0: 3, 5.0: 5, 10.0: 5}
    assert len({ln.seed for ln in sw.lanes}) == 27
    P = sweep.stacked(sw.params)
    np.testing.assert_array_equal(np.asarray(P.reward.k_S), np.asarray(ks, np.float32))
    assert P.reward.k_S.shape == (27,) and P.trial.success_trials.dtype == np.int32
    assert P.net.centres.shape == (27, 225, 2)
    # paper protocol and learning rates as defaults; rate_scale is the file's documented factor
    p = sw.params[0]
    assert (
        p.trial.walk_time,
        p.trial.success_trials,
        p.trial.trials_after_success,
        p.trial.max_trials_without_success,
        p.trial.snapshot_every,
    ) == (20.0, 20, 3000, 5000, 50)
    assert (p.learner.alpha, p.learner.beta_mu, p.learner.rate_scale) == (78.0, 195.0, 0.1)


def test_demo_file_is_small():
    sw = sweep.load(ROOT / "sweeps" / "demo.toml")
    assert 2 <= sw.n_lanes <= 4 and all(p.trial.walk_time <= 5.0 for p in sw.params)


def test_seeds_grid_dotted_keys_and_resolution():
    text = (
        HEAD
        + 'seed = 7\nseeds = 2\n[defaults]\n"learner.rate_scale" = 0.5\n'
        + '[[experiment]]\nname = "a"\ncount = 3\nreward.k_S = 2\nenv.robot.slope = 0.01\n'
        + '[experiment.grid]\n"learner.rate_scale" = [1.0, 0.1]\n'
        + '[[experiment]]\nname = "b"\n[experiment.reward]\nk_S = 4.5\n'
    )
    sw = sweep.parse(text, "x.toml")
    assert sw.n_lanes == 2 * 3 * 2 + 2
    assert [ln.seed for ln in sw.lanes] == list(range(7, 7 + 14))
    assert [float(p.learner.rate_scale) for p in sw.params] == [1.0] * 6 + [0.1] * 6 + [0.5] * 2
    assert sw.lanes[0].experiment == "a[learner.rate_scale=1.0]" and sw.lanes[-1].experiment == "b"
    assert [(ln.index, ln.replicate) for ln in sw.lanes[:6]] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    assert float(sw.params[0].env.robot.slope) == 0.01 and float(sw.params[-1].reward.k_S) == 4.5
    assert float(sw.params[-1].env.robot.slope) == 0.0
    r1, r2 = sweep.resolved(sw), sweep.resolved(sweep.parse(text, "y.toml"))
    assert r1["sweep_id"] == r2["sweep_id"]  # identity is the content, not the file name
    assert sweep.lane_entries(r1)[0]["params"]["learner.rate_scale"] == 1.0
    assert sweep.lane_entries(r1)[0]["params"]["trial.success_trials"] == 20
    r3 = sweep.resolved(sweep.parse(text.replace("k_S = 2", "k_S = 3"), "x.toml"))
    assert r3["sweep_id"] != r1["sweep_id"]


def test_set_overrides_win_over_defaults_and_experiments_and_change_identity():
    text = (
        HEAD
        + '[defaults]\ntrial.success_trials = 5\n[[experiment]]\nname = "a"\n'
        + 'trial.trials_after_success = 7\n[experiment.grid]\n"reward.k_S" = [1.0, 2.0]\n'
    )
    over = sweep.parse_overrides(["trial.trials_after_success=100", "sweep.seeds=3", "trial.success_trials = 9"])
    assert over == {"trial.trials_after_success": 100, "sweep.seeds": 3, "trial.success_trials": 9}
    sw = sweep.parse(text, "x.toml", over)
    assert sw.n_lanes == 2 * 3
    assert {int(p.trial.trials_after_success) for p in sw.params} == {100}
    assert {int(p.trial.success_trials) for p in sw.params} == {9}
    assert sweep.resolved(sw)["sweep_id"] != sweep.resolved(sweep.parse(text, "x.toml"))["sweep_id"]
    with pytest.raises(ValueError, match="--set reward.k_S would override the grid"):
        sweep.parse(text, "x.toml", {"reward.k_S": 3.0})
    with pytest.raises(ValueError, match="--set: unknown key 'trial.nope'"):
        sweep.parse(text, "x.toml", {"trial.nope": 1})
    with pytest.raises(ValueError, match="--set: trial.success_trials must be an integer"):
        sweep.parse(text, "x.toml", {"trial.success_trials": "x"})
    with pytest.raises(ValueError, match=r"\[sweep\] seeds must be an integer"):
        sweep.parse(text, "x.toml", {"sweep.seeds": 0})
    for bad in ("trial.success_trials", "=3", "trial.success_trials=abc"):
        with pytest.raises(ValueError, match="--set"):
            sweep.parse_overrides([bad])


def test_lane_parameters_rebuild_from_the_resolved_json():
    import json

    sw = sweep.parse(
        HEAD + '[[experiment]]\nname = "a"\nreward.k_S = 3.5\nenv.robot.kp = 80.0\n'
        "env.mapper.R_desired = 0.5\ntrial.walk_time = 7.0\n",
        "x.toml",
    )
    res = json.loads(json.dumps(sweep.resolved(sw)))  # through JSON text, as in a run directory
    p = sweep.params_from_resolved(res, 0)
    for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(sw.params[0])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree.structure(p) == jax.tree.structure(sw.params[0])


@pytest.mark.parametrize(
    "body, needles",
    [
        ("[sweep\n", ["not valid TOML"]),
        (ONE, ["missing [sweep]"]),
        (HEAD + ONE + "[extra]\nx = 1\n", ["unknown section", "extra"]),
        (HEAD + "colour = 1\n" + ONE, ["[sweep]", "colour", "allowed"]),
        ('[sweep]\nname = "a b"\n' + ONE, ["name"]),
        (HEAD + "seeds = 0\n" + ONE, ["seeds", "[1, 100000]"]),
        (HEAD + "seed = 1.5\n" + ONE, ["seed", "integer"]),
        (HEAD + "eval_trials = -1\n" + ONE, ["eval_trials", "[0, 1000]"]),
        (HEAD, ["no [[experiment]]"]),
        (HEAD + ONE + ONE, ["'a'", "duplicate"]),
        (HEAD + "[[experiment]]\nname = 3\n", ["experiment 1", "name"]),
        (HEAD + ONE + "count = 0\n", ["'a'", "count", "[1, 100000]"]),
        (HEAD + ONE + "reward.k_X = 1.0\n", ["'a'", "unknown key 'reward.k_X'", "reward.k_S"]),
        (HEAD + ONE + "physics.g = 1.0\n", ["unknown key 'physics.g'", "parameter groups"]),
        (HEAD + "[defaults]\nlearner.tau_x = 1.0\n" + ONE, ["[defaults]", "learner.tau_x"]),
        (HEAD + ONE + 'reward.k_S = "fast"\n', ["reward.k_S must be a number", "'fast'"]),
        (HEAD + ONE + "reward.k_S = true\n", ["reward.k_S must be a number", "boolean"]),
        (HEAD + ONE + "trial.success_trials = 2.5\n", ["trial.success_trials must be an integer"]),
        (HEAD + ONE + "env.cpg_set = 2\n", ["env.cpg_set must be a string"]),
        (HEAD + ONE + "reward.k_S = -1.0\n", ["x.toml", "'a'", "reward.k_S", ">= 0"]),
        (HEAD + ONE + "learner.tau = 0.0\n", ["x.toml", "learner.tau", "> 0"]),
        (HEAD + ONE + "env.robot.slope = 1.0\n", ["x.toml", "env.robot.slope", "[-0.3, 0.3]"]),
        (HEAD + ONE + "env.feedback.a5_max = -1.0\n", ["env.feedback.a5_max"]),
        (HEAD + ONE + 'env.cpg_set = "nope"\n', ["env.cpg_set", "nope"]),
        (HEAD + ONE + "trial.switch_min = 5.0\n", ["trial.switch_min", "switch_max"]),
        (HEAD + ONE + "trial.snapshot_every = 0\n", ["trial.snapshot_every", "[1,"]),
        (HEAD + ONE + "trial.use_policy = 0.5\n", ["trial.use_policy", "0 or 1"]),
        (HEAD + ONE + "ngnet.n = 1\n", ["ngnet.n", ">= 2"]),
        (HEAD + ONE + "learner.dt = 0.01\n", ["learner.dt", "0.016"]),
        (HEAD + ONE + '[experiment.grid]\n"reward.k_S" = 1.0\n', ["grid reward.k_S", "list"]),
        (HEAD + ONE + 'reward.k_S = 1.0\n[experiment.grid]\n"reward.k_S" = [1.0]\n', ["both"]),
        (HEAD + ONE + '[experiment.grid]\n"reward.k_S" = [1.0, -2.0]\n', ["reward.k_S=-2.0", ">= 0"]),
        (HEAD + ONE + '[[experiment]]\nname = "b"\nngnet.n = 5\n', ["ngnet.n must be the same"]),
    ],
)
def test_validation_errors_name_file_key_and_range(body, needles):
    with pytest.raises(ValueError) as exc:
        sweep.parse(body, "x.toml")
    msg = str(exc.value)
    assert msg.startswith("x.toml"), msg
    for n in needles:
        assert n in msg, (n, msg)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        sweep.load("nope.toml")


def test_cli_refuses_an_invalid_file_before_anything_runs(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(HEAD + ONE + "reward.k_S = -3.0\n")
    out = tmp_path / "run"
    assert cli.main(["sweep", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "reward.k_S" in err and ">= 0" in err
    assert not out.exists()
