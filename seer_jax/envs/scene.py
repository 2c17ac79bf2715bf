"""The playtable scene: MJCF written in Python from primitive geoms, one model per variant.

Layout (metres; the robot stands at -y and looks toward +y, so "left" is -x):

    desk        top surface z = 0 (a collision plane), x in [-0.5, 0.5], y in [-0.30, 0.36]
    cabinet     on the back of the desk: a drawer below (slide joint, opens toward -y), a shelf above it
                behind a sliding door (slide joint along x), a top board; the lightbulb sits on top
    button      a spring-loaded cap on the desk (slide joint along z); each press toggles the LED
    switch      a knob on a rail on the desk (slide joint along x); the lightbulb is on while the knob
                is in the +x half of its travel
    blocks      red, blue and pink boxes of different shapes (free joints)
    gripper     one body with three slide and three hinge joints (x, y, z, then yaw, pitch, roll), driven
                by position actuators, and two finger bodies on slide joints: a shallow tree (depth 2),
                which MJX steps fast on CPU and GPU (a deep 7-link arm chain costs far more per step)

Only the fingers and the objects collide, by contype/conaffinity bits: blocks have contype 1 and
fingers contype 2; a geom's conaffinity says what touches it: 1 = blocks (drawer box, shelf, cabinet
walls, door), 2 = fingers (handles, button cap, switch knob), 3 = both (desk, drawer front, blocks).
Every candidate pair is collided (no sphere broadphase: big static boxes would crowd out the small
finger-block pairs) and the `max_contact_points` deepest contacts enter the solver. Lights are emissive spheres on
mocap bodies moved into view when on, so every renderer shows them from `Data` alone.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

import mujoco
import numpy as np

BLOCKS = ("red", "blue", "pink")
BLOCK_RGBA = {"red": (0.85, 0.08, 0.08, 1), "blue": (0.08, 0.22, 0.9, 1), "pink": (0.95, 0.45, 0.78, 1)}
# Full box extents (x, y, z) in the block's frame; the gripper grasps across the shorter of x/y.
BLOCK_SIZE = {"red": (0.065, 0.035, 0.035), "blue": (0.045, 0.045, 0.045), "pink": (0.07, 0.04, 0.03)}
BLOCK_MASS = {"red": 0.06, "blue": 0.07, "pink": 0.06}

TIMESTEP = 0.008  # physics step (s)
SUBSTEPS = 5  # physics steps per control step: 25 Hz control
DRAWER_RANGE = (0.0, 0.17)  # open toward -y
SLIDER_RANGE = (0.0, 0.28)  # door position along +x from its left stop
BUTTON_RANGE = (-0.012, 0.0)
SWITCH_RANGE = (0.0, 0.06)
FINGER_RANGE = (0.0, 0.04)  # each finger's travel from the centre; 0.08 m opening
WORKSPACE_LO = np.array([-0.48, -0.32, 0.015])  # TCP bounds
WORKSPACE_HI = np.array([0.48, 0.40, 0.42])
HOME = np.array([0.0, -0.12, 0.25])  # TCP start position

# Cabinet geometry relative to the cabinet origin (x centre, front face y, floor z = 0).
CAB_HALF_W = 0.28
CAB_FRONT_Y = 0.20
CAB_DEPTH = 0.16
SHELF_Z = 0.095  # top of the shelf board (the floor of the slider compartment)
TOP_Z = 0.31  # underside of the top board
DRAWER_HALF_W = 0.12
DRAWER_WALL = 0.005  # half-thickness of the drawer's side walls
DRAWER_INNER_HALF_W = DRAWER_HALF_W - 2 * DRAWER_WALL  # from the centre to a side wall's inner face
DRAWER_FLOOR_Z = 0.015  # top of the drawer floor
DOOR_HALF_W = 0.14


@dataclass(frozen=True)
class Variant:
    """One of the four scenes (CALVIN's environments A-D): colours and furniture positions differ."""

    name: str
    desk_rgb: tuple[float, float, float]
    cabinet_rgb: tuple[float, float, float]
    handle_rgb: tuple[float, float, float]
    floor_rgb: tuple[float, float, float]
    cabinet_x: float  # cabinet centre
    drawer_dx: float  # drawer centre relative to the cabinet centre
    button_xy: tuple[float, float]
    switch_xy: tuple[float, float]

    @property
    def drawer_x(self) -> float:
        return self.cabinet_x + self.drawer_dx


VARIANTS: dict[str, Variant] = {
    "A": Variant("A", (0.72, 0.56, 0.38), (0.93, 0.91, 0.86), (0.25, 0.25, 0.28), (0.35, 0.36, 0.40),
                 cabinet_x=0.05, drawer_dx=-0.10, button_xy=(0.38, -0.02), switch_xy=(-0.42, -0.02)),
    "B": Variant("B", (0.55, 0.56, 0.60), (0.40, 0.28, 0.18), (0.85, 0.75, 0.30), (0.30, 0.25, 0.22),
                 cabinet_x=-0.05, drawer_dx=0.10, button_xy=(-0.40, -0.04), switch_xy=(0.38, -0.05)),
    "C": Variant("C", (0.42, 0.28, 0.18), (0.55, 0.70, 0.75), (0.90, 0.90, 0.92), (0.45, 0.45, 0.42),
                 cabinet_x=0.10, drawer_dx=0.05, button_xy=(-0.36, 0.06), switch_xy=(0.42, 0.04)),
    "D": Variant("D", (0.86, 0.84, 0.78), (0.30, 0.45, 0.32), (0.70, 0.30, 0.20), (0.25, 0.30, 0.38),
                 cabinet_x=-0.08, drawer_dx=-0.05, button_xy=(0.40, 0.05), switch_xy=(-0.38, 0.06)),
}

# Hidden position of a light's glow sphere when the light is off (below the desk, out of both views).
HIDDEN = np.array([0.0, 0.0, -2.0])


# Randomised layouts ("R0", "R1", ...: `random_variant`), for training data with more layout variety than A-C.
# Each draws the furniture from these ranges, which hold A-D's values, and four uniform colours.
RANDOM_PREFIX = "R"
RANDOM_CABINET_X = (-0.12, 0.12)
RANDOM_DRAWER_DX = (-0.12, 0.12)  # the drawer stays inside the cabinet (CAB_HALF_W - DRAWER_HALF_W = 0.16)
RANDOM_BUTTON_ABS_X = (0.34, 0.42)  # on the desk beside the blocks' slots, one on each side
RANDOM_SWITCH_ABS_X = (0.36, 0.42)  # the knob travels SWITCH_RANGE toward +x, within the workspace
RANDOM_Y = (-0.05, 0.07)
RANDOM_RGB = (0.1, 0.95)
RANDOM_COLOURING = "c"  # R<seed>c<k>: layout R<seed>'s furniture in its k-th other colouring
COLOUR_FIELDS = ("desk_rgb", "cabinet_rgb", "handle_rgb", "floor_rgb")


def random_variant(seed: int, colouring: int = 0) -> Variant:
    """Layout `R<seed>`: cabinet and drawer positions, the button's side (the switch takes the other) and
    both positions, and the desk, cabinet, handle and floor colours, drawn from the RANDOM_* ranges.
    `colouring` k >= 1 gives `R<seed>c<k>`: the same furniture positions in colours drawn from a stream of
    their own, so that a data set can hold one layout in several colourings (its colours then tell nothing of
    where its furniture stands)."""
    if seed < 0 or colouring < 0:
        raise ValueError(f"a random layout's seed and colouring must be >= 0, got {seed} and {colouring}")
    rng = np.random.default_rng([0x5EE5, seed])
    u = lambda lo_hi: float(rng.uniform(*lo_hi))
    rgb = lambda: tuple(float(c) for c in rng.uniform(*RANDOM_RGB, size=3))
    side = 1.0 if rng.random() < 0.5 else -1.0
    v = Variant(f"{RANDOM_PREFIX}{seed}", rgb(), rgb(), rgb(), rgb(), cabinet_x=u(RANDOM_CABINET_X),
                drawer_dx=u(RANDOM_DRAWER_DX), button_xy=(side * u(RANDOM_BUTTON_ABS_X), u(RANDOM_Y)),
                switch_xy=(-side * u(RANDOM_SWITCH_ABS_X), u(RANDOM_Y)))
    if not colouring:
        return v
    paint = np.random.default_rng([0xC010, seed, colouring]).uniform(*RANDOM_RGB, size=(len(COLOUR_FIELDS), 3))
    return dataclasses.replace(v, name=f"{v.name}{RANDOM_COLOURING}{colouring}",
                               **{f: tuple(float(c) for c in row) for f, row in zip(COLOUR_FIELDS, paint)})


_RANDOM_NAME = re.compile(rf"{RANDOM_PREFIX}(\d+)(?:{RANDOM_COLOURING}([1-9]\d*))?")


def get_variant(name: str) -> Variant:
    """A named variant (A-D), a random layout `R<seed>` or one of its colourings `R<seed>c<k>` (k >= 1)."""
    if name in VARIANTS:
        return VARIANTS[name]
    m = _RANDOM_NAME.fullmatch(name)
    if m:
        return random_variant(int(m[1]), int(m[2] or 0))
    raise ValueError(f"unknown playtable variant {name!r}; expected one of {sorted(VARIANTS)}, a random layout "
                     f"{RANDOM_PREFIX}<seed> (R0, R1, ...) or one of its colourings {RANDOM_PREFIX}<seed>"
                     f"{RANDOM_COLOURING}<k> (R0c1, ...)")


def expand_variants(spec: str) -> list[str]:
    """Comma-separated variant names, where `R<a>-R<b>` stands for the random layouts R<a> .. R<b> and
    `R<a>c<k>-R<b>c<k>` for their k-th colourings; each name is checked (`get_variant`)."""
    names = []
    for part in (p.strip() for p in spec.split(",")):
        lo, dash, hi = part.partition("-")
        if dash:
            a, b = _RANDOM_NAME.fullmatch(lo), _RANDOM_NAME.fullmatch(hi)
            if not (a and b and a[2] == b[2] and int(a[1]) <= int(b[1])):
                raise ValueError(f"variant range {part!r} must look like R0-R7 or R0c1-R7c1")
            suffix = f"{RANDOM_COLOURING}{a[2]}" if a[2] else ""
            names += [f"{RANDOM_PREFIX}{i}{suffix}" for i in range(int(a[1]), int(b[1]) + 1)]
        elif part:
            get_variant(part)
            names.append(part)
    if not names:
        raise ValueError(f"no variants in {spec!r}")
    return list(dict.fromkeys(names))


def _f(*xs) -> str:
    return " ".join(f"{x:.5g}" for x in xs)


def _box(name, pos, half, rgb, contype=0, conaffinity=0, alpha=1.0, extra=""):
    return (f'<geom name="{name}" type="box" pos="{_f(*pos)}" size="{_f(*half)}" rgba="{_f(*rgb, alpha)}" '
            f'contype="{contype}" conaffinity="{conaffinity}" {extra}/>')


def light_positions(v: Variant) -> dict[str, np.ndarray]:
    """Where each light's glow sphere sits when on."""
    return {
        "lightbulb": np.array([v.cabinet_x + CAB_HALF_W - 0.06, CAB_FRONT_Y + 0.07, TOP_Z + 0.015 + 0.035]),
        "led": np.array([v.button_xy[0], v.button_xy[1] + 0.06, 0.012]),
    }


def build_mjcf(v: Variant) -> str:
    """The MJCF text of a variant."""
    cx, fy = v.cabinet_x, CAB_FRONT_Y
    by = fy + CAB_DEPTH  # cabinet back
    cy = fy + CAB_DEPTH / 2
    cab, hnd = v.cabinet_rgb, v.handle_rgb
    dx = v.drawer_x
    lights = light_positions(v)
    g = []  # world geoms
    # Desk: a collision plane (visual extent = the desk top) plus a visual slab and legs.
    g.append(f'<geom name="desk" type="plane" pos="0 0.03 0" size="0.5 0.33 0.01" rgba="{_f(*v.desk_rgb, 1)}" '
             'contype="0" conaffinity="3" friction="0.8 0.005 0.0001"/>')
    g.append(_box("desk_slab", (0, 0.03, -0.03), (0.5, 0.33, 0.0299), np.array(v.desk_rgb) * 0.8))
    g.append(f'<geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="{_f(*v.floor_rgb, 1)}" '
             'contype="0" conaffinity="0"/>')
    # Cabinet shell. The shelf board is the floor of the slider compartment; its front edge meets fingers.
    g.append(_box("cab_left", (cx - CAB_HALF_W - 0.01, cy, TOP_Z / 2 + 0.008), (0.01, CAB_DEPTH / 2, TOP_Z / 2 + 0.008), cab, 0, 1))
    g.append(_box("cab_right", (cx + CAB_HALF_W + 0.01, cy, TOP_Z / 2 + 0.008), (0.01, CAB_DEPTH / 2, TOP_Z / 2 + 0.008), cab, 0, 1))
    g.append(_box("cab_back", (cx, by + 0.01, TOP_Z / 2 + 0.008), (CAB_HALF_W + 0.02, 0.01, TOP_Z / 2 + 0.008), cab))
    g.append(_box("cab_top", (cx, cy, TOP_Z + 0.008), (CAB_HALF_W + 0.02, CAB_DEPTH / 2 + 0.01, 0.008), cab, 0, 3))
    g.append(_box("shelf", (cx, cy, SHELF_Z - 0.008), (CAB_HALF_W, CAB_DEPTH / 2, 0.008), np.array(cab) * 0.9, 0, 1))
    # Lower front panels beside the drawer opening (visual) and the drawer cavity's ceiling.
    lw = (dx - DRAWER_HALF_W - 0.005) - (cx - CAB_HALF_W)
    rw = (cx + CAB_HALF_W) - (dx + DRAWER_HALF_W + 0.005)
    if lw > 0:
        g.append(_box("panel_l", (cx - CAB_HALF_W + lw / 2, fy + 0.005, SHELF_Z / 2), (lw / 2, 0.005, SHELF_Z / 2 - 0.008), np.array(cab) * 0.95))
    if rw > 0:
        g.append(_box("panel_r", (cx + CAB_HALF_W - rw / 2, fy + 0.005, SHELF_Z / 2), (rw / 2, 0.005, SHELF_Z / 2 - 0.008), np.array(cab) * 0.95))
    # Door rail (visual) above the compartment opening.
    g.append(_box("rail", (cx, fy - 0.012, TOP_Z - 0.006), (CAB_HALF_W, 0.004, 0.006), (0.2, 0.2, 0.2)))
    # Lightbulb: a grey bulb (off) on a socket on the cabinet top; the glow sphere covers it when on.
    lb = lights["lightbulb"]
    g.append(f'<geom name="bulb_socket" type="cylinder" pos="{_f(lb[0], lb[1], TOP_Z + 0.026)}" size="0.018 0.01" rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>')
    g.append(f'<geom name="bulb_off" type="sphere" pos="{_f(*lb)}" size="0.028" rgba="0.55 0.55 0.5 1" contype="0" conaffinity="0"/>')
    # Button housing and LED housing.
    bx, byy = v.button_xy
    g.append(f'<geom name="button_base" type="cylinder" pos="{_f(bx, byy, 0.006)}" size="0.035 0.006" rgba="0.15 0.15 0.15 1" contype="0" conaffinity="0"/>')
    led = lights["led"]
    g.append(f'<geom name="led_off" type="sphere" pos="{_f(*led)}" size="0.012" rgba="0.1 0.25 0.1 1" contype="0" conaffinity="0"/>')
    # Switch rail.
    sx, sy = v.switch_xy
    g.append(_box("switch_rail", (sx + SWITCH_RANGE[1] / 2, sy, 0.006), (SWITCH_RANGE[1] / 2 + 0.03, 0.025, 0.006), (0.15, 0.15, 0.15)))
    # Robot base (visual only, it stands in front of the desk).
    g.append('<geom name="robot_base" type="cylinder" pos="0 -0.42 -0.1" size="0.07 0.1" rgba="0.9 0.9 0.92 1" contype="0" conaffinity="0"/>')

    # Drawer: floor, walls and a front with a bar handle (hooked by the fingers to open).
    dd = CAB_DEPTH - 0.01
    dyc = fy + dd / 2  # drawer centre (closed)
    drawer = f"""
    <body name="drawer" pos="{_f(dx, dyc, 0)}">
      <joint name="drawer" type="slide" axis="0 -1 0" range="{_f(*DRAWER_RANGE)}" damping="6" armature="0.5"/>
      {_box("drawer_floor", (0, 0, DRAWER_FLOOR_Z / 2 + 0.002), (DRAWER_HALF_W, dd / 2, DRAWER_FLOOR_Z / 2), np.array(cab) * 0.8, 0, 1)}
      {_box("drawer_front", (0, -dd / 2 + 0.006, 0.042), (DRAWER_HALF_W + 0.004, 0.006, 0.038), cab, 0, 3)}
      {_box("drawer_back", (0, dd / 2 - 0.005, 0.035), (DRAWER_HALF_W, 0.005, 0.03), np.array(cab) * 0.8, 0, 1)}
      {_box("drawer_left", (-DRAWER_HALF_W + DRAWER_WALL, 0, 0.035), (DRAWER_WALL, dd / 2, 0.03), np.array(cab) * 0.8, 0, 1)}
      {_box("drawer_right", (DRAWER_HALF_W - DRAWER_WALL, 0, 0.035), (DRAWER_WALL, dd / 2, 0.03), np.array(cab) * 0.8, 0, 1)}
      {_box("drawer_handle", (0, -dd / 2 - 0.042, 0.05), (0.06, 0.006, 0.008), hnd, 0, 2)}
      {_box("drawer_post_l", (-0.055, -dd / 2 - 0.02, 0.05), (0.005, 0.02, 0.006), hnd)}
      {_box("drawer_post_r", (0.055, -dd / 2 - 0.02, 0.05), (0.005, 0.02, 0.006), hnd)}
    </body>"""
    # Sliding door in front of the shelf compartment, with a vertical handle bar.
    door_h = (TOP_Z - SHELF_Z) / 2
    door = f"""
    <body name="slider" pos="{_f(cx - CAB_HALF_W + DOOR_HALF_W, fy - 0.006, SHELF_Z + door_h)}">
      <joint name="slider" type="slide" axis="1 0 0" range="{_f(*SLIDER_RANGE)}" damping="6" armature="0.5"/>
      {_box("door", (0, 0, 0), (DOOR_HALF_W, 0.004, door_h - 0.004), 0.55 * np.array(cab) + 0.45 * np.array(hnd), 0, 1)}
      {_box("door_handle", (0, -0.035, -door_h + 0.07), (0.006, 0.006, 0.045), hnd, 0, 2)}
      {_box("door_post_b", (0, -0.02, -door_h + 0.03), (0.005, 0.016, 0.005), hnd)}
      {_box("door_post_t", (0, -0.02, -door_h + 0.11), (0.005, 0.016, 0.005), hnd)}
    </body>"""
    button = f"""
    <body name="button" pos="{_f(bx, byy, 0.024)}">
      <joint name="button" type="slide" axis="0 0 1" range="{_f(*BUTTON_RANGE)}" stiffness="150" damping="2" armature="0.05"/>
      <geom name="button_cap" type="box" size="0.024 0.024 0.012" rgba="0.93 0.93 0.9 1" contype="0" conaffinity="2"/>
    </body>"""
    switch = f"""
    <body name="switch" pos="{_f(sx, sy, 0.032)}">
      <joint name="switch" type="slide" axis="1 0 0" range="{_f(*SWITCH_RANGE)}" damping="4" armature="0.2"/>
      <geom name="switch_knob" type="box" size="0.012 0.02 0.02" rgba="{_f(*hnd, 1)}" contype="0" conaffinity="2"/>
      <geom name="switch_stem" type="box" pos="0 0 -0.016" size="0.006 0.01 0.006" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>
    </body>"""
    blocks = []
    for name in BLOCKS:
        half = np.array(BLOCK_SIZE[name]) / 2
        blocks.append(f"""
    <body name="{name}_block" pos="0 0 {half[2]:.4f}">
      <freejoint name="{name}_block"/>
      <geom name="{name}_block" type="box" size="{_f(*half)}" mass="{BLOCK_MASS[name]}" rgba="{_f(*BLOCK_RGBA[name])}"
            contype="1" conaffinity="3" friction="1.0 0.005 0.0001" condim="3"/>
    </body>""")
    glow = f"""
    <body name="lightbulb_glow" mocap="true" pos="{_f(*HIDDEN)}">
      <geom name="lightbulb_glow" type="sphere" size="0.032" material="glow_yellow" contype="0" conaffinity="0"/>
    </body>
    <body name="led_glow" mocap="true" pos="{_f(*HIDDEN)}">
      <geom name="led_glow" type="sphere" size="0.015" material="glow_green" contype="0" conaffinity="0"/>
    </body>"""
    # Gripper: TCP at the body origin; fingers hang below the palm and close along the local x axis.
    fp = dict(contype="2", conaffinity="0", friction="1.2 0.01 0.0001", condim="3")
    fa = " ".join(f'{k}="{val}"' for k, val in fp.items())
    gripper = f"""
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="gx" type="slide" axis="1 0 0" range="{_f(WORKSPACE_LO[0], WORKSPACE_HI[0])}" damping="40" armature="0.2"/>
      <joint name="gy" type="slide" axis="0 1 0" range="{_f(WORKSPACE_LO[1], WORKSPACE_HI[1])}" damping="40" armature="0.2"/>
      <joint name="gz" type="slide" axis="0 0 1" range="{_f(WORKSPACE_LO[2], WORKSPACE_HI[2])}" damping="40" armature="0.2"/>
      <joint name="gyaw" type="hinge" axis="0 0 1" range="-3.3 3.3" damping="1.5" armature="0.01"/>
      <joint name="gpitch" type="hinge" axis="0 1 0" range="-0.8 0.8" damping="1.5" armature="0.01"/>
      <joint name="groll" type="hinge" axis="1 0 0" range="-0.8 0.8" damping="1.5" armature="0.01"/>
      <geom name="palm" type="box" pos="0 0 0.055" size="0.05 0.02 0.01" mass="0.3" rgba="0.2 0.2 0.22 1" contype="0" conaffinity="0"/>
      <geom name="wrist" type="cylinder" pos="0 0 0.1" size="0.025 0.035" mass="0.1" rgba="0.85 0.85 0.88 1" contype="0" conaffinity="0"/>
      <camera name="gripper_cam" pos="0 -0.03 0.042" xyaxes="1 0 0 0 0.94 0.34" fovy="80"/>
      <site name="tcp" pos="0 0 0" size="0.004" rgba="1 1 0 0"/>
      <body name="finger_left" pos="0 0 0" gravcomp="1">
        <joint name="finger_left" type="slide" axis="-1 0 0" range="{_f(*FINGER_RANGE)}" damping="4" armature="0.05"/>
        <geom name="finger_left" type="box" pos="-0.007 0 0.012" size="0.006 0.011 0.032" mass="0.03" rgba="0.3 0.3 0.33 1" {fa}/>
      </body>
      <body name="finger_right" pos="0 0 0" gravcomp="1">
        <joint name="finger_right" type="slide" axis="1 0 0" range="{_f(*FINGER_RANGE)}" damping="4" armature="0.05"/>
        <geom name="finger_right" type="box" pos="0.007 0 0.012" size="0.006 0.011 0.032" mass="0.03" rgba="0.3 0.3 0.33 1" {fa}/>
      </body>
    </body>"""
    static_cam = '<camera name="static_cam" pos="0 -0.72 0.62" xyaxes="1 0 0 0 0.60 0.80" fovy="52"/>'
    return f"""<mujoco model="seer_playtable">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" iterations="5" ls_iterations="6" solver="Newton" cone="pyramidal" integrator="Euler">
    <flag eulerdamp="enable"/>
  </option>
  <size memory="4M"/>
  <custom>
    <numeric name="max_contact_points" data="28"/>
  </custom>
  <visual>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <global offwidth="640" offheight="640"/>
  </visual>
  <asset>
    <material name="glow_yellow" rgba="1.0 0.9 0.25 1" emission="1"/>
    <material name="glow_green" rgba="0.2 1.0 0.25 1" emission="1"/>
  </asset>
  <default>
    <geom solref="0.02 1" solimp="0.95 0.99 0.001"/>
  </default>
  <worldbody>
    <light name="top" pos="0 -0.2 1.5" dir="0 0.1 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    {static_cam}
    {"".join(chr(10) + "    " + x for x in g)}
    {drawer}
    {door}
    {button}
    {switch}
    {"".join(blocks)}
    {glow}
    {gripper}
  </worldbody>
  <actuator>
    <position name="gx" joint="gx" kp="1500" ctrlrange="{_f(WORKSPACE_LO[0], WORKSPACE_HI[0])}"/>
    <position name="gy" joint="gy" kp="1500" ctrlrange="{_f(WORKSPACE_LO[1], WORKSPACE_HI[1])}"/>
    <position name="gz" joint="gz" kp="1500" ctrlrange="{_f(WORKSPACE_LO[2], WORKSPACE_HI[2])}"/>
    <position name="gyaw" joint="gyaw" kp="30" ctrlrange="-3.3 3.3"/>
    <position name="gpitch" joint="gpitch" kp="30" ctrlrange="-0.8 0.8"/>
    <position name="groll" joint="groll" kp="30" ctrlrange="-0.8 0.8"/>
    <position name="finger_left" joint="finger_left" kp="200" ctrlrange="{_f(*FINGER_RANGE)}"/>
    <position name="finger_right" joint="finger_right" kp="200" ctrlrange="{_f(*FINGER_RANGE)}"/>
  </actuator>
</mujoco>
"""


def build_model(variant: str | Variant) -> mujoco.MjModel:
    v = get_variant(variant) if isinstance(variant, str) else variant
    return mujoco.MjModel.from_xml_string(build_mjcf(v))


@dataclass(frozen=True)
class Layout:
    """Indices into qpos / qvel / ctrl / mocap of a compiled model (found by name, not hard-coded)."""

    gripper_qpos: tuple[int, ...]  # gx gy gz gyaw gpitch groll
    finger_qpos: tuple[int, int]
    drawer: int
    slider: int
    button: int
    switch: int
    block_qpos: tuple[int, ...]  # start of each block's 7 free-joint coordinates
    block_qvel: tuple[int, ...]
    block_body: tuple[int, ...]
    gripper_body: int
    mocap_lightbulb: int
    mocap_led: int
    static_cam: int
    gripper_cam: int

    @classmethod
    def of(cls, m: mujoco.MjModel) -> "Layout":
        def jq(name):
            return int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)])

        def jv(name):
            return int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)])

        def body(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)

        def cam(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name)

        return cls(
            gripper_qpos=tuple(jq(n) for n in ("gx", "gy", "gz", "gyaw", "gpitch", "groll")),
            finger_qpos=(jq("finger_left"), jq("finger_right")),
            drawer=jq("drawer"), slider=jq("slider"), button=jq("button"), switch=jq("switch"),
            block_qpos=tuple(jq(f"{b}_block") for b in BLOCKS),
            block_qvel=tuple(jv(f"{b}_block") for b in BLOCKS),
            block_body=tuple(body(f"{b}_block") for b in BLOCKS),
            gripper_body=body("gripper"),
            mocap_lightbulb=int(m.body_mocapid[body("lightbulb_glow")]),
            mocap_led=int(m.body_mocapid[body("led_glow")]),
            static_cam=cam("static_cam"), gripper_cam=cam("gripper_cam"),
        )


def variant_dict(v: Variant) -> dict:
    return dataclasses.asdict(v)
