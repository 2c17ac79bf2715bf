"""`seer-jax data inspect PATH --propose-spec`: a draft dataset spec from a data set's FeaturesDict and a few
episodes, for the user to check and edit (the format: `data_pipelines.standardize.spec_file`).

Every value the draft fills in is a guess marked "# GUESS: <why>" in the file; what cannot be guessed is a
"# TODO" line. The guesses:
  images    by name (wrist / hand / gripper: the wrist view; exterior / agentview / static / front: the
            primary) among the 3-channel image features
  pose      state and action keys by name and per-step size: a position (3) and a rotation key, or one key
            holding both (xyz + Euler, + quaternion when the sampled values have unit norm, 4x4 matrices when
            their last row is 0 0 0 1); quaternions are guessed (x, y, z, w) unless a name says wxyz
  encoding  absolute_eef when the action position stays near the state position, else delta_eef;
            joint-space actions (by name, or values that track a joint key) are proposed as such and refused
  gripper   keys named *grip*; open is the end of the range seen that episodes start at (robots start
            open); binary for two values seen, relative for -1 / 0 / +1 commands that mostly keep
  language  text keys named like instructions whose values read as sentences
  filter    a metadata text key mentioning success or failure
  scale     fixed_scale so that the sampled arm deltas' 99th percentile is about 1
The draft ends with every key's per-step shape and the value ranges seen, and is checked by reading the
sampled episodes with it: a draft that does not read them says why at its top.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field

import numpy as np

from data_pipelines.errors import DataError
from data_pipelines.standardize import SHIPPED, declarative, feature_shapes, spec_file
from data_pipelines.standardize.base import RawEpisode

UNIT = 0.01  # how close sampled 4-vectors (9-vectors) must be to unit norm (orthonormal) to be read as rotations
WRIST = ("wrist", "hand", "gripper", "eye_in_hand")
PRIMARY = ("exterior", "agentview", "static", "front", "third", "scene", "main", "primary")
LANGUAGE = ("lang", "instruction", "task", "prompt", "command", "goal", "utterance")
NOT_STEP_DATA = ("is_first", "is_last", "is_terminal", "reward", "discount")


@dataclass
class Seen:
    """What the sampled episodes hold under one feature key."""

    kind: str  # "numeric" | "text" | "image"
    shape: tuple
    rows: list = field(default_factory=list)  # numeric: per episode, (steps, n) float64 ((1, n) episode-level)
    texts: list = field(default_factory=list)  # text: the distinct values, in order of appearance
    dtype: str = ""

    @property
    def values(self) -> np.ndarray:
        return np.concatenate(self.rows)

    @property
    def width(self) -> int:
        return self.rows[0].shape[1]


def _name(key: str) -> str:
    return key.rsplit("/", 1)[-1].lower()


def _has(key: str, words) -> bool:
    return any(w in _name(key) for w in words)


def survey(shapes: dict, episodes: list[dict]) -> dict[str, Seen]:
    out: dict[str, Seen] = {}
    for key, shape in shapes.items():
        if isinstance(shape, tuple) and shape[:1] == ("image",):
            out[key] = Seen("image", shape[1:])
        elif shape == "text":
            texts = []
            for ep in episodes:
                for v in np.asarray(ep[key], dtype=object).reshape(-1):
                    t = v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)
                    if t not in texts:
                        texts.append(t)
            out[key] = Seen("text", (), texts=texts)
        elif shape != ("non-numeric",):
            arrays = [np.asarray(ep[key]) for ep in episodes]
            step = key.startswith("steps/")
            rows = [a.reshape(len(a) if step else 1, -1).astype(np.float64) for a in arrays]
            out[key] = Seen("numeric", shape, rows, dtype=str(arrays[0].dtype))
    return out


def _select(seen: dict[str, Seen], ref: str) -> np.ndarray:
    key, index = spec_file.parse_ref(ref)
    values = seen[key].values
    return values if index is None else values[:, index]


# ------------------------------------------------------------------------------------------------ guesses
class Draft:
    """The draft's fields and the comment on each (dotted path -> "GUESS: ..." / "TODO: ...")."""

    def __init__(self):
        self.fields: dict = {}
        self.notes: dict[str, str] = {}
        self.skipped: list[str] = []  # keys considered and left out, with why (written as comments)

    def set(self, path: str, value, note: str | None = None) -> None:
        *parents, leaf = path.split(".")
        node = self.fields
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
        if note:
            self.notes[path] = note


