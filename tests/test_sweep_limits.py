"""Sweep limits: time, count and product keys against the engine's int32 counters and float32
parameters, `cpgjax sweep`'s own numbers, a property test over the validator (a sweep it accepts
runs a chunk with sane counters), and huge sweeps (compact resolved data, sweep_id kept, the
footprint line and refusal)."""

import gzip
import hashlib
import json
import math
import re
import tempfile
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from conftest import SHORT_TRIALS
from cpgjax import batch, checkpoint, cli, footprint, robot, sweep, trial
from cpgjax.commands import sweep as sweep_cmd

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "sweeps" / "demo.toml"
INT32_MAX = 2**31 - 1


@pytest.mark.parametrize(
    "over, needles",
    [
        ({"trial.walk_time": 1e30}, ["trial.walk_time", "int32 lane step counter", "2147483646"]),
        ({"trial.walk_time": 0.001}, ["trial.walk_time", "one learning step", "0.016"]),
        ({"trial.walk_time": 0.008}, ["trial.walk_time", "one learning step"]),
        ({"trial.switch_max": 1e9}, ["trial.switch_max", "2147483646"]),
        (
            {
                "env.robot.ramp_time": 10.0,
                "trial.max_trials": 50_000_000,
                "trial.max_trials_without_success": 50_000_000,
            },
            ["trial.max_trials", "env.robot.ramp_time", "2147483646"],
        ),
        (
            {"trial.max_trials": INT32_MAX, "trial.max_trials_without_success": INT32_MAX},
            ["trial.trials_after_success", "trial.max_trials_without_success", str(INT32_MAX)],
        ),
        (
            {"trial.max_trials_without_success": 5, "trial.trials_after_success": INT32_MAX},
            ["trial.trials_after_success", str(INT32_MAX)],
        ),
        (
            {
                "sweep.workers": 4,
                "trial.max_trials": 10,
                "trial.max_trials_without_success": 10,
                "trial.trials_after_success": INT32_MAX - 12,
            },
            ["workers - 1", "trial.trials_after_success"],
        ),
        (
            {
                "sweep.eval_trials": 1000,
                "trial.max_trials": 1,
                "trial.max_trials_without_success": 1,
                "trial.walk_time": 1e6,
            },
            ["eval_trials", "trial.walk_time", "2147483646"],
        ),
        ({"learner.alpha": 1e39}, ["learner.alpha", "float32"]),
        ({"reward.k_H": 1e-40}, ["reward.k_H", "float32"]),
        ({"trial.walk_time": 5e-324}, ["trial.walk_time", "float32"]),
        ({"ngnet.n": 2000}, ["ngnet.n", "[2, 1000]"]),
        ({"sweep.seeds": 100_000, "sweep.workers": 101}, ["lanes", "10000000"]),
    ],
)
def test_time_count_and_product_keys_are_refused_naming_keys_and_bound(over, needles):
    with pytest.raises(ValueError) as exc:
        sweep.load(DEMO, over)
    msg = str(exc.value)
    assert msg.startswith(str(DEMO)) and "\n" not in msg, msg
    for n in needles:
        assert n in msg, (n, msg)


def test_the_longest_allowed_run_is_accepted_and_fits_int32():
    """At the bounds: walk_time of one learning step, and one trial of about what the counter holds."""
    assert trial.lane_steps(sweep.load(DEMO, {"trial.walk_time": 0.016}).params[0]).walk == 1
    one = {
        "trial.max_trials": 1,
        "trial.max_trials_without_success": 1,
        "trial.trials_after_success": 0,
        "sweep.eval_trials": 0,
    }
    hi = trial.lane_steps(sweep.load(DEMO, one).params[0]).switch_max
    edge = (trial.MAX_LANE_STEPS - hi) * 0.016  # s of walk that fill the counter after the start-up
    steps = trial.lane_steps(sweep.load(DEMO, {**one, "trial.walk_time": edge * (1 - 1e-6)}).params[0])
    assert steps.longest <= trial.MAX_LANE_STEPS and steps.walk > 2**30
    with pytest.raises(ValueError, match="int32 lane step counter"):
        sweep.load(DEMO, {**one, "trial.walk_time": edge * (1 + 1e-6)})


