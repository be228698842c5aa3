"""Evaluations (cpgjax/evaluate.py): host-side analysis on synthetic data with known answers, and
each evaluation's batched MJX code path on a tiny setting with the reference policy.

Every simulation here is a batch of 3 lanes, so one compiled rollout program serves all of them
(and the proxy: same model shapes)."""

import numpy as np
import pytest

from cpgjax import evaluate as ev
from cpgjax import ngnet, proxy, robot

L = 3  # lanes of every simulated batch in this file (one compile)


def _rendered(res, tmp_path):
    """The figure and table of analysis/evaluations.py render from the JSON form of `res`."""
    import json

    from analysis import evaluations as figs

    res = json.loads(json.dumps(res))
    png = figs.figure(res, tmp_path / f"{res['what']}.png")
    assert png.stat().st_size > 5000
    return figs.markdown(res)


@pytest.fixture(scope="module")
def models():
    return robot.load_model()


@pytest.fixture(scope="module")
def ref2():
    return ev.reference_policy(2.0)


# ------------------------------------------------------------------ synthetic, exact
def test_return_map_of_a_known_sequence():
    rng = np.random.default_rng(1)
    d_star, lam = 0.0547, -0.0101
    d_n = d_star + rng.uniform(-0.03, 0.03, 50)
    d_n1 = d_star + lam * (d_n - d_star)
    r = ev.return_map_eigenvalue(d_n, d_n1, d_star)
    assert r["n"] == 50
    np.testing.assert_allclose([r["eigenvalue"], r["slope_free"]], [lam, lam], rtol=1e-9)
    np.testing.assert_allclose(r["intercept_free"], 0.0, atol=1e-12)
    # an offset of the next step: the free line keeps the slope, the one through d* does not
    r2 = ev.return_map_eigenvalue(d_n, d_n1 + 0.002, d_star)
    np.testing.assert_allclose([r2["slope_free"], r2["intercept_free"]], [lam, 0.002], rtol=1e-9)
    x = d_n - d_star
    np.testing.assert_allclose(r2["eigenvalue"], lam + 0.002 * x.sum() / (x @ x), rtol=1e-9)
    assert abs(r2["eigenvalue"] - lam) > 0.005


def test_walked_distance_along_a_turning_path():
    """3 m along a circle of R 0.3 m at 0.1 m/s (with a gait's sway) is reached after about 30 s;
    stepping in place with the same sway is not; along floor x the circle never gets there."""
    dt, T = 0.016, 3000  # 48 s
    t = dt * np.arange(1, T + 1)
    sway = 0.02 * np.sin(2 * np.pi * t / ev.PATH_SAMPLE)  # one sway cycle per gait cycle
    th = 0.1 * t / 0.3
    circle = np.stack([0.3 * np.sin(th), -0.3 * (1 - np.cos(th)) + sway, 0 * t], -1)
    in_place = np.stack([0 * t, sway, 0 * t], -1)
    pel = np.stack([circle, in_place])
    z = np.zeros((2, T))
    tr = ev.Trace(
        t=np.stack([t, t]),
        com=pel,
        pelvis=pel,
        yaw=z,
        soles=np.zeros((2, T, 2, 3)),
        f_z=np.zeros((2, T, 2)),
        fell=np.zeros((2, T), bool),
        v_x=z,
        v_x_stance=z,
        h1=z,
        a5=z,
        perturbing=np.zeros((2, T), bool),
        qpos=np.zeros((2, T, 1)),
        roll=z,
        dqz=z,
        dqx=z,
    )
    ok, tt = ev.walks_distance(tr, 0.0, 3.0, along_path=True)
    assert ok.tolist() == [True, False]
    assert 29.0 < tt[0] < 31.5  # the chords of 0.8 s samples are a little shorter than the arc
    assert ev.path_length_after(tr, 0.0)[1, -1] < 0.05
    ok_x, _ = ev.walks_distance(tr, 0.0, 3.0)
    assert not ok_x.any()
    # a fall before the distance: not walked
    tr2 = tr._replace(fell=np.stack([t > 20.0, t > 20.0]))
    assert not ev.walks_distance(tr2, 0.0, 3.0, along_path=True)[0].any()


