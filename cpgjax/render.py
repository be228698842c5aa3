"""`cpgjax render`: a video of one rollout and a figure of the CPG's entrainment.

Runs one lane in MJX (the same `robot.reset`/`robot.step` as learning), then replays the recorded
poses through MuJoCo's offscreen renderer into an MP4 (needs imageio-ffmpeg, the `render` extra) or
a GIF (imageio + pillow), and draws (q1 - q2), (q5 - q6) against pelvis roll and the foot forces over
time (PNG). Both files are written atomically (a partial file is never left under the final name).

GL backend (`choose_gl_backend`): mujoco fixes its OpenGL backend from MUJOCO_GL at its first import,
so the choice is made before that: by `cpgjax render` before it imports any subcommand module, and
for library use by `rollout`, `policy_rollout` and `write_video` while mujoco is not imported yet
(imported earlier, mujoco keeps its own choice). A MUJOCO_GL set in the environment is used as it is;
otherwise the first of egl, osmesa (and glfw where a display exists) that creates a small offscreen
context in a fresh interpreter. One line on stderr names it; if none works, one error line names
what was tried and what to install (exit 2).

a5 comes from the start-up controller (cpgjax/startup.py; 0 with --k5 0), or, with --policy or
--run/--lane, from a learned policy as a deployed policy acts (cpgjax/evaluate.py's controller:
start-up feedback until the switch at settle + ramp + evaluate.STARTUP_TIME, then the policy's
mean a5 = a5_max g(mu(x)), eqs 15 and 32, no exploration noise), at the policy's own physics
timestep and with its own env parameters. With a policy, a --duration that ends before that switch
(3.3 s with the default settle and ramp) is refused: the clip would show no policy at all.

    cpgjax render --out runs/render --duration 10 --k5 1.0
    cpgjax render --out runs/render --stepping          # stepping in place (A_x = 0, a5 = 0)
    cpgjax render --out runs/render --policy policy.npz # an exported policy (cpgjax export)
    cpgjax render --out runs/render --run runs/demo --lane 0   # a run's latest policy of lane 0
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

MAX_DURATION = 120.0  # s of simulated time
GL_CANDIDATES = ("egl", "osmesa", "glfw")  # tried in this order; glfw only where a display exists
GL_INSTALL = (
    "install one: on Debian, apt-get install libegl1 libopengl0 libgl1-mesa-dri (EGL, with "
    "Mesa's software renderer) or libosmesa6 (OSMesa)"
)
_PROBE = """import os, sys
try:
    import mujoco
    ctx = mujoco.GLContext(8, 8)
    ctx.make_current()
    mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), mujoco.mjtFontScale.mjFONTSCALE_100.value)
