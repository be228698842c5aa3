"""MJX's Warp implementation through the pipeline (robot.Physics.impl = "warp", a sweep's
`[sweep] physics_impl`): robot.step on a Warp model follows the JAX model lane by lane, a Warp
lane's reset and NaN fallback leak nothing, and a tiny Warp sweep runs end to end through
batch.run_sweep (resumed once, exported from its checkpoint) with the JAX sweep's trials, and
refuses to split its lanes over several devices.

The Warp tests are skipped (with the reason) where MJX's Warp implementation cannot run on this JAX
backend: warp not importable (the CI case), or Warp without a device for it (no warp-clang CPU
device). Measured on the 2-core CPU (warp-lang 1.19.0, jax 0.10.2), 3 lanes x 50 learning steps
(0.8 s, the gait ramping up): pelvis position within 4e-7 m, foot forces within 0.004 N (of up to
85 N; a sign error gives 141 N, left and right swapped 78 N), CPG state within 8e-6, filtered gyro
within 2e-5 rad/s; the mini sweep's trials end at the same steps as the JAX ones, returns within
0.008.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from analysis import rundata
from conftest import MINI_SWEEP
from cpgjax import batch, cli, robot, sweep
from cpgjax.policy import read_policy_file

N_STEPS = 50  # learning steps of the trajectory comparison (0.8 s)
L = 3
A5 = 0.2
# JAX vs Warp after N_STEPS, from the same reset (measured values in the module docstring)
TOL_PELVIS = 1e-4  # m
TOL_F_Z = 0.1  # N; a sign or left/right error is tens of N
TOL_Z = 1e-4  # CPG state (dimensionless)
TOL_OBS = 1e-3  # rad/s, filtered gyro


def _warp_unavailable() -> str | None:
    why = robot.warp_missing()
    if why:
        return why
    import warp

    warp.init()
    if jax.default_backend() == "cpu" and not warp.is_cpu_available():
        return "Warp has no CPU device (warp/bin/warp-clang.so missing), needed on a CPU JAX backend"
    if jax.default_backend() == "gpu" and not warp.is_cuda_available():
        return "Warp sees no CUDA device while JAX runs on the GPU"
    return None


@pytest.fixture(scope="module")
def warp_ready():
    why = _warp_unavailable()
    if why:
        pytest.skip(why)
    return robot.physics(impl="warp")


def test_bogus_impl_raises():
    with pytest.raises(ValueError, match=r"physics_impl must be one of \['jax', 'warp'\].*'bogus'"):
        robot.physics(impl="bogus")


def _lane_params():
    """3 lanes differing in slope, servo gain and torque limit (per-lane model fields), with the
    short settle and ramp of tests/conftest.py's MINI_SWEEP so that the gait starts within 0.8 s."""
    lanes = [
        robot.env_params(slope=s, kp=kp, torque_limit=tl, settle_time=0.1, ramp_time=0.3)
        for s, kp, tl in ((0.0, 100.0, 6.0), (0.05, 80.0, 5.0), (-0.05, 120.0, 6.0))
    ]
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *lanes)


def _trajectory(model, physics, like):
    """(per-step (pelvis position (T, L, 3), f_z (T, L, 2), CPG z (T, L, 6), obs (T, L, 2), fell
    (T, L)), final state) of N_STEPS robot.step of L lanes from robot.reset, a5 = A5."""
    P = _lane_params()
    keys = jax.random.split(jax.random.PRNGKey(0), L)

    def run(model, like):
        def body(st, _):
            st = jax.vmap(robot.step, in_axes=(None, 0, 0, None, None))(model, P, st, A5, physics)
            return st, (st.data.qpos[:, :3], st.f_z, st.cpg.z, st.obs, st.fell)

        st = jax.vmap(robot.reset, in_axes=(None, 0, 0, None))(model, P, keys, like)
        st, tr = jax.lax.scan(body, st, None, length=N_STEPS)
        return tr, st

    tr, st = jax.jit(run)(model, like)
    return tuple(np.asarray(x) for x in tr), st


@pytest.fixture(scope="module")
def warp_model(warp_ready):
    mj, mw = robot.load_model(physics=warp_ready)
    return mj, mw, warp_ready


@pytest.fixture(scope="module")
def trajectories(warp_model):
    mj, mw, ph = warp_model
    return _trajectory(robot.load_model()[1], robot.NOMINAL, None), _trajectory(mw, ph, robot.lane_data(mj, ph, L))


