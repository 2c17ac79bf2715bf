"""Run logging: a progress bar, a JSON-lines metrics file and TensorBoard scalars and images.

Only process 0 writes. Files, under the run directory:
  metrics.jsonl   one JSON object per logged step: {"step", "split", metric: value, ...}; cut back to the
                  start step when a run (re)starts, so a resumed run's file reads as an uninterrupted one's
  tb/             TensorBoard event files (tensorboardX): scalars "<split>/<metric>", images "foresight/..."
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import jax
import numpy as np

SHORT = {"total": "loss", "arm": "arm", "gripper": "grip", "image": "img", "grad_norm": "|g|"}


def truncate_metrics(path: Path, step: int) -> None:
    """Drop the records of `path` after `step`: a resumed run logs again the steps after its checkpoint (and a
    fresh one, at step 0, starts the file anew). A torn last line goes too."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if record.get("step", 0) <= step:
            kept.append(line + "\n")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(kept))
    os.replace(tmp, path)


class RunLogger:
    def __init__(self, run_dir: str | Path, total_steps: int, start_step: int, batch_size: int, *,
                 progress: bool = True, tensorboard: bool = True):
        self.main = jax.process_index() == 0
        self.batch_size = batch_size
        self.run_dir = Path(run_dir)
        self._last = (start_step, time.perf_counter())
        self._file = self._tb = self._bar = self._new_bar = None
        if not self.main:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        truncate_metrics(self.run_dir / "metrics.jsonl", start_step)
        self._file = open(self.run_dir / "metrics.jsonl", "a", buffering=1)
        if tensorboard:
            from tensorboardX import SummaryWriter

            # TensorBoard hides the events of an earlier attempt from the first step this one writes
            self._tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=start_step + 1 if start_step else None)
        if progress:  # drawn from the first logged step on: the setup before it may draw bars of its own
            from tqdm import tqdm

            self._new_bar = lambda: tqdm(total=total_steps, initial=start_step, unit="step", dynamic_ncols=True,
                                         smoothing=0.1)

    def restart_clock(self, step: int) -> None:
        """Measure samples/s from here (called once the first, compiling, step has finished), and say how long
        the setup and that step took: the samples/s logged leave them out."""
        now = time.perf_counter()
        self.message(f"step {step}: setup and the first step (compilation) took {now - self._last[1]:.1f} s; "
                     f"samples/s are measured from here")
        self._last = (step, now)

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
        if self._bar is None and self._new_bar is not None:
            self._bar = self._new_bar()
        if self._bar is not None:
            post = {SHORT.get(k, k): f"{v:.4g}" for k, v in record.items() if k in SHORT}
            post["lr"] = f"{record.get('lr', math.nan):.2e}"
            if "samples_per_s" in record:
                post["samples/s"] = f"{record['samples_per_s']:.1f}"
            self._bar.set_postfix(post, refresh=False)  # before the update, which draws this step's values
            self._bar.update(step - self._bar.n)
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
