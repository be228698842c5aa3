"""File errors are one line naming the file and the cause, and leave nothing half-written.

- every .npz read (policy files, run-directory snapshots, `cpgjax evaluate --run`) refuses a truncated,
  random, empty, single-.npy, pickled or damaged-compressed file with "FILE: not a readable .npz
  (truncated or corrupt: CAUSE)";
- a policy write into a full or read-only filesystem is one OSError naming the file; no temporary file
  is left, an existing file is untouched; a written policy has the mode ordinary file creation gives;
- a checkpoint save that the filesystem refuses (ENOSPC on a small tmpfs, EROFS after a read-only
  remount, EFBIG under RLIMIT_FSIZE) is one OSError naming the directory, the step and the errno's
  message, with nothing else on stderr (checked in a fresh Python: no orbax worker-thread traceback,
  no closed-event-loop message of writes still in flight); the partial step is removed, the previous
  checkpoint stays the latest and restores;
- a corrupt checkpoint names the step directory to delete and the step a rerun then resumes from;
- `cpgjax evaluate` refuses bad numbers in its options before any work, and every option has a help.

Faults are the operating system's: a tmpfs mounted in the test (skipped where mounting is not
permitted), a read-only remount, RLIMIT_FSIZE in a subprocess.
"""

import argparse
import contextlib
import errno
import io
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from cpgjax import checkpoint, cli, evaluate, export, learner, ngnet, reward, robot, rundir, startup
from cpgjax import policy, sweep, trial
from cpgjax.commands import evaluate as evaluate_cmd


@contextlib.contextmanager
def tmpfs(path, size: int):
    """A tmpfs of `size` bytes mounted on `path` for the block; skip where mounting is not permitted
    (it needs root with CAP_SYS_ADMIN)."""
    path.mkdir(parents=True, exist_ok=True)
    try:
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True
        )
    except FileNotFoundError:
        pytest.skip("no mount command to make a small filesystem")
    if r.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=True)


