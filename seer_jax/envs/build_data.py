"""`seer-jax data build-sim`: language-annotated expert demonstrations and play data as RLDS.

TFDS datasets written under `--out`: `playtable_demos` (mode demos or both: one episode per successful
expert run of one task, from home and that task's start-state distribution, ending at the step the
detector fired), `playtable_chained` (mode chained or both: long expert play of chained subtasks from
random start poses, cut into hindsight-labelled windows, one episode each; `seer_jax.envs.chained`) and
`playtable_play` (`--play-episodes` language-free episodes of random valid task sequences and random
motion, `--play-steps` long). Tasks that need a block in hand (place, stack) first run an unrecorded lift.
Failed demonstrations are not written; their count is reported. The step schema is what
`data_pipelines/standardize/specs/sim.toml` reads (see docs/playtable.md). The command's parser lives in
`seer_jax.data_cli`, so its `--help` imports neither JAX nor MuJoCo.
"""

from __future__ import annotations

import gc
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
from seer_jax.envs.chained import MAX_STEPS, initial_states, label_windows, run_chains
from seer_jax.envs.env import SCENE_OBS_DIM, get_env
from seer_jax.envs.experts import ExpertConfig, get_expert
from seer_jax.envs.render import close_workers, make_renderer, select_backend
from seer_jax.envs.rollout import Recording, clear_caches, observe_symbolic, random_valid_task, run_subtasks
from seer_jax.envs.scene import expand_variants
from seer_jax.envs.tasks import TASKS, instruction, task_id

MODES = ("demos", "chained", "both")


def features(image_size: int):
    """The playtable RLDS FeaturesDict with this suite's scene state (`seer_jax.envs.playtable_schema`)."""
    from seer_jax.envs.playtable_schema import playtable_features

    return playtable_features(image_size, SCENE_OBS_DIM)


def chained_features(image_size: int):
    """`features` with the chained windows' episode metadata: the asked task, the chain and segment they
    come from, their first step in that chain's play, and every task whose detector fired at their end."""
    from data_pipelines.tf_setup import tfds

    F = tfds.features
    base = features(image_size)
    meta = {k: base["episode_metadata"][k] for k in base["episode_metadata"].keys()}
    meta.update(asked=F.Text(), chain=F.Scalar(dtype=np.int64), segment=F.Scalar(dtype=np.int64),
                start_step=F.Scalar(dtype=np.int64), fired=F.Text())
    return F.FeaturesDict({"steps": base["steps"], "episode_metadata": F.FeaturesDict(meta)})


def _jpeg(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=95)
    return buf.getvalue()


def _render_steps(renderer, arrays: dict[int, dict], todo: list[tuple[int, int]], n_render: int) -> dict:
    """JPEG frames (static, gripper) of the recorded steps `todo` [(world, step)], rendered n_render at a time."""
    frames: dict[tuple[int, int], tuple[bytes, bytes]] = {}
    for b in range(0, len(todo), n_render):
        chunk = todo[b:b + n_render]
        pad = chunk + [chunk[-1]] * (n_render - len(chunk))
        qpos = np.stack([arrays[i]["qpos"][t] for i, t in pad])
        mocap = np.stack([arrays[i]["mocap_pos"][t] for i, t in pad])
        static, grip = renderer.render_arrays(qpos, mocap)
        for j, (i, t) in enumerate(chunk):
            frames[(i, t)] = (_jpeg(static[j]), _jpeg(grip[j]))
    return frames


def _render_episodes(renderer, rec: Recording, worlds: list[int], n_render: int) -> dict[int, list]:
    """JPEG frames (static, gripper) per recorded step of each world, rendered in batches of n_render."""
    arrays = {i: rec.arrays(i) for i in worlds}
    frames = _render_steps(renderer, arrays, [(i, t) for i in worlds for t in range(rec.length(i))], n_render)
    return {i: [frames[(i, t)] for t in range(rec.length(i))] for i in worlds}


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