def test_warp_step_follows_jax(trajectories):
    (jax_tr, _), (warp_tr, st) = trajectories
    (pj, fj, zj, oj, fellj), (pw, fw, zw, ow, fellw) = jax_tr, warp_tr
    assert st.data._impl.contact__geom.shape[0] == robot.N_CONTACTS * L  # one pool for the lanes
    assert np.all(np.isfinite(pw)) and not fellw.any() and not fellj.any()
    # the lanes really differ (per-lane slope and gains reach Warp) and the gait has started
    assert np.abs(pw[-1, 1] - pw[-1, 0]).max() > 1e-3 and np.abs(fw[-1, :, 0] - fw[-1, :, 1]).max() > 1.0
    assert np.abs(pw - pj).max() < TOL_PELVIS
    assert np.abs(fw - fj).max() < TOL_F_Z
    mg = 7.0 * 9.81
    assert 0.8 * mg < fw[-1].sum(-1).min() and fw[-1].sum(-1).max() < 1.3 * mg  # the weight, on the soles
    assert np.abs(zw - zj).max() < TOL_Z
    assert np.abs(ow - oj).max() < TOL_OBS


def _equal(a, b) -> list[str]:
    """Paths of the leaves where pytrees a and b differ (NaN equal to NaN)."""
    same = jax.tree.map(lambda x, y: bool(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)), a, b)
    return [jax.tree_util.keystr(k) for k, v in jax.tree_util.tree_flatten_with_path(same)[0] if not v]


def test_warp_reset_and_nan_fallback_leak_nothing(warp_model, trajectories):
    mj, mw, ph = warp_model
    _, (_, st) = trajectories  # L lanes after N_STEPS: velocities, time, warm start, contacts set
    P = _lane_params()
    keys = jax.random.split(jax.random.PRNGKey(1), L)
    first = jax.jit(jax.vmap(robot.reset, in_axes=(None, 0, 0, None)))(mw, P, keys, robot.lane_data(mj, ph, L))
    reset_own = jax.jit(jax.vmap(robot.reset, in_axes=(None, 0, 0, 0)))  # like: each lane's data
    again = reset_own(mw, P, keys, st.data)
    assert _equal(first, again) == []  # a lane reset in its own buffers starts as a new one

    # lane 1 blows up: it gets nan and finite placeholder data; lanes 0 and 2 step as without it
    step = jax.jit(jax.vmap(robot.step, in_axes=(None, 0, 0, None, None)), static_argnums=4)
    blown = st._replace(data=st.data.replace(qvel=st.data.qvel.at[1].set(jnp.nan)))
    ok, bad = step(mw, P, st, A5, ph), step(mw, P, blown, A5, ph)
    assert np.asarray(bad.nan).tolist() == [False, True, False] and bool(bad.fell[1])
    assert not np.asarray(ok.nan).any()
    for path, x in jax.tree_util.tree_flatten_with_path(bad)[0]:
        if jnp.issubdtype(x.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(x))), jax.tree_util.keystr(path)
    for a, b in ((ok.data.qpos, bad.data.qpos), (ok.f_z, bad.f_z), (ok.cpg.z, bad.cpg.z)):
        np.testing.assert_allclose(np.asarray(b)[[0, 2]], np.asarray(a)[[0, 2]], rtol=0, atol=1e-6)
    assert _equal(reset_own(mw, P, keys, bad.data), first) == []  # ... and resets like a new lane


def test_warp_pool_must_hold_every_lane(warp_model):
    mj, mw, ph = warp_model
    like = robot.lane_data(mj, ph, 2)
    assert like._impl.naconmax == 2 * robot.N_CONTACTS and robot.lane_data(mj, robot.NOMINAL, 2) is None
    robot.check_lanes(like, 2)
    with pytest.raises(ValueError, match="holds 16 contacts, fewer than the 24 of 3 lanes"):
        robot.check_lanes(like, 3)
    P = sweep.stacked(sweep.parse(MINI_SWEEP, "mini.toml").params)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    with pytest.raises(ValueError, match="fewer than the 24 of 3 lanes"):
        batch.init_batch(mw, P, keys, like=like)
    p = robot.env_params()
    state = jax.eval_shape(robot.reset, mw, p, keys[0], like)
    with pytest.raises(ValueError, match="physics.impl is 'jax' but the model is MJX's WARP"):
        jax.eval_shape(robot.step, mw, p, state, 0.0)  # the default NOMINAL names JAX


CHUNK = 40


def _run(tmp_path_factory, name: str, text: str, cap: int | None):
    p = tmp_path_factory.mktemp("sweep") / f"{name}.toml"
    p.write_text(text)
    sw = sweep.load(p)
    out = tmp_path_factory.mktemp(name)
    if cap is not None:  # a first invocation stopped at the cap, then resumed to the end
        batch.run_sweep(sw, out, chunk_steps=CHUNK, max_steps=cap, checkpoint_every=2, progress=False)
    return sw, out, batch.run_sweep(sw, out, chunk_steps=CHUNK, checkpoint_every=2, progress=False)