except Exception as exc:
    print(f"probe failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
    os._exit(1)  # no teardown noise from a half-made context
"""
_PROBE_TIMEOUT = 60  # s


class NoGLBackend(RuntimeError):
    """No MuJoCo GL backend can create an offscreen context here; the message says what was tried."""


class VideoError(RuntimeError):
    """The renderer or the video encoder failed; the one-line message names the stage and the cause."""


# (backend, checked) once settled: checked False when mujoco was imported before the choice
_choice: tuple[str, bool] | NoGLBackend | None = None


def _one_line(exc: BaseException | str, limit: int = 300) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def probe_gl(backend: str) -> str | None:
    """None if MuJoCo creates a small offscreen OpenGL context with MUJOCO_GL=backend, else why not
    (one line). Runs in a fresh interpreter: mujoco reads MUJOCO_GL, and PyOpenGL fixes its platform,
    once per process, so a backend that failed cannot be retried in this one."""
    env = dict(os.environ, MUJOCO_GL=backend)
    try:
        with warnings.catch_warnings():  # fork + exec: JAX's at-fork warning does not apply
            warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
            r = subprocess.run(
                [sys.executable, "-c", _PROBE],
                env=env,
                capture_output=True,
                text=True,
                timeout=_PROBE_TIMEOUT,
                stdin=subprocess.DEVNULL,
            )
    except subprocess.TimeoutExpired:
        return f"no context after {_PROBE_TIMEOUT} s"
    if r.returncode == 0:
        return None
    said = r.stderr.partition("probe failed: ")[2]
    if said:
        return _one_line(said, 200)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    return _one_line(lines[-1], 200) if lines else f"the test interpreter exited with status {r.returncode}"


def _choose() -> tuple[str, bool] | NoGLBackend:
    user = os.environ.get("MUJOCO_GL", "").strip()
    if "mujoco" in sys.modules:  # too late: mujoco took MUJOCO_GL (or its default, glfw) at import
        return user or "glfw", False
    if user:
        if why := probe_gl(user):
            return NoGLBackend(
                f"MUJOCO_GL={user} (set in the environment) cannot create an offscreen OpenGL "
                f"context: {why}; {GL_INSTALL}, or unset MUJOCO_GL to let cpgjax choose"
            )
        print(f"cpgjax render: rendering with MUJOCO_GL={user} (set in the environment)", file=sys.stderr)
        return user, True
    display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    failed = []
    for backend in GL_CANDIDATES if display else GL_CANDIDATES[:-1]:
        if why := probe_gl(backend):
            failed.append(f"{backend}: {why}")
            continue
        os.environ["MUJOCO_GL"] = backend
        after = f" ({'; '.join(failed)})" if failed else ""
        print(f"cpgjax render: rendering with MUJOCO_GL={backend}{after}", file=sys.stderr)
        return backend, True
    if not display:
        failed.append("glfw: not tried, no display")
    return NoGLBackend(
        f"no MuJoCo GL backend can create an offscreen OpenGL context here (tried "
        f"{'; '.join(failed)}); {GL_INSTALL}, or set MUJOCO_GL"
    )


def choose_gl_backend() -> str:
    """The MuJoCo GL backend (a MUJOCO_GL value) for the offscreen renderer, settled once per process
    (module docstring) and left in os.environ["MUJOCO_GL"] for mujoco's first import; one line on
    stderr names it. NoGLBackend when the one set in MUJOCO_GL, or every candidate, fails. Once mujoco
    is imported nothing can be chosen: then MUJOCO_GL (or mujoco's default, glfw) is returned untested."""
    global _choice
    if _choice is None:
        _choice = _choose()
    if isinstance(_choice, NoGLBackend):
        raise _choice
    return _choice[0]


def _before_mujoco() -> None:
    """Library use: settle the GL backend while mujoco is not imported yet (a failure is raised by
    `write_video`, where it matters)."""
    global _choice
    if _choice is None and "mujoco" not in sys.modules:
        _choice = _choose()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("runs/render"), help="output folder (rollout.mp4|gif, cpg.png)")
    p.add_argument(
        "--duration",
        type=float,
        default=10.0,
        help=f"seconds of simulated time, in [0.032, {MAX_DURATION:g}] (default 10); with a "
        "policy it must last past the switch to the policy (settle + ramp + start-up "
        "time, 3.3 s by default)",
    )
    p.add_argument("--k5", type=float, default=1.0, help="start-up feedback gain, a5 ~ k5 * roll rate (0: a5 = 0)")
    p.add_argument("--stepping", action="store_true", help="step in place: A_x = 0 and a5 = 0")
    p.add_argument("--h-er", type=float, default=None, help="extensor-response gain h_ER (default: the model's)")
    p.add_argument("--slope", type=float, default=0.0, help="floor slope, rad (> 0 uphill)")
    p.add_argument(
        "--format",
        choices=["auto", "mp4", "gif"],
        default="auto",
        help="auto: mp4 if imageio-ffmpeg is installed, else gif",
    )
    p.add_argument(
        "--fps",
        type=float,
        default=20.83,
        help="video frame rate, in (0, 62.5]: one frame every round(62.5 / fps) learning "
        "steps of 16 ms, so 62.5 / k keeps real time (default k = 3)",
    )
    p.add_argument("--policy", type=Path, default=None, help="a cpgjax-policy file (cpgjax export) to drive a5")
    p.add_argument("--run", type=Path, default=None, help="a run directory: drive a5 with --lane's latest policy")
    p.add_argument("--lane", type=int, default=None, help="lane of --run (>= 0)")
    p.add_argument(
        "--width",
        type=int,
        default=400,
        help="video width in pixels (default 400; at most the model's offscreen buffer, 640; even for MP4)",
    )
    p.add_argument(
        "--height",
        type=int,
        default=300,
        help="video height in pixels (default 300; at most the model's offscreen buffer, 480; even for MP4)",
    )


def rollout(duration: float, k5: float, stepping: bool, h_er, slope: float):
    """Traces of one lane: dict of numpy arrays over learning steps (t, qpos, dqz, dqx, roll, f_z, a5)."""
    _before_mujoco()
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
            return st, dict(
                t=st.t,
                qpos=st.data.qpos,
                dqz=osc.pair_output(st.cpg),
                dqx=osc.quad_outputs(st.cpg)[1],
                roll=st.theta_roll,
                f_z=st.f_z,
                a5=a5,
                fell=st.fell,
            )

        return jax.lax.scan(body, st, None, length=n)[1]

    tr = jax.jit(run)(p, sp)
    return m, {k: np.asarray(v) for k, v in tr.items()}


def switch_time(policy) -> float:
    """When evaluate.py's controller hands a5 to `policy` (s after reset): settle + ramp + STARTUP_TIME."""
    from cpgjax import evaluate

    r = policy.env.robot
    return float(r.settle_time) + float(r.ramp_time) + evaluate.STARTUP_TIME


def policy_rollout(policy, duration: float, slope: float):
    """Traces of one lane driven by `policy` (an evaluate.Subject) as evaluate.py's controller does,
    in the same dict form as `rollout`, plus the switch time (s after reset)."""
    _before_mujoco()
    from cpgjax import evaluate, robot

    env = policy.env._replace(robot=policy.env.robot._replace(slope=float(slope)))
    m, mx = robot.load_model(physics=policy.physics)
    net, lanes = evaluate.make_lanes([policy._replace(env=env)])
    tr = evaluate.simulate(mx, net, lanes, duration, physics=policy.physics)
    n = int(round(duration / robot.LEARN_DT))
    keys = ("t", "qpos", "dqz", "dqx", "roll", "f_z", "a5", "fell")
    traces = {k: np.asarray(getattr(tr, k))[0, :n] for k in keys}
    return m, traces, float(np.asarray(lanes.ctrl.switch_time)[0])


def _importable(name: str) -> bool:
    try:
        __import__(name)
    except ImportError:
        return False
    return True


def video_format(fmt: str) -> str:
    """ "mp4" or "gif" for --format: "auto" is mp4 where imageio-ffmpeg is installed, else gif.
    ValueError when the format's writer (imageio, and imageio-ffmpeg for MP4) is not installed."""
    if fmt == "auto":
        fmt = "mp4" if _importable("imageio_ffmpeg") else "gif"
    need = ("imageio", "imageio_ffmpeg") if fmt == "mp4" else ("imageio",)
    if missing := [name.replace("_", "-") for name in need if not _importable(name)]:
        raise ValueError(f"writing {fmt.upper()} needs {' and '.join(missing)}: pip install 'cpgjax[render]'")
    return fmt


def _fsync_replace(tmp: Path, path: Path) -> None:
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_video(m, tr, path_stem: Path, fmt: str, fps: float, width: int, height: int) -> Path:
    """Replays tr['qpos'] through mujoco.Renderer, one frame every round(1 / (fps dt)) samples (dt:
    the spacing of tr['t'], s), into path_stem.mp4 or .gif (fmt "auto": `video_format`), written
    atomically; returns the file. VideoError (one line: renderer or encoder, and why) if either fails."""
    _before_mujoco()
    import imageio.v2 as imageio
    import mujoco

    backend = choose_gl_backend()
    fmt = video_format(fmt)
    path = path_stem.with_suffix("." + fmt)
    if len(tr["t"]) < 2:
        raise ValueError(f"a video needs at least 2 samples of tr['t'], got {len(tr['t'])}")
    dt = float(tr["t"][1]) - float(tr["t"][0])
    every = max(1, int(round(1.0 / (fps * dt))))
    real_fps = 1.0 / (every * dt)  # a Python float: imageio-ffmpeg refuses numpy's float32

    def renderer_failed(exc: Exception) -> VideoError:
        used = f"MUJOCO_GL={backend}" if os.environ.get("MUJOCO_GL") else "MUJOCO_GL unset: glfw"
        hint = (
            ""
            if _choice is None or _choice[1]
            else ("; mujoco was imported before cpgjax.render could choose a GL backend: set MUJOCO_GL=egl or osmesa")
        )
        return VideoError(f"MuJoCo's offscreen renderer ({used}) failed: {type(exc).__name__}: {_one_line(exc)}{hint}")

    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as exc:
        raise renderer_failed(exc) from exc
    if fmt == "mp4":  # H.264 4:2:0 needs even sizes, which run() checks: no rescaling to 16-pixel blocks
        kw = dict(format="FFMPEG", fps=real_fps, macro_block_size=2)
    else:
        # ms per frame; a GIF counts in 10 ms units (pillow floors), so the nearest one
        kw = dict(format="GIF", duration=10 * max(1, round(100.0 / real_fps)), loop=0)
    tmp = path.with_name(f"{path.stem}.part{path.suffix}")
    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = 1.1, 140.0, -15.0
    try:
        with warnings.catch_warnings(), imageio.get_writer(tmp, mode="I", **kw) as writer:
            # imageio-ffmpeg starts ffmpeg by fork + exec: JAX's at-fork warning does not apply
            warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
            for qpos in tr["qpos"][::every]:
                d.qpos[:] = qpos
                mujoco.mj_forward(m, d)
                cam.lookat[:] = [d.qpos[0], d.qpos[1], 0.25]
                try:
                    renderer.update_scene(d, camera=cam)
                    frame = renderer.render()
                except Exception as exc:
                    raise renderer_failed(exc) from exc
                writer.append_data(frame)
        _fsync_replace(tmp, path)
    except VideoError:
        tmp.unlink(missing_ok=True)
        raise
    except Exception as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is not None:
            raise  # the file system's own error names the file and the cause
        encoder = "imageio-ffmpeg" if fmt == "mp4" else "imageio (pillow)"
        raise VideoError(
            f"{path}: encoding the {fmt.upper()} with {encoder} failed: {type(exc).__name__}: {_one_line(exc)}"
        ) from exc
    finally:
        renderer.close()
    return path


def write_figure(tr, path: Path, switch_time: float | None = None, label: str = "") -> None:
    """The CPG-entrainment figure of `tr` as a PNG at `path` (written atomically); a dashed line at
    `switch_time` (s) where a policy takes over."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = tr["t"]
    fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    ax[0].plot(t, tr["dqz"], label="q1 - q2 (leg length, eqs 4-5)")
    ax[0].plot(t, tr["dqx"], label="q5 - q6 (fore-aft, eqs 6-10)")
    ax[0].set_ylabel("CPG output\n(dimensionless)")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, np.degrees(tr["roll"]), color="k")
    ax[1].set_ylabel("pelvis roll (deg)\n> 0 leaning right")
    ax[2].plot(t, tr["f_z"][:, 0], label="left")
    ax[2].plot(t, tr["f_z"][:, 1], label="right")
    ax[2].set_ylabel("f_z (N)")
    ax[2].legend(loc="upper right")
    ax[3].plot(t, tr["a5"], color="C3", label="a5")
    ax[3].plot(t, tr["qpos"][:, 0], color="C2", label="pelvis x (m)")
    ax[3].set_ylabel("a5 (dimensionless),\npelvis x (m)")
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
    tmp = path.with_name(f"{path.stem}.part{path.suffix}")
    try:
        fig.savefig(tmp, dpi=110, format="png")
        _fsync_replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)


def _policy(args):
    """The evaluate.Subject that --policy or --run/--lane name, or None (start-up controller).
    ValueError on a conflicting or incomplete choice, a missing file or lane."""
    from cpgjax import evaluate

    if args.policy is not None and args.run is not None:
        raise ValueError("give --policy FILE or --run DIR --lane N, not both")
    if (args.run is None) != (args.lane is None):
        raise ValueError("--run and --lane go together")
    if args.policy is None and args.run is None:
        return None
    if args.stepping or args.h_er is not None or args.k5 != 1.0:
        raise ValueError(
            "--stepping, --h-er and --k5 set the start-up controller; a policy runs with its "
            "own parameters (its start-up gain until the switch)"
        )
    if args.policy is not None:
        return evaluate.policy_from_file(args.policy)
    return evaluate.policies_from_run(args.run, args.lane, "latest")[0]


def check_numbers(args, learn_dt: float) -> None:
    """ValueError naming the first numeric option out of its range: --duration in [2 learn_dt,
    MAX_DURATION] s, 0 < --fps <= 1 / learn_dt (one frame per learning step at most), finite --k5,
    --slope and --h-er, --lane >= 0, --width and --height >= 1 (their upper bound is the model's:
    `check_size`)."""
    for name in ("duration", "fps", "k5", "slope", "h_er"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise ValueError(f"--{name.replace('_', '-')} must be a finite number, got {v}")
    if not 2 * learn_dt <= args.duration <= MAX_DURATION:
        raise ValueError(
            f"--duration must be in [{2 * learn_dt:g}, {MAX_DURATION:g}] s (at least 2 learning "
            f"steps of {learn_dt:g} s), got {args.duration:g}"
        )
    if not 0 < args.fps <= 1.0 / learn_dt:
        raise ValueError(
            f"--fps must be in (0, {1.0 / learn_dt:g}] (at most one frame per {learn_dt:g} s "
            f"learning step), got {args.fps:g}"
        )
    if args.lane is not None and args.lane < 0:
        raise ValueError(f"--lane must be >= 0, got {args.lane}")
    for name in ("width", "height"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be a positive number of pixels, got {getattr(args, name)}")


def check_size(m, width: int, height: int, fmt: str) -> None:
    """ValueError unless width x height fits the offscreen buffer of MjModel `m` (its
    <visual><global offwidth offheight>) and, for MP4 (H.264 4:2:0), both are even."""
    buf = (int(m.vis.global_.offwidth), int(m.vis.global_.offheight))
    for name, v, most in (("width", width, buf[0]), ("height", height, buf[1])):
        if v > most:
            raise ValueError(
                f"--{name} {v} exceeds the model's offscreen buffer ({buf[0]} x {buf[1]} "
                f"pixels, <visual><global off{name}> in its XML)"
            )
        if fmt == "mp4" and v % 2:
            raise ValueError(f"--{name} must be even for MP4 (H.264 4:2:0), got {v}; or use --format gif")


def run(args) -> int:
    choose_gl_backend()
    import mujoco

    from cpgjax import robot

    check_numbers(args, robot.LEARN_DT)
    policy = _policy(args)
    if policy is not None and args.duration <= (switch := switch_time(policy)):
        raise ValueError(
            f"--duration {args.duration:g} s ends before the policy takes over at "
            f"{switch:.2f} s (settle + ramp + start-up walking): the clip would show no "
            "policy; give a longer --duration"
        )
    fmt = video_format(args.format)
    check_size(mujoco.MjModel.from_xml_path(str(robot.DEFAULT_XML)), args.width, args.height, fmt)
    args.out.mkdir(parents=True, exist_ok=True)
    if policy is None:
        m, tr = rollout(args.duration, args.k5, args.stepping, args.h_er, args.slope)
        write_figure(tr, args.out / "cpg.png")
    else:
        m, tr, switch = policy_rollout(policy, args.duration, args.slope)
        write_figure(tr, args.out / "cpg.png", switch, policy.label)
    print(f"wrote {args.out / 'cpg.png'}")
    try:
        path = write_video(m, tr, args.out / "rollout", fmt, args.fps, args.width, args.height)
    except VideoError as exc:  # the figure stays
        print(f"cpgjax render: no video: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0
