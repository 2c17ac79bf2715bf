"""Where a data set entry points, found with file-system calls only (no TensorFlow, so a CLI checks early).

An entry of `data.datasets` is a builder directory (holding `dataset_info.json`), a dataset directory (its
version folders; the newest is used) or a builder name under `data.data_dir`; "ENTRY@SPEC" names the dataset
spec: a shipped one by name, or a .toml spec file (made absolute like the entry). A TFDS data dir (what
`seer-jax data build-sim --out` writes: dataset directories side by side) holding one data set stands for
it; holding several, the error names them. Local paths come back absolute, so TFDS never joins a relative
path onto itself; remote ones ("gs://...") come back as given. `exists` and `glob` default to the local file
system; `data_pipelines.source_tfds` passes `tf.io.gfile`'s.
"""

from __future__ import annotations

import glob as _glob
import os

INFO = "dataset_info.json"


def is_remote(path: str) -> bool:
    return "://" in path


def _absolute(path: str) -> str:
    return path if is_remote(path) else os.path.abspath(os.path.expanduser(path))


def _version(info_path: str) -> tuple:
    parts = os.path.basename(os.path.dirname(info_path)).split(".")
    return tuple(int(x) if x.isdigit() else -1 for x in parts)


def find_builder_dir(path: str, exists=os.path.exists, glob=_glob.glob) -> str | None:
    """The builder directory `path` is (or its newest version folder), or None."""
    if exists(os.path.join(path, INFO)):
        return path
    versions = glob(os.path.join(path, "*", INFO))
    return os.path.dirname(max(versions, key=_version)) if versions else None


def datasets_inside(path: str, glob=_glob.glob) -> list[str]:
    """The dataset directories directly inside `path` (a TFDS data dir), sorted."""
    return sorted({os.path.dirname(os.path.dirname(p)) for p in glob(os.path.join(path, "*", "*", INFO))})


def resolve_entry(entry: str, data_dir: str | None = None, exists=os.path.exists,
                  glob=_glob.glob) -> tuple[str, str | None]:
    """'ENTRY[@SPEC]' -> (absolute builder directory, SPEC or None); FileNotFoundError says what was looked for."""
    path, _, spec = entry.partition("@")
    candidates = [path] if is_remote(path) or os.path.isabs(path) or exists(os.path.expanduser(path)) else []
    if data_dir:
        candidates.append(os.path.join(data_dir, path))
    candidates = [_absolute(c) for c in candidates]
    for c in candidates:
        found = find_builder_dir(c, exists, glob)
        if found:
            return found, spec or None
    for c in candidates:
        inside = datasets_inside(c, glob)
        if len(inside) == 1:
            return find_builder_dir(inside[0], exists, glob), spec or None
        if inside:
            names = ", ".join(os.path.basename(d) for d in inside)
            raise FileNotFoundError(f"{path!r} is a TFDS data dir holding the data sets {names}, not one data "
                                    f"set: name those to train on, e.g. --data {' '.join(inside)}")
    where = f" (looked in {', '.join(candidates)})" if candidates else " (no data_dir given and no such directory)"
    raise FileNotFoundError(f"dataset {path!r} not found{where}: expected a TFDS builder directory with "
                            f"{INFO}, a dataset directory with version folders, or a name under data_dir")


def absolute_spec(spec: str) -> str:
    """A spec named after '@': a shipped name as given, a .toml file as its absolute path (FileNotFoundError
    if absent)."""
    if not spec.endswith(".toml"):
        return spec
    path = _absolute(spec)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"spec file {spec!r} not found (looked for {path})")
    return path


def absolute_entry(entry: str, data_dir: str | None = None) -> str:
    """A data set entry rewritten as its absolute builder directory, a spec file after "@" as its absolute
    path; raises as `resolve_entry`. Remote entries (a remote path, or a name under a remote data_dir) keep
    their path unchanged: read, they are checked."""
    path, _, spec = entry.partition("@")
    spec = absolute_spec(spec) if spec else None
    if is_remote(path) or (data_dir and is_remote(data_dir) and not os.path.exists(os.path.expanduser(path))):
        builder = path
    else:
        builder = resolve_entry(path, data_dir)[0]
    return f"{builder}@{spec}" if spec else builder
