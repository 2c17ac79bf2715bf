"""The action normaliser, imported from its home `seer_contract.norm_stats` by `seer_jax.policy`, which is being
moved into a package of its own; delete this module when that package imports `seer_contract.norm_stats`."""

from seer_contract.norm_stats import Normalizer  # noqa: F401
