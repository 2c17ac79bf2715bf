"""Run logging: a progress bar, a JSON-lines metrics file and TensorBoard scalars and images.

Only process 0 writes. Files, under the run directory:
  metrics.jsonl   one JSON object per logged step: {"step", "split", metric: value, ...}
  tb/             TensorBoard event files (tensorboardX): scalars "<split>/<metric>", images "foresight/..."
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jax
import numpy as np

SHORT = {"total": "loss", "arm": "arm", "gripper": "grip", "image": "img", "grad_norm": "|g|"}


class RunLogger:
    def __init__(self, run_dir: str | Path, total_steps: int, start_step: int, batch_size: int, *,
                 progress: bool = True, tensorboard: bool = True):
        self.main = jax.process_index() == 0
        self.batch_size = batch_size
        self.run_dir = Path(run_dir)
        self._last = (start_step, time.perf_counter())
        self._file = self._tb = self._bar = None
        if not self.main:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._file = open(self.run_dir / "metrics.jsonl", "a", buffering=1)
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tb"))
        if progress:
            from tqdm import tqdm

            self._bar = tqdm(total=total_steps, initial=start_step, unit="step", dynamic_ncols=True, smoothing=0.1)

    def restart_clock(self, step: int) -> None:
        """Measure samples/s from here (called once the first, compiling, step has finished)."""
        self._last = (step, time.perf_counter())

    def message(self, text: str) -> None:
        if not self.main:
            return
        if self._bar is not None:
            self._bar.write(text)
        else:
            print(text, flush=True)

    def train(self, step: int, metrics: dict) -> dict:
        """Log train metrics at `step` (steps done); adds samples/s since the previous call. Returns the record."""
        now = time.perf_counter()
        last_step, last_time = self._last
        self._last = (step, now)
        record = {k: float(v) for k, v in jax.device_get(metrics).items()}
        if step > last_step:
            record["samples_per_s"] = (step - last_step) * self.batch_size / max(now - last_time, 1e-9)
        self._write(step, "train", record)
        if self._bar is not None:
            self._bar.update(step - self._bar.n)
            post = {SHORT.get(k, k): f"{v:.4g}" for k, v in record.items() if k in SHORT}
            post["lr"] = f"{record.get('lr', math.nan):.2e}"
            if "samples_per_s" in record:
                post["samples/s"] = f"{record['samples_per_s']:.1f}"
            self._bar.set_postfix(post, refresh=False)
        return record

    def scalars(self, step: int, split: str, metrics: dict) -> dict:
        record = {k: float(v) for k, v in jax.device_get(metrics).items()}
        self._write(step, split, record)
        self.message(f"step {step} {split}: " + ", ".join(f"{k} {v:.4g}" for k, v in record.items()))
        return record

    def image(self, step: int, tag: str, image: np.ndarray) -> None:
        """An (H, W, 3) uint8 panel to TensorBoard."""
        if self._tb is not None:
            self._tb.add_image(tag, image, step, dataformats="HWC")

    def _write(self, step: int, split: str, record: dict) -> None:
        if not self.main:
            return
        self._file.write(json.dumps({"step": step, "split": split, **record}) + "\n")
        if self._tb is not None:
            for k, v in record.items():
                self._tb.add_scalar(f"{split}/{k}", v, step)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        if self._tb is not None:
            self._tb.close()
        if self._file is not None:
            self._file.close()