def _quaternions(v: np.ndarray) -> bool:
    """Unit-norm 4-vectors, none of whose values is a +-1 flag (small Euler angles and a +-1 gripper also have
    unit norm)."""
    flag = np.any(np.all(np.abs(v) > 1 - UNIT, axis=0) & (v.min(0) < 0) & (v.max(0) > 0))
    return v.shape[1] == 4 and bool(np.all(np.abs(np.linalg.norm(v, axis=1) - 1.0) < UNIT)) and not flag


def _matrices(v: np.ndarray) -> bool:
    if v.shape[1] != 9:
        return False
    m = v.reshape(-1, 3, 3)
    return bool(np.all(np.abs(m @ np.swapaxes(m, 1, 2) - np.eye(3)) < UNIT))


def _rotation_format(key: str, v: np.ndarray) -> tuple[str, str]:
    """(format, why) of a sampled rotation of 3, 4 or 9 values."""
    if v.shape[1] == 4:
        if "wxyz" in _name(key):
            return "quat_wxyz", "unit-norm 4-vectors; the name says w first"
        return "quat_xyzw", "unit-norm 4-vectors; (x, y, z, w) is OXE's and scipy's order: check your robot's"
    if v.shape[1] == 9:
        return "matrix", "orthonormal 3x3 matrices (row-major)"
    if _has(key, ("rotvec", "axis_angle", "axisangle")):
        return "rotvec", "the name says axis-angle"
    return "euler_xyz", "3 angles; extrinsic xyz (roll, pitch, yaw) is the common convention: check yours"


def _layout(key: str, v: np.ndarray) -> dict | None:
    """How one key holds a whole pose: {"position", "rotation", "format", "why", "rest": the first index after it}."""
    n = v.shape[1]
    if n == 16 and np.allclose(v[:, 12:16], [0, 0, 0, 1], atol=UNIT):
        return {"position": f"{key}[3,7,11]", "rotation": f"{key}[0,1,2,4,5,6,8,9,10]", "format": "matrix",
                "why": "4x4 homogeneous matrices (last row 0 0 0 1)", "rest": 16}
    if n >= 7 and _quaternions(v[:, 3:7]):
        fmt, why = _rotation_format(key, v[:, 3:7])
        return {"position": f"{key}[0:3]", "rotation": f"{key}[3:7]", "format": fmt, "why": f"xyz + {why}", "rest": 7}
    if n >= 12 and _matrices(v[:, 3:12]):
        return {"position": f"{key}[0:3]", "rotation": f"{key}[3:12]", "format": "matrix",
                "why": "xyz + orthonormal 3x3 matrices", "rest": 12}
    if n >= 6:
        fmt, why = _rotation_format(key, v[:, 3:6])
        return {"position": f"{key}[0:3]", "rotation": f"{key}[3:6]", "format": fmt, "why": f"xyz + {why}", "rest": 6}
    return None


POSITION = ("pos", "xyz", "translation", "world_vector")
ROTATION = ("euler", "rpy", "quat", "orient", "ori", "rot")
POSE = ("pose", "cartesian", "state", "robot_obs", "proprio", "eef", "ee_", "tcp")
NOT_POSE = ("joint", "vel", "torque", "force", "effort")