def remount(path, mode: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{mode}", str(path)], check=True)


def one_line(exc) -> str:
    """str(exc), checked to be one line with no exception chained to it (a traceback would show both)."""
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text
    assert exc.__cause__ is None and (exc.__context__ is None or exc.__suppress_context__)
    return text


# ------------------------------------------------------------------------------------------------
# reading .npz files
# ------------------------------------------------------------------------------------------------


def _npz_bytes(save=np.savez, **arrays) -> bytes:
    buf = io.BytesIO()
    save(buf, **arrays)
    return buf.getvalue()


def _damaged() -> dict[str, tuple[bytes, str]]:
    """name -> (file contents, the cause the message gives)."""
    good = _npz_bytes(w_mu=np.arange(225, dtype=np.float32), trial=np.int32(50))
    zipped = bytearray(_npz_bytes(np.savez_compressed, w_mu=np.arange(4000, dtype=np.float32)))
    zipped[300:340] = b"\xff" * 40
    return {
        "truncated": (good[: len(good) // 2], "zipfile.BadZipFile"),
        "cut_end": (good[:-5], "zipfile.BadZipFile"),
        "random": (np.random.default_rng(0).bytes(2000), "not a zip archive"),
        "empty": (b"", "empty file"),
        "npy": (_npy(), "a single .npy array, not an .npz archive"),
        "pickled": (_npz_bytes(o=np.array([{"x": 1}], dtype=object)), "Object arrays cannot be loaded"),
        "bad_deflate": (bytes(zipped), "zlib.error"),
    }


def _npy() -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.arange(3))
    return buf.getvalue()


@pytest.mark.parametrize("name", sorted(_damaged()))
def test_a_damaged_npz_is_one_line_naming_the_file(tmp_path, name):
    data, cause = _damaged()[name]
    path = tmp_path / f"{name}.npz"
    path.write_bytes(data)
    for reader in ("read_policy_file", "read_snapshot", "read_npz"):  # the one reader behind all three
        with pytest.raises(policy.PolicyFileError) as e:
            getattr(policy, reader)(path)
        msg = one_line(e.value)
        assert msg.startswith(f"{path}: not a readable .npz (truncated or corrupt: "), msg
        assert cause in msg


# ------------------------------------------------------------------------------------------------
# `cpgjax evaluate --run`: its sweep.json and snapshots
# ------------------------------------------------------------------------------------------------

SWEEP = """
[sweep]
name = "file_errors"
[[experiment]]
name = "a"
count = 1
"""


@pytest.fixture()
def run_dir(tmp_path):
    out = tmp_path / "run"
    sw = sweep.parse(SWEEP, "file_errors.toml")
    out.mkdir()
    rundir.write_json(out / "sweep.json", sweep.resolved(sw))
    from cpgjax import batch

    pol = batch.SnapshotWriter(sw.params[0].net)
    w = np.zeros(sw.params[0].net.centres.shape[0], np.float32)
    for n in (50, 100):
        pol.save(batch.lane_dir(out, 0) / f"trial_{n:06d}.npz", 0, n, w, w, np.float32(-1.0))
    return out


def test_evaluate_names_a_damaged_snapshot_of_a_run(run_dir):
    assert [p.meta["trial"] for p in evaluate.policies_from_run(run_dir, 0, "snapshots")] == [50, 100]
    snap = run_dir / "snapshots" / "lane_000" / "trial_000100.npz"
    snap.write_bytes(snap.read_bytes()[:300])
    for which in ("snapshots", "latest"):
        with pytest.raises(ValueError) as e:
            evaluate.policies_from_run(run_dir, 0, which)
        assert one_line(e.value).startswith(f"{snap}: not a readable .npz (truncated or corrupt: ")


def test_evaluate_names_an_unreadable_sweep_json(run_dir):
    (run_dir / "sweep.json").write_text('{"lanes": [')
    with pytest.raises(ValueError, match=rf"^{run_dir / 'sweep.json'}: unreadable resolved sweep"):
        evaluate.policies_from_run(run_dir, 0)
    (run_dir / "sweep.json").write_text('{"name": "x"}')
    with pytest.raises(ValueError, match=r"sweep.json: unreadable resolved sweep \(no lanes: KeyError"):
        evaluate.policies_from_run(run_dir, 0)


# ------------------------------------------------------------------------------------------------
# writing policy files
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lane_and_state():
    net = ngnet.ngnet_grid()
    lp = trial.LaneParams(
        env=robot.env_params(),
        learner=learner.kimura_params(),
        startup=startup.startup_params(),
        reward=reward.reward_params(k_S=1.0),
        trial=trial.trial_params(),
        net=net,
    )
    return lp, learner.init(net)


@contextlib.contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def test_a_policy_file_gets_the_mode_of_ordinary_files(tmp_path, lane_and_state):
    lp, st = lane_and_state
    for mask, mode in ((0o022, 0o644), (0o027, 0o640)):
        with umask(mask):
            path = export.export_policy(tmp_path / f"p{mask:o}.npz", st, lp)
        assert path.stat().st_mode & 0o777 == mode


def test_a_policy_write_to_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, lane_and_state):
    lp, st = lane_and_state
    size = export.export_policy(tmp_path / "probe.npz", st, lp).stat().st_size
    with tmpfs(tmp_path / "small", size + size // 2 + 4096) as d:  # room for one file, not two
        path = export.export_policy(d / "p.npz", st, lp)
        before = path.read_bytes()
        with pytest.raises(OSError) as e:
            export.export_policy(path, st._replace(w_mu=st.w_mu + 1), lp)
        assert e.value.errno == errno.ENOSPC
        assert one_line(e.value) == f"{path}: cannot write the policy file: No space left on device"
        assert path.read_bytes() == before
        assert [p.name for p in d.iterdir()] == ["p.npz"]


def test_a_policy_write_to_a_read_only_directory_is_one_line(tmp_path, lane_and_state):
    lp, st = lane_and_state
    with tmpfs(tmp_path / "ro", 1 << 20) as d:
        remount(d, "ro")
        with pytest.raises(OSError) as e:
            export.export_policy(d / "p.npz", st, lp)
        assert e.value.errno == errno.EROFS
        assert one_line(e.value) == f"{d / 'p.npz'}: cannot write the policy file: Read-only file system"
        assert list(d.iterdir()) == []


# ------------------------------------------------------------------------------------------------
# checkpoints
# ------------------------------------------------------------------------------------------------


def _state(n: int) -> dict:
    return {"w": np.random.default_rng(n).random(n).astype(np.float32), "trial": np.int32(n)}


def _template(n: int):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), _state(n))


