"""The batch iterator the train loop consumes: mixture -> windows -> augmented frames -> normalised chunks.

    it = make_iterator(spec, split="train", batch_size=512, process_index=0, process_count=1, seed=42)
    batch = next(it); saved = it.state(); ...; it.restore(saved)   # the same batches follow

Each yielded batch is this host's share of the global batch (B = batch_size / process_count) in the batch
contract (`seer_contract.batch`): frames resized CLIP-style and random-shift augmented (padded frames repeat
the last), state xyz, Euler xyz and gripper +1 open / -1 closed (with gripper_width the two finger
positions replace the gripper value), action chunks j of step t = action[t + j] with the arm normalised per
the spec's normalization and the gripper target 1 = open / 0 = close, action_mask false where action t + j
lies past the episode end, one of the window's distinct non-empty instructions ("" if none) or the spec's
constant language text, and episode_step, the episode step of the window's first frame. `spec` is a
`LoaderSpec` (`data_pipelines.loader_spec`; Seer builds it from its Config: `seer_jax.data_specs`).

Frozen-feature mode (`LoaderSpec.features`, see `data_pipelines.source_features`) reads no pixels and
yields the stored MAE features and the foresight frames in place of `frames`. It refuses pixel augmentation
(`augment.feature_mode_conflict`).

`norm_stats` (`seer_contract.norm_stats.NormStats`; `metadata` is its JSON) holds, per dataset, the
standardize conventions, the normaliser and the stats (and in frozen-feature mode the feature store's dtype
and encoder fingerprint): save it with checkpoints.

A background thread builds batches ahead. The random-shift crops are written by worker processes over
shared memory (`assembly="processes"`, `data_pipelines.assembly`; "auto" where the platform allows) or by
the loader's threads ("threads"); the batches are the same. Call `close()` to stop the thread and the
processes.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import os
import queue
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from seer_contract import batch as keys
from seer_contract.batch import per_host_batch
from seer_contract.norm_stats import DatasetNorm, Normalizer, NormStats

from data_pipelines import augment as aug
from data_pipelines import stats as stats_lib
from data_pipelines.assembly import CropProcesses
from data_pipelines.errors import DataError
from data_pipelines.loader_spec import LoaderSpec
from data_pipelines.mixtures import mixture_probabilities
from data_pipelines.pool import WindowPool
from data_pipelines.windows import action_chunks, frame_indices, window_instructions

STATE_FORMAT = "seer-jax/loader-state/1"
log = logging.getLogger(__name__)


class ImageBuffers:
    """The big uint8 arrays of each batch, reused once the consumer has let go of them.

    A fresh batch array costs a page fault for every page its filling threads first touch, and the threads
    contend on those faults; reusing the arrays avoids them. The pool owns its blocks (`allocate`: np.empty,
    or shared memory) and lends them: each `get` makes a new flat array over a block's memory (the lease) and
    hands out its reshape. Every array derived from what was handed out (a view, a reshape, a memoryview, a
    jax array sharing its memory) holds the lease, so a block is free again exactly when its lease is gone,
    which a weak reference to it tells: a batch the consumer keeps is never overwritten. At most `capacity`
    blocks are kept; `release` is told of every block the pool drops.
    """

    def __init__(self, capacity: int, allocate=np.empty, release=None):
        self.capacity, self._allocate, self._release = capacity, allocate, release
        self._blocks: list[np.ndarray] = []
        self._leases: list[weakref.ref | None] = []  # per block, its last lease (None: never lent)

    def get(self, shape: tuple, dtype) -> np.ndarray:
        dtype = np.dtype(dtype)
        for i, (block, lease) in enumerate(zip(self._blocks, self._leases)):
            if block.shape == shape and block.dtype == dtype and (lease is None or lease() is None):
                return self._lend(i)
        cut = max(0, len(self._blocks) - self.capacity + 1)
        if self._release is not None:
            for dropped in self._blocks[:cut]:
                self._release(dropped)
        self._blocks = [*self._blocks[cut:], self._allocate(shape, dtype)]
        self._leases = [*self._leases[cut:], None]
        return self._lend(len(self._blocks) - 1)

    def _lend(self, i: int) -> np.ndarray:
        block = self._blocks[i]
        # Over a memoryview, not over the block: views of `lease` then name it as their base, not the block.
        lease = np.frombuffer(memoryview(block), block.dtype)
        self._leases[i] = weakref.ref(lease)
        return lease.reshape(block.shape)


class SeerIterator:
    """Batches from one or more sources; `state()`/`restore()` make the order resumable."""

    def __init__(self, sources: list, weights: list[float], spec: LoaderSpec, batch_size: int, seed: int,
                 stats: list[dict | None], num_workers: int | None = None, prefetch: int = 2,
                 augment: bool = True, process_index: int = 0, process_count: int = 1):
        """`batch_size` windows per batch (this process's share); `augment=False` gives centre crops."""
        self.sources, self.batch_size, self.seed = sources, batch_size, seed
        self.process_index, self.process_count = process_index, process_count
        self.window = spec.window
        self.size = spec.image_size
        self.seq_len, self.future_steps = spec.seq_len, spec.future_steps
        self.gripper_width = spec.gripper_width
        self.language = spec.language
        self.augment = dataclasses.replace(spec.augment, enabled=augment)
        self.features = self._feature_layout(sources, spec, augment)
        processes = spec.assembly == "processes" or (spec.assembly == "auto" and hasattr(os, "memfd_create"))
        self.num_workers = num_workers or os.cpu_count() or 1
        # Crop processes serve pixel batches; frozen-feature batches have no crops and stay on threads.
        self._crops = (CropProcesses(self.num_workers, batch_size, self.window.length, spec.image_size,
                                     self.augment.pads) if processes and not self.features else None)
        self.probs = probabilities(sources, weights, stats)
        self.weights = weights
        self.normalizers = normalizers(sources, spec.normalization, stats)
        self.stats = stats
        # Pixel pools keep their trajectories edge-padded for the random shift: in the crop processes' arena,
        # or padded in place for the threads. Frozen-feature pools keep the stored frames as they are.
        store = self._crops or (None if self.features else aug.EdgePadding(self.augment.pads))
        self.pools = [WindowPool(src, self.window, math.ceil(spec.shuffle_buffer * p), seed * 1009 + i, store)
                      for i, (src, p) in enumerate(zip(sources, self.probs))]
        self._executor = ThreadPoolExecutor(self.num_workers, thread_name_prefix="seer-batch")
        self._mix_rng = np.random.default_rng([seed, process_index, 2])
        self._batch_index = 0
        self._prefetch = max(1, prefetch)
        # in use at once: the queue's batches, the one being put, the one being built, the consumer's
        self._buffers = (ImageBuffers(self._prefetch + 4, self._crops.empty, self._crops.leave) if self._crops
                         else ImageBuffers(self._prefetch + 4))
        self._state = self._snapshot()
        self._thread = None
        self._start()

    @staticmethod
    def _feature_layout(sources, spec: LoaderSpec, augment: bool) -> tuple | None:
        """(feature shape, dtype) of frozen-feature mode, or None when reading pixels."""
        if not spec.features:
            return None
        conflict = aug.feature_mode_conflict(spec.augment, spec.features.directory) if augment else None
        if conflict:
            raise ValueError(conflict)
        stores = [getattr(src, "store", None) for src in sources]
        if any(s is None for s in stores):
            raise ValueError(f"data.features_dir is set but the sources {[s.name for s in sources]} are not feature "
                             f"sources (frozen-feature mode reads RLDS data sets through make_iterator)")
        layouts = {(s.feature_shape, s.dtype) for s in stores}
        if len(layouts) != 1:
            raise ValueError(f"the feature stores of one run must share shape and dtype; got {sorted(map(str, layouts))}")
        return layouts.pop()

    # ------------------------------------------------------------------------------------ metadata
    @property
    def norm_stats(self) -> NormStats:
        """Datasets, conventions, normalisers and stats: what a checkpoint keeps (`seer_contract.norm_stats`)."""
        return NormStats("loader", dataset_norms(self.sources, self.weights, self.probs, self.normalizers, self.stats,
                                       self.features is not None), loader=batch_context(self))

    @property
    def metadata(self) -> dict:
        """`norm_stats` as JSON (save this inside checkpoints)."""
        return self.norm_stats.to_json()

    @property
    def assembly(self) -> str:
        """Who writes this iterator's crops: "processes" or "threads" (data.assembly, "auto" resolved)."""
        return "processes" if self._crops is not None else "threads"

    def counts(self) -> list[dict]:
        """Per dataset: episodes read, windows drawn, filtered (by reason) and skipped bad episodes."""
        return [{"dataset": src.name, **copy.deepcopy(p.counts)} for src, p in zip(self.sources, self.pools)]

    # ------------------------------------------------------------------------------------ batches
    def _draw_windows(self):
        choice = self._mix_rng.choice(len(self.pools), size=self.batch_size, p=self.probs)
        return [(int(c), *self.pools[c].draw()) for c in choice]

    def _fill(self, out: dict, b: int, ds: int, traj, start: int, draw: aug.AugmentDraw, lang_u: float,
              frames: bool = True) -> None:
        """Window b of the batch; frames=False leaves its pixels to the crop processes."""
        L, t = self.window.length, len(traj)
        idx, real = frame_indices(start, t, L)
        out[keys.FRAME_MASK][b] = real
        out[keys.EPISODE_STEP][b] = start
        if self.features:
            self._fill_features(out, b, traj, idx)
        elif frames:
            aug.shift_crops(out[keys.FRAMES][b], (traj.primary, traj.wrist), idx, draw.offsets[b])
            self._augment_frames(out[keys.FRAMES][b], b, draw)
        state = traj.state[idx]
        if self.gripper_width:
            if traj.fingers is None:
                raise traj.error("fingers", "model.gripper_width needs two finger positions; this dataset's "
                                            "standardize function gives none")
            state = np.concatenate([state[:, :6], traj.fingers[idx]], axis=-1)
        out[keys.STATE][b] = state
        chunks, mask = action_chunks(traj.action, start, self.window)
        acts = self.normalizers[ds](chunks)
        acts[~mask, :6] = 0.0
        out[keys.ACTIONS][b], out[keys.ACTION_MASK][b] = acts, mask
        if self.language == "instruction":
            options = window_instructions(traj.language, start, L)
            out[keys.INSTRUCTION][b] = options[min(int(lang_u * len(options)), len(options) - 1)] if options else ""
        else:
            out[keys.INSTRUCTION][b] = self.language

    def _augment_frames(self, frames, b: int, draw: aug.AugmentDraw) -> None:
        """The optional resized crop and colour jitter of window b, after its random-shift crops."""
        S = self.size
        if draw.crop_boxes is not None:
            flat = frames.reshape(-1, S, S, 3)
            flat[:] = aug.resized_crop(flat, draw.crop_boxes[b].reshape(-1, 4))
        if draw.jitter is not None:
            flat = frames.reshape(-1, S, S, 3)
            flat[:] = aug.jitter_colors(flat, draw.jitter[b].reshape(-1, 4))

    def _fill_features(self, out: dict, b: int, traj, idx) -> None:
        if traj.vision_features is None:
            raise traj.error("vision_features", "frozen-feature mode needs stored features (a FeatureSource)")
        out[keys.FEATURES][b] = traj.vision_features[idx[:self.seq_len]]
        targets = idx[self.future_steps:self.future_steps + self.window.supervised]
        out[keys.FORESIGHT][b, :, 0] = traj.primary[targets]
        out[keys.FORESIGHT][b, :, 1] = traj.wrist[targets]

    def _build(self) -> dict:
        B, L, S, w = self.batch_size, self.window.length, self.size, self.window
        if self._crops is not None:
            self._crops.begin()
        windows = self._draw_windows()
        rng = np.random.default_rng([self.seed, self.process_index, self._batch_index, 3])
        draw = aug.draw(rng, self.augment, B, L)
        lang_u = rng.random(B)
        if self.features:
            shape, dtype = self.features
            images = {keys.FEATURES: np.empty((B, self.seq_len, *shape), dtype),
                      keys.FORESIGHT: self._buffers.get((B, w.supervised, 2, S, S, 3), np.uint8)}
        else:
            images = {keys.FRAMES: self._buffers.get((B, L, 2, S, S, 3), np.uint8)}
        out = {
            **images,
            keys.FRAME_MASK: np.empty((B, L), bool),
            keys.STATE: np.empty((B, L, 8 if self.gripper_width else 7), np.float32),
            keys.ACTIONS: np.empty((B, w.supervised, w.chunk, 7), np.float32),
            keys.ACTION_MASK: np.empty((B, w.supervised, w.chunk), bool),
            keys.INSTRUCTION: np.empty((B,), object),
            keys.EPISODE_STEP: np.empty((B,), np.int32),
        }
        chunk = max(1, math.ceil(B / self.num_workers))

        def in_threads(fn):  # fn(b) for every window b, in chunks over the loader's threads
            def run(lo):
                for b in range(lo, min(lo + chunk, B)):
                    fn(b)

            for f in [self._executor.submit(run, lo) for lo in range(0, B, chunk)]:
                f.result()

        if self._crops is None:
            in_threads(lambda b: self._fill(out, b, *windows[b], draw, float(lang_u[b])))
        else:
            busy = self._crops.submit(out[keys.FRAMES], [(traj, frame_indices(start, len(traj), L)[0])
                                                      for _, traj, start in windows], draw.offsets)
            try:
                for b, (ds, traj, start) in enumerate(windows):
                    self._fill(out, b, ds, traj, start, draw, float(lang_u[b]), frames=False)
            finally:
                self._crops.wait(busy)
            if draw.crop_boxes is not None or draw.jitter is not None:
                in_threads(lambda b: self._augment_frames(out[keys.FRAMES][b], b, draw))
        out[keys.INSTRUCTION] = out[keys.INSTRUCTION].astype(str)
        self._batch_index += 1
        return out

    # ------------------------------------------------------------------------------------ state
    def _fingerprint(self) -> dict:
        return {"datasets": [f"{s.name}:{s.builder_dir}:{s.split}" for s in self.sources],
                "batch_size": self.batch_size, "seed": self.seed, "window": self.window.length,
                "process_index": self.process_index, "process_count": self.process_count}

    def _snapshot(self) -> dict:
        return json.loads(json.dumps({
            "format": STATE_FORMAT, "fingerprint": self._fingerprint(), "batch_index": self._batch_index,
            "mixture_rng": self._mix_rng.bit_generator.state, "pools": [p.state() for p in self.pools]}))

    def state(self) -> dict:
        """JSON-able position after the last batch returned by `next` (save it with checkpoints)."""
        return copy.deepcopy(self._state)

    def restore(self, state: dict) -> None:
        if state.get("format") != STATE_FORMAT:
            raise ValueError(f"not a loader state (format {state.get('format')!r}, expected {STATE_FORMAT!r})")
        mine = self._fingerprint()
        if state["fingerprint"] != mine:
            raise ValueError(f"loader state was saved for {state['fingerprint']}, this iterator is {mine}")
        self._stop()
        self._batch_index = int(state["batch_index"])
        self._mix_rng.bit_generator.state = state["mixture_rng"]
        for pool, s in zip(self.pools, state["pools"]):
            pool.restore(s)
        self._state = copy.deepcopy(state)
        self._start()

    # ------------------------------------------------------------------------------------ threading
    def _start(self) -> None:
        self._queue: queue.Queue = queue.Queue(self._prefetch)
        self._stopping = threading.Event()

        def produce():
            while not self._stopping.is_set():
                try:
                    item = (self._build(), self._snapshot())
                except BaseException as e:  # noqa: BLE001 - handed to the consumer, which re-raises it
                    item = e
                while not self._stopping.is_set():
                    try:
                        self._queue.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if isinstance(item, BaseException):
                    return

        self._thread = threading.Thread(target=produce, name="seer-loader", daemon=True)
        self._thread.start()

    def _stop(self) -> None:
        if self._thread is None:
            return
        self._stopping.set()
        while self._thread.is_alive():
            try:
                self._queue.get(timeout=0.1)
            except queue.Empty:
                pass
        self._thread = None

    def close(self) -> None:
        """Stop the background thread and release the readers (call before the interpreter exits)."""
        self._stop()
        self._executor.shutdown(wait=True)
        for pool in self.pools:
            pool.close()
        if self._crops is not None:
            self._crops.close()

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        item = self._queue.get()
        if isinstance(item, BaseException):
            raise item
        batch, self._state = item
        return batch

    def __del__(self):
        try:
            self._stopping.set()
        except AttributeError:
            pass


def dataset_norms(sources, weights, probs, normalizers, stats, features: bool) -> tuple[DatasetNorm, ...]:
    """The norm-stats entries of the data sets a batch source reads."""
    return tuple(DatasetNorm(src.name, src.builder_dir, src.split, float(w), float(p), src.spec.metadata(),
                             n.metadata(), s, src.store.summary() if features else None)
                 for src, w, p, n, s in zip(sources, weights, probs, normalizers, stats))


def batch_context(source) -> dict:
    """The norm stats' record of how a batch source (the loader's iterator, a resident set) made its batches."""
    return {"window": dataclasses.asdict(source.window), "image_size": source.size,
            "gripper_width": source.gripper_width, "language": source.language,
            "batch_size_per_process": source.batch_size, "process_count": source.process_count}


# ---------------------------------------------------------------------------------------- entry points
def _process(process_index, process_count) -> tuple[int, int]:
    if process_index is None or process_count is None:
        import jax

        process_index = jax.process_index() if process_index is None else process_index
        process_count = jax.process_count() if process_count is None else process_count
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index {process_index} is not in [0, {process_count})")
    return process_index, process_count


def probabilities(sources, weights: list[float], stats: list[dict | None]) -> np.ndarray:
    """Each data set's sampling probability: its weight times its size (transitions from its stats, else
    episodes), normalised (`mixtures.mixture_probabilities`)."""
    if len(sources) == 1:
        return np.asarray([1.0])
    return np.asarray(mixture_probabilities(weights, [s["num_transitions"] if s else len(src)
                                                      for s, src in zip(stats, sources)]))


def normalizers(sources, mode: str, stats: list[dict | None]) -> list[Normalizer]:
    """Each data set's action normaliser: `mode` with its spec's fixed scale and its action stats."""
    return [Normalizer(mode, src.spec.fixed_scale, s.get("action") if s else None) for src, s in zip(sources, stats)]


def source_stats(sources, spec: LoaderSpec, split: str, given: list[dict | None] | None) -> list[dict | None]:
    """The stats each source is normalised with: `given` (one dict or None per source, e.g. from a checkpoint)
    where it holds one, else those of `split` beside the data (`load_stats`)."""
    if given is not None and len(given) != len(sources):
        raise ValueError(f"{len(given)} stats dicts for {len(sources)} datasets")
    required = spec.needs_stats(len(sources))
    given = given or [None] * len(sources)
    return [g if g is not None else load_stats(s, split, required) for s, g in zip(sources, given)]


def tfds_sources(spec: LoaderSpec, split: str, process_index: int, process_count: int, *, images: bool = True,
                 num_workers: int | None = None) -> list:
    """This process's share of `split` of each of the spec's data sets, read by `TfdsSource`."""
    from data_pipelines.source_tfds import TfdsSource

    if not spec.datasets:
        raise ValueError("no data: the loader spec names no data sets")
    return [TfdsSource(name, spec.data_dir, split, spec.image_size, num_workers=num_workers,
                       num_parallel_reads=spec.num_parallel_reads, skip_bad=spec.skip_bad, process_index=process_index,
                       process_count=process_count, images=images) for name, _ in spec.datasets]


def load_stats(source, split: str, required: bool, progress: bool = True) -> dict | None:
    """The stats of `split` of a TFDS source's dataset, from beside the data (or the cache); computed and
    saved when missing, or when the file was computed with another version of the spec, and `required`."""
    from data_pipelines.source_tfds import TfdsSource

    found = stats_lib.find(source.builder_dir, source.spec.name, split)
    for path in found:
        stats = stats_lib.load(path)
        if stats_lib.same_spec(stats, source.spec):
            return stats
    if not required:
        return None
    if found:
        log.warning("%s was computed with another version of spec %r: computing it again", found[0], source.spec.name)
    raw = TfdsSource(source.builder_dir, split=split, images=False, skip_bad=source.skip_bad, spec=source.spec)
    stats = stats_lib.compute(raw, progress=progress)
    stats_lib.save(stats, stats_lib.default_path(source.builder_dir, source.spec.name, split))
    return stats


def make_iterator(spec: LoaderSpec, split: str = "train", batch_size: int | None = None,
                  process_index: int | None = None, process_count: int | None = None, seed: int | None = None, *,
                  num_workers: int | None = None, prefetch: int = 2, augment: bool = True,
                  stats: list[dict] | None = None, stats_split: str = "train") -> SeerIterator:
    """Batches of the spec's data sets (TFDS).

    batch_size is the global batch per yielded step (default spec.batch_size); each process gets
    batch_size / process_count windows from its own share of the episodes. process_index and process_count
    default to jax.process_index() / jax.process_count(); seed to spec.seed. Normalization and mixture sizes
    use the stats of `stats_split` (the training split, also for a validation iterator); `stats` (one dict
    or None per dataset, e.g. from a checkpoint) replaces the files beside the data where given.
    augment=False gives centre crops (validation).
    """
    pi, pc = _process(process_index, process_count)
    sources = tfds_sources(spec, split, pi, pc, images=spec.features is None, num_workers=num_workers)
    if spec.features is not None:  # frozen-feature mode: no pixels decoded
        from data_pipelines.source_features import FeatureSource

        sources = [FeatureSource(src, spec.features.directory, spec.features.encoder) for src in sources]
    stats = source_stats(sources, spec, stats_split, stats)
    return SeerIterator(sources, [w for _, w in spec.datasets], spec,
                        per_host_batch(spec.batch_size if batch_size is None else batch_size, pc),
                        spec.seed if seed is None else seed, stats, num_workers, prefetch, augment, pi, pc)


def from_directory(path: str, spec: LoaderSpec, data_dir: str | None = None, **kwargs) -> SeerIterator:
    """`make_iterator` on one dataset: a builder directory, a dataset directory or a name under data_dir
    ("...@spec" picks the dataset spec)."""
    one = dataclasses.replace(spec, datasets=((path, 1.0),), data_dir=data_dir or spec.data_dir)
    return make_iterator(one, **kwargs)


def from_trajectories(trajectories, spec: LoaderSpec, dataset_spec: str = "sim", name: str = "memory",
                      batch_size: int | None = None, process_index: int = 0, process_count: int = 1,
                      seed: int | None = None, *, num_workers: int | None = None, prefetch: int = 2,
                      augment: bool = True) -> SeerIterator:
    """The same iterator over in-memory `Trajectory` objects (tests, demos); `dataset_spec` gives the arm
    scaling and gripper metadata."""
    from data_pipelines.source_memory import MemorySource

    src = MemorySource(list(trajectories), name, dataset_spec, spec.image_size, spec.skip_bad, process_index,
                       process_count)
    st = [stats_lib.compute(MemorySource(list(trajectories), name, dataset_spec, images=False), progress=False)] \
        if spec.needs_stats(1) else [None]
    return SeerIterator([src], [1.0], spec, per_host_batch(spec.batch_size if batch_size is None else batch_size,
                                                           process_count),
                        spec.seed if seed is None else seed, st, num_workers, prefetch, augment,
                        process_index, process_count)


__all__ = ["SeerIterator", "make_iterator", "from_directory", "from_trajectories", "LoaderSpec", "DataError"]
