"""The export: a fresh process without seer_jax.model or Flax reproduces the Flax policy's actions."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.cli import main as cli_main
from seer_jax.config import get_preset
from seer_jax.export.format import ExportError
from seer_jax.export.reader import load_export
from seer_jax.export.writer import export_policy
from seer_jax.policy import Policy

CFG = get_preset("tiny")
M = CFG.model
S = M.image_size
TEXTS = ("open the drawer", "push the block")  # the keys of the tiny_table fixture
STATS = {"mode": "q01_q99", "fixed_scale": [1.0] * 6,
         "action_stats": {"q01": [-0.5, -0.4, -0.3, -1.0, -2.0, -0.1, 0.0], "q99": [0.5, 0.6, 0.3, 1.0, 2.0, 0.3, 1.0]}}


@pytest.fixture(scope="module")
def params(tiny_params):
    return tiny_params


@pytest.fixture(scope="module")
def table(tiny_table):
    assert sorted(tiny_table) == sorted(TEXTS)
    return tiny_table


def _episode(n, steps, seed=0, size=S):
    rng = np.random.default_rng(seed)
    return [{"rgb_static": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
             "rgb_gripper": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
             "state": rng.normal(size=(n, 7)).astype(np.float32),
             "instruction": [TEXTS[(i + t) % 2] for i in range(n)]} for t in range(steps)]


def _run(policy, episode, reset_at):
    out = []
    for t, obs in enumerate(episode):
        if t == reset_at:
            policy.reset(np.arange(policy.num_worlds) % 2 == 1)
        out.append(policy.step(obs))
    return np.stack(out)


RUNNER = textwrap.dedent("""
    import json, sys
    import numpy as np
    from seer_jax.export.reader import load_export
    export_dir, data, out = sys.argv[1:]
    z = np.load(data)
    export = load_export(export_dir)
    results = {}
    for n in export.batch_sizes:
        policy, actions = export.policy(n), []
        for t in range(int(z["steps"])):
            if t == int(z["reset_at"]):
                policy.reset(np.arange(n) % 2 == 1)
            obs = {k: z[f"b{n}_{k}"][t] for k in ("rgb_static", "rgb_gripper", "state")}
            obs["instruction"] = [str(s) for s in z[f"b{n}_instruction"][t]]
            actions.append(policy.step(obs))
        results[f"b{n}"] = np.stack(actions)
    np.savez(out, **results)
    print(json.dumps(sorted(m for m in sys.modules if m.startswith(("seer_jax", "flax")))))