def _pose(keys: dict[str, Seen], group: str) -> dict | None:
    """A pose among numeric keys: separate position and rotation keys first, else one key holding both.
    {"position", "rotation", "format", "why", "key" (the one key, or None), "rest"}."""
    usable = {k: s for k, s in keys.items() if not _has(k, NOT_POSE)}
    positions = [k for k, s in usable.items() if s.width == 3 and _has(k, POSITION)]
    rotations = [k for k, s in usable.items() if s.width in (3, 4, 9) and _has(k, ROTATION) and not _has(k, POSITION)
                 and (s.width != 4 or _quaternions(s.values)) and (s.width != 9 or _matrices(s.values))]
    if positions and rotations:
        p, r = max(((p, r) for p in positions for r in rotations),
                   key=lambda pr: (len(os.path.commonprefix([_name(pr[0]), _name(pr[1])])), pr))
        fmt, why = _rotation_format(r, usable[r].values)
        return {"position": p, "rotation": r, "format": fmt, "key": None, "rest": 0,
                "why": f"position {_name(p)!r} (3 values) and rotation {_name(r)!r}: {why}"}
    prefer = ("rel", "delta") if group == "action" else ("cartesian", "ee", "tcp")

    def score(k):
        return 2 * _has(k, prefer) + _has(k, ("world", "cartesian", "eef")) - _has(k, ("gripper", "abs")), k

    combined = [k for k, s in usable.items() if s.width >= 6 and (group == "action" or _has(k, POSE))]
    for k in sorted(combined, key=score, reverse=True):
        layout = _layout(k, usable[k].values)
        if layout:
            return {**layout, "key": k, "why": f"{_name(k)!r} ({usable[k].width} values) as {layout['why']}"}
    return None


def _round(x: float) -> float:
    return float(f"{x:.4g}")


def _gripper(d: Draft, path: str, ref: str, seen: Seen, column: int, command: bool) -> None:
    """A gripper table from one column of a key: type, and which end of the range is open."""
    rows = [r[:, column] for r in seen.rows]
    v = np.concatenate(rows)
    lo, hi = float(v.min()), float(v.max())
    distinct = len(np.unique(np.round(v, 6)))
    keeps = float(np.mean(np.abs(v) <= 0.05 * (hi - lo))) if hi > lo else 1.0
    d.set(f"{path}.key", ref)
    if command and lo < 0 < hi and distinct <= 3 and keeps >= 0.3:
        first = [r[np.abs(r) > 0.05 * (hi - lo)][:1] for r in rows]
        first = np.concatenate(first)
        closes = -1.0 if len(first) and np.mean(first < 0) > 0.5 else 1.0  # most episodes' first command
        span = _round(max(-lo, hi))
        d.set(f"{path}.type", "relative", f"GUESS: -1 / 0 / +1 commands, {keeps:.0%} of the steps keep")
        d.set(f"{path}.open", -closes * span, "GUESS: an episode's first command taken as a close")
        d.set(f"{path}.closed", closes * span)
        return
    start = float(np.median([r[0] for r in rows]))
    open_value, closed_value = (lo, hi) if abs(start - lo) <= abs(start - hi) else (hi, lo)
    if distinct <= 2:
        d.set(f"{path}.type", "binary", f"GUESS: {distinct} values seen")
    elif command:
        d.set(f"{path}.type", "continuous", f"GUESS: {distinct} values seen")
    else:
        d.set(f"{path}.type", "binary", f"GUESS: a continuous opening ({distinct} values) read as open / closed at "
                                        f"the midpoint; or type = \"continuous\"")
    d.set(f"{path}.open", _round(open_value), f"GUESS: seen {lo:.4g} .. {hi:.4g}; episodes start at {start:.4g}, "
                                              f"taken as open")
    d.set(f"{path}.closed", _round(closed_value))


def _gripper_key(keys: dict[str, Seen]) -> str | None:
    found = sorted(k for k, s in keys.items() if s.width == 1 and _has(k, ("grip",)) and not _has(k, NOT_POSE))
    return found[0] if found else None


