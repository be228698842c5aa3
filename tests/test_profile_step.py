"""benchmarks/profile_step.py: the HLO source tables it reads, the parts it charges files to, and a
tiny traced run of the engine's chunk on the CPU whose time lands in the physics and controller
parts and adds up to the device-busy total.

It checks the split, not the speed (the suite compiles with jax_disable_most_optimizations,
tests/conftest.py).
"""

import json

import pytest

from conftest import load_benchmark

ps = load_benchmark("profile_step")

HLO = """HloModule jit__run_chunk

ENTRY %main {
  %p = f32[4]{0} parameter(0)
  %fusion.1 = f32[4]{0} fusion(%p), kind=kLoop, calls=%fc, metadata={op_name="jit(f)/mul" stack_frame_id=2}
  %add.7 = f32[4]{0} add(%p, %p), metadata={op_name="jit(f)/add" source_file="/x/cpgjax/learner.py" source_line=9}
  ROOT %copy.3 = f32[4]{0} copy(%add.7), metadata={op_name="jit(f)/copy" stack_frame_id=9}
}

FileNames
1 "/site/mujoco/mjx/_src/solver.py"
2 "/work/cpgjax/oscillator.py"

FunctionNames
1 "solve"
2 "step"

FileLocations
1 {file_name_id=1 function_name_id=1 line=10 end_line=10 column=1 end_column=2}
2 {file_name_id=2 function_name_id=2 line=20 end_line=20 column=1 end_column=2}

StackFrames
1 {file_location_id=1 parent_frame_id=1}
2 {file_location_id=2 parent_frame_id=1}
"""


def test_hlo_sources_reads_both_metadata_forms():
    src = ps.hlo_sources(HLO)
    assert src == {"fusion.1": "/work/cpgjax/oscillator.py", "add.7": "/x/cpgjax/learner.py"}


def test_part_of_charges_files_to_their_parts():
    assert ps.part_of("/site/mujoco/mjx/_src/solver.py") == "physics"
    assert ps.part_of("/site/mujoco/mjx/third_party/mujoco_warp/_src/forward.py") == "physics"
    assert ps.part_of("/w/cpgjax/oscillator.py") == "controller"
    assert ps.part_of("/w/cpgjax/ngnet.py") == "learner"
    assert ps.part_of("/w/cpgjax/trial.py") == "protocol"
    assert ps.part_of("/w/jax/_src/random.py") == "other"
    assert ps.part_of(None) == "other"


def test_split_sums_per_step():
    events = [("fusion.1", 6.0), ("add.7", 2.0), ("copy.3", 1.0), ("fusion.1", 4.0)]
    r = ps.split(events, ps.hlo_sources(HLO), steps=2)
    assert r["us_per_step"] == {"physics": 0.0, "controller": 5.0, "learner": 1.0, "protocol": 0.0, "other": 0.5}
    assert r["events_per_step"]["controller"] == 1.0 and r["busy_us_per_step"] == 6.5
    assert r["top_unattributed_us_per_step"] == {"copy.3": 0.5}


def test_traced_chunk_on_cpu(tmp_path, capsys):
    path = tmp_path / "profile.json"
    assert ps.main(["--batches", "3", "--steps", "40", "--repeats", "1", "--json", str(path)]) == 0
    (r,) = json.loads(path.read_text())["rows"]
    assert r["batch"] == 3 and r["steps"] == 40 and r["events"] > 0 and r["wall_us_per_step"] > 0
    u = r["us_per_step"]
    assert set(u) == set(ps.PARTS)
    # the MJX step and the CPG are found in the trace by their source files
    assert u["physics"] > 0 and u["controller"] > 0 and r["events_per_step"]["physics"] >= 1
    assert u["physics"] > u["controller"]
    assert abs(sum(u.values()) - r["busy_us_per_step"]) < 1e-6 * r["busy_us_per_step"]
    assert "| 3 |" in capsys.readouterr().out


def test_bad_arguments_are_refused(capsys):
    with pytest.raises(SystemExit):
        ps.main(["--steps", "0"])
    assert "--steps and --repeats must be >= 1" in capsys.readouterr().err
