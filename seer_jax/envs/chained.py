"""Chained expert play with hindsight language labels: CALVIN-style data for the playtable.

`run_chains` drives N worlds through chains of subtasks back to back, as long play: each world's next
subtask is drawn from the tasks of a chosen set that are valid in the symbolic state read from its own
simulation when the previous subtask ends (its detector fired, or `max_steps` passed), and starts right
there: no reset, and no waiting for the other worlds. Every step, every detector (`success_all`) is
evaluated against the scene at the segment's start, and `Segment.fired` keeps the first step at which
each one fired.

`label_windows` is the hindsight labelling (CALVIN annotates its play the same way): a segment's
windows are cut at the steps where detectors first fired, each labelled with the task that fired there
(the asked task where it is among them), whatever the expert was asked to do; a segment or a tail of a
segment where nothing fired gets no window, so it carries no instruction.

`python -m seer_jax.envs.chained --json PATH` measures the experts' success from home, random and chained
starts (`measure_starts`).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.envs import symbolic
from seer_jax.envs.env import EnvState, PlayTableEnv
from seer_jax.envs.experts import ScriptedExpert
from seer_jax.envs.rollout import Recording, observe_symbolic, run_subtasks
from seer_jax.envs.tasks import TASK_ID, TASKS, task_id

MAX_STEPS = 360  # control steps per subtask, as in the evaluation
ARTICULATED = TASKS[:8]  # drawer, slider, light bulb and LED tasks


@dataclass
class Segment:
    """One subtask of a world's chain; steps index the world's recording."""

    index: int  # position in the chain
    asked: str  # the task the expert was asked to do
    start: int  # first step
    stop: int  # one past the last step
    success: bool  # the asked task's detector fired, at step stop - 1
    fired: dict[str, int] = field(default_factory=dict)  # task -> first step at which its detector fired
    diverged: bool = False  # the simulation diverged in this segment (it ends there)


@dataclass(frozen=True)
class Window:
    """A labelled window: steps start..stop-1 of one world's recording, where `task`'s detector fired at
    step `fired_step` (stop - 1 unless a tail was asked for)."""

    segment: int
    start: int
    stop: int
    task: str
    asked: str
    fired_step: int
    fired: tuple[str, ...]  # every task whose detector first fired at fired_step


def initial_states(rng: np.random.Generator, n: int, tasks: Sequence[str]) -> list[dict]:
    """n random initial conditions in each of which some task of `tasks` is valid."""
    allowed = set(tasks)
    out = []
    while len(out) < n:
        s = symbolic.random_initial(rng)
        if any(t in allowed for t in symbolic.valid_tasks(s)):
            out.append(s)
    return out


def _where(mask: np.ndarray, new, old):
    m = jnp.asarray(np.array(mask, bool))
    return jax.tree_util.tree_map(lambda a, b: jnp.where(m.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)


def run_chains(env: PlayTableEnv, expert: ScriptedExpert, state: EnvState, chain_length: int,
               tasks: Sequence[str], rng: np.random.Generator, key: jax.Array, *, max_steps: int = MAX_STEPS,
               recording: Recording | None = None, active: np.ndarray | None = None):
    """Run up to `chain_length` subtasks per world back to back; returns (state, segments per world, key).

    A world's chain ends early when no task of `tasks` is valid in the state it reached (or that state
    cannot be read symbolically) and when its simulation diverges (it then keeps its last finite state).
    Worlds outside `active` are held still and not recorded.
    """
    if chain_length < 1:
        raise ValueError(f"chain_length must be >= 1, got {chain_length}")
    for t in tasks:
        task_id(t)
    n = int(state.t.shape[0])
    allowed = set(tasks)
    alive = np.ones(n, bool) if active is None else np.array(active, bool)
    segments: list[list[Segment]] = [[] for _ in range(n)]
    cur = np.zeros(n, np.int32)
    length = np.zeros(n, np.int64)  # recorded steps per world
    t_seg = np.zeros(n, np.int64)
    first = np.full((n, len(TASKS)), -1, np.int64)  # first firing step of each detector in the segment
    scene = env.scene_state(state)
    start = scene
    est = None
    begin = alive.copy()
    while True:
        if begin.any():
            sym = observe_symbolic(env, scene)
            for i in np.flatnonzero(begin):
                options = [t for t in symbolic.valid_tasks(sym[i]) if t in allowed] if sym[i] is not None else []
                if len(segments[i]) >= chain_length or not options:
                    alive[i] = begin[i] = False
                    continue
                cur[i] = TASK_ID[options[int(rng.integers(len(options)))]]
            begin &= alive
            t_seg[begin], first[begin] = 0, -1
            start = _where(begin, scene, start)
        if not alive.any():
            break
        key, k, kr = jax.random.split(key, 3)
        ids = jnp.array(cur)  # a copy: `cur` changes in place while dispatched work may still read it
        if est is None:
            est = expert.start(scene, ids, jax.random.split(kr, n))
        else:  # new subtasks, and retries where a plan ran out before its detector fired
            est = expert.replan(est, scene, ids, kr, begin | (np.asarray(expert.finished(est)) & alive))
        est, a = expert.act(est, scene, jax.random.split(k, n))
        a = np.asarray(a)
        a = np.where(alive[:, None], a, np.concatenate([np.zeros((n, 6), np.float32), a[:, 6:]], axis=1))
        if recording is not None:
            recording.add(env, state, a, alive)
        stepped = env.step(state, jnp.asarray(a))
        finite = np.asarray(env.finite(stepped))
        state = _where(finite, stepped, state) if not finite.all() else stepped
        scene = env.scene_state(state)
        length += alive
        t_seg += alive
        fired = np.asarray(env.success_all(start, scene)) & alive[:, None] & finite[:, None]
        first = np.where(fired & (first < 0), (length - 1)[:, None], first)
        ok = fired[np.arange(n), cur]
        end = alive & (ok | (t_seg >= max_steps) | ~finite)
        for i in np.flatnonzero(end):
            segments[i].append(Segment(
                index=len(segments[i]), asked=TASKS[cur[i]], start=int(length[i] - t_seg[i]), stop=int(length[i]),
                success=bool(ok[i]), fired={TASKS[j]: int(first[i, j]) for j in np.flatnonzero(first[i] >= 0)},
                diverged=not finite[i]))
        alive &= finite
        begin = end & alive
    return state, segments, key


def label_windows(segments: Sequence[Segment], length: int, tail: int = 0) -> list[Window]:
    """The hindsight-labelled windows of one world's segments (its recording holds `length` steps).

    Within a segment, the detectors' first firings are taken in step order; the window of a firing runs
    from the step after the previous firing (or the segment start) to the firing step plus `tail` steps.
    Tasks that first fired at the same step share one window, labelled with the asked task if it is among
    them, else with the first in `TASKS` order.
    """
    if tail < 0:
        raise ValueError(f"tail must be >= 0, got {tail}")
    out = []
    for seg in segments:
        by_step: dict[int, list[str]] = {}
        for t, s in seg.fired.items():
            by_step.setdefault(s, []).append(t)
        begin = seg.start
        for s in sorted(by_step):
            group = sorted(by_step[s], key=lambda t: (t != seg.asked, TASK_ID[t]))
            out.append(Window(segment=seg.index, start=begin, stop=min(s + 1 + tail, length), task=group[0],
                              asked=seg.asked, fired_step=s, fired=tuple(group)))
            begin = s + 1
    return out


# ------------------------------------------------------------------------------------------------ measuring
def _per_task(rows: list[tuple[str, bool]], tasks: Sequence[str]) -> dict:
    out = {}
    for t in tasks:
        hits = [ok for name, ok in rows if name == t]
        out[t] = {"attempts": len(hits), "successes": int(sum(hits)),
                  "rate": float(np.mean(hits)) if hits else None}
    return out


def _single(env, expert, tasks, per_task: int, random_start: bool, seed: int, max_steps: int) -> dict:
    rng = np.random.default_rng(seed)
    batch = [t for t in tasks for _ in range(per_task)]
    codes = np.stack([symbolic.encode(symbolic.setup_for(t, rng)[0]) for t in batch])
    n = len(batch)
    key = jax.random.key(seed)
    state = env.reset(jax.random.split(key, n), jnp.asarray(codes), random_start=random_start)
    _, ok, steps, _ = run_subtasks(env, expert, state, np.array([task_id(t) for t in batch], np.int32),
                                   np.ones(n, bool), max_steps, jax.random.fold_in(key, 1))
    return {"per_task": _per_task(list(zip(batch, ok.tolist())), tasks), "success": float(ok.mean()),
            "mean_steps": float(steps.mean())}


def measure_starts(variant: str = "A", tasks: Sequence[str] = ARTICULATED, per_task: int = 32, chains: int = 64,
                   chain_length: int = 6, seed: int = 0, max_steps: int = MAX_STEPS, noise: float = 0.0) -> dict:
    """The experts' success per task from home starts, random starts (`reset(random_start=True)`), and
    chained starts (subtasks 2.. of `run_chains` from random starts), with the hindsight labels' agreement."""
    from seer_jax.envs.env import get_env
    from seer_jax.envs.experts import ExpertConfig, get_expert

    env = get_env(variant)
    expert = get_expert(env, ExpertConfig(noise=noise))
    out: dict = {"variant": variant, "tasks": list(tasks), "max_steps": max_steps, "seed": seed, "expert_noise": noise}
    t0 = time.time()
    out["home_start"] = _single(env, expert, tasks, per_task, False, seed, max_steps)
    out["random_start"] = _single(env, expert, tasks, per_task, True, seed, max_steps)
    rng = np.random.default_rng(seed + 1)
    codes = np.stack([symbolic.encode(s) for s in initial_states(rng, chains, tasks)])
    key = jax.random.key(seed + 1)
    state = env.reset(jax.random.split(key, chains), jnp.asarray(codes), random_start=True)
    rec = Recording(chains)
    _, segs, _ = run_chains(env, expert, state, chain_length, tasks, rng, jax.random.fold_in(key, 1),
                            max_steps=max_steps, recording=rec)
    flat = [s for w in segs for s in w]
    windows = [w for i, ws in enumerate(segs) for w in label_windows(ws, rec.length(i))]
    out["chained"] = {
        "chains": chains, "chain_length": chain_length, "segments": len(flat),
        "first_subtask": _per_task([(s.asked, s.success) for s in flat if s.index == 0], tasks),
        "chained_start": _per_task([(s.asked, s.success) for s in flat if s.index > 0], tasks),
        "chained_start_success": float(np.mean([s.success for s in flat if s.index > 0])),
        "diverged": sum(s.diverged for s in flat),
        "labelled_windows": len(windows),
        "windows_label_not_asked": sum(w.task != w.asked for w in windows),
        "fired_not_asked": dict(sorted(Counter(f"{s.asked} -> {t}" for s in flat for t in s.fired
                                               if t != s.asked).items())),
        "segments_nothing_fired": sum(not s.fired for s in flat),
        "failed": [{"chain": i, "segment": s.index, "asked": s.asked, "after": w[s.index - 1].asked if s.index else None,
                    "fired": sorted(s.fired)} for i, w in enumerate(segs) for s in w if not s.success],
        "chain_lengths": np.bincount([len(w) for w in segs], minlength=chain_length + 1).tolist(),
    }
    out["wall_s"] = time.time() - t0
    return out


