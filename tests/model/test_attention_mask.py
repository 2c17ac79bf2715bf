"""Seer mask rules, token by token (reference section 1.2)."""

from dataclasses import replace

import jax
import numpy as np
import pytest

from seer_jax.config import SEER, ModelConfig, get_preset
from seer_jax.model.attention_mask import build_mask, layout_of, mask_for, sample_mask

GROUP_A = ["L", "S", "Ip0", "Iw0", "Cp", "Cw"]


def small_cfg(**flags) -> ModelConfig:
    """The worked example: K=3, Q=1, No=1 (2 FRS), A=2, so T=10: L S Ip Iw Cp Cw Fp Fw A0 A1."""
    return replace(SEER, seq_len=3, num_resampler_query=1, num_obs_token_per_image=1, action_pred_steps=2, **flags)


def visible(mask: np.ndarray, cfg: ModelConfig, t: int, name: str) -> set[tuple[int, str]]:
    lay = layout_of(cfg)
    names = lay.names()
    row = t * lay.tokens_per_step + names.index(name)
    cols = np.flatnonzero(np.asarray(mask)[row])
    return {(int(c) // lay.tokens_per_step, names[int(c) % lay.tokens_per_step]) for c in cols}


def at(ts, names):
    return {(t, n) for t in ts for n in names}


def test_layout_of_the_paper_presets():
    lay = layout_of(SEER)
    assert (lay.num_a, lay.num_b, lay.tokens_per_step) == (16, 21, 37)
    assert list(lay.frs) == list(range(16, 34)) and list(lay.inv) == [34, 35, 36]
    assert (lay.cls_primary, lay.cls_wrist) == (14, 15)
    large = layout_of(get_preset("seer_large").model)
    assert (large.num_a, large.num_b, large.tokens_per_step) == (36, 35, 71)
    assert build_mask(SEER).shape == (370, 370)
    assert build_mask(get_preset("calvin_pretrain").model).shape == (518, 518)
    assert build_mask(get_preset("libero_finetune").model).shape == (259, 259)


def test_worked_example_finetune():
    cfg = small_cfg()
    m = build_mask(cfg)
    assert visible(m, cfg, 1, "A0") == at([0, 1], GROUP_A) | at([1], ["Fp0", "Fw0"])
    assert visible(m, cfg, 1, "Fp0") == at([0, 1], GROUP_A)
    assert visible(m, cfg, 1, "L") == at([0, 1], GROUP_A)


def test_worked_example_pretrain():
    cfg = small_cfg(atten_goal=1, atten_goal_state=True, atten_only_obs=True)
    m = build_mask(cfg)
    assert visible(m, cfg, 0, "Fp0") == at([0], GROUP_A) | {(1, "S")}
    assert visible(m, cfg, 1, "A0") == at([1], ["Ip0", "Iw0", "Cp", "Cw", "Fp0", "Fw0"])
    proprio = replace(cfg, attn_robot_proprio_state=True)
    assert visible(build_mask(proprio), proprio, 1, "A0") == at([1], ["S", "Ip0", "Iw0", "Cp", "Cw", "Fp0", "Fw0"])
    # The last timestep has no goal inside the window.
    assert visible(m, cfg, 2, "Fp0") == at([0, 1, 2], GROUP_A)


@pytest.mark.parametrize("flags", [{}, dict(atten_goal=1, atten_goal_state=True, atten_only_obs=True)])
def test_rules_for_every_token_group(flags):
    cfg = small_cfg(**flags)
    m = build_mask(cfg)
    lay = layout_of(cfg)
    for t in range(cfg.seq_len):
        for name in lay.names():
            keys = visible(m, cfg, t, name)
            # Rule 1: nothing from a later timestep, except the goal state of rule 5.
            future = {k for k in keys if k[0] > t}
            if flags and name in ("Fp0", "Fw0") and t + 1 < cfg.seq_len:
                assert future == {(t + 1, "S")}
            else:
                assert future == set()
            # Rule 2: no readout of another timestep, and a readout of this timestep only from INV rows.
            readouts = {k for k in keys if k[1] in ("Fp0", "Fw0", "A0", "A1")}
            if name.startswith("A"):
                assert readouts == at([t], ["Fp0", "Fw0"])  # rule 3
            else:
                assert readouts == set()
            # Group A rows see all group A of <= t (bidirectional in the block).
            if name in GROUP_A:
                assert keys == at(range(t + 1), GROUP_A)


def test_ablation_inv_without_frs():
    cfg = small_cfg(inv_sees_frs=False)
    assert visible(build_mask(cfg), cfg, 1, "A0") == at([0, 1], GROUP_A)
    pt = small_cfg(inv_sees_frs=False, atten_goal=1, atten_goal_state=True, atten_only_obs=True)
    assert visible(build_mask(pt), pt, 1, "A0") == at([1], ["Ip0", "Iw0", "Cp", "Cw"])
    assert visible(build_mask(pt), pt, 0, "Fp0") == at([0], GROUP_A) | {(1, "S")}  # FRS rows unchanged


def test_goal_state_needs_both_flags():
    only_goal = small_cfg(atten_goal=1)
    assert visible(build_mask(only_goal), only_goal, 0, "Fp0") == at([0], GROUP_A)


def test_real_configuration_counts():
    calvin_pt = get_preset("calvin_pretrain").model
    lay = layout_of(calvin_pt)
    m = build_mask(calvin_pt)
    t = lay.tokens_per_step
    frs_row = 5 * t + lay.frs[0]
    assert m[frs_row].sum() == 97
    assert m[frs_row, 9 * t + 1]  # the goal state at t + 4
    assert m[frs_row, : 6 * t].sum() == 96
    inv_row = 5 * t + lay.inv[0]
    assert m[inv_row].sum() == 32  # 14 image/CLS + 18 FRS
    libero_pt = get_preset("libero_pretrain").model
    lm = np.asarray(mask_for(libero_pt, "pretrain", train=True, key=jax.random.key(3)))
    ll = layout_of(libero_pt)
    for step in range(libero_pt.seq_len):
        for a in ll.inv:
            assert lm[step * ll.tokens_per_step + a].sum() == 23  # 14 image/CLS + 9 of 18 FRS


def test_random_frs_drop():
    cfg = get_preset("libero_pretrain").model
    lay = layout_of(cfg)
    t = lay.tokens_per_step
    m1 = np.asarray(sample_mask(cfg, jax.random.key(0)))
    m2 = np.asarray(sample_mask(cfg, jax.random.key(1)))
    assert not np.array_equal(m1, m2)  # a fresh draw per key
    np.testing.assert_array_equal(m1, np.asarray(sample_mask(cfg, jax.random.key(0))))
    base = build_mask(cfg)
    changed = np.argwhere(m1 != base)
    rows_ok = {s * t + a for s in range(cfg.seq_len) for a in lay.inv}
    for r, c in changed:
        assert r in rows_ok and c // t == r // t and c % t in lay.frs  # only INV->current-FRS entries change
    for s in range(cfg.seq_len):
        rows = [s * t + a for a in lay.inv]
        frs_cols = [s * t + f for f in lay.frs]
        sub = m1[np.ix_(rows, frs_cols)]
        assert (sub == sub[0]).all()  # the same FRS subset for every INV of the block
        assert sub[0].sum() == 9
    # The drop is uniform over FRS tokens: each is hidden about half of the time over many draws.
    keys = jax.random.split(jax.random.key(7), 200)
    drops = np.stack([~np.asarray(sample_mask(cfg, k))[lay.inv[0], list(lay.frs)] for k in keys])
    assert np.all(np.abs(drops.mean(0) - 0.5) < 0.15)
    # Finetune / eval masks are fixed; pretraining without a key is an error.
    np.testing.assert_array_equal(np.asarray(mask_for(cfg, "pretrain", train=False)), base)
    with pytest.raises(ValueError, match="key"):
        mask_for(cfg, "pretrain", train=True)


def test_every_row_sees_something():
    for name in ("seer", "calvin_pretrain", "libero_pretrain", "calvin_large_pretrain"):
        m = np.asarray(mask_for(get_preset(name).model, "pretrain", train=True, key=jax.random.key(0)))
        assert m.sum(1).min() >= 16
