"""`seer-jax data verify DIR`: check an RLDS data set end to end, and name every problem on one line.

For every split of every data set found at DIR (a builder directory, a dataset directory, a name under
--data-dir, or a folder holding several of them, like `data build-sim --out`):
  records   every record's framing and CRCs (`data_pipelines.tfrecord`), and the record count of each
            shard against dataset_info.json
  schema    the dataset's features against the standardize function that reads it, and every record
            parsed with the dataset's own FeaturesDict (features.json)
  images    every image decodes, as uint8 of the shape features.json declares
  values    no NaN/inf in any float feature, and the standardized episode passes the reader's checks
            (`data_pipelines.schema.validate`: shapes, finite state/action, gripper in [-1, 1])
`--episodes N` limits the record parsing and value checks to the first N episodes of each split; the CRCs
are always checked for every record. The exit status is 1 when any problem was found, 2 when DIR holds
no data set (found before TensorFlow is imported, as every data command does).
"""

from __future__ import annotations

import glob as _glob
import os
from dataclasses import dataclass, field

import numpy as np

from data_pipelines import paths
from data_pipelines import tfrecord
from data_pipelines.errors import CorruptRecordError, DataError


@dataclass
class SplitReport:
    name: str
    shards: int = 0
    records: int = 0
    checked: int = 0


@dataclass
class Report:
    dataset: str
    builder_dir: str
    standardize: str | None = None
    splits: list[SplitReport] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    def summary(self) -> list[str]:
        spec = f"standardize {self.standardize!r}" if self.standardize else "no standardize function"
        lines = [f"{self.dataset} ({self.builder_dir}, {spec})"]
        for s in self.splits:
            lines.append(f"  {s.name}: {s.shards} shard(s), {s.records} records, {s.checked} episodes checked "
                         f"in full")
        return lines


def find_builder_dirs(entry: str, data_dir: str | None = None) -> list[tuple[str, str | None]]:
    """(builder directory, dataset spec (name or .toml path) or None) of `entry` ("DIR[@SPEC]", as
    `data_pipelines.paths` resolves it), or of every builder directory (version folder) up to three levels
    below DIR."""
    path = entry.partition("@")[0]
    fs = {}
    if paths.is_remote(path) or (data_dir and paths.is_remote(data_dir)):
        from data_pipelines.tf_setup import tf

        fs = {"exists": tf.io.gfile.exists, "glob": tf.io.gfile.glob}
    try:
        return [paths.resolve_entry(entry, data_dir, **fs)]
    except FileNotFoundError:
        root = path if paths.is_remote(path) else os.path.abspath(os.path.expanduser(path))
        glob = fs.get("glob", _glob.glob)
        found = {os.path.dirname(info) for depth in (1, 2, 3)
                 for info in glob(os.path.join(root, *["*"] * depth, paths.INFO))}
        if not found:
            raise
    return [(d, None) for d in sorted(found)]


def _first_line(e: Exception) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _feature_at(features, key: str):
    from data_pipelines.tf_setup import tfds

    f = features
    for part in key.split("/"):
        f = f.feature if isinstance(f, tfds.features.Dataset) else f
        f = f[part]
    return f


class _Episodes:
    """Parse, decode and check the episodes of one data set."""

    def __init__(self, name: str, features, spec):
        from data_pipelines.source_tfds import _skip_decoders
        from data_pipelines.standardize import feature_shapes

        self.name, self.features, self.spec = name, features, spec
        self.decoders = _skip_decoders(features)
        self.images = {k: v[1:] for k, v in feature_shapes(features).items()
                       if isinstance(v, tuple) and v[:1] == ("image",)
                       and np.dtype(_feature_at(features, k).np_dtype) == np.uint8}

    def error(self, label: str, key: str | None, message: str) -> str:
        return str(DataError(self.name, label, key, message))

    def parse(self, record: bytes) -> dict:
        from data_pipelines.source_tfds import _flatten
        from data_pipelines.tf_setup import tf

        ex = self.features.deserialize_example(tf.constant(record), decoders=self.decoders)
        batched = list(ex["steps"].batch(1 << 30))
        if not batched:
            raise ValueError("empty episode (no steps)")
        episode = {"steps": batched[0], **{k: v for k, v in ex.items() if k != "steps"}}
        return {k: np.asarray(v.numpy()) for k, v in _flatten(episode).items()}

    def check(self, split: str, pos: int, record: bytes) -> list[str]:
        from data_pipelines.source_tfds import episode_label

        label = episode_label(split, pos)
        try:
            arrays = self.parse(record)
        except Exception as e:  # noqa: BLE001 - a record that does not parse is reported, whatever failed
            return [self.error(label, "record", f"cannot parse the serialized episode: {_first_line(e)}")]
        label = episode_label(split, pos, arrays)
        problems = [p for key, shape in self.images.items() if (p := self._image(label, key, arrays[key], shape))]
        for key, arr in arrays.items():
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                bad = np.argwhere(~np.isfinite(arr))
                where = f"step {bad[0][0]}" if key.startswith("steps/") and arr.ndim else f"index {tuple(bad[0])}"
                problems.append(self.error(label, key, f"{len(bad)} non-finite value(s), the first "
                                                       f"{arr[tuple(bad[0])]} at {where}"))
        if self.spec is not None and not problems:
            problems.extend(self._standardized(label, arrays))
        return problems

    def _image(self, label: str, key: str, encoded: np.ndarray, shape: tuple) -> str | None:
        from data_pipelines.tf_setup import tf

        channels = shape[-1] if shape and shape[-1] in (1, 3, 4) else 0
        for t, value in enumerate(np.asarray(encoded).reshape(-1)):
            try:
                got = tuple(tf.io.decode_image(value, channels=channels, expand_animations=False).shape)
            except Exception as e:  # noqa: BLE001
                return self.error(label, f"{key}[step {t}]", f"cannot decode the image: {_first_line(e)}")
            if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
                return self.error(label, f"{key}[step {t}]", f"decodes to shape {got}, features.json says "
                                                             f"{tuple(shape)}")
        return None

    def _standardized(self, label: str, arrays: dict) -> list[str]:
        from data_pipelines.source_tfds import IMG, to_trajectory

        t = len(arrays["steps/is_first"]) if "steps/is_first" in arrays else 0
        arrays = {k: v for k, v in arrays.items() if k not in self.images}
        arrays[IMG + "primary"] = np.zeros((t, 0, 0, 3), np.uint8)  # pixels were checked above
        if self.spec.wrist is not None:
            arrays[IMG + "wrist"] = np.zeros((t, 0, 0, 3), np.uint8)
        try:
            to_trajectory(self.name, self.spec, label, arrays)
        except DataError as e:
            return [str(e)]
        except Exception as e:  # noqa: BLE001 - a standardize function failing on odd values is a finding too
            return [self.error(label, None, f"standardize function {self.spec.name!r} failed: {_first_line(e)}")]
        return []


