"""`cpgjax render`: a video of one rollout and a figure of the CPG's entrainment.

Runs one lane in MJX (the same `robot.reset`/`robot.step` as learning), then replays the recorded
poses through MuJoCo's offscreen renderer (MUJOCO_GL=egl by default, osmesa also works where
installed) into an MP4 (needs imageio-ffmpeg, the `render` extra) or a GIF (imageio + pillow), and
draws (q1 - q2), (q5 - q6) against pelvis roll and the foot forces over time (PNG).

a5 comes from the start-up controller (cpgjax/startup.py; 0 with --k5 0), or, with --policy or
--run/--lane, from a learned policy as a deployed policy acts (cpgjax/evaluate.py's controller:
start-up feedback until the switch at settle + ramp + evaluate.STARTUP_TIME, then the policy's
mean a5 = a5_max g(mu(x)), eqs 15 and 32, no exploration noise), at the policy's own physics
timestep and with its own env parameters.

    cpgjax render --out runs/render --duration 10 --k5 1.0
    cpgjax render --out runs/render --stepping          # stepping in place (A_x = 0, a5 = 0)
    cpgjax render --out runs/render --policy policy.npz # an exported policy (cpgjax export)
    cpgjax render --out runs/render --run runs/demo --lane 0   # a run's latest policy of lane 0
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco creates a GL context

import numpy as np  # noqa: E402


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("runs/render"), help="output folder (rollout.mp4|gif, cpg.png)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of simulated time (default 10)")
    p.add_argument("--k5", type=float, default=1.0, help="start-up feedback gain, a5 ~ k5 * roll rate (0: a5 = 0)")
    p.add_argument("--stepping", action="store_true", help="step in place: A_x = 0 and a5 = 0")
    p.add_argument("--h-er", type=float, default=None, help="extensor-response gain h_ER (default: the model's)")
    p.add_argument("--slope", type=float, default=0.0, help="floor slope, rad (> 0 uphill)")
    p.add_argument("--format", choices=["auto", "mp4", "gif"], default="auto", help="auto: mp4 if imageio-ffmpeg is installed, else gif")
    p.add_argument("--fps", type=float, default=20.83, help="video frame rate (62.5 Hz / k keeps real time; default k = 3)")
    p.add_argument("--policy", type=Path, default=None, help="a cpgjax-policy file (cpgjax export) to drive a5")
    p.add_argument("--run", type=Path, default=None, help="a run directory: drive a5 with --lane's latest policy")
    p.add_argument("--lane", type=int, default=None, help="lane of --run")
    p.add_argument("--width", type=int, default=400)
    p.add_argument("--height", type=int, default=300)


def rollout(duration: float, k5: float, stepping: bool, h_er, slope: float):
    """Traces of one lane: dict of numpy arrays over learning steps (t, qpos, dqz, dqx, roll, f_z, a5)."""
    import jax

    from cpgjax import oscillator as osc
    from cpgjax import robot, startup

    m, mx = robot.load_model()
    kw = dict(slope=slope)
    if h_er is not None:
        kw["h_ER"] = h_er
    if stepping:
        kw["A_x"] = 0.0
        k5 = 0.0
    p = robot.env_params(**kw)
    sp = startup.startup_params(k5=k5)
    n = int(round(duration / robot.LEARN_DT))

    def run(p, sp):
        st = robot.reset(mx, p, jax.random.PRNGKey(0))

        def body(st, _):
            a5 = startup.startup_a5(sp, p.feedback, st.obs)
            st = robot.step(mx, p, st, a5)
            return st, dict(t=st.t, qpos=st.data.qpos, dqz=osc.pair_output(st.cpg), dqx=osc.quad_outputs(st.cpg)[1],
                            roll=st.theta_roll, f_z=st.f_z, a5=a5, fell=st.fell)

        return jax.lax.scan(body, st, None, length=n)[1]

    tr = jax.jit(run)(p, sp)
    return m, {k: np.asarray(v) for k, v in tr.items()}


def policy_rollout(policy, duration: float, slope: float):
    """Traces of one lane driven by `policy` (an evaluate.Policy) as evaluate.py's controller does,
    in the same dict form as `rollout`, plus the switch time (s after reset)."""
    from cpgjax import evaluate, robot

    env = policy.env._replace(robot=policy.env.robot._replace(slope=float(slope)))
    m, mx = robot.load_model(physics=policy.physics)
    net, lanes = evaluate.make_lanes([policy._replace(env=env)])
    tr = evaluate.simulate(mx, net, lanes, duration, physics=policy.physics)
    n = int(round(duration / robot.LEARN_DT))
    keys = ("t", "qpos", "dqz", "dqx", "roll", "f_z", "a5", "fell")
    return m, {k: np.asarray(getattr(tr, k))[0, :n] for k in keys}, float(np.asarray(lanes.ctrl.switch_time)[0])


def write_video(m, tr, path_stem: Path, fmt: str, fps: float, width: int, height: int) -> Path:
    """Replays tr['qpos'] through mujoco.Renderer; returns the written file."""
    import imageio.v2 as imageio
    import mujoco

    if fmt == "auto":
        try:
            import imageio_ffmpeg  # noqa: F401

            fmt = "mp4"
        except ImportError:
            fmt = "gif"
    d = mujoco.MjData(m)
    renderer = mujoco.Renderer(m, height, width)
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = 1.1, 140.0, -15.0
    every = max(1, int(round(1.0 / (fps * (tr["t"][1] - tr["t"][0])))))
    frames = []
    for qpos in tr["qpos"][::every]:
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        cam.lookat[:] = [d.qpos[0], d.qpos[1], 0.25]
        renderer.update_scene(d, camera=cam)
        frames.append(renderer.render().copy())
    renderer.close()
    path = path_stem.with_suffix("." + fmt)
    real_fps = 1.0 / (every * (tr["t"][1] - tr["t"][0]))
    if fmt == "mp4":
        imageio.mimwrite(path, frames, fps=real_fps)
    else:
        imageio.mimwrite(path, frames, duration=1000.0 / real_fps, loop=0)  # duration per frame, ms
    return path


def write_figure(tr, path: Path, switch_time: float | None = None, label: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = tr["t"]
    fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    ax[0].plot(t, tr["dqz"], label="q1 - q2 (leg length, eqs 4-5)")
    ax[0].plot(t, tr["dqx"], label="q5 - q6 (fore-aft, eqs 6-10)")
    ax[0].set_ylabel("CPG output")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, np.degrees(tr["roll"]), color="k")
    ax[1].set_ylabel("pelvis roll (deg)\n> 0 leaning right")
    ax[2].plot(t, tr["f_z"][:, 0], label="left")
    ax[2].plot(t, tr["f_z"][:, 1], label="right")
    ax[2].set_ylabel("f_z (N)")
    ax[2].legend(loc="upper right")
    ax[3].plot(t, tr["a5"], color="C3", label="a5")
    ax[3].plot(t, tr["qpos"][:, 0], color="C2", label="pelvis x (m)")
    ax[3].set_ylabel("a5 / x")
    ax[3].legend(loc="upper left")
    ax[3].set_xlabel("t (s)")
    for a in ax:
        a.grid(alpha=0.3)
        if switch_time is not None:
            a.axvline(switch_time, color="0.5", ls="--", lw=1)
    fell = tr["fell"]
    title = "fell at %.2f s" % t[fell.argmax()] if fell.any() else "no fall"
    if switch_time is not None:
        title += f"; policy from {switch_time:.2f} s (dashed)"
    fig.suptitle(f"CPG entrainment{': ' + label if label else ''}: {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _policy(args):
    """The evaluate.Policy that --policy or --run/--lane name, or None (start-up controller).
    ValueError on a conflicting or incomplete choice, a missing file or lane."""
    from cpgjax import evaluate

    if args.policy is not None and args.run is not None:
        raise ValueError("give --policy FILE or --run DIR --lane N, not both")
    if (args.run is None) != (args.lane is None):
        raise ValueError("--run and --lane go together")
    if args.policy is None and args.run is None:
        return None
    if args.stepping or args.h_er is not None or args.k5 != 1.0:
        raise ValueError("--stepping, --h-er and --k5 set the start-up controller; a policy runs with its own "
                         "parameters (its start-up gain until the switch)")
    if args.policy is not None:
        return evaluate.policy_from_file(args.policy)
    return evaluate.policies_from_run(args.run, args.lane, "latest")[0]


def run(args) -> int:
    if args.duration <= 0 or args.duration > 120:
        raise ValueError(f"--duration must be in (0, 120] s, got {args.duration}")
    policy = _policy(args)
    args.out.mkdir(parents=True, exist_ok=True)
    if policy is None:
        m, tr = rollout(args.duration, args.k5, args.stepping, args.h_er, args.slope)
        write_figure(tr, args.out / "cpg.png")
    else:
        m, tr, switch = policy_rollout(policy, args.duration, args.slope)
        write_figure(tr, args.out / "cpg.png", switch, policy.label)
    print(f"wrote {args.out / 'cpg.png'}")
    try:
        path = write_video(m, tr, args.out / "rollout", args.format, args.fps, args.width, args.height)
    except Exception as exc:  # no GL backend: say so, keep the figure
        print(f"cpgjax render: no video ({type(exc).__name__}: {exc}); try MUJOCO_GL=egl or osmesa", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0
