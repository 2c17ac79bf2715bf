"""The training loop: set up (mesh, state, data), step, log, validate, checkpoint, resume.

Run directory (`out_dir`):
  config.json       the run's config (also saved in every checkpoint)
  init_report.json  what `train.init_from` copied, reset, sliced, and found missing or unexpected
  checkpoints/      Orbax steps (see `seer_jax.checkpoint`)
  metrics.jsonl, tb/  (see `seer_jax.train.logger`)

Resume (`resume=True`): the latest complete checkpoint gives params, optimizer state, step, RNG and the data
iterator's position, so the run continues with exactly the updates and batches an uninterrupted run makes.
A latest step that cannot be read is set aside and the previous committed step restored, with a message
(`CheckpointManager.restore_latest`).
Its saved config is used; a config given now may differ from it only in operational fields (logging,
evaluation and checkpoint frequency, retention) and in train.total_steps, which re-plans the LR schedule
from the resumed step on (`RESCHEDULABLE`). Without a checkpoint, `resume=True` starts afresh; with
one, `resume=False` refuses to overwrite it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

import jax

from seer_contract.batch import micro_batch
from seer_contract.norm_stats import NormStats
from seer_jax import checkpoint as ckpt, parallel
from seer_jax.config import Config, to_dict, to_json
from seer_jax.train.checks import config_problems, data_problem, stop_problem
from seer_jax.train.data import GlobalBatches, fused_step, global_batches, per_host_batch_size
from seer_jax.train.diagnostics import SUMS as DECISION_SUMS, decision_inputs, decision_metrics
from seer_jax.train.init import InitError, check_encoder_weights, format_report, init_from
from seer_jax.train.logger import RunLogger
from seer_jax.train.optimizer import lr_schedule, make_optimizer
from seer_jax.train.panels import foresight_panel
from seer_jax.train.state import abstract_state, fresh_params, init_state, state_from_checkpoint, state_shardings
from seer_jax.train.step import make_eval_step, make_predict, make_train_step
from seer_jax.train.text import InstructionTokenizer

# Fields a resumed run may change: they do not affect what is computed.
OPERATIONAL = {"train": ("log_every", "eval_every", "checkpoint_every", "keep_last", "keep_every")}
# ... and the schedule's length, so a run can be trained longer (or cut short): from the resumed step on, the LR
# follows the warmup-cosine over the new train.total_steps (docs/training.md, "Training longer").
RESCHEDULABLE = {"train": ("total_steps",)}

# (config, split, per-host batch_size, process_index, process_count, seed[, stats=]) -> iterator with state()/restore()
SourceFactory = Callable[..., object]
EvalHook = Callable[[dict, Config, int], dict]


class TrainError(RuntimeError):
    pass


def resume_config(saved: Config, given: Config, step: int | None = None) -> Config:
    """The saved config with the operational and rescheduling fields of `given`; any other difference is an
    error, and so is a train.total_steps below the checkpoint's `step`."""
    if step is not None and given.train.total_steps < step:
        raise TrainError(f"--resume at step {step} with train.total_steps={given.train.total_steps}: the checkpoint "
                         f"is already past it; give train.total_steps >= {step}")
    merged = saved
    for section in OPERATIONAL.keys() | RESCHEDULABLE.keys():
        fields = OPERATIONAL.get(section, ()) + RESCHEDULABLE.get(section, ())
        merged = dataclasses.replace(merged, **{section: dataclasses.replace(
            getattr(merged, section), **{f: getattr(getattr(given, section), f) for f in fields})})
    a, b = to_dict(merged), to_dict(given)
    diffs = [f"{s}.{k}: checkpoint {a[s][k]!r}, given {b[s][k]!r}"
             for s in a if isinstance(a[s], dict) for k in a[s] if a[s][k] != b[s][k]]
    if a["name"] != b["name"]:
        diffs.insert(0, f"name: checkpoint {a['name']!r}, given {b['name']!r}")
    if diffs:
        raise TrainError("--resume with a config that differs from the checkpoint's:\n  " + "\n  ".join(diffs)
                         + "\nresume with the same preset and overrides, or start a new --out directory")
    return merged


