"""qsne_jax: robust navigation under partial observability (QSNE), end to end in JAX."""

__version__ = "0.1.0"
