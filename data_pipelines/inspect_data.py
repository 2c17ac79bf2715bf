"""`seer-jax data inspect PATH`: schema, counts, action/state ranges and a contact sheet of windows.

The contact sheet has one block per window: a row of static frames over a row of wrist frames, L columns.
Frames the model reads (the first K) have a green border, foresight-only frames (K .. L-1) an orange one,
and padded frames past the episode end are dimmed with a red border. Frames are un-augmented (centre crop).
"""

from __future__ import annotations

import json

import numpy as np
from PIL import Image, ImageDraw

from data_pipelines.source_tfds import TfdsSource
from data_pipelines.stats import usable_trajectories
from data_pipelines.windows import frame_indices, window_instructions

GREEN, ORANGE, RED = (40, 180, 60), (240, 150, 20), (220, 30, 30)


def summarize(source: TfdsSource, max_episodes: int | None, progress: bool = True) -> tuple[dict, list]:
    """Counts and standardized ranges over the first `max_episodes` episodes (all when None); returns the
    summary and the trajectories read (for the sheet, at most 8 kept)."""
    positions = source.positions if max_episodes is None else source.positions[:max_episodes]
    acc = {"action": [], "state": []}
    lengths, filtered, bad, instructions, kept = [], {}, [], set(), []
    for t in usable_trajectories(source, positions, f"inspect {source.name}", progress, filtered, bad):
        lengths.append(len(t))
        acc["action"].append(t.action)
        acc["state"].append(t.state)
        instructions.update(window_instructions(t.language, 0, len(t)))
        if len(kept) < 8:
            kept.append(t)
    info = source.builder.info
    out = {
        "dataset": source.name, "builder_dir": source.builder_dir, "standardize": source.spec.name,
        "splits": {k: v.num_examples for k, v in info.splits.items()},
        "episodes_read": len(positions), "episodes_kept": len(lengths), "filtered": filtered,
        "skipped_bad": len(bad), "bad_examples": bad[:5],
        "steps": {"total": int(sum(lengths)), "min": int(min(lengths, default=0)),
                  "mean": float(np.mean(lengths)) if lengths else 0.0, "max": int(max(lengths, default=0))},
        "instructions": sorted(instructions)[:20], "distinct_instructions": len(instructions),
    }
    for key, values in acc.items():
        if values:
            v = np.concatenate(values)
            out[key] = {"min": v.min(0).round(4).tolist(), "max": v.max(0).round(4).tolist(),
                        "mean": v.mean(0).round(4).tolist()}
    return out, kept


def contact_sheet(trajectories: list, length: int, history: int, num_windows: int, path: str, seed: int = 0) -> str:
    """Draw `num_windows` windows (L frames, both views) from the trajectories into a PNG at `path`."""
    rng = np.random.default_rng(seed)
    if not trajectories:
        raise ValueError("no trajectories to draw")
    s = trajectories[0].primary.shape[1]
    cell, gap = s + 6, 12
    sheet = Image.new("RGB", (length * cell, num_windows * (2 * cell + gap + 14)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for w in range(num_windows):
        traj = trajectories[w % len(trajectories)]
        start = int(rng.integers(len(traj)))
        idx, real = frame_indices(start, len(traj), length)
        y0 = w * (2 * cell + gap + 14)
        text = window_instructions(traj.language, start, length)
        draw.text((2, y0), f"{traj.episode} start {start}: {text[0] if text else '(no instruction)'}"[:160],
                  fill=(0, 0, 0))
        for v, images in enumerate((traj.primary, traj.wrist)):
            for i in range(length):
                if images is None:
                    frame = np.zeros((s, s, 3), np.uint8)
                else:
                    frame = images[idx[i]]
                if not real[i]:
                    frame = (frame * 0.35).astype(np.uint8)
                x, y = i * cell, y0 + 14 + v * cell
                color = RED if not real[i] else (GREEN if i < history else ORANGE)
                draw.rectangle([x, y, x + cell - 1, y + cell - 1], fill=color)
                sheet.paste(Image.fromarray(frame), (x + 3, y + 3))
    sheet.save(path)
    return path


def run(path: str, data_dir: str | None, split: str, image_size: int, length: int, history: int,
        max_episodes: int | None, num_windows: int, sheet: str | None, as_json: bool) -> dict:
    source = TfdsSource(path, data_dir, split, image_size)
    summary, trajs = summarize(source, max_episodes)
    if sheet and trajs:
        summary["contact_sheet"] = contact_sheet(trajs, length, history, num_windows, sheet)
    if as_json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"dataset {summary['dataset']} ({summary['builder_dir']}), standardize {summary['standardize']}")
        print(f"splits {summary['splits']}")
        print(source.features)
        for k, v in summary.items():
            if k not in ("dataset", "builder_dir", "standardize", "splits"):
                print(f"{k}: {v}")
    return summary
