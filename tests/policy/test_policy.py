"""The policy: cached history == full re-encoding, execution modes, gripper, de-normalisation, episodes."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_contract.norm_stats import Normalizer
from seer_jax.config import get_preset
from seer_jax.model.seer import Seer, clip_normalize, init_params, param_shapes
from seer_jax.policy import (InstructionEncoder, ObservationError, Policy, ensemble, gripper_command, norm_arrays,
                             preprocess_images)

CFG = get_preset("tiny")
M = CFG.model
K, S, A, E = M.seq_len, M.image_size, M.action_pred_steps, M.text_embed_dim
TEXTS = ("open the drawer", "push the block", "lift the red cube")
STATS = {"mode": "mean_std", "fixed_scale": [1.0] * 6,
         "action_stats": {"mean": [0.1, -0.2, 0.3, 0.0, 0.05, -0.05, 0.0], "std": [2.0, 0.5, 1.5, 0.1, 0.2, 0.3, 1.0],
                          "q01": [-1.0] * 7, "q99": [1.0] * 7}}


@pytest.fixture(scope="module")
def params():
    p = init_params(M, jax.random.key(0))
    # trained [INV] tokens differ per chunk step; at init they are all zero (and so are the chunk's steps)
    return {**p, "inv_tokens": jax.random.normal(jax.random.key(1), p["inv_tokens"].shape)}


@pytest.fixture(scope="module")
def table():
    rng = np.random.default_rng(1)
    return {t: rng.normal(size=E).astype(np.float32) for t in TEXTS}


def _obs(rng, n, texts=None, size=S):
    return {"rgb_static": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
            "rgb_gripper": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
            "state": np.concatenate([rng.normal(size=(n, 6)), rng.choice([-1.0, 1.0], (n, 1))], 1).astype(np.float32),
            "instruction": list(texts or [TEXTS[i % len(TEXTS)] for i in range(n)])}


@jax.jit
def _forward(params, images, state, text_feature):
    out = Seer(M).apply({"params": params}, clip_normalize(images)[None], state[None],
                        text_features=text_feature[None], foresight=False)
    return out["arm"][0], jax.nn.sigmoid(out["gripper_logits"][0])


def _full_window(params, frames, text_feature):
    """The reference wrapper: re-encode the last K frames, right-padded with the newest, read at n - 1."""
    window = frames[-K:]
    n = len(window)
    window = window + [window[-1]] * (K - n)
    images = np.stack([np.stack([f["rgb_static"], f["rgb_gripper"]]) for f in window])
    state = np.stack([f["state"] for f in window])
    arm, prob = _forward(params, images, state, text_feature)
    return np.concatenate([np.asarray(arm[n - 1]), np.asarray(prob[n - 1])], -1)


def test_cached_equals_full_reencoding(params, table):
    """Cached, uncached and a direct full-window forward agree at every step, across a mid-run reset of one
    world, before and after the history fills; the instruction is the episode's first."""
    n, steps, reset_at = 2, K + 4, K + 1
    cached = Policy.from_params(params, CFG, num_worlds=n, instruction_features=table)
    full = Policy.from_params(params, CFG, num_worlds=n, instruction_features=table, cache_history=False)
    rng = np.random.default_rng(0)
    history = [[] for _ in range(n)]
    first_text = [None] * n
    for t in range(steps):
        obs = _obs(rng, n, texts=[TEXTS[(t + i) % 3] for i in range(n)])  # instructions change every step
        if t == reset_at:
            cached.reset(np.array([False, True]))
            full.reset(np.array([False, True]))
            history[1], first_text[1] = [], None
        a, b = cached.infer(obs), full.infer(obs)
        np.testing.assert_allclose(a["chunk"], b["chunk"], atol=2e-5)
        np.testing.assert_array_equal(a["actions"][:, 6], b["actions"][:, 6])
        for i in range(n):
            history[i].append({k: obs[k][i] for k in ("rgb_static", "rgb_gripper", "state")})
            first_text[i] = first_text[i] or obs["instruction"][i]
            want = _full_window(params, history[i], table[first_text[i]])
            np.testing.assert_allclose(a["chunk"][i], want, atol=2e-5, err_msg=f"step {t} world {i}")
    np.testing.assert_array_equal(cached.episode_steps, [steps, steps - reset_at])