def _shard_path(builder, filename: str) -> str:
    return filename if os.path.isabs(filename) or "://" in filename else os.path.join(builder.data_dir, filename)


def verify_builder(builder_dir: str, spec_name: str | None = None, splits: list[str] | None = None,
                   episodes: int | None = None) -> Report:
    """Check one builder directory; every problem found is a line of `Report.problems`."""
    from data_pipelines import standardize as std
    from data_pipelines.source_tfds import episode_label
    from data_pipelines.tf_setup import tf, tfds

    try:
        builder = tfds.builder_from_directory(builder_dir)
        features = builder.info.features
    except Exception as e:  # noqa: BLE001 - a data set whose info or features do not load is a finding
        return Report("?", builder_dir, problems=[f"{builder_dir}: cannot open the data set: {_first_line(e)}"])
    name = builder.info.name
    report = Report(name, builder_dir)
    spec = None
    try:
        spec = std.resolve(name, features, spec_name)
        std.check_features(spec, features, name)
        report.standardize = spec.name
    except (DataError, KeyError, std.SpecError) as e:  # the data against the spec, an unknown or a bad spec
        report.problems.append(str(e.args[0]) if isinstance(e, KeyError) else str(e))
        spec = None
    checker = _Episodes(name, features, spec)
    for split in splits or sorted(builder.info.splits):
        if split not in builder.info.splits:
            report.problems.append(str(DataError(name, None, None, f"no split {split!r}; splits are "
                                                                  f"{sorted(builder.info.splits)}")))
            continue
        rep = SplitReport(split)
        report.splits.append(rep)
        pos = 0
        for ins in builder.info.splits[split].file_instructions:
            path = _shard_path(builder, ins.filename)
            rep.shards += 1
            if not tf.io.gfile.exists(path):
                report.problems.append(str(DataError(name, None, None, f"{path}: shard listed in dataset_info.json "
                                                                      f"is missing")))
                pos += ins.examples_in_shard
                continue
            size = tf.io.gfile.stat(path).length
            count = 0
            for off, record, problem in tfrecord.scan(path, size, tf.io.gfile.GFile):
                count += 1
                if problem:
                    report.problems.append(str(CorruptRecordError(name, episode_label(split, pos), path, off,
                                                                  problem)))
                elif episodes is None or rep.checked < episodes:
                    report.problems.extend(checker.check(split, pos, record))
                    rep.checked += 1
                pos += 1
            rep.records += count
            if count != ins.examples_in_shard:
                report.problems.append(str(DataError(name, None, None, f"{path}: {count} records read, "
                                                                      f"dataset_info.json says {ins.examples_in_shard}")))
    return report


def run(path: str, data_dir: str | None = None, splits: list[str] | None = None, episodes: int | None = None) -> int:
    """Verify and print; 0 when nothing was found, 1 when problems were (one line each), 2 when no data set."""
    try:
        builder_dirs = find_builder_dirs(path, data_dir)
    except FileNotFoundError as e:
        print(f"seer-jax data verify: {e}")
        return 2
    problems = []
    for builder_dir, spec_name in builder_dirs:
        report = verify_builder(builder_dir, spec_name, splits, episodes)
        print("\n".join(report.summary()), flush=True)
        problems.extend(report.problems)
    if not problems:
        print("no problems found")
        return 0
    print(f"{len(problems)} problem(s):")
    print("\n".join(problems))
    return 1
