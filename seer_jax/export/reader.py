"""Run an export directory (`seer_jax.export.format`) with jax and numpy only (no Flax, no `seer_jax.model`).

  export = load_export("DIR")
  policy = export.policy(num_worlds=1)          # a seer_jax.policy.Policy running the exported StableHLO
  policy.reset(); actions = policy.step(obs)     # obs as in seer_contract.observation

The step and text encoder come from `jax.export.deserialize`; parameters are read from `params.npz` once
and shared by every policy made from the same `Export` (a server makes one per connection). Instruction
features come from `instructions.npz`; other instructions need the export's `tokenizer/`, which is read with
`seer_jax.model.tokenizer` (pure Python and numpy) the first time such an instruction arrives.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from seer_contract.norm_stats import NormStats
from seer_jax.config import from_dict
from seer_jax.export.format import FORMAT, ExportError, read_params, step_file
from seer_jax.policy import InstructionEncoder, Policy, init_cache, norm_arrays


def _load_tokenizer(directory: Path) -> Callable:
    from seer_jax.model.tokenizer import load_tokenizer

    return load_tokenizer(directory)


class Export:
    """A loaded export: parameters on the default device, deserialised functions, instruction table."""

    def __init__(self, directory, tokenizer: Callable | None = None):
        self.directory = d = Path(directory).expanduser().absolute()
        if not (d / "manifest.json").is_file():
            raise ExportError(f"{d} is not a seer-jax export (no manifest.json)")
        self.manifest = m = json.loads((d / "manifest.json").read_text())
        if m.get("format") != FORMAT:
            raise ExportError(f"{d}: export format {m.get('format')!r}, this runtime reads {FORMAT!r}")
        for name, rel in m["files"].items():
            if not (d / rel).is_file():
                raise ExportError(f"{d}: the manifest lists {name} as {rel}, which is missing")
        self.config = from_dict(json.loads((d / "config.json").read_text()))
        self.norm_stats = json.loads((d / "norm_stats.json").read_text())
        # committed to one device, like the step's outputs, so the first and later calls share one compilation
        self.device = jax.devices()[0]
        self.params = jax.device_put(read_params(d / m["files"]["params"], m["param_dtype"]), self.device)
        self.norm = jax.device_put(norm_arrays(self.norm_stats, m["norm_dataset"]), self.device)
        self._steps: dict[int, Callable] = {}
        text = jax.export.deserialize(bytearray((d / m["files"]["text_encoder"]).read_bytes()))
        self._text = jax.jit(text.call)
        table = {}
        if "instructions" in m["files"]:
            with np.load(d / m["files"]["instructions"]) as z:
                table = dict(zip(z["texts"].tolist(), z["features"]))
        self._tokenizer = tokenizer
        encode = self._encode if (tokenizer is not None or "tokenizer" in m["files"]) else None
        self.instructions = InstructionEncoder(encode, table)

    @property
    def dataset_spec(self) -> dict | None:
        """The dataset spec the policy's actions are in (`DatasetSpec.metadata()`: units, gripper meaning, the
        whole normalized spec), or None when the export's stats do not record one."""
        entry = NormStats.from_json(self.norm_stats).entry(self.manifest["norm_dataset"])
        return None if entry is None else entry.spec

    @property
    def batch_sizes(self) -> list[int]:
        return list(self.manifest["batch_sizes"])

    @property
    def camera_shapes(self) -> dict[str, tuple[int, int]]:
        return {k: tuple(v) for k, v in self.manifest["camera_shapes"].items()}

    def _encode(self, texts: list[str]) -> np.ndarray:
        if self._tokenizer is None:
            self._tokenizer = _load_tokenizer(self.directory / "tokenizer")
        ids = np.asarray(self._tokenizer(texts), np.int32)
        return np.concatenate([np.asarray(self._text(self.params, jnp.asarray(ids[i:i + 1]))) for i in range(len(ids))])

    def _step(self, n: int) -> Callable:
        if n not in self._steps:
            if n not in self.batch_sizes:
                raise ExportError(f"{self.directory} has steps for batch sizes {self.batch_sizes}, not {n} "
                                  f"(re-export with --batch-size {n})")
            exported = jax.export.deserialize(bytearray((self.directory / step_file(n)).read_bytes()))
            (_, _, cache_avals, _), _ = jax.tree.unflatten(exported.in_tree, exported.in_avals)
            want = jax.tree.map(lambda x: (x.shape, x.dtype), init_cache(self.config.model, n))
            if jax.tree.map(lambda a: (a.shape, a.dtype), cache_avals) != want:
                raise ExportError(f"{self.directory}: the step's cache does not match this version's layout")
            self._steps[n] = jax.jit(exported.call)
        return self._steps[n]

    def policy(self, num_worlds: int = 1) -> Policy:
        """A fresh per-episode policy over `num_worlds` worlds (an exported batch size)."""
        call, m, model = self._step(num_worlds), self.manifest, self.config.model
        params, norm = self.params, self.norm
        cache = jax.device_put(init_cache(model, num_worlds), self.device)
        return Policy(lambda cache, inputs: call(params, norm, cache, inputs), cache,
                      self.instructions, num_worlds=num_worlds, state_dim=model.state_dim,
                      text_dim=model.text_embed_dim, chunk_len=model.action_pred_steps,
                      temporal_ensembling=m["temporal_ensembling"], ensembling_temp=m["ensembling_temp"],
                      image_shapes=self.camera_shapes)


def load_export(directory, tokenizer: Callable | None = None) -> Export:
    """Load an export directory; `tokenizer(texts) -> (n, 77) int32` overrides the export's `tokenizer/`."""
    return Export(directory, tokenizer)
