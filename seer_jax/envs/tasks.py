"""The playtable tasks: names, instruction paraphrases, and JAX success detectors.

A detector compares the scene at the start of a subtask with the scene now (CALVIN's oracle does the
same), so a task counts only when this policy caused the change. All detectors run at once per world
inside jit (`success_all`); `success(task_id, ...)` picks one.

Predicates (per block): "on the desk" = its lowest point within 8 mm of the desk plane and inside the
desk, "in the drawer" = resting on the drawer floor inside the drawer's current footprint, "in the
slider" = resting on the shelf inside the cabinet, "grasped" = between the fingertips with the gripper
closed on it, "stacked on B" = resting on B's top face. Thresholds are the module constants below.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from seer_jax.envs import scene as S

COLORS = S.BLOCKS

LIFT_HEIGHT = 0.05  # m above the block's start height
DRAWER_MOVE = 0.10  # m of drawer travel for open/close
SLIDER_MOVE = 0.15  # m of door travel for left/right
PUSH_DIST = 0.08  # m of x displacement for push left/right
ROTATE_ANGLE = math.radians(60)  # yaw change for rotate left/right
ROTATE_MAX_SHIFT = 0.08  # m: a rotated block must stay about where it was
REST_TOL = 0.008  # m between a block's lowest point and the surface it rests on
SWITCH_ON = 0.5 * (S.SWITCH_RANGE[0] + S.SWITCH_RANGE[1])  # the lightbulb is on past mid-travel
BUTTON_PRESSED = -0.008  # button depth that toggles the LED


def _task_list() -> list[str]:
    t = ["open_drawer", "close_drawer", "move_slider_left", "move_slider_right",
         "turn_on_lightbulb", "turn_off_lightbulb", "turn_on_led", "turn_off_led"]
    for where in ("table", "drawer", "slider"):
        t += [f"lift_{c}_block_{where}" for c in COLORS]
    for verb in ("rotate", "push"):
        for c in COLORS:
            t += [f"{verb}_{c}_block_left", f"{verb}_{c}_block_right"]
    t += ["place_in_drawer", "place_in_slider", "stack_block", "unstack_block"]
    return t


TASKS: tuple[str, ...] = tuple(_task_list())
TASK_ID: dict[str, int] = {t: i for i, t in enumerate(TASKS)}


def _paraphrases() -> dict[str, tuple[str, ...]]:
    p = {
        "open_drawer": ("open the drawer", "pull the drawer open", "pull the handle to open the drawer",
                        "grasp the drawer handle and open it"),
        "close_drawer": ("close the drawer", "push the drawer shut", "push the handle to close the drawer",
                         "slide the drawer closed"),
        "move_slider_left": ("move the sliding door to the left", "push the sliding door to the left side",
                             "slide the door to the left", "move the slider to the left"),
        "move_slider_right": ("move the sliding door to the right", "push the sliding door to the right side",
                              "slide the door to the right", "move the slider to the right"),
        "turn_on_lightbulb": ("turn on the light bulb", "use the switch to turn on the light bulb",
                              "slide the switch to switch on the yellow lamp", "switch the light on"),
        "turn_off_lightbulb": ("turn off the light bulb", "use the switch to turn off the light bulb",
                               "slide the switch to switch off the yellow lamp", "switch the light off"),
        "turn_on_led": ("turn on the green light", "press the button to turn on the led",
                        "push down the button to switch on the green lamp", "toggle the led on"),
        "turn_off_led": ("turn off the green light", "press the button to turn off the led",
                         "push down the button to switch off the green lamp", "toggle the led off"),
        "place_in_drawer": ("place the block in the drawer", "put the grasped block into the drawer",
                            "store the object in the drawer", "drop the block in the open drawer"),
        "place_in_slider": ("place the block in the cabinet", "put the grasped block on the shelf behind the sliding door",
                            "store the object in the sliding cabinet", "put the block into the slider"),
        "stack_block": ("stack the blocks", "place the grasped block on top of another block",
                        "put the block on top of the other one", "stack the object on a block"),
        "unstack_block": ("remove the top block from the stack", "unstack the blocks",
                          "take the block off the stack and put it on the table", "break up the stack"),
    }
    for c in COLORS:
        p[f"lift_{c}_block_table"] = (f"lift the {c} block from the table", f"pick up the {c} block",
                                      f"grasp the {c} block on the table and lift it", f"take the {c} block off the table")
        p[f"lift_{c}_block_drawer"] = (f"lift the {c} block from the drawer", f"pick up the {c} block in the drawer",
                                       f"take the {c} block out of the drawer", f"grasp the {c} block inside the drawer and lift it")
        p[f"lift_{c}_block_slider"] = (f"lift the {c} block from the cabinet", f"pick up the {c} block on the shelf",
                                       f"take the {c} block out of the sliding cabinet", f"grasp the {c} block behind the sliding door and lift it")
        for side, turn in (("left", "counterclockwise"), ("right", "clockwise")):
            p[f"rotate_{c}_block_{side}"] = (f"rotate the {c} block to the {side}", f"turn the {c} block {turn}",
                                             f"take the {c} block and rotate it {side}", f"twist the {c} block to the {side}")
            p[f"push_{c}_block_{side}"] = (f"push the {c} block to the {side}", f"slide the {c} block {side}wards",
                                           f"move the {c} block to the {side} by pushing it", f"nudge the {c} block to the {side}")
    return p


PARAPHRASES: dict[str, tuple[str, ...]] = _paraphrases()
assert set(PARAPHRASES) == set(TASKS)


def task_id(name: str) -> int:
    if name not in TASK_ID:
        raise ValueError(f"unknown playtable task {name!r}; known tasks: {', '.join(TASKS)}")
    return TASK_ID[name]


def instruction(task: str, rng: np.random.Generator | None = None) -> str:
    """A paraphrase of the task: the first one without `rng` (evaluation), a random one with it."""
    options = PARAPHRASES[task]
    return options[0] if rng is None else options[int(rng.integers(len(options)))]


@struct.dataclass
class Furniture:
    """Static positions of one variant that the detectors and experts need (a pytree: the compiled code
    takes them as arguments, so one compilation serves every variant)."""

    drawer_x: float
    drawer_y: float  # drawer body centre when closed
    drawer_depth: float
    cabinet_x: float
    cabinet_y: float  # shelf centre
    door_x0: float  # door body x at slider = 0
    button_xy: tuple[float, float]
    switch_xy: tuple[float, float]

    @classmethod
    def of(cls, v: S.Variant) -> "Furniture":
        dd = S.CAB_DEPTH - 0.01
        return cls(drawer_x=v.drawer_x, drawer_y=S.CAB_FRONT_Y + dd / 2, drawer_depth=dd, cabinet_x=v.cabinet_x,
                   cabinet_y=S.CAB_FRONT_Y + S.CAB_DEPTH / 2, door_x0=v.cabinet_x - S.CAB_HALF_W + S.DOOR_HALF_W,
                   button_xy=v.button_xy, switch_xy=v.switch_xy)


def block_half(c: str) -> np.ndarray:
    return np.asarray(S.BLOCK_SIZE[c]) / 2


HALF = jnp.asarray(np.stack([block_half(c) for c in COLORS]))  # (3, 3)


def yaw_of(mat: jax.Array) -> jax.Array:
    """Yaw of a body's x axis from its (3, 3) rotation matrix."""
    return jnp.arctan2(mat[1, 0], mat[0, 0])


