"""The declarative dataset spec: a TOML file (or its dict) checked and completed into one normalized dict.

A spec says where an RLDS data set keeps what Seer reads and in which convention; `declarative` turns the
normalized dict into a `DatasetSpec`. Every problem is a `SpecError` of one line naming the file, the field
and what is wrong. The format (docs/data.md, "Your own data set", has a worked example):

    name = "my_robot"                       # [A-Za-z0-9_.-]; names the stats files; not a shipped spec's name
    description = "..."                     # optional
    extends = "droid"                       # optional: start from a shipped spec or another file ("x.toml",
                                            #   relative to this one); tables merge, values replace
    builders = ["my_robot*"]                # optional: builder names a shipped spec is picked for
    control_rate_hz = 10.0                  # optional: the recording's control rate (kept in checkpoints)
    step_id = "steps/frame_id"              # optional: an integer step id per step

    [images]  primary = "steps/observation/front"; wrist = "steps/observation/wrist"  (wrist optional)
    [state]   position = REF (3 values); rotation = REF; rotation_format = "euler_xyz" (default);
              angle_unit = "rad" (default) | "deg" (euler_* and rotvec); fingers = REF (2 values, optional)
    [state.gripper]   type = "binary" | "continuous" | "previous_action"; key = REF (1 value; none for
              previous_action); open = VALUE; closed = VALUE; threshold = VALUE (binary; default the midpoint)
    [action]  encoding = "delta_eef" | "absolute_eef"; position = REF; rotation = REF; rotation_format;
              angle_unit; delta_from = "previous_target" | "state" and delta_frame = "local" | "world"
              (absolute_eef; defaults previous_target, local); fixed_scale = [6 multipliers] (default 1)
    [action.gripper]  type = "continuous" | "binary" | "relative" | "observed_changes"; key; open; closed;
              threshold (binary: default the midpoint; relative: |value| <= threshold keeps, default
              5 % of |open - closed|)
    [language]  keys = [text keys, step or episode level]  or  instruction = "one fixed text"
    [filter]  key = "episode_metadata/..."; contains = "text" or equals = VALUE; reason = "..." (optional)

REF is a feature key, optionally indexed into its per-step values (flattened row-major):
"steps/observation/state[0:3]", "steps/action[6]", "steps/observation/pose[0,1,2,4,5,6,8,9,10]".
Rotation formats: euler_<seq> (scipy's: lower-case extrinsic, upper-case intrinsic), quat_xyzw, quat_wxyz,
matrix (9 values, row-major), rotvec. Joint-space actions are refused: Seer predicts end-effector deltas.
"""

from __future__ import annotations

import copy
import difflib
import os
import re
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, from PyPI
    import tomli as tomllib

from data_pipelines.rotations import format_size

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
REF = re.compile(r"^(?P<key>[^\[\]\s]+?)(?:\[(?P<index>[0-9:, ]+)\])?$")
JOINT_ENCODINGS = ("joint_delta", "joint_position", "joint_velocity", "joint")
MAX_EXTENDS = 8


class SpecError(ValueError):
    """A spec that cannot be read: `str(e)` reads "<file>: <field>: <problem>" on one line."""

    def __init__(self, source: str, field: str | None, message: str):
        self.source, self.field, self.message = source, field, message
        super().__init__(f"{source}: {field}: {message}" if field else f"{source}: {message}")


# ------------------------------------------------------------------------------------------------ references
def parse_ref(text: str) -> tuple[str, list[int] | None]:
    """'KEY[0:3]' -> ("KEY", [0, 1, 2]); 'KEY' -> ("KEY", None); ValueError for bad syntax."""
    m = REF.match(text.strip()) if isinstance(text, str) else None
    if not m:
        raise ValueError(f"{text!r} is not a feature key with an optional index (KEY, KEY[i], KEY[a:b], KEY[i,j])")
    key, index = m["key"], m["index"]
    if index is None:
        return key, None
    if ":" in index:
        lo, sep, hi = index.partition(":")
        if "," in index or ":" in hi or not hi.strip():
            raise ValueError(f"{text!r}: a slice is [a:b] or [:b]")
        lo, hi = int(lo.strip() or 0), int(hi.strip())
        if hi <= lo:
            raise ValueError(f"{text!r}: the slice [{lo}:{hi}] is empty")
        return key, list(range(lo, hi))
    parts = [p.strip() for p in index.split(",")]
    if not all(p.isdigit() for p in parts):
        raise ValueError(f"{text!r}: indices are non-negative integers")
    return key, [int(p) for p in parts]


