"""Shared configs for the data tests (datasets are written by the tests themselves)."""

from dataclasses import replace

import pytest

from seer_jax.config import get_preset


def tiny_config(**data):
    """The `tiny` preset (K=4, window 7, A=3, 32 px, pads 2/1) with data fields replaced."""
    cfg = get_preset("tiny")
    return replace(cfg, data=replace(cfg.data, **data))


@pytest.fixture
def tiny():
    return tiny_config