def test_ensemble_hand_made_chunks():
    k = 0.3
    chunks = np.zeros((2, 3, 3, 7), np.float32)
    # row r = chunk predicted r steps ago; entry r of row r is its prediction for now
    chunks[:, 0, 0], chunks[:, 1, 1], chunks[:, 2, 2] = 1.0, 2.0, 4.0
    chunks[:, 0, 1:] = chunks[:, 1, [0, 2]] = chunks[:, 2, :2] = 100.0  # entries that do not cover now
    valid = np.array([[True, True, True], [True, True, False]])
    got = np.asarray(ensemble(jnp.asarray(chunks), jnp.asarray(valid), k))
    w3 = np.array([np.exp(-2 * k), np.exp(-k), 1.0])  # newest, middle, oldest (j = 0)
    np.testing.assert_allclose(got[0], np.full(7, (w3 @ [1.0, 2.0, 4.0]) / w3.sum()), rtol=1e-6)
    w2 = np.array([np.exp(-k), 1.0])  # two valid: the row 1 step ago is the oldest
    np.testing.assert_allclose(got[1], np.full(7, (w2 @ [1.0, 2.0]) / w2.sum()), rtol=1e-6)
    only_newest = np.asarray(ensemble(jnp.asarray(chunks), jnp.asarray([[True, False, False]] * 2), k))
    np.testing.assert_allclose(only_newest, np.ones((2, 7)))


def test_execution_modes_through_the_policy(params, table):
    """First-action mode executes chunk[0]; ensembling averages the overlapping chunks of consecutive steps
    (hand-computed from the chunks the policy returned) and thresholds the averaged gripper probability."""
    temp = 0.5
    first = Policy.from_params(params, CFG, STATS, num_worlds=2, instruction_features=table,
                               temporal_ensembling=False)
    ens = Policy.from_params(params, CFG, STATS, num_worlds=2, instruction_features=table,
                             temporal_ensembling=True, ensembling_temp=temp)
    assert not CFG.eval.temporal_ensembling and get_preset("libero_finetune").eval.temporal_ensembling
    assert CFG.eval.ensembling_temp == 0.01
    rng = np.random.default_rng(3)
    chunks, start, reset_at = [], np.zeros(2, int), K + 1  # world 1 starts a new episode at reset_at
    for t in range(K + 4):
        obs = _obs(rng, 2)
        if t == reset_at:
            first.reset(np.array([False, True]))
            ens.reset(np.array([False, True]))
            start[1] = t
        a, b = first.infer(obs), ens.infer(obs)
        np.testing.assert_allclose(a["chunk"], b["chunk"], atol=1e-6)
        assert np.abs(a["chunk"][:, 1:] - a["chunk"][:, :1]).max() > 1e-3  # the chunk's steps differ
        chunks.append(a["chunk"])
        np.testing.assert_allclose(a["actions"][:, :6], a["chunk"][:, 0, :6], atol=1e-6)
        np.testing.assert_array_equal(a["actions"][:, 6], np.where(a["chunk"][:, 0, 6] > 0.5, 1.0, -1.0))
        for w_i in range(2):
            preds = [chunks[t - i][w_i, i] for i in range(min(A, t - start[w_i] + 1))][::-1]  # oldest first
            w = np.exp(-temp * np.arange(len(preds)))
            avg = (w / w.sum()) @ np.stack(preds)  # de-normalisation is affine: the average commutes with it
            np.testing.assert_allclose(b["actions"][w_i, :6], avg[:6], atol=1e-5)
            assert b["actions"][w_i, 6] == (1.0 if avg[6] > 0.5 else -1.0)


def test_gripper_threshold():
    p = jnp.asarray([0.0, 0.2, 0.5, 0.5001, 0.9, 1.0])
    np.testing.assert_array_equal(np.asarray(gripper_command(p)), [-1, -1, -1, 1, 1, 1])


