"""The training loop: set up (mesh, state, data), step, log, validate, checkpoint, resume.

Run directory (`out_dir`):
  config.json       the run's config (also saved in every checkpoint)
  init_report.json  what `train.init_from` copied, reset, sliced, and found missing or unexpected
  checkpoints/      Orbax steps (see `seer_jax.train.checkpoint`)
  metrics.jsonl, tb/  (see `seer_jax.train.logger`)

Resume (`resume=True`): the latest complete checkpoint gives params, optimizer state, step, RNG and the data
iterator's position, so the run continues with exactly the updates and batches an uninterrupted run makes.
Its saved config is used; a config given now may differ from it only in operational fields (logging,
evaluation and checkpoint frequency, retention). Without a checkpoint, `resume=True` starts afresh; with
one, `resume=False` refuses to overwrite it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

import jax

from seer_jax import parallel
from seer_jax.config import Config, to_dict, to_json
from seer_jax.train import checkpoint as ckpt
from seer_jax.train.data import GlobalBatches, per_host_batch_size
from seer_jax.train.init import format_report, init_from
from seer_jax.train.logger import RunLogger
from seer_jax.train.optimizer import make_optimizer
from seer_jax.train.panels import foresight_panel
from seer_jax.train.state import abstract_state, fresh_params, init_state, state_from_checkpoint, state_shardings
from seer_jax.train.step import make_eval_step, make_predict, make_train_step
from seer_jax.train.text import InstructionTokenizer

# Fields a resumed run may change: they do not affect what is computed.
OPERATIONAL = {"train": ("log_every", "eval_every", "checkpoint_every", "keep_last", "keep_every")}

# (config, split, per-host batch_size, process_index, process_count, seed[, stats=]) -> iterator with state()/restore()
SourceFactory = Callable[..., object]
EvalHook = Callable[[dict, Config, int], dict]


class TrainError(RuntimeError):
    pass


def resume_config(saved: Config, given: Config) -> Config:
    """The saved config with the operational fields of `given`; any other difference is an error."""
    merged = saved
    for section, fields in OPERATIONAL.items():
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
    """Stop with a TrainError naming the field when the config cannot train (before anything is built)."""
    t, m, d = cfg.train, cfg.model, cfg.data
    problems = []
    if not 0 <= t.warmup_steps <= t.total_steps:
        problems.append(f"train.warmup_steps={t.warmup_steps} must lie in [0, train.total_steps={t.total_steps}]")
    if t.grad_accum < 1 or t.batch_size % (t.grad_accum * jax.process_count()):
        problems.append(f"train.batch_size={t.batch_size} must be divisible by train.grad_accum={t.grad_accum} x "
                        f"{jax.process_count()} processes")
    else:
        micro, shards = t.batch_size // t.grad_accum, None
        try:
            shards = parallel.num_batch_shards(parallel.mesh_from_config(t))
        except ValueError as e:
            problems.append(f"train.mesh_data/mesh_fsdp: {e}")
        if shards and micro % shards:
            problems.append(f"the micro-batch train.batch_size / train.grad_accum = {micro} must be divisible by the "
                            f"{shards} devices of the mesh")
    need = max(m.seq_len, m.supervised_steps + d.future_steps)
    if d.window < need:
        problems.append(f"data.window={d.window} < {need} = max(K={m.seq_len}, K'={m.supervised_steps} + "
                        f"n={d.future_steps}): the foresight targets would leave the window")
    for name in ("log_every", "checkpoint_every"):
        if getattr(t, name) < 1:
            problems.append(f"train.{name} must be >= 1")
    if d.features_dir:
        from data_pipelines.augment import feature_mode_conflict

        conflict = feature_mode_conflict(d)
        if conflict:
            problems.append(conflict)
        if tuple(d.datasets) == ("synthetic",):
            problems.append("data.features_dir reads stored features of RLDS data sets; --data synthetic has none")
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
    params, report = init_from(fresh, loaded["params"], cfg.train, source=f"{root}/{step}")
    report["source_config"] = loaded["config"].name
    logger.message(format_report(report))
    if jax.process_index() == 0:
        (run_dir / "init_report.json").write_text(json.dumps(report, indent=2))
    return params


def open_source(cfg: Config, split: str, batch_size: int, process_index: int, process_count: int, seed: int,
                stats: list | None = None):
    """This process's data source: `batch_size` windows per batch (its share of the global batch).

    `cfg.data.datasets == ("synthetic",)` gives the in-memory stand-in; anything else goes to the data
    pipelines (`data_pipelines.loader.make_iterator`), with the normalisation `stats` of a resumed run.
    """
    if tuple(cfg.data.datasets) == ("synthetic",):
        from seer_jax.train.synthetic import SyntheticSource

        return SyntheticSource(cfg, batch_size, seed=seed + (0 if split == "train" else 1),
                               process_index=process_index, process_count=process_count)
    if not cfg.data.datasets and not cfg.data.mixture:
        raise TrainError("no training data: give --data DIR... (or --data synthetic)")
    try:
        from data_pipelines.loader import make_iterator
    except ImportError as e:
        raise TrainError(f"the data pipelines cannot be imported ({e}); install seer-jax[data]") from e
    return make_iterator(cfg, split=split, batch_size=batch_size * process_count, process_index=process_index,
                         process_count=process_count, seed=seed, stats=stats)


def check_feature_encoder(source, state, cfg: Config) -> None:
    """Stop when a frozen-feature source's stores were computed by another encoder than the state's MAE
    (config or weights), unless data.features_check_encoder is false."""
    if not cfg.data.features_dir or not cfg.data.features_check_encoder:
        return
    from jax.experimental import multihost_utils

    from data_pipelines.feature_store import FeatureStoreError, encoder_fingerprint

    weights = multihost_utils.process_allgather(state.frozen["vision_encoder"], tiled=True)
    fingerprint = encoder_fingerprint(weights)
    for src in source.sources:
        try:
            src.store.check_encoder(cfg.model, fingerprint)
        except FeatureStoreError as e:
            raise TrainError(str(e)) from None


def _data_metadata(source):
    """What the source says must travel with the checkpoint (datasets, normalisers, stats), or None."""
    meta = getattr(source, "metadata", None)
    return meta() if callable(meta) else meta


def _saved_stats(meta: dict | None) -> list | None:
    """The per-dataset stats inside a checkpoint's norm_stats item, to rebuild the same normalisers."""
    if not meta or "datasets" not in meta:
        return None
    return [d.get("stats") for d in meta["datasets"]]