def test_fit_circle_exact_and_noisy():
    th = np.linspace(0.0, 1.5, 80)  # a quarter circle of a right turn from (0, 0) heading +x
    R = 0.5
    xy = np.stack([R * np.sin(th), -R + R * np.cos(th)], -1)
    f = ev.fit_circle(xy)
    np.testing.assert_allclose(f["radius"], R, rtol=1e-9)
    np.testing.assert_allclose(f["centre"], [0.0, -R], atol=1e-9)
    noisy = xy + np.random.default_rng(0).normal(0, 0.005, xy.shape)
    assert abs(ev.fit_circle(noisy)["radius"] - R) < 0.02


def test_reference_policy_is_k_times_roll_rate():
    pol = ev.reference_policy(2.0)
    x = np.array([[0.6, -1.0], [0.6, 1.0], [-0.3, 0.0], [0.0, 0.5], [1.5, -1.5]], np.float32)
    mu = np.asarray(ngnet.policy_mean(pol.w_mu, ngnet.basis(pol.net, x)))
    np.testing.assert_allclose(mu, 2.0 * x[:, 0], atol=0.02)  # flat in pitch rate
    assert pol.meta["fit_rms"] < 0.01 and pol.w_mu.shape == (225,)
    np.testing.assert_allclose(ev.reference_policy(0.5).w_mu, pol.w_mu / 4, rtol=1e-4, atol=1e-6)


def _trace(f_l, soles, yaw):
    T = len(f_l)
    z = np.zeros((1, T))
    f_z = np.stack([f_l, np.full(T, 30.0)], -1)[None]
    return ev.Trace(
        t=np.arange(1, T + 1)[None] * robot.LEARN_DT,
        com=np.zeros((1, T, 3)),
        pelvis=np.zeros((1, T, 3)),
        yaw=np.full((1, T), yaw),
        soles=soles[None],
        f_z=f_z,
        fell=np.zeros((1, T), bool),
        v_x=z,
        v_x_stance=z,
        h1=z,
        a5=z,
        perturbing=np.zeros((1, T), bool),
        qpos=np.zeros((1, T, 1)),
        roll=z,
        dqz=z,
        dqx=z,
    )


def test_touchdown_and_step_length_definition():
    mg = 70.0  # threshold 7 N
    f_l = np.array([30, 30, 0, 0, 0, 0, 0, 0, 0, 20, 30, 0, 10, 0, 0, 0, 0, 0, 0, 0, 9, 30], float)
    # left touchdowns: index 9 (after 7 steps = 0.112 s below) and 20 (after 7 below); not 12 (1 below)
    T = len(f_l)
    soles = np.zeros((T, 2, 3))
    soles[:, 0, 0], soles[:, 1, 0] = 0.05, 0.01  # left 4 cm ahead in x
    tr = _trace(f_l, soles, 0.0)
    td = ev.left_touchdowns(tr, 0, mg)
    np.testing.assert_array_equal(td, [9, 20])
    np.testing.assert_allclose(ev.step_length(tr, 0, td), [0.04, 0.04], atol=1e-12)
    # heading 90 deg (walking along +y): the x offset is lateral, the step length is the y offset
    soles2 = np.zeros((T, 2, 3))
    soles2[:, 0, :2], soles2[:, 1, :2] = (0.02, 0.07), (-0.02, 0.02)
    np.testing.assert_allclose(ev.step_length(_trace(f_l, soles2, np.pi / 2), 0, td), [0.05, 0.05], atol=1e-12)


# ------------------------------------------------------------------ simulated, 3 lanes each
def test_velocity_rises_with_the_gain(models, tmp_path):
    _, model = models
    res = ev.evaluate_velocity(model, [ev.reference_policy(k) for k in (0.25, 1.0, 2.0)])
    v = [r["speed"] for r in res["rows"]]
    assert all(r["fell_at"] is None for r in res["rows"]), res["rows"]
    assert v[0] < v[1] < v[2], v
    np.testing.assert_allclose(v, [0.085, 0.112, 0.125], atol=0.01)
    assert res["fit"]["slope"] > 0.01
    assert "| reference k=1 | 1 | 0.1" in _rendered(res, tmp_path)


