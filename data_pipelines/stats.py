"""Dataset statistics for normalization, computed over standardized episodes (`seer-jax data stats`).

One pass over the split without decoding images. Mean, std, min and max are exact (float64 sums);
q01/q99 are exact up to `max_samples` transitions and otherwise come from a seeded uniform sample of that
many transitions. The JSON also holds the episode and transition counts (mixture weights use them), the
filtered/skipped counts, and the standardize metadata (arm scaling, the dataset's gripper meaning), so
the dict saved in a checkpoint is enough for a policy to map its outputs back to robot commands; a file
computed with another version of the spec is computed again when the loader next needs it (`same_spec`).
It is written beside the data (`<builder_dir>/seer_stats_<spec>_<split>.json`) or, where that directory
cannot be written, under ~/.cache/seer_jax/stats/.
"""

from __future__ import annotations

import hashlib
import json
import os
import re

import numpy as np
from tqdm import tqdm

FORMAT = "seer-jax/stats/1"


class _Moments:
    def __init__(self, dim: int, max_samples: int, rng: np.random.Generator):
        self.n, self.sum, self.sq = 0, np.zeros(dim), np.zeros(dim)
        self.min, self.max = np.full(dim, np.inf), np.full(dim, -np.inf)
        self.max_samples, self.rng = max_samples, rng
        self.keys = np.empty(0)
        self.samples = np.empty((0, dim))

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        self.n += len(x)
        self.sum += x.sum(0)
        self.sq += (x * x).sum(0)
        self.min, self.max = np.minimum(self.min, x.min(0)), np.maximum(self.max, x.max(0))
        # Bottom-k random keys: a uniform sample without replacement of at most max_samples rows.
        self.keys = np.concatenate([self.keys, self.rng.random(len(x))])
        self.samples = np.concatenate([self.samples, x])
        if len(self.keys) > 2 * self.max_samples:
            self._trim()

    def _trim(self) -> None:
        if len(self.keys) > self.max_samples:
            keep = np.argpartition(self.keys, self.max_samples)[:self.max_samples]
            self.keys, self.samples = self.keys[keep], self.samples[keep]

    def result(self) -> dict:
        self._trim()
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sq / self.n - mean**2, 0.0))
        q01, q99 = np.quantile(self.samples, [0.01, 0.99], axis=0)
        return {k: [float(x) for x in v] for k, v in
                {"mean": mean, "std": std, "min": self.min, "max": self.max, "q01": q01, "q99": q99}.items()}


def usable_trajectories(source, positions, desc: str, progress: bool, filtered: dict, bad: list):
    """Yield the trajectories `source.read(positions)` gives; count filtered episodes per reason into
    `filtered` and collect the reasons of bad ones (read with skip_bad) into `bad`."""
    for item in tqdm(source.read(positions), total=len(positions), desc=desc, unit="ep", disable=not progress):
        if item.trajectory is not None:
            yield item.trajectory
        elif item.bad:
            bad.append(item.reason)
        else:
            filtered[item.reason] = filtered.get(item.reason, 0) + 1


def compute(source, max_samples: int = 2_000_000, seed: int = 0, progress: bool = True) -> dict:
    """Statistics of every episode of `source` (a TfdsSource built with images=False, or a MemorySource)."""
    rng = np.random.default_rng(seed)
    acc: dict[str, _Moments] = {}
    lengths, filtered, bad = [], {}, []
    positions = np.sort(source.positions)
    for t in usable_trajectories(source, positions, f"stats {source.name}", progress, filtered, bad):
        lengths.append(len(t))
        for key in ("action", "state", "fingers"):
            value = getattr(t, key)
            if value is not None:
                acc.setdefault(key, _Moments(value.shape[1], max_samples, rng)).add(value)
    if not lengths:
        from data_pipelines.errors import DataError
        raise DataError(source.name, None, None, f"no usable episodes for statistics (filtered: {filtered}, "
                        f"bad: {len(bad)})")
    out = {
        "format": FORMAT, "dataset": source.name, "builder_dir": source.builder_dir, "split": source.split,
        "spec": source.spec.metadata(), "num_episodes": len(lengths), "num_transitions": int(sum(lengths)),
        "episode_length": {"min": int(min(lengths)), "mean": float(np.mean(lengths)), "max": int(max(lengths))},
        "filtered": filtered, "skipped_bad": len(bad), "bad_examples": bad[:5],
        "quantile_samples": int(min(acc["action"].n, max_samples)),
    }
    out.update({k: m.result() for k, m in acc.items()})
    return out


def same_spec(stats: dict, spec) -> bool:
    """Whether `stats` were computed with `spec` as it reads now (the normalized spec saved in them)."""
    return json.loads(json.dumps(stats.get("spec", {}).get("spec"))) == json.loads(json.dumps(spec.fields))


def _split_tag(split: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", split).strip("-")


def default_path(builder_dir: str, spec: str, split: str) -> str:
    """Beside the data when that directory is writable, else in the user cache."""
    name = f"seer_stats_{spec}_{_split_tag(split)}.json"
    if "://" not in builder_dir and os.access(builder_dir, os.W_OK):
        return os.path.join(builder_dir, name)
    digest = hashlib.sha1(builder_dir.encode()).hexdigest()[:12]
    return os.path.join(os.path.expanduser("~/.cache/seer_jax/stats"), f"{digest}_{name}")


def find(builder_dir: str, spec: str, split: str) -> list[str]:
    """The stats files of (data set, spec name, split) that exist: beside the data, then in the user cache."""
    paths = dict.fromkeys([os.path.join(builder_dir, f"seer_stats_{spec}_{_split_tag(split)}.json"),
                           default_path(builder_dir, spec, split)])
    return [p for p in paths if os.path.exists(p)]


def save(stats: dict, path: str) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(stats, f, indent=1)
    os.replace(tmp, path)
    return path


def load(path: str) -> dict:
    with open(path) as f:
        stats = json.load(f)
    if stats.get("format") != FORMAT:
        raise ValueError(f"{path}: not a seer-jax stats file (format {stats.get('format')!r}, expected {FORMAT!r})")
    return stats