def check_config(cfg: Config) -> None:
    """Stop with a TrainError naming the field when the config cannot train (before anything is built): the
    checks of `seer_jax.train.checks`, and the mesh."""
    t = cfg.train
    problems = config_problems(cfg, jax.process_count())
    micro = micro_batch(t.batch_size, t.grad_accum, jax.process_count())
    if micro is not None:
        shards = None
        try:
            shards = parallel.num_batch_shards(parallel.mesh_from_config(t))
        except ValueError as e:
            problems.append(f"train.mesh_data/mesh_fsdp: {e}")
        if shards and micro % shards:
            problems.append(f"the micro-batch train.batch_size / train.grad_accum = {micro} must be divisible by the "
                            f"{shards} devices of the mesh")
        clips = micro // cfg.data.windows_per_clip
        if shards and cfg.data.windows_per_clip > 1 and clips % shards:
            problems.append(f"the micro-batch's {clips} clips (train.batch_size / train.grad_accum / "
                            f"data.windows_per_clip) must be divisible by the {shards} devices of the mesh")
    if problems:
        raise TrainError("the config cannot train:\n  " + "\n  ".join(problems))


def _sharded_targets(abstract, shardings):
    return jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), abstract, shardings)


def _load_init_params(cfg: Config, mesh, fresh_shardings_fn, logger: RunLogger, run_dir: Path) -> dict:
    """Fresh params updated from `train.init_from` (see `seer_jax.train.init`); the report is logged and saved."""
    root, step = ckpt.resolve(cfg.train.init_from)
    with ckpt.CheckpointManager(root, read_only=True) as manager:
        step = manager._step(step)
        meta = manager.array_metadata(step, "params")
        abstract = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype), meta)
        loaded = manager.restore(step, shardings=parallel.shardings_for(abstract, mesh))
    fresh = fresh_shardings_fn()
    try:
        check_encoder_weights(cfg, loaded["config"])
    except InitError as e:
        raise TrainError(str(e)) from None
    params, report = init_from(fresh, loaded["params"], cfg.train, source=f"{root}/{step}")
    report["source_config"] = loaded["config"].name
    logger.message(format_report(report))
    if jax.process_index() == 0:
        (run_dir / "init_report.json").write_text(json.dumps(report, indent=2))
    return params


def open_source(cfg: Config, split: str, batch_size: int, process_index: int, process_count: int, seed: int,
                stats: list | None = None):
    """This process's data source: `batch_size` windows per batch (its share of the global batch).

    `cfg.data.datasets == ("synthetic",)` gives the in-memory stand-in; anything else goes to a resident copy
    (`data.resident`, `seer_jax.train.resident`) or to the data pipelines' loader
    (`data_pipelines.loader.make_iterator`), with the normalisation `stats` of a resumed run.
    """
    if tuple(cfg.data.datasets) == ("synthetic",):
        from seer_jax.train.synthetic import SyntheticSource

        return SyntheticSource(cfg, batch_size, seed=seed + (0 if split == "train" else 1),
                               process_index=process_index, process_count=process_count)
    if data_problem(cfg):
        raise TrainError(data_problem(cfg))
    try:
        from data_pipelines.errors import DataError
        from data_pipelines.loader import make_iterator
        from seer_jax.data_specs import loader_spec
    except ImportError as e:
        raise TrainError(f"the data pipelines cannot be imported ({e}); install seer-jax[data]") from e
    try:
        from seer_jax.train.resident import resident_source  # data.resident: decoded once, gathered in jit

        resident = resident_source(cfg, split, batch_size, process_index, process_count, seed, stats=stats)
        if resident is not None:
            return resident
        if cfg.data.windows_per_clip > 1:
            raise TrainError(f"data.windows_per_clip={cfg.data.windows_per_clip} needs the resident data path, but "
                             f"{split!r} is read by the TFDS loader (data.resident={cfg.data.resident}), which gives "
                             f"separate windows: set data.resident=on or data.windows_per_clip=1")
        return make_iterator(loader_spec(cfg), split=split, batch_size=batch_size * process_count,
                             process_index=process_index, process_count=process_count, seed=seed, stats=stats)
    except (FileNotFoundError, DataError) as e:  # a data set that is not there, or not readable as one
        raise TrainError(str(e)) from None