def _release() -> None:
    """Free the environment and renderer of the variant just built. Every variant runs the same compiled
    environment and expert code (`WorldParams`), which stays; each builds its own renderer (an OpenGL worker,
    or MJX-Warp kernels and their compiled function), whose code holds thousands of memory mappings, and the
    kernel caps a process's mappings (vm.max_map_count), so a build over dozens of layouts holds one at a time."""
    clear_caches()
    close_workers()
    gc.collect()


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

    def chained(self, episodes: int, chain_length: int, tasks: list[str], seed: int, first_chain: int,
                first_id: int, tail: int, stats: Counter, bar):
        """Yield the hindsight-labelled windows of `episodes` chains of expert play from random starts.

        Each window (`chained.label_windows`) is one episode whose steps all carry one random paraphrase of
        the task whose detector fired at its end; it starts in the state where the previous window of its
        chain ended (or later, where nothing fired in between). Steps in which no detector fired are not
        written. `is_terminal` marks a window that ends at its firing step (no tail).
        """
        env, n = self.env, self.n
        rng = np.random.default_rng(seed)
        key = jax.random.key(seed)
        eid = first_id
        for b0 in range(0, episodes, n):
            real = np.arange(n) < min(n, episodes - b0)
            codes = np.stack([symbolic.encode(s) for s in initial_states(rng, n, tasks)])
            key, k = jax.random.split(key)
            state = env.reset(jax.random.split(k, n), jnp.asarray(codes), random_start=True)
            rec = Recording(n)
            state, segments, key = run_chains(env, self.expert, state, chain_length, tasks, rng, key,
                                              max_steps=MAX_STEPS, recording=rec, active=real)
            windows = {i: label_windows(segments[i], rec.length(i), tail) for i in np.flatnonzero(real)}
            _count_chains(stats, segments, windows)
            arrays = {i: rec.arrays(i) for i in windows}
            todo = sorted({(i, t) for i, ws in windows.items() for w in ws for t in range(w.start, w.stop)})
            frames = _render_steps(self.renderer, arrays, todo, n) if todo else {}
            for i, ws in windows.items():
                chain = first_chain + b0 + int(i)
                for w in ws:
                    ep_seed = seed * 1_000_003 + eid
                    lang = instruction(w.task, np.random.default_rng(ep_seed))
                    arr = {k: v[w.start:w.stop] for k, v in arrays[i].items()}
                    meta = {"task": w.task, "variant": self.variant, "episode_id": eid, "seed": ep_seed,
                            "asked": w.asked, "chain": chain, "segment": w.segment, "start_step": w.start,
                            "fired": ",".join(w.fired)}
                    yield _episode(arr, [frames[(i, t)] for t in range(w.start, w.stop)], lang,
                                   w.fired_step == w.stop - 1, meta)
                    eid += 1
            bar.update(int(real.sum()))


