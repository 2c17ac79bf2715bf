"""Meshes 8x1, 4x2, 2x4, 1x8 compute the same loss and updates, and the FSDP rule really shards."""

import jax
import numpy as np
import pytest
from jax.sharding import PartitionSpec as P

from seer_jax import parallel
from seer_jax.config import get_preset, override
from seer_jax.model.seer import init_params
from seer_jax.train import optimizer as opt
from seer_jax.train import state as st
from seer_jax.train import step as sp
from seer_jax.train.data import GlobalBatches
from seer_jax.train.synthetic import SyntheticSource
from seer_jax.train.text import InstructionTokenizer

MIN_SIZE = 256  # small enough that most tiny-preset matrices are sharded


def test_spec_rule():
    assert parallel.spec_for((384, 1152), 4) == P(None, "fsdp")  # largest divisible axis
    assert parallel.spec_for((1152, 384), 4) == P("fsdp", None)
    assert parallel.spec_for((6, 4096), 4) == P(None, "fsdp")
    assert parallel.spec_for((7, 5001), 4) == P()  # nothing divisible
    assert parallel.spec_for((7, 5001), 7) == P("fsdp", None)
    assert parallel.spec_for((384,), 4) == P()  # below the size threshold
    assert parallel.spec_for((384, 1152), 1) == P()  # no fsdp axis
    assert parallel.mesh_shape(8, -1, 2) == (4, 2) and parallel.mesh_shape(8, 2, -1) == (2, 4)
    with pytest.raises(ValueError, match="does not fit"):
        parallel.mesh_shape(8, 3, 1)


def _run(cfg, mesh, params, local):
    optimizer = opt.make_optimizer(cfg.train)
    shardings = st.state_shardings(st.abstract_state(cfg, optimizer), mesh, MIN_SIZE)
    state = st.init_state(cfg, optimizer, shardings, jax.tree.map(np.copy, params))
    step = sp.make_train_step(cfg, mesh, optimizer, shardings)
    batch = parallel.global_batch({k: v[None] for k, v in local.items()}, mesh, batch_axis=1)
    losses = []
    for _ in range(2):  # the first step runs at LR 0 (warmup from 0, as the reference)
        state, metrics = step(state, batch)
        losses.append(float(metrics["total"]))
    return state, losses


def test_meshes_agree_and_shard():
    cfg = override(get_preset("tiny"), ["train.precision=fp32"])
    params = jax.device_get(init_params(cfg.model, jax.random.key(0)))
    gb = GlobalBatches(SyntheticSource(cfg, 8, num_samples=8), cfg, parallel.make_mesh(8, 1),
                       InstructionTokenizer())
    local = gb.local()
    results = {}
    for shape in [(8, 1), (4, 2), (2, 4), (1, 8)]:
        mesh = parallel.make_mesh(*shape)
        state, losses = _run(cfg, mesh, params, local)
        fsdp = shape[1]
        if fsdp > 1:  # params and Adam moments are split over the fsdp axis
            kernel = state.params["backbone"]["h_0"]["mlp"]["fc1"]["kernel"]  # (32, 128)
            assert kernel.sharding.spec == P(None, "fsdp")
            assert kernel.addressable_shards[0].data.shape == (32, 128 // fsdp)
            mu = state.opt_state[1][0].mu["backbone"]["h_0"]["mlp"]["fc1"]["kernel"]
            assert mu.sharding.spec == P(None, "fsdp")
            for tree in (state.params, state.frozen):
                for path, x in jax.tree_util.tree_leaves_with_path(tree):
                    if x.size >= MIN_SIZE:  # tiny-preset sizes are powers of two: all divisible
                        assert x.sharding.spec != P(), jax.tree_util.keystr(path)
            total = sum(x.nbytes for x in jax.tree.leaves(state.params))
            on_device0 = sum(x.addressable_shards[0].data.nbytes for x in jax.tree.leaves(state.params))
            assert on_device0 < total * (1.5 / fsdp + 0.1)
        results[shape] = (losses, jax.device_get(state.params))
    ref_losses, ref_params = results[(8, 1)]
    assert ref_losses[1] != ref_losses[0]  # the second step saw updated params
    for shape, (losses, p) in results.items():
        np.testing.assert_allclose(losses, ref_losses, rtol=1e-5, err_msg=str(shape))
        moved = jax.tree.map(lambda a, b: np.abs(a - b).max(), p, {k: params[k] for k in p})
        assert max(jax.tree.leaves(moved)) > 1e-5  # params really changed
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7, err_msg=str(shape)),
                     p, ref_params)