def _tracks(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether `a` stays near `b` (absolute targets near the state) rather than being small steps."""
    return float(np.mean(np.abs(a - b))) < 0.5 * float(np.mean(np.abs(a)) + 1e-9)


def _joint_key(action: str, seen: dict[str, Seen], observation: dict[str, Seen]) -> str | None:
    """An observed joint key whose values the action's first values track (joint-position targets)."""
    v = seen[action].values
    for k, s in sorted(observation.items()):
        if _has(k, ("joint",)) and s.width <= v.shape[1] and _tracks(v[:, :s.width], s.values):
            return k
    return None


def propose(seen: dict[str, Seen], builder_name: str) -> Draft:
    d = Draft()
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", builder_name) or "my_robot"
    d.set("name", f"my_{name}" if name in SHIPPED else name)
    d.set("description", f"{builder_name} (drafted by seer-jax data inspect --propose-spec)")
    d.notes["control_rate_hz"] = "TODO: the recording's control rate, e.g. control_rate_hz = 10.0"
    _images(d, seen)
    numeric = {k: s for k, s in seen.items() if s.kind == "numeric" and k.startswith("steps/")
               and _name(k) not in NOT_STEP_DATA}
    observation = {k: s for k, s in numeric.items() if "/observation/" in k}
    actions = {k: s for k, s in numeric.items() if k.split("/")[1].startswith("action")}
    pose = _state(d, seen, observation)
    _action(d, seen, observation, actions, pose)
    ids = sorted(k for k, s in numeric.items() if s.width == 1 and s.dtype.startswith(("int", "uint"))
                 and _has(k, ("frame_id", "step_id", "timestep", "frame_index")))
    if ids:
        d.set("step_id", ids[0], "GUESS: integer step ids")
    _language(d, seen)
    for k, s in sorted(seen.items()):
        if s.kind == "text" and k.startswith("episode_metadata/") and any(
                w in t.lower() for t in s.texts for w in ("success", "fail")):
            d.set("filter.key", k, "GUESS: its values mention success or failure")
            d.set("filter.contains", "success")
            break
    return d


def _images(d: Draft, seen: dict[str, Seen]) -> None:
    images = [k for k, s in seen.items() if s.kind == "image" and s.shape[-1:] in ((3,), (None,))]
    if not images:
        d.notes["images"] = "TODO: no 3-channel image feature found; name the camera key as images.primary"
        return
    wrists = sorted(k for k in images if _has(k, WRIST))
    others = sorted((k for k in images if k not in wrists), key=lambda k: (-_has(k, PRIMARY), k))
    primary = (others or wrists)[0]
    wrist = next((k for k in wrists if k != primary), None)
    note = f"GUESS: of the images {', '.join(_name(k) for k in images)}"
    d.set("images.primary", primary, note if wrist else note + "; no wrist camera found (black wrist frames)")
    if wrist:
        d.set("images.wrist", wrist, "GUESS: named like a wrist camera")


def _state(d: Draft, seen: dict[str, Seen], observation: dict[str, Seen]) -> dict | None:
    pose = _pose(observation, "state")
    if pose:
        d.set("state.position", pose["position"], f"GUESS: {pose['why']}")
        d.set("state.rotation", pose["rotation"])
        d.set("state.rotation_format", pose["format"])
    else:
        d.notes["state"] = "TODO: no end-effector pose among the observation keys: name its position and rotation"
    grip = _gripper_key(observation)
    if grip:
        _gripper(d, "state.gripper", f"{grip}[0]", seen[grip], 0, command=False)
    elif pose and pose["key"] and seen[pose["key"]].width > pose["rest"]:
        key, n = pose["key"], seen[pose["key"]].width
        calvin = _name(key) == "robot_obs" and n == 15
        column = 14 if calvin else pose["rest"]
        _gripper(d, "state.gripper", f"{key}[{column}]", seen[key], column, command=False)
        d.notes["state.gripper.key"] = ("GUESS: CALVIN's robot_obs layout (its last value: the last gripper action)"
                                        if calvin else "GUESS: the value after the pose")
    else:
        d.set("state.gripper.type", "previous_action",
              "GUESS: no observed gripper value found: the previous step's gripper command")
    fingers = sorted(k for k, s in observation.items() if s.width == 2 and _has(k, ("finger", "gripper_state")))
    if fingers:
        d.set("state.fingers", fingers[0], "GUESS: two finger positions (for model.gripper_width)")
    return pose


def _action(d: Draft, seen: dict[str, Seen], observation: dict[str, Seen], actions: dict[str, Seen],
            state_pose: dict | None) -> None:
    pose = _pose(actions, "action")
    joint = sorted(k for k in actions if _has(k, ("joint",)) or _joint_key(k, seen, observation))
    if pose is None or (pose["key"] and pose["key"] in joint):
        if joint or actions:
            key = (joint or sorted(actions))[0]
            d.set("action.encoding", "joint_position", f"TODO: the actions look joint-space ({_name(key)}): Seer "
                                                       f"needs end-effector targets; refused until converted")
        else:
            d.notes["action"] = "TODO: no action key found"
        return
    absolute = bool(state_pose) and _tracks(_select(seen, pose["position"]), _select(seen, state_pose["position"]))
    if absolute:
        d.set("action.encoding", "absolute_eef", "GUESS: the action position stays near the state position "
                                                 "(absolute targets, differenced into deltas)")
    else:
        d.set("action.encoding", "delta_eef", "GUESS: small steps, not near the state position")
    d.set("action.position", pose["position"], f"GUESS: {pose['why']}")
    d.set("action.rotation", pose["rotation"])
    d.set("action.rotation_format", pose["format"])
    if absolute:
        d.set("action.delta_from", "previous_target", "GUESS: each target relative to the previous one (DROID's and "
                                                      "the reference's); or \"state\"")
        d.set("action.delta_frame", "local", "GUESS: in the previous target's frame; or \"world\"")
    grip = _gripper_key(actions)
    if grip:
        _gripper(d, "action.gripper", f"{grip}[0]", seen[grip], 0, command=True)
    elif pose["key"] and seen[pose["key"]].width > pose["rest"]:
        _gripper(d, "action.gripper", f"{pose['key']}[{pose['rest']}]", seen[pose["key"]], pose["rest"], command=True)
        d.notes["action.gripper.key"] = "GUESS: the value after the pose"
    else:
        d.notes["action.gripper"] = "TODO: no gripper command found: name its key, open and closed values"


def _language(d: Draft, seen: dict[str, Seen]) -> None:
    """Text keys named like instructions whose values read as sentences: the step-level ones, else the
    episode-level ones."""
    keys = []
    for k, s in sorted(seen.items()):
        if s.kind != "text" or not _has(k, LANGUAGE):
            continue
        said = [t for t in s.texts if t]
        if said and not any(" " in t for t in said):
            d.skipped.append(f"{k}: its values look like identifiers ({said[0]!r}), not instructions")
        else:
            keys.append(k)
    steps = [k for k in keys if k.startswith("steps/")]
    d.skipped += [f"{k}: an episode-level text beside step-level instructions"
                  for k in keys if steps and k not in steps]
    keys = steps or keys
    if keys:
        d.set("language.keys", keys, "GUESS: text keys named like instructions")
    else:
        d.set("language.instruction", "", "TODO: no instruction key found: one instruction for every episode "
                                          "('' for none)")


def _fixed_scale(d: Draft, arms: np.ndarray) -> None:
    """fixed_scale from the standardized arm actions of the sampled episodes."""
    q = [float(np.quantile(np.abs(arms[:, i:i + 3]), 0.99)) for i in (0, 3)]
    scale = [float(f"{1 / x:.2g}") if x > 1e-9 else 1.0 for x in q]
    d.set("action.fixed_scale", [scale[0]] * 3 + [scale[1]] * 3,
          f"GUESS: the sampled arm deltas' 99th percentile ({q[0]:.3g} position, {q[1]:.3g} rotation) to about 1; "
          f"normalization = q01_q99 does not use it")


# ------------------------------------------------------------------------------------------------ writing
def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value))
    if isinstance(value, str):
        return json.dumps(value)
    return "[" + ", ".join(_toml(v) for v in value) + "]"


