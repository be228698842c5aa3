"""The `cpgjax` command's shell (cpgjax/cli.py): --version, a help text for every option of every
subcommand, one error line (exit 2) for errors a user can fix, and a clean stdout."""

import argparse
import errno
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cpgjax
from cpgjax import cli, robot

REPO = Path(__file__).resolve().parents[1]


def test_version_is_the_packages(capsys):
    """`cpgjax --version` prints pyproject.toml's version (as installed) and exits 0."""
    version = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out == f"cpgjax {version}\n"
    assert cpgjax.__version__ == version


def _options(parser: argparse.ArgumentParser, where: str):
    """(where, option) of every argument of `parser` and of its subcommands, but -h."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _options(sub, f"{where} {name}")
        elif not isinstance(action, argparse._HelpAction):
            yield where, "/".join(action.option_strings) or action.dest, action


@pytest.mark.parametrize("command", list(cli.SUBCOMMANDS))
def test_every_option_has_a_help_text(command):
    """`cpgjax CMD --help` documents every option: none has an empty help."""
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    assert sub.description, f"cpgjax {command} has no description"
    bare = [
        f"{where} {opt}" for where, opt, action in _options(sub, f"cpgjax {command}") if not (action.help or "").strip()
    ]
    assert not bare, f"options without a help text: {', '.join(bare)}"


def test_the_top_level_options_have_help():
    bare = [
        opt
        for where, opt, action in _options(cli.build_parser(), "cpgjax")
        if where == "cpgjax" and not (action.help or "").strip()
    ]
    assert not bare


@pytest.mark.parametrize("out, cause", [("taken", "File exists"), ("taken/sub", "Not a directory")])
def test_an_os_error_is_one_line_naming_the_file(out, cause, tmp_path, capsys):
    """--out that cannot be a folder (a file is in the way): `cpgjax render: error: PATH: cause`, exit 2,
    no traceback."""
    (tmp_path / "taken").write_text("a file")
    assert cli.main(["render", "--out", str(tmp_path / out), "--duration", "0.5"]) == 2
    assert capsys.readouterr().err == f"cpgjax render: error: {tmp_path / out}: {cause}\n"


def test_error_line_names_the_file_of_real_os_errors(tmp_path):
    """IsADirectoryError, NotADirectoryError, FileNotFoundError and a rename's two paths, as the
    operating system raises them."""
    (tmp_path / "f").write_text("x")
    cases = [
        (lambda: open(tmp_path, "w"), f"{tmp_path}: Is a directory"),
        (lambda: open(tmp_path / "f" / "g"), f"{tmp_path / 'f' / 'g'}: Not a directory"),
        (lambda: open(tmp_path / "none.npz", "rb"), f"{tmp_path / 'none.npz'}: No such file or directory"),
        (
            lambda: (tmp_path / "none").rename(tmp_path / "x"),
            f"{tmp_path / 'none'} -> {tmp_path / 'x'}: No such file or directory",
        ),
    ]
    for act, line in cases:
        with pytest.raises(OSError) as e:
            act()
        assert cli.error_line(e.value) == line


def test_error_line_of_a_full_disk():
    """ENOSPC from /dev/full, the device that is always full: the cause, on one line."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    with pytest.raises(OSError) as e:
        with open("/dev/full", "w") as f:
            f.write("x")
    assert e.value.errno == errno.ENOSPC
    assert "No space left on device" in cli.error_line(e.value)


def test_error_line_names_a_broken_npz(tmp_path):
    """A .npz that is not a zip archive (its zip header, then garbage): the file and the cause."""
    bad = tmp_path / "trial_0001.npz"
    bad.write_bytes(b"PK\x03\x04" + bytes(60))
    with pytest.raises(zipfile.BadZipFile) as e:
        np.load(bad)
    line = cli.error_line(e.value)
    assert line.startswith(f"{bad}: not a valid .npz (zip) file (") and "\n" not in line


def test_error_line_is_one_line():
    assert cli.error_line(ValueError("first\n  second\n")) == "first second"


def test_stdout_is_only_the_output():
    """mujoco.mjx's note that warp is missing does not reach stdout (where --json and piped output
    go): a fresh `python -m cpgjax.cli --version` prints its one line."""
    r = subprocess.run(
        [sys.executable, "-m", "cpgjax.cli", "--version"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout == f"cpgjax {cpgjax.__version__}\n"
    assert "warp" not in r.stderr.lower()


def test_warp_is_explained_when_asked_for():
    """physics_impl "warp" where warp-lang is missing: one ValueError that gives mujoco.mjx's reason
    once and what to install, in the product's own terms."""
    if not robot.warp_missing():
        pytest.skip("warp is importable here")
    with pytest.raises(ValueError) as e:
        robot.physics(impl="warp")
    msg = str(e.value)
    assert msg.startswith("physics_impl 'warp' cannot run here: the warp-lang package is not importable (")
    assert "pip install 'mujoco-mjx[warp]'" in msg and msg.count("No module named") <= 1
    assert msg.endswith(": pip install 'mujoco-mjx[warp]' (the warp-lang this mujoco-mjx pins)")  # and nothing else
