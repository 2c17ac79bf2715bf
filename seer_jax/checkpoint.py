"""Seer checkpoints on Orbax: one step directory per save, with separate items.

Training and conversion write them; the policy, export, evaluation and `seer-jax info` read them.

Layout (`<root>` is a run's `checkpoints/` folder; each step is written to a temporary directory and renamed
into place when complete, so a save killed mid-way leaves the previous steps loadable):

  <root>/<step>/params/       the full Seer parameter tree (trainable + frozen encoders), Orbax arrays
  <root>/<step>/train_state/  optimizer state, step, RNG key data (absent in converted checkpoints)
  <root>/<step>/data_state/   JSON: the data iterator's position (absent when there is none)
  <root>/<step>/config/       JSON: `seer_jax.config.to_dict(cfg)`; a run is reproducible from it alone
  <root>/<step>/norm_stats/   JSON: action/state normalisation statistics (absent when there are none)

Entry points: `save_checkpoint` (one-shot, for converters), `load_checkpoint`, `describe_checkpoint`, and
`CheckpointManager`, the asynchronous manager the training loop uses (keep the last N, and every M-th step).

A resumed run restores with `CheckpointManager.restore_latest`: a committed step that cannot be read (a
truncated or unparseable file) is moved aside to `<root>_unreadable/<step>` and the previous committed step
is restored instead, with a message saying so. Orbax stores array data without checksums, so a flipped
byte inside an array file that still parses restores as it reads.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np
import orbax.checkpoint as ocp

from seer_jax.config import Config, from_dict, to_dict

ARRAY_ITEMS = ("params", "train_state")
JSON_ITEMS = ("data_state", "config", "norm_stats")
ITEMS = ARRAY_ITEMS + JSON_ITEMS


class CheckpointError(RuntimeError):
    """A checkpoint directory is missing, empty, or lacks what was asked of it."""


def _handlers() -> dict:
    return {
        **{name: ocp.StandardCheckpointHandler() for name in ARRAY_ITEMS},
        **{name: ocp.JsonCheckpointHandler() for name in JSON_ITEMS},
    }


def jsonable(value: Any, where: str = "value") -> Any:
    """`value` with numpy arrays and scalars turned into lists and Python numbers; anything else non-JSON raises."""
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: JSON keys must be strings, got {k!r}")
            out[k] = jsonable(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"{where}: {type(value).__name__} cannot be stored as JSON")


def _config_dict(config: Config | Mapping) -> dict:
    if isinstance(config, Config):
        return to_dict(config)
    if isinstance(config, Mapping):
        return to_dict(from_dict(dict(config)))  # validates the keys and fills defaults
    raise TypeError(f"config must be a seer_jax.config.Config or its to_dict() form, got {type(config).__name__}")


def resolve(directory: str | os.PathLike, step: int | None = None) -> tuple[Path, int | None]:
    """(checkpoint root, step) for a root, a run directory holding `checkpoints/`, or a step directory."""
    path = Path(directory).expanduser().absolute()
    if not path.exists():
        raise CheckpointError(f"checkpoint directory {path} does not exist")
    if (path / "params").is_dir() and path.name.isdigit():  # a step directory
        if step is not None and step != int(path.name):
            raise CheckpointError(f"{path} is the directory of step {path.name}, but step {step} was asked for")
        return path.parent, int(path.name)
    if (path / "checkpoints").is_dir() and not any(p.name.isdigit() for p in path.iterdir()):
        return path / "checkpoints", step
    return path, step


@contextlib.contextmanager
def _quiet_read_only():
    """Orbax logs a warning for each option a read-only manager turns off; they say nothing to a user."""
    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _options(keep_last: int | None, keep_every: int, async_save: bool, read_only: bool):
    policies = []
    if keep_last is not None:
        policies.append(ocp.checkpoint_managers.LatestN(keep_last))
    if keep_every:
        policies.append(ocp.checkpoint_managers.EveryNSteps(keep_every))
    policy = ocp.checkpoint_managers.AnyPreservationPolicy(policies) if policies else None
    return ocp.CheckpointManagerOptions(
        enable_async_checkpointing=async_save, preservation_policy=policy, read_only=read_only,
        cleanup_tmp_directories=not read_only, create=not read_only)


def _abstract(metadata_tree, shardings) -> Any:
    """ShapeDtypeStructs for an array item from its saved metadata, placed by `shardings`."""
    if shardings is None:
        shardings = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    if isinstance(shardings, jax.sharding.Sharding):
        return jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=shardings), metadata_tree)
    try:
        return jax.tree.map(lambda m, s: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=s), metadata_tree, shardings)
    except ValueError as e:
        raise CheckpointError(f"the shardings given do not match the saved parameter tree: {e}") from None


def _as_target(tree) -> Any:
    """A restore target from arrays or ShapeDtypeStructs (keeps their shardings)."""
    def one(x):
        if isinstance(x, jax.ShapeDtypeStruct):
            return x
        return jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=getattr(x, "sharding", None))
    return jax.tree.map(one, tree)


class CheckpointManager:
    """The training loop's checkpoints: asynchronous saves, keep the last `keep_last` and every `keep_every`-th.

    `save` returns once the arrays are copied off the device; the files are written in the background and
    the step becomes visible (atomically) when complete. Call `wait()` before reading a step just saved, and
    `close()` at the end of a run.
    """

    def __init__(self, directory: str | os.PathLike, *, keep_last: int | None = 3, keep_every: int = 0,
                 async_save: bool = True, read_only: bool = False):
        self.directory = Path(directory).expanduser().absolute()
        if read_only and not self.directory.exists():
            raise CheckpointError(f"checkpoint directory {self.directory} does not exist")
        with _quiet_read_only() if read_only else contextlib.nullcontext():
            self._manager = ocp.CheckpointManager(
                self.directory, item_handlers=_handlers(),
                options=_options(keep_last, keep_every, async_save, read_only))

    # ---- queries ------------------------------------------------------------------------------------------
    def all_steps(self) -> list[int]:
        return sorted(int(s) for s in self._manager.all_steps())

    def latest_step(self) -> int | None:
        steps = self.all_steps()
        return steps[-1] if steps else None

    def _step(self, step: int | None) -> int:
        steps = self.all_steps()
        if not steps:
            raise CheckpointError(f"no complete checkpoint in {self.directory}")
        if step is None:
            return steps[-1]
        if step not in steps:
            raise CheckpointError(f"step {step} is not in {self.directory}; saved steps: {steps}")
        return step

    def has_item(self, step: int, item: str) -> bool:
        return (self.directory / str(step) / item).is_dir()

    def array_metadata(self, step: int, item: str = "params"):
        """The saved tree of `ArrayMetadata` (shape, dtype) of an array item, reading no array data."""
        if not self.has_item(step, item):
            raise CheckpointError(f"step {step} in {self.directory} has no {item!r}")
        return self._manager.item_metadata(step)[item].tree

    # ---- save and restore ---------------------------------------------------------------------------------
    def save(self, step: int, params, config: Config | Mapping, *, train_state=None,
             data_state: Mapping | None = None, norm_stats: Mapping | None = None, force: bool = True) -> bool:
        """Start saving `step`; returns whether a save was started."""
        items = {"params": ocp.args.StandardSave(params), "config": ocp.args.JsonSave(_config_dict(config))}
        if train_state is not None:
            items["train_state"] = ocp.args.StandardSave(train_state)
        if data_state is not None:
            items["data_state"] = ocp.args.JsonSave(jsonable(data_state, "data_state"))
        if norm_stats is not None:
            items["norm_stats"] = ocp.args.JsonSave(jsonable(norm_stats, "norm_stats"))
        try:
            return bool(self._manager.save(int(step), args=ocp.args.Composite(**items), force=force))
        except ocp.checkpoint_manager.StepAlreadyExistsError:
            raise CheckpointError(f"step {step} already exists in {self.directory}") from None

    def restore(self, step: int | None = None, *, shardings=None, train_state_target=None,
                load_train_state: bool = False, load_params: bool = True) -> dict:
        """Restore a step: dict(step, params, config, norm_stats, train_state, data_state).

        `shardings`: where the params go: one `jax.sharding.Sharding` for every array, a tree of them
        matching the params, or None (the first local device). The train state is read only when asked:
        give `train_state_target` (a tree of arrays or ShapeDtypeStructs with shardings, which also restores
        optax's state types), or `load_train_state=True` for the raw saved tree on the first local device.
        """
        step = self._step(step)
        want = {"config": ocp.args.JsonRestore()}
        for name in ("norm_stats", "data_state"):
            if self.has_item(step, name):
                want[name] = ocp.args.JsonRestore()
        if load_params:
            want["params"] = ocp.args.StandardRestore(_abstract(self.array_metadata(step, "params"), shardings))
        if train_state_target is not None or load_train_state:
            if not self.has_item(step, "train_state"):
                raise CheckpointError(f"step {step} in {self.directory} has no train state (a converted or "
                                      f"params-only checkpoint): it can initialise a run but not resume one")
            target = (_as_target(train_state_target) if train_state_target is not None
                      else _abstract(self.array_metadata(step, "train_state"), None))
            want["train_state"] = ocp.args.StandardRestore(target)
        try:
            got = self._manager.restore(step, args=ocp.args.Composite(**want))
        except (ValueError, KeyError) as e:
            raise CheckpointError(f"restoring step {step} from {self.directory} failed: {e}") from e
        return {
            "step": step,
            "params": got["params"] if load_params else None,
            "config": from_dict(got["config"]),
            "norm_stats": got.get("norm_stats") if "norm_stats" in want else None,
            "train_state": got["train_state"] if "train_state" in want else None,
            "data_state": got.get("data_state") if "data_state" in want else None,
        }

    def restore_latest(self, *, set_aside: bool = False, **kwargs) -> dict:
        """`restore` (same keyword arguments) of the newest committed step that reads, falling back to older
        ones; the result's "skipped" lists one line for each newer step that did not read.

        With `set_aside` (a writable manager: a run about to continue), each unreadable newer step is moved to
        `<root>_unreadable/<step>`, so the run can save that step again. When no step reads, the newest
        step's error is raised, as a `CheckpointError` naming every step tried."""
        steps = self.all_steps()
        if not steps:
            raise CheckpointError(f"no complete checkpoint in {self.directory}")
        failures: list[tuple[int, str]] = []
        for step in reversed(steps):
            try:
                got = self.restore(step, **kwargs)
            except Exception as e:  # noqa: BLE001 - Orbax and TensorStore raise bare Exceptions for bad files
                text = str(e).strip()
                failures.append((step, text.splitlines()[0][:300] if text else type(e).__name__))
                continue
            got["skipped"] = [self._skip(bad, why, step, set_aside) for bad, why in failures]
            return got
        tried = "; ".join(f"step {s}: {why}" for s, why in failures)
        raise CheckpointError(f"no step in {self.directory} can be read ({tried})")

    def _skip(self, step: int, why: str, restored: int, set_aside: bool) -> str:
        line = f"checkpoint step {step} in {self.directory} cannot be read ({why})"
        if set_aside:
            folder = self.directory.parent / f"{self.directory.name}_unreadable"
            aside = folder / str(step)
            n = 1
            while aside.exists():  # a step set aside before keeps its place
                aside, n = folder / f"{step}.{n}", n + 1
            if jax.process_index() == 0:
                folder.mkdir(parents=True, exist_ok=True)
                shutil.move(str(self.directory / str(step)), str(aside))
            if jax.process_count() > 1:
                from jax.experimental import multihost_utils

                multihost_utils.sync_global_devices(f"seer_jax_set_aside_{step}")
            self._manager.reload()
            line += f"; moved it to {aside}"
        return line + f"; restored step {restored}, the newest committed step that reads"

    def wait(self) -> None:
        self._manager.wait_until_finished()

    def close(self) -> None:
        self._manager.wait_until_finished()
        self._manager.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def save_checkpoint(directory, step: int, params, config: Config | Mapping, norm_stats: Mapping | None = None,
                    train_state=None, data_state: Mapping | None = None) -> Path:
    """Write one complete checkpoint step (blocking) and return its directory. Other steps are kept."""
    with CheckpointManager(directory, keep_last=None, async_save=False) as manager:
        manager.save(step, params, config, train_state=train_state, data_state=data_state, norm_stats=norm_stats)
    return Path(directory).expanduser().absolute() / str(int(step))


def load_checkpoint(directory, step: int | None = None, *, shardings=None, train_state_target=None,
                    load_train_state: bool = False) -> dict:
    """Load a step (default: the latest) -> dict(params, config, norm_stats, train_state, data_state, step).

    `directory` may be a checkpoint root, a run directory holding `checkpoints/`, or one step's directory.
    Params restore without a train state; see `CheckpointManager.restore` for `shardings` and the train state.
    """
    root, step = resolve(directory, step)
    with CheckpointManager(root, read_only=True) as manager:
        return manager.restore(step, shardings=shardings, train_state_target=train_state_target,
                               load_train_state=load_train_state)


def describe_checkpoint(directory) -> dict:
    """What a checkpoint holds, reading no array data: steps, config name, parameter counts, items."""
    root, step = resolve(directory)
    with CheckpointManager(root, read_only=True) as manager:
        steps = manager.all_steps()
        step = manager._step(step)
        meta = manager.array_metadata(step, "params")
        config = manager.restore(step, load_params=False)["config"]
        counts = {"trainable": 0, "frozen": 0}
        for name, sub in meta.items():
            n = sum(int(np.prod(m.shape)) for m in jax.tree.leaves(sub))
            counts["frozen" if name in config.train.frozen_encoders else "trainable"] += n
        return {
            "directory": str(root),
            "steps": steps,
            "step": step,
            "config_name": config.name,
            "phase": config.train.phase,
            "params_trainable": counts["trainable"],
            "params_frozen": counts["frozen"],
            "has_norm_stats": manager.has_item(step, "norm_stats"),
            "has_train_state": manager.has_item(step, "train_state"),
            "has_data_state": manager.has_item(step, "data_state"),
        }


__all__ = ["CheckpointError", "CheckpointManager", "save_checkpoint", "load_checkpoint", "describe_checkpoint",
           "resolve", "jsonable", "ITEMS"]