def wrap(a: jax.Array) -> jax.Array:
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def _extent_z(mat: jax.Array, half: jax.Array) -> jax.Array:
    """Half height of a box along world z."""
    return jnp.sum(jnp.abs(mat[2, :]) * half)


class Predicates:
    """Scene predicates of one world, from a `SceneState` (see `seer_jax.envs.env`)."""

    def __init__(self, f: Furniture, s):
        self.f, self.s = f, s
        ez = jax.vmap(_extent_z)(s.block_mat, HALF)
        self.bottom = s.block_pos[:, 2] - ez  # (3,)
        self.top = s.block_pos[:, 2] + ez
        self.yaw = jax.vmap(yaw_of)(s.block_mat)

    def on_desk(self) -> jax.Array:
        p = self.s.block_pos
        inside = (jnp.abs(p[:, 0]) < 0.5) & (p[:, 1] > -0.30) & (p[:, 1] < S.CAB_FRONT_Y)
        return inside & (self.bottom < REST_TOL)

    def in_drawer(self) -> jax.Array:
        f, p = self.f, self.s.block_pos
        cy = f.drawer_y - self.s.drawer
        inside = (jnp.abs(p[:, 0] - f.drawer_x) < S.DRAWER_HALF_W) & (jnp.abs(p[:, 1] - cy) < f.drawer_depth / 2)
        return inside & (jnp.abs(self.bottom - (S.DRAWER_FLOOR_Z + 0.002)) < REST_TOL + 0.004)

    def in_slider(self) -> jax.Array:
        f, p = self.f, self.s.block_pos
        inside = (jnp.abs(p[:, 0] - f.cabinet_x) < S.CAB_HALF_W) & (p[:, 1] > S.CAB_FRONT_Y) & \
                 (p[:, 1] < S.CAB_FRONT_Y + S.CAB_DEPTH)
        return inside & (jnp.abs(self.bottom - S.SHELF_Z) < REST_TOL)

    def grasped(self) -> jax.Array:
        """Each block held between the fingertips (gripper commanded closed, fingers not shut)."""
        s = self.s
        local = (s.block_pos - s.tcp) @ s.tcp_mat  # block centre in the gripper frame, (3, 3)
        gap = s.fingers[0] + s.fingers[1]
        between = (jnp.abs(local[:, 0]) < gap / 2 + 0.01) & (jnp.abs(local[:, 1]) < 0.03) & \
                  (local[:, 2] > -0.045) & (local[:, 2] < 0.05)
        return between & (s.grip < 0) & (gap > 0.015)

    def stacked(self) -> jax.Array:
        """(3, 3) bool: [i, j] when block i rests on top of block j."""
        p = self.s.block_pos
        dxy = jnp.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=-1)
        touching = jnp.abs(self.bottom[:, None] - self.top[None, :]) < REST_TOL
        return touching & (dxy < 0.035) & ~jnp.eye(3, dtype=bool)


