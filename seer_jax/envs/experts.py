"""Scripted experts: state-based waypoint programs for every task, run per world inside jit.

At the start of a subtask, `plan` turns the privileged scene state into up to `MAX_WAYPOINTS` waypoints
(TCP position, yaw, gripper, tolerance, dwell, speed). `act` then steers toward the current waypoint with the
same 7-D relative actions a policy sends, and moves to the next one when the TCP is within tolerance and
has dwelt there (or after `PHASE_TIMEOUT` steps, for pushes against something that stops the gripper).
A plan that runs out before the task's detector fires is planned again from the scene then (`replan`):
the experts retry within the subtask's step limit, as a closed-loop operator would.
`ExpertConfig` sets the speed (a cap on |action|) and Gaussian action noise.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from seer_jax.envs import env as E
from seer_jax.envs import scene as S
from seer_jax.envs import tasks as T

MAX_WAYPOINTS = 13
PHASE_TIMEOUT = 45  # control steps
Z_SAFE = 0.14  # travel height of the TCP
# Lateral travel stays in front of this y: behind it, at travel height, the fingers would catch the sliding
# door's handle (it hangs at y 0.153-0.165, z 0.12-0.21) and drag the door along.
Y_FRONT = 0.10
# The hook gap behind the drawer handle bar (half width along x and y, TCP height below which the fingers
# are in it) and how far fingers leaving it keep pulling.
HOOK_HALF_W, HOOK_HALF_GAP, HOOK_TOP = 0.06, 0.018, 0.08
HOOK_PULL = 0.02
OPEN, CLOSED = 1.0, -1.0
CONTACT_SPEED = 0.5  # speed factor of strokes that push something (blocks, drawer, door, switch)
DRAWER_FULL = 0.15  # m: a lift from the drawer first pulls it open when it is open less than this
DRAWER_OPEN_END = 0.168  # m: drawer position the opening stroke aims at
# A waypoint row: x, y, z, yaw, grip, tolerance (m), dwell (steps), speed factor.
WP = 8
# The plan id after the tasks: random motion (play data), 4 random waypoints with random gripper states.
EXPLORE = len(T.TASKS)


@dataclass(frozen=True)
class ExpertConfig:
    speed: float = 1.0  # cap on |action| per axis, in (0, 1]
    noise: float = 0.0  # std of Gaussian noise added to the position/orientation actions

    def __post_init__(self):
        if not 0.0 < self.speed <= 1.0:
            raise ValueError(f"expert speed must be in (0, 1], got {self.speed}")
        if self.noise < 0:
            raise ValueError(f"expert noise must be >= 0, got {self.noise}")


@struct.dataclass
class ExpertState:
    plan: jax.Array  # (MAX_WAYPOINTS, WP)
    n: jax.Array  # () number of waypoints
    phase: jax.Array  # () current waypoint
    t_phase: jax.Array  # () steps in this phase
    t_reached: jax.Array  # () steps within tolerance in this phase


def wrap_half(a):
    """An angle modulo pi, in [-pi/2, pi/2): the two yaws that grasp a box across the same axis."""
    return (a + jnp.pi / 2) % jnp.pi - jnp.pi / 2


def _w(x, y, z, yaw, grip, tol=0.006, dwell=0, speed=1.0):
    return jnp.stack([jnp.asarray(v, jnp.float32) for v in (x, y, z, yaw, grip, tol, dwell, speed)])


def _extent_xy(mat: jax.Array, half: jax.Array) -> jax.Array:
    """Half extents of a box along world x and y."""
    return jnp.abs(mat[:2, :]) @ half


def _pack(rows) -> tuple[jax.Array, jax.Array]:
    n = len(rows)
    if n > MAX_WAYPOINTS:
        raise ValueError(f"a plan of {n} waypoints exceeds MAX_WAYPOINTS = {MAX_WAYPOINTS}")
    rows = rows + [rows[-1]] * (MAX_WAYPOINTS - n)
    return jnp.stack(rows), jnp.array(n, jnp.int32)


class Planner:
    """Waypoint programs for one variant's furniture."""

    def __init__(self, f: T.Furniture):
        self.f = f
        dd = f.drawer_depth
        self.handle_gap = dd / 2 + 0.018  # drawer centre -> centre of the hook gap behind the handle bar
        self.handle_front = dd / 2 + 0.048  # drawer centre -> front face of the handle bar
        self.door_handle_y = S.CAB_FRONT_Y - 0.006 - 0.035
        self.door_handle_z = S.SHELF_Z + 0.07

    # Common openings: back out of the cabinet, then rise to travel height, keeping the gripper as it is.
    # Fingers hooked behind the drawer handle (where an opening stroke stopped by its detector leaves them)
    # keep pulling while they rise out: held still, the drawer still sliding open ran into them and
    # bounced back toward shut, to where it could not be closed by a full `tasks.DRAWER_MOVE` any more.
    def _leave(self, s):
        f = self.f
        yaw = s.angles[2]
        hooked = (jnp.abs(s.tcp[0] - f.drawer_x) < HOOK_HALF_W) & (s.tcp[2] < HOOK_TOP) & \
                 (jnp.abs(s.tcp[1] - (f.drawer_y - s.drawer - self.handle_gap)) < HOOK_HALF_GAP)
        y = jnp.minimum(s.tcp[1], Y_FRONT) - jnp.where(hooked, HOOK_PULL, 0.0)
        z = jnp.where(hooked, HOOK_TOP + 0.03, s.tcp[2])  # the fingertips 1 cm above the drawer front
        return [_w(s.tcp[0], y, z, yaw, s.grip, tol=0.02),
                _w(s.tcp[0], y, jnp.maximum(z, Z_SAFE), yaw, s.grip, tol=0.02)]

    def _grasp_yaw(self, p, i):
        return wrap_half(p.yaw[i] + jnp.pi / 2)

    def _grasp(self, s, p, i, yaw, lift):
        b = s.block_pos[i]
        gz = p.bottom[i] + 0.025
        return [_w(b[0], b[1], Z_SAFE, yaw, OPEN, tol=0.01),
                _w(b[0], b[1], gz + 0.03, yaw, OPEN, tol=0.006),
                _w(b[0], b[1], gz, yaw, OPEN, tol=0.004),
                _w(b[0], b[1], gz, yaw, CLOSED, tol=0.006, dwell=6),
                _w(b[0], b[1], gz + lift, yaw, CLOSED, tol=0.01)]

    def lift(self, s, p, i):
        return _pack(self._leave(s) + self._grasp(s, p, i, self._grasp_yaw(p, i), 0.1))

    def lift_drawer(self, s, p, i):
        """Lift block i from the drawer, pulling the drawer fully open first if it is not (the block
        rides along: it is grasped where it will be)."""
        opened = s.replace(block_pos=s.block_pos.at[i, 1].add(-(DRAWER_OPEN_END - s.drawer)))
        yaw = self._grasp_yaw(p, i)
        return self._drawer_first(s, _pack(self._leave(s) + self._pull_drawer(s) + self._grasp(opened, p, i, yaw, 0.1)),
                                  self.lift(s, p, i))

    def lift_slider(self, s, p, i):
        b = s.block_pos[i]
        yaw = self._grasp_yaw(p, i)  # blocks on the shelf lie along y: fingers close across x
        gz = p.bottom[i] + 0.025
        return _pack(self._leave(s) + [
            _w(b[0], 0.08, gz + 0.012, yaw, OPEN, tol=0.01),
            _w(b[0], b[1], gz + 0.012, yaw, OPEN, tol=0.005),
            _w(b[0], b[1], gz, yaw, OPEN, tol=0.004),
            _w(b[0], b[1], gz, yaw, CLOSED, tol=0.006, dwell=6),
            _w(b[0], b[1], gz + 0.07, yaw, CLOSED, tol=0.01)])

    def rotate(self, s, p, i, sign):
        b = s.block_pos[i]
        yaw = self._grasp_yaw(p, i)
        gz = p.bottom[i] + 0.025
        return _pack(self._leave(s) + self._grasp(s, p, i, yaw, 0.012)[:-1] + [
            _w(b[0], b[1], gz + 0.012, yaw, CLOSED, tol=0.006),
            _w(b[0], b[1], gz + 0.012, yaw + sign * jnp.pi / 2, CLOSED, tol=0.01),
            _w(b[0], b[1], gz + 0.002, yaw + sign * jnp.pi / 2, CLOSED, tol=0.006),
            _w(b[0], b[1], gz + 0.002, yaw + sign * jnp.pi / 2, OPEN, tol=0.01, dwell=5),
            _w(b[0], b[1], Z_SAFE, yaw + sign * jnp.pi / 2, OPEN, tol=0.02)])

    def push(self, s, p, i, sign):
        """Descend behind block i and push it 12 cm along x. The pusher descends 3 cm behind the block's
        face, or into a narrower gap before a block in the lane behind; where no gap fits the pusher
        (2 x 1.3 cm plus 4 mm), it descends behind that block and pushes both."""
        b = s.block_pos[i]
        ext = jax.vmap(_extent_xy)(s.block_mat, T.HALF)  # (3, 2) half extents along world x, y
        behind = -sign * (s.block_pos[:, 0] - b[0])  # centre distance on the approach side
        lane = (jnp.abs(s.block_pos[:, 1] - b[1]) < ext[:, 1] + 0.02) & (behind > 0) & p.on_desk() & \
               (jnp.arange(3) != i)
        gap = jnp.where(lane, behind - ext[:, 0] - ext[i, 0], jnp.inf)  # face to face
        j = jnp.argmin(gap)
        standoff = jnp.clip(gap[j] / 2, 0.017, 0.03)  # pusher centre to block i's face
        x0 = jnp.where(gap[j] >= 0.034, b[0] - sign * (ext[i, 0] + standoff),
                       s.block_pos[j, 0] - sign * (ext[j, 0] + 0.03))
        z = 0.024
        return _pack(self._leave(s) + [
            _w(x0, b[1], Z_SAFE, 0.0, CLOSED, tol=0.01),
            _w(x0, b[1], z, 0.0, CLOSED, tol=0.005),
            _w(b[0] + sign * 0.12, b[1], z, 0.0, CLOSED, tol=0.01, speed=CONTACT_SPEED),
            _w(b[0] + sign * 0.12 - sign * 0.02, b[1], z, 0.0, CLOSED, tol=0.01),
            _w(b[0] + sign * 0.10, b[1], Z_SAFE, 0.0, CLOSED, tol=0.02)])

    def _pull_drawer(self, s):
        """Hook the handle from above and pull the drawer to `DRAWER_OPEN_END`, then rise (6 rows). The hook
        point of a closed drawer lies behind `Y_FRONT`: the gripper travels in front of it to the drawer's x
        first, then moves in."""
        f = self.f
        x, y = f.drawer_x, f.drawer_y - s.drawer - self.handle_gap
        y_end = f.drawer_y - DRAWER_OPEN_END - self.handle_gap
        return [_w(x, jnp.minimum(y, Y_FRONT), Z_SAFE, 0.0, CLOSED, tol=0.01),
                _w(x, y, Z_SAFE, 0.0, CLOSED, tol=0.008),
                _w(x, y, 0.075, 0.0, CLOSED, tol=0.004),
                _w(x, y, 0.045, 0.0, CLOSED, tol=0.005),
                _w(x, y_end, 0.045, 0.0, CLOSED, tol=0.006, speed=CONTACT_SPEED),
                _w(x, y_end, Z_SAFE, 0.0, CLOSED, tol=0.02)]

    def open_drawer(self, s):
        return _pack(self._leave(s) + self._pull_drawer(s))

    def _drawer_first(self, s, plan_open, plan_as_is):
        """`plan_open` (which pulls the drawer open first) where the drawer is less than `DRAWER_FULL`
        open: the back of a half-open drawer is under the cabinet, out of the gripper's reach."""
        need = s.drawer < DRAWER_FULL
        return tuple(jnp.where(need, a, b) for a, b in zip(plan_open, plan_as_is))

    def close_drawer(self, s):
        f = self.f
        x = f.drawer_x
        y = f.drawer_y - s.drawer - self.handle_front - 0.03
        y_end = f.drawer_y - self.handle_front - 0.011 + 0.006
        return _pack(self._leave(s) + [
            _w(x, y, Z_SAFE, 0.0, CLOSED, tol=0.01),
            _w(x, y, 0.05, 0.0, CLOSED, tol=0.006),
            _w(x, y_end, 0.05, 0.0, CLOSED, tol=0.006, speed=CONTACT_SPEED),
            _w(x, y_end - 0.03, 0.05, 0.0, CLOSED, tol=0.01),
            _w(x, y_end - 0.03, Z_SAFE, 0.0, CLOSED, tol=0.02)])

    def move_slider(self, s, sign):
        f = self.f
        hx = f.door_x0 + s.slider
        x0 = hx - sign * 0.026
        end = (S.SLIDER_RANGE[1] + 0.01) if sign > 0 else (S.SLIDER_RANGE[0] - 0.01)
        x1 = f.door_x0 + end - sign * 0.026
        y, z = self.door_handle_y, self.door_handle_z
        return _pack(self._leave(s) + [
            _w(x0, 0.09, z, 0.0, CLOSED, tol=0.01),
            _w(x0, y, z, 0.0, CLOSED, tol=0.005),
            _w(x1, y, z, 0.0, CLOSED, tol=0.008, speed=CONTACT_SPEED),
            _w(x1, 0.09, z, 0.0, CLOSED, tol=0.01)])

    def switch(self, s, sign):
        f = self.f
        sx, sy = f.switch_xy
        kx = sx + s.switch
        x0 = kx - sign * 0.031
        end = (S.SWITCH_RANGE[1] + 0.008) if sign > 0 else (S.SWITCH_RANGE[0] - 0.008)
        x1 = sx + end - sign * 0.031
        return _pack(self._leave(s) + [
            _w(x0, sy, Z_SAFE, 0.0, CLOSED, tol=0.01),
            _w(x0, sy, 0.036, 0.0, CLOSED, tol=0.005),
            _w(x1, sy, 0.036, 0.0, CLOSED, tol=0.006, speed=CONTACT_SPEED),
            _w(x1, sy, Z_SAFE, 0.0, CLOSED, tol=0.02)])

    def button(self, s):
        bx, by = self.f.button_xy
        return _pack(self._leave(s) + [
            _w(bx, by, Z_SAFE, 0.0, CLOSED, tol=0.01),
            _w(bx, by, 0.07, 0.0, CLOSED, tol=0.006),
            _w(bx, by, 0.030, 0.0, CLOSED, tol=0.016, dwell=2),
            _w(bx, by, 0.10, 0.0, CLOSED, tol=0.02)])

    def _held(self, p):
        return jnp.argmax(p.grasped())

    def _release(self, s, p, i, dest_xy, surface_z, yaw, via_front=False):
        """Carry held block i so that it rests at dest_xy on a surface at surface_z, and let go."""
        off = s.tcp - s.block_pos[i]
        below = s.tcp[2] - p.bottom[i]  # TCP height above the block's lowest point
        x, y = dest_xy[0] + off[0], dest_xy[1] + off[1]
        z_rel = surface_z + 0.01 + below
        if via_front:
            z_in = surface_z + 0.022 + below
            return self._leave(s) + [
                _w(x, 0.08, z_in, yaw, CLOSED, tol=0.01),
                _w(x, y, z_in, yaw, CLOSED, tol=0.006),
                _w(x, y, z_rel, yaw, CLOSED, tol=0.005),
                _w(x, y, z_rel, yaw, OPEN, tol=0.01, dwell=6),
                _w(x, 0.08, z_rel, yaw, OPEN, tol=0.01)]
        return self._leave(s) + [
            _w(x, y, Z_SAFE, yaw, CLOSED, tol=0.01),
            _w(x, y, z_rel, yaw, CLOSED, tol=0.005),
            _w(x, y, z_rel, yaw, OPEN, tol=0.01, dwell=6),
            _w(x, y, Z_SAFE, yaw, OPEN, tol=0.02)]

    def _free_spot(self, s, i, candidates):
        """The candidate (K, 2) farthest from the other blocks."""
        others = jnp.where((jnp.arange(3) == i)[:, None], 1e3, s.block_pos[:, :2])
        dist = jnp.min(jnp.linalg.norm(candidates[:, None, :] - others[None], axis=-1), axis=1)
        return candidates[jnp.argmax(dist)]

    def place_drawer(self, s, p):
        """Put the held block in the drawer, in its part clear of the cabinet front (a half-open drawer's
        back is under the cabinet, out of reach)."""
        f = self.f
        i = self._held(p)
        cy = f.drawer_y - s.drawer
        y = jnp.clip(cy, cy - f.drawer_depth / 2 + 0.035, S.CAB_FRONT_Y - 0.05)
        cand = jnp.stack([jnp.stack([jnp.asarray(f.drawer_x + dx), y]) for dx in (-0.07, 0.0, 0.07)])
        dest = self._free_spot(s, i, cand)
        return _pack(self._release(s, p, i, dest, S.DRAWER_FLOOR_Z + 0.002, s.angles[2]))

    def place_slider(self, s, p):
        f = self.f
        i = self._held(p)
        right_open = s.slider < 0.5 * S.SLIDER_RANGE[1]
        dest = jnp.array([f.cabinet_x + jnp.where(right_open, 0.14, -0.14), f.cabinet_y])
        yaw = jnp.round(s.angles[2] / jnp.pi) * jnp.pi  # fingers across x: the block's long side along y
        return _pack(self._release(s, p, i, dest, S.SHELF_Z, yaw, via_front=True))

    def stack(self, s, p):
        i = self._held(p)
        desk = p.on_desk() & (jnp.arange(3) != i)
        d = jnp.where(desk, jnp.linalg.norm(s.block_pos[:, :2] - s.block_pos[i, :2], axis=-1), 1e3)
        j = jnp.argmin(d)
        return _pack(self._release(s, p, i, s.block_pos[j, :2], p.top[j], s.angles[2]))

    def unstack(self, s, p):
        st = p.stacked()
        i = jnp.argmax(jnp.any(st, axis=1))
        yaw = self._grasp_yaw(p, i)
        grasp = self._grasp(s, p, i, yaw, 0.06)
        spot = self._free_spot(s, i, jnp.asarray(E.TABLE_SLOTS, jnp.float32))
        gz = 0.025 + 0.01
        return _pack(self._leave(s) + grasp + [
            _w(spot[0], spot[1], Z_SAFE, yaw, CLOSED, tol=0.01),
            _w(spot[0], spot[1], gz, yaw, CLOSED, tol=0.005),
            _w(spot[0], spot[1], gz, yaw, OPEN, tol=0.01, dwell=5),
            _w(spot[0], spot[1], Z_SAFE, yaw, OPEN, tol=0.02)])

    def explore(self, s, key):
        k1, k2, k3 = jax.random.split(key, 3)
        pos = jax.random.uniform(k1, (4, 3), minval=jnp.array([-0.35, -0.25, 0.05]),
                                 maxval=jnp.array([0.35, 0.08, 0.25]))
        yaw = jax.random.uniform(k2, (4,), minval=-1.5, maxval=1.5)
        grip = jnp.where(jax.random.bernoulli(k3, 0.5, (4,)), OPEN, CLOSED)
        return _pack(self._leave(s) + [_w(pos[j, 0], pos[j, 1], pos[j, 2], yaw[j], grip[j], tol=0.02, dwell=2)
                                       for j in range(4)])

    def branches(self):
        """One function (scene, predicates) -> (plan, n) per task, in `TASKS` order."""
        b = {
            "open_drawer": lambda s, p: self.open_drawer(s),
            "close_drawer": lambda s, p: self.close_drawer(s),
            "move_slider_left": lambda s, p: self.move_slider(s, -1.0),
            "move_slider_right": lambda s, p: self.move_slider(s, 1.0),
            "turn_on_lightbulb": lambda s, p: self.switch(s, 1.0),
            "turn_off_lightbulb": lambda s, p: self.switch(s, -1.0),
            "turn_on_led": lambda s, p: self.button(s),
            "turn_off_led": lambda s, p: self.button(s),
            "place_in_drawer": self.place_drawer,
            "place_in_slider": self.place_slider,
            "stack_block": self.stack,
            "unstack_block": self.unstack,
        }
        for i, c in enumerate(T.COLORS):
            b[f"lift_{c}_block_table"] = lambda s, p, i=i: self.lift(s, p, i)
            b[f"lift_{c}_block_drawer"] = lambda s, p, i=i: self.lift_drawer(s, p, i)
            b[f"lift_{c}_block_slider"] = lambda s, p, i=i: self.lift_slider(s, p, i)
            for side, sign in (("left", 1.0), ("right", -1.0)):
                b[f"rotate_{c}_block_{side}"] = lambda s, p, i=i, g=sign: self.rotate(s, p, i, g)
            for side, sign in (("left", -1.0), ("right", 1.0)):
                b[f"push_{c}_block_{side}"] = lambda s, p, i=i, g=sign: self.push(s, p, i, g)
        return [b[t] for t in T.TASKS]