def _run_cli(argv, capsys):
    rc = cli.main(argv)
    return rc, capsys.readouterr()


@pytest.mark.parametrize("value", ["1e30", "0.001"])
def test_cli_refuses_a_sweep_whose_trials_would_have_length_zero(value, tmp_path, capsys):
    """Problem 1's fake successes: every trial of length 0 reported as a success."""
    out = tmp_path / "run"
    rc, cap = _run_cli(
        [
            "sweep",
            str(DEMO),
            "--out",
            str(out),
            "--set",
            f"trial.walk_time={value}",
            "--chunk-steps",
            "25",
            "--max-steps",
            "25",
            "--quiet",
        ],
        capsys,
    )
    assert rc == 2 and not out.exists()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cpgjax sweep: error: ") and "trial.walk_time" in lines[0]


@pytest.mark.parametrize(
    "opt, value",
    [
        ("--max-steps", "-5"),
        ("--max-steps", "0"),
        ("--max-steps", str(2**31)),
        ("--max-seconds", "-1"),
        ("--max-seconds", "0"),
        ("--max-seconds", "nan"),
        ("--max-seconds", "inf"),
        ("--checkpoint-every", str(2**31)),
        ("--keep", str(2**31)),
    ],
)
def test_cli_numbers_out_of_range_are_one_line_exit_2(opt, value, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["sweep", str(DEMO), "--out", str(out), "--quiet", "--chunk-steps", "25"]
    if opt != "--max-steps":
        argv += ["--max-steps", "25"]
    rc, cap = _run_cli(argv + [opt, value], capsys)
    assert rc == 2 and not out.exists()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"cpgjax sweep: error: {opt} must be"), lines


def test_cli_refuses_chunks_that_overflow_the_snapshot_ring(tmp_path, capsys):
    """One-step trials and a snapshot every trial: 25 snapshots per 25-step chunk, 4 slots."""
    out = tmp_path / "run"
    sets = [
        "trial.walk_time=0.016",
        "trial.switch_min=0.0",
        "trial.switch_max=0.0",
        "trial.snapshot_every=1",
        "env.robot.settle_time=0.0",
        "env.robot.ramp_time=0.0",
    ]
    rc, cap = _run_cli(
        [
            "sweep",
            str(DEMO),
            "--out",
            str(out),
            "--chunk-steps",
            "25",
            "--max-steps",
            "25",
            "--quiet",
            "--backend",
            "mjx",
        ]
        + [x for s in sets for x in ("--set", s)],
        capsys,
    )
    assert rc == 2 and not out.exists()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "--chunk-steps 25" in lines[0] and "--chunk-steps <= 4" in lines[0], lines


def test_every_sweep_option_has_a_help_text_and_numbers_their_range():
    import argparse

    p = argparse.ArgumentParser()
    sweep_cmd.add_arguments(p)
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        assert a.help and len(a.help) > 10, a.dest
        if a.type in (int, float):  # a range: "1 to 2147483647" (the int32 counters), "1 to 4096", "> 0"
            assert re.search(r"\b1 to \d+", a.help) or ("> 0" in a.help), (a.dest, a.help)


# --- the property: whatever the validator accepts runs without overflow or NaN counters --------------
BASE = (
    """[sweep]
name = "p"
eval_trials = 0
[defaults]"""
    + SHORT_TRIALS
    + """[[experiment]]
name = "a"
count = 3
{extra}
"""
)
TIME_KEYS = [
    "trial.walk_time",
    "trial.switch_min",
    "trial.switch_max",
    "env.robot.settle_time",
    "env.robot.ramp_time",
    "learner.tau",
    "learner.kappa_c",
    "learner.kappa_mu",
    "learner.kappa_sigma",
    "learner.dt",
    "learner.alpha",
    "trial.noise_scale",
    "sensor.obs_noise",
]
COUNT_KEYS = [
    "trial.max_trials",
    "trial.max_trials_without_success",
    "trial.trials_after_success",
    "trial.success_trials",
    "trial.snapshot_every",
    "sensor.obs_delay",
]
EXTREMES = [
    0,
    0.0,
    -0.0,
    -1,
    -1.0,
    1,
    1e30,
    -1e30,
    1e39,
    math.nan,
    math.inf,
    -math.inf,
    1e-300,
    5e-324,
    0.001,
    0.008,
    0.016,
    0.0161,
    20.0,
    3e5,
    INT32_MAX,
    INT32_MAX - 1,
    2**31,
    2**40,
    7,
    8,
]
values = st.one_of(
    st.sampled_from(EXTREMES),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**40), 2**40),
    st.floats(0.0, 30.0),
    st.integers(0, 10_000),
)
overrides = st.dictionaries(st.sampled_from(TIME_KEYS + COUNT_KEYS), values, min_size=1, max_size=2)