def check_feature_encoder(source, state, cfg: Config) -> None:
    """Stop when a frozen-feature source's stores were computed by another encoder than the state's MAE
    (config or weights), unless data.features_check_encoder is false."""
    if not cfg.data.features_dir or not cfg.data.features_check_encoder:
        return
    from jax.experimental import multihost_utils

    from data_pipelines.feature_store import FeatureStoreError, encoder_fingerprint
    from seer_jax.data_specs import encoder_config

    weights = multihost_utils.process_allgather(state.full_params()["vision_encoder"], tiled=True)
    fingerprint = encoder_fingerprint(weights)
    for src in source.sources:
        try:
            src.store.check_encoder(encoder_config(cfg.model), fingerprint)
        except FeatureStoreError as e:
            raise TrainError(str(e)) from None


HELD_OUT = ("train[:95%]", "train[95%:]")  # (train, validation) slices where a data set has no "val" split
HELD_OUT_SMALL = ("train[:-1]", "train[-1:]")  # ... where one has fewer than 20 episodes (5 % would be none)


def _dataset_splits(cfg: Config) -> dict[str, dict[str, int]] | None:
    """{data set: {split: episodes}} of `cfg` (None for --data synthetic or a data set not found)."""
    if tuple(cfg.data.datasets) == ("synthetic",):
        return None
    from data_pipelines.source_tfds import resolve_builder_dir
    from data_pipelines.tf_setup import tfds
    from seer_jax.data_specs import dataset_entries

    out = {}
    for entry, _ in dataset_entries(cfg):
        try:
            builder_dir, _ = resolve_builder_dir(entry, cfg.data.data_dir)
        except FileNotFoundError:
            return None  # opening the source names the missing data set
        splits = tfds.builder_from_directory(builder_dir).info.splits
        out[entry] = {name: int(splits[name].num_examples) for name in splits.keys()}
    return out


def resolve_splits(cfg: Config, train_split: str, say: Callable[[str], None] = print) -> tuple[str, str]:
    """(train split, validation split) when none was given: "val" where every data set has one, else a
    held-out slice of "train" (`HELD_OUT`, or `HELD_OUT_SMALL` for small sets), said through `say`."""
    splits = _dataset_splits(cfg) if cfg.train.eval_every else None
    missing = sorted(name for name, names in (splits or {}).items() if "val" not in names)
    if not missing:
        return train_split, "val"
    if train_split != "train":
        raise TrainError(f"no 'val' split in {', '.join(missing)}: give --val-split (a split or slice disjoint from "
                         f"--train-split {train_split!r}), or train.eval_every=0")
    smallest = min(splits[name].get("train", 0) for name in missing)
    if smallest < 2:
        say(f"no 'val' split in {', '.join(missing)} and too few episodes to hold one out: validating on the "
            f"training data")
        return train_split, train_split
    chosen = HELD_OUT if smallest >= 20 else HELD_OUT_SMALL
    say(f"no 'val' split in {', '.join(missing)}: validating on {chosen[1]} (held out), training on {chosen[0]}")
    return chosen


def _data_norm_stats(source) -> NormStats:
    """What the source says must travel with the checkpoint (datasets, normalisers, stats)."""
    meta = getattr(source, "metadata", None)
    return NormStats.from_json(meta() if callable(meta) else meta)


def check_same_specs(saved: NormStats, current: NormStats) -> None:
    """Stop a resume whose data sets are now read with another dataset spec than the checkpoint's: the saved
    stats and normalisers describe the old reading (`data_pipelines.standardize`)."""
    for name, changed in saved.spec_changes(current)[:1]:
        raise TrainError(f"data set {name!r} is now read with another dataset spec than the checkpoint's "
                         f"(changed: {', '.join(changed)}); resume with the spec it was trained with, or start a "
                         f"new --out")


