"""The batched playtable environment: reset and step of N worlds under jit + vmap.

Control scheme (CALVIN-like relative actions, 25 Hz): an action is 7 numbers in [-1, 1]:
`a[0:3] * 0.02 m` moves the position target of the tool centre point (TCP), `a[3:6] * 0.05 rad` moves
the roll/pitch/yaw target (extrinsic x-y-z Euler angles of the gripper, identity = fingers pointing
down), and `a[6] > 0` opens the gripper, `<= 0` closes it. The target is kept between steps (a zero
action holds the pose, also under a load) and is held within 3 cm / 0.15 rad of the measured pose, so
pushing against something cannot wind it up. Position actuators on the gripper's own slide/hinge joints track the targets through
physics (`SUBSTEPS` MJX steps of `TIMESTEP`), so the gripper is compliant and pushes, presses and
grasps through contacts.

Observations: `robot_obs` (7,) = TCP xyz, Euler xyz (roll, pitch, yaw), gripper (+1 open, -1 closed);
`scene_obs` (24,) = slider, drawer, button, switch joint positions, lightbulb, LED (0/1), then
xyz + Euler xyz of the red, blue and pink blocks. Images come from `seer_jax.envs.render`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from seer_jax.envs import scene as S
from seer_jax.envs import tasks as T

MAX_REL_POS = 0.02  # m per step at |a| = 1
MAX_REL_ORN = 0.05  # rad per step at |a| = 1
MAX_LEAD_POS = 0.03  # m the target may lead the measured TCP
MAX_LEAD_ORN = 0.15  # rad
ROBOT_OBS_DIM = 7
SCENE_OBS_DIM = 24

# Initial-condition codes (one int row per world), built by `seer_jax.envs.symbolic`.
LOC_TABLE, LOC_DRAWER, LOC_SLIDER_LEFT, LOC_SLIDER_RIGHT, LOC_STACKED_TOP = 0, 1, 2, 3, 4
# Random start poses (`PlayTableEnv.reset(..., random_start=True)`): the TCP box (in front of the cabinet, so
# the fingers stay clear of its top board), the yaw range, and the clearance kept to everything the fingers
# collide with (blocks, drawer front and handle, door handle, button, switch knob, desk).
START_LO = np.array([-0.42, -0.26, 0.04])
START_HI = np.array([0.42, 0.10, 0.30])
START_YAW = 1.5  # rad
START_CLEARANCE = 0.01  # m
START_TRIES = 16  # candidate poses drawn per world; the first clear one is taken (home if none is)
FINGER_BELOW_TCP = 0.02  # m the fingertips hang below the TCP
FINGER_REACH = (0.053, 0.013, 0.011)  # m: the fingers' half extent along the gripper's x (open, closed) and y
# Desk slots for blocks that start on the table (x, y); three are drawn per world, then jittered.
TABLE_SLOTS = np.array([[-0.2, -0.19], [0.0, -0.19], [0.2, -0.19], [-0.2, -0.06], [0.0, -0.06], [0.2, -0.06]])


@struct.dataclass
class SceneState:
    """What detectors and experts read, for one world (or batched with a leading N axis)."""

    drawer: jax.Array
    slider: jax.Array
    button: jax.Array
    switch: jax.Array
    lights: jax.Array  # (2,) lightbulb, LED
    block_pos: jax.Array  # (3, 3)
    block_mat: jax.Array  # (3, 3, 3)
    tcp: jax.Array  # (3,)
    tcp_mat: jax.Array  # (3, 3)
    angles: jax.Array  # (3,) gripper roll, pitch, yaw joint values
    fingers: jax.Array  # (2,)
    grip: jax.Array  # () +1 open / -1 closed (last command)
    target: jax.Array  # (6,) commanded x, y, z, yaw, pitch, roll (privileged: not in robot_obs)


@struct.dataclass
class EnvState:
    data: mjx.Data
    target: jax.Array  # (6,) commanded x, y, z, yaw, pitch, roll
    grip: jax.Array  # () +1 open, -1 closed
    led: jax.Array  # () 0/1
    latched: jax.Array  # () bool: the button is held down (one toggle per press)
    t: jax.Array  # () control steps since reset


def euler_xyz(mat: jax.Array) -> jax.Array:
    """Extrinsic x-y-z Euler angles (roll, pitch, yaw) of a rotation matrix R = Rz Ry Rx."""
    pitch = jnp.arcsin(jnp.clip(-mat[2, 0], -1.0, 1.0))
    roll = jnp.arctan2(mat[2, 1], mat[2, 2])
    yaw = jnp.arctan2(mat[1, 0], mat[0, 0])
    return jnp.stack([roll, pitch, yaw])


def _yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)])


# On the CPU, XLA wedges (every thread asleep, the result never ready) when one vmapped MJX step covers
# more than about 20 worlds (seen with jax 0.10.2 on 2 cores at 32 worlds, fine at 20). Stepping the
# worlds in chunks (`lax.map` over vmapped chunks) avoids it at no cost; other backends vmap all at once.
CPU_CHUNK = 16


def _batched(fn):
    """vmap `fn` over worlds; on the CPU in chunks of CPU_CHUNK worlds."""
    if jax.default_backend() != "cpu":
        return jax.vmap(fn)

    def run(*args):
        n = jax.tree_util.tree_leaves(args)[0].shape[0]
        if n <= CPU_CHUNK:
            return jax.vmap(fn)(*args)
        chunks = -(-n // CPU_CHUNK)
        pad = chunks * CPU_CHUNK - n

        def split(x):
            x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x
            return x.reshape((chunks, CPU_CHUNK) + x.shape[1:])

        out = jax.lax.map(lambda a: jax.vmap(fn)(*a), jax.tree_util.tree_map(split, args))
        return jax.tree_util.tree_map(lambda x: x.reshape((chunks * CPU_CHUNK,) + x.shape[2:])[:n], out)

    return run


# Gripper joint targets' bounds: the TCP workspace, then yaw, pitch, roll.
_TARGET_LO = np.concatenate([S.WORKSPACE_LO, [-3.3, -0.8, -0.8]])
_TARGET_HI = np.concatenate([S.WORKSPACE_HI, [3.3, 0.8, 0.8]])


@struct.dataclass
class WorldParams:
    """What the compiled functions read of one variant, as arguments rather than constants. Every variant
    has the same model structure (`S.Layout`, array shapes), so all of them run one compiled reset, step,
    detector and expert per process and batch shape; a new layout costs no compilation."""

    mx: mjx.Model
    data0: mjx.Data
    furniture: T.Furniture
    lights: jax.Array  # (2, 3) where the lightbulb's and the LED's glow spheres sit when on
    layout: S.Layout = struct.field(pytree_node=False)


def _put_model(m: mujoco.MjModel) -> mjx.Model:
    """`mjx.put_model`, with the one static field that differs between layouts made equal: the bounding
    radii used only for height-field collisions (the panels beside the drawer change size with the layout;
    the scene has no height field), so that every variant's model has the same tree structure."""
    if m.nhfield:
        raise ValueError("the playtable scene is not expected to hold height fields")
    mx = mjx.put_model(m)
    impl = mx._impl
    return mx.replace(_impl=impl.replace(geom_rbound_hfield=np.zeros_like(impl.geom_rbound_hfield)))