""")


def test_round_trip_in_a_fresh_process(params, table, tmp_path):
    steps, reset_at = M.seq_len + 3, M.seq_len + 1
    out = export_policy(params, CFG, tmp_path / "export", norm_stats=STATS, batch_sizes=[3],
                        instruction_features=table, temporal_ensembling=True, ensembling_temp=0.3)
    data = {"steps": steps, "reset_at": reset_at}
    want = {}
    for n in (1, 3):
        episode = _episode(n, steps, seed=n)
        for k in ("rgb_static", "rgb_gripper", "state", "instruction"):
            data[f"b{n}_{k}"] = np.stack([np.asarray(o[k]) for o in episode])
        flax_policy = Policy.from_params(params, CFG, STATS, num_worlds=n, instruction_features=table,
                                         temporal_ensembling=True, ensembling_temp=0.3, tokenizer=None)
        want[f"b{n}"] = _run(flax_policy, episode, reset_at)
    np.savez(tmp_path / "data.npz", **data)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", RUNNER, str(out), str(tmp_path / "data.npz"), str(tmp_path / "o.npz")],
                          capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    modules = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "seer_jax.export.reader" in modules
    assert not [m for m in modules if m.startswith(("seer_jax.model", "flax"))], modules
    got = np.load(tmp_path / "o.npz")
    for key, actions in want.items():
        np.testing.assert_allclose(got[key], actions, atol=1e-5, err_msg=key)
    assert len({a.tobytes() for a in want["b3"][:, 0]}) == steps  # the actions do move


def test_bf16_export_matches_the_bf16_flax_policy(params, table, tmp_path):
    out = export_policy(params, CFG, tmp_path / "b16", instruction_features=table, bf16=True)
    size32 = sum(np.asarray(x).nbytes for x in jax.tree.leaves(params))
    assert os.path.getsize(out / "params.npz") < 0.6 * size32
    export = load_export(out)
    assert export.params["backbone"]["ln_f"]["scale"].dtype == jnp.bfloat16
    bf16 = jax.tree.map(lambda x: jnp.asarray(x, jnp.bfloat16), params)
    episode = _episode(1, 4)
    want = _run(Policy.from_params(bf16, CFG, instruction_features=table, tokenizer=None), episode, -1)
    np.testing.assert_allclose(_run(export.policy(1), episode, -1), want, atol=1e-5)


def test_camera_size_is_part_of_the_export(params, table, tmp_path):
    out = export_policy(params, CFG, tmp_path / "e", instruction_features=table,
                        camera_shapes={"rgb_static": (48, 64), "rgb_gripper": (40, 40)})
    policy = load_export(out).policy()
    obs = _episode(1, 1)[0]
    with pytest.raises(ValueError, match=r"rgb_static must be uint8 \(1, 48, 64, 3\)"):
        policy.step(obs)
    obs["rgb_static"] = np.zeros((1, 48, 64, 3), np.uint8)
    obs["rgb_gripper"] = np.zeros((1, 40, 40, 3), np.uint8)
    assert policy.step(obs).shape == (1, 7)
    with pytest.raises(ExportError, match="batch sizes"):
        load_export(out).policy(2)


def test_cli_refuses_bad_arguments(tmp_path):
    with pytest.raises(SystemExit, match="--random-init"):
        cli_main(["export", "--preset", "tiny", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="exactly one"):
        cli_main(["export", "--out", str(tmp_path / "y")])
    with pytest.raises(SystemExit, match="unknown preset"):
        cli_main(["export", "--preset", "nope", "--random-init", "--out", str(tmp_path / "z")])
    with pytest.raises(SystemExit, match="does not exist"):
        cli_main(["export", "--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path / "w")])
    with pytest.raises(ExportError, match="not a seer-jax export"):
        load_export(tmp_path)


@pytest.mark.slow
def test_cli_random_init_export(tmp_path, capsys):
    out = tmp_path / "cli"
    assert cli_main(["export", "--preset", "tiny", "--random-init", "--out", str(out), "--batch-size", "2",
                     "--temporal-ensembling"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["batch_sizes"] == [1, 2] and manifest["temporal_ensembling"] is True
    assert manifest["source"] == {"preset": "tiny", "random_init": True, "seed": 0}
    assert all((out / f).is_file() for f in manifest["files"].values())
    assert "exported tiny" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="not empty"):
        cli_main(["export", "--preset", "tiny", "--random-init", "--out", str(out)])
    assert load_export(out).policy(2).step(_episode(2, 1)[0]).shape == (2, 7)


def test_cli_exports_a_checkpoint_with_the_chosen_normaliser(params, tmp_path):
    from seer_jax.checkpoint import save_checkpoint

    droid = {"mode": "fixed", "fixed_scale": [50.0] * 3 + [20.0] * 3, "action_stats": {}}
    meta = {"datasets": [{"name": "droid", "normalization": droid}, {"name": "calvin", "normalization": STATS}]}
    save_checkpoint(tmp_path / "ckpt", 3, params, CFG, norm_stats=meta)
    with pytest.raises(SystemExit, match="choose one"):
        cli_main(["export", "--checkpoint", str(tmp_path / "ckpt"), "--out", str(tmp_path / "a")])
    assert cli_main(["export", "--checkpoint", str(tmp_path / "ckpt"), "--dataset", "droid",
                     "--out", str(tmp_path / "b")]) == 0
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["source"]["step"] == 3 and manifest["norm_dataset"] == "droid"
    episode = _episode(1, 3)
    # instructions go through the exported text encoder here, and through the Flax one below
    got = _run(load_export(tmp_path / "b", tokenizer=_char_tokenizer).policy(1), episode, -1)
    want = _run(Policy.from_params(params, CFG, droid, tokenizer=_char_tokenizer), episode, -1)
    np.testing.assert_allclose(got, want, atol=1e-5)
    # tanh outputs in [-1, 1] times DROID's 0.02 (position) and 0.05 (orientation)
    assert np.abs(got[..., :3]).max() <= 0.02 + 1e-6 and np.abs(got[..., 3:6]).max() <= 0.05 + 1e-6


def _char_tokenizer(texts):
    """Stand-in ids (character codes, EOT the largest id) so the test needs no BPE vocabulary."""
    ids = np.zeros((len(texts), M.text_context), np.int32)
    for i, t in enumerate(texts):
        ids[i, :len(t)] = [ord(c) for c in t]
        ids[i, len(t)] = M.text_vocab_size - 1
    return ids
