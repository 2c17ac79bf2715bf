"""Chained long-horizon evaluation on the playtable, following CALVIN's protocol.

`make_chains(num_chains, seed)` draws a fixed, seeded list of (initial condition, 5 tasks) where every
task is valid in the state the previous ones leave (`seer_jax.envs.symbolic`). `evaluate_chains` runs
them `num_envs` at a time: no reset between subtasks, at most `max_steps` control steps per subtask, a
chain stops at its first failed subtask, and the policy is told (`reset(mask)`) whenever a world starts a
new subtask. Metrics: success rate at chain length 1..5 and at length k given k - 1, Avg. Len (mean
number of subtasks completed, with a 95 % confidence interval clamped to [0, 5]), per-task success, and
"asked vs done": for every subtask attempt, what the policy did (`AttemptOutcomes`), tabulated asked x
done; all written as JSON; optionally plots (chains.png, asked_vs_done.png) and a few GIFs of the static
camera.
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
NOTHING = "nothing"  # an attempt in which no task's detector fired


class AttemptOutcomes:
    """What each of N worlds did in its current subtask attempt: the asked task once its detector fires,
    else the first other task whose detector fired during the attempt (the lowest task id when several
    fire at once), else NOTHING."""

    def __init__(self, n: int):
        self.first_other = np.full(n, -1, np.int64)

    def observe(self, fired: np.ndarray, asked: np.ndarray, active: np.ndarray) -> np.ndarray:
        """fired (N, len(TASKS)) bool detectors now, asked (N,) task ids, active (N,) worlds attempting a
        subtask -> (N,) whether the asked task is done."""
        fired = np.asarray(fired, bool) & np.asarray(active, bool)[:, None]
        rows = np.arange(len(asked))
        ok = fired[rows, asked]
        other = fired.copy()
        other[rows, asked] = False
        new = other.any(axis=1) & (self.first_other < 0)
        self.first_other = np.where(new, other.argmax(axis=1), self.first_other)
        return ok

    def end(self, worlds: np.ndarray, ok: np.ndarray, asked: np.ndarray) -> list[str]:
        """The outcome names of the attempts that end now in `worlds` (bool mask); their record is cleared."""
        idx = np.flatnonzero(worlds)
        out = [TASKS[asked[i]] if ok[i] else (TASKS[self.first_other[i]] if self.first_other[i] >= 0 else NOTHING)
               for i in idx]
        self.first_other[idx] = -1
        return out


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


def _task_order(name: str) -> tuple:
    return (TASKS.index(name) if name in TASKS else len(TASKS), name)


def asked_vs_done(chains: list[list[str]], done: list[list[str]]) -> dict:
    """What was done when each task was asked, over every subtask attempt (`done[i][k]`: the outcome of
    chain i's k-th attempt, see `AttemptOutcomes`).

    Rows `asked`, columns `done` (the asked tasks in the same order, so the diagonal is success, then other
    tasks that were done, then NOTHING); `counts[r][c]`. `other_task`: attempts in which another task was
    done instead; `nothing`: attempts in which no detector fired.
    """
    pairs = [(chain[k], d) for chain, ds in zip(chains, done) for k, d in enumerate(ds)]
    asked = sorted({a for a, _ in pairs}, key=_task_order)
    extra = sorted({d for _, d in pairs} - set(asked) - {NOTHING}, key=_task_order)
    cols = asked + extra + [NOTHING]
    counts = np.zeros((len(asked), len(cols)), np.int64)
    for a, d in pairs:
        counts[asked.index(a), cols.index(d)] += 1
    return {"asked": asked, "done": cols, "counts": counts.tolist(), "attempts": len(pairs),
            "other_task": sum(d not in (a, NOTHING) for a, d in pairs), "nothing": sum(d == NOTHING for _, d in pairs)}


def summarize(completed: np.ndarray, chains: list[list[str]], length: int = CHAIN_LENGTH,
              done: list[list[str]] | None = None) -> dict:
    """Metrics from the number of subtasks each chain completed (CALVIN's table), and with `done` (each
    chain's attempt outcomes) the asked-vs-done table."""
    completed = np.asarray(completed)
    n = len(completed)
    avg = float(completed.mean())
    half = 1.96 * float(completed.std(ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
    per_task: dict[str, dict] = {}
    for c, chain in zip(completed, chains):
        for k, t in enumerate(chain[: min(int(c) + 1, len(chain))]):
            rec = per_task.setdefault(t, {"attempts": 0, "successes": 0})
            rec["attempts"] += 1
            rec["successes"] += int(k < c)
    for rec in per_task.values():
        rec["success_rate"] = rec["successes"] / rec["attempts"]
    reached = [int((completed >= k).sum()) for k in range(length + 1)]
    out = {
        "num_chains": n,
        "avg_len": avg,
        "avg_len_ci95": ([max(0.0, avg - half), min(float(length), avg + half)] if n > 1  # within [0, length]
                         else [float("nan")] * 2),
        "success_at_length": {str(k): reached[k] / n for k in range(1, length + 1)},
        # P(length >= k | length >= k - 1); None where no chain got that far
        "success_given_previous": {str(k): reached[k] / reached[k - 1] if reached[k - 1] else None
                                   for k in range(1, length + 1)},
        "per_task": dict(sorted(per_task.items())),
    }
    if done is not None:
        for i, (c, chain, ds) in enumerate(zip(completed, chains, done)):
            want = min(int(c) + 1, len(chain))
            if len(ds) != want or list(ds[:c]) != list(chain[:c]):
                raise ValueError(f"chain {i}: outcomes {ds} do not match {int(c)} completed subtasks of {chain}")
        out["asked_vs_done"] = asked_vs_done(chains, done)
    return out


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
    done: list[list[str]] = [[] for _ in range(num_chains)]  # each attempt's outcome (AttemptOutcomes)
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
        outcomes = AttemptOutcomes(n)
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
            ok = outcomes.observe(np.asarray(env.success_all(start, scene)), cur, alive & finite)
            fail = alive & ~ok & ((t >= max_steps) | ~finite)
            ended = ok | fail
            for i, what in zip(np.flatnonzero(ended), outcomes.end(ended, ok, cur)):
                if real[i]:
                    done[idx[i]].append(what)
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
    metrics = summarize(completed, [c for _, c in chains], done=done)
    metrics.update({
        "variant": variant, "max_steps": max_steps, "seed": seed, "num_envs": n,
        "tasks": "all" if tasks is None else list(tasks),
        "image_size": image_size if needs_images else None,
        "render_backend": renderer.name if renderer is not None else None,
        "policy": type(policy).__name__, "wall_s": elapsed, "env_steps": total_steps,
        "completed": completed.tolist(), "chain_steps": chain_steps.tolist(),
        "diverged": int(diverged.sum()), "diverged_chains": np.flatnonzero(diverged).tolist(),
        "chains": [{"init": s0, "tasks": c, "done": d} for (s0, c), d in zip(chains, done)],
    })
    if out:
        metrics["gifs"] = gif_paths
        metrics["plot"] = str(plot_metrics(metrics, out / "chains.png"))
        metrics["asked_vs_done_plot"] = str(plot_asked_vs_done(metrics, out / "asked_vs_done.png"))
    path = json_path or (out / "metrics.json" if out else None)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(metrics, indent=2))
    return metrics


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_metrics(metrics: dict, path: str | os.PathLike) -> Path:
    """Success at chain length 1..5 (and at k given k - 1) and per-task success, one PNG."""
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1, 3]})
    sal, cond = metrics["success_at_length"], metrics["success_given_previous"]
    x = np.arange(len(sal))
    a1.bar(x - 0.2, [100 * v for v in sal.values()], 0.4, color="tab:blue", label="length >= k")
    a1.bar(x + 0.2, [100 * (v or 0.0) for v in cond.values()], 0.4, color="tab:orange", label="given k - 1")
    a1.set_xticks(x, list(sal))
    a1.set_xlabel("chain length k")
    a1.set_ylabel("success (%)")
    a1.set_ylim(0, 105)
    a1.legend(fontsize=8)
    lo, hi = metrics["avg_len_ci95"]
    a1.set_title(f"Avg. Len {metrics['avg_len']:.2f} [{lo:.2f}, {hi:.2f}]")
    pt = metrics["per_task"]
    names = list(pt)
    a2.bar(range(len(names)), [100 * pt[t]["success_rate"] for t in names], color="tab:green")
    for i, t in enumerate(names):  # successes / attempts on every bar, so that 0 % still shows what ran
        a2.text(i, 100 * pt[t]["success_rate"] + 1, f"{pt[t]['successes']}/{pt[t]['attempts']}", ha="center",
                fontsize=6)
    a2.set_xticks(range(len(names)), names, rotation=75, ha="right", fontsize=7)
    a2.set_ylabel("success (%)")
    a2.set_ylim(0, 105)
    a2.set_title(f"per-task success ({metrics['policy']}, variant {metrics['variant']})")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_asked_vs_done(metrics: dict, path: str | os.PathLike) -> Path:
    """The asked-vs-done table as a heat map: each row's share of attempts, with the counts written in."""
    plt = _pyplot()
    t = metrics["asked_vs_done"]
    counts = np.asarray(t["counts"], float).reshape(len(t["asked"]), len(t["done"]))
    share = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(2 + 0.42 * len(t["done"]), 1.6 + 0.32 * len(t["asked"])))
    ax.imshow(share, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    for (r, c), v in np.ndenumerate(counts):
        if v:
            ax.text(c, r, f"{int(v)}", ha="center", va="center", fontsize=6,
                    color="white" if share[r, c] > 0.6 else "black")
    ax.set_xticks(range(len(t["done"])), t["done"], rotation=75, ha="right", fontsize=7)
    ax.set_yticks(range(len(t["asked"])), t["asked"], fontsize=7)
    ax.set_xlabel("done (first detector that fired)")
    ax.set_ylabel("asked")
    ax.set_title(f"asked vs done ({metrics['policy']}, variant {metrics['variant']}): {t['attempts']} attempts, "
                 f"{t['other_task']} another task, {t['nothing']} nothing", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_metrics(metrics: dict) -> str:
    """A plain-text report of one evaluation: Avg. Len, success at k and at k given k - 1, per-task
    success, and for each asked task what the failed attempts did instead."""
    lo, hi = metrics["avg_len_ci95"]
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}%"
    lines = [f"variant {metrics['variant']}: Avg. Len {metrics['avg_len']:.3f} [{lo:.3f}, {hi:.3f}] over "
             f"{metrics['num_chains']} chains ({metrics['policy']})",
             "  success at length k:      " + "  ".join(f"{k}: {pct(v)}" for k, v in metrics["success_at_length"].items()),
             "  success at k given k - 1: " + "  ".join(f"{k}: {pct(v)}"
                                                       for k, v in metrics["success_given_previous"].items()),
             "  per task (successes/attempts):"]
    lines += [f"    {t:<26} {r['successes']:>5}/{r['attempts']:<5} {pct(r['success_rate'])}"
              for t, r in metrics["per_task"].items()]
    table = metrics.get("asked_vs_done")
    if table:
        lines.append(f"  asked vs done: {table['attempts']} attempts; failed ones: {table['other_task']} did "
                     f"another task, {table['nothing']} nothing")
        for a, row in zip(table["asked"], table["counts"]):
            wrong = sorted(((c, d) for d, c in zip(table["done"], row) if c and d != a), reverse=True)
            if wrong:
                lines.append(f"    asked {a}: " + ", ".join(f"{d} {c}" for c, d in wrong))
    return "\n".join(lines)
