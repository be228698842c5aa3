"""Robustness evaluation in native MuJoCo (cpgjax/native/perturb.py, `cpgjax evaluate --what
robustness`, analysis/evaluations.py): each perturbation changes what it names and nothing else, the
nominal walk is the deployed controller's, strong perturbations make the walk fall, the gyro path
is delayed and noisy as specified, and the command writes its files and refuses bad input. Native
MuJoCo only: no MJX program is compiled."""

from __future__ import annotations

import json
import math
import re

import mujoco
import numpy as np
import pytest

from analysis import evaluations as figs
from cpgjax import cli
from cpgjax.native import kernel as kn, perturb as pt
from cpgjax.numpy_controller import NativeEnv, RolloutResult, run_policy
from cpgjax.paths import data_path
from cpgjax.policy import Policy

POLICY = data_path("sweeps", "policies", "reference_k2.npz")


@pytest.fixture(scope="module")
def policy() -> Policy:
    return Policy.load(POLICY)


def _rng(i: int = 0) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([0, i])))


def test_trunk_mass_and_friction_change_the_model_copy_only(policy):
    env = NativeEnv(policy)
    m0 = env.model
    mass0, fr0, inertia0 = m0.body_mass.copy(), m0.geom_friction.copy(), m0.body_inertia.copy()
    m = pt.perturb_model(m0, pt.perturbation(trunk_mass_kg=1.5, friction=0.3))
    tb = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    assert m.body_mass.sum() == pytest.approx(mass0.sum() + 1.5, abs=1e-12)
    assert m.body_subtreemass[0] == pytest.approx(mass0.sum() + 1.5, abs=1e-12)  # mj_setConst ran
    assert np.allclose(m.body_inertia[tb], inertia0[tb] * (mass0[tb] + 1.5) / mass0[tb])
    others = np.arange(m.nbody) != tb
    assert np.array_equal(m.body_mass[others], mass0[others])
    colliding = (m.geom_contype | m.geom_conaffinity) > 0
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert colliding[floor] and colliding.sum() == 9  # the floor and 4 sole spheres per foot
    assert np.all(m.geom_friction[colliding, 0] == 0.3)
    assert np.array_equal(m.geom_friction[~colliding], fr0[~colliding])
    assert np.array_equal(m0.body_mass, mass0) and np.array_equal(m0.geom_friction, fr0)  # a copy


def test_slope_torque_limit_and_mu0_reach_the_environment(policy):
    nominal = NativeEnv(policy)
    p = pt.perturbation(slope_deg=5.0, torque_limit=2.5, trunk_mass_kg=2.0)
    env = pt.PerturbedEnv(policy, p, _rng(), "mu=0")
    g = np.linalg.norm(nominal.model.opt.gravity)
    s = math.radians(5.0)
    assert np.allclose(env.model.opt.gravity, g * np.array([-math.sin(s), 0.0, -math.cos(s)]))
    assert env.cst[kn.C_SIN_SLOPE] == pytest.approx(math.sin(s))
    assert np.all(env.model.actuator_forcerange == [-2.5, 2.5])
    assert env.mg == nominal.mg  # eq 14's weight is the controller's, not told of the load
    assert not env.policy.w_mu.any() and policy.w_mu.any()
    assert pt.perturbed_policy(policy, pt.Perturbation()).params.env.robot.slope == 0.0


def test_the_nominal_walk_is_the_deployed_controllers(policy):
    """Perturbation() walks exactly as cpgjax.numpy_controller.run_policy: same physics, same input."""
    r = run_policy(policy, walk_time=4.0, startup_time=2.5)
    w = pt.walk(policy, "learned", pt.Perturbation(), 2.5, _rng(), walk_time=4.0)
    assert not w.fell and w.walk_time == pytest.approx(4.0) == r.walk_time
    assert w.distance == r.distance and w.speed == pytest.approx(r.distance / 4.0)