def _fmt(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in values) + "]"


def render(d: Draft, seen: dict[str, Seen], episodes: int, steps: int, verdict: str) -> str:
    lines = [f"# Draft dataset spec proposed from {episodes} episodes ({steps} steps) by seer-jax data inspect "
             f"--propose-spec.", "# Check every GUESS and fill in every TODO (the format: docs/data.md, 'Your own "
             "data set').", f"# {verdict}"]

    def table(prefix: str, node: dict):
        if prefix:
            lines.extend(["", f"[{prefix}]"])
        for k, v in node.items():
            if not isinstance(v, dict):
                note = d.notes.get(f"{prefix}.{k}" if prefix else k)
                lines.append(f"{k} = {_toml(v)}" + (f"  # {note}" if note else ""))
        if not prefix:
            lines.append(f"# {d.notes['control_rate_hz']}")
        for k, v in node.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)
        for k in ("gripper",) if prefix in ("state", "action") else ():
            if f"{prefix}.{k}" in d.notes and k not in node:
                lines.append(f"# [{prefix}.{k}]  {d.notes[f'{prefix}.{k}']}")

    table("", d.fields)
    for section in ("images", "state", "action"):
        if section in d.notes:
            lines.extend(["", f"# [{section}]  {d.notes[section]}"])
    lines.extend(["", f"# ---- what the {episodes} sampled episodes hold: per-step shape; min and max per value ----"])
    lines += [f"# not taken: {line}" for line in d.skipped]
    for key in sorted(seen):
        s = seen[key]
        if s.kind == "image":
            lines.append(f"# {key}  image {s.shape}")
        elif s.kind == "text":
            said = [t for t in s.texts if t][:3]
            lines.append(f"# {key}  text, {len(s.texts)} distinct" +
                         (f", e.g. {', '.join(json.dumps(t) for t in said)}" if said else ", all empty"))
        else:
            v = s.values
            lines.append(f"# {key}  {s.dtype} {s.shape}  min {_fmt(v.min(0))}  max {_fmt(v.max(0))}")
    return "\n".join(lines) + "\n"


