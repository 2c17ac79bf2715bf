"""The CLIP BPE tokenizer against transformers' CLIPTokenizer built from the same vocabulary, and its rules."""

import json

import numpy as np
import pytest

from seer_jax.model import tokenizer as tk
from seer_jax.model.tokenizer import TokenizerError, load_tokenizer, read_bpe

transformers = pytest.importorskip("transformers")

TEXTS = [
    "pick up the red block and place it in the drawer",
    "Open the DRAWER!!!   then close it.",
    "don't push the blue cube; it's fragile (isn't it?)",
    "rotate 90 degrees, move 12.5cm to the left",
    "put the mug on the plate\tand\nthe bowl in the sink",
    "café naïve résumé — put ümlauts here",
    "把红色的方块放进抽屉 🤖 ok",
    "x",
    "",
    "turn on the light switch " * 20,  # longer than 75 tokens: truncated
    "a__b--c//d ...!!! ###",
]


@pytest.fixture(scope="module")
def ours():
    return load_tokenizer()


@pytest.fixture(scope="module")
def hf(ours):
    merges, _ = read_bpe(tk.find_vocab())
    return transformers.CLIPTokenizer(vocab=dict(ours.encoder), merges=merges[:tk.NUM_MERGES])


def hf_ids(hf, texts):
    """HF's ids in OpenAI's padding: HF pads with EOT (49407), OpenAI with 0."""
    enc = hf(texts, padding="max_length", max_length=77, truncation=True, return_tensors="np")
    return np.where(enc["attention_mask"] == 1, enc["input_ids"], 0)


def test_matches_transformers_clip_tokenizer(ours, hf):
    got = ours(TEXTS)
    assert got.shape == (len(TEXTS), 77) and got.dtype == np.int32
    np.testing.assert_array_equal(got, hf_ids(hf, TEXTS))


def test_known_ids(ours):
    """Ids of CLIP's vocabulary for common words (as published with CLIP: 'a</w>' 320, 'photo</w>' 1125, ...)."""
    row = ours(["a photo of a cat"])[0]
    assert row[:7].tolist() == [49406, 320, 1125, 539, 320, 2368, 49407] and not row[7:].any()


def test_layout_and_truncation(ours):
    short, long = ours(["hello world", "word " * 200])
    n = int(np.flatnonzero(short == ours.eot_id)[0])
    assert short[0] == ours.sot_id and n == 1 + len(ours.encode("hello world")) and not short[n + 1:].any()
    assert long[0] == ours.sot_id and long[-1] == ours.eot_id and (long != 0).all()
    assert long[1:-1].tolist() == ours.encode("word " * 200)[:75]
    with pytest.raises(TokenizerError, match="more than the context length 77"):
        ours(["word " * 200], truncate=False)


def test_cleaning_follows_openai(ours):
    """OpenAI unescapes HTML twice and (through ftfy) straightens curly quotes; HF's tokenizer does neither."""
    assert (ours(["rock &amp; roll"]) == ours(["rock & roll"])).all()
    assert (ours(["rock &amp;amp; roll"]) == ours(["rock & roll"])).all()
    assert (ours(["\u201cdon\u2019t\u201d"]) == ours(['"don\'t"'])).all()
    assert (ours(["  Pick\n\tUP  "]) == ours(["pick up"])).all()
    assert (ours(["cafe\u0301"]) == ours(["caf\u00e9"])).all()  # NFC


def test_formats_give_the_same_ids(ours, hf, tmp_path):
    merges, _ = read_bpe(tk.find_vocab())
    (tmp_path / "merges.txt").write_text("#version: 0.2\n" + "\n".join(" ".join(m) for m in merges[:tk.NUM_MERGES]))
    hf.save_pretrained(tmp_path / "hf")
    written = tk.write_vocab(tmp_path / "ckpt" / "tokenizer", merges)
    for source in (tmp_path / "merges.txt", tmp_path / "hf", tmp_path / "hf" / "tokenizer.json", written,
                   tmp_path / "ckpt"):
        np.testing.assert_array_equal(load_tokenizer(source)(TEXTS), ours(TEXTS), err_msg=str(source))


def test_lookup_order_and_errors(tmp_path, monkeypatch):
    merges, _ = read_bpe(tk.find_vocab())
    written = tk.write_vocab(tmp_path, merges)
    monkeypatch.setenv(tk.ENV_VAR, str(written))
    assert tk.find_vocab() == written
    assert tk.find_vocab(tmp_path) == tmp_path  # an explicit path wins over the environment
    with pytest.raises(TokenizerError, match="does not exist"):
        tk.find_vocab(tmp_path / "missing.txt.gz")
    monkeypatch.setenv(tk.ENV_VAR, str(tmp_path / "nowhere.gz"))
    with pytest.raises(TokenizerError, match=r"\$SEER_JAX_CLIP_VOCAB points to .*nowhere.gz"):
        tk.find_vocab()
    monkeypatch.delenv(tk.ENV_VAR)
    monkeypatch.setattr(tk.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(TokenizerError, match="pip install --no-deps open-clip-torch"):
        tk.find_vocab()


def test_bad_files(tmp_path, ours):
    merges, _ = read_bpe(tk.find_vocab())
    good = tk.write_vocab(tmp_path / "good", merges).read_bytes()
    (tmp_path / "cut.gz").write_bytes(good[: len(good) // 2])
    with pytest.raises(TokenizerError, match="cannot read the CLIP BPE vocabulary"):
        read_bpe(tmp_path / "cut.gz")
    (tmp_path / "few.txt").write_text("#version: 0.2\ni n\nt h\n")
    with pytest.raises(TokenizerError, match="has 2 BPE merges, CLIP's vocabulary needs 48894"):
        load_tokenizer(tmp_path / "few.txt")
    (tmp_path / "odd.txt").write_text("#version: 0.2\ni n x\n")
    with pytest.raises(TokenizerError, match="merge 1 is not a BPE merge"):
        read_bpe(tmp_path / "odd.txt")
    vocab = dict(ours.encoder)
    vocab["hello</w>"], vocab["world</w>"] = vocab["world</w>"], vocab["hello</w>"]
    (tmp_path / "tokenizer.json").write_text(json.dumps(
        {"model": {"type": "BPE", "end_of_word_suffix": "</w>", "vocab": vocab, "merges": [" ".join(m) for m in merges]}}))
    with pytest.raises(TokenizerError, match="not the one CLIP builds"):
        load_tokenizer(tmp_path / "tokenizer.json")
    (tmp_path / "empty").mkdir()
    with pytest.raises(TokenizerError, match="holds no CLIP BPE vocabulary"):
        read_bpe(tmp_path / "empty")
