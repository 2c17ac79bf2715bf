"""Gradient accumulation and the two clipping modes of the train step."""

import jax
import numpy as np
import pytest

from seer_jax import parallel
from seer_jax.config import get_preset, override
from seer_jax.model.seer import init_params, split_frozen
from seer_jax.train import optimizer as opt
from seer_jax.train import state as st
from seer_jax.train import step as sp
from seer_jax.train.data import GlobalBatches
from seer_jax.train.synthetic import SyntheticSource
from seer_jax.train.text import InstructionTokenizer

from test_loop import OVERFIT


def _two_steps(cfg, mesh, params, local):
    optimizer = opt.make_optimizer(cfg.train)
    shardings = st.state_shardings(st.abstract_state(cfg, optimizer), mesh)
    state = st.init_state(cfg, optimizer, shardings, jax.tree.map(np.copy, params))
    step = sp.make_train_step(cfg, mesh, optimizer, shardings)
    a = cfg.train.grad_accum
    batch = parallel.global_batch({k: v.reshape(a, -1, *v.shape[1:]) for k, v in local.items()}, mesh, batch_axis=1)
    out = []
    for _ in range(2):  # step 1 runs at LR 0
        state, metrics = step(state, batch)
        out.append(jax.device_get(metrics))
    return jax.device_get(state.params), out


@pytest.fixture(scope="module")
def setup():
    cfg = override(get_preset("tiny"), OVERFIT)  # no dropout: micro-batches draw no different masks
    params = jax.device_get(init_params(cfg.model, jax.random.key(0)))
    gb = GlobalBatches(SyntheticSource(cfg, 8, num_samples=8), cfg, parallel.make_mesh(8, 1), InstructionTokenizer())
    return cfg, params, gb.local()


def test_accumulation_averages_micro_batches(setup):
    """Checked where fp32 rounding cannot blur it: against the same micro-batch shapes computed apart."""
    cfg, params, local = setup
    mesh = parallel.make_mesh(4, 1, devices=jax.devices()[:4])  # micro-batches of 4 on 4 devices
    cfg2 = override(cfg, ["train.grad_accum=2"])
    a = {k: v[:4] for k, v in local.items()}
    b = {k: v[4:] for k, v in local.items()}
    # the accumulated step reports the mean loss and the norm of the mean gradient of its micro-batches
    _, m = _two_steps(cfg2, mesh, params, local)
    trainable, frozen = split_frozen(params)
    loss = sp.make_loss_fn(cfg2, mesh)
    grad = jax.jit(jax.value_and_grad(lambda p, x: loss(p, frozen, x, jax.random.key(0), True)[0]))
    (la, ga), (lb, gb) = grad(trainable, a), grad(trainable, b)
    np.testing.assert_allclose(m[0]["total"], (la + lb) / 2, rtol=1e-6)
    np.testing.assert_allclose(m[0]["grad_norm"], sp.global_norm(jax.tree.map(lambda x, y: (x + y) / 2, ga, gb)),
                               rtol=1e-6)
    # two identical micro-batches update exactly as that micro-batch alone (g/2 + g/2 = g)
    twice, m2 = _two_steps(cfg2, mesh, params, {k: np.concatenate([v, v]) for k, v in a.items()})
    once, m1 = _two_steps(cfg, mesh, params, a)
    np.testing.assert_allclose([x["total"] for x in m2], [x["total"] for x in m1], rtol=1e-6)
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-8), twice, once)


def test_flat_optimizer_updates_as_the_per_tensor_one(setup):
    """`train.flat_optimizer`: one raveled state vector, sharded over an FSDP mesh, the same two updates
    (clip, AdamW, weight decay, schedule) as the per-tensor optimizer."""
    cfg, params, local = setup
    mesh = parallel.make_mesh(4, 2)
    flat_cfg = override(cfg, ["train.flat_optimizer=true"])
    state = st.abstract_state(flat_cfg, opt.make_optimizer(flat_cfg.train))
    trainable = split_frozen(params)[0]
    size = sum(x.size for x in jax.tree.leaves(trainable))
    assert [x.shape for x in jax.tree.leaves(state.opt_state) if x.ndim] == [(size,), (size,)]  # mu, nu
    per_tensor, m = _two_steps(cfg, mesh, params, local)
    flat, m_flat = _two_steps(flat_cfg, mesh, params, local)
    assert m_flat[1]["grad_norm"] == pytest.approx(m[1]["grad_norm"], rel=1e-5)
    assert max(jax.tree.leaves(jax.tree.map(lambda a, b: float(np.abs(a - b).max()), per_tensor, trainable))) > 0
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7), flat, per_tensor)


@pytest.mark.slow
def test_clip_per_microbatch_clips_the_running_sum(setup):
    cfg, params, local = setup
    base = override(cfg, ["train.grad_accum=2", "train.grad_clip=1e-3"])
    mesh4 = parallel.make_mesh(4, 1, devices=jax.devices()[:4])
    once, m_once = _two_steps(base, mesh4, params, local)
    each, m_each = _two_steps(override(base, ["train.clip_per_microbatch=true"]), mesh4, params, local)
    assert m_once[1]["grad_norm"] > 1e-2  # reported before the (effective-batch) clip
    assert m_each[1]["grad_norm"] <= 1e-3 * (1 + 1e-5)  # the accumulated gradient left the loop clipped
    diff = max(jax.tree.leaves(jax.tree.map(lambda a, b: float(np.abs(a - b).max()), once, each)))
    assert diff > 0  # Adam sees differently scaled gradients at step 2 (different moments)


def test_remat_keeps_values_and_gradients(setup):
    """`model.remat` recomputes the backbone and foresight-decoder blocks: same loss and gradients, with
    dropout on, so the recomputed masks must match the first pass. In fp32: under bf16 the recomputation
    rounds differently by a unit in the last place. (Its memory saving shows on the GPU only: XLA's CPU
    memory analysis reports the same temporary size with and without rematerialisation.)"""
    _, params, local = setup
    cfg = override(get_preset("tiny"), ["model.dropout=0.1", "model.attn_dropout=0.1", "train.precision=fp32"])
    mesh = parallel.make_mesh(1, 1, devices=jax.devices()[:1])
    trainable, frozen = split_frozen(params)
    out = []
    for remat in (False, True):
        c = override(cfg, [f"model.remat={remat}"])
        loss = sp.make_loss_fn(c, mesh)
        grad = jax.jit(jax.value_and_grad(lambda p, x: loss(p, frozen, x, jax.random.key(3), True)[0]))
        out.append(grad(trainable, local))
        assert (" remat2[" in str(jax.make_jaxpr(grad)(trainable, local))) == remat  # the flag takes effect
    (l0, g0), (l1, g1) = out
    np.testing.assert_allclose(l1, l0, rtol=1e-6)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8), g1, g0)
