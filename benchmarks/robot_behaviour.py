"""Behaviour of the QRIO-like model under the CPG: the full-length runs behind reports/robot.md.

Each experiment is ONE vmapped batch of lanes that differ only in their parameters (one compile),
run on CPU MJX from `robot.reset`'s standing start:

  stepping  stepping in place (A_x = 0, a5 = 0, eq 14 reflexes) for a grid of (h_ER, h_VSR)
  a5zero    the full walking pattern (A_x = 0.015) with a5 = 0
  walking   the start-up controller (cpgjax.startup) at several k5
  slope     the start-up controller (k5 = 1) on slopes from -6 to +6 deg
  push      stepping in place, lateral pushes of given impulses at random times (phases)
  pushcmp   the same pushes with the reflexes of eq 14 switched off, one term and both
  pushwalk  lateral pushes while walking with the start-up controller (k5 = 1)
  variants  stepping in place on model variants (wider sole, heavier legs)
  options   physics timestep / solver iterations: behaviour and cost (model variants)
  limits    stepping, walking (k5 = 1) and the learner's trials (Table 1's lanes): how close the
            leg joints come to their ranges, i.e. whether the 12 joint-limit constraint rows ever
            engage (levers.py options)

    .venv/bin/python benchmarks/robot_behaviour.py stepping --duration 20
    .venv/bin/python benchmarks/robot_behaviour.py all --duration 20 --json runs/robot_behaviour.json

Prints one markdown table per experiment (the numbers quoted in reports/robot.md).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import oscillator as osc
from cpgjax import robot, startup

SETTLED = 5.0  # s, metrics use t >= SETTLED (after the settle, the CPG ramp and the transient)


def stack(items):
    """Stack a list of equal-structure NamedTuples into per-lane arrays."""
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *items)


def sole_geoms(m):
    return [[m.geom(f"sole_{s}_{c}").id for c in ("fl", "fr", "bl", "br")] for s in ("l", "r")]


def joint_margin(m):
    """f(qpos) -> (12,) rad each leg hinge lies inside its range (<= 0: its limit row engages)."""
    lo, hi = jnp.asarray(m.jnt_range[1:, 0]), jnp.asarray(m.jnt_range[1:, 1])  # the 12 leg hinges
    adr = jnp.asarray(m.jnt_qposadr[1:])  # their qpos entries (joint 0 is the free joint)
    return lambda qpos: jnp.minimum(qpos[..., adr] - lo, hi - qpos[..., adr])


def rollout(mx, m, P, S, n_steps, push_t=None, push_f=None, push_dur=0.016, timed=False, physics=robot.NOMINAL):
    """Run lanes (params P, start-up params S: a5 = startup_a5) for n_steps learning steps.

    push_t (L,) s and push_f (L, 3) N: a force on the pelvis COM (floor frame) during
    [push_t, push_t + push_dur). Returns (numpy traces, each (L, n_steps, ...), wall seconds):
    the wall time includes the compile unless `timed`, which runs twice and times the second run.
    physics: the robot.Physics `mx` was built with.
    """
    L = jax.tree.leaves(P)[0].shape[0]
    if push_t is None:
        push_t, push_f = jnp.full((L,), 1e9), jnp.zeros((L, 3))
    geoms = jnp.array(sole_geoms(m))
    radius = float(m.geom_size[int(geoms[0, 0]), 0])
    margin = joint_margin(m)

    def lane(p, s_par, pt, pf, key):
        st = robot.reset(mx, p, key)

        def body(st, _):
            a5 = startup.startup_a5(s_par, p.feedback, st.obs)
            on = (st.t >= pt) & (st.t < pt + push_dur)
            xfrc = jnp.zeros_like(st.data.xfrc_applied).at[robot.PELVIS_BODY, :3].set(jnp.where(on, pf, 0.0))
            st = st._replace(data=st.data.replace(xfrc_applied=xfrc))
            st = robot.step(mx, p, st, a5, physics)
            q = st.data.qpos
            yaw = jnp.arctan2(2 * (q[3] * q[6] + q[4] * q[5]), 1 - 2 * (q[5] ** 2 + q[6] ** 2))
            bottom = st.data.geom_xpos[geoms, 2].min(-1) - radius  # (2,) lowest sphere bottom per foot
            rec = dict(
                t=st.t,
                h1=st.h1,
                roll=st.theta_roll,
                fz=st.f_z,
                obs=st.obs,
                v_x=st.v_x,
                xy=q[:2],
                yaw=yaw,
                dqz=osc.pair_output(st.cpg),
                dqx=osc.quad_outputs(st.cpg)[1],
                clear=bottom,
                fell=st.fell,
                nan=st.nan,
                a5=a5,
                tau=jnp.abs(st.data.actuator_force).max(),
                margin=margin(q),
            )
            return st, rec

        return jax.lax.scan(body, st, None, length=n_steps)[1]

    keys = jax.random.split(jax.random.PRNGKey(0), L)
    f = jax.jit(jax.vmap(lane))
    if timed:
        jax.block_until_ready(f(P, S, push_t, push_f, keys))
    t0 = time.time()
    tr = f(P, S, push_t, push_f, keys)
    jax.block_until_ready(tr)
    wall = time.time() - t0
    return jax.tree.map(np.asarray, tr), wall


def metrics(tr, i, t_from=SETTLED):
    """Scalar behaviour metrics of lane i (see reports/robot.md for definitions)."""
    t = tr["t"][i]
    fell = tr["fell"][i]
    t_fall = float(t[fell.argmax()]) if fell.any() else None
    ok = (t >= t_from) & ~fell
    out = dict(fell_at=t_fall, nan=bool(tr["nan"][i].any()))
    if ok.sum() < 10:
        return out
    dq = tr["dqz"][i]
    up = np.where((dq[:-1] < 0) & (dq[1:] >= 0) & ok[1:])[0]
    periods = np.diff(t[up])
    roll = tr["roll"][i]
    amps = [0.5 * (roll[a:b].max() - roll[a:b].min()) for a, b in zip(up[:-1], up[1:])]
    clear = tr["clear"][i]
    swing_max = [clear[a:b].max(0) for a, b in zip(up[:-1], up[1:])]  # per cycle, per foot
    dx = tr["dqx"][i]
    up_x = t[np.where((dx[:-1] < 0) & (dx[1:] >= 0))[0]]
    leads = [(tz - up_x[up_x <= tz].max()) for tz in t[up] if (up_x <= tz).any()]
    xy = tr["xy"][i]
    k0, k1 = np.argmax(ok), len(ok) - 1 - np.argmax(ok[::-1])
    out.update(
        period=float(periods.mean()) if len(periods) else None,
        period_std=float(periods.std()) if len(periods) else None,
        roll_amp_deg=float(np.degrees(np.mean(amps))) if amps else None,
        h1_mean=float(tr["h1"][i][ok].mean()),
        h1_min=float(tr["h1"][i][ok].min()),
        clearance_mm=float(1e3 * np.mean(swing_max)) if swing_max else None,
        v_x=float((xy[k1, 0] - xy[k0, 0]) / (t[k1] - t[k0])),
        drift_xy_m=[float(v) for v in xy[-1] - xy[0]] if t_fall is None else None,
        drift_yaw_deg=float(np.degrees(tr["yaw"][i][-1] - tr["yaw"][i][0])) if t_fall is None else None,
        max_torque=float(tr["tau"][i][ok].max()),
        # how far (q5 - q6) leads (q1 - q2), in cycles: upward zero crossing to upward zero crossing
        x_lead_cycles=float(np.mean(leads) / periods.mean()) if leads and len(periods) else None,
        a5_rms=float(np.sqrt(np.mean(tr["a5"][i][ok] ** 2))),
    )
    return out


def fmt(v, p=3):
    if v is None:
        return "-"
    if isinstance(v, list):
        return "(" + ", ".join(f"{x:+.2f}" for x in v) + ")"
    if isinstance(v, float):
        return f"{v:.{p}f}"
    return str(v)


def table(rows, cols):
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(c)) for c in cols) + " |")
    return "\n".join(lines)


MET = [
    "fell_at",
    "period",
    "period_std",
    "roll_amp_deg",
    "h1_mean",
    "h1_min",
    "clearance_mm",
    "v_x",
    "drift_xy_m",
    "drift_yaw_deg",
    "max_torque",
    "x_lead_cycles",
    "a5_rms",
]


STEP_GRID = (
    [dict(h_ER=h) for h in (0.0, 0.1, 0.2, 0.3, 0.4)]
    + [dict(h_ER=0.4, h_VSR=v) for v in (0.9, 0.45)]
    + [dict(h_ER=0.3, h_VSR=0.9), dict(h_ER=0.4, torque_limit=12.0), dict(h_ER=0.4, kp=200.0, torque_limit=12.0)]
)


def summarise(tr, idx):
    """Survivors out of lanes idx, and the mean of each metric over the surviving lanes."""
    ms = [metrics(tr, i) for i in idx]
    alive = [m for m in ms if m["fell_at"] is None]
    out = dict(
        survived=f"{len(alive)}/{len(ms)}",
        first_fall=min((m["fell_at"] for m in ms if m["fell_at"] is not None), default=None),
    )
    for k in MET[1:]:
        vals = [m[k] for m in alive if m.get(k) is not None]
        if vals and isinstance(vals[0], list):
            out[k] = list(np.mean(vals, axis=0))
        elif vals:
            out[k] = float(np.mean(vals))
    return out


def exp_stepping(mx, m, duration, grid=STEP_GRID, seeds=4, noise=0.05):
    """Each setting on `seeds` lanes: seed 0 from init_state exactly, the others with the initial
    CPG state perturbed (reset_noise = noise) so each lane meets different phases."""
    lanes = [(i, k) for i in range(len(grid)) for k in range(seeds)]
    P = stack([robot.env_params(A_x=0.0, reset_noise=noise if k else 0.0, **grid[i]) for i, k in lanes])
    S = stack([startup.startup_params(k5=0.0)] * len(lanes))
    tr, wall = rollout(mx, m, P, S, int(round(duration / robot.LEARN_DT)))
    rows = []
    for i, g in enumerate(grid):
        idx = [j for j, (gi, _) in enumerate(lanes) if gi == i]
        rows.append(dict(setting=" ".join(f"{k}={v:g}" for k, v in g.items()), **summarise(tr, idx)))
    return rows, ["setting", "survived", "first_fall"] + MET[1:], wall


def exp_a5zero(mx, m, duration, seeds=4, noise=0.05):
    """The full pattern (A_x = 0.015) with a5 = 0."""
    grid = [dict(h_ER=0.2), dict(h_ER=0.1), dict(h_ER=0.0)]
    return _grid_run(mx, m, duration, grid, [0.0] * len(grid), seeds, noise)


def exp_walking(mx, m, duration, k5s=(0.5, 1.0, 2.0, 4.0, -1.0), seeds=4, noise=0.05):
    """The start-up controller, a5 = a5_max g(k5 roll_rate / a5_max), at several k5."""
    return _grid_run(mx, m, duration, [dict()] * len(k5s), list(k5s), seeds, noise)


def exp_slope(mx, m, duration, degrees=(-6.0, -4.0, -2.0, 0.0, 2.0, 3.0, 4.0, 6.0), seeds=4, noise=0.05):
    """Walking with the start-up controller (k5 = 1) on slopes (> 0 uphill); the paper's hardware
    walked from -4 to +3 deg with a learned policy."""
    grid = [dict(slope=float(np.radians(d))) for d in degrees]
    rows, cols, wall = _grid_run(mx, m, duration, grid, [1.0] * len(grid), seeds, noise)
    for r, d in zip(rows, degrees):
        r["setting"] = f"slope={d:+g} deg k5=1"
    return rows, cols, wall


def _grid_run(mx, m, duration, grid, k5s, seeds, noise):
    lanes = [(i, k) for i in range(len(grid)) for k in range(seeds)]
    P = stack([robot.env_params(reset_noise=noise if k else 0.0, **grid[i]) for i, k in lanes])
    S = stack([startup.startup_params(k5=k5s[i]) for i, _ in lanes])
    tr, wall = rollout(mx, m, P, S, int(round(duration / robot.LEARN_DT)))
    rows = []
    for i, g in enumerate(grid):
        idx = [j for j, (gi, _) in enumerate(lanes) if gi == i]
        setting = " ".join(f"{k}={v:g}" for k, v in {**g, "k5": k5s[i]}.items())
        rows.append(dict(setting=setting, **summarise(tr, idx)))
    return rows, ["setting", "survived", "first_fall"] + MET[1:], wall


def exp_push(
    mx,
    m,
    duration,
    impulses=(0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
    n_phase=32,
    push_dur=0.016,
    settings=({},),
    base=(("A_x", 0.0),),
    k5=0.0,
):
    """Stepping in place; one lateral push per lane: impulse J (N s) as a constant force J / push_dur
    on the pelvis COM for push_dur, at a uniformly random time in [6, 12] s; half the lanes to the
    left (+y), half to the right. Phase: fraction of the CPG cycle (upward zero crossing of q1 - q2
    = 0, i.e. the right leg starting to lengthen) at which the push starts. `settings`: reflex
    gains to compare (each gets the same push times). base, k5: the gait (default stepping in place)."""
    rng = np.random.default_rng(0)
    times = {(J, k): float(rng.uniform(6.0, 12.0)) for J in impulses for k in range(n_phase)}  # same for all settings
    lanes = [
        (si, J, 1.0 if k % 2 == 0 else -1.0, times[J, k])
        for si in range(len(settings))
        for J in impulses
        for k in range(n_phase)
    ]
    P = stack([robot.env_params(**dict(base), **settings[si]) for si, _, _, _ in lanes])
    S = stack([startup.startup_params(k5=k5)] * len(lanes))
    push_t = jnp.array([pt for _, _, _, pt in lanes], jnp.float32)
    push_f = jnp.array([[0.0, s * J / push_dur, 0.0] for _, J, s, _ in lanes], jnp.float32)
    tr, wall = rollout(mx, m, P, S, int(round(duration / robot.LEARN_DT)), push_t, push_f, push_dur)
    rows = []
    for si, setting in enumerate(settings):
        for J in impulses:
            idx = [i for i, lane in enumerate(lanes) if lane[0] == si and lane[1] == J]
            res = {+1.0: [], -1.0: []}
            fallen_phases = []
            for i in idx:
                t, dq = tr["t"][i], tr["dqz"][i]
                up = t[np.where((dq[:-1] < 0) & (dq[1:] >= 0))[0]]
                pt = lanes[i][3]
                before, after = up[up <= pt], up[up > pt]
                phase = (pt - before[-1]) / (after[0] - before[-1]) if len(before) and len(after) else np.nan
                fell = metrics(tr, i)["fell_at"] is not None
                res[lanes[i][2]].append(not fell)
                if fell:
                    fallen_phases.append(phase)
            name = " ".join(f"{k}={v:g}" for k, v in setting.items()) or "model default (h_ER=0.2 h_VSR=1.8)"
            rows.append(
                dict(
                    setting=name,
                    impulse_Ns=J,
                    dv_mps=J / 7.0,
                    force_N=J / push_dur,
                    survived_left_push=f"{sum(res[1.0])}/{len(res[1.0])}",
                    survived_right_push=f"{sum(res[-1.0])}/{len(res[-1.0])}",
                    phases_of_falls=" ".join(f"{p:.2f}" for p in sorted(fallen_phases)),
                )
            )
    cols = [
        "setting",
        "impulse_Ns",
        "dv_mps",
        "force_N",
        "survived_left_push",
        "survived_right_push",
        "phases_of_falls",
    ]
    return rows, cols, wall


def exp_pushwalk(mx, m, duration):
    """Lateral pushes while walking with the start-up controller (k5 = 1)."""
    return exp_push(mx, m, duration, impulses=(0.5, 0.75, 1.0, 1.5), n_phase=32, base=(), k5=1.0)


def exp_pushcmp(mx, m, duration):
    """The same pushes with and without the reflexes of eq 14."""
    return exp_push(
        mx, m, duration, impulses=(0.75, 1.0, 1.5), n_phase=32, settings=({}, dict(h_ER=0.0), dict(h_ER=0.0, h_VSR=0.0))
    )


MODEL_VARIANTS = {
    # sole 0.09 m wide instead of 0.07 (spheres at y = +-0.040 m instead of +-0.030 m)
    "wide sole": [(' 0.03 -0.03"/>', ' 0.04 -0.03"/>'), (' -0.03 -0.03"/>', ' -0.04 -0.03"/>')],
    # legs 1.45 kg instead of 1.10 (thigh 0.50, shank 0.40, foot 0.35), trunk 1.70 instead of 2.40:
    # same 7.0 kg, centre of mass lower
    "heavy legs": [
        ('mass="0.35"', 'mass="0.50"'),
        ('mass="0.30"', 'mass="0.40"'),
        ('mass="0.25"', 'mass="0.35"'),
        ('mass="2.40"', 'mass="1.70"'),
    ],
}


def exp_variants(duration, seeds=4, noise=0.05):
    """Stepping in place (h_ER 0.2 and the paper's 0.4) on model variants: does a different foot
    or mass distribution let the paper's gains step? X0, Z0 are kept (not re-centred)."""
    rows = []
    wall = 0.0
    for name, edits in {"model as built": [], **MODEL_VARIANTS}.items():
        xml = robot.DEFAULT_XML.read_text()
        for old, new in edits:
            assert old in xml, (name, old)
            xml = xml.replace(old, new)
        path = Path(tempfile.mkdtemp()) / "variant.xml"
        path.write_text(xml)
        m, mx = robot.load_model(path)
        grid = [dict(h_ER=0.2), dict(h_ER=0.4)]
        lanes = [(i, k) for i in range(len(grid)) for k in range(seeds)]
        P = stack([robot.env_params(A_x=0.0, reset_noise=noise if k else 0.0, **grid[i]) for i, k in lanes])
        S = stack([startup.startup_params(k5=0.0)] * len(lanes))
        tr, w = rollout(mx, m, P, S, int(round(duration / robot.LEARN_DT)))
        wall += w
        for i, g in enumerate(grid):
            idx = [j for j, (gi, _) in enumerate(lanes) if gi == i]
            rows.append(
                dict(model=f"{name} ({m.body_mass.sum():.2f} kg)", setting=f"h_ER={g['h_ER']:g}", **summarise(tr, idx))
            )
    return (
        rows,
        [
            "model",
            "setting",
            "survived",
            "first_fall",
            "period",
            "roll_amp_deg",
            "h1_mean",
            "clearance_mm",
            "drift_xy_m",
            "max_torque",
        ],
        wall,
    )


def _variant_model(timestep, iterations):
    """(MjModel, mjx.Model, robot.Physics) of a temporary copy of the XML with another solver
    iteration count, at physics timestep `timestep` (robot.Physics; the CPG stays at 1 ms)."""
    xml = robot.DEFAULT_XML.read_text()
    xml = re.sub(r' iterations="[0-9]+"', f' iterations="{iterations}"', xml)
    path = Path(tempfile.mkdtemp()) / "variant.xml"
    path.write_text(xml)
    ph = robot.physics(timestep)
    return (*robot.load_model(path, ph), ph)


def exp_options(duration, variants=((0.004, 1), (0.004, 2), (0.004, 3), (0.002, 2), (0.001, 4))):
    rows = []
    for ts, it in variants:
        m, mx, ph = _variant_model(ts, it)
        P = stack([robot.env_params(A_x=0.0), robot.env_params()])
        S = stack([startup.startup_params(k5=0.0), startup.startup_params(k5=1.0)])
        n = int(round(duration / robot.LEARN_DT))
        tr, wall = rollout(mx, m, P, S, n, timed=True, physics=ph)
        for i, name in enumerate(("stepping", "walking k5=1")):
            rows.append(
                dict(
                    timestep=ts,
                    iterations=it,
                    run=name,
                    wall_s=wall,
                    ms_per_learning_step=1e3 * wall / n,
                    **metrics(tr, i),
                )
            )
    cols = [
        "timestep",
        "iterations",
        "run",
        "fell_at",
        "period",
        "roll_amp_deg",
        "h1_mean",
        "v_x",
        "drift_xy_m",
        "drift_yaw_deg",
        "ms_per_learning_step",
    ]
    return rows, cols, None


def exp_limits(mx, m, duration, seeds=4, noise=0.05):
    """Per run, over its lanes' learning steps before any fall: the share of steps on which some
    leg joint is at or beyond its range (margin <= 0: a limit row engages), and the smallest margin
    per joint in degrees, with the joint's name."""
    runs = [("stepping", dict(A_x=0.0), 0.0), ("walking k5=1", dict(), 1.0)]
    lanes = [(i, k) for i in range(len(runs)) for k in range(seeds)]
    P = stack([robot.env_params(reset_noise=noise if k else 0.0, **runs[i][1]) for i, k in lanes])
    S = stack([startup.startup_params(k5=runs[i][2]) for i, _ in lanes])
    tr, wall = rollout(mx, m, P, S, int(round(duration / robot.LEARN_DT)))
    names = [m.joint(j).name for j in range(1, m.njnt)]
    rows = []
    for i, (name, _, _) in enumerate(runs):
        idx = [j for j, (gi, _) in enumerate(lanes) if gi == i]
        up = [~np.cumsum(tr["fell"][j]).astype(bool) for j in idx]  # steps before the first fall
        mg = np.concatenate([tr["margin"][j][u] for j, u in zip(idx, up)])  # (steps, 12)
        rows.append(_margin_row(name, f"{sum(u.all() for u in up)}/{len(idx)}", mg, names))
    rows.append(_learning_limits(mx, m, int(round(duration / robot.LEARN_DT)), names))
    return (
        rows,
        ["run", "survived", "steps", "at_limit_share", "closest_joint", "closest_margin_deg", "margins_deg"],
        wall,
    )


def _margin_row(run, survived, mg, names):
    """exp_limits' row of margins mg (steps, 12) rad."""
    worst = mg.min(0)
    return dict(
        run=run,
        survived=survived,
        steps=len(mg),
        at_limit_share=float(np.mean(mg.min(1) <= 0.0)),
        closest_joint=names[int(worst.argmin())],
        closest_margin_deg=float(np.degrees(worst.min())),
        margins_deg=[float(v) for v in np.degrees(worst)],
    )


def _learning_limits(mx, m, n_steps, names):
    """The same margins over the learner's trials: Table 1's 27 lanes (sweeps/table1_straight.toml)
    from a fresh learner, n_steps learning steps of the trial protocol (start-up walk, switch,
    exploring policy, falls and resets). Margins are those of each step's starting state: the state
    a trial ends in is reset within the step, so the last instant of a fall is not seen."""
    from cpgjax import batch, sweep, trial

    sw = sweep.load(Path(__file__).resolve().parent.parent / "sweeps" / "table1_straight.toml")
    P = sweep.stacked(sw.params)
    S = batch.init_batch(mx, P, jax.vmap(jax.random.PRNGKey)(jnp.arange(sw.n_lanes)))
    margin = joint_margin(m)

    @jax.jit
    def run(S):
        standing = trial.standing_batch(mx, P, S)

        def body(S, _):
            S2, rec = trial.step_batch(mx, P, S, standing=standing)
            return S2, (margin(S.env.data.qpos), rec.ended, rec.fell)

        return jax.lax.scan(body, S, None, length=n_steps)

    S, (mg, ended, fell) = jax.tree.map(np.asarray, run(S))
    return _margin_row(
        f"learning (Table 1 lanes; {int(ended.sum())} trials, {int(fell.sum())} falls)",
        "-",
        mg.reshape(-1, mg.shape[-1]),
        names,
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "experiment",
        choices=[
            "stepping",
            "a5zero",
            "walking",
            "slope",
            "push",
            "pushcmp",
            "pushwalk",
            "variants",
            "options",
            "limits",
            "all",
        ],
    )
    ap.add_argument("--duration", type=float, default=20.0, help="s per run (options uses min(duration, 10))")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    jax.config.update("jax_compilation_cache_dir", str(Path(__file__).resolve().parent.parent / ".jax_cache"))
    names = (
        ["stepping", "a5zero", "walking", "slope", "push", "pushcmp", "pushwalk", "variants", "options", "limits"]
        if args.experiment == "all"
        else [args.experiment]
    )
    results = {}
    for name in names:
        if name == "options":
            rows, cols, wall = exp_options(min(args.duration, 10.0))
        elif name == "variants":
            rows, cols, wall = exp_variants(args.duration)
        else:
            m, mx = robot.load_model()
            rows, cols, wall = {
                "stepping": exp_stepping,
                "a5zero": exp_a5zero,
                "walking": exp_walking,
                "slope": exp_slope,
                "push": exp_push,
                "pushcmp": exp_pushcmp,
                "pushwalk": exp_pushwalk,
                "limits": exp_limits,
            }[name](mx, m, args.duration)
        print(f"\n## {name} ({args.duration:g} s" + (f", batch wall time {wall:.1f} s incl. compile)" if wall else ")"))
        print(table(rows, cols))
        sys.stdout.flush()
        results[name] = rows
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