def test_gyro_delay_and_noise_are_the_input_the_controllers_read(policy):
    """x_k = obs_{k - d} + noise n_k: the observation lags the filtered gyro by d steps exactly
    (obs_j = 0 before the first step) and its noise has the standard deviation asked for."""
    d, steps = 3, 120
    env = pt.PerturbedEnv(policy, pt.perturbation(gyro_delay=d), _rng())
    seen, raw = [env.reset().obs], [env.st[kn.S_FILT : kn.S_FILT + 2].copy()]
    for _ in range(steps):
        seen.append(env.step(0.3).obs)
        raw.append(env.st[kn.S_FILT : kn.S_FILT + 2].copy())
    seen, raw = np.array(seen), np.array(raw)
    assert np.all(seen[:d] == 0.0) and np.array_equal(seen[d:], raw[:-d])
    assert np.abs(raw).max() > 0.01  # the gyro moved: the comparison is not one of zeros
    env = pt.PerturbedEnv(policy, pt.perturbation(gyro_noise=0.2), _rng())
    err = [env.reset().obs - env.st[kn.S_FILT : kn.S_FILT + 2]]
    for _ in range(steps):
        err.append(env.step(0.3).obs - env.st[kn.S_FILT : kn.S_FILT + 2])
    assert np.std(err) == pytest.approx(0.2, rel=0.15)


@pytest.mark.parametrize(
    "levels", [dict(slope_deg=15.0), dict(friction=0.05), dict(torque_limit=1.0)], ids=lambda d: next(iter(d))
)
def test_strong_perturbations_make_the_walk_fall(policy, levels):
    nominal = pt.walk(policy, "learned", pt.Perturbation(), 2.0, _rng(), walk_time=4.0)
    hit = pt.walk(policy, "learned", pt.perturbation(**levels), 2.0, _rng(), walk_time=4.0)
    assert not nominal.fell and hit.fell
    assert hit.lateral_drift is None and hit.heading_change_deg is None


def test_walk_metrics_of_a_known_path():
    """A path moving 0.1 m/s forward, drifting 0.01 m/s left and turning 1 deg/s: distance, speed,
    drift and heading over the window after the switch (cycle means cancel a sway)."""
    dt, n, switch = 0.016, 600, 200
    t = dt * np.arange(n)
    sway = 0.01 * np.sin(2 * np.pi * t / pt.GAIT_CYCLE)
    pos = np.stack([0.1 * t, 0.01 * t + sway, np.full(n, 0.27)], 1)
    yaw = np.radians(1.0) * t
    quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], 1)
    r = RolloutResult(0, 0, 0, False, False, 0, 0, 0, 0, dict(pos=pos, quat=quat))
    w = pt.walk_metrics(r, switch, dt)
    T = (n - switch) * dt
    assert w.walk_time == pytest.approx(T) and w.distance == pytest.approx(0.1 * T, rel=1e-9)
    assert w.speed == pytest.approx(0.1, rel=1e-9)
    assert w.lateral_drift == pytest.approx(0.01 * T, abs=1e-4)
    assert w.heading_change_deg == pytest.approx(T, abs=1e-3)
    fell = pt.walk_metrics(r._replace(fell=True, trace=dict(pos=pos[:150], quat=quat[:150])), switch, dt)
    assert fell.fell and fell.fell_in_startup and fell.walk_time == 0.0