class ScriptedExpert:
    """Batched experts for one environment: `start(scene, task_ids, keys)` plans a subtask (or `EXPLORE`),
    `act(state, scene, keys)` gives actions (N, 7)."""

    def __init__(self, env: E.PlayTableEnv, config: ExpertConfig = ExpertConfig()):
        self.env, self.config = env, config
        self.start = functools.partial(_START, env.furniture)
        self.act = functools.partial(_ACT, config)
        self.finished = _FINISHED

    def restart(self, old: ExpertState, new: ExpertState, mask) -> ExpertState:
        """Take the freshly planned `new` where `mask` is set, keep `old` elsewhere."""
        return jax.tree_util.tree_map(lambda a, b: jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), b, a),
                                      old, new)

    def replan(self, st: ExpertState, scene: E.SceneState, task_ids, key: jax.Array, mask: np.ndarray) -> ExpertState:
        """Plan `task_ids` afresh from the scene now in the worlds where `mask` (N,) is set (host-side)."""
        mask = np.array(mask, bool)  # a copy: the dispatched `where` must not see the caller's buffer change
        if not mask.any():
            return st
        fresh = self.start(scene, jnp.asarray(task_ids, jnp.int32), jax.random.split(key, len(mask)))
        return self.restart(st, fresh, jnp.asarray(mask))


