"""`cpgjax report` on hand-written run directories: the versions and devices a run was made with,
the warnings for a resumed run and for invocations that differ, and axis labels on every figure
the product draws (analysis/, cpgjax/demo.py)."""

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from analysis import evaluations, online, progress, report, table1, table2
from cpgjax import batch, cli, demo

REPO = Path(__file__).resolve().parent.parent
VERSIONS = {
    "python": "3.11.7",
    "jax": "0.10.2",
    "jaxlib": "0.10.2",
    "mujoco": "3.3.7",
    "mujoco_mjx": "3.3.7",
    "numpy": "2.3.5",
    "optax": "0.2.6",
    "orbax_checkpoint": "0.11.28",
    "cpgjax": "0.1.0",
}
CPU = "Intel(R) Xeon(R) Platinum 8480+"
H100 = "NVIDIA H100 80GB HBM3"


def _entry(invocation: int, wall_s: float, chunks_run: int, **kw) -> dict:
    """A run.json entry of the current format (cpgjax/batch.py), CPU run unless kw says otherwise."""
    e = {
        "invocation": invocation,
        "started_utc": "2026-12-14T10:00:00+00:00",
        "wall_s": wall_s,
        "compile_s": 12.0,
        "chunk_steps": 500,
        "chunks_run": chunks_run,
        "steps_from": 0,
        "steps_to": 1000,
        "complete": False,
        "resumed_from": None,
        "argv": ["cpgjax", "sweep", "mini.toml"],
        "commit": "5896ee7",
        "backend": "cpu",
        "device": "cpu",
        "n_devices": 1,
        "bit_repeatable": True,
        "not_repeatable_because": None,
        "host": "vm",
        "python": "3.11.7",
        "jax": "0.10.2",
        "versions": dict(VERSIONS),
        "cpu": CPU,
        "gpu": None,
    }
    return {**e, **kw}


def _run_dir(d: Path, runs: list[dict] | None, progress_rows: str = "", turning: bool = False) -> Path:
    """A run directory of 2 straight lanes (and a turning one, R_desired 0.5 m) with 3 trials each,
    a policy snapshot per lane, run.json (unless None) and progress.csv (its rows, if any)."""
    d.mkdir(parents=True, exist_ok=True)
    base = {"reward.k_S": 1.0, "trial.success_trials": 2, "trial.walk_time": 1.2, "learner.dt": 0.016}
    lanes = [{"lane": i, "experiment": "kS1", "group": "kS1", "seed": i, "params": dict(base)} for i in (0, 1)]
    if turning:
        lanes.append(
            {
                "lane": 2,
                "experiment": "R0.5",
                "group": "R0.5",
                "seed": 2,
                "params": {**base, "env.mapper.R_desired": 0.5},
            }
        )
    (d / "sweep.json").write_text(json.dumps({"name": "mini", "description": "tiny", "lanes": lanes}))
    falls = {0: (1, 0, 0), 1: (1, 1, 0), 2: (0, 0, 1)}
    rows = [
        f"{ln['lane']},{t + 1},{100 * (t + 1)},{2.0 - f},1.2,0.3,{f},0,0.05,0.4\n"
        for ln in lanes
        for t, f in enumerate(falls[ln["lane"]])
    ]
    (d / "trials.csv").write_text(",".join(batch.TRIAL_COLUMNS) + "\n" + "".join(rows))
    (d / "lanes.json").write_text(
        json.dumps(
            [
                {
                    "lane": ln["lane"],
                    "trials": 3,
                    "stopped": ln["lane"] == 0,
                    "success_trial": 3 if ln["lane"] == 0 else None,
                }
                for ln in lanes
            ]
        )
    )
    g = np.linspace(-2.0, 2.0, 5)
    for ln in lanes:
        snap = d / "snapshots" / f"lane_{ln['lane']:03d}"
        snap.mkdir(parents=True, exist_ok=True)
        np.savez(
            snap / "last.npz", lane=ln["lane"], trial=3, grid_roll=g, grid_pitch=g, mu_grid=np.outer(g, np.ones(5))
        )
    if runs is not None:
        (d / "run.json").write_text(json.dumps(runs))
    if progress_rows:
        (d / "progress.csv").write_text(",".join(batch.PROGRESS_COLUMNS) + "\n" + progress_rows)
    return d


# invocation 0 killed at 67 s; 1 resumed from its checkpoint at chunk 2; 2 ran no chunk (on a GPU)
KILLED_AND_RESUMED = (
    "0,1,500,20.0,15.0,2,0,0,2\n0,2,1000,40.0,15.0,2,1,0,4\n0,3,1500,67.0,15.0,2,1,0,6\n"
    "1,3,1500,30.0,12.0,2,1,0,6\n1,4,2000,40.0,12.0,1,1,1,8\n"
)


def _report(d: Path, capsys) -> tuple[str, str]:
    assert report.run(argparse.Namespace(run_dir=str(d))) == 0
    return (d / "report.md").read_text(), capsys.readouterr().err


