"""`cpgjax render` (cpgjax/render.py) with a learned policy: the rollout is the deployed controller of
cpgjax/evaluate.py (start-up feedback until the switch, then the policy's mean), and bad choices
are one-line errors. Real clips (MP4 and GIF) are rendered by `python -m cpgjax.cli render` in fresh
interpreters with MuJoCo's offscreen renderer: EGL with Mesa's software rasteriser on the CI machine
(.ci/run installs it where missing)."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import cli, evaluate, learner, ngnet, render, reward, robot, startup, trial
from cpgjax.export import export_policy

DURATION = 4.0  # s: the switch is at settle 0.3 + ramp 1.0 + evaluate.STARTUP_TIME 2.0 = 3.3 s
REPO = Path(__file__).resolve().parents[1]
CLIP = ["--duration", "0.5", "--width", "64", "--height", "48"]  # 31 learning steps, 11 frames at 20.83 fps
CLIP_FRAMES, CLIP_SIZE = 11, (64, 48)


def _policy_file(tmp_path, w_mu_of):
    lp = trial.LaneParams(
        env=robot.env_params(),
        learner=learner.kimura_params(rate_scale=0.1),
        reward=reward.reward_params(k_S=1.0),
        startup=startup.startup_params(),
        trial=trial.trial_params(),
        net=ngnet.ngnet_grid(),
    )
    state = learner.init(lp.net)._replace(w_mu=jnp.asarray(w_mu_of(lp.net), jnp.float32))
    return export_policy(tmp_path / "policy.npz", state, lp, {"run_dir": "/nowhere", "lane": 0, "trial": 1})


@pytest.fixture(scope="module")
def zero_policy_rollout(tmp_path_factory):
    path = _policy_file(tmp_path_factory.mktemp("render"), lambda net: np.zeros(net.centres.shape[0]))
    return render.policy_rollout(evaluate.policy_from_file(path), DURATION, 0.0)


def test_policy_acts_from_the_switch(zero_policy_rollout):
    """w_mu = 0: the policy's mean is 0, so a5 = a5_max g(0) = 0 exactly after the switch, while the
    start-up controller drives a5 before it."""
    _, tr, switch = zero_policy_rollout
    assert switch == pytest.approx(3.3)
    n = int(round(DURATION / robot.LEARN_DT))
    assert {k: v.shape[0] for k, v in tr.items()} == {k: n for k in tr}
    start = tr["t"] - robot.LEARN_DT  # the logged t is the step's end; a5 is chosen at its start
    after, before = start > switch + 1e-4, start < switch - 1e-4
    assert after.sum() > 10 and before.sum() > 100
    np.testing.assert_array_equal(tr["a5"][after], 0.0)
    assert np.abs(tr["a5"][before]).max() > 0.1 and tr["a5"][before][-1] != 0.0
    assert not tr["fell"].any()


def test_traces_are_the_robot_state(zero_policy_rollout):
    """qpos is MuJoCo's (free joint first: the pelvis starts at the origin and stands), the CPG
    outputs oscillate, and the figure is written."""
    m, tr, switch = zero_policy_rollout
    assert tr["qpos"].shape[1] == m.nq
    np.testing.assert_allclose(tr["qpos"][0, :2], 0.0, atol=0.02)
    assert 0.1 < tr["qpos"][:, 2].min() < tr["qpos"][:, 2].max() < 0.6
    assert np.ptp(tr["dqz"]) > 0.5 and np.ptp(tr["dqx"]) > 0.5
    assert np.abs(tr["roll"]).max() > np.radians(1.0)


def test_figure_is_written(zero_policy_rollout, tmp_path):
    _, tr, switch = zero_policy_rollout
    render.write_figure(tr, tmp_path / "cpg.png", switch, "zero policy")
    assert (tmp_path / "cpg.png").stat().st_size > 20000


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--policy", "p.npz", "--run", "r", "--lane", "0"], "not both"),
        (["--run", "r"], "go together"),
        (["--lane", "0"], "go together"),
        (["--policy", "missing.npz"], "missing.npz: no such policy file"),
        (["--run", ".", "--lane", "0"], "not a run directory"),
        (["--policy", "p.npz", "--stepping"], "start-up controller"),
    ],
)
def test_bad_choices_are_one_line_errors(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.npz").write_bytes(b"")
    assert cli.main(["render", "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--duration", "nan"], "--duration must be a finite number"),
        (["--duration", "inf"], "--duration must be a finite number"),
        (["--duration", "0.01"], "--duration must be in [0.032, 120] s"),
        (["--duration", "0"], "--duration must be in [0.032, 120] s"),
        (["--fps", "0"], "--fps must be in (0, 62.5]"),
        (["--fps", "-3"], "--fps must be in (0, 62.5]"),
        (["--fps", "100"], "--fps must be in (0, 62.5]"),
        (["--fps", "nan"], "--fps must be a finite number"),
        (["--k5", "nan"], "--k5 must be a finite number"),
        (["--slope", "inf"], "--slope must be a finite number"),
        (["--lane", "-1", "--run", "r"], "--lane must be >= 0"),
        (["--width", "0"], "--width must be a positive number of pixels"),
        (["--height", "-48"], "--height must be a positive number of pixels"),
        (["--width", "641"], "--width 641 exceeds the model's offscreen buffer (640 x 480 pixels"),
        (["--height", "481", "--format", "gif"], "--height 481 exceeds the model's offscreen buffer"),
        (["--width", "401", "--format", "mp4"], "--width must be even for MP4"),
    ],
)
def test_bad_numbers_are_one_line_errors(argv, message, tmp_path, capsys):
    """Every numeric option is checked before anything runs; the offscreen buffer is the model's
    <visual><global offwidth="640" offheight="480">."""
    assert cli.main(["render", "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_policy_clip_must_last_past_the_switch(tmp_path, capsys):
    """A policy clip that ends before the switch to the policy (3.3 s) would show only the start-up
    controller: refused, naming the switch time."""
    path = _policy_file(tmp_path, lambda net: np.zeros(net.centres.shape[0]))
    argv = ["render", "--out", str(tmp_path / "out"), "--policy", str(path), "--duration", "3.3"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "ends before the policy takes over at 3.30 s" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def _env(**set_vars):
    """The environment of a fresh `cpgjax render`: no GL choice, no display, `set_vars` on top."""
    env = {
        k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
    }
    return {**env, **set_vars}


def _render(argv, env, timeout=900):
    with warnings.catch_warnings():  # fork + exec: JAX's at-fork warning does not apply
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        return subprocess.run(
            [sys.executable, "-m", "cpgjax.cli", "render", *argv],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
            stdin=subprocess.DEVNULL,
        )


def _chosen(stderr: str) -> str | None:
    """The backend of cpgjax render's "rendering with MUJOCO_GL=..." line, None without one."""
    said = [ln for ln in stderr.splitlines() if ln.startswith("cpgjax render: rendering with MUJOCO_GL=")]
    return said[0].split("MUJOCO_GL=")[1].split()[0] if said else None


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """Short clips from fresh interpreters sharing one compilation cache (only the first compiles):
    "mp4" with MUJOCO_GL unset (cpgjax render chooses), "gif" with the chosen backend set by hand,
    "no_encoder" with an ffmpeg that fails at once."""
    root = tmp_path_factory.mktemp("clips")
    env = _env(CPGJAX_COMPILATION_CACHE=str(root / "xla"))
    runs = {"mp4": _render(["--out", str(root / "mp4"), *CLIP], env)}
    backend = _chosen(runs["mp4"].stderr) or "egl"
    runs["gif"] = _render(["--out", str(root / "gif"), "--format", "gif", *CLIP], {**env, "MUJOCO_GL": backend})
    runs["no_encoder"] = _render(
        ["--out", str(root / "no_encoder"), "--format", "mp4", *CLIP],
        {**env, "MUJOCO_GL": backend, "IMAGEIO_FFMPEG_EXE": "/bin/false"},
    )
    return root, runs


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # imageio-ffmpeg reads through fork + exec
def test_mp4_with_the_backend_chosen_before_mujoco_is_imported(clips):
    """With MUJOCO_GL unset and no display, `python -m cpgjax.cli render` picks a backend before any
    subcommand module imports mujoco (mujoco's own default, glfw, needs a display), says which on one
    line, and writes a real H.264 clip: every 3rd learning step, 64 x 48."""
    import imageio.v2 as imageio
    import imageio_ffmpeg

    root, runs = clips
    r = runs["mp4"]
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("rendering with MUJOCO_GL=") == 1, r.stderr
    assert _chosen(r.stderr) in ("egl", "osmesa"), r.stderr
    path = root / "mp4" / "rollout.mp4"
    assert f"wrote {path}" in r.stdout and (root / "mp4" / "cpg.png").stat().st_size > 20000
    assert sorted(p.name for p in (root / "mp4").iterdir()) == ["cpg.png", "rollout.mp4"]  # no partial file
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    assert frames == CLIP_FRAMES
    with imageio.get_reader(path) as reader:
        meta = reader.get_meta_data()
        first = reader.get_data(0)
    assert meta["size"] == CLIP_SIZE and meta["codec"] == "h264"
    assert meta["fps"] == pytest.approx(20.83, abs=0.01)
    assert first.shape == (48, 64, 3) and np.ptp(first) > 50  # an image, not a blank frame


