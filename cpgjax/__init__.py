"""cpgjax: Endo et al. (IJRR 2008) CPG-based biped learning, batched in JAX and MJX."""

__version__ = "0.1.0"
