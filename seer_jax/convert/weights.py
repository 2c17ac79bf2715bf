"""Copying a PyTorch state dict into a seer-jax parameter subtree, with full key coverage.

A `Weights` wraps the flat `name -> tensor` mapping of one source. Converters `take` keys (each key at most
once), declare known-unused keys with `ignore` (each with a reason, for the report), and call `finish`:
it raises one `ConversionError` that lists every missing key, every wrong shape (naming the key, the
checkpoint's shape and the one the model needs) and every key that nothing consumed or ignored.

Layout rules (PyTorch -> Flax): `nn.Linear` weight (out, in) becomes the Dense kernel (in, out); HF GPT-2's
`Conv1D` weight is already (in, out); a Conv2d weight (out, in, kh, kw) becomes (kh, kw, in, out) for NHWC
input; LayerNorm weight/bias become scale/bias; embeddings and plain parameters copy as they are. The
expected shapes come from the model's own parameter tree (`jax.ShapeDtypeStruct`s), so a converted
subtree always has exactly the keys and shapes that the Flax module declares.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np


class ConversionError(ValueError):
    """A source cannot be converted; the message names the file, the keys and the shapes involved."""


def to_numpy(value: Any) -> np.ndarray:
    """A torch tensor (any float dtype, on any device) or array -> a float32 numpy array (ints stay ints)."""
    if hasattr(value, "detach"):  # torch.Tensor, without importing torch here
        value = value.detach().cpu()
        if value.is_floating_point():
            value = value.float()
        value = value.numpy()
    arr = np.asarray(value)
    return arr.astype(np.float32) if np.issubdtype(arr.dtype, np.floating) else arr


@dataclass
class Report:
    """What a conversion read: counts, ignored keys grouped by reason, and notes for the user."""

    source: str
    format: str
    converted: int = 0
    ignored: dict[str, list[str]] = field(default_factory=dict)  # reason -> keys
    notes: list[str] = field(default_factory=list)

    def merge(self, other: "Report", label: str) -> None:
        self.converted += other.converted
        for reason, keys in other.ignored.items():
            self.ignored.setdefault(f"{label}: {reason}", []).extend(keys)
        self.notes.extend(f"{label}: {n}" for n in other.notes)

    def to_dict(self) -> dict:
        return {"source": self.source, "format": self.format, "converted_keys": self.converted,
                "ignored": {reason: {"count": len(keys), "keys": keys} for reason, keys in self.ignored.items()},
                "notes": list(self.notes)}

    def summary(self) -> str:
        lines = [f"{self.format} from {self.source}: {self.converted} keys converted"]
        for reason, keys in self.ignored.items():
            shown = ", ".join(keys[:4]) + (f", ... ({len(keys)} keys)" if len(keys) > 4 else "")
            lines.append(f"  ignored ({reason}): {shown}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


def _shape(s) -> tuple[int, ...]:
    return tuple(int(d) for d in s)


class Weights:
    """A flat state dict being consumed by one converter (see the module docstring)."""

    def __init__(self, arrays: Mapping[str, Any], source: str, format: str):
        self._arrays = dict(arrays)
        self.source = source
        self.report = Report(source, format)
        self._used: set[str] = set()
        self._problems: list[str] = []

    # ---- queries ----------------------------------------------------------------------------------------
    def keys(self) -> list[str]:
        return list(self._arrays)

    def __contains__(self, key: str) -> bool:
        return key in self._arrays

    def has_prefix(self, prefix: str) -> bool:
        return any(k.startswith(prefix) for k in self._arrays)

    def shape(self, key: str) -> tuple[int, ...]:
        """The shape of a key that must exist (used to read dimensions before converting)."""
        if key not in self._arrays:
            raise ConversionError(f"{self.source}: missing key {key!r} (needed to read the model's dimensions)")
        return _shape(self._arrays[key].shape)

    def count_indexed(self, prefix: str) -> int:
        """How many consecutive `prefix{i}.` groups exist (e.g. `blocks.` -> the number of blocks)."""
        n = 0
        while self.has_prefix(f"{prefix}{n}."):
            n += 1
        return n

    # ---- consumption ------------------------------------------------------------------------------------
    def take(self, key: str, shape: Sequence[int]) -> np.ndarray:
        """The array at `key` as float32, checked against `shape` (the PyTorch-layout shape the model needs).

        A missing key or a wrong shape is recorded (and raised by `finish`); zeros stand in meanwhile.
        """
        shape = _shape(shape)
        if key in self._used:
            raise ConversionError(f"{self.source}: key {key!r} was converted twice (a converter bug)")
        if key not in self._arrays:
            self._problems.append(f"missing key {key!r} (the model needs shape {shape})")
            return np.zeros(shape, np.float32)
        self._used.add(key)
        got = _shape(self._arrays[key].shape)
        if got != shape:
            self._problems.append(f"{key!r}: the checkpoint has shape {got}, the model needs {shape}")
            return np.zeros(shape, np.float32)
        arr = to_numpy(self._arrays[key])
        check_finite(arr, f"{self.source}: tensor {key!r}")
        self.report.converted += 1
        return arr

    def peek(self, key: str) -> np.ndarray:
        """The array at an existing key without consuming it (for checks on fixed buffers)."""
        return to_numpy(self._arrays[key])

    def ignore(self, pattern: str, reason: str) -> list[str]:
        """Mark the unconsumed keys matching a glob `pattern` as known and unused; returns them."""
        hits = [k for k in self._arrays if k not in self._used and fnmatch.fnmatchcase(k, pattern)]
        self._used.update(hits)
        if hits:
            self.report.ignored.setdefault(reason, []).extend(hits)
        return hits

    def fixed(self, key: str, want: np.ndarray, what: str, tol: float = 1e-4) -> None:
        """A fixed buffer that seer-jax regenerates: check it equals `want` (else a problem), then ignore it."""
        got = self.peek(key)
        self.ignore(key, f"{what}, regenerated by seer-jax (checked equal)")
        if got.shape != want.shape:
            self.problem(f"{key!r}: shape {got.shape}, but the {what} seer-jax regenerates has {want.shape}")
        elif not (diff := float(np.abs(got - want).max(initial=0.0))) <= tol:  # NaN/inf in the table too
            self.problem(f"{key!r} is not the {what} (max difference {diff:.3g}); seer-jax regenerates that table "
                         f"and cannot carry learned values")

    def problem(self, message: str) -> None:
        """Record a problem found by a converter's own checks (raised by `finish`)."""
        self._problems.append(message)

    def finish(self) -> Report:
        """Raise one error listing every problem and every unexpected key; else return the report."""
        unexpected = [k for k in self._arrays if k not in self._used]
        problems = list(self._problems)
        if unexpected:
            shown = ", ".join(f"{k!r} {_shape(self._arrays[k].shape)}" for k in unexpected[:20])
            more = f" and {len(unexpected) - 20} more" if len(unexpected) > 20 else ""
            problems.append(f"{len(unexpected)} unexpected keys that no rule converts or ignores: {shown}{more}")
        if problems:
            listing = "\n  ".join(problems[:40])
            if len(problems) > 40:
                listing += f"\n  ... {len(problems) - 40} more"
            raise ConversionError(f"cannot convert {self.source} ({self.report.format}): "
                                  f"{len(problems)} problem(s):\n  {listing}")
        return self.report

    # ---- layout helpers (expected: the module's subtree of ShapeDtypeStructs) --------------------------------
    def dense(self, key: str, expected: Mapping, transpose: bool = True) -> dict:
        """`nn.Linear` (`transpose=True`) or HF `Conv1D` (`False`) at `key` -> {kernel, bias?}."""
        k_shape = _shape(expected["kernel"].shape)
        kernel = self.take(f"{key}.weight", k_shape[::-1] if transpose else k_shape)
        out = {"kernel": kernel.T if transpose else kernel}
        if "bias" in expected:
            out["bias"] = self.take(f"{key}.bias", expected["bias"].shape)
        return out

    def fused_dense(self, keys: Sequence[str], expected: Mapping) -> dict:
        """Separate `nn.Linear`s (e.g. HF q/k/v) concatenated along the output -> one {kernel, bias}."""
        d_in, d_out = _shape(expected["kernel"].shape)
        part = d_out // len(keys)
        kernel = np.concatenate([self.take(f"{k}.weight", (part, d_in)).T for k in keys], axis=1)
        out = {"kernel": kernel}
        if "bias" in expected:
            out["bias"] = np.concatenate([self.take(f"{k}.bias", (part,)) for k in keys])
        return out

    def layer_norm(self, key: str, expected: Mapping) -> dict:
        return {"scale": self.take(f"{key}.weight", expected["scale"].shape),
                "bias": self.take(f"{key}.bias", expected["bias"].shape)}

    def conv(self, key: str, expected: Mapping) -> dict:
        kh, kw, c_in, c_out = _shape(expected["kernel"].shape)
        out = {"kernel": self.take(f"{key}.weight", (c_out, c_in, kh, kw)).transpose(2, 3, 1, 0)}
        if "bias" in expected:
            out["bias"] = self.take(f"{key}.bias", expected["bias"].shape)
        return out

    def timm_block(self, prefix: str, expected: Mapping) -> dict:
        """A timm `Block` (`norm1`, `attn.qkv`, `attn.proj`, `norm2`, `mlp.fc1`, `mlp.fc2`) at `prefix` -> our `Block`."""
        e, b = expected, prefix
        return {"norm1": self.layer_norm(b + "norm1", e["norm1"]), "norm2": self.layer_norm(b + "norm2", e["norm2"]),
                "attn": {"qkv": self.dense(b + "attn.qkv", e["attn"]["qkv"]),
                         "proj": self.dense(b + "attn.proj", e["attn"]["proj"])},
                "mlp": {"fc1": self.dense(b + "mlp.fc1", e["mlp"]["fc1"]), "fc2": self.dense(b + "mlp.fc2", e["mlp"]["fc2"])}}

    def param(self, key: str, expected, transform: Callable[[np.ndarray], np.ndarray] | None = None,
              source_shape: Sequence[int] | None = None) -> np.ndarray:
        """A plain parameter; `source_shape` and `transform` when the layouts differ."""
        arr = self.take(key, source_shape if source_shape is not None else expected.shape)
        return transform(arr) if transform else arr