def make_success_all(f: Furniture):
    """`success_all(start, now) -> (len(TASKS),) bool` for one world of variant furniture `f`."""

    def success_all(start, now) -> jax.Array:
        p0, p1 = Predicates(f, start), Predicates(f, now)
        held1 = p1.grasped()
        free1 = ~held1
        out = {
            "open_drawer": now.drawer - start.drawer > DRAWER_MOVE,
            "close_drawer": (start.drawer - now.drawer > DRAWER_MOVE) & (now.drawer < 0.04),
            "move_slider_left": start.slider - now.slider > SLIDER_MOVE,
            "move_slider_right": now.slider - start.slider > SLIDER_MOVE,
            "turn_on_lightbulb": (start.lights[0] < 0.5) & (now.lights[0] > 0.5),
            "turn_off_lightbulb": (start.lights[0] > 0.5) & (now.lights[0] < 0.5),
            "turn_on_led": (start.lights[1] < 0.5) & (now.lights[1] > 0.5),
            "turn_off_led": (start.lights[1] > 0.5) & (now.lights[1] < 0.5),
        }
        lifted = (p1.bottom - p0.bottom > LIFT_HEIGHT) & held1
        dpos = now.block_pos - start.block_pos
        dyaw = wrap(p1.yaw - p0.yaw)
        desk0, desk1 = p0.on_desk(), p1.on_desk()
        shifted = jnp.linalg.norm(dpos[:, :2], axis=-1)
        for i, c in enumerate(COLORS):
            out[f"lift_{c}_block_table"] = desk0[i] & lifted[i]
            out[f"lift_{c}_block_drawer"] = p0.in_drawer()[i] & lifted[i]
            out[f"lift_{c}_block_slider"] = p0.in_slider()[i] & lifted[i]
            stays = desk0[i] & desk1[i] & free1[i]
            out[f"rotate_{c}_block_left"] = stays & (dyaw[i] > ROTATE_ANGLE) & (shifted[i] < ROTATE_MAX_SHIFT)
            out[f"rotate_{c}_block_right"] = stays & (dyaw[i] < -ROTATE_ANGLE) & (shifted[i] < ROTATE_MAX_SHIFT)
            out[f"push_{c}_block_left"] = stays & (dpos[i, 0] < -PUSH_DIST)
            out[f"push_{c}_block_right"] = stays & (dpos[i, 0] > PUSH_DIST)
        out["place_in_drawer"] = jnp.any(~p0.in_drawer() & p1.in_drawer() & free1)
        out["place_in_slider"] = jnp.any(~p0.in_slider() & p1.in_slider() & free1)
        st0, st1 = p0.stacked(), p1.stacked()
        out["stack_block"] = ~jnp.any(st0) & jnp.any(st1 & free1[:, None])
        was_top = jnp.any(st0, axis=1)  # block i was on some block
        out["unstack_block"] = jnp.any(was_top & ~jnp.any(st1, axis=1) & desk1 & free1)
        return jnp.stack([out[t] for t in TASKS])

    return success_all
