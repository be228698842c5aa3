"""Where the repository's data folders are: `mjcf/` (robot models) and `sweeps/` (sweep files).

In a source checkout (and an editable install) they sit beside the package, at the repository's
top level. A built wheel carries them inside the package as `cpgjax/mjcf` and `cpgjax/sweeps`
(pyproject.toml's package-dir maps them), so `pip install .` works without the checkout.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE = Path(__file__).resolve().parent


def data_path(folder: str, *parts: str, package: Path = PACKAGE) -> Path:
    """`folder/parts...` beside the package (source checkout) if it exists there, else inside it
    (installed wheel). folder: "mjcf" or "sweeps"."""
    beside = package.parent / folder
    return (beside if beside.is_dir() else package / folder).joinpath(*parts)