def test_report_names_versions_and_devices_and_warns_when_resumed_on_other_versions(tmp_path, capsys):
    runs = [
        {"invocation": 0, "killed": True, "wall_s": 67.0, "compile_s": 15.0, "steps_to": 1500},
        _entry(1, 55.0, 2, steps_from=1000, steps_to=2000, resumed_from=1000),
        _entry(
            2,
            10.0,
            0,
            steps_from=2000,
            steps_to=2000,
            resumed_from=2000,
            backend="gpu",
            device=H100,
            gpu=H100,
            jax="0.11.2",
            versions={**VERSIONS, "jax": "0.11.2", "jaxlib": "0.11.2"},
        ),
    ]
    text, err = _report(_run_dir(tmp_path, runs, KILLED_AND_RESUMED), capsys)
    assert (
        "Versions: jax 0.10.2 / 0.11.2, jaxlib 0.10.2 / 0.11.2, mujoco 3.3.7, mujoco-mjx 3.3.7, "
        "numpy 2.3.5, optax 0.2.6, orbax-checkpoint 0.11.28, python 3.11.7, cpgjax 0.1.0. "
        f"CPU: {CPU}; GPU: none / {H100}."
    ) in text
    resumed = "resumed run: 3 invocations of `cpgjax sweep` (1 killed)"
    differ = (
        f"the invocations differ in jax (0.10.2 / 0.11.2); jaxlib (0.10.2 / 0.11.2); "
        f"gpu (none / {H100}); backend (cpu / gpu); device (cpu / {H100}): this run's numbers are "
        "not a single-version result."
    )
    assert f"> **Warning**: {resumed}" in text and f"> **Warning**: {differ}" in text
    assert f"cpgjax report: warning: {tmp_path}: {resumed}" in err and f"{tmp_path}: {differ}" in err
    # the wall time is every invocation's, the killed one's from its progress rows
    assert "Wall time: 132 s, the sum over 3 invocations (1 killed), compile included" in text
    assert "| 0 | — | 67.000 | 15.0 | ?-1500 | — | not recorded | — | killed |" in text
    assert (
        f"| 2 | 2026-12-14T10:00:00 | 10.000 | 12.0 | 2000-2000 | gpu {H100} x1 | yes | 5896ee7 | at its cap |"
    ) in text


def test_an_old_run_json_reports_what_it_recorded(tmp_path, capsys):
    """reports/table1_cpu's run.json (written before run.json had versions, CPU and GPU): jax and
    python only, no GPU on the cpu backend, and its one entry resumed a run whose earlier
    invocations it does not record."""
    runs = json.loads((REPO / "reports" / "table1_cpu" / "run.json").read_text())
    text, err = _report(_run_dir(tmp_path, runs), capsys)
    assert (
        "Versions: jax 0.10.2, jaxlib not recorded, mujoco not recorded, mujoco-mjx not recorded, "
        "numpy not recorded, optax not recorded, orbax-checkpoint not recorded, python 3.11.7, "
        "cpgjax not recorded. CPU: not recorded; GPU: none."
    ) in text
    w = (
        "resumed run: 1 invocation of `cpgjax sweep` (0 killed); the first recorded one resumed from step "
        "330000: earlier invocations are not recorded and their wall time is missing from the total"
    )
    assert f"> **Warning**: {w}" in text and w in err
    assert "differ in" not in text
    assert "Wall time: 5 s, the sum over 1 invocation (0 killed), compile included (no progress.csv" in text
    # reports/table1_gpu's: 2 invocations on an H100, the GPU named by the device of the gpu backend
    runs = json.loads((REPO / "reports" / "table1_gpu" / "run.json").read_text())
    text, _ = _report(_run_dir(tmp_path / "gpu", runs), capsys)
    assert f"python 3.12.3, cpgjax not recorded. CPU: not recorded; GPU: {H100}." in text
    assert "> **Warning**: resumed run: 2 invocations of `cpgjax sweep` (0 killed); it equals" in text


def test_an_invocation_still_running_or_killed_before_its_next_start(tmp_path, capsys):
    """run.json's entry written when an invocation starts ("running"): its wall time is its progress rows'."""
    ended = ("wall_s", "compile_s", "chunks_run", "steps_to", "complete")  # written when it ends
    start = {k: v for k, v in _entry(1, 0.0, 0, resumed_from=1000).items() if k not in ended}
    runs = [_entry(0, 45.0, 2), {**start, "running": True}]
    d = _run_dir(tmp_path, runs, "0,1,500,20.0,12.0,2,0,0,2\n0,2,1000,40.0,12.0,2,1,0,4\n1,3,1500,25.0,11.0,1,1,1,6\n")
    text, _ = _report(d, capsys)
    assert ("> **Warning**: resumed run: 2 invocations of `cpgjax sweep` (0 killed, 1 still running or killed)") in text
    assert "Wall time: 70 s, the sum over 2 invocations" in text and "| still running, or killed |" in text