def _dirty_files() -> list[str]:
    """Tracked files that differ from the commit (others' work in progress in a shared checkout)."""
    import subprocess

    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                             text=True, cwd=Path(__file__).resolve().parent, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return sorted(line[3:] for line in out.splitlines())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="the playtable experts' success from home, random and chained starts")
    p.add_argument("--variant", default="A")
    p.add_argument("--tasks", default=",".join(ARTICULATED), help="comma-separated tasks (default: the 8 articulated)")
    p.add_argument("--per-task", type=int, default=32, help="single-subtask runs per task and start kind")
    p.add_argument("--chains", type=int, default=64)
    p.add_argument("--chain-length", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--expert-noise", type=float, default=0.0, help="std of the experts' action noise (build-sim: 0.05)")
    p.add_argument("--json", required=True, help="where to write the results")
    args = p.parse_args(argv)
    from seer_jax.provenance import environment

    provenance = {**environment(), "mujoco": __import__("mujoco").__version__, "dirty_files": _dirty_files()}
    r = measure_starts(args.variant, args.tasks.split(","), args.per_task, args.chains, args.chain_length, args.seed,
                       noise=args.expert_noise)
    r = {**provenance, **r}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(r, indent=2))
    print(json.dumps({k: v for k, v in r.items() if k != "chained"} | {"chained": r["chained"]}, indent=1)[:4000])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