def test_denormalisation_matches_the_normalizer(params, table):
    normalizer = Normalizer("mean_std", (1.0,) * 6, STATS["action_stats"])
    arrays = norm_arrays(STATS)
    x = np.random.default_rng(0).uniform(-1, 1, (5, 6)).astype(np.float32)
    np.testing.assert_allclose(x * arrays["arm_scale"] + arrays["arm_offset"], normalizer.arm_inverse(x), rtol=1e-6)
    fixed = norm_arrays({"mode": "fixed", "fixed_scale": [50.0] * 3 + [20.0] * 3})
    np.testing.assert_allclose(fixed["arm_scale"], [0.02] * 3 + [0.05] * 3, rtol=1e-6)
    rng = np.random.default_rng(5)
    obs = _obs(rng, 2)
    raw = Policy.from_params(params, CFG, None, num_worlds=2, instruction_features=table).infer(obs)
    den = Policy.from_params(params, CFG, STATS, num_worlds=2, instruction_features=table).infer(obs)
    np.testing.assert_allclose(den["actions"][:, :6], normalizer.arm_inverse(raw["actions"][:, :6]), atol=1e-5)
    np.testing.assert_allclose(den["chunk"][..., 6], raw["chunk"][..., 6])
    with pytest.raises(ValueError, match="mode"):
        norm_arrays({"fixed_scale": [1.0] * 6})


def test_denormalisation_from_the_loader_metadata():
    """The data loader's metadata holds one normaliser per dataset; the policy uses the one asked for."""
    droid = {"mode": "fixed", "fixed_scale": [50.0] * 3 + [20.0] * 3, "action_stats": {}}
    meta = {"datasets": [{"name": "droid", "normalization": droid}, {"name": "calvin", "normalization": STATS}]}
    with pytest.raises(ValueError, match="choose one"):
        norm_arrays(meta)
    with pytest.raises(ValueError, match="not in the normalisation stats"):
        norm_arrays(meta, "libero")
    for name, stats in (("droid", droid), ("calvin", STATS)):
        got, want = norm_arrays(meta, name), norm_arrays(stats)
        assert all(np.array_equal(got[k], want[k]) for k in want)
    single = norm_arrays({"datasets": [{"name": "droid", "normalization": droid}]})
    np.testing.assert_allclose(single["arm_scale"], [0.02] * 3 + [0.05] * 3, rtol=1e-6)
    # Several data sets in the same units (two build-sim sets) need no choice.
    other_stats = {**droid, "action_stats": {"mean": [0.1] * 7, "std": [0.5] * 7}}  # unused by "fixed"
    same = norm_arrays({"datasets": [{"name": "playtable_demos", "normalization": droid},
                                     {"name": "playtable_demos", "normalization": other_stats}]})
    assert all(np.array_equal(same[k], single[k]) for k in single)
    with pytest.raises(ValueError, match="single normaliser"):
        norm_arrays(droid, "droid")


def test_non_square_cameras_run(params, table):
    policy = Policy.from_params(params, CFG, num_worlds=1, instruction_features=table)
    obs = _obs(np.random.default_rng(0), 1)
    obs["rgb_static"] = np.zeros((1, 48, 64, 3), np.uint8)
    assert policy.step(obs).shape == (1, 7)


def test_instructions_encoded_once(params):
    calls = []

    def tokenizer(texts):
        calls.append(list(texts))
        ids = np.zeros((len(texts), M.text_context), np.int32)
        for i, t in enumerate(texts):
            ids[i, :len(t)] = [ord(c) for c in t]
            ids[i, len(t)] = M.text_vocab_size - 1
        return ids

    policy = Policy.from_params(params, CFG, num_worlds=2, tokenizer=tokenizer)
    rng = np.random.default_rng(0)
    a = policy.step(_obs(rng, 2, texts=["a", "b"]))
    policy.step(_obs(rng, 2, texts=["c", "d"]))  # mid-episode: ignored, not encoded
    policy.reset()
    policy.step(_obs(rng, 2, texts=["b", "a"]))  # memoised
    assert calls == [["a", "b"]] and a.shape == (2, 7)