def _toml(v) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


@pytest.fixture(scope="module")
def model():
    return robot.load_model()[1]


RUNS = {"done": 0}
N_RUNS = 5  # chunks run; the rest is checked unrun
# the chunks run: 3 lanes of 40 steps, no input ring: tests/test_batch.py's programs (the suite's
# compilation cache holds them)
CHUNK = 40


@settings(
    max_examples=15,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(over=overrides, in_text=st.booleans())
@example(over={"trial.walk_time": 1e30}, in_text=False)
@example(over={"trial.walk_time": 0.001}, in_text=True)
@example(over={"trial.walk_time": 0.016, "trial.max_trials": 3}, in_text=False)
@example(
    over={
        "trial.switch_min": 0.0,
        "trial.switch_max": 0.0,
        "env.robot.settle_time": 0.0,
        "env.robot.ramp_time": 0.0,
        "trial.walk_time": 0.016,
    },
    in_text=True,
)  # a snapshot every step of the chunk
@example(
    over={
        "trial.switch_min": 0.0,
        "trial.switch_max": 0.0,
        "env.robot.settle_time": 0.0,
        "env.robot.ramp_time": 0.0,
        "trial.walk_time": 0.016,
        "trial.snapshot_every": 100,
    },
    in_text=True,
)
@example(over={"trial.noise_scale": 1e30, "learner.alpha": 3e38}, in_text=False)  # a diverging learner
@example(over={"trial.max_trials": INT32_MAX - 1, "trial.max_trials_without_success": 1}, in_text=False)
def test_whatever_the_validator_accepts_runs_with_sane_counters(over, in_text, model):
    extra = "\n".join(f"{k} = {_toml(v)}" for k, v in over.items()) if in_text else ""
    try:
        sw = sweep.parse(BASE.format(extra=extra), "p.toml", None if in_text else dict(over))
        sweep.check_chunk(sw, CHUNK)  # what `cpgjax sweep --chunk-steps 40` checks before it runs
    except ValueError as exc:  # refused: one line naming the file and a key it was given
        msg = str(exc)
        assert msg.startswith("p.toml") and "\n" not in msg, msg
        assert any(k in msg for k in over) or "not valid TOML" in msg, msg
        return
    p = sw.params[0]
    steps = trial.lane_steps(p)
    assert 1 <= steps.walk and 0 <= steps.switch_min <= steps.switch_max
    assert steps.longest == steps.trials * (steps.switch_max + steps.walk) <= trial.MAX_LANE_STEPS
    # the engine's own float32 step counts of these parameters
    P = sweep.stacked(sw.params)
    p32 = jax.tree.map(lambda x: x[0], P)
    walk = int(trial._walk_steps(p32))
    assert 1 <= walk <= steps.walk
    for k in range(4):
        s = int(trial._draw_switch_step(p32, jax.random.PRNGKey(k)))
        assert 0 <= s <= steps.switch_max
    assert steps.trials * (steps.switch_max + walk) <= trial.MAX_LANE_STEPS
    flat64 = sweep.flat_params(p)
    for key, x in zip(flat64, [leaf for leaf in jax.tree.leaves(P._replace(net=None))]):
        assert bool(np.isfinite(np.asarray(x)).all()) == bool(np.isfinite(np.asarray(flat64[key])).all()), key
    if RUNS["done"] >= N_RUNS or batch.delay_slots(P) != 0:
        return
    RUNS["done"] += 1
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        r = batch.run_sweep(
            sw, out, chunk_steps=CHUNK, max_steps=CHUNK, checkpoint_every=1, keep=1, progress=False, model=model
        )
        assert r.steps <= CHUNK
        template = jax.eval_shape(partial(batch.init_batch, n_delay=0), model, P, sweep.lane_keys(sw))
        S, _, _ = checkpoint.restore(out / "checkpoints", template)
        for f in ("step", "trial", "trial_step", "switch_step", "streak", "n_falls", "n_nan", "snap_count"):
            assert int(np.asarray(getattr(S, f)).min()) >= 0, (f, getattr(S, f))
        assert int(np.asarray(S.success_trial).min()) >= -1
        assert int(np.asarray(S.step).max()) == r.steps
        assert np.isfinite(np.asarray(S.ret)).all()
        rows = (out / "trials.csv").read_text().splitlines()[1:]
        for row in rows:
            f = row.split(",")
            length, switch_time, step = float(f[4]), float(f[5]), int(f[2])
            assert math.isfinite(length) and length >= 0 and math.isfinite(switch_time) and 1 <= step <= CHUNK
            assert f[6] == "1" or abs(length - walk * 0.016) < 1e-4  # a fall, or the whole walk_time
        lanes = json.loads((out / "lanes.json").read_text())
        assert all(ln["trials"] >= 0 and 0 <= ln["steps"] <= CHUNK for ln in lanes)


# --- huge sweeps: compact resolved data with the old identity -------------------------------------
def _old_lane_entries(sw):
    """The per-lane form sweep.json had (every lane's full parameters): the reference for ids."""
    out = []
    for ln, p in zip(sw.lanes, sw.params):
        e = {
            "lane": ln.lane,
            "experiment": ln.experiment,
            "group": ln.group,
            "index": ln.index,
            "replicate": ln.replicate,
            "seed": ln.seed,
            "values": ln.values,
            "params": sweep.flat_params(p),
        }
        if sw.workers > 1:
            e["worker"] = ln.worker
        if ln.init is not None:
            e["init_policy"] = {
                "path": ln.init.path,
                "kind": ln.init.kind,
                "file_sha256": ln.init.file_sha256,
                "weights_sha256": ln.init.weights_sha256,
                "source": ln.init.source,
            }
        out.append(e)
    return out


def _old_id(body: dict) -> str:
    """sweep_id as it was computed on the per-lane form (json.dumps of the whole identity)."""
    body = {k: v for k, v in body.items() if k != "sweep_id"}
    nominal = body.get("physics_dt") == robot.NOMINAL.physics_dt
    opt = {"sensor.obs_delay": 0, "sensor.obs_noise": 0.0, "reward.fall_on_reward": 0.0}
    ident = {
        **{k: v for k, v in body.items() if not (k == "physics_dt" and nominal)},
        "lanes": [
            {
                **{k: v for k, v in e.items() if k != "init_policy"},
                "params": {k: v for k, v in e["params"].items() if not (k in opt and v == opt[k])},
                **({"init_policy": e["init_policy"]["weights_sha256"]} if "init_policy" in e else {}),
            }
            for e in body["lanes"]
        ],
    }
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


GRID = """[sweep]
name = "g"
seed = 2147483640
seeds = 2
[defaults]
sensor.obs_delay = 2
[[experiment]]
name = "a"
count = 2
[experiment.grid]
"reward.k_S" = [0.0, -0.0, 1]
"sensor.obs_noise" = [0.0, 0.1]
[[experiment]]
name = "b"
env.robot.slope = 0.01
"""


@pytest.mark.parametrize(
    "path, over",
    [
        (DEMO, {}),
        (ROOT / "sweeps" / "table1_straight.toml", {"sweep.seeds": 3}),
        (ROOT / "sweeps" / "workers_lever.toml", {}),
        (ROOT / "sweeps" / "proxy_online.toml", {}),
        (ROOT / "sweeps" / "table2_turning.toml", {"sweep.physics_dt": 0.008}),
        ("grid", {"sweep.workers": 2}),
    ],
)
def test_compact_resolved_data_gives_every_lane_and_the_per_lane_identity(path, over):
    sw = sweep.parse(GRID, "g.toml", over) if path == "grid" else sweep.load(path, over)
    res = json.loads(json.dumps(sweep.resolved(sw)))  # through JSON text, as in a run directory
    entries = sweep.lane_entries(res)
    assert len(entries) == sw.n_lanes and "lanes" not in res
    old = _old_lane_entries(sw)
    text = lambda x: json.dumps(json.loads(json.dumps(x)), sort_keys=True)  # noqa: E731  (strict: -0.0, 1.0)
    assert text(list(entries)) == text(old) and text(entries[-1]) == text(old[-1])
    head = {k: v for k, v in res.items() if k not in ("n_lanes", "common", "points")}
    assert res["sweep_id"] == _old_id({**head, "lanes": old}) == sweep.sweep_id({**head, "lanes": old})
    for i in (0, sw.n_lanes - 1):
        p = sweep.params_from_resolved(res, i)
        for a, b in zip(jax.tree.leaves(p._replace(net=None)), jax.tree.leaves(sw.params[i]._replace(net=None))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _stored_runs():
    found = sorted([*(ROOT / "reports").rglob("sweep.json"), *(ROOT / "reports").rglob("sweep.json.gz")])
    assert found, "no run directories under reports/"
    return found


@pytest.mark.parametrize("sj", _stored_runs(), ids=lambda p: str(p.parent.relative_to(ROOT)))
def test_existing_run_directories_keep_their_sweep_id(sj):
    data = json.loads(gzip.decompress(sj.read_bytes()) if sj.suffix == ".gz" else sj.read_bytes())
    assert sweep.sweep_id(data) == data["sweep_id"]
    n = data["n_lanes"] if "points" in data else len(data["lanes"])  # compact sweep.json, or per lane
    assert len(sweep.lane_entries(data)) == n


def test_a_stored_run_is_recognised_from_its_sweep_file():
    """reports/table1_gpu (270 lanes): its sweep.toml and --set options give the stored id."""
    d = ROOT / "reports" / "table1_gpu"
    argv = json.loads((d / "run.json").read_text())[0]["argv"]
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    sw = sweep.parse((d / "sweep.toml").read_text(), str(d / "sweep.toml"), sweep.parse_overrides(sets))
    assert sweep.resolved(sw)["sweep_id"] == json.loads((d / "sweep.json").read_text())["sweep_id"]


def test_resolved_data_of_huge_sweeps_is_compact_and_linear():
    sw = sweep.parse('[sweep]\nname = "big"\nseeds = 100000\n[[experiment]]\nname = "a"\n', "big.toml")
    t0 = time.time()
    res = sweep.resolved(sw)
    took = time.time() - t0
    text = json.dumps(res, indent=1, sort_keys=True)
    assert len(text) < 50_000 and took < 60, (len(text), took)  # the per-lane form: 194 MB, 48 s
    e = sweep.lane_entries(json.loads(text))[99_999]
    assert (e["lane"], e["seed"], e["replicate"], e["params"]["trial.walk_time"]) == (99_999,) * 3 + (20.0,)
    vals = ", ".join(str(0.001 * i) for i in range(2000))
    grid = sweep.parse(
        f'[sweep]\nname = "g"\n[[experiment]]\nname = "a"\n[experiment.grid]\n"reward.k_S" = [{vals}]\n', "g.toml"
    )
    text = json.dumps(sweep.resolved(grid), indent=1, sort_keys=True)
    assert len(text) < 2000 * 300, len(text)  # only k_S per point (the per-lane form: 3.9 MB)


def test_lane_keys_and_stacking_are_vectorised_and_unchanged():
    sw = sweep.parse('[sweep]\nname = "k"\nseeds = 100000\n[[experiment]]\nname = "a"\ncount = 2\n', "k.toml")
    t0 = time.time()
    keys = sweep.lane_keys(sw)
    P = sweep.stacked(sw.params)
    assert time.time() - t0 < 10  # one PRNGKey dispatch per lane took > 60 s
    for i in (0, 1, 77_777, 199_999):
        np.testing.assert_array_equal(np.asarray(keys[i]), np.asarray(jax.random.PRNGKey(i)))
    assert P.trial.walk_time.shape == (200_000,) and P.net.centres.shape == (200_000, 225, 2)
    g = sweep.parse(GRID, "g.toml")  # seeds across 2**31, a grid, shared and distinct LaneParams
    ref = jnp.stack([jax.random.PRNGKey(ln.seed) for ln in g.lanes])
    np.testing.assert_array_equal(np.asarray(sweep.lane_keys(g)), np.asarray(ref))
    Pg = sweep.stacked(g.params)
    for i, p in enumerate(g.params):
        for a, b in zip(jax.tree.leaves(Pg), jax.tree.leaves(p)):
            np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b, dtype=np.asarray(a).dtype))