class PlayTableEnv:
    """N worlds of one variant. Methods are pure; `reset`/`step`/`observe` are jit-compiled and batched, and
    the compiled code is shared by every variant (`WorldParams`)."""

    def __init__(self, variant: str = "A"):
        self.variant = S.get_variant(variant)
        self.model = S.build_model(self.variant)
        self.layout = S.Layout.of(self.model)
        self.furniture = T.Furniture.of(self.variant)
        lights = S.light_positions(self.variant)
        self.params = WorldParams(mx=_put_model(self.model), data0=mjx.make_data(self.model), furniture=self.furniture,
                                  lights=jnp.asarray(np.stack([lights["lightbulb"], lights["led"]]), jnp.float32),
                                  layout=self.layout)
        self.step = functools.partial(_STEP, self.params)
        self.scene_state = functools.partial(_SCENE, self.layout)
        self.observe = functools.partial(_OBSERVE, self.layout)
        self.success_all = functools.partial(_SUCCESS_ALL, self.furniture)
        self.finite = _FINITE

    def reset(self, keys: jax.Array, codes: jax.Array, random_start=False) -> EnvState:
        """N worlds from keys (N,) and initial-condition rows `codes` (N, 8) (`seer_jax.envs.symbolic.encode`).

        The gripper starts open within 3 cm of `scene.HOME`; `random_start` (a bool, or (N,) bools) starts
        it instead at a random pose of `START_LO`..`START_HI` with a random yaw, open or closed (each with
        probability 1/2), where its fingers clear every object they collide with by `START_CLEARANCE`.
        """
        n = keys.shape[0]
        mask = jnp.broadcast_to(jnp.asarray(random_start, bool), (n,))
        return _RESET(self.params, keys, codes, mask)

    def cpu_data(self, state: EnvState, i: int, d: mujoco.MjData | None = None) -> mujoco.MjData:
        """World `i` of a batched state as a CPU `mujoco.MjData` (positions only, kinematics done)."""
        d = mujoco.MjData(self.model) if d is None else d
        d.qpos[:] = np.asarray(state.data.qpos[i])
        d.mocap_pos[:] = np.asarray(state.data.mocap_pos[i])
        mujoco.mj_kinematics(self.model, d)
        return d