def test_one_invocation_gets_no_warning_and_a_directory_without_run_json_says_not_recorded(tmp_path, capsys):
    text, err = _report(
        _run_dir(tmp_path / "a", [_entry(0, 45.0, 2)], "0,1,500,20.0,12.0,2,0,0,2\n0,2,1000,40.0,12.0,1,1,1,4\n"),
        capsys,
    )
    assert f"CPU: {CPU}; GPU: none." in text and "Warning" not in text and "warning" not in err
    assert "Wall time: 45 s, the sum over 1 invocation (0 killed)" in text
    text, _ = _report(_run_dir(tmp_path / "b", None), capsys)
    assert "Versions, CPU and GPU: not recorded (no run.json entry)." in text


def test_table2_shows_the_provenance_of_a_turning_run(tmp_path, capsys):
    runs = [_entry(0, 55.0, 2), _entry(1, 10.0, 0, resumed_from=1000, commit="6000000")]
    text, _ = _report(_run_dir(tmp_path, runs, turning=True), capsys)
    t2 = (tmp_path / "table2.md").read_text()
    for md in (text, t2):
        assert f"CPU: {CPU}; GPU: none." in md and "Wall time: 65 s, the sum over 2 invocations" in md
        assert "> **Warning**: the invocations differ in commit (5896ee7 / 6000000)" in md


def test_compare_versions_of_two_run_directories(tmp_path):
    a = _run_dir(tmp_path / "a", [_entry(0, 5.0, 0)])
    b = _run_dir(tmp_path / "b", [_entry(0, 5.0, 0, gpu=H100, versions={**VERSIONS, "numpy": "2.4.0"})])
    assert progress.compare_versions(a, b) == {"numpy": (["2.3.5"], ["2.4.0"]), "gpu": (["none"], [H100])}
    assert progress.compare_versions(a, a) == {}
    old = _run_dir(tmp_path / "old", json.loads((REPO / "reports" / "table1_cpu" / "run.json").read_text()))
    diff = progress.compare_versions(old, a)
    assert diff["jaxlib"] == ([], ["0.10.2"]) and diff["cpu"] == ([], [CPU])
    assert "jax" not in diff and "gpu" not in diff and diff["commit"] == (["93f91e5"], ["5896ee7"])


@pytest.mark.parametrize(
    "name, text, why",
    [
        ("run.json", '[{"wall_s": 5.0,', "not valid JSON"),  # cut mid-write by an older writer
        ("run.json", '{"wall_s": 5.0}', "expected a JSON list of objects"),
        (
            "progress.csv",
            ",".join(batch.PROGRESS_COLUMNS) + "\n0,1,500,abc,1.0,2,0,0,2\n",
            "line 2: wall_s='abc' is not a number",
        ),
    ],
)
def test_a_bad_run_file_is_one_error_line_naming_it(tmp_path, capsys, name, text, why):
    d = _run_dir(tmp_path, None)
    (d / name).write_text(text)
    assert cli.main(["report", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cpgjax report: error: {d / name}: {why}") and err.count("\n") == 1
    assert not (d / "report.md").exists()


# ---------------------------------------------------------------- axis labels on every figure
def _unlabelled(fig) -> list[str]:
    """What lacks a label in a figure: an x or y axis of an axes that shows data, or a colorbar."""
    out = []
    for ax in fig.axes:
        if ax.get_label() == "<colorbar>":
            if not (ax.get_xlabel().strip() or ax.get_ylabel().strip()):
                out.append("a colorbar")
        elif ax.has_data():
            out += [
                f"{ax.get_title()!r}: {axis} axis"
                for axis, label in (("x", ax.get_xlabel()), ("y", ax.get_ylabel()))
                if not label.strip()
            ]
    return out


@pytest.fixture
def saved_figures(monkeypatch):
    """file name -> what lacks a label, for every figure saved while the test runs (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    saved, real = {}, Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        saved[Path(fname).name] = _unlabelled(self)
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return saved


def test_every_figure_labels_both_axes_of_every_panel_with_data(tmp_path, saved_figures):
    d = _run_dir(tmp_path / "run", [_entry(0, 5.0, 0)], turning=True)
    table1.write_report(d)  # fig9, fig9_lanes, fig10
    table2.write_report(d)  # fig15
    online.write_report(d)  # fig16 (straight lanes), fig17 (circle)
    for what in ("velocity", "stability", "slope", "transfer", "turning-paths"):
        res = evaluations.load(REPO / "reports" / "evaluations" / f"ref_{what}.json")
        evaluations.figure(res, tmp_path / f"eval_{what}.png")
    demo.oscillator_figures(tmp_path / "demo")  # fig4_entrainment, quad_phase
    assert set(saved_figures) == {
        "fig9.png",
        "fig9_lanes.png",
        "fig10.png",
        "fig15.png",
        "fig16.png",
        "fig17.png",
        "eval_velocity.png",
        "eval_stability.png",
        "eval_slope.png",
        "eval_transfer.png",
        "eval_turning-paths.png",
        "fig4_entrainment.png",
        "quad_phase.png",
    }
    assert {name: miss for name, miss in saved_figures.items() if miss} == {}
