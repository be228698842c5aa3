"""benchmarks/levers.py, one smoke run: attrib on each MJX implementation (3 rows, rates positive
and finite, the time per lane-step in us and the parts' increments adding up to the pipeline's);
the constraint rows its options attributions switch off; the clear argparse error of a part that
cannot run on Warp. (That the fixed solver loop steps as MJX's does is tests/test_mjx_step.py's.)

The Warp run is skipped (with the reason) where MJX's Warp implementation cannot run on this JAX
backend (tests/test_warp_pipeline.py `_warp_unavailable`: the CI case has no warp). The rows are
checked, not the speed (the suite compiles with jax_disable_most_optimizations, tests/conftest.py).
"""

import argparse
import json
import math

import pytest

from cpgjax import robot
from test_warp_pipeline import _warp_unavailable
from conftest import load_benchmark

lv = load_benchmark("levers")
# 3 lanes in 40-step chunks: the pipeline row runs tests/test_batch.py's chunk program (the suite's
# compilation cache holds it)
BATCH = 3
TINY = ["--batches", str(BATCH), "--steps", "40", "--repeats", "1"]


def _attrib(tmp_path, capsys, impl: str) -> dict:
    """The JSON of a tiny attrib run on `impl`, its rows checked (module docstring)."""
    path = tmp_path / "attrib.json"
    assert lv.main(["attrib", *TINY, "--impl", impl, "--json", str(path)]) == 0
    out = json.loads(path.read_text())
    rows = out["rows"]
    assert [r["variant"] for r in rows] == list(lv.ATTRIB_PARTS) and {r["batch"] for r in rows} == {BATCH}
    for r in rows:
        for k in ("lane_steps_per_s", "compile_s", "us_per_lane_step"):
            assert math.isfinite(r[k]) and r[k] > 0, (r["variant"], k, r[k])
        assert r["us_per_lane_step"] == pytest.approx(1e6 / r["lane_steps_per_s"])
    assert rows[0]["finite"] and rows[0]["ms_per_physics_step"] == pytest.approx(  # of the batch
        BATCH * rows[0]["us_per_lane_step"] / 1e3 / robot.N_SUBSTEPS
    )
    assert rows[0]["us_over_previous"] == rows[0]["us_per_lane_step"]
    assert sum(r["us_over_previous"] for r in rows) == pytest.approx(rows[-1]["us_per_lane_step"])
    for a, b in zip(rows, rows[1:]):
        assert b["us_over_previous"] == pytest.approx(b["us_per_lane_step"] - a["us_per_lane_step"])
    assert out["header"]["physics_impl"] == impl and out["header"]["part"] == "attrib"
    printed = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith(f"| {BATCH} |")]
    assert len(printed) == 3
    for ln, r in zip(printed, rows):
        assert f"| {r['us_per_lane_step']:,.1f} ({r['us_over_previous']:+,.1f}) |" in ln, ln
    return out


def test_attrib_on_jax(tmp_path, capsys):
    assert "warp" not in _attrib(tmp_path, capsys, "jax")["header"]


def test_attrib_on_warp(tmp_path, capsys):
    why = _warp_unavailable()
    if why:
        pytest.skip(why)
    h = _attrib(tmp_path, capsys, "warp")["header"]
    assert h["warp"] and h["warp_graph_mode"]


@pytest.mark.parametrize(
    "part, why", [("options", "mjx.make_data inside jit"), ("learn", r"physics_impl = \"warp\" there")]
)
def test_a_part_warp_cannot_run_is_refused(part, why, capsys):
    with pytest.raises(SystemExit) as e:
        lv.main([part, "--impl", "warp"])
    assert e.value.code == 2
    assert f"{part} on --impl warp: " in capsys.readouterr().err
    args = argparse.Namespace(part=part, impl="warp", batches="1", steps=1, repeats=1, variants="", json=None)
    with pytest.raises(ValueError, match=why):  # run() itself never falls back to JAX
        lv.run(args)


def test_warp_missing_is_an_argparse_error(capsys):
    if not robot.warp_missing():
        pytest.skip("warp is importable here")
    with pytest.raises(SystemExit):
        lv.main(["attrib", *TINY, "--impl", "warp"])
    assert "physics_impl 'warp' cannot run here" in capsys.readouterr().err


def test_the_constraint_attributions_drop_their_rows():
    """options' constraint attributions: each switches off its rows of the model's 56 per lane
    (32 of the 8 sole contacts, 12 friction losses, 12 joint limits); the rows are those MJX
    allocates for the variant model (the count `options` reports as nefc)."""
    from mujoco import mjx

    mj, _ = robot.load_model()
    names = [
        "base (Newton, 2 it, 5 ls)",
        "frictionloss off (attribution)",
        "joint limits off (attribution)",
        "contacts off (attribution)",
    ]
    nefc = [
        int(mjx.make_data(mjx.put_model(lv.variant_model(mj, lv.OPTION_VARIANTS[n])))._impl.efc_J.shape[-2])
        for n in names
    ]
    assert nefc == [56, 44, 44, 24]