def test_cli_writes_the_json_and_the_figure(tmp_path, capsys):
    out = tmp_path / "rob"
    argv = ["evaluate", "--what", "robustness", "--policy", str(POLICY), "--out", str(out)]
    argv += ["--perturb", "torque_limit=6,1", "gyro_noise=0,0.1", "--seeds", "2", "--duration", "2"]
    assert cli.main(argv) == 0
    res = json.loads((out / "robustness.json").read_text())
    assert (out / "robustness.png").stat().st_size > 1000
    assert res["what"] == "robustness" and res["conditions"] == 2 and res["walk_time_s"] == 2.0
    assert [c["kind"] for c in res["controllers"]] == ["learned", "start-up", "mu=0"]
    assert len(res["cells"]) == 3 * 4 and all(len(c["walks"]) == 2 for c in res["cells"])
    cells = figs.robustness_cells(res)
    for g in figs.robustness_groups(res):
        assert cells[("torque_limit", g, 6.0)]["falls"] == 0 and cells[("torque_limit", g, 1.0)]["falls"] == 2
        assert figs.fall_free_range(res, "torque_limit", g, cells) == (6.0, 6.0)
    assert "| start-up controller | 1 | 0/2 | 2/4 | 0.50 |" in figs.robustness_totals(res)
    md = figs.robustness_markdown(res)
    assert "**gyro_noise** (rad/s; nominal 0)" in md
    assert re.search(r"\| mu = 0 \| 0/2 · [\d.]+ \| 2/2 · 0\.00 \|", md), md
    assert "wrote" in capsys.readouterr().out


def test_cli_sweeps_the_nominal_level_alone(tmp_path, capsys):
    out = tmp_path / "nominal"
    argv = ["evaluate", "--what", "robustness", "--policy", str(POLICY), "--out", str(out)]
    assert cli.main(argv + ["--perturb", "slope_deg=0", "--seeds", "1", "--duration", "1"]) == 0
    res = json.loads((out / "robustness.json").read_text())
    assert "| start-up controller | 1 | 0/1 | — | — | — | — |" in figs.robustness_totals(res)
    assert (out / "robustness.png").is_file() and "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--perturb", "gravity=1"], "--perturb takes NAME=LEVELS with NAME one of"),
        (["--perturb", "friction=0"], "friction must be a number in [0.05, 3] (coefficient), got 0.0"),
        (["--perturb", "torque_limit=6,x"], "--perturb torque_limit: levels must be comma-separated numbers"),
        (["--perturb", "gyro_delay=8"], "gyro_delay must be an integer number of learning steps in [0, 7]"),
        (["--perturb", "gyro_delay=1.5"], "--perturb gyro_delay: levels must be comma-separated numbers"),
        (["--perturb", "slope_deg=nan"], "--perturb slope_deg: levels must be finite numbers"),
        (["--perturb", "slope_deg=1", "slope_deg=2"], "--perturb slope_deg given twice"),
        (["--run", "somewhere"], "--what robustness runs exported policy files (--policy)"),
        (["--no-policy"], "--what robustness needs --policy FILE"),
    ],
)
def test_cli_refuses_bad_input(extra, message, tmp_path, capsys):
    pol = [] if extra == ["--no-policy"] else ["--policy", str(POLICY)]
    extra = [] if extra == ["--no-policy"] else extra
    out = tmp_path / "rob"
    assert cli.main(["evaluate", "--what", "robustness", *pol, "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cpgjax evaluate: error: ") and message in err, err
    assert not out.exists()


def test_perturb_is_refused_outside_robustness(tmp_path, capsys):
    argv = ["evaluate", "--what", "slope", "--out", str(tmp_path), "--perturb", "friction=0.5"]
    assert cli.main(argv) == 2
    assert "--perturb is an option of --what robustness" in capsys.readouterr().err


def test_the_library_refuses_unknown_names_and_controllers(policy):
    with pytest.raises(ValueError, match="unknown perturbation 'mass'; known: slope_deg, friction"):
        pt.perturbation(mass=1.0)
    with pytest.raises(ValueError, match="controller must be one of"):
        pt.perturbed_policy(policy, pt.Perturbation(), "random")
    with pytest.raises(ValueError, match="trunk_mass_kg must be a number in"):
        pt.check_sweep({"trunk_mass_kg": [0.0, 9.0]})
    with pytest.raises(ValueError, match="has no levels"):
        pt.check_sweep({"friction": []})
