"""Reading PyTorch-side files: torch pickles, TorchScript archives, safetensors and Hugging Face model dirs.

Everything is read on the CPU. Pickles are opened with `torch.load(weights_only=True)`, which refuses
arbitrary Python objects; `trust_pickle=True` (the CLI's `--trust-pickle`) lifts that for files you trust.
Read failures become `ConversionError`s that name the file and say what it looked like.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

from seer_jax.convert.weights import ConversionError

HF_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin",
                   "pytorch_model.bin.index.json")


def _torch():
    try:
        import torch
    except ModuleNotFoundError:
        raise ConversionError("reading PyTorch files needs torch: pip install 'seer-jax[convert]'") from None
    return torch


def _size(path: Path) -> str:
    try:
        return f"{path.stat().st_size:,} bytes"
    except OSError:
        return "unreadable"


def is_torchscript(path: str | os.PathLike) -> bool:
    """A TorchScript archive is a zip holding `<name>/constants.pkl` and `<name>/code/`."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as z:
        return any(n.endswith("/constants.pkl") for n in z.namelist())


def load_torch(path: str | os.PathLike, trust_pickle: bool = False) -> Any:
    """`torch.load` on the CPU with a clear error for truncated, foreign or untrusted files."""
    torch = _torch()
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"{path} does not exist or is not a file")
    with open(path, "rb") as f:
        zipped = f.read(2) == b"PK"
    if zipped and not zipfile.is_zipfile(path):
        raise ConversionError(f"{path} ({_size(path)}) is a zip archive without its central directory: the file is "
                              f"truncated (an interrupted download or copy?)")
    try:
        return torch.load(path, map_location="cpu", weights_only=not trust_pickle)
    except pickle.UnpicklingError as e:
        refused = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(e))
        if refused:
            raise ConversionError(f"{path}: the pickle holds Python objects besides tensors and plain containers "
                                  f"(e.g. {refused.group(1)}), which torch.load(weights_only=True) refuses. If you "
                                  f"trust the file, pass --trust-pickle.") from None
        detail = re.search(r"WeightsUnpickler error:\s*(.+)", str(e))
        raise ConversionError(f"cannot read {path} ({_size(path)}) as a PyTorch file: unpickling failed "
                              f"({detail.group(1).strip() if detail else str(e).strip()[:200]}). "
                              f"Is it truncated or not a PyTorch checkpoint?") from None
    except (RuntimeError, EOFError, OSError, ValueError, AttributeError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConversionError(f"cannot read {path} ({_size(path)}) as a PyTorch file: {msg}. "
                              f"Is it truncated or not a PyTorch checkpoint?") from None


def load_torchscript_state_dict(path: str | os.PathLike) -> dict:
    """The `state_dict()` of a TorchScript archive (e.g. OpenAI's `ViT-B-32.pt`), read on the CPU."""
    torch = _torch()
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except (RuntimeError, OSError, ValueError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConversionError(f"cannot read {path} ({_size(Path(path))}) as a TorchScript archive: {msg}") from None
    return dict(module.state_dict())


def load_state_dict_file(path: str | os.PathLike, trust_pickle: bool = False) -> Any:
    """A TorchScript archive's state dict, or whatever a torch pickle holds."""
    return load_torchscript_state_dict(path) if is_torchscript(path) else load_torch(path, trust_pickle)


def _safetensors(path: Path) -> dict:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(str(path), device="cpu")
    except (SafetensorError, OSError, ValueError) as e:
        raise ConversionError(f"cannot read {path} ({_size(path)}) as safetensors: {e}. Is it truncated?") from None


def _one_weight_file(path: Path, trust_pickle: bool) -> dict:
    if path.name.endswith(".safetensors"):
        return _safetensors(path)
    data = load_torch(path, trust_pickle)
    if not isinstance(data, dict):
        raise ConversionError(f"{path}: expected a state dict, got a {type(data).__name__}")
    return data


def is_hf_dir(path: str | os.PathLike) -> bool:
    p = Path(path)
    return p.is_dir() and (p / "config.json").is_file()


def read_hf_dir(path: str | os.PathLike, trust_pickle: bool = False) -> tuple[dict, dict]:
    """(config.json as a dict, flat state dict) of a `save_pretrained` directory (sharded ones included)."""
    p = Path(path)
    if not (p / "config.json").is_file():
        raise ConversionError(f"{p} is not a Hugging Face model directory: it has no config.json")
    try:
        config = json.loads((p / "config.json").read_text("utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ConversionError(f"cannot read {p / 'config.json'}: {e}") from None
    name = next((n for n in HF_WEIGHT_FILES if (p / n).is_file()), None)
    if name is None:
        present = sorted(x.name for x in p.iterdir())
        raise ConversionError(f"{p} holds no weights (looked for {', '.join(HF_WEIGHT_FILES)}); it has {present}")
    if not name.endswith(".index.json"):
        return config, _one_weight_file(p / name, trust_pickle)
    try:
        shards = sorted(set(json.loads((p / name).read_text("utf-8"))["weight_map"].values()))
    except (OSError, json.JSONDecodeError, KeyError) as e:
        raise ConversionError(f"cannot read the shard index {p / name}: {e}") from None
    tensors: dict = {}
    for shard in shards:
        if not (p / shard).is_file():
            raise ConversionError(f"{p / name} lists the shard {shard}, which is missing")
        tensors.update(_one_weight_file(p / shard, trust_pickle))
    return config, tensors


def strip_prefix(state: dict, prefix: str) -> dict:
    """`state` with `prefix` removed from the keys that carry it (e.g. DDP's `module.`)."""
    out = {}
    for k, v in state.items():
        new = k[len(prefix):] if k.startswith(prefix) else k
        if new in out:
            raise ConversionError(f"both {k!r} and {new!r} are present once the prefix {prefix!r} is removed")
        out[new] = v
    return out
