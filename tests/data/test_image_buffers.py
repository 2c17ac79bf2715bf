"""The loader's batch buffers are lent: a block comes back only once nothing derived from its lease is left."""

import gc

import jax
import numpy as np
import pytest

from data_pipelines.loader import ImageBuffers

SHAPE = (2, 3, 4)


def _block(a):
    return a.base.base.obj  # the pool's block under an array `get` lent (lease.reshape -> lease -> memoryview)


@pytest.mark.parametrize("keep", [lambda x: x, lambda x: x[1:], lambda x: x.reshape(-1), memoryview],
                         ids=["array", "view", "reshape", "memoryview"])
def test_a_block_comes_back_once_its_lease_is_gone(keep):
    pool = ImageBuffers(4)
    a = pool.get(SHAPE, np.uint8)
    a[:] = 7
    first = _block(a)
    kept = keep(a)
    del a
    gc.collect()
    b = pool.get(SHAPE, np.uint8)
    assert _block(b) is not first  # still held through `kept`: another block
    b[:] = 0
    assert (np.asarray(kept) == 7).all()
    del b, kept
    gc.collect()
    assert _block(pool.get(SHAPE, np.uint8)) is first  # let go of: lent again


def test_a_jax_array_of_a_batch_is_never_overwritten():
    pool = ImageBuffers(4)
    a = pool.get(SHAPE, np.uint8)
    a[:] = 7
    kept = jax.device_put(a)  # a copy, or sharing the memory (and then holding the lease)
    del a
    for _ in range(3):
        pool.get(SHAPE, np.uint8)[:] = 0
    np.testing.assert_array_equal(np.asarray(kept), np.full(SHAPE, 7, np.uint8))


def test_another_shape_gets_another_block_and_the_oldest_blocks_are_released():
    dropped = []
    pool = ImageBuffers(2, release=dropped.append)
    held = [pool.get(SHAPE, np.uint8) for _ in range(3)]
    assert len({id(_block(h)) for h in held}) == 3 and dropped == [_block(held[0])]
    other = pool.get((5,), np.uint8)
    assert other.shape == (5,) and dropped[-1] is _block(held[1])