def test_slope_level_ground_walks_steep_falls(models, ref2, tmp_path):
    _, model = models
    res = ev.evaluate_slopes(model, ref2, slopes_deg=(-12, 0, 12), seeds=1, distance=1.0, max_walk_time=15.0)
    walked = {r["slope_deg"]: r["walked"] for r in res["rows"]}
    assert walked == {-12: 0, 0: 1, 12: 0}, res["rows"]
    assert res["range_deg"] == [0, 0]
    assert "+0 to +0 deg" in _rendered(res, tmp_path)


def test_stability_perturbation_changes_the_step(models, ref2, tmp_path):
    _, model = models
    res = ev.evaluate_stability(model, ref2, n_perturb=L, seed=3, start_range=(4.0, 5.0))
    assert res["n"] == L and res["n_fell"] == 0
    p = sorted(res["pairs"], key=lambda q: q["scale"])
    dn = np.array([q["d_n"] for q in p])
    # the fixed point: the nominal step length of this gait
    np.testing.assert_allclose(res["d_star"], 0.0547, atol=0.001)
    # a smaller scale of the target (q5 - q6) gives a shorter perturbed step ...
    assert np.all(np.diff(dn) > 0), p
    # ... and the next, unperturbed step is back near d* (|eigenvalue| < 1)
    d_n1 = np.array([q["d_n1"] for q in p])
    assert np.all(np.abs(d_n1 - res["d_star"]) < np.abs(dn - res["d_star"]) + 1e-4), p
    assert abs(res["eigenvalue"]) < 0.5
    assert "| 3 / 0 / 0 | 50 |" in _rendered(res, tmp_path)


def test_turning_paths_curve_right_with_the_desired_radius(models, ref2, tmp_path):
    _, model = models
    res = ev.evaluate_turning(model, [ev.with_radius(ref2, R) for R in (0.3, 0.5, 1.0)], duration_after_switch=14.0)
    for r in res["rows"]:
        assert r["fell_at"] is None and r["turn"] == "right", r
        # measured (20 s): 0.35, 0.58, 1.11 m: 10-20 % wider than R_desired
        assert r["R_desired"] < r["radius"] < 1.25 * r["R_desired"], (r["R_desired"], r["radius"])
    assert "| 0.5 | 0.5" in _rendered(res, tmp_path)


def test_turning_figure_draws_every_path(tmp_path):
    """Fig. 14 draws all its paths: a 7th path far from the others changes the image."""
    from analysis import evaluations as figs

    th = np.linspace(0, 6, 50)

    def row(R, dx):
        path = np.stack([dx + R * np.sin(th), -R + R * np.cos(th)], 1)
        return {"R_desired": R, "radius": R, "path": path.tolist()}

    base = {"what": "turning-paths", "rows": [row(0.3, 0.0)] * 6}
    far = {"what": "turning-paths", "rows": base["rows"] + [row(0.3, 2.0)]}
    a, b = figs.figure(base, tmp_path / "a.png"), figs.figure(far, tmp_path / "b.png")
    assert a.read_bytes() != b.read_bytes()


def test_transfer_reports_the_first_policy_walking_on_the_proxy(models, tmp_path):
    mj, _ = models
    series = [ev.reference_policy(k) for k in (0.0, 0.5, 2.0)]  # a5 = 0 walks backward and falls
    res = ev.evaluate_transfer(mj, {"series": series}, proxy.proxy_params(), distance=1.0, max_walk_time=15.0)
    e = res["experiments"]["series"]
    assert [q["walked"] for q in e["policies"]] == [False, True, True], e
    assert e["first"] == 1 and e["first_label"] == "reference k=0.5"
    assert "| series | xoo | reference k=0.5 |" in _rendered(res, tmp_path)