# ------------------------------------------------------------------------------------------------ checking
class _Checker:
    """Walks one raw spec dict, filling defaults; the first problem raises a SpecError."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str | None, message: str):
        raise SpecError(self.source, field, message)

    def table(self, raw: Any, field: str, known: tuple[str, ...]) -> dict:
        if not isinstance(raw, dict):
            self.fail(field or None, f"expected a table, got {type(raw).__name__}")
        for k in raw:
            if k not in known:
                close = difflib.get_close_matches(k, known, 1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                where = f"{field}.{k}" if field else k
                self.fail(where, f"unknown field{hint}; {field or 'the top level'} has {', '.join(known)}")
        return {k: v for k, v in raw.items() if v is not None}

    def string(self, raw: dict, key: str, field: str, *, required: bool = False, choices=None) -> str | None:
        v = raw.get(key)
        where = f"{field}.{key}" if field else key
        if v is None:
            if required:
                self.fail(where, "missing" + (f"; one of {', '.join(choices)}" if choices else ""))
            return None
        if not isinstance(v, str):
            self.fail(where, f"expected a string, got {v!r}")
        if choices and v not in choices:
            self.fail(where, f"{v!r} is not one of {', '.join(choices)}")
        return v

    def number(self, raw: dict, key: str, field: str, *, required: bool = False) -> float | None:
        v = raw.get(key)
        where = f"{field}.{key}"
        if v is None:
            if required:
                self.fail(where, "missing: a number")
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(where, f"expected a number, got {v!r}")
        return float(v)

    def ref(self, raw: dict, key: str, field: str, size: int | None, *, required: bool = True,
            prefixes: tuple[str, ...] = ("steps/",)) -> str | None:
        text = self.string(raw, key, field, required=required)
        if text is None:
            return None
        where = f"{field}.{key}" if field else key
        try:
            feature, index = parse_ref(text)
        except ValueError as e:
            self.fail(where, str(e))
        if not feature.startswith(prefixes):
            self.fail(where, f"{feature!r} is not a feature key under {' or '.join(prefixes)}")
        if size is not None and index is not None and len(index) != size:
            self.fail(where, f"{text!r} selects {len(index)} values; {where} takes {size}")
        return text.strip()

    # ---- sections ----------------------------------------------------------------------------------------
    def top(self, raw: dict) -> dict:
        raw = self.table(raw, "", ("name", "description", "builders", "control_rate_hz", "step_id", "images",
                                   "state", "action", "language", "filter"))
        name = self.string(raw, "name", "", required=True)
        if not NAME.match(name):
            self.fail("name", f"{name!r} must be letters, digits, '_', '.' or '-' (it names the stats files)")
        builders = raw.get("builders", [])
        if not isinstance(builders, list) or not all(isinstance(b, str) for b in builders):
            self.fail("builders", f"expected a list of builder names, got {builders!r}")
        rate = self.number(raw, "control_rate_hz", "")
        if rate is not None and rate <= 0:
            self.fail("control_rate_hz", f"{rate} is not a positive rate")
        for section in ("images", "state", "action"):
            if section not in raw:
                self.fail(section, "missing table")
        action = self.action(raw["action"])
        return {
            "name": name, "description": self.string(raw, "description", "") or "", "builders": list(builders),
            "control_rate_hz": rate, "step_id": self.ref(raw, "step_id", "", 1, required=False),
            "images": self.images(raw["images"]), "state": self.state(raw["state"]), "action": action,
            "language": self.language(raw.get("language", {})),
            "filter": self.filter(raw["filter"]) if "filter" in raw else None,
        }

    def images(self, raw) -> dict:
        raw = self.table(raw, "images", ("primary", "wrist"))
        primary = self.ref(raw, "primary", "images", None)
        wrist = self.ref(raw, "wrist", "images", None, required=False) if raw.get("wrist") != "" else None
        for key, value in (("primary", primary), ("wrist", wrist)):
            if value is not None and parse_ref(value)[1] is not None:
                self.fail(f"images.{key}", f"{value!r}: an image key takes no index")
        return {"primary": primary, "wrist": wrist}

    def rotation(self, raw: dict, field: str) -> tuple[str, str, str]:
        """(rotation REF, format, angle unit) of a state or action table."""
        fmt = self.string(raw, "rotation_format", field) or "euler_xyz"
        try:
            size = format_size(fmt)
        except ValueError as e:
            self.fail(f"{field}.rotation_format", str(e))
        unit = self.string(raw, "angle_unit", field, choices=("rad", "deg"))
        angles = fmt.startswith("euler_") or fmt == "rotvec"
        if unit is not None and not angles:
            self.fail(f"{field}.angle_unit", f"applies to euler_* and rotvec rotations, not {fmt}")
        return self.ref(raw, "rotation", field, size), fmt, (unit or "rad") if angles else None

    def state(self, raw) -> dict:
        raw = self.table(raw, "state", ("position", "rotation", "rotation_format", "angle_unit", "fingers",
                                        "gripper"))
        position = self.ref(raw, "position", "state", 3)
        rotation, fmt, unit = self.rotation(raw, "state")
        if "gripper" not in raw:
            self.fail("state.gripper", "missing table: how the observed gripper state is read")
        return {"position": position, "rotation": rotation, "rotation_format": fmt, "angle_unit": unit,
                "fingers": self.ref(raw, "fingers", "state", 2, required=False),
                "gripper": self.gripper(raw["gripper"], "state.gripper",
                                        ("binary", "continuous", "previous_action"))}

    def action(self, raw) -> dict:
        raw = self.table(raw, "action", ("encoding", "position", "rotation", "rotation_format", "angle_unit",
                                         "delta_from", "delta_frame", "fixed_scale", "gripper"))
        encoding = raw.get("encoding")
        if encoding in JOINT_ENCODINGS:
            self.fail("action.encoding", f"{encoding!r} is refused: Seer predicts end-effector deltas (xyz + "
                                         f"Euler); turn the joint actions into end-effector targets (forward "
                                         f"kinematics) and declare absolute_eef, or name the data set's EEF keys")
        encoding = self.string(raw, "encoding", "action", required=True, choices=("delta_eef", "absolute_eef"))
        position = self.ref(raw, "position", "action", 3)
        rotation, fmt, unit = self.rotation(raw, "action")
        absolute = encoding == "absolute_eef"
        for key in ("delta_from", "delta_frame"):
            if key in raw and not absolute:
                self.fail(f"action.{key}", "applies to encoding = 'absolute_eef' only")
        scale = raw.get("fixed_scale", [1.0] * 6)
        if (not isinstance(scale, list) or len(scale) != 6
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0 for x in scale)):
            self.fail("action.fixed_scale", f"expected 6 positive multipliers (position x3, rotation x3), got "
                                            f"{scale!r}")
        if "gripper" not in raw:
            self.fail("action.gripper", "missing table: how the gripper command is read")
        return {"encoding": encoding, "position": position, "rotation": rotation, "rotation_format": fmt,
                "angle_unit": unit,
                "delta_from": (self.string(raw, "delta_from", "action", choices=("previous_target", "state"))
                               or "previous_target") if absolute else None,
                "delta_frame": (self.string(raw, "delta_frame", "action", choices=("local", "world"))
                                or "local") if absolute else None,
                "fixed_scale": [float(x) for x in scale],
                "gripper": self.gripper(raw["gripper"], "action.gripper",
                                        ("continuous", "binary", "relative", "observed_changes"))}

    def gripper(self, raw, field: str, types: tuple[str, ...]) -> dict:
        raw = self.table(raw, field, ("type", "key", "open", "closed", "threshold"))
        kind = self.string(raw, "type", field, required=True, choices=types)
        if kind == "previous_action":
            extra = sorted(set(raw) - {"type"})
            if extra:
                self.fail(f"{field}.{extra[0]}", "a previous_action gripper state reads no key of its own")
            return {"type": kind, "key": None, "open": None, "closed": None, "threshold": None}
        key = self.ref(raw, "key", field, 1)
        open_value = self.number(raw, "open", field, required=True)
        closed_value = self.number(raw, "closed", field, required=True)
        if open_value == closed_value:
            self.fail(f"{field}.closed", f"equals open ({open_value}): one value cannot mean both")
        threshold = self.number(raw, "threshold", field)
        if threshold is not None and kind not in ("binary", "relative"):
            self.fail(f"{field}.threshold", f"applies to binary and relative grippers, not {kind}")
        if kind == "binary":
            threshold = (open_value + closed_value) / 2 if threshold is None else threshold
            if not min(open_value, closed_value) < threshold < max(open_value, closed_value):
                self.fail(f"{field}.threshold", f"{threshold} does not lie between open ({open_value}) and "
                                                f"closed ({closed_value})")
        elif kind == "relative":
            if min(open_value, closed_value) >= 0 or max(open_value, closed_value) <= 0:
                self.fail(f"{field}.open", f"relative commands keep at 0, so open ({open_value}) and closed "
                                           f"({closed_value}) must have opposite signs")
            threshold = 0.05 * abs(open_value - closed_value) if threshold is None else threshold
        return {"type": kind, "key": key, "open": open_value, "closed": closed_value, "threshold": threshold}

    def language(self, raw) -> dict:
        raw = self.table(raw, "language", ("keys", "instruction"))
        keys, text = raw.get("keys"), self.string(raw, "instruction", "language")
        if (keys is None) == (text is None):
            self.fail("language", "give either keys = [text keys] or instruction = \"one fixed text\" ('' for none)")
        if keys is not None:
            if not isinstance(keys, list) or not keys:
                self.fail("language.keys", f"expected a non-empty list of text keys, got {keys!r}")
            for i, k in enumerate(keys):
                self.ref({"k": k}, "k", f"language.keys[{i}]", None, prefixes=("steps/", "episode_metadata/"))
                if parse_ref(k)[1] is not None:
                    self.fail(f"language.keys[{i}]", f"{k!r}: a text key takes no index")
        return {"keys": [k.strip() for k in keys] if keys is not None else None, "instruction": text}

    def filter(self, raw) -> dict:
        raw = self.table(raw, "filter", ("key", "contains", "equals", "reason"))
        key = self.ref(raw, "key", "filter", None, prefixes=("episode_metadata/",))
        if parse_ref(key)[1] is not None:
            self.fail("filter.key", f"{key!r}: a filter key takes no index")
        contains = self.string(raw, "contains", "filter")
        equals = raw.get("equals")
        if (contains is None) == (equals is None):
            self.fail("filter", "give either contains = \"text\" or equals = VALUE")
        if equals is not None and not isinstance(equals, (bool, int, float, str)):
            self.fail("filter.equals", f"expected a string, number or boolean, got {equals!r}")
        default = f"{key} does not contain {contains!r}" if contains is not None else f"{key} is not {equals!r}"
        return {"key": key, "contains": contains, "equals": equals,
                "reason": self.string(raw, "reason", "filter") or default}


# ------------------------------------------------------------------------------------------------ loading
def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def read_toml(path: str) -> dict:
    """A spec file's raw table with its `extends` chain merged in."""
    return _raw(os.path.abspath(path), [])