def _left(d) -> list[str]:
    return sorted(p.name for p in d.iterdir())


STILL_10 = "the latest checkpoint is still step 10"


def quiet(stderr: str) -> bool:
    """No traceback, logged error or orbax closed-loop message (what a full disk used to print)."""
    return not any(w in stderr for w in ("Traceback", "ERROR", "Event loop is closed"))


def _save_in_a_subprocess(ck, leaves: int, fsize_limit: int | None = None):
    """In a fresh Python (whose stderr shows what a user sees; pytest's hooks would catch some of it):
    checkpoint.save of step 10 (small), then of step 20 (1.6 MB of incompressible data in `leaves`
    arrays), optionally under RLIMIT_FSIZE. Returns (errno, message) of step 20's OSError, stderr."""
    code = textwrap.dedent(f"""
        import json, resource, signal, time
        import numpy as np
        from cpgjax import checkpoint
        limit = {fsize_limit!r}
        if limit is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        ck = {str(ck)!r}
        checkpoint.save(ck, 10, {{"w": np.zeros(1000, np.float32), "trial": np.int32(1000)}}, {{"step": 10}})
        rng = np.random.default_rng(0)
        big = {{f"x{{i:02d}}": rng.random(400_000 // {leaves}, dtype=np.float32) for i in range({leaves})}}
        try:
            checkpoint.save(ck, 20, big, {{"step": 20}})
        except OSError as exc:
            print(json.dumps([exc.errno, str(exc)]))
        time.sleep(1.0)  # writes that were in flight have landed, or failed, by now
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert lines, f"step 20 was saved: {r.stdout} {r.stderr[-2000:]}"
    return (*json.loads(lines[-1]), r.stderr)


@pytest.mark.full
@pytest.mark.parametrize("leaves", [1, 60])  # 60: many writes in flight when the first one fails
def test_a_checkpoint_save_on_a_full_disk_keeps_the_previous_one(tmp_path, leaves):
    with tmpfs(tmp_path / "disk", 1 << 20) as disk:
        ck = disk / "checkpoints"
        code, msg, err = _save_in_a_subprocess(ck, leaves)  # 1.6 MB on a 1 MB disk
        assert code == errno.ENOSPC
        assert msg == f"{ck}: cannot save checkpoint 20: No space left on device; {STILL_10}"
        assert quiet(err), err[-3000:]
        assert _left(ck) == ["10"]  # the partial step 20 (orbax's 20.orbax-checkpoint-tmp) is gone
        S, meta, step = checkpoint.restore(ck, _template(1000))
        assert (step, meta, int(S["trial"])) == (10, {"step": 10}, 1000)
        checkpoint.save(ck, 20, _state(2000), {"step": 20})  # the space it held is free again
        assert checkpoint.latest_step(ck) == 20


def test_a_checkpoint_save_on_a_read_only_disk_keeps_the_previous_one(tmp_path):
    with tmpfs(tmp_path / "disk", 1 << 20) as disk:
        ck = disk / "checkpoints"
        checkpoint.save(ck, 10, _state(1000), {"step": 10})
        remount(disk, "ro")
        try:
            with pytest.raises(OSError) as e:
                checkpoint.save(ck, 20, _state(1000), {"step": 20})
        finally:
            remount(disk, "rw")
        assert e.value.errno == errno.EROFS
        assert one_line(e.value) == f"{ck}: cannot save checkpoint 20: Read-only file system; {STILL_10}"
        assert _left(ck) == ["10"]
        assert checkpoint.restore(ck, _template(1000))[2] == 10


@pytest.mark.full
@pytest.mark.parametrize("leaves", [1, 60])
def test_a_checkpoint_save_over_the_file_size_limit_keeps_the_previous_one(tmp_path, leaves):
    """RLIMIT_FSIZE (EFBIG): works without root."""
    ck = tmp_path / "checkpoints"
    code, msg, err = _save_in_a_subprocess(ck, leaves, fsize_limit=16 * 1024)
    assert code == errno.EFBIG
    assert msg == f"{ck}: cannot save checkpoint 20: File too large; {STILL_10}"
    assert quiet(err), err[-3000:]
    assert _left(ck) == ["10"]
    S, _, step = checkpoint.restore(ck, _template(1000))
    assert step == 10 and int(S["trial"]) == 1000


def test_a_corrupt_checkpoint_names_the_step_to_delete_and_the_one_resumed(tmp_path):
    ck = tmp_path / "checkpoints"
    for s in (10, 20):
        checkpoint.save(ck, s, _state(1000 + s), {"step": s})
    for f in (ck / "20").rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])  # truncated files
    with pytest.raises(checkpoint.CheckpointError) as e:
        checkpoint.restore(ck, _template(1020))
    msg = one_line(e.value)
    assert msg.startswith(f"{ck}: checkpoint 20 is unreadable or corrupt (")
    assert msg.endswith(f"); delete {ck / '20'} to resume from checkpoint 10, or start in a new directory")
    assert "tensorstore_spec" not in msg
    shutil.rmtree(ck / "20")  # as the message says
    S, meta, step = checkpoint.restore(ck, _template(1010))
    assert (step, meta) == (10, {"step": 10})
    for f in (ck / "10").rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"\0garbage")
    with pytest.raises(checkpoint.CheckpointError, match=r"no older checkpoint: delete .*10 to start over"):
        checkpoint.restore(ck, _template(1010))


# ------------------------------------------------------------------------------------------------
# `cpgjax evaluate` options
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "what, args, message",
    [
        ("stability", ["--n-perturb", "0"], r"argument --n-perturb: must be an integer >= 1, got '0'"),
        ("slope", ["--seeds", "-2"], r"argument --seeds: must be an integer >= 1, got '-2'"),
        ("slope", ["--seeds", "1.5"], r"argument --seeds: must be an integer >= 1, got '1.5'"),
        ("slope", ["--max-walk-time", "0"], r"argument --max-walk-time: must be a finite number of seconds > 0"),
        ("transfer", ["--max-walk-time", "nan"], r"argument --max-walk-time: must be a finite number of seconds"),
        ("turning-paths", ["--duration", "inf"], r"argument --duration: must be a finite number of seconds > 0"),
        ("turning-paths", ["--radii", "0.5", "0"], r"argument --radii: must be a nonzero radius in m"),
        ("velocity", ["--seed", "-1"], r"argument --seed: must be an integer in \[0, 2\*\*63\), got '-1'"),
        ("velocity", ["--reference", "nan"], r"argument --reference: must be a finite number, got 'nan'"),
        ("velocity", ["--run", "R", "--lanes", "-1"], r"argument --lanes: must be a lane index >= 0, got '-1'"),
        ("slope", ["--slopes", "-8", "8", "0"], r"LO <= HI and STEP > 0, got -8 8 0$"),
        ("slope", ["--slopes", "8", "-8", "1"], r"--slopes takes LO HI STEP .*, got 8 -8 1$"),
        ("slope", ["--slopes", "-8", "30", "1"], r"--slopes HI = 30 degrees: slope must be in \[-0.3, 0.3\]"),
        ("slope", ["--slopes", "-8", "inf", "1"], r"argument --slopes: must be a finite number, got 'inf'"),
        ("velocity", ["--lanes", "1"], r"--lanes selects lanes of --run: give --run too"),
    ],
)
def test_evaluate_refuses_bad_numbers_before_any_work(tmp_path, capsys, what, args, message):
    out = tmp_path / "out"
    # the missing policy file would be the first thing the work reads
    argv = ["evaluate", "--what", what, "--out", str(out), "--policy", str(tmp_path / "none.npz"), *args]
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse's refusal
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("cpgjax evaluate: error: ")
    assert re.search(message, err), err
    assert not out.exists()


def test_every_evaluate_option_has_a_help():
    parser = argparse.ArgumentParser()
    evaluate_cmd.add_arguments(parser)
    missing = [a.option_strings for a in parser._actions if not a.help]
    assert missing == []


def test_a_policy_file_older_than_an_added_field_reads_as_before():
    # sweeps/policies/reference_k2.npz was written before reward.fall_on_reward existed
    from cpgjax import export, policy

    path = os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "sweeps", "policies", "reference_k2.npz"
    )
    pf = policy.read_policy_file(path)
    assert "fall_on_reward" not in pf.metadata["params"]["reward"]["fields"]
    assert pf.params.reward.fall_on_reward == 0.0
    assert export.load_policy(path).lane_params.reward.fall_on_reward == 0.0
