"""Trajectories held in memory (already in the frame schema) as a source: tests, demos, small tools.

Images of any size are resized CLIP-style to the model size on read, as the TFDS reader does; every
trajectory is validated first, so bad input stops with the same messages.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import replace

import numpy as np

from data_pipelines import standardize as std
from data_pipelines.errors import DataError
from data_pipelines.schema import Trajectory, validate
from data_pipelines.source_tfds import Item
from seer_contract.images import resize


class MemorySource:
    def __init__(self, trajectories: list[Trajectory], name: str = "memory", spec: str = "sim",
                 image_size: int = 224, skip_bad: bool = False,
                 process_index: int = 0, process_count: int = 1, images: bool = True):
        if len(trajectories) < process_count:
            raise DataError(name, None, None, f"{len(trajectories)} trajectories for {process_count} processes")
        self.name, self.spec = name, std.get_spec(spec)
        self.trajectories, self.image_size, self.skip_bad = trajectories, image_size, skip_bad
        self.positions = np.arange(process_index, len(trajectories), process_count, dtype=np.int64)
        self.images = images
        self.builder_dir = None
        self.split = "memory"

    def __len__(self) -> int:
        return len(self.positions)

    def _prepare(self, traj: Trajectory) -> Trajectory:
        if not self.images:  # statistics passes: no pixels
            return validate(replace(traj, primary=np.zeros((len(traj), 0, 0, 3), np.uint8), wrist=None))
        def view(key):
            images = getattr(traj, key)
            if images is None:
                return None
            images = np.asarray(images)
            if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3 or len(images) == 0:
                raise traj.error(key, f"expected uint8 (T, H, W, 3) images, got {images.dtype} {images.shape}")
            return resize(images, self.image_size)

        return validate(replace(traj, primary=view("primary"), wrist=view("wrist")))

    def read(self, positions: Iterable[int]) -> Iterator[Item]:
        for p in positions:
            try:
                yield Item(int(p), self._prepare(self.trajectories[int(p)]))
            except DataError as e:
                if not self.skip_bad:
                    raise
                yield Item(int(p), None, str(e), bad=True)
