"""benchmarks/warp_speed.py: tiny runs of the JAX-vs-Warp benchmark (rows finite and consistent), its
argument checks, and the agreement of the two implementations' physics and sole forces.

The Warp test is skipped (with the reason) where MJX's Warp implementation cannot run on this JAX
backend: warp not importable (the CI case), or no Warp CPU device (warp-clang.so missing).
"""

import json
import math

import pytest

from cpgjax import robot
from conftest import load_benchmark

ws = load_benchmark("warp_speed")
TINY = ["--batches", "2", "--steps", "2", "--repeats", "1"]
POSITIVE = ("wall_s", "lane_steps_per_s", "physics_steps_per_s", "ms_per_physics_step", "compile_s", "first_call_s")


def _run(tmp_path, *argv) -> dict:
    path = tmp_path / "warp_speed.json"
    assert ws.main([*TINY, *argv, "--json", str(path)]) == 0
    return json.loads(path.read_text())


def _check_rows(out: dict, impls: tuple[str, ...]) -> dict:
    rows = {r["impl"]: r for r in out["rows"]}
    assert sorted(rows) == sorted(impls) and len(out["rows"]) == len(impls)
    for r in rows.values():
        assert "error" not in r, r.get("error")
        assert r["batch"] == 2 and r["learning_steps"] == 2 and r["physics_steps"] == 2 * robot.N_SUBSTEPS
        for k in POSITIVE:
            assert math.isfinite(r[k]) and r[k] > 0, (r["impl"], k, r[k])
        assert r["physics_steps_per_s"] == pytest.approx(robot.N_SUBSTEPS * r["lane_steps_per_s"])
        assert r["lane_steps_per_s"] == pytest.approx(2 * 2 / r["wall_s"])
        assert r["ms_per_physics_step"] == pytest.approx(1e3 * r["wall_s"] / r["physics_steps"])
        assert r["finite"]
    return rows


def test_jax_rows(tmp_path):
    out = _run(tmp_path, "--impls", "jax", "--agree-lanes", "0")
    rows = _check_rows(out, ("jax",))
    assert rows["jax"]["graph_mode"] is None and rows["jax"]["overflow"] is None
    h = out["header"]
    assert h["jax"] and h["backend"] and h["impls"] == ["jax"] and h["physics_steps_per_call"] == 8
    assert out["agreement"] is None


@pytest.mark.parametrize(
    "argv", [["--impls", "cuda"], ["--impls", ""], ["--batches", "0"], ["--batches", "1,x"], ["--graph-mode", "FAST"]]
)
def test_bad_arguments(argv):
    with pytest.raises(SystemExit):
        ws.main(argv)


def test_bad_values():
    m, _ = robot.load_model()
    mx = ws.physics_model(m, "jax")
    with pytest.raises(ValueError):
        ws.physics_model(m, "cpp")
    with pytest.raises(ValueError):
        ws.initial_data(m, mx, 0, 0.01)
    with pytest.raises(ValueError):
        ws.initial_data(m, mx, 2, -1.0)
    with pytest.raises(ValueError):
        ws.pipeline_speed.bare_rollout(0)


@pytest.fixture
def warp_ready():
    why = ws.warp_unavailable()
    if why:
        pytest.skip(why)


def test_warp_rows_and_agreement(tmp_path, warp_ready):
    out = _run(tmp_path, "--agree-lanes", "2", "--agree-steps", "10")
    rows = _check_rows(out, ("jax", "warp"))
    w = rows["warp"]
    assert w["ratio_warp_over_jax"] == pytest.approx(w["lane_steps_per_s"] / rows["jax"]["lane_steps_per_s"])
    assert w["graph_mode"] == out["header"]["graph_mode"] in ws.GRAPH_MODES
    assert w["naconmax"] == robot.N_CONTACTS * 2
    assert set(w["overflow"]) <= set(ws.EXPECTED_OVERFLOWS), w["overflow"]  # pool and rows large enough
    assert out["header"]["warp"]

    a = out["agreement"]
    assert a["finite"] and a["lanes"] == 2 and a["physics_steps"] == 10
    # same float32 physics from the same state: the trajectories stay together over 40 ms
    assert a["qpos_max_abs_diff_final"] < 1e-4
    # the Warp sole forces decoded from the shared contact pool equal robot.py's JAX ones
    assert a["f_z_max_abs_diff_final_N"] < 0.02
    mg = 7.0 * 9.81  # the model's weight, N: standing on both soles
    for impl in ("jax", "warp"):
        assert 0.8 * mg < a["f_z_total_mean_N"][impl] < 1.3 * mg
        assert all(min(f) > 5.0 for f in a["f_z_final_N"][impl])  # both feet loaded in every lane
    assert a["contacts_final"]["jax"] == a["contacts_final"]["warp"]
    assert a["contact_count_mismatch_fraction"] == 0.0
