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


def _trials(falls):
    """Logged trials of one lane: trial k ends at step 100 k; falls[k] is 1 where it fell."""
    return [{"trial": k + 1, "step": 100 * (k + 1), "fell": f} for k, f in enumerate(falls)]


def test_stop_bounds_follow_the_rules_and_bound_an_open_lane():
    # success (3 fall-free in a row) at the 4th trial, then 2 more trials: stops at the 6th
    assert progress.stop_bounds(_trials([1, 0, 0, 0, 1, 0, 1]), 3, 2, 10, 50) == ("success", 600, 600)
    # no success within 4 trials: gives up at the 4th
    assert progress.stop_bounds(_trials([1, 0, 1, 0, 1]), 3, 2, 4, 50) == ("give up", 400, 400)
    # succeeded at the 3rd, 1 of 2 confirming trials logged: at most 1 more trial of 50 steps
    assert progress.stop_bounds(_trials([0, 0, 0, 1]), 3, 2, 10, 50) == ("open", 400, 450)
    # no success in 2 logged trials, give up at 10: the worst end is a success at the 10th + 2
    assert progress.stop_bounds(_trials([1, 1]), 3, 2, 10, 50) == ("open", 200, 200 + 10 * 50)
    assert progress.stop_bounds(_trials([1, 1]), 3, 2, 10, 50, diverged=True) == ("diverged", 200, 200)


def test_trial_steps_max_is_reset_to_switch_plus_walk():
    p = {
        "env.robot.settle_time": 0.3,
        "env.robot.ramp_time": 1.0,
        "trial.switch_max": 4.0,
        "trial.walk_time": 20.0,
        "learner.dt": 0.016,
    }
    assert progress.trial_steps_max(p) == 1582  # 25.3 s / 16 ms = 1581.25


def test_bounds_markdown_of_a_run_directory_and_the_cli(tmp_path, capsys):
    import json

    p = {
        "env.robot.settle_time": 0.3,
        "env.robot.ramp_time": 1.0,
        "trial.switch_max": 4.0,
        "trial.walk_time": 20.0,
        "learner.dt": 0.016,
        "trial.success_trials": 3,
    }
    lanes = [
        {
            "lane": i,
            "experiment": "kS1",
            "group": "kS1",
            "seed": i,
            "params": {**p, "reward.k_S": 1.0, "learner.rate_scale": r},
        }
        for i, r in enumerate((0.1, 0.1, 1.0))
    ]
    (tmp_path / "sweep.json").write_text(json.dumps({"lanes": lanes}))
    rows = [(0, _trials([0, 0, 0, 0, 0])), (1, _trials([1, 1])), (2, _trials([1] * 9))]
    (tmp_path / "trials.csv").write_text(
        "lane,trial,step,return,length,switch_time,fell,nan,speed,sigma\n"
        + "".join(f"{lane},{r['trial']},{r['step']},0,1,3,{r['fell']},0,0,0.3\n" for lane, rs in rows for r in rs)
    )
    text = progress.bounds_markdown(tmp_path, 2, 4, {"learner.rate_scale": 0.1}, (200.0,))
    # lane 0: success at trial 3, stops at 5 (step 500); lane 1: open, at most (4 + 2 - 2) more trials
    assert "open 1, success 1" in text and "at least 500, at most 6,528" in text
    assert "At 200 lane-steps/s (100 steps/s per lane): 5-65 s." in text
    assert progress.main([str(tmp_path), "--after", "2", "--give-up", "4", "--where", "learner.rate_scale=0.1"]) == 0
    assert "2 lanes of" in capsys.readouterr().out
    assert progress.main([str(tmp_path), "--where", "learner.rate_scale=0.5"]) == 2
    assert "no lane has the params" in capsys.readouterr().err
    assert progress.main([str(tmp_path / "missing")]) == 2
    for bad in ("learner.rate_scale", "learner.rate_scale=abc"):
        with pytest.raises(SystemExit):
            progress.main([str(tmp_path), "--where", bad])
        assert "expected KEY=NUMBER" in capsys.readouterr().err


# ---------------------------------------------------------------- wall time, killed and resumed
def _dir(tmp_path, rows: str, runs: list[dict]):
    import json

    (tmp_path / "run.json").write_text(json.dumps(runs))
    return _write(tmp_path, rows)


