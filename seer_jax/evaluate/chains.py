"""Chained long-horizon evaluation on the playtable, following CALVIN's protocol.

`make_chains(num_chains, seed)` draws a fixed, seeded list of (initial condition, 5 tasks) where every
task is valid in the state the previous ones leave (`seer_jax.envs.symbolic`). `evaluate_chains` runs
them `num_envs` at a time: no reset between subtasks, at most `max_steps` control steps per subtask, a
chain stops at its first failed subtask, and the policy is told (`reset(mask)`) whenever a world starts a
new subtask. Metrics: success rate at chain length 1..5, Avg. Len (mean number of subtasks completed,
with a 95 % confidence interval), per-task success, all written as JSON; optionally a plot and a few
GIFs of the static camera.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from seer_jax.envs import symbolic
from seer_jax.envs.env import PlayTableEnv, get_env
from seer_jax.envs.render import make_renderer
from seer_jax.envs.tasks import TASKS, instruction, task_id

CHAIN_LENGTH = 5


def make_chains(num_chains: int, seed: int = 0, length: int = CHAIN_LENGTH,
                tasks: Sequence[str] | None = None) -> list[tuple[dict, list[str]]]:
    """The fixed evaluation chains (drawn from `tasks`, default all): the same arguments give the same list."""
    if num_chains < 1:
        raise ValueError(f"num_chains must be >= 1, got {num_chains}")
    for t in tasks or ():
        task_id(t)  # a clear error for an unknown name
    rng = np.random.default_rng(seed)
    try:
        return [symbolic.sample_chain(rng, length, tasks=tasks) for _ in range(num_chains)]
    except RuntimeError as e:
        raise ValueError(f"the tasks {list(tasks or TASKS)} do not form chains of {length} distinct valid tasks "
                         f"({e}); add tasks") from None


def summarize(completed: np.ndarray, chains: list[list[str]], length: int = CHAIN_LENGTH) -> dict:
    """Metrics from the number of subtasks each chain completed (CALVIN's table)."""
    completed = np.asarray(completed)
    n = len(completed)
    avg = float(completed.mean())
    half = 1.96 * float(completed.std(ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
    per_task: dict[str, dict] = {}
    for done, chain in zip(completed, chains):
        for k, t in enumerate(chain[: min(int(done) + 1, len(chain))]):
            rec = per_task.setdefault(t, {"attempts": 0, "successes": 0})
            rec["attempts"] += 1
            rec["successes"] += int(k < done)
    for rec in per_task.values():
        rec["success_rate"] = rec["successes"] / rec["attempts"]
    return {
        "num_chains": n,
        "avg_len": avg,
        "avg_len_ci95": [avg - half, avg + half],
        "success_at_length": {str(k): float((completed >= k).mean()) for k in range(1, length + 1)},
        "per_task": dict(sorted(per_task.items())),
    }


class _Gifs:
    """Frames of the static camera for the first few chains of the first batch."""

    def __init__(self, env: PlayTableEnv, worlds: int, size: int, backend: str, out_dir: Path):
        self.worlds, self.out_dir = worlds, out_dir
        self.frames: list[list[np.ndarray]] = [[] for _ in range(worlds)]
        self.renderer = make_renderer(env, size, worlds, backend) if worlds else None

    def add(self, state, alive: np.ndarray, full_images: np.ndarray | None):
        if not self.worlds:
            return
        if full_images is not None:
            imgs = full_images[: self.worlds]
        else:
            sub = jax.tree_util.tree_map(lambda x: x[: self.worlds], state)
            imgs = self.renderer.render(sub)[0]
        for i in range(self.worlds):
            if alive[i]:
                self.frames[i].append(imgs[i])

    def write(self, completed: np.ndarray) -> list[str]:
        import imageio.v2 as imageio

        paths = []
        for i, frames in enumerate(self.frames):
            if not frames:
                continue
            p = self.out_dir / f"chain_{i:03d}_len{int(completed[i])}.gif"
            imageio.mimsave(p, frames[::2], duration=0.08, loop=0)
            paths.append(str(p))
        return paths


def evaluate_chains(policy, variant: str = "D", num_chains: int = 1000, num_envs: int = 256, *,
                    max_steps: int = 360, seed: int = 0, image_size: int = 128, render_backend: str = "auto",
                    out_dir: str | os.PathLike | None = None, num_gifs: int = 0, json_path: str | None = None,
                    progress: bool = True, env: PlayTableEnv | None = None,
                    tasks: Sequence[str] | None = None) -> dict:
    """Run `num_chains` fixed chains with `policy` on `variant` (chains drawn from `tasks`, default all 33);
    returns (and optionally writes) metrics."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    env = env or get_env(variant)
    if env.variant.name != variant:
        raise ValueError(f"env is variant {env.variant.name!r}, asked to evaluate {variant!r}")
    chains = make_chains(num_chains, seed, tasks=tasks)
    needs_images = bool(getattr(policy, "needs_images", True))
    needs_priv = bool(getattr(policy, "needs_privileged", False))
    n = min(num_envs, num_chains)
    renderer = make_renderer(env, image_size, n, render_backend) if needs_images else None
    out = Path(out_dir) if out_dir else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    gifs = _Gifs(env, min(num_gifs, n), image_size, render_backend, out) if out and num_gifs else None
    gif_paths: list[str] = []
    completed = np.zeros(num_chains, np.int64)
    chain_steps = np.zeros(num_chains, np.int64)
    diverged = np.zeros(num_chains, bool)  # the chain's simulation diverged (it failed there)
    tids = np.array([[task_id(t) for t in c] for _, c in chains], np.int32)
    bar = tqdm(total=num_chains, desc=f"chains ({variant})", unit="chain", disable=not progress)
    t_start = time.time()
    total_steps = 0
    for b0 in range(0, num_chains, n):
        idx = np.arange(b0, b0 + n) % num_chains  # the last batch repeats chains to keep shapes fixed
        real = np.arange(b0, b0 + n) < num_chains
        codes = np.stack([symbolic.encode(chains[i][0]) for i in idx])
        keys = jax.random.split(jax.random.fold_in(jax.random.key(seed), b0), n)
        state = env.reset(keys, jnp.asarray(codes))
        scene = env.scene_state(state)
        start = scene
        k = np.zeros(n, np.int64)  # current subtask
        t = np.zeros(n, np.int64)  # steps in the current subtask
        alive = np.ones(n, bool)
        used = np.zeros(n, np.int64)  # control steps of each chain
        policy.reset(np.ones(n, bool))
        while alive.any():
            cur = tids[idx, np.minimum(k, CHAIN_LENGTH - 1)]
            robot, _ = env.observe(state)
            obs = {"state": np.asarray(robot), "instruction": [instruction(TASKS[c]) for c in cur]}
            images = None
            if renderer is not None:
                obs["rgb_static"], obs["rgb_gripper"] = renderer.render(state)
                images = obs["rgb_static"]
            if needs_priv:
                obs["privileged"] = {"scene": scene, "task_id": cur}
            if gifs is not None and b0 == 0:
                gifs.add(state, alive, images)
            actions = np.asarray(policy.step(obs), np.float32)
            if actions.shape != (n, 7):
                raise ValueError(f"policy returned actions of shape {actions.shape}, expected ({n}, 7)")
            stepped = env.step(state, jnp.asarray(actions))
            # A world whose simulation diverged keeps its last finite state, so that the policy never sees
            # NaN; a chain running in it fails its subtask there, and is counted.
            finite = np.asarray(env.finite(stepped))
            if not finite.all():
                keep = jnp.asarray(~finite)
                stepped = jax.tree_util.tree_map(
                    lambda new, old: jnp.where(keep.reshape((-1,) + (1,) * (new.ndim - 1)), old, new), stepped, state)
                diverged[idx[alive & ~finite & real]] = True
            state = stepped
            scene = env.scene_state(state)
            t += 1
            used += alive
            total_steps += int(alive.sum())
            ok = np.asarray(env.success_all(start, scene))[np.arange(n), cur] & alive & finite
            fail = alive & ~ok & ((t >= max_steps) | ~finite)
            k = np.where(ok, k + 1, k)
            finished = ok & (k >= CHAIN_LENGTH)
            alive &= ~(fail | finished)
            nxt = ok & alive
            if nxt.any():
                start = jax.tree_util.tree_map(lambda a, b: jnp.where(
                    jnp.asarray(nxt).reshape((-1,) + (1,) * (a.ndim - 1)), b, a), start, scene)
                t = np.where(nxt, 0, t)
                policy.reset(nxt)
        completed[idx[real]] = k[real]
        chain_steps[idx[real]] = used[real]
        if gifs is not None and b0 == 0:
            gif_paths = gifs.write(k)
        bar.update(int(real.sum()))
    bar.close()
    elapsed = time.time() - t_start
    metrics = summarize(completed, [c for _, c in chains])
    metrics.update({
        "variant": variant, "max_steps": max_steps, "seed": seed, "num_envs": n,
        "tasks": "all" if tasks is None else list(tasks),
        "image_size": image_size if needs_images else None,
        "render_backend": renderer.name if renderer is not None else None,
        "policy": type(policy).__name__, "wall_s": elapsed, "env_steps": total_steps,
        "completed": completed.tolist(), "chain_steps": chain_steps.tolist(),
        "diverged": int(diverged.sum()), "diverged_chains": np.flatnonzero(diverged).tolist(),
        "chains": [{"init": s0, "tasks": c} for s0, c in chains],
    })
    if out:
        metrics["gifs"] = gif_paths
        metrics["plot"] = str(plot_metrics(metrics, out / "chains.png"))
    path = json_path or (out / "metrics.json" if out else None)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(metrics, indent=2))
    return metrics


def plot_metrics(metrics: dict, path: str | os.PathLike) -> Path:
    """Success at chain length 1..5 and per-task success, one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1, 3]})
    sal = metrics["success_at_length"]
    a1.bar(list(sal), [100 * v for v in sal.values()], color="tab:blue")
    a1.set_xlabel("chain length")
    a1.set_ylabel("success (%)")
    a1.set_ylim(0, 100)
    lo, hi = metrics["avg_len_ci95"]
    a1.set_title(f"Avg. Len {metrics['avg_len']:.2f} [{lo:.2f}, {hi:.2f}]")
    pt = metrics["per_task"]
    names = list(pt)
    a2.bar(range(len(names)), [100 * pt[t]["success_rate"] for t in names], color="tab:green")
    a2.set_xticks(range(len(names)), names, rotation=75, ha="right", fontsize=7)
    a2.set_ylabel("success (%)")
    a2.set_ylim(0, 100)
    a2.set_title(f"per-task success ({metrics['policy']}, variant {metrics['variant']})")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
