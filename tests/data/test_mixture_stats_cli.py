"""Mixture sampling, the stats files and the `seer-jax data` commands."""

import json
import os

import numpy as np
import pytest
from PIL import Image

from data_pipelines import stats as stats_lib
from data_pipelines.loader import make_iterator
from data_pipelines.mixtures import get_mixture, mixture_probabilities
from data_pipelines.source_tfds import TfdsSource
from seer_jax.data_specs import loader_spec
from seer_jax.envs.playtable_schema import playtable_features
from seer_jax.envs.synthetic import synthetic_episode
from data_pipelines.writer import write_rlds
from seer_jax.cli import main


def _write(root, name, n, steps, text):
    eps = [synthetic_episode(i, steps, 16, seed=len(name), instruction=text) for i in range(n)]
    return write_rlds(root, name, playtable_features(16), eps)


@pytest.fixture(scope="module")
def two_sets(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("mix"))
    return root, _write(root, "playtable_a", 4, 10, "from a"), _write(root, "playtable_b", 2, 10, "from b")


def test_mixture_probabilities():
    assert mixture_probabilities([1.0, 1.0], [40, 20]) == pytest.approx([2 / 3, 1 / 3])
    assert mixture_probabilities([1.0, 2.0], [40, 20]) == pytest.approx([0.5, 0.5])
    with pytest.raises(ValueError):
        mixture_probabilities([0.0, 0.0], [1, 1])
    names = [n for n, _ in get_mixture("droid_oxe_magic")]
    assert names == ["droid", "bridge_dataset", "fractal20220817_data", "taco_play"]
    with pytest.raises(KeyError, match="unknown mixture"):
        get_mixture("soup")


def test_mixture_samples_by_size_times_weight(two_sets, tiny):
    root, a, b = two_sets
    cfg = tiny(datasets=("playtable_a", "playtable_b"), data_dir=root, weights=(1.0, 3.0))
    it = make_iterator(loader_spec(cfg), batch_size=40, process_index=0, process_count=1, seed=0)
    texts = np.concatenate([next(it)["instruction"] for _ in range(15)])
    p_a = mixture_probabilities([1.0, 3.0], [40, 20])[0]  # 0.4
    assert abs((texts == "from a").mean() - p_a) < 0.075  # 600 draws: 3 standard deviations = 0.06
    assert set(texts) == {"from a", "from b"}
    meta = it.metadata["datasets"]
    assert [d["probability"] for d in meta] == pytest.approx([0.4, 0.6])
    assert meta[0]["stats"]["num_transitions"] == 40  # computed on first use and saved beside the data
    assert stats_lib.find(a, "sim", "train")
    it.close()


def test_stats_command_and_values(two_sets, capsys):
    _, a, _ = two_sets
    out = os.path.join(os.path.dirname(a), "stats_a.json")
    assert main(["data", "stats", a, "--out", out]) == 0
    assert "4 episodes, 40 transitions" in capsys.readouterr().out
    st = stats_lib.load(out)
    src = TfdsSource(a, images=False)
    actions = np.concatenate([i.trajectory.action for i in src.read(src.positions)])
    np.testing.assert_allclose(st["action"]["mean"], actions.mean(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["std"], actions.std(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["q99"], np.quantile(actions, 0.99, axis=0), atol=1e-6)
    assert st["spec"]["standardize"] == "sim" and st["spec"]["gripper"]["open_value"] == 1.0
    json.dumps(st)


def test_quantiles_from_a_sample_when_large():
    rng = np.random.default_rng(0)
    m = stats_lib._Moments(1, 5000, rng)
    data = rng.normal(0, 1, (40_000, 1))
    for chunk in np.split(data, 20):
        m.add(chunk)
    r = m.result()
    assert r["mean"][0] == pytest.approx(data.mean(), abs=1e-9)  # exact
    assert len(m.samples) == 5000
    assert r["q99"][0] == pytest.approx(np.quantile(data, 0.99), abs=0.12)  # sampled


def test_inspect_command(two_sets, tmp_path, capsys):
    _, a, _ = two_sets
    sheet = str(tmp_path / "sheet.png")
    assert main(["data", "inspect", a, "--sheet", sheet, "--json", "--window", "7", "--seq-len", "4",
                 "--image-size", "16", "--windows", "3"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes_kept"] == 4 and summary["steps"]["total"] == 40
    assert summary["instructions"] == ["from a"] and summary["standardize"] == "sim"
    assert len(summary["action"]["min"]) == 7 and summary["contact_sheet"] == sheet
    with Image.open(sheet) as im:
        assert im.size == (7 * 22, 3 * (2 * 22 + 12 + 14))
        px = np.asarray(im.convert("RGB"))
    assert (px == (40, 180, 60)).all(-1).any() and (px == (240, 150, 20)).all(-1).any()  # history, foresight


def test_build_sim_is_always_listed(capsys):
    import sys
    loaded_before = "seer_jax.envs.build_data" in sys.modules
    with pytest.raises(SystemExit) as e:
        main(["data", "--help"])
    assert e.value.code == 0
    if not loaded_before:  # the playtable (JAX, MuJoCo) is imported only when build-sim runs
        assert "seer_jax.envs.build_data" not in sys.modules
    out = capsys.readouterr().out
    assert all(c in out for c in ("stats", "convert-libero", "convert-calvin", "inspect", "build-sim"))
