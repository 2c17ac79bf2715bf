"""What the policy server's messages hold: observation keys, the metadata, the response.

One connection is one robot (N = 1); arrays carry no batch axis. Observation (a msgpack map):
  rgb_static   uint8 (H, W, 3)    static / third-person camera
  rgb_gripper  uint8 (H', W', 3)  wrist camera
  state        float32 (7,)       EEF xyz, Euler xyz, gripper (+1 open / -1 closed); (8,) with two finger
                                  widths for gripper_width models. Other real dtypes are cast.
  prompt       str                the instruction; only an episode's first observation's prompt is used
  reset        bool (optional)    True: this observation starts a new episode (the first one always does)
Response: actions float32 (7,) (de-normalised arm + gripper +1 open / -1 close), action_chunk float32 (A, 7)
(the newest chunk: arm + gripper open probability), episode_step (1 = the episode's first observation) and
server_timing {"infer_ms"}. The metadata sent on connect describes all of this (`metadata`).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from seer_jax.policy import ACTION_NAMES, Policy

OBS_KEYS = ("rgb_static", "rgb_gripper", "state", "prompt", "reset")
PROTOCOL = "openpi-websocket-msgpack-numpy"


class ProtocolError(ValueError):
    """An observation message lacks a key or has a value of the wrong kind."""


def observation_spec(policy: Policy) -> dict:
    """key -> {"shape", "dtype", "doc"[, "optional"]}; an image dimension the policy does not fix is None."""
    shapes = policy.image_shapes or {}
    cam = lambda key: [*shapes.get(key, (None, None)), 3]  # noqa: E731
    return {
        "rgb_static": {"shape": cam("rgb_static"), "dtype": "uint8", "doc": "static / third-person camera, RGB"},
        "rgb_gripper": {"shape": cam("rgb_gripper"), "dtype": "uint8", "doc": "wrist camera, RGB"},
        "state": {"shape": [policy.state_dim], "dtype": "float32",
                  "doc": "EEF xyz, Euler xyz, gripper +1 open / -1 closed" if policy.state_dim == 7
                  else "EEF xyz, Euler xyz, two finger widths"},
        "prompt": {"shape": [], "dtype": "str", "doc": "instruction; the episode's first one is used"},
        "reset": {"shape": [], "dtype": "bool", "optional": True,
                  "doc": "true: this observation starts a new episode (the connection's first one always does)"},
    }


def metadata(policy: Policy, max_message_bytes: int, extra: Mapping[str, Any] | None = None) -> dict:
    a = policy.chunk_len
    return {
        "protocol": PROTOCOL,
        "policy": "seer-jax",
        "observation_spec": observation_spec(policy),
        "action_spec": {
            "actions": {"shape": [7], "dtype": "float32", "names": list(ACTION_NAMES),
                        "doc": "execute now: arm delta (dataset units), gripper +1 open / -1 close"},
            "action_chunk": {"shape": [a, 7], "dtype": "float32", "names": list(ACTION_NAMES),
                             "doc": "the newest predicted chunk: arm deltas, gripper open probability"},
            "episode_step": {"shape": [], "dtype": "int64", "doc": "1 for the episode's first observation"},
            "server_timing": {"infer_ms": "policy step time in milliseconds"},
        },
        "execution": {"mode": "temporal_ensembling" if policy.temporal_ensembling else "first_action",
                      "ensembling_temp": policy.ensembling_temp, "chunk_len": a},
        "max_message_bytes": int(max_message_bytes),
        "instructions": policy.known_instructions(),
        **dict(extra or {}),
    }


def _image(msg: Mapping, key: str, spec: dict) -> np.ndarray:
    x = msg[key]
    want = f"uint8 {tuple(spec['shape'])}"
    if not isinstance(x, np.ndarray) or x.dtype != np.uint8 or x.ndim != 3 or x.shape[2] != 3 or any(
            s is not None and s != d for s, d in zip(spec["shape"], x.shape)):
        got = f"{x.dtype} {x.shape}" if isinstance(x, np.ndarray) else type(x).__name__
        raise ProtocolError(f"{key} must be an array {want}, got {got}")
    return x[None]


def decode_observation(msg: Any, policy: Policy) -> tuple[dict, bool]:
    """A decoded message -> (the policy's batched observation, reset)."""
    if not isinstance(msg, Mapping):
        raise ProtocolError(f"an observation is a map with keys {OBS_KEYS}, got {type(msg).__name__}")
    keys = {k.decode() if isinstance(k, bytes) else k for k in msg}
    msg = {k.decode() if isinstance(k, bytes) else k: v for k, v in msg.items()}
    missing = [k for k in OBS_KEYS if k not in keys and k != "reset"]
    unknown = sorted(str(k) for k in keys - set(OBS_KEYS))
    if missing or unknown:
        raise ProtocolError(f"observation keys: missing {missing}, unknown {unknown}; expected {list(OBS_KEYS)} "
                            f"(reset optional)")
    spec = observation_spec(policy)
    state = np.asarray(msg["state"]) if isinstance(msg["state"], (np.ndarray, list)) else None
    if state is None or state.shape != (policy.state_dim,) or state.dtype.kind not in "iuf":
        got = f"{state.dtype} {state.shape}" if state is not None else type(msg["state"]).__name__
        raise ProtocolError(f"state must be an array float32 ({policy.state_dim},), got {got}")
    prompt = msg["prompt"]
    if isinstance(prompt, bytes):
        prompt = prompt.decode("utf-8", errors="replace")
    if not isinstance(prompt, str):
        raise ProtocolError(f"prompt must be a str, got {type(prompt).__name__}")
    reset = msg.get("reset", False)
    if isinstance(reset, np.ndarray) and reset.shape == ():
        reset = reset.item()
    if not isinstance(reset, (bool, np.bool_)):
        raise ProtocolError(f"reset must be a bool, got {type(reset).__name__}")
    obs = {"rgb_static": _image(msg, "rgb_static", spec["rgb_static"]),
           "rgb_gripper": _image(msg, "rgb_gripper", spec["rgb_gripper"]),
           "state": state.astype(np.float32)[None], "instruction": [prompt]}
    return obs, bool(reset)


def response(outputs: Mapping[str, np.ndarray], episode_step: int, infer_ms: float) -> dict:
    return {"actions": np.asarray(outputs["actions"][0], np.float32),
            "action_chunk": np.asarray(outputs["chunk"][0], np.float32),
            "episode_step": int(episode_step), "server_timing": {"infer_ms": float(infer_ms)}}