def _read_with(fields: dict, episodes: list[tuple[str, dict]], name: str) -> tuple[np.ndarray | None, str]:
    """The draft's standardized arm actions over the sampled episodes, or None and why it does not read them."""
    try:
        spec = declarative.build(spec_file.normalize(fields, "the draft"))
        arms = [spec.standardize(RawEpisode(name, label, arrays)).action[:, :6] for label, arrays in episodes]
    except (spec_file.SpecError, DataError) as e:
        return None, f"This draft does not read the sampled episodes yet: {e}"
    return np.concatenate(arms), f"This draft reads the {len(episodes)} sampled episodes."


def draft_spec(builder_dir: str, split: str = "train", num_episodes: int | None = 10) -> tuple[dict, str, str]:
    """(the draft's fields, its TOML text, whether it reads the sampled episodes) from the first `num_episodes`
    episodes (all: None) of a data set."""
    from data_pipelines.source_tfds import raw_episodes
    from data_pipelines.tf_setup import tfds

    builder = tfds.builder_from_directory(builder_dir)
    name = builder.info.name
    episodes = list(raw_episodes(builder_dir, split, num_episodes))
    if not episodes:
        raise DataError(name, None, None, f"split {split!r} has no episodes with steps to propose a spec from")
    seen = survey(feature_shapes(builder.info.features), [arrays for _, arrays in episodes])
    d = propose(seen, name)
    arms, verdict = _read_with(d.fields, episodes, name)
    if arms is not None:
        _fixed_scale(d, arms)
    elif "action" in d.fields:
        d.notes["action.encoding"] = d.notes.get("action.encoding", "") + "; TODO: fixed_scale, once the draft reads"
    steps = sum(len(a["steps/is_first"]) for _, a in episodes)
    return d.fields, render(d, seen, len(episodes), steps, verdict), verdict


def run(builder_dir: str, split: str, num_episodes: int | None, out: str | None) -> str:
    """`seer-jax data inspect PATH --propose-spec [OUT]`: write the draft (default ./<name>.toml; an existing
    file is not replaced) and print what to do next."""
    fields, text, verdict = draft_spec(builder_dir, split, num_episodes)
    path = os.path.abspath(out or f"{fields['name']}.toml")
    if os.path.exists(path):
        raise FileExistsError(f"{path} exists; name another file: --propose-spec OUT.toml")
    with open(path, "w") as f:
        f.write(text)
    guesses, todos = text.count("# GUESS"), text.count("TODO")
    print(f"wrote the draft spec {path}: {guesses} guesses to check, {todos} TODOs. {verdict}")
    print(f"then: seer-jax data inspect {builder_dir}@{path}   (standardized ranges and a contact sheet)")
    return path
