"""A normalized dataset spec (`spec_file`) as a `DatasetSpec`: the features it needs, checked against a
FeaturesDict before anything is read, and the standardize function that reads one episode with it.

The function computes in float64 and returns float32, so a pass-through value comes back bit for bit:
  state   position, rotation as extrinsic xyz Euler (radian euler_xyz values pass as logged), gripper state
  action  delta_eef: position and rotation as given (rotation converted to Euler);
          absolute_eef: the target pose relative to the previous target (the state's pose before step 0) or
          to the state's pose of the same step, in the reference pose's frame (local) or in world axes
  gripper the dataset's values mapped to +1 open / -1 closed (`gripper`); values beyond the declared
          open/closed range by more than RANGE_MARGIN of it stop with the key, step and value
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from data_pipelines.rotations import relative_poses, rotation_values, to_euler
from data_pipelines.standardize import gripper as grip
from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized
from data_pipelines.standardize.spec_file import parse_ref

RANGE_MARGIN = 0.1


@dataclass(frozen=True)
class Need:
    """What one spec field needs of a feature: a numeric key (`values` of it, or all `size` values when
    `index` is None), a text key or an image."""

    kind: str  # "numeric" | "text" | "image"
    field: str
    index: tuple[int, ...] | None = None
    size: int | None = None  # values the field takes from a whole (unindexed) key; None: any


def needs(spec: dict) -> dict[str, list[Need]]:
    """Feature key -> what the spec's fields need of it."""
    out: dict[str, list[Need]] = {}

    def numeric(ref: str | None, field: str, size: int | None):
        if ref is not None:
            key, index = parse_ref(ref)
            out.setdefault(key, []).append(Need("numeric", field, tuple(index) if index else None, size))

    imgs, s, a = spec["images"], spec["state"], spec["action"]
    for part, table in (("state", s), ("action", a)):
        numeric(table["position"], f"{part}.position", 3)
        numeric(table["rotation"], f"{part}.rotation", None)
        numeric(table["gripper"]["key"], f"{part}.gripper.key", 1)
    numeric(s["fingers"], "state.fingers", 2)
    numeric(spec["step_id"], "step_id", 1)
    for i, key in enumerate(spec["language"]["keys"] or ()):
        out.setdefault(key, []).append(Need("text", f"language.keys[{i}]"))
    f = spec["filter"]
    if f is not None:
        text = f["contains"] is not None or isinstance(f["equals"], str)
        out.setdefault(f["key"], []).append(Need("text" if text else "numeric", "filter.key", None,
                                                 None if text else 1))
    for view in ("primary", "wrist"):
        if imgs[view] is not None:
            out.setdefault(imgs[view], []).append(Need("image", f"images.{view}"))
    return out


def _describe(got) -> str:
    if got == "text":
        return "a text feature"
    if isinstance(got, tuple) and got[:1] == ("image",):
        return f"an image {got[1:]}"
    if got == ("non-numeric",):
        return "a non-numeric feature"
    return f"numeric with per-step shape {got}"


def problem(need: Need, got, spec_name: str) -> str | None:
    """What is wrong with a feature of shape/kind `got` (`feature_shapes`) for `need`, or None."""
    reads = f"spec {spec_name!r} reads it as {need.field}"
    if need.kind == "image":
        image = isinstance(got, tuple) and got[:1] == ("image",)
        return None if image else f"is {_describe(got)}, not an image; {reads}"
    if need.kind == "text":
        return None if got == "text" else f"is {_describe(got)}, not text; {reads}"
    if got == "text" or not isinstance(got, tuple) or got[:1] in (("image",), ("non-numeric",)):
        return f"is {_describe(got)}, not numeric; {reads}"
    if any(d is None for d in got):
        return None  # a variable-length feature: checked when read
    n = int(np.prod(got)) if got else 1
    shape = f"has per-step shape {got} ({n} values{' flattened row-major' if len(got) > 1 else ''})"
    if need.index is not None and max(need.index) >= n:
        return (f"{shape}; spec {spec_name!r} reads index {max(need.index)} of it as {need.field}, so it needs "
                f"at least {max(need.index) + 1}")
    if need.index is None and need.size is not None and n != need.size:
        return (f"{shape}; spec {spec_name!r} reads it whole as {need.field}, which takes {need.size}: index the "
                f"key (KEY[a:b])")
    return None


# ------------------------------------------------------------------------------------------------ reading
def _values(ep: RawEpisode, ref: str) -> np.ndarray:
    """(T, n) float64 values of a REF."""
    key, index = parse_ref(ref)
    arr = ep.get(key)
    if arr.dtype.kind not in "fiub":
        raise ep.error(ref, f"is {arr.dtype}, not numeric")
    flat = np.asarray(arr, np.float64).reshape(arr.shape[0], -1)
    if index is not None:
        if max(index) >= flat.shape[1]:
            raise ep.error(ref, f"index {max(index)} is past the {flat.shape[1]} values of each step")
        flat = flat[:, index]
    return flat


