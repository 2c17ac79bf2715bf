"""Reading RLDS episodes from a TFDS dataset on tf.data, in any order, with images decoded in parallel.

A dataset entry is a builder directory (holding `dataset_info.json`), a dataset directory (its newest
version is used), or a builder name looked up under `data_dir`; "ENTRY@SPEC" names the dataset spec (a
shipped name or a .toml file; `spec` passes one already resolved). The split may be sliced as TFDS allows
("train[:95%]"). Episodes are addressed by their position in the split: `EpisodeIndex` finds every record's
byte range by walking the TFRecord headers, so `TfdsSource.read(positions)` reads episodes in exactly the
order given (a seeded permutation, a resumed run's remainder) with `FixedLengthRecordDataset`, parses them
with the dataset's own FeaturesDict, drops filtered episodes before decoding, and decodes and resizes
(CLIP-style) the two views it needs with `num_workers` parallel calls, order preserved. The random shift's
edge padding happens later, once, when a trajectory enters a window pool (in TensorFlow it cost this stage
13 % more CPU: docs/data.md).

Bad input: every record is read with its CRC and checked (`data_pipelines.tfrecord`); a CRC mismatch, a
failed decode or a failed parse stops the stream at that episode, which is then re-read eagerly to name
what is wrong: a `CorruptRecordError` with the file and the record's byte offset, or the key and step at
fault. A corrupt record header stops already when the split is opened. With `skip_bad` a bad episode is
counted as skipped and reading resumes at the next position.
"""

from __future__ import annotations

import collections
import itertools
import logging
import os
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from data_pipelines import paths
from data_pipelines import standardize as std
from data_pipelines import tfrecord
from data_pipelines.errors import CorruptRecordError, DataError
from data_pipelines.images import tf_resize
from data_pipelines.schema import Trajectory, validate
from data_pipelines.tf_setup import tf, tfds

IMG = "__image__/"
MAX_LOGGED = 5  # skipped bad episodes logged per source
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Item:
    """One read episode: a trajectory, or None with the reason it was filtered or skipped."""

    pos: int
    trajectory: Trajectory | None
    reason: str = ""
    bad: bool = False  # skipped as bad input (with skip_bad), not filtered by the spec


def resolve_builder_dir(entry: str, data_dir: str | None) -> tuple[str, str | None]:
    """'ENTRY[@SPEC]' -> (absolute builder directory, SPEC or None): `data_pipelines.paths.resolve_entry` on
    `tf.io.gfile` (remote file systems too)."""
    return paths.resolve_entry(entry, data_dir, exists=tf.io.gfile.exists, glob=tf.io.gfile.glob)


def record_ranges(path: str, dataset: str | None = None) -> list[tuple[int, int]]:
    """(offset of the data, length) of every record of an uncompressed TFRecord file, from its headers
    (their CRCs checked)."""
    out = []
    size = tf.io.gfile.stat(path).length
    with tf.io.gfile.GFile(path, "rb") as f:
        off = 0
        while off < size:
            f.seek(off)
            n, problem = tfrecord.parse_header(f.read(tfrecord.HEADER), size - off)
            if problem:
                raise CorruptRecordError(dataset or path, None, path, off, problem)
            out.append((off + tfrecord.HEADER, n))
            off += tfrecord.HEADER + n + tfrecord.FOOTER
    return out