# ---------------------------------------------------------------------- reset
def _reset_one(p: WorldParams, key: jax.Array, codes: jax.Array, random_start: jax.Array) -> EnvState:
    """One world from an initial-condition row `codes` (see `seer_jax.envs.symbolic.encode`)."""
    L, f = p.layout, p.furniture
    k = jax.random.split(key, 8)
    loc = codes[:3]
    drawer_open, door_right, bulb_on, led_on = codes[3], codes[4], codes[5], codes[6]
    qpos = jnp.asarray(p.mx.qpos0, jnp.float32)
    # Articulations.
    drawer_q = jnp.where(drawer_open > 0, jax.random.uniform(k[0], (), minval=0.15, maxval=0.17),
                         jax.random.uniform(k[0], (), minval=0.0, maxval=0.01))
    slider_q = jnp.where(door_right > 0, jax.random.uniform(k[1], (), minval=0.265, maxval=0.28),
                         jax.random.uniform(k[1], (), minval=0.0, maxval=0.015))
    switch_q = jnp.where(bulb_on > 0, jax.random.uniform(k[2], (), minval=0.045, maxval=0.06),
                         jax.random.uniform(k[2], (), minval=0.0, maxval=0.015))
    qpos = qpos.at[L.drawer].set(drawer_q).at[L.slider].set(slider_q).at[L.switch].set(switch_q)
    qpos = qpos.at[L.button].set(0.0)
    # Blocks.
    slots = jnp.asarray(TABLE_SLOTS)[jax.random.permutation(k[3], len(TABLE_SLOTS))[:3]]
    slots = slots + jax.random.uniform(k[4], (3, 2), minval=-0.015, maxval=0.015)
    yaws = jax.random.uniform(k[5], (3,), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
    jit_xy = jax.random.uniform(k[6], (3, 2), minval=-0.01, maxval=0.01)
    half = T.HALF
    drawer_y = f.drawer_y - drawer_q
    drawer_yaw = yaws * 0.15
    # A block in the drawer keeps its yawed footprint 2 mm clear of the side walls: unclamped, the outer
    # blocks started up to 8 mm inside a wall, were shot out spinning, and could drive the simulation to NaN.
    reach = jnp.abs(jnp.cos(drawer_yaw)) * half[:, 0] + jnp.abs(jnp.sin(drawer_yaw)) * half[:, 1]
    room = S.DRAWER_INNER_HALF_W - 0.002 - reach
    drawer_dx = jnp.clip((jnp.arange(3) - 1) * 0.07 + jit_xy[:, 0], -room, room)
    partner = codes[7]
    pos = []
    for i in range(3):
        h = half[i, 2]
        table = jnp.array([slots[i, 0], slots[i, 1], h])
        drawer = jnp.array([f.drawer_x + drawer_dx[i], drawer_y + jit_xy[i, 1] * 0.5,
                            S.DRAWER_FLOOR_Z + 0.002 + h])
        sl = jnp.array([f.cabinet_x - 0.14 + jit_xy[i, 0], f.cabinet_y + jit_xy[i, 1], S.SHELF_Z + h])
        sr = sl.at[0].add(0.28)
        pos.append(jnp.select([loc[i] == LOC_DRAWER, loc[i] == LOC_SLIDER_LEFT, loc[i] == LOC_SLIDER_RIGHT],
                              [drawer, sl, sr], table))
    pos = jnp.stack(pos)
    # A stacked block goes on top of its partner (which sits on the table).
    base = pos[partner]
    for i in range(3):
        stacked = jnp.array([base[0], base[1], base[2] + half[partner, 2] + half[i, 2] + 0.001])
        pos = pos.at[i].set(jnp.where(loc[i] == LOC_STACKED_TOP, stacked, pos[i]))
    in_shelf = (loc == LOC_SLIDER_LEFT) | (loc == LOC_SLIDER_RIGHT)
    in_drawer = loc == LOC_DRAWER
    yaw = jnp.where(in_shelf, jnp.pi / 2 + yaws * 0.15, jnp.where(in_drawer, drawer_yaw, yaws))
    yaw = jnp.where(loc == LOC_STACKED_TOP, yaw[partner] + yaws * 0.2, yaw)
    for i in range(3):
        a = L.block_qpos[i]
        qpos = qpos.at[a:a + 3].set(pos[i]).at[a + 3:a + 7].set(_yaw_quat(yaw[i]))
    # Gripper near home and open, or (random_start) at a random collision-free pose, open or closed.
    g = jnp.asarray(S.HOME) + jax.random.uniform(k[7], (3,), minval=-0.03, maxval=0.03)
    gyaw = jax.random.uniform(jax.random.fold_in(key, 1), (), minval=-0.3, maxval=0.3)
    rg, ryaw, rgrip = _random_pose(p, jax.random.fold_in(key, 2), pos, yaw, drawer_q, switch_q, slider_q, g, gyaw)
    g, gyaw = jnp.where(random_start, rg, g), jnp.where(random_start, ryaw, gyaw)
    grip = jnp.where(random_start, rgrip, 1.0)
    qpos = qpos.at[_gripper_q(L)].set(jnp.concatenate([g, jnp.array([gyaw, 0.0, 0.0])]))
    qpos = qpos.at[_finger_q(L)].set(jnp.where(grip > 0, S.FINGER_RANGE[1], S.FINGER_RANGE[0]))
    d = p.data0.replace(qpos=qpos, qvel=jnp.zeros_like(p.data0.qvel))
    d = d.replace(ctrl=_ctrl(qpos[_gripper_q(L)], grip))
    state = EnvState(data=d, target=qpos[_gripper_q(L)], grip=grip, led=(led_on > 0).astype(jnp.float32),
                     latched=jnp.array(False), t=jnp.array(0, jnp.int32))
    state = state.replace(data=_place_lights(p, state.data, bulb_on > 0, led_on > 0))
    return state.replace(data=mjx.kinematics(p.mx, state.data))


def _finger_obstacles(f: T.Furniture, block_pos, block_yaw, drawer_q, switch_q, slider_q):
    """(centre xy (M, 2), half extents xy (M, 2), top z (M,)) of what the fingers collide with, as boxes
    aligned with the world axes (yawed blocks by their bounding boxes)."""
    c, s_ = jnp.abs(jnp.cos(block_yaw)), jnp.abs(jnp.sin(block_yaw))
    half = T.HALF
    block_half = jnp.stack([c * half[:, 0] + s_ * half[:, 1], s_ * half[:, 0] + c * half[:, 1]], axis=1)
    front = f.drawer_y - drawer_q - f.drawer_depth / 2  # the drawer front's outer face
    fixed = [  # centre x, centre y, half x, half y, top z
        (f.button_xy[0], f.button_xy[1], 0.024, 0.024, 0.036),
        (f.switch_xy[0] + switch_q, f.switch_xy[1], 0.012, 0.02, 0.052),
        (f.drawer_x, front - 0.018, S.DRAWER_HALF_W + 0.004, 0.030, 0.08),
        (f.door_x0 + slider_q, S.CAB_FRONT_Y - 0.041, 0.006, 0.006, S.SHELF_Z + 0.115),
    ]
    rows = jnp.stack([jnp.stack([jnp.asarray(x, jnp.float32) for x in r]) for r in fixed])
    centre = jnp.concatenate([block_pos[:, :2], rows[:, :2]])
    halves = jnp.concatenate([block_half, rows[:, 2:4]])
    top = jnp.concatenate([block_pos[:, 2] + half[:, 2], rows[:, 4]])
    return centre, halves, top


def _random_pose(p: WorldParams, key, block_pos, block_yaw, drawer_q, switch_q, slider_q, home, home_yaw):
    """(TCP xyz, yaw, grip) of a random start whose fingers clear every obstacle (see `reset`)."""
    k1, k2, k3 = jax.random.split(key, 3)
    tcp = jax.random.uniform(k1, (START_TRIES, 3), minval=START_LO, maxval=START_HI)
    yaw = jax.random.uniform(k2, (START_TRIES,), minval=-START_YAW, maxval=START_YAW)
    grip = jnp.where(jax.random.bernoulli(k3, 0.5, (START_TRIES,)), 1.0, -1.0)
    ax = jnp.where(grip > 0, FINGER_REACH[0], FINGER_REACH[1])
    ay = FINGER_REACH[2]
    c, s_ = jnp.abs(jnp.cos(yaw)), jnp.abs(jnp.sin(yaw))
    reach = jnp.stack([c * ax + s_ * ay, s_ * ax + c * ay], axis=1)  # (C, 2) the fingers' bounding box
    centre, halves, top = _finger_obstacles(p.furniture, block_pos, block_yaw, drawer_q, switch_q, slider_q)
    gap = jnp.abs(tcp[:, None, :2] - centre[None]) - reach[:, None] - halves[None]  # (C, M, 2)
    apart = jnp.any(gap > START_CLEARANCE, axis=-1)
    above = tcp[:, None, 2] - FINGER_BELOW_TCP > top[None] + START_CLEARANCE
    clear = jnp.all(apart | above, axis=1)
    i = jnp.argmax(clear)
    ok = clear[i]
    return (jnp.where(ok, tcp[i], home), jnp.where(ok, yaw[i], home_yaw), jnp.where(ok, grip[i], 1.0))


def _ctrl(gq: jax.Array, grip: jax.Array) -> jax.Array:
    """Actuator targets: gripper joints (x, y, z, yaw, pitch, roll), then both fingers."""
    finger = jnp.where(grip > 0, S.FINGER_RANGE[1], S.FINGER_RANGE[0])
    return jnp.concatenate([gq, jnp.stack([finger, finger])])


def _place_lights(p: WorldParams, d: mjx.Data, bulb_on, led_on) -> mjx.Data:
    L = p.layout
    hidden = jnp.asarray(S.HIDDEN)
    mp = d.mocap_pos
    mp = mp.at[L.mocap_lightbulb].set(jnp.where(bulb_on, p.lights[0], hidden))
    mp = mp.at[L.mocap_led].set(jnp.where(led_on, p.lights[1], hidden))
    return d.replace(mocap_pos=mp)


# ---------------------------------------------------------------------- step
def _step_one(p: WorldParams, state: EnvState, action: jax.Array) -> EnvState:
    L = p.layout
    a = jnp.clip(action.astype(jnp.float32), -1.0, 1.0)
    q = state.data.qpos
    gq = q[_gripper_q(L)]  # x y z yaw pitch roll
    delta = jnp.concatenate([a[:3] * MAX_REL_POS, a[5:2:-1] * MAX_REL_ORN])  # to x y z yaw pitch roll
    lead = jnp.array([MAX_LEAD_POS] * 3 + [MAX_LEAD_ORN] * 3)
    target = jnp.clip(state.target + delta, gq - lead, gq + lead)
    target = jnp.clip(target, jnp.asarray(_TARGET_LO), jnp.asarray(_TARGET_HI))
    grip = jnp.where(a[6] > 0, 1.0, -1.0)
    d = state.data.replace(ctrl=_ctrl(target, grip))

    def body(d, _):
        return mjx.step(p.mx, d), None

    d, _ = jax.lax.scan(body, d, None, length=S.SUBSTEPS)
    button = d.qpos[L.button]
    pressed = button < T.BUTTON_PRESSED
    led = jnp.where(pressed & ~state.latched, 1.0 - state.led, state.led)
    latched = jnp.where(pressed, True, jnp.where(button > 0.5 * T.BUTTON_PRESSED, False, state.latched))
    d = _place_lights(p, d, d.qpos[L.switch] > T.SWITCH_ON, led > 0.5)
    return EnvState(data=d, target=target, grip=grip, led=led, latched=latched, t=state.t + 1)


# ---------------------------------------------------------------------- reading the state
def _finite_one(state: EnvState) -> jax.Array:
    """False where the simulation diverged (a non-finite position or velocity)."""
    return jnp.isfinite(state.data.qpos).all() & jnp.isfinite(state.data.qvel).all()


def _scene_one(L: S.Layout, state: EnvState) -> SceneState:
    d = state.data
    q = d.qpos
    gq = q[_gripper_q(L)]
    bb = np.array(L.block_body)
    return SceneState(
        drawer=q[L.drawer], slider=q[L.slider], button=q[L.button], switch=q[L.switch],
        lights=jnp.stack([(q[L.switch] > T.SWITCH_ON).astype(jnp.float32), state.led]),
        block_pos=d.xpos[bb], block_mat=d.xmat[bb].reshape(3, 3, 3),
        tcp=gq[:3], tcp_mat=d.xmat[L.gripper_body].reshape(3, 3),
        angles=jnp.stack([gq[5], gq[4], gq[3]]), fingers=q[_finger_q(L)], grip=state.grip, target=state.target,
    )


def _observe_one(L: S.Layout, state: EnvState) -> tuple[jax.Array, jax.Array]:
    """(robot_obs (7,), scene_obs (24,)) float32."""
    s = _scene_one(L, state)
    robot = jnp.concatenate([s.tcp, s.angles, s.grip[None]])
    blocks = [jnp.concatenate([s.block_pos[i], euler_xyz(s.block_mat[i])]) for i in range(3)]
    scene = jnp.concatenate([jnp.stack([s.slider, s.drawer, s.button, s.switch]), s.lights] + blocks)
    return robot.astype(jnp.float32), scene.astype(jnp.float32)


def _gripper_q(L: S.Layout) -> np.ndarray:
    return np.array(L.gripper_qpos)


def _finger_q(L: S.Layout) -> np.ndarray:
    return np.array(L.finger_qpos)


_RESET = jax.jit(lambda p, keys, codes, mask: jax.vmap(functools.partial(_reset_one, p))(keys, codes, mask))
_STEP = jax.jit(lambda p, state, action: _batched(functools.partial(_step_one, p))(state, action))
_SCENE = jax.jit(lambda L, state: jax.vmap(functools.partial(_scene_one, L))(state), static_argnums=0)
_OBSERVE = jax.jit(lambda L, state: jax.vmap(functools.partial(_observe_one, L))(state), static_argnums=0)
_SUCCESS_ALL = jax.jit(lambda f, start, now: jax.vmap(T.make_success_all(f))(start, now))
_FINITE = jax.jit(jax.vmap(_finite_one))


@functools.lru_cache(maxsize=None)
def get_env(variant: str) -> PlayTableEnv:
    """The process-wide environment of a variant (its model and `WorldParams` are built once)."""
    return PlayTableEnv(variant)