def _raw(path: str, seen: list[str]) -> dict:
    from data_pipelines.standardize import shipped_path

    if path in seen or len(seen) >= MAX_EXTENDS:
        raise SpecError(seen[0], "extends", f"loops or nests deeper than {MAX_EXTENDS}: {' -> '.join(seen + [path])}")
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise SpecError(seen[-1] if seen else path, "extends" if seen else None,
                        f"spec file {path} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(path, None, f"not valid TOML: {e}") from None
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    if not isinstance(parent, str):
        raise SpecError(path, "extends", f"expected a shipped spec's name or a .toml path, got {parent!r}")
    if parent.endswith(".toml"):
        parent_path = os.path.join(os.path.dirname(path), os.path.expanduser(parent))
    else:
        try:
            parent_path = shipped_path(parent)
        except KeyError as e:
            raise SpecError(path, "extends", e.args[0]) from None
    return _merge(_raw(os.path.abspath(parent_path), seen + [path]), raw)


def normalize(raw: dict, source: str) -> dict:
    """The checked spec with every default filled in (JSON-able; `normalize(normalize(x)) == normalize(x)`)."""
    return _Checker(source).top(raw)


def load(path: str) -> dict:
    """The normalized spec of a TOML file."""
    return normalize(read_toml(path), os.path.abspath(path))