@pytest.fixture(scope="module")
def sweeps(warp_ready, tmp_path_factory):
    """The mini sweep on Warp (stopped at 3 chunks, resumed) and the same file on JAX."""
    named = MINI_SWEEP.replace('name = "mini"\n', 'name = "miniw"\n')
    warp = _run(
        tmp_path_factory,
        "warp",
        named.replace('name = "miniw"\n', 'name = "miniw"\nphysics_impl = "warp"\n'),
        cap=3 * CHUNK,
    )
    return warp, _run(tmp_path_factory, "jax", named, cap=None)


def _by_trial(rows):
    return sorted(rows, key=lambda x: (x.get("phase"), x["lane"], x["trial"]))


def _ends(rows):
    """(phase, lane, trial, step, fell, nan) of each row: where and how its trials ended."""
    return [(x.get("phase"), x["lane"], x["trial"], x["step"], x["fell"], x["nan"]) for x in rows]


def test_a_warp_sweep_runs_end_to_end(sweeps, tmp_path):
    (sw, out, r), (_, outj, _) = sweeps
    assert sw.physics == robot.physics(impl="warp") and r.complete and r.resumed_from == 3 * CHUNK
    res = json.loads((out / "sweep.json").read_text())
    assert res["physics_impl"] == "warp"
    assert res["sweep_id"] != json.loads((outj / "sweep.json").read_text())["sweep_id"]  # not resumable as JAX
    assert sweep.physics_from_resolved(res, with_impl=True) == sw.physics
    assert sweep.physics_from_resolved(res) == robot.NOMINAL  # evaluation and export replay on JAX
    assert [x["physics_impl"] for x in json.loads((out / "run.json").read_text())] == ["warp", "warp"]
    rows = rundata._read_csv(out / "trials.csv")
    assert len(rows) == sum(ln["trials"] for ln in json.loads((out / "lanes.json").read_text())) == r.trials > 0
    # the JAX sweep's trials: the same lanes, ends and falls; returns within the rounding of the gait
    for name in ("trials.csv", "eval.csv"):
        w, j = _by_trial(rundata._read_csv(out / name)), _by_trial(rundata._read_csv(outj / name))
        assert _ends(w) == _ends(j) and len(w) > 0, name
        np.testing.assert_allclose([x["return"] for x in w], [x["return"] for x in j], rtol=0, atol=0.05)
    # the final checkpoint holds the Warp batch state (shared contact pool): export rebuilds its
    # layout and gets the lane's final weights
    f = tmp_path / "w.npz"
    assert cli.main(["export", str(out), "--lane", "1", "--checkpoint", "latest", "--out", str(f)]) == 0
    last = np.load(out / "snapshots" / "lane_001" / "last.npz")
    np.testing.assert_array_equal(read_policy_file(f).arrays["w_mu"], last["w_mu"])


# 2 forced CPU host devices: XLA_FLAGS must be set before jax initialises, hence a fresh interpreter.
TWO_DEVICES = r"""
import sys
from pathlib import Path
import jax
from cpgjax import batch, sweep
assert jax.device_count() == 2, jax.devices()
try:
    batch.run_sweep(sweep.load(sys.argv[1]), Path(sys.argv[2]), chunk_steps=1, max_steps=1, progress=False)
    print("RAN")
except ValueError as e:
    print("REFUSED " + str(e))
"""


def test_a_warp_sweep_refuses_several_devices(warp_ready, tmp_path):
    import warp

    if not warp.is_cpu_available():
        pytest.skip("the test forces 2 CPU devices: it needs Warp's CPU device (warp-clang.so)")
    f = tmp_path / "warp.toml"
    f.write_text(MINI_SWEEP.replace('name = "mini"\n', 'name = "mini"\nphysics_impl = "warp"\n'))
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip(),
    )
    proc = subprocess.run(
        [sys.executable, "-c", TWO_DEVICES, str(f), str(tmp_path / "out")],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (
        f"REFUSED {f}: physics_impl 'warp' runs on one device (all lanes share one contact pool), got 2" in proc.stdout
    ), proc.stdout[-3000:]
    assert not (tmp_path / "out" / "trials.csv").exists()  # refused before the first chunk


def test_sweep_file_physics_impl_validation(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(MINI_SWEEP.replace('name = "mini"\n', 'name = "mini"\nphysics_impl = "cuda"\n'))
    with pytest.raises(ValueError, match=r"bad\.toml: \[sweep\] physics_impl must be one of \['jax', 'warp'\]"):
        sweep.load(f)
