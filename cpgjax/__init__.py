"""cpgjax: Endo et al. (IJRR 2008) CPG-based biped learning, batched in JAX and MJX."""
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("cpgjax")  # pyproject.toml's [project] version, as installed
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
