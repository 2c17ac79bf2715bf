"""`seer-jax data build-sim`: language-annotated expert demonstrations and play data as RLDS.

Two TFDS datasets are written under `--out`: `playtable_demos` (one episode per successful expert run of
one task, from that task's start-state distribution, ending at the step the detector fired) and
`playtable_play` (`--play-episodes` language-free episodes of random valid task sequences and random
motion, `--play-steps` long). Tasks that need a block in hand (place, stack) first run an unrecorded lift.
Failed demonstrations are not written; their count is reported. The step schema is what
`data_pipelines.standardize.sim` reads (see docs/playtable.md). The command's parser lives in
`data_pipelines.cli`, so its `--help` imports neither JAX nor MuJoCo.
"""

from __future__ import annotations

import io
import json
import os
from collections import Counter
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from seer_jax.envs import symbolic
from seer_jax.envs.env import SCENE_OBS_DIM, get_env
from seer_jax.envs.experts import ExpertConfig, get_expert
from seer_jax.envs.render import make_renderer
from seer_jax.envs.rollout import Recording, observe_symbolic, random_valid_task, run_subtasks
from seer_jax.envs.scene import VARIANTS
from seer_jax.envs.tasks import TASKS, instruction, task_id

MAX_STEPS = 360


def features(image_size: int):
    """The playtable RLDS FeaturesDict (one definition, shared with the data pipelines' synthetic sets)."""
    from data_pipelines.synthetic import playtable_features

    return playtable_features(image_size, SCENE_OBS_DIM)


def _jpeg(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=95)
    return buf.getvalue()


def _render_episodes(renderer, rec: Recording, worlds: list[int], n_render: int) -> dict[int, list]:
    """JPEG frames (static, gripper) per recorded step of each world, rendered in batches of n_render."""
    lengths = {i: rec.length(i) for i in worlds}
    frames: dict[int, list] = {i: [] for i in worlds}
    arrays = {i: rec.arrays(i) for i in worlds}
    todo = [(i, t) for i in worlds for t in range(lengths[i])]
    for b in range(0, len(todo), n_render):
        chunk = todo[b:b + n_render]
        pad = chunk + [chunk[-1]] * (n_render - len(chunk))
        qpos = np.stack([arrays[i]["qpos"][t] for i, t in pad])
        mocap = np.stack([arrays[i]["mocap_pos"][t] for i, t in pad])
        static, grip = renderer.render_arrays(qpos, mocap)
        for j, (i, t) in enumerate(chunk):
            frames[i].append((_jpeg(static[j]), _jpeg(grip[j])))
    return frames


def _episode(arr: dict, frames: list, language: str, terminal: bool, meta: dict) -> dict:
    n = len(arr["action"])
    steps = [{
        "observation": {"rgb_static": frames[t][0], "rgb_gripper": frames[t][1],
                        "robot_obs": arr["robot_obs"][t].astype(np.float32),
                        "scene_obs": arr["scene_obs"][t].astype(np.float32)},
        "action": arr["action"][t].astype(np.float32), "language_instruction": language,
        "is_first": t == 0, "is_last": t == n - 1, "is_terminal": terminal and t == n - 1,
    } for t in range(n)]
    return {"steps": steps, "episode_metadata": meta}


class _Builder:
    def __init__(self, variant: str, image_size: int, num_envs: int, render_backend: str, expert: ExpertConfig):
        self.variant = variant
        self.env = get_env(variant)
        self.expert = get_expert(self.env, expert)
        self.n = num_envs
        self.renderer = make_renderer(self.env, image_size, num_envs, render_backend)

    def demos(self, tasks: list[str], seed: int, first_id: int, stats: Counter, bar):
        """Yield successful demonstrations of `tasks` (one per entry), num_envs at a time."""
        env, n = self.env, self.n
        rng = np.random.default_rng(seed)
        key = jax.random.key(seed)
        eid = first_id
        for b0 in range(0, len(tasks), n):
            batch = tasks[b0:b0 + n]
            real = np.arange(n) < len(batch)
            batch = batch + [batch[-1]] * (n - len(batch))
            starts = [symbolic.setup_for(t, rng) for t in batch]
            codes = np.stack([symbolic.encode(s0) for s0, _ in starts])
            key, k = jax.random.split(key)
            state = env.reset(jax.random.split(k, n), jnp.asarray(codes))
            setup = np.array([task_id(pre[0]) if pre else 0 for _, pre in starts], np.int32)
            need = np.array([bool(pre) for _, pre in starts]) & real
            ready = real.copy()
            if need.any():
                state, ok, _, key = run_subtasks(env, self.expert, state, setup, need, MAX_STEPS, key)
                ready &= ~need | ok
                stats["setup_failed"] += int((need & ~ok).sum())
            rec = Recording(n)
            ids = np.array([task_id(t) for t in batch], np.int32)
            state, ok, _, key = run_subtasks(env, self.expert, state, ids, ready, MAX_STEPS, key, rec)
            good = [i for i in range(n) if ready[i] and ok[i]]
            stats["attempted"] += int(ready.sum())
            stats["succeeded"] += len(good)
            for t in set(batch[i] for i in range(n) if ready[i] and not ok[i]):
                stats[f"failed:{t}"] += sum(1 for i in range(n) if ready[i] and not ok[i] and batch[i] == t)
            frames = _render_episodes(self.renderer, rec, good, n)
            for i in good:
                ep_seed = seed * 1_000_003 + eid
                lang = instruction(batch[i], np.random.default_rng(ep_seed))
                meta = {"task": batch[i], "variant": self.variant, "episode_id": eid, "seed": ep_seed}
                yield _episode(rec.arrays(i), frames[i], lang, True, meta)
                eid += 1
            bar.update(int(real.sum()))

    def play(self, episodes: int, steps: int, seed: int, first_id: int, bar):
        """Yield `episodes` play episodes of exactly `steps` steps: random valid tasks and random motion."""
        env, n = self.env, self.n
        rng = np.random.default_rng(seed)
        key = jax.random.key(seed)
        eid = first_id
        for b0 in range(0, episodes, n):
            real = np.arange(n) < min(n, episodes - b0)
            codes = np.stack([symbolic.encode(symbolic.random_initial(rng)) for _ in range(n)])
            key, k = jax.random.split(key)
            state = env.reset(jax.random.split(k, n), jnp.asarray(codes))
            rec = Recording(n)
            while min(rec.length(i) for i in range(n)) < steps:
                sym = observe_symbolic(env, env.scene_state(state))
                ids = np.array([random_valid_task(rng, s) if rng.random() > 0.2 else len(TASKS) for s in sym],
                               np.int32)
                left = np.array([steps - rec.length(i) for i in range(n)])
                state, _, _, key = run_subtasks(env, self.expert, state, ids, left > 0,
                                                int(min(left.max(), 200)), key, _Capped(rec, steps))
            worlds = [i for i in range(n) if real[i]]
            frames = _render_episodes(self.renderer, rec, worlds, n)
            for i in worlds:
                meta = {"task": "", "variant": self.variant, "episode_id": eid, "seed": seed * 1_000_003 + eid}
                yield _episode(rec.arrays(i), frames[i], "", False, meta)
                eid += 1
            bar.update(int(real.sum()))


