"""Why a config cannot train, found without JAX: `seer-jax train` runs these before importing it, and
`seer_jax.train.loop.check_config` adds what needs the devices (the mesh)."""

from __future__ import annotations

from seer_contract.batch import micro_batch, window_needed
from seer_jax.config import Config

# Where docs/training.md explains training a run past its train.total_steps.
LONGER = "docs/training.md, 'Training longer'"


def config_problems(cfg: Config, process_count: int = 1) -> list[str]:
    """One line per field combination that cannot train (empty: none found)."""
    t, m, d = cfg.train, cfg.model, cfg.data
    problems = []
    if not 0 <= t.warmup_steps <= t.total_steps:
        problems.append(f"train.warmup_steps={t.warmup_steps} must lie in [0, train.total_steps={t.total_steps}]")
    if micro_batch(t.batch_size, t.grad_accum, process_count) is None:
        problems.append(f"train.batch_size={t.batch_size} must be divisible by train.grad_accum={t.grad_accum} x "
                        f"{process_count} processes")
    elif t.batch_size % (t.grad_accum * process_count * d.windows_per_clip):
        problems.append(f"train.batch_size={t.batch_size} must be divisible by train.grad_accum={t.grad_accum} x "
                        f"{process_count} processes x data.windows_per_clip={d.windows_per_clip}: every "
                        f"micro-batch holds whole clips")
    if d.windows_per_clip > 1:
        if d.shift_mode != "per_frame":
            problems.append(f"data.windows_per_clip={d.windows_per_clip} shares frames between windows, so it needs "
                            f"data.shift_mode=per_frame (a shift per window would differ on a shared frame)")
        if d.features_dir or tuple(d.datasets) == ("synthetic",):
            problems.append(f"data.windows_per_clip={d.windows_per_clip} needs the resident data path "
                            f"(data.resident); frozen features and --data synthetic give separate windows")
    need = window_needed(m.seq_len, m.supervised_steps, d.future_steps)
    if d.window < need:
        problems.append(f"data.window={d.window} < {need} = max(K={m.seq_len}, K'={m.supervised_steps} + "
                        f"n={d.future_steps}): the foresight targets would leave the window")
    for name in ("log_every", "checkpoint_every"):
        if getattr(t, name) < 1:
            problems.append(f"train.{name} must be >= 1")
    if d.features_dir and "vision_encoder" in t.train_encoders:
        problems.append("data.features_dir reads features of a frozen vision encoder, but train.train_encoders "
                        "trains it")
    if d.features_dir:
        from data_pipelines.augment import feature_mode_conflict
        from seer_jax.data_specs import augment_spec

        conflict = feature_mode_conflict(augment_spec(d), d.features_dir)
        if conflict:
            problems.append(conflict)
        if tuple(d.datasets) == ("synthetic",):
            problems.append("data.features_dir reads stored features of RLDS data sets; --data synthetic has none")
    return problems


def data_problem(cfg: Config) -> str | None:
    """Why the data pipelines have nothing to read for `cfg`, or None."""
    if not cfg.data.datasets and not cfg.data.mixture:
        return "no training data: give --data DIR... (or --data synthetic)"
    return None


def stop_problem(total_steps: int, stop_at: int | None) -> str | None:
    """Why `stop_at` (--stop-at) cannot be honoured, or None: the LR schedule ends at train.total_steps."""
    if stop_at is None:
        return None
    if stop_at < 0:
        return f"--stop-at {stop_at}: give a step >= 0"
    if stop_at > total_steps:
        return (f"--stop-at {stop_at} is past train.total_steps={total_steps}, where the LR schedule ends; to train "
                f"longer raise train.total_steps={stop_at} (a resumed run may: {LONGER})")
    return None