def test_default_tokenizer_gives_the_text_encoder_features(params):
    """Without a table the project's CLIP tokenizer + the frozen text encoder give the episode's features."""
    tokenizer = pytest.importorskip("seer_jax.model.tokenizer")
    try:
        ids = tokenizer.load_tokenizer()(["open the drawer"])
    except tokenizer.TokenizerError as e:
        pytest.skip(f"no CLIP BPE vocabulary here: {e}")
    feats = Seer(M).apply({"params": params}, jnp.asarray(ids), method=lambda m, t: m.text_encoder(t))
    obs = _obs(np.random.default_rng(0), 1, texts=["open the drawer"])
    by_tokenizer = Policy.from_params(params, CFG).step(obs)
    by_table = Policy.from_params(params, CFG, instruction_features={"open the drawer": np.asarray(feats[0])},
                                  tokenizer=None).step(obs)
    np.testing.assert_allclose(by_tokenizer, by_table, atol=1e-6)
    with pytest.raises(ObservationError, match="no precomputed embedding"):
        InstructionEncoder(None, {"x": np.zeros(E)})(["y"])


def test_bad_observations(params, table):
    policy = Policy.from_params(params, CFG, num_worlds=2, instruction_features=table, tokenizer=None)
    good = _obs(np.random.default_rng(0), 2)
    cases = {
        "lacks": {k: v for k, v in good.items() if k != "state"},
        "rgb_static must be uint8": {**good, "rgb_static": good["rgb_static"].astype(np.float32)},
        "rgb_gripper must be": {**good, "rgb_gripper": good["rgb_gripper"][:1]},
        "non-finite": {**good, "state": np.where(np.eye(2, 7, dtype=bool), np.nan, good["state"])},
        "state must be": {**good, "state": good["state"][:, :6]},
        "list of 2 strings": {**good, "instruction": "open the drawer"},
        "no precomputed embedding": {**good, "instruction": ["unknown", "open the drawer"]},
    }
    for match, obs in cases.items():
        with pytest.raises(ObservationError, match=match):
            policy.step(obs)
    with pytest.raises(ValueError, match="done_mask"):
        policy.reset(np.ones(3, bool))
    assert policy.step(good).shape == (2, 7)


def test_from_checkpoint(params, table, tmp_path):
    from seer_jax.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "ckpt", 7, params, CFG, norm_stats=STATS)
    obs = _obs(np.random.default_rng(2), 1)
    got = Policy.from_checkpoint(tmp_path / "ckpt", instruction_features=table).step(obs)
    want = Policy.from_params(params, CFG, STATS, instruction_features=table).step(obs)
    np.testing.assert_allclose(got, want, atol=1e-6)
    save_checkpoint(tmp_path / "bare", 1, params, CFG)  # trained with normalization="fixed", saved no stats
    with pytest.warns(UserWarning, match="no normalisation stats"):
        Policy.from_checkpoint(tmp_path / "bare", instruction_features=table)


def test_gripper_width_state(table):
    cfg = replace(CFG, model=replace(M, gripper_width=True))
    rng = np.random.default_rng(0)
    params = jax.tree.map(lambda s: rng.normal(0, 0.05, s.shape).astype(s.dtype), param_shapes(cfg.model))
    policy = Policy.from_params(params, cfg, num_worlds=1, instruction_features=table)
    obs = _obs(np.random.default_rng(0), 1)
    obs["state"] = np.zeros((1, 8), np.float32)
    assert policy.step(obs).shape == (1, 7)


def test_matches_the_evaluation_protocol(params, table):
    """The sim evaluation drives any object with reset(done_mask) and step(obs) -> (N, 7)."""
    policies = pytest.importorskip("seer_jax.evaluate.policies")
    policy = Policy.from_params(params, CFG, num_worlds=2, instruction_features=table)
    assert isinstance(policy, policies.Policy)
    obs = {**_obs(np.random.default_rng(0), 2), "privileged": {"task_id": np.zeros(2, np.int32)}}  # extra keys pass
    policy.reset(np.array([True, False]))
    assert policy.step(obs).shape == (2, 7)