def _plan_one(f: T.Furniture, scene: E.SceneState, task: jax.Array, key: jax.Array) -> ExpertState:
    planner = Planner(f)
    branches = [lambda s, k, fn=fn: fn(s, T.Predicates(f, s)) for fn in planner.branches()]
    branches.append(lambda s, k: planner.explore(s, k))
    plan, n = jax.lax.switch(task, branches, scene, key)
    z = jnp.zeros((), jnp.int32)
    return ExpertState(plan=plan, n=n, phase=z, t_phase=z, t_reached=z)


def _act_one(cfg: ExpertConfig, st: ExpertState, scene: E.SceneState, key: jax.Array):
    w = st.plan[jnp.minimum(st.phase, st.n - 1)]
    err = w[:3] - scene.tcp
    yaw_err = w[3] - scene.angles[2]
    cap = cfg.speed * w[7]
    # Steer the commanded target (privileged) onto the waypoint; judge arrival by the measured pose.
    tgt = scene.target
    a_pos = jnp.clip((w[:3] - tgt[:3]) / E.MAX_REL_POS, -cap, cap)
    a_orn = jnp.clip(jnp.stack([-tgt[5], -tgt[4], w[3] - tgt[3]]) / E.MAX_REL_ORN, -cap, cap)
    noise = cfg.noise * jax.random.normal(key, (6,))
    a = jnp.concatenate([jnp.clip(a_pos + noise[:3], -1, 1), jnp.clip(a_orn + noise[3:], -1, 1), w[4][None]])
    reached = (jnp.linalg.norm(err) < w[5]) & (jnp.abs(yaw_err) < 0.08)
    t_reached = jnp.where(reached, st.t_reached + 1, 0)
    done_phase = ((t_reached > w[6]) | (st.t_phase >= PHASE_TIMEOUT)) & (st.phase < st.n)
    phase = jnp.where(done_phase, st.phase + 1, st.phase)
    st = st.replace(phase=phase, t_phase=jnp.where(done_phase, 0, st.t_phase + 1),
                    t_reached=jnp.where(done_phase, 0, t_reached))
    return st, a


# Compiled once per process and batch shape: the furniture is an argument and the configuration a static one.
_START = jax.jit(lambda f, scene, tasks, keys: jax.vmap(functools.partial(_plan_one, f))(scene, tasks, keys))
_ACT = jax.jit(lambda cfg, st, scene, keys: jax.vmap(functools.partial(_act_one, cfg))(st, scene, keys),
               static_argnums=0)
_FINISHED = jax.jit(jax.vmap(lambda st: st.phase >= st.n))


@functools.lru_cache(maxsize=None)
def get_expert(env: E.PlayTableEnv, config: ExpertConfig = ExpertConfig()) -> ScriptedExpert:
    """The process-wide expert of an environment and configuration."""
    return ScriptedExpert(env, config)


def task_ids(names) -> np.ndarray:
    return np.array([T.task_id(n) for n in names], np.int32)