def check_finite(value, where: str) -> None:
    """Raise a one-line `ConversionError` when an array, or any array of a nested mapping, holds NaN or inf;
    `where` names it ("<file>: tensor 'blocks.0.attn.qkv.weight'", "--mae DIR: params")."""
    if isinstance(value, Mapping):
        for k, v in value.items():
            check_finite(v, f"{where}/{k}")
        return
    arr = np.asarray(value)
    if arr.dtype.kind not in "fcV" or np.isfinite(arr).all():  # "V": bfloat16 and the other ml_dtypes floats
        return
    nan, inf = int(np.isnan(arr).sum()), int(np.isinf(arr).sum())
    first = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
    raise ConversionError(f"{where} {_shape(arr.shape)} holds {nan} NaN and {inf} inf value(s) (the first at index "
                          f"{first}); refusing to convert non-finite weights (a diverged or damaged checkpoint?)")


def check_tree(converted: Mapping, expected: Mapping, where: str) -> None:
    """Raise unless `converted` has exactly the keys and shapes of the module tree `expected`."""
    problems: list[str] = []

    def walk(c, e, path):
        if isinstance(e, Mapping):
            if not isinstance(c, Mapping):
                problems.append(f"{path}: expected a subtree, got an array")
                return
            for k in sorted(set(e) | set(c)):
                if k not in c:
                    problems.append(f"{path}/{k}: not filled by the converter")
                elif k not in e:
                    problems.append(f"{path}/{k}: filled but the model has no such parameter")
                else:
                    walk(c[k], e[k], f"{path}/{k}")
        elif _shape(np.shape(c)) != _shape(e.shape):
            problems.append(f"{path}: converted shape {_shape(np.shape(c))}, the model needs {_shape(e.shape)}")

    walk(converted, expected, where)
    if problems:
        raise ConversionError(f"converted {where} does not fit the model:\n  " + "\n  ".join(problems[:40]))