# --- the footprint ---------------------------------------------------------------------------------
def test_record_bytes_is_the_chunk_records_size(model):
    sw = sweep.load(DEMO)
    P = sweep.stacked(sw.params[:1])
    S = jax.eval_shape(partial(batch.init_batch, n_delay=0), model, P, sweep.lane_keys(sw)[:1])
    _, rec = jax.eval_shape(lambda m, p, s: batch._run_chunk(m, p, s, 1), model, P, S)
    size = sum(np.dtype(x.dtype).itemsize * int(np.prod(x.shape)) for x in jax.tree.leaves(rec))
    assert size == footprint.RECORD_BYTES


def test_footprint_grows_with_lanes_and_chunks_and_refuses_what_does_not_fit(tmp_path, monkeypatch):
    small = sweep.load(DEMO)
    fp = footprint.footprint(small, 100, 1, 3, None, "gpu")
    big = footprint.footprint(sweep.load(DEMO, {"sweep.seeds": 1000}), 100, 1, 3, None, "gpu")
    assert big.state_per_lane == fp.state_per_lane > 10_000 and big.lanes == 1000 * fp.lanes
    assert big.device > 900 * (fp.device - 20_000) and big.disk_chunk > 900 * fp.disk_chunk
    assert footprint.footprint(small, 1000, 1, 3, None, "gpu").device > fp.device
    assert footprint.footprint(small, 100, 1, 3, None, "cpu").host > fp.host  # on a CPU the device is the host
    two = footprint.footprint(sweep.load(DEMO, {"sweep.seeds": 1000}), 100, 2, 3, None, "gpu")
    assert two.lanes_per_device == 1500 and two.device < big.device
    line = footprint.check_footprint(small, fp, tmp_path / "run", "gpu", None)
    assert "3 lanes on 1 gpu device(s)" in line and "estimated" in line and "\n" not in line
    free = footprint.disk_free(tmp_path)
    # held fixed: tests running beside this one write and remove files on the same disk meanwhile
    monkeypatch.setattr(footprint, "disk_free", lambda out: free)
    for bad, limit, what in [
        (fp._replace(host=10**15), None, "host memory"),
        (fp, fp.device - 1, "device memory"),
        (fp._replace(disk_chunk=free + 1), None, "disk for one chunk"),
        (fp._replace(disk_run=free + 1), None, "disk for the whole run"),
    ]:
        with pytest.raises(ValueError, match="does not fit") as exc:
            footprint.check_footprint(small, bad, tmp_path / "run", "gpu", limit)
        assert what in str(exc.value) and "estimated" in str(exc.value)