# ------------------------------------------------------------------ Table 2 from run-directory files
def test_table2_from_run_directory_files(tmp_path):
    """analysis/table2.py on a run directory holding the real resolved turning sweep and a hand-written
    per-trial log in cpgjax/batch.py's format: the counts and means it must report are known."""
    import csv
    import json

    from analysis import rundata, table2
    from cpgjax import sweep

    sw = sweep.load("sweeps/table2_turning.toml")
    (tmp_path / "sweep.json").write_text(json.dumps(sweep.resolved(sw)))
    cols = ("lane", "trial", "step", "return", "length", "switch_time", "fell", "nan", "speed", "sigma")
    falls = {0: [0] * 20, 1: [1] * 5 + [0] * 20, 15: [1] * 10 + [0] * 20}  # successes at 20, 25, 30
    with open(tmp_path / "trials.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for lane in range(45):
            for i, fell in enumerate(falls.get(lane, [1, 1])):
                w.writerow([lane, i + 1, 100 * (i + 1), 1.0, 20.0, 3.0, fell, 0, 0.1, 0.5])
    snap = tmp_path / "snapshots" / "lane_000"
    snap.mkdir(parents=True)
    g = np.linspace(-2, 2, 5)
    np.savez(snap / "final.npz", trial=20, grid_roll=g, grid_pitch=g, mu_grid=np.outer(g, np.ones(5)))
    transfer = {
        "experiments": {
            "lane 0 (R0.3)": {"first": 2, "first_trial": 100},
            "lane 1 (R0.3)": {"first": None, "first_trial": None},
        }
    }
    (tmp_path / "transfer.json").write_text(json.dumps(transfer))
    res = table2.turning_results(rundata.load_run(tmp_path))
    assert len(res) == 45 and sorted({r["R_desired"] for r in res}) == [0.3, 0.5, 1.0]
    ok = {r["lane"]: r["success_trial"] for r in res if r["success_trial"] is not None}
    assert ok == {0: 20, 1: 25, 15: 30}
    md = table2.write_report(tmp_path, tmp_path / "transfer.json").read_text()
    rows = {line.split("|")[1].strip(): line for line in md.splitlines() if " 15 / 15 |" in line}
    assert "| 2 [0.04, 0.38] |" in rows["0.3"] and "| 22 [-9, 54] |" in rows["0.3"], rows["0.3"]
    assert "| 5 (820) | 1 of 2 (100) |" in rows["0.3"], rows["0.3"]
    assert "| 1 [0.01, 0.30] |" in rows["0.5"] and "| 30 |" in rows["0.5"], rows["0.5"]
    assert "| 0 [0.00, 0.20] |" in rows["1"], rows["1"]
    assert "| 3 (7 %)" in md and (tmp_path / "fig15.png").stat().st_size > 1000


def test_exported_policy_file_is_an_evaluation_input(tmp_path):
    """A cpgjax-policy file (cpgjax/policy.py) loads as a Policy with its weights, env and k_S, so
    every evaluation runs unchanged on learned policies; here the file holds the reference weights."""
    from cpgjax import export, learner, sweep

    sw = sweep.parse(
        '[sweep]\nname = "t"\n[[experiment]]\nname = "R05"\nreward.k_S = 10.0\n'
        "env.mapper.R_desired = 0.5\nenv.mapper.lateral_correction = 0.0\n"
    )
    lp = sw.params[0]
    ref = ev.reference_policy(2.0, net=lp.net, env=lp.env)
    state = learner.init(lp.net.centres.shape[0], 0.0)._replace(w_mu=ref.w_mu)
    path = export.export_policy(tmp_path / "p.npz", state, lp, {"lane": 0, "experiment": "R05", "trial": 150})
    pol = ev.policy_from_file(path)
    np.testing.assert_array_equal(pol.w_mu, ref.w_mu)
    assert pol.meta["k_S"] == 10.0 and pol.meta["R_desired"] == 0.5 and pol.meta["trial"] == 150
    assert float(pol.env.mapper.R_desired) == 0.5 and float(pol.env.feedback.h_ER) == 0.2


def test_transfer_by_group_counts_experiments():
    from analysis import evaluations as figs

    sweep = {"lanes": [{"lane": i, "params": {"reward.k_S": k}} for i, k in enumerate([1.0, 1.0, 10.0])]}
    transfer = {
        "experiments": {
            "lane 0 (kS1)": {"first": 1, "first_trial": 100},
            "lane 1 (kS1)": {"first": 0, "first_trial": 50},
            "lane 2 (kS10)": {"first": None, "first_trial": None},
        }
    }
    md = figs.transfer_by_group(transfer, sweep, paper={1.0: (3, 1600), 10.0: (5, 460)})
    assert "| 1 | 2 | 2 | 75 | 3 (1,600) |" in md and "| 10 | 1 | 0 | — | 5 (460) |" in md
    assert "| **all** | 3 | 2 | 75 | |" in md