def _count_chains(stats: Counter, segments, windows) -> None:
    for i, ws in windows.items():
        segs = segments[i]
        stats["chains"] += 1
        stats["segments"] += len(segs)
        stats["segments_succeeded"] += sum(s.success for s in segs)
        stats["segments_nothing_fired"] += sum(not s.fired for s in segs)
        stats["segments_diverged"] += sum(s.diverged for s in segs)
        stats[f"chain_length:{len(segs)}"] += 1
        stats["windows"] += len(ws)
        stats["windows_label_not_asked"] += sum(w.task != w.asked for w in ws)
        stats["steps_labelled"] += sum(w.stop - w.start for w in ws)
        stats["steps_played"] += segs[-1].stop if segs else 0
        for w in ws:
            stats[f"label:{w.task}"] += 1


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
                  progress: bool = True, mode: str = "demos", chain_episodes: int = 100, chain_length: int = 5,
                  label_tail: int = 0) -> dict:
    """Write the data sets of `mode` ("demos", "chained" or "both") and `play_episodes` play episodes;
    returns builder directories and counts (also written to `out_dir/build_sim.json`).

    "demos": `episodes_per_task` home-start demonstrations per task and variant (`playtable_demos`).
    "chained": `chain_episodes` chains of `chain_length` subtasks of `tasks` per variant from random starts,
    written as hindsight-labelled windows (`playtable_chained`, see `_Builder.chained`); a window runs to its
    detector's firing step plus `label_tail` steps.
    """
    from data_pipelines.writer import write_rlds

    variants = expand_variants(variants if isinstance(variants, str) else ",".join(variants))
    tasks = list(tasks or TASKS)
    for t in tasks:
        task_id(t)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}; got {mode!r}")
    if min(episodes_per_task, play_episodes, chain_episodes, label_tail) < 0:
        raise ValueError("episodes_per_task, play_episodes, chain_episodes and label_tail must be >= 0")
    if chain_length < 1:
        raise ValueError(f"chain_length must be >= 1, got {chain_length}")
    demos = episodes_per_task if mode in ("demos", "both") else 0
    chains = chain_episodes if mode in ("chained", "both") else 0
    if mode != "demos" and chains == 0:
        raise ValueError(f"mode {mode!r} builds chained play: chain_episodes must be >= 1")
    if demos == 0 and play_episodes == 0 and chains == 0:
        raise ValueError("nothing to build: episodes_per_task and play_episodes are both 0")
    select_backend(render_backend)  # no renderer here: say so (RendererUnavailable) before --out is touched
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    feats = features(image_size)
    # No more worlds than a variant's largest batch needs: the rest would be stepped and rendered for nothing.
    worlds = min(num_envs, max(len(tasks) * demos, -(-play_episodes // len(variants)), chains))

    def per_variant(episodes, skip=()):
        """The episodes `episodes(j, builder)` of each variant `variants[j]` in turn but those at indices `skip`,
        the builder made when its variant's turn comes and released (`_release`) before the next one is made."""
        for j, v in enumerate(variants):
            if j in skip:
                continue
            b = _Builder(v, image_size, worlds, render_backend, expert)
            yield from episodes(j, b)
            del b
            _release()

    stats: Counter = Counter()
    result: dict = {"variants": variants, "image_size": image_size, "seed": seed, "worlds": worlds, "mode": mode,
                    "tasks": "all" if len(tasks) == len(TASKS) else tasks,
                    "expert": {"speed": expert.speed, "noise": expert.noise},
                    "renderer": select_backend(render_backend)}
    if demos:
        per_task = [t for t in tasks for _ in range(demos)]
        bar = tqdm(total=len(per_task) * len(variants), desc="demos", unit="ep", disable=not progress)

        def demo_eps(j, b):
            order = list(np.random.default_rng(seed + j).permutation(per_task))
            return b.demos(order, seed + 101 * j, j * len(per_task), stats, bar)

        result["demos_dir"] = write_rlds(out, "playtable_demos", feats, per_variant(demo_eps), overwrite=overwrite,
                                         description="MJX playtable expert demonstrations (seer-jax)")
        bar.close()
        result["demos"] = dict(stats)
    if chains:
        counts: Counter = Counter()
        what = {"chain_episodes_per_variant": chains, "chain_length": chain_length, "label_tail": label_tail,
                "start": "random pose and gripper (reset random_start)", "max_steps_per_subtask": MAX_STEPS}
        bar = tqdm(total=chains * len(variants), desc="chained", unit="chain", disable=not progress)

        written = [0]  # episodes so far: the next window's episode id

        def chained_eps(j, b):
            for ep in b.chained(chains, chain_length, tasks, seed + 4099 * (j + 1), j * chains, written[0],
                                label_tail, counts, bar):
                written[0] += 1
                yield ep

        desc = ("MJX playtable chained expert play, one episode per hindsight-labelled window (seer-jax): "
                + json.dumps({**what, "variants": variants, "tasks": result["tasks"]}))
        result["chained_dir"] = write_rlds(out, "playtable_chained", chained_features(image_size),
                                           per_variant(chained_eps),
                                           overwrite=overwrite, description=desc)
        bar.close()
        result["chained"] = {**what, **dict(sorted(counts.items()))}
    if play_episodes:
        bar = tqdm(total=play_episodes, desc="play", unit="ep", disable=not progress)
        share = [play_episodes // len(variants) + (j < play_episodes % len(variants)) for j in range(len(variants))]

        def play_eps(j, b):
            return b.play(share[j], play_steps, seed + 7919 * (j + 1), sum(share[:j]), bar)

        idle = {j for j, k in enumerate(share) if not k}
        result["play_dir"] = write_rlds(out, "playtable_play", feats, per_variant(play_eps, skip=idle),
                                        overwrite=overwrite,
                                        description="MJX playtable play data, no language (seer-jax)")
        bar.close()
        result["play_episodes"] = play_episodes
    (out / "build_sim.json").write_text(json.dumps(result, indent=2))
    return result
