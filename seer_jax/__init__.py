"""seer-jax: a JAX/Flax reimplementation of Seer (Predictive Inverse Dynamics Model, ICLR 2025)."""

__version__ = "0.1.0"
