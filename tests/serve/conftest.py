"""Shared by the export and server tests: tiny random weights with distinct [INV] tokens, an instruction table."""

import jax
import numpy as np
import pytest

from seer_jax.config import get_preset
from seer_jax.model.seer import init_params

CFG = get_preset("tiny")
TEXTS = ("open the drawer", "push the block")


@pytest.fixture(scope="session")
def tiny_params():
    p = init_params(CFG.model, jax.random.key(0))
    # trained [INV] tokens differ per chunk step; at init they are all zero (and so are the chunk's steps)
    return {**p, "inv_tokens": jax.random.normal(jax.random.key(1), p["inv_tokens"].shape)}


@pytest.fixture(scope="session")
def tiny_table():
    rng = np.random.default_rng(1)
    return {t: rng.normal(size=CFG.model.text_embed_dim).astype(np.float32) for t in TEXTS}
