"""Dataset specs: the shipped ones (`specs/*.toml`) and any TOML file a user writes, one mechanism.

`get_spec(ref)` is a shipped spec by name ("droid") or a spec file by path ("my_robot.toml"). A data set
entry names one as "PATH@droid" or "PATH@my_robot.toml". `resolve(builder_name, features, override=None)`
picks the spec: the one named, else a shipped one by builder name, else the one shipped spec whose keys
the FeaturesDict has. `check_features(spec, features, dataset)` stops on a missing key or a wrong shape
before reading.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path

import numpy as np

from data_pipelines.errors import DataError
from data_pipelines.standardize import declarative, spec_file
from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized
from data_pipelines.standardize.spec_file import SpecError

SHIPPED_DIR = Path(__file__).parent / "specs"
SHIPPED = tuple(sorted(p.stem for p in SHIPPED_DIR.glob("*.toml")))


def is_spec_file(ref: str) -> bool:
    return ref.endswith(".toml")


def _unknown(name: str) -> KeyError:
    return KeyError(f"unknown dataset spec {name!r}; shipped: {', '.join(SHIPPED)}; or a path to a .toml spec file")


def shipped_path(name: str) -> str:
    if name not in SHIPPED:
        raise _unknown(name)
    return str(SHIPPED_DIR / f"{name}.toml")


def _shipped(name: str) -> DatasetSpec:
    path = shipped_path(name)
    fields = spec_file.load(path)
    if fields["name"] != name:
        raise SpecError(path, "name", f"{fields['name']!r} differs from the file's name {name!r}")
    return declarative.build(fields)


SPECS: dict[str, DatasetSpec] = {name: _shipped(name) for name in SHIPPED}


def from_fields(fields: dict, source: str) -> DatasetSpec:
    """The spec of a raw or normalized dict (a user's file, or the "spec" of a checkpoint's metadata)."""
    fields = spec_file.normalize(fields, source)
    if fields["name"] in SPECS and fields != SPECS[fields["name"]].fields:
        raise SpecError(source, "name", f"{fields['name']!r} is a shipped spec's name; give this spec its own")
    return declarative.build(fields)


def get_spec(ref: str) -> DatasetSpec:
    """A shipped spec by name, or a spec file by path (KeyError for an unknown name, SpecError for a bad file)."""
    if is_spec_file(ref):
        path = os.path.abspath(os.path.expanduser(ref))
        return from_fields(spec_file.read_toml(path), path)
    if ref not in SPECS:
        raise _unknown(ref)
    return SPECS[ref]


def checked_entry(entry: str, data_dir: str | None = None) -> str:
    """`paths.absolute_entry(entry, data_dir)` with the spec after "@" loaded, so that a missing data set, an
    unknown spec name (KeyError) or a bad spec file (SpecError) stops before anything is read."""
    from data_pipelines.paths import absolute_entry

    entry = absolute_entry(entry, data_dir)
    ref = entry.partition("@")[2]
    if ref:
        get_spec(ref)
    return entry


def feature_shapes(features) -> dict[str, tuple]:
    """Flat feature key -> per-step shape (steps/...) or shape (episode_metadata/...), from a FeaturesDict.

    Text features map to the string "text", images to ("image", H, W, C)."""
    from data_pipelines.tf_setup import tfds

    out: dict[str, tuple] = {}

    def walk(f, prefix):
        if isinstance(f, tfds.features.Dataset):
            walk(f.feature, prefix)
        elif isinstance(f, tfds.features.FeaturesDict):
            for k in f.keys():
                walk(f[k], f"{prefix}/{k}" if prefix else k)
        elif isinstance(f, tfds.features.Text):
            out[prefix] = "text"
        elif isinstance(f, tfds.features.Image):
            out[prefix] = ("image",) + tuple(f.shape)
        else:
            out[prefix] = tuple(f.shape) if np.dtype(f.np_dtype).kind in "fiub" else ("non-numeric",)

    walk(features, "")
    return out


def mismatch(spec: DatasetSpec, shapes: dict[str, tuple]) -> tuple[str, str] | None:
    """The first (key, problem) that stops `spec` from reading a dataset with these feature shapes."""
    for key, needs in spec.required.items():
        if key not in shapes:
            close = difflib.get_close_matches(key, list(shapes), 1, 0.75)
            hint = f" (did you mean {close[0]}?)" if close else ""
            return key, (f"missing from the FeaturesDict{hint}; spec {spec.name!r} reads it as "
                         f"{', '.join(n.field for n in needs)}")
        for need in needs:
            bad = declarative.problem(need, shapes[key], spec.name)
            if bad:
                return key, bad
    return None


def check_features(spec: DatasetSpec, features, dataset: str) -> None:
    bad = mismatch(spec, feature_shapes(features))
    if bad:
        raise DataError(dataset, None, bad[0], bad[1])


def resolve(builder_name: str, features, override: str | None = None) -> DatasetSpec:
    if override:
        return get_spec(override)
    by_name = [s for s in SPECS.values() if s.matches_name(builder_name)]
    if len(by_name) == 1:
        return by_name[0]
    shapes = feature_shapes(features)
    by_keys = [s for s in SPECS.values() if s.builder_names and mismatch(s, shapes) is None]
    if len(by_keys) == 1:
        return by_keys[0]
    hint = f"candidates by keys: {[s.name for s in by_keys]}" if by_keys else "no shipped spec matches its keys"
    raise DataError(builder_name, None, None, f"cannot tell which dataset spec applies ({hint}); name one with "
                    f"'PATH@NAME', NAME in {list(SHIPPED)}, or write one: 'PATH@my_spec.toml' (seer-jax data "
                    f"inspect PATH --propose-spec drafts it)")


__all__ = ["SPECS", "SHIPPED", "DatasetSpec", "RawEpisode", "Standardized", "SpecError", "get_spec", "from_fields",
           "checked_entry", "resolve", "check_features", "feature_shapes", "is_spec_file"]
