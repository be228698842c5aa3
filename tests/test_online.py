"""analysis/online.py (Figs 16-17) on a run directory with the real resolved sweeps/proxy_online.toml
and a hand-written trial log whose first/last-20 means and falls are known."""

import csv
import json

from analysis import online, rundata
from cpgjax import sweep


def test_online_report_from_run_directory_files(tmp_path):
    sw = sweep.load("sweeps/proxy_online.toml")
    (tmp_path / "sweep.json").write_text(json.dumps(sweep.resolved(sw)))
    cols = ("lane", "trial", "step", "return", "length", "switch_time", "fell", "nan", "speed", "sigma")
    with open(tmp_path / "trials.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for lane in range(10):
            for i in range(50):  # return rises 0 -> 49 (lane 0) or stays 5; first 20 trials fall
                ret = float(i) if lane == 0 else 5.0
                w.writerow([lane, i + 1, 100 * (i + 1), ret, 20.0, 3.0, int(i < 20), 0, 0.1, 0.5])
    rows = {r["lane"]: r for r in online.lane_rows(rundata.load_run(tmp_path))}
    assert rows[0]["first_mean"] == 9.5 and rows[0]["last_mean"] == 39.5  # means of 0..19, 30..49
    assert (rows[0]["first_falls"], rows[0]["last_falls"]) == (20, 0)
    assert rows[7]["first_mean"] == rows[7]["last_mean"] == 5.0 and rows[7]["R_desired"] == 0.3
    md = online.write_report(tmp_path).read_text()
    assert "| 0 | straight | 3000 | 50 | 9.500 | 39.500 | +30.000 | 20 | 0 |" in md
    assert "| 5 | circle_R0.3 | 3005 | 50 | 5.000 | 5.000 | +0.000 | 20 | 0 |" in md
    for f in ("fig16.png", "fig17.png"):
        assert (tmp_path / f).stat().st_size > 5000