class _Capped:
    """A view of a Recording that stops adding to a world once it holds `limit` steps."""

    def __init__(self, base: Recording, limit: int):
        self.base, self.limit = base, limit

    def add(self, env, state, actions, active):
        room = np.array([self.base.length(i) < self.limit for i in range(self.base.n)])
        self.base.add(env, state, actions, np.asarray(active) & room)


def build_dataset(out_dir: str | os.PathLike, variants=("A", "B", "C"), episodes_per_task: int = 10,
                  play_episodes: int = 0, image_size: int = 128, seed: int = 0, *, num_envs: int = 32,
                  play_steps: int = 240, tasks: list[str] | None = None, render_backend: str = "auto",
                  expert: ExpertConfig = ExpertConfig(noise=0.05), overwrite: bool = False,
                  progress: bool = True) -> dict:
    """Write the demonstration (and play) datasets; returns builder directories and counts."""
    from data_pipelines.writer import write_rlds

    variants = list(variants)
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown variant {v!r}; expected some of {sorted(VARIANTS)}")
    tasks = list(tasks or TASKS)
    for t in tasks:
        task_id(t)
    if episodes_per_task < 0 or play_episodes < 0:
        raise ValueError("episodes_per_task and play_episodes must be >= 0")
    if episodes_per_task == 0 and play_episodes == 0:
        raise ValueError("nothing to build: episodes_per_task and play_episodes are both 0")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    feats = features(image_size)
    # No more worlds than a variant's largest batch needs: the rest would be stepped and rendered for nothing.
    worlds = min(num_envs, max(len(tasks) * episodes_per_task, -(-play_episodes // len(variants))))
    builders = {v: _Builder(v, image_size, worlds, render_backend, expert) for v in variants}
    stats: Counter = Counter()
    result: dict = {"variants": variants, "image_size": image_size, "seed": seed, "worlds": worlds}
    if episodes_per_task:
        per_variant = [t for t in tasks for _ in range(episodes_per_task)]
        bar = tqdm(total=len(per_variant) * len(variants), desc="demos", unit="ep", disable=not progress)

        def demo_eps():
            for j, v in enumerate(variants):
                order = list(np.random.default_rng(seed + j).permutation(per_variant))
                yield from builders[v].demos(order, seed + 101 * j, j * len(per_variant), stats, bar)

        result["demos_dir"] = write_rlds(out, "playtable_demos", feats, demo_eps(), overwrite=overwrite,
                                         description="MJX playtable expert demonstrations (seer-jax)")
        bar.close()
        result["demos"] = dict(stats)
    if play_episodes:
        bar = tqdm(total=play_episodes, desc="play", unit="ep", disable=not progress)
        share = [play_episodes // len(variants) + (j < play_episodes % len(variants)) for j in range(len(variants))]

        def play_eps():
            first = 0
            for j, v in enumerate(variants):
                if share[j]:
                    yield from builders[v].play(share[j], play_steps, seed + 7919 * (j + 1), first, bar)
                first += share[j]

        result["play_dir"] = write_rlds(out, "playtable_play", feats, play_eps(), overwrite=overwrite,
                                        description="MJX playtable play data, no language (seer-jax)")
        bar.close()
        result["play_episodes"] = play_episodes
    (out / "build_sim.json").write_text(json.dumps(result, indent=2))
    return result
