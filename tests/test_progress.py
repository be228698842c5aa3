"""analysis/progress.py: wall time of a run directory across invocations, and the protocol time
(every lane that succeeded has met its stop rule), from a hand-written progress.csv."""
import pytest

from analysis import progress
from cpgjax import batch

HEAD = ",".join(batch.PROGRESS_COLUMNS) + "\n"
# invocation, chunk, step, wall_s, compile_s, running, succeeded, succeeded_stopped, trials
ROWS = """0,1,500,40.0,35.0,4,0,0,10
0,2,1000,42.0,35.0,4,1,0,20
0,3,1500,44.0,35.0,3,2,1,30
1,3,1500,20.0,15.0,3,2,1,30
1,4,2000,22.0,15.0,2,2,2,40
1,5,2500,24.0,15.0,1,3,2,50
1,6,3000,26.0,15.0,1,3,3,60
"""


def _write(tmp_path, text):
    (tmp_path / "progress.csv").write_text(HEAD + text)
    return tmp_path


def test_wall_time_adds_invocations_and_protocol_waits_for_the_last_success(tmp_path):
    d = _write(tmp_path, ROWS)
    rows = progress.read(d)
    assert [r["wall_total_s"] for r in rows] == [40, 42, 44, 64, 66, 68, 70]
    m = progress.milestones(rows, 4)
    assert m["first_success_s"] == 42 and m["wall_total_s"] == 70 and m["all_stopped_s"] is None
    # at 66 s the two successes so far had stopped, but a third came later: 70 s, one lane running
    assert m["protocol"] == {"wall_s": 70, "step": 3000, "succeeded": 3, "running": 1}
    text = "\n".join(progress.markdown(d, 4))
    assert "at 70 s (step 3000)" in text and "1 lanes without a success" in text


def test_a_cut_run_with_a_succeeded_lane_still_running_has_no_protocol_time(tmp_path):
    d = _write(tmp_path, "\n".join(ROWS.splitlines()[:-1]) + "\n")
    m = progress.milestones(progress.read(d), 4)
    assert m["protocol"] is None and m["succeeded_running"] == 1
    assert "Protocol time not reached: 1 succeeded" in "\n".join(progress.markdown(d, 4))


@pytest.mark.parametrize("text", ["", None])
def test_no_progress_file_gives_no_lines(tmp_path, text):
    if text is not None:
        (tmp_path / "progress.csv").write_text(HEAD)
    assert progress.markdown(tmp_path, 3) == []