def _rotation(ep: RawEpisode, table: dict, euler: bool):
    """A state or action table's rotation: (T, 3) Euler, or (T, 3, 3) matrices."""
    values = _values(ep, table["rotation"])
    degrees = table["angle_unit"] == "deg"
    try:
        if euler:
            return to_euler(values, table["rotation_format"], degrees)
        return rotation_values(values, table["rotation_format"], degrees).as_matrix()
    except ValueError as e:
        raise ep.error(table["rotation"], f"{e}; is rotation_format = {table['rotation_format']!r} right?") from None


def _gripper_values(ep: RawEpisode, g: dict, field: str) -> np.ndarray:
    v = _values(ep, g["key"])[:, 0]
    lo, hi = sorted((g["open"], g["closed"]))  # a relative gripper's keep value 0 lies between them
    margin = RANGE_MARGIN * (hi - lo)
    bad = (v < lo - margin) | (v > hi + margin)
    if bad.any():
        t = int(np.argmax(bad))
        raise ep.error(g["key"], f"{field} value {v[t]:.6g} at step {t} lies outside the declared range (open = "
                                 f"{g['open']:g}, closed = {g['closed']:g}): are open and closed right?")
    return v


def _action_gripper(ep: RawEpisode, g: dict) -> np.ndarray:
    v = _gripper_values(ep, g, "action.gripper")
    if g["type"] == "continuous":
        return grip.continuous(v, g["open"], g["closed"])
    if g["type"] == "binary":
        return grip.binary(v, g["open"], g["closed"], g["threshold"])
    if g["type"] == "relative":
        return grip.relative(v, g["open"], g["closed"], g["threshold"])
    return grip.observed_changes(v, g["open"], g["closed"])


def _state_gripper(ep: RawEpisode, g: dict, action_gripper: np.ndarray) -> np.ndarray:
    if g["type"] == "previous_action":
        return grip.previous_command(action_gripper)
    v = _gripper_values(ep, g, "state.gripper")
    if g["type"] == "binary":
        return grip.binary(v, g["open"], g["closed"], g["threshold"])
    return grip.continuous(v, g["open"], g["closed"])


def _arm_action(ep: RawEpisode, a: dict, s: dict, state_pos: np.ndarray) -> np.ndarray:
    pos = _values(ep, a["position"])
    if a["encoding"] == "delta_eef":
        return np.concatenate([pos, _rotation(ep, a, euler=True)], axis=-1)
    rot, state_rot = _rotation(ep, a, euler=False), _rotation(ep, s, euler=False)
    if a["delta_from"] == "previous_target":
        ref_pos = np.concatenate([state_pos[:1], pos[:-1]])
        ref_rot = np.concatenate([state_rot[:1], rot[:-1]])
    else:
        ref_pos, ref_rot = state_pos, state_rot
    return relative_poses(ref_pos, ref_rot, pos, rot, a["delta_frame"])


def _text(ep: RawEpisode, key: str, num_steps: int) -> np.ndarray:
    text = ep.text(key)
    return np.full(num_steps, text.item(), object) if text.ndim == 0 else text.reshape(num_steps)


def standardize(spec: dict, ep: RawEpisode) -> Standardized:
    s, a, lang = spec["state"], spec["action"], spec["language"]
    pos = _values(ep, s["position"])
    num_steps = len(pos)
    g = _action_gripper(ep, a["gripper"])
    state = np.concatenate([pos, _rotation(ep, s, euler=True), _state_gripper(ep, s["gripper"], g)[:, None]], axis=-1)
    action = np.concatenate([_arm_action(ep, a, s, pos), g[:, None]], axis=-1)
    if lang["keys"] is None:
        language = np.full((num_steps, 1), lang["instruction"], object)
    else:
        language = np.stack([_text(ep, k, num_steps) for k in lang["keys"]], axis=-1)
    fingers = _values(ep, s["fingers"]).astype(np.float32) if s["fingers"] else None
    step = _values(ep, spec["step_id"])[:, 0].astype(np.int64) if spec["step_id"] else None
    return Standardized(state=state.astype(np.float32), action=action.astype(np.float32), language=language,
                        fingers=fingers, step=step)


def _keep(f: dict):
    """The tf predicate of a [filter] table (TensorFlow is imported only when it runs)."""
    parts = f["key"].split("/")

    def keep(episode):
        from data_pipelines.tf_setup import tf

        value = episode
        for p in parts:
            value = value[p]
        if f["contains"] is not None:
            return tf.strings.regex_full_match(value, "(?s).*" + re.escape(f["contains"]) + ".*")
        return tf.equal(value, tf.constant(f["equals"], dtype=value.dtype))

    return keep


def build(spec: dict) -> DatasetSpec:
    """The `DatasetSpec` of a normalized spec dict."""
    g = spec["action"]["gripper"]
    return DatasetSpec(
        name=spec["name"], description=spec["description"], builder_names=tuple(spec["builders"]),
        primary=spec["images"]["primary"], wrist=spec["images"]["wrist"], required=needs(spec),
        standardize=lambda ep: standardize(spec, ep), fixed_scale=tuple(spec["action"]["fixed_scale"]),
        gripper={"source": g["key"], "type": g["type"], "open_value": g["open"], "close_value": g["closed"]},
        keep=_keep(spec["filter"]) if spec["filter"] else None,
        keep_reason=spec["filter"]["reason"] if spec["filter"] else "", fields=spec)