def test_gif_with_the_backend_set_by_hand(clips):
    """A MUJOCO_GL set by the user is used as it is (and said so); the GIF has the same frames, 50 ms
    each (GIF's 10 ms units, nearest to 1 / 20.83 Hz), looping."""
    from PIL import Image

    root, runs = clips
    r = runs["gif"]
    assert r.returncode == 0, r.stderr
    assert "(set in the environment)" in r.stderr
    with Image.open(root / "gif" / "rollout.gif") as im:
        assert (im.n_frames, im.size) == (CLIP_FRAMES, CLIP_SIZE)
        assert im.info["duration"] == 50 and im.info["loop"] == 0


def test_an_encoder_failure_names_the_encoder(clips):
    """An ffmpeg that fails: the figure stays, the one-line message names the file and the encoder
    (not the GL backend, which worked), no partial video is left, exit 1."""
    root, runs = clips
    r = runs["no_encoder"]
    lines = [ln for ln in r.stderr.splitlines() if "no video" in ln]
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert f"{root / 'no_encoder' / 'rollout.mp4'}: encoding the MP4 with imageio-ffmpeg failed" in lines[0]
    assert "MUJOCO_GL" not in lines[0] and "Traceback" not in r.stderr
    assert sorted(p.name for p in (root / "no_encoder").iterdir()) == ["cpg.png"]


