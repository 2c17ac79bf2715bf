"""Frozen-feature training data: a data set's episodes joined with their stored MAE features.

`FeatureSource(source, features_dir, encoder)` wraps a `TfdsSource` opened without pixels
(`images=False`): state, action, language, fingers, filtering, bad-input handling and statistics are the
pixel path's own. `read(positions)` joins each episode with its entry in the data set's `FeatureStore`
(by `EpisodeIndex.key`), so the trajectories carry `vision_features` and, as `primary` / `wrist`, the
stored frames at model size (the foresight targets), unpadded. Store files are read on a small thread pool
`LOOKAHEAD` episodes ahead of the consumer, while tf.data parses the episodes. No pixel is decoded.
"""

from __future__ import annotations

import collections
import itertools
import threading
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

from data_pipelines.errors import DataError
from data_pipelines.feature_store import FeatureStore, FeatureStoreError
from data_pipelines.schema import Trajectory, validate
from data_pipelines.source_tfds import Item

LOOKAHEAD = 2  # store episodes read ahead (each can be hundreds of MB)


class FeatureSource:
    """Episodes of one RLDS data set with their stored features (this host's share)."""

    def __init__(self, source, features_dir: str, encoder: Mapping):
        """`encoder`: the model's values of `loader_spec.ENCODER_FIELDS`, whose shapes the store must feed."""
        if source.images:
            raise ValueError("FeatureSource reads the episodes without pixels: open the TfdsSource with images=False")
        self.source, self.store = source, FeatureStore(features_dir, source.name)
        self.store.check_model(encoder)
        self.name, self.spec, self.builder_dir, self.split = source.name, source.spec, source.builder_dir, source.split
        self.skip_bad, self.positions = source.skip_bad, source.positions
        self._executor = ThreadPoolExecutor(LOOKAHEAD, thread_name_prefix="seer-features")

    def __len__(self) -> int:
        return len(self.source)

    def _load(self, pos: int):
        key = self.source.index.key(pos)
        return key, (self.store.load(key) if key in self.store else None)

    def _join(self, traj: Trajectory, key: str, stored) -> Trajectory:
        if stored is None:
            raise traj.error("vision_features", f"the feature store {self.store.directory} has no features for this "
                             f"episode (key {key}); precompute split {self.split!r}: seer-jax data "
                             f"precompute-features ... --split {self.split.split('[')[0]}")
        feats, frames = stored
        if len(feats) != len(traj):
            raise traj.error("vision_features", f"the feature store {self.store.directory} holds {len(feats)} steps "
                             f"for this episode (key {key}), the data set {len(traj)}: the data changed since the "
                             f"features were computed; precompute them again")
        return validate(replace(traj, primary=frames[:, 0], wrist=frames[:, 1], vision_features=feats))

    def read(self, positions: Iterable[int]) -> Iterator[Item]:
        """Items for `positions`, in that order (see `TfdsSource.read`), with the stored features joined."""
        pending: collections.deque = collections.deque()  # [position, future or None] handed to the reader
        lock = threading.Lock()

        def feed():
            for p in positions:
                with lock:
                    pending.append([int(p), None])
                yield p

        def read_ahead():
            with lock:
                for entry in itertools.islice(pending, LOOKAHEAD):
                    if entry[1] is None:
                        entry[1] = self._executor.submit(self._load, entry[0])

        inner = self.source.read(feed())
        try:
            for item in inner:
                read_ahead()
                with lock:
                    pos, future = pending.popleft()
                if pos != item.pos:
                    raise RuntimeError(f"{self.name}: read episode {item.pos}, expected {pos}")
                read_ahead()
                if item.trajectory is None:
                    yield item
                    continue
                try:
                    key, stored = future.result()
                    traj = self._join(item.trajectory, key, stored)
                except (DataError, FeatureStoreError) as e:
                    if not self.skip_bad:
                        raise
                    yield Item(pos, None, str(e), bad=True)
                    continue
                yield Item(pos, traj)
        finally:
            inner.close()
