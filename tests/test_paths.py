"""Data folders (cpgjax/paths.py): found beside the package in a checkout, inside it in a wheel,
and a built wheel carries them."""

import shutil
import subprocess
import sys
import zipfile

import pytest

from cpgjax import paths, robot


def test_checkout_layout_is_found():
    assert robot.DEFAULT_XML.is_file() and robot.DEFAULT_XML.parent.name == "mjcf"
    assert paths.data_path("sweeps", "table1_straight.toml").is_file()


def test_installed_layout_is_found(tmp_path):
    pkg = tmp_path / "site" / "cpgjax"
    (pkg / "mjcf").mkdir(parents=True)
    (pkg / "mjcf" / "qrio_like.xml").write_text("<mujoco/>")
    assert paths.data_path("mjcf", "qrio_like.xml", package=pkg) == pkg / "mjcf" / "qrio_like.xml"


@pytest.mark.full
def test_wheel_carries_the_model_and_sweeps(tmp_path):
    root, src = paths.PACKAGE.parent, tmp_path / "src"  # a copy: the build leaves build/ behind
    for name in ("cpgjax", "analysis", "mjcf", "sweeps"):
        shutil.copytree(root / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(root / name, src / name)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(src)],
        check=True,
        capture_output=True,
    )
    (whl,) = tmp_path.glob("cpgjax-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    assert "cpgjax/mjcf/qrio_like.xml" in names
    assert {"cpgjax/sweeps/table1_straight.toml", "cpgjax/sweeps/demo.toml"} <= names
    assert "cpgjax/paths.py" in names and "analysis/table1.py" in names