@pytest.mark.parametrize(
    "set_vars, message",
    [
        ({}, "no MuJoCo GL backend can create an offscreen OpenGL context here (tried egl: "),
        ({"MUJOCO_GL": "egl"}, "MUJOCO_GL=egl (set in the environment) cannot create an offscreen OpenGL"),
    ],
)
def test_no_working_backend_is_one_error_line(set_vars, message, tmp_path):
    """PyOpenGL told to use GLX (PYOPENGL_PLATFORM=x11) and no display: neither EGL nor OSMesa can
    load. One line says what was tried and what to install, exit 2, before anything runs."""
    r = _render(["--out", str(tmp_path / "out"), *CLIP], _env(PYOPENGL_PLATFORM="x11", **set_vars), timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("cpgjax render: error: "), r.stderr
    assert message in r.stderr and "libegl1" in r.stderr and "libosmesa6" in r.stderr
    if not set_vars:
        assert "osmesa: " in r.stderr and "glfw: not tried, no display" in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "fmt, blocked, message",
    [
        ("mp4", "imageio_ffmpeg", "writing MP4 needs imageio-ffmpeg: pip install 'cpgjax[render]'"),
        ("gif", "imageio", "writing GIF needs imageio: pip install 'cpgjax[render]'"),
    ],
)
def test_a_missing_video_writer_is_said_before_anything_runs(fmt, blocked, message, tmp_path, capsys, monkeypatch):
    """Without the `render` extra the video cannot be written: one line naming the package, exit 2,
    before the rollout (a None in sys.modules makes the import fail as if it were not installed)."""
    monkeypatch.setitem(sys.modules, blocked, None)
    assert cli.main(["render", "--out", str(tmp_path / "out"), "--format", fmt, *CLIP]) == 2
    err = capsys.readouterr().err
    assert err == f"cpgjax render: error: {message}\n"
    assert not (tmp_path / "out").exists()