class EpisodeIndex:
    """Byte ranges of the episodes of one split (positions 0 .. N-1 in TFDS order)."""

    def __init__(self, builder, split: str, dataset: str):
        try:
            instructions = builder.info.splits[split].file_instructions
        except (KeyError, ValueError) as e:
            raise DataError(dataset, None, None, f"split {split!r}: {e}; splits are "
                            f"{sorted(builder.info.splits)}") from None
        files, file_idx, offsets, lengths, sizes = [], [], [], [], []
        for ins in instructions:
            path = ins.filename if os.path.isabs(ins.filename) or "://" in ins.filename else os.path.join(
                builder.data_dir, ins.filename)
            ranges = record_ranges(path, dataset)
            if len(ranges) != ins.examples_in_shard:
                raise DataError(dataset, None, None, f"{path} holds {len(ranges)} records, dataset_info says "
                                f"{ins.examples_in_shard}")
            files.append(path)
            size = tf.io.gfile.stat(path).length
            for off, n in ranges[ins.skip:ins.skip + ins.take]:
                file_idx.append(len(files) - 1)
                offsets.append(off)
                lengths.append(n)
                sizes.append(size)
        self.files = files
        self.file_idx = np.asarray(file_idx, np.int64)
        self.offsets = np.asarray(offsets, np.int64)
        self.lengths = np.asarray(lengths, np.int64)
        self.footers = np.asarray(sizes, np.int64) - self.offsets - self.lengths

    def __len__(self) -> int:
        return len(self.offsets)

    def key(self, pos: int) -> str:
        """A name of episode `pos` that does not depend on how the split is sliced: its shard file's name and
        the byte offset of its record ("<shard>@<offset>"); feature stores are keyed by it."""
        return f"{os.path.basename(self.files[self.file_idx[pos]])}@{int(self.offsets[pos])}"

    def read_bytes(self, pos: int, crc: bool = False) -> bytes:
        """Episode `pos`'s record data (followed by its 4 CRC bytes with `crc`)."""
        with tf.io.gfile.GFile(self.files[self.file_idx[pos]], "rb") as f:
            f.seek(int(self.offsets[pos]))
            return f.read(int(self.lengths[pos]) + (tfrecord.FOOTER if crc else 0))

    def corrupt(self, pos: int, dataset: str, label: str) -> CorruptRecordError | None:
        """The error for episode `pos` when its record's data does not match its CRC, else None."""
        if tfrecord.data_ok(self.read_bytes(pos, crc=True)):
            return None
        return CorruptRecordError(dataset, label, self.files[self.file_idx[pos]],
                                  int(self.offsets[pos]) - tfrecord.HEADER, tfrecord.BAD_DATA)


def _flatten(tree, prefix: str = "") -> dict:
    out = {}
    for k, v in tree.items():
        key = f"{prefix}/{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _image_keys(features) -> list[str]:
    return [k for k, v in std.feature_shapes(features).items() if isinstance(v, tuple) and v[:1] == ("image",)]


def _skip_decoders(features):
    tree: dict = {}
    for key in _image_keys(features):
        node = tree
        parts = key.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = tfds.decode.SkipDecoding()
    return tree


def episode_label(split: str, pos: int, arrays: dict | None = None) -> str:
    """How errors name episode `pos` of `split`: its position, and its id where the metadata has one."""
    text = f"{pos} of split {split!r}"
    for key in ("episode_metadata/file_path", "episode_metadata/episode_id", "episode_metadata/file"):
        if arrays is not None and key in arrays:
            v = np.asarray(arrays[key]).item()
            text += f" ({key.split('/')[-1]}={v.decode() if isinstance(v, bytes) else v})"
            break
    return text


def raw_episodes(builder_dir: str, split: str, count: int | None) -> Iterator[tuple[str, dict]]:
    """(label, flat numpy arrays) of the first `count` episodes of `split` (all: None), parsed with the data set's
    FeaturesDict and read with no spec (images left encoded): for tools that look at a data set before it
    has a spec (`data_pipelines.propose_spec`). Empty episodes are left out."""
    builder = tfds.builder_from_directory(builder_dir)
    features = builder.info.features
    index = EpisodeIndex(builder, split, builder.info.name)
    decoders = _skip_decoders(features)
    for pos in range(len(index) if count is None else min(count, len(index))):
        ex = features.deserialize_example(tf.constant(index.read_bytes(pos)), decoders=decoders)
        steps = list(ex["steps"].batch(1 << 30).as_numpy_iterator())
        if not steps:
            continue
        arrays = _flatten({"steps": steps[0], **{k: tf.nest.map_structure(lambda v: v.numpy(), v)
                                                 for k, v in ex.items() if k != "steps"}})
        yield episode_label(split, pos, arrays), arrays


def to_trajectory(dataset: str, spec, label: str, arrays: dict) -> Trajectory:
    """A parsed episode's flat arrays (views under IMG + "primary" / "wrist") -> a validated Trajectory."""
    primary = arrays.pop(IMG + "primary")
    wrist = arrays.pop(IMG + "wrist", None)
    ep = std.RawEpisode(dataset, label, arrays)
    out = spec.standardize(ep)
    t = out.state.shape[0]
    step = out.step if out.step is not None else np.arange(t, dtype=np.int64)
    return validate(Trajectory(dataset, ep.episode, primary, wrist, out.state, out.action, out.language,
                               step, out.fingers))