def train(cfg: Config, out_dir: str | Path, *, resume: bool = False, stop_at: int | None = None,
          make_source: SourceFactory = open_source, tokenizer: Callable | None = None,
          eval_hook: EvalHook | None = None, sim_eval_every: int | None = None, eval_batches: int = 4,
          train_split: str = "train", val_split: str | None = None, progress: bool = True,
          tensorboard: bool = True) -> dict:
    """Train `cfg` into `out_dir`; returns {"step", "train": last train metrics, "val": last val metrics}."""
    run_dir = Path(out_dir).expanduser().absolute()
    t = cfg.train
    check_config(cfg)  # before the checkpoint manager starts its threads, which an early exit would interrupt
    problem = stop_problem(t.total_steps, stop_at)
    if problem:
        raise TrainError(problem)
    mesh = parallel.mesh_from_config(t)
    manager = ckpt.CheckpointManager(run_dir / "checkpoints", keep_last=t.keep_last, keep_every=t.keep_every)
    logger = batches = val = None
    try:  # from here on, every exit closes the manager, the logger and the data sources
        latest = manager.latest_step()
        if latest is not None and not resume:
            raise TrainError(f"{run_dir} already holds checkpoints (latest step {latest}): pass --resume to continue "
                             f"it, or choose a new --out directory")
        saved = None
        if latest is not None:
            got = manager.restore_latest(load_params=False)  # the newest step whose config reads
            saved, latest = got["config"], got["step"]
            cfg = resume_config(saved, cfg, latest)
            t = cfg.train
        if latest is None and not t.init_from:
            try:
                check_encoder_weights(cfg)
            except InitError as e:
                raise TrainError(str(e)) from None
        optimizer = make_optimizer(t)
        abstract = abstract_state(cfg, optimizer)
        shardings = state_shardings(abstract, mesh)
        got = None
        if latest is not None:  # the newest committed step that reads; newer unreadable ones are set aside
            targets = _sharded_targets(abstract, shardings)
            got = manager.restore_latest(set_aside=True, shardings={**shardings.params, **shardings.frozen},
                                         train_state_target={"opt_state": targets.opt_state, "step": targets.step,
                                                             "rng": targets.rng})
            latest = got["step"]
        per_host = per_host_batch_size(cfg)
        start = latest or 0
        stop = min(t.total_steps, stop_at if stop_at is not None else t.total_steps)
        logger = RunLogger(run_dir, t.total_steps, start, t.batch_size, progress=progress, tensorboard=tensorboard)
        if jax.process_index() == 0:
            (run_dir / "config.json").write_text(to_json(cfg))
        logger.message(f"mesh {dict(mesh.shape)} over {jax.device_count()} devices, {jax.process_count()} processes; "
                       f"batch {t.batch_size} = {t.grad_accum} x {t.batch_size // t.grad_accum}")

        data_state = saved_stats = None
        if got is not None:
            state, data_state = state_from_checkpoint(got["params"], got["train_state"], cfg), got["data_state"]
            saved_stats = NormStats.from_json(got["norm_stats"]).stats()  # to rebuild the same normalisers
            for line in got["skipped"]:
                logger.message(line)
            logger.message(f"resumed from {manager.directory}/{latest}")
            if saved.train.total_steps != t.total_steps:
                logger.message(f"train.total_steps {saved.train.total_steps} -> {t.total_steps}: from step {latest} "
                               f"the LR follows the warmup-cosine over {t.total_steps} steps (step {latest + 1}'s LR "
                               f"{float(lr_schedule(saved.train)(latest)):.3g} -> {float(lr_schedule(t)(latest)):.3g})")
        elif t.init_from:
            fresh = lambda: fresh_params(cfg, shardings)
            state = init_state(cfg, optimizer, shardings, _load_init_params(cfg, mesh, fresh, logger, run_dir))
        else:
            state = init_state(cfg, optimizer, shardings)

        tokenize = InstructionTokenizer(tokenizer, cfg.model.text_context)
        pi, pc = jax.process_index(), jax.process_count()
        stats_kw = {"stats": saved_stats} if saved_stats is not None else {}
        if val_split is None:
            train_split, val_split = (resolve_splits(cfg, train_split, logger.message) if make_source is open_source
                                      else (train_split, "val"))
        source = make_source(cfg, train_split, per_host, pi, pc, cfg.data.seed, **stats_kw)
        batches = global_batches(source, cfg, mesh, tokenize)
        if data_state is not None:
            batches.restore(data_state)
        norm_stats = _data_norm_stats(source)
        if got is not None:
            check_same_specs(NormStats.from_json(got["norm_stats"]), norm_stats)
        train_step = make_train_step(cfg, mesh, optimizer, shardings)
        train_step, step_inputs = fused_step(batches, train_step, shardings)  # a resident set: one call
        val = val_start = eval_step = predict = None
        if t.eval_every:
            val = GlobalBatches(make_source(cfg, val_split, per_host, pi, pc, cfg.data.seed, **stats_kw), cfg, mesh,
                                tokenize, extra=decision_inputs)
            val_start = val.state()
            eval_step, predict = make_eval_step(cfg, mesh, shardings), make_predict(cfg, mesh, shardings)
        sim_every = sim_eval_every or t.eval_every

        def save(step: int):
            params, train_state = state.checkpoint_items()
            manager.save(step, params, cfg, train_state=train_state, data_state=batches.state(),
                         norm_stats=norm_stats.to_json())

        result = {"step": start, "train": None, "val": None}
        check_feature_encoder(source, state, cfg)
        for step in range(start, stop):
            state, metrics = train_step(state, next(step_inputs))
            done = step + 1
            if step == start:  # the first step compiled: throughput is measured from its end
                jax.block_until_ready(metrics)
                logger.restart_clock(done)
            if done % t.log_every == 0 or done == stop:
                result["train"] = logger.train(done, metrics)
                if not math.isfinite(result["train"]["total"]):
                    raise TrainError(f"the loss is {result['train']['total']} at step {done}; last metrics "
                                     f"{result['train']} (the last checkpoint is kept; not saving this state)")
            if val is not None and done % t.eval_every == 0:
                result["val"] = validate(state, val, val_start, eval_step, predict, eval_batches, cfg, logger, done)
            if eval_hook is not None and sim_every and done % sim_every == 0:
                logger.scalars(done, "sim", eval_hook(state.full_params(), cfg, done))
            if done % t.checkpoint_every == 0 or done == stop:
                save(done)
            result["step"] = done
    finally:
        manager.close()
        if logger is not None:
            logger.close()
        for it in (batches, val):
            close = getattr(it.source if it is not None else None, "close", None)
            if close is not None:
                close()
    return result


def validate(state, val: GlobalBatches, val_start, eval_step, predict, num_batches: int, cfg: Config,
             logger: RunLogger, step: int) -> dict:
    """Mean loss terms over the first `num_batches` validation batches, the decision-step losses with the
    right and a wrong instruction (`seer_jax.train.diagnostics`), and a foresight panel."""
    val.restore(val_start)
    sums, first = {}, None
    for i in range(num_batches):
        batch = next(val)
        first = batch if first is None else first
        for k, v in jax.device_get(eval_step(state, batch)).items():
            sums[k] = sums.get(k, 0.0) + float(v)
    means = {k: v / num_batches for k, v in sums.items() if k not in DECISION_SUMS}
    record = logger.scalars(step, "val", {**means, **decision_metrics(sums)})
    if cfg.train.loss_image:
        panel = {k: v[None] for k, v in jax.device_get(predict(state, first)).items()}
        logger.image(step, "foresight/input_target_predicted",
                     foresight_panel(panel["foresight"], panel["targets"], cfg, panel.get("inputs")))
    return record


