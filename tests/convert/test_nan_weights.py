"""Source weights holding NaN or inf are refused with one line naming the tensor; nothing is written."""

from dataclasses import fields, replace

import jax
import numpy as np
import pytest
import torch

from convert.torch_reference import small_config, torch_models
from seer_jax.checkpoint import save_checkpoint
from seer_jax.cli import main
from seer_jax.config import TINY, get_preset
from seer_jax.convert.clip import convert_clip
from seer_jax.convert.weights import ConversionError
from seer_jax.model.seer import param_shapes

pytest.importorskip("transformers")

CFG = small_config()
SETS = ["--preset", "tiny", *[a for f in fields(CFG) if getattr(CFG, f.name) != getattr(TINY, f.name)
                              for a in ("--set", f"model.{f.name}={getattr(CFG, f.name)}")]]


@pytest.fixture(scope="module")
def models():
    return torch_models(CFG)


def _spoil(state: dict, key: str, index, value) -> dict:
    state = {k: v.detach().clone() for k, v in state.items()}
    state[key][index] = value
    return state


def _one_line_refusal(capsys_err: str, kind: str, key: str, nan: int, inf: int) -> None:
    assert "\n" not in capsys_err.strip()
    assert capsys_err.startswith(f"seer-jax convert {kind}: ")
    assert f"tensor {key!r}" in capsys_err and f"holds {nan} NaN and {inf} inf value(s)" in capsys_err


def test_mae_with_a_nan_is_refused_naming_the_tensor(models, tmp_path):
    _, vision, _ = models
    src = tmp_path / "mae.pth"
    torch.save({"model": _spoil(vision.state_dict(), "blocks.1.mlp.fc1.weight", (3, 5), float("nan"))}, src)
    with pytest.raises(SystemExit) as e:
        main(["convert", "mae", str(src), str(tmp_path / "out"), *SETS])
    _one_line_refusal(str(e.value), "mae", "blocks.1.mlp.fc1.weight", 1, 0)
    assert "index (3, 5)" in str(e.value) and str(src) in str(e.value)
    assert not (tmp_path / "out").exists()


def test_clip_with_an_inf_is_refused(models, tmp_path):
    _, _, text = models
    src = tmp_path / "clip.pt"
    torch.save(_spoil(text.state_dict(), "ln_final.bias", 7, float("-inf")), src)
    with pytest.raises(ConversionError, match=r"tensor 'ln_final.bias' \(128,\) holds 0 NaN and 1 inf value\(s\)"):
        convert_clip(src, CFG)


def test_seer_with_a_nan_is_refused_and_so_is_a_nan_component_checkpoint(models, tmp_path):
    seer, vision, text = models
    torch.save({"model": vision.state_dict()}, tmp_path / "mae.pth")
    torch.jit.script(text).save(str(tmp_path / "ViT-B-32.pt"))
    state = {f"module.{k}": v for k, v in seer.state_dict().items()}
    key = next(k for k in state if k.endswith("weight") and state[k].ndim == 2)
    state[key] = state[key].clone()
    state[key][0, 0] = float("nan")
    state[key][1, 1] = float("inf")
    torch.save({"epoch": 1, "model_state_dict": state}, tmp_path / "1.pth")
    with pytest.raises(SystemExit) as e:
        main(["convert", "seer", str(tmp_path / "1.pth"), str(tmp_path / "out"), *SETS,
              "--mae", str(tmp_path / "mae.pth"), "--clip", str(tmp_path / "ViT-B-32.pt")])
    _one_line_refusal(str(e.value), "seer", key[len("module."):], 1, 1)

    # a seer-jax checkpoint given as --mae is checked too
    cfg = replace(get_preset("tiny"), model=CFG)
    shapes = param_shapes(CFG)["vision_encoder"]
    params = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)
    params["patch_embed"]["kernel"][0, 0, 0, 0] = np.nan
    save_checkpoint(tmp_path / "nan_mae", 0, {"vision_encoder": params}, cfg)
    clean = {k: v.detach().clone() for k, v in seer.state_dict().items()}
    torch.save({"epoch": 1, "model_state_dict": clean}, tmp_path / "2.pth")
    with pytest.raises(SystemExit, match=r"seer-jax convert seer: --mae .*nan_mae: vision_encoder/patch_embed/kernel "
                                         r"\(.*\) holds 1 NaN and 0 inf value\(s\)"):
        main(["convert", "seer", str(tmp_path / "2.pth"), str(tmp_path / "out2"), *SETS,
              "--mae", str(tmp_path / "nan_mae"), "--clip", str(tmp_path / "ViT-B-32.pt")])
