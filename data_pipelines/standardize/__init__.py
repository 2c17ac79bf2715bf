"""Per-dataset standardize functions and their registry.

`resolve(builder_name, features, override=None)` picks the spec: an explicit name (a dataset entry
"path@droid_reference"), else the builder name, else the one spec whose required keys the FeaturesDict
has. `check_features(spec, features, dataset)` stops on a missing key or a wrong shape before reading.
"""

from __future__ import annotations

import numpy as np

from data_pipelines.errors import DataError
from data_pipelines.standardize import bridge, calvin, droid, fractal, libero, sim, taco_play
from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized

SPECS: dict[str, DatasetSpec] = {s.name: s for s in (
    droid.SPEC, droid.REFERENCE_SPEC, bridge.SPEC, fractal.SPEC, taco_play.SPEC, calvin.SPEC, libero.SPEC,
    sim.SPEC)}


def get_spec(name: str) -> DatasetSpec:
    try:
        return SPECS[name]
    except KeyError:
        raise KeyError(f"unknown standardize function {name!r}; known: {', '.join(sorted(SPECS))}") from None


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
    needed = {**spec.required, spec.primary: None, **({spec.wrist: None} if spec.wrist else {})}
    for k, shape in needed.items():
        if k not in shapes:
            return k, f"missing from the FeaturesDict; standardize function {spec.name!r} needs {sorted(needed)}"
        got = shapes[k]
        if shape is None:
            if not (isinstance(got, tuple) and got[:1] == ("image",)):
                return k, f"is {got}, not an image feature; standardize function {spec.name!r} reads it as an image"
        elif shape == "text" or got == "text":
            if shape != got:
                return k, f"is {got!r}; standardize function {spec.name!r} expects {shape!r}"
        elif len(shape) != len(got) or any(a is not None and a != b for a, b in zip(shape, got)):
            return k, f"has shape/dtype {got}; standardize function {spec.name!r} expects a numeric {shape}"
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
    hint = f"candidates by keys: {[s.name for s in by_keys]}" if by_keys else "no spec matches its keys"
    raise DataError(builder_name, None, None, f"cannot tell which standardize function applies ({hint}); "
                    f"name one with 'PATH@NAME', NAME in {sorted(SPECS)}")


__all__ = ["SPECS", "DatasetSpec", "RawEpisode", "Standardized", "get_spec", "resolve", "check_features",
           "feature_shapes"]