def train(cfg: Config, out_dir: str | Path, *, resume: bool = False, stop_at: int | None = None,
          make_source: SourceFactory = open_source, tokenizer: Callable | None = None,
          eval_hook: EvalHook | None = None, sim_eval_every: int | None = None, eval_batches: int = 4,
          train_split: str = "train", val_split: str = "val", progress: bool = True,
          tensorboard: bool = True) -> dict:
    """Train `cfg` into `out_dir`; returns {"step", "train": last train metrics, "val": last val metrics}."""
    run_dir = Path(out_dir).expanduser().absolute()
    t = cfg.train
    mesh = parallel.mesh_from_config(t)
    manager = ckpt.CheckpointManager(run_dir / "checkpoints", keep_last=t.keep_last, keep_every=t.keep_every)
    latest = manager.latest_step()
    if latest is not None and not resume:
        raise TrainError(f"{run_dir} already holds checkpoints (latest step {latest}): pass --resume to continue "
                         f"it, or choose a new --out directory")
    if latest is not None:
        cfg = resume_config(manager.restore(latest, load_params=False)["config"], cfg)
        t = cfg.train
    check_config(cfg)
    optimizer = make_optimizer(t)
    abstract = abstract_state(cfg, optimizer)
    shardings = state_shardings(abstract, mesh)
    per_host = per_host_batch_size(cfg)
    start = latest or 0
    stop = min(t.total_steps, stop_at if stop_at is not None else t.total_steps)
    logger = RunLogger(run_dir, t.total_steps, start, t.batch_size, progress=progress, tensorboard=tensorboard)
    if jax.process_index() == 0:
        (run_dir / "config.json").write_text(to_json(cfg))
    logger.message(f"mesh {dict(mesh.shape)} over {jax.device_count()} devices, {jax.process_count()} processes; "
                   f"batch {t.batch_size} = {t.grad_accum} x {t.batch_size // t.grad_accum}")

    data_state = saved_stats = None
    if latest is not None:
        targets = _sharded_targets(abstract, shardings)
        got = manager.restore(latest, shardings={**shardings.params, **shardings.frozen},
                              train_state_target={"opt_state": targets.opt_state, "step": targets.step,
                                                  "rng": targets.rng})
        state, data_state = state_from_checkpoint(got["params"], got["train_state"]), got["data_state"]
        saved_stats = _saved_stats(got["norm_stats"])
        logger.message(f"resumed from {manager.directory}/{latest}")
    elif t.init_from:
        fresh = lambda: fresh_params(cfg, shardings)
        state = init_state(cfg, optimizer, shardings, _load_init_params(cfg, mesh, fresh, logger, run_dir))
    else:
        state = init_state(cfg, optimizer, shardings)

    tokenize = InstructionTokenizer(tokenizer, cfg.model.text_context)
    pi, pc = jax.process_index(), jax.process_count()
    stats_kw = {"stats": saved_stats} if saved_stats is not None else {}
    source = make_source(cfg, train_split, per_host, pi, pc, cfg.data.seed, **stats_kw)
    batches = GlobalBatches(source, cfg, mesh, tokenize)
    if data_state is not None:
        batches.restore(data_state)
    norm_stats = _data_metadata(source)
    train_step = make_train_step(cfg, mesh, optimizer, shardings)
    val = val_start = eval_step = predict = None
    if t.eval_every:
        val = GlobalBatches(make_source(cfg, val_split, per_host, pi, pc, cfg.data.seed, **stats_kw), cfg, mesh,
                            tokenize)
        val_start = val.state()
        eval_step, predict = make_eval_step(cfg, mesh, shardings), make_predict(cfg, mesh, shardings)
    sim_every = sim_eval_every or t.eval_every

    def save(step: int):
        params, train_state = state.checkpoint_items()
        manager.save(step, params, cfg, train_state=train_state, data_state=batches.state(), norm_stats=norm_stats)

    result = {"step": start, "train": None, "val": None}
    try:
        check_feature_encoder(source, state, cfg)
        for step in range(start, stop):
            state, metrics = train_step(state, next(batches))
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
        logger.close()
        for it in (batches, val):
            close = getattr(it.source if it is not None else None, "close", None)
            if close is not None:
                close()
    return result


def validate(state, val: GlobalBatches, val_start, eval_step, predict, num_batches: int, cfg: Config,
             logger: RunLogger, step: int) -> dict:
    """Mean loss terms over the first `num_batches` validation batches, and a foresight panel."""
    val.restore(val_start)
    sums, first = {}, None
    for i in range(num_batches):
        batch = next(val)
        first = batch if first is None else first
        for k, v in jax.device_get(eval_step(state, batch)).items():
            sums[k] = sums.get(k, 0.0) + float(v)
    record = logger.scalars(step, "val", {k: v / num_batches for k, v in sums.items()})
    if cfg.train.loss_image:
        panel = {k: v[None] for k, v in jax.device_get(predict(state, first)).items()}
        logger.image(step, "foresight/input_target_predicted",
                     foresight_panel(panel["foresight"], panel["targets"], cfg, panel.get("inputs")))
    return record


