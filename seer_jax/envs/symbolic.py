"""The symbolic scene state: task preconditions and effects, initial conditions, and valid task chains.

A state is a dict: `red`/`blue`/`pink` in {table, drawer, slider_left, slider_right, grasped,
stacked_top, stacked_bottom}, `drawer` in {open, closed}, `slider` in {left, right} (where the door
is: "left" covers the left half of the shelf), `lightbulb` and `led` in {0, 1}. CALVIN's evaluation
samples chains the same way: every task of a chain is valid in the state the previous tasks leave.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from seer_jax.envs import env as E
from seer_jax.envs.tasks import COLORS, TASKS

State = dict

_LOC_CODE = {"table": E.LOC_TABLE, "stacked_bottom": E.LOC_TABLE, "drawer": E.LOC_DRAWER,
             "slider_left": E.LOC_SLIDER_LEFT, "slider_right": E.LOC_SLIDER_RIGHT, "stacked_top": E.LOC_STACKED_TOP}
MAX_IN_DRAWER = 2


def holding(s: State) -> str | None:
    return next((c for c in COLORS if s[c] == "grasped"), None)


def open_half(s: State) -> str:
    return "slider_right" if s["slider"] == "left" else "slider_left"


def apply(s: State, task: str) -> State | None:
    """The state after `task`, or None when its preconditions do not hold in `s`."""
    n = dict(s)
    held = holding(s)
    free = held is None
    stack = any(s[c] == "stacked_top" for c in COLORS)
    if task in ("open_drawer", "close_drawer"):
        want = "closed" if task == "open_drawer" else "open"
        if not free or s["drawer"] != want:
            return None
        n["drawer"] = "open" if task == "open_drawer" else "closed"
        return n
    if task.startswith("move_slider_"):
        side = task.rsplit("_", 1)[1]
        if not free or s["slider"] == side:
            return None
        n["slider"] = side
        return n
    if task.startswith("turn_"):
        on = task.startswith("turn_on")
        key = "lightbulb" if task.endswith("lightbulb") else "led"
        if not free or s[key] == int(on):
            return None
        n[key] = int(on)
        return n
    if task.startswith("lift_"):
        _, c, _, where = task.split("_")
        if not free:
            return None
        if where == "table" and s[c] != "table":
            return None
        if where == "drawer" and (s[c] != "drawer" or s["drawer"] != "open"):
            return None
        if where == "slider" and s[c] != open_half(s):
            return None
        n[c] = "grasped"
        return n
    if task.startswith(("rotate_", "push_")):
        c = task.split("_")[1]
        return n if free and s[c] == "table" else None
    if task == "place_in_drawer":
        if free or s["drawer"] != "open" or sum(s[c] == "drawer" for c in COLORS) >= MAX_IN_DRAWER:
            return None
        n[held] = "drawer"
        return n
    if task == "place_in_slider":
        half = open_half(s)
        if free or any(s[c] == half for c in COLORS):
            return None
        n[held] = half
        return n
    if task == "stack_block":
        bases = [c for c in COLORS if s[c] == "table"]
        if free or stack or not bases:
            return None
        n[held], n[bases[0]] = "stacked_top", "stacked_bottom"
        return n
    if task == "unstack_block":
        if not free or not stack:
            return None
        for c in COLORS:
            if s[c] in ("stacked_top", "stacked_bottom"):
                n[c] = "table"
        return n
    raise ValueError(f"unknown task {task!r}")


def valid_tasks(s: State) -> list[str]:
    return [t for t in TASKS if apply(s, t) is not None]


def random_initial(rng: np.random.Generator) -> State:
    """An initial condition as CALVIN samples them: nothing grasped, at most one stack, <= 1 block in the drawer."""
    while True:
        s: State = {"drawer": str(rng.choice(["open", "closed"])), "slider": str(rng.choice(["left", "right"])),
                    "lightbulb": int(rng.integers(2)), "led": int(rng.integers(2))}
        locs = rng.choice(["table", "table", "table", "drawer", "slider_left", "slider_right", "stack"], size=3)
        for c, loc in zip(COLORS, locs):
            s[c] = str(loc)
        if sum(s[c] == "drawer" for c in COLORS) > 1:
            continue
        if any(sum(s[c] == h for c in COLORS) > 1 for h in ("slider_left", "slider_right")):
            continue
        tops = [c for c in COLORS if s[c] == "stack"]
        if len(tops) > 1:
            continue
        if tops:
            bases = [c for c in COLORS if s[c] == "table"]
            if not bases:
                continue
            s[tops[0]], s[bases[int(rng.integers(len(bases)))]] = "stacked_top", "stacked_bottom"
        return s


def encode(s: State) -> np.ndarray:
    """The int32 row `PlayTableEnv.reset` reads: block locations, drawer, door, lights, stack partner."""
    if holding(s):
        raise ValueError("an initial condition cannot hold a block; reach it by running a lift task")
    partner = next((i for i, c in enumerate(COLORS) if s[c] == "stacked_bottom"), 0)
    return np.array([_LOC_CODE[s[c]] for c in COLORS] + [
        int(s["drawer"] == "open"), int(s["slider"] == "right"), s["lightbulb"], s["led"], partner], np.int32)


def sample_chain(rng: np.random.Generator, length: int = 5, max_tries: int = 1000,
                 tasks: Sequence[str] | None = None) -> tuple[State, list[str]]:
    """A random initial state and `length` distinct tasks (from `tasks`, default all), each valid where the
    previous ones leave the scene."""
    allowed = None if tasks is None else set(tasks)
    for _ in range(max_tries):
        s0 = random_initial(rng)
        s, chain = s0, []
        for _ in range(length):
            options = [t for t in valid_tasks(s) if t not in chain and (allowed is None or t in allowed)]
            if not options:
                break
            t = options[int(rng.integers(len(options)))]
            chain.append(t)
            s = apply(s, t)
        if len(chain) == length:
            return s0, chain
    raise RuntimeError(f"no valid chain of length {length} found in {max_tries} tries")


def setup_for(task: str, rng: np.random.Generator, max_tries: int = 1000) -> tuple[State, list[str]]:
    """An initial state and the setup tasks (run unrecorded) after which `task` is valid.

    Tasks that need a block in hand (place, stack) get one lift first; everything else starts straight
    from a sampled initial condition.
    """
    for _ in range(max_tries):
        s0 = random_initial(rng)
        if apply(s0, task) is not None:
            return s0, []
        lifts = [t for t in valid_tasks(s0) if t.startswith("lift_") and t.endswith("_table")]
        for lift in rng.permutation(lifts) if lifts else []:
            if apply(apply(s0, str(lift)), task) is not None:
                return s0, [str(lift)]
    raise RuntimeError(f"could not sample a start state for task {task!r}")