@pytest.mark.parametrize("backend", ["mjx", "native"])
def test_a_million_lane_sweep_is_refused_quickly_with_its_estimate(tmp_path, capsys, backend):
    out = tmp_path / "run"
    t0 = time.time()
    rc, cap = _run_cli(
        [
            "sweep",
            str(ROOT / "sweeps" / "table1_straight.toml"),
            "--out",
            str(out),
            "--set",
            "sweep.seeds=37037",
            "--quiet",
            "--backend",
            backend,
        ],
        capsys,
    )
    assert rc == 2 and not out.exists() and time.time() - t0 < 120
    lines = cap.err.strip().splitlines()
    assert lines[-1].startswith("cpgjax sweep: error: ") and "999999 lanes need an estimated" in lines[-1]


def test_the_sweep_command_prints_its_footprint_before_compiling(tmp_path, capsys):
    out = tmp_path / "run"
    # 3 lanes in 40-step chunks: tests/test_batch.py's programs (the suite's compilation cache)
    rc, cap = _run_cli(
        ["sweep", str(DEMO), "--out", str(out), "--chunk-steps", "40", "--max-steps", "40", "--backend", "mjx"], capsys
    )
    assert rc == 0
    err = cap.err.strip().splitlines()
    assert err[0] == "[demo] backend mjx: asked for (--backend)", err
    assert err[1].startswith("[demo] 3 lanes on 1 cpu device(s), 3 per device; estimated: "), err
    assert "demo: " in cap.out and "stopped early" in cap.out  # the summary as before