class TfdsSource:
    """Episodes of one RLDS dataset (this host's share), read in a given order and standardized."""

    def __init__(self, entry: str, data_dir: str | None = None, split: str = "train", image_size: int = 224,
                 num_workers: int | None = None, num_parallel_reads: int = 8,
                 skip_bad: bool = False, process_index: int = 0, process_count: int = 1, images: bool = True,
                 spec: std.DatasetSpec | None = None):
        self.builder_dir, override = resolve_builder_dir(entry, data_dir)
        self.builder = tfds.builder_from_directory(self.builder_dir)
        self.features = self.builder.info.features
        self.name = self.builder.info.name
        self.spec = spec or std.resolve(self.name, self.features, override)
        std.check_features(self.spec, self.features, self.name)
        self.split, self.image_size = split, image_size
        self.skip_bad, self.images = skip_bad, images
        self._num_skipped = 0
        self.num_workers = num_workers or os.cpu_count() or 1
        self.num_parallel_reads = max(1, num_parallel_reads)
        self.index = EpisodeIndex(self.builder, split, self.name)
        if len(self.index) < process_count:
            raise DataError(self.name, None, None, f"split {split!r} has {len(self.index)} episodes, fewer than "
                            f"the {process_count} processes that share it")
        # This host's positions: every process_count-th episode of the split.
        self.positions = np.arange(process_index, len(self.index), process_count, dtype=np.int64)
        self._files = tf.constant(self.index.files)
        self._decoders = _skip_decoders(self.features)
        self._drop = [k for k in _image_keys(self.features) if k not in (self.spec.primary, self.spec.wrist)]

    def __len__(self) -> int:
        return len(self.positions)

    # ------------------------------------------------------------------------------------------ tf.data
    def _decode_view(self, encoded):
        s = self.image_size

        def one(b):
            return tf_resize(tf.io.decode_image(b, channels=3, expand_animations=False), s)

        return tf.map_fn(one, encoded, fn_output_signature=tf.TensorSpec((s, s, 3), tf.uint8))

    @staticmethod
    def _checked(framed):
        """A record's data from its data + CRC bytes; the pipeline stops (diagnosed later) on a mismatch."""
        ok = tf.numpy_function(tfrecord.data_ok, [framed], tf.bool, stateful=False)
        with tf.control_dependencies([tf.debugging.Assert(tf.reshape(ok, ()), ["TFRecord CRC mismatch"])]):
            return tf.strings.substr(framed, 0, tf.strings.length(framed) - tfrecord.FOOTER)

    def _parse(self, pos, framed):
        record = self._checked(framed)
        ex = self.features.deserialize_example(record, decoders=self._decoders)
        steps = ex["steps"].batch(1 << 30).get_single_element()
        episode = {"steps": steps, **{k: v for k, v in ex.items() if k != "steps"}}
        kept = self.spec.keep(episode) if self.spec.keep else tf.constant(True)
        flat = _flatten(episode)
        for k in self._drop:
            flat.pop(k)
        s = self.image_size
        for view, key in (("primary", self.spec.primary), ("wrist", self.spec.wrist)):
            if key is None:
                continue
            encoded = flat.pop(key)
            if not self.images:  # statistics passes: no pixels, an empty (T, 0, 0, 3) placeholder
                flat[IMG + view] = tf.zeros((tf.shape(encoded)[0], 0, 0, 3), tf.uint8)
                continue
            empty = tf.zeros((0, s, s, 3), tf.uint8)
            flat[IMG + view] = tf.cond(kept, lambda e=encoded: self._decode_view(e), lambda e=empty: e)
        flat["__pos"], flat["__kept"] = pos, kept
        return flat

    def _dataset(self, positions: Iterable[int]):
        idx = self.index
        it = iter(positions)

        def gen():
            for p in it:
                yield p, idx.file_idx[p], idx.offsets[p], idx.lengths[p], idx.footers[p]

        spec = tuple(tf.TensorSpec((), tf.int64) for _ in range(5))
        ds = tf.data.Dataset.from_generator(gen, output_signature=spec)
        files = self._files

        crc = tfrecord.FOOTER

        def read(p, fi, off, n, foot):  # the record's data and its CRC
            rec = tf.data.FixedLengthRecordDataset(tf.gather(files, fi), n + crc, header_bytes=off,
                                                   footer_bytes=foot - crc)
            return rec.take(1).map(lambda r: (p, r))

        ds = ds.interleave(read, cycle_length=self.num_parallel_reads, num_parallel_calls=self.num_parallel_reads,
                           deterministic=True)
        ds = ds.map(self._parse, num_parallel_calls=self.num_workers, deterministic=True)
        opts = tf.data.Options()
        opts.deterministic = True
        opts.threading.private_threadpool_size = self.num_workers
        return ds.prefetch(2).with_options(opts)

    # ------------------------------------------------------------------------------------------ numpy
    def label(self, pos: int, arrays: dict | None = None) -> str:
        return episode_label(self.split, pos, arrays)

    def trajectory(self, pos: int, arrays: dict) -> Trajectory:
        return to_trajectory(self.name, self.spec, self.label(pos, arrays), arrays)

    def read(self, positions: Iterable[int]) -> Iterator[Item]:
        """Items for `positions` (an iterable of split positions, possibly endless), in that order."""
        pending: collections.deque[int] = collections.deque()  # handed to tf.data, not yet delivered
        lock = threading.Lock()
        feed = {"generation": 0, "source": iter(positions)}

        def tracked(generation: int):
            while True:
                with lock:  # a pipeline abandoned after an error must not pull positions any more
                    if feed["generation"] != generation:
                        return
                    p = next(feed["source"], None)
                    if p is None:
                        return
                    pending.append(int(p))
                yield int(p)

        try:
            yield from self._read_tracked(tracked, feed, pending, lock)
        finally:  # closed or failed: an abandoned pipeline must stop pulling positions
            with lock:
                feed["generation"] += 1

    def _read_tracked(self, tracked, feed, pending, lock) -> Iterator[Item]:
        while True:
            ds = self._dataset(tracked(feed["generation"]))
            try:
                for elem in ds.as_numpy_iterator():
                    pos = int(elem.pop("__pos"))
                    expected = pending.popleft()
                    if pos != expected:
                        raise RuntimeError(f"{self.name}: tf.data delivered episode {pos}, expected {expected}")
                    if not elem.pop("__kept"):
                        yield Item(pos, None, self.spec.keep_reason)
                        continue
                    try:
                        traj = self.trajectory(pos, elem)
                    except DataError as e:
                        if not self.skip_bad:
                            raise
                        yield self._skipped(pos, e)
                        continue
                    yield Item(pos, traj)
                return
            except (tf.errors.InvalidArgumentError, tf.errors.DataLossError, tf.errors.OutOfRangeError) as e:
                with lock:
                    feed["generation"] += 1
                    pos = pending.popleft()
                    feed["source"] = itertools.chain(list(pending), feed["source"])
                    pending.clear()
                err = self.diagnose(pos, e)
                if not self.skip_bad:
                    raise err from None
                yield self._skipped(pos, err)

    def _skipped(self, pos: int, error: DataError) -> Item:
        """A bad episode skipped with skip_bad: logged (the first few), and counted where the Item goes."""
        self._num_skipped += 1
        if self._num_skipped <= MAX_LOGGED:
            more = "; further ones are counted, not logged" if self._num_skipped == MAX_LOGGED else ""
            log.warning("skip_bad: skipping %s%s", error, more)
        return Item(pos, None, str(error), bad=True)

    def diagnose(self, pos: int, error: Exception) -> DataError:
        """Re-read episode `pos` eagerly and name what is wrong with it."""
        label = self.label(pos)
        corrupt = self.index.corrupt(pos, self.name, label)
        if corrupt is not None:
            return corrupt
        record = self.index.read_bytes(pos)
        try:
            ex = self.features.deserialize_example(tf.constant(record), decoders=self._decoders)
            steps = list(ex["steps"].as_numpy_iterator())
        except Exception as e:  # noqa: BLE001 - any parse failure is reported with its message
            return DataError(self.name, label, "record", f"cannot parse the serialized episode: {e}")
        if not steps:
            return DataError(self.name, label, "steps", "empty episode (no steps)")
        for key in (self.spec.primary, self.spec.wrist):
            if key is None:
                continue
            sub = key.split("/")[1:]
            for i, step in enumerate(steps):
                value = step
                for p in sub:
                    value = value[p]
                try:
                    tf.io.decode_image(value, channels=3, expand_animations=False)
                except Exception as e:  # noqa: BLE001
                    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                    return DataError(self.name, label, f"{key}[step {i}]", f"cannot decode the image: {msg}")
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        return DataError(self.name, label, None, f"reading failed: {first}")