def test_a_killed_invocation_counts_and_an_entry_gives_its_own_wall_time(tmp_path):
    # invocation 0 was killed (kill -9) at its last progress row, 67 s in: its entry is the one rebuilt
    # from that row; invocation 1 resumed from the checkpoint at chunk 2 and ended 15 s after its last
    # chunk (final checkpoint, evaluation), which its run.json wall_s holds
    rows = (
        "0,1,500,20.0,15.0,4,0,0,10\n0,2,1000,40.0,15.0,4,1,0,20\n0,3,1500,67.0,15.0,4,1,0,30\n"
        "1,3,1500,30.0,12.0,4,1,0,30\n1,4,2000,40.0,12.0,3,1,1,40\n"
    )
    d = _dir(
        tmp_path,
        rows,
        [
            {"invocation": 0, "killed": True, "wall_s": 67.0, "compile_s": 15.0, "steps_to": 1500},
            {
                "invocation": 1,
                "wall_s": 55.0,
                "compile_s": 12.0,
                "chunks_run": 2,
                "steps_from": 1000,
                "steps_to": 2000,
                "complete": False,
            },
        ],
    )
    assert [r["wall_total_s"] for r in progress.read(d)] == [20, 40, 67, 97, 107]
    text = "\n".join(progress.markdown(d, 4))
    assert "Wall time: 122 s, the sum over 2 invocations (1 killed)" in text
    assert "first success at 40 s" in text and "had met its stop rule at 107 s (step 2000)" in text
    invs = progress.invocations(d)
    assert [(i["number"], i["wall_s"], i["killed"]) for i in invs] == [(0, 67.0, True), (1, 55.0, False)]


@pytest.mark.parametrize(
    "rows, walls, totals",
    [
        # killed at 67 s; the resumed invocation reused number 0 and started its wall clock again at 0
        (
            "0,1,500,20.0,15.0,4,0,0,10\n0,2,1000,40.0,15.0,4,1,0,20\n0,3,1500,67.0,15.0,4,1,0,30\n"
            "0,3,1500,30.0,12.0,4,1,0,30\n0,4,2000,40.0,12.0,3,1,1,40\n",
            [67.0, 41.0],
            [20, 40, 67, 97, 107],
        ),
        # killed after its first chunk (no checkpoint yet): the resumed one's first chunk came later on its
        # own clock (65 s > 63 s), but its chunk count started again at 1
        (
            "0,1,500,63.0,60.0,4,0,0,10\n0,1,500,65.0,62.0,4,0,0,10\n0,2,1000,67.0,62.0,4,1,0,20\n",
            [63.0, 41.0],
            [63, 128, 130],
        ),
    ],
)
def test_an_old_progress_file_with_a_reused_invocation_number(tmp_path, rows, walls, totals):
    """Before run.json recorded killed invocations, the one resuming a killed one reused its number;
    its run.json entry (no `invocation` key) holds its own wall time only."""
    d = _dir(tmp_path, rows, [{"wall_s": 41.0, "compile_s": 12.0, "chunks_run": 2}])
    assert [r["wall_total_s"] for r in progress.read(d)] == totals
    assert f"Wall time: {sum(walls):.0f} s, the sum over 2 invocations (1 killed)" in "\n".join(progress.markdown(d, 4))
    invs = progress.invocations(d)
    assert [(i["number"], i["wall_s"], i["killed"]) for i in invs] == [(0, walls[0], True), (0, walls[1], False)]


def test_an_invocation_that_ran_no_chunk_adds_its_wall_time(tmp_path):
    # a second invocation on a run that had stopped at its cap: no progress rows, 5 s (restore, report)
    d = _dir(
        tmp_path,
        "0,1,500,20.0,15.0,4,0,0,10\n0,2,1000,40.0,15.0,4,1,0,20\n",
        [{"wall_s": 48.0, "chunks_run": 2}, {"wall_s": 5.0, "chunks_run": 0, "resumed_from": 1000}],
    )
    assert "Wall time: 53 s, the sum over 2 invocations (0 killed)" in "\n".join(progress.markdown(d, 4))
    invs = progress.invocations(d)
    assert [(len(i["rows"]), i["wall_s"], i["killed"]) for i in invs] == [(2, 48.0, False), (0, 5.0, False)]
