"""A blocking client of the policy server (any openpi-protocol client works too; this one knows `reset`).

  with PolicyClient("127.0.0.1", 8000) as client:
      print(client.metadata["observation_spec"])
      client.reset()                                    # the next observation starts an episode
      reply = client.infer({"rgb_static": img, "rgb_gripper": wrist, "state": state, "prompt": "open the drawer"})
      reply["actions"]                                  # (7,) float32
"""

from __future__ import annotations

import contextlib
from typing import Any, Mapping

from websockets.sync.client import connect

from seer_jax.serve import wire


class ServerError(RuntimeError):
    """The server answered with an error text frame (and closed the connection)."""


class PolicyClient:
    def __init__(self, host: str = "127.0.0.1", port: int = 8000, *, open_timeout: float = 30.0,
                 max_size: int | None = None):
        self.uri = host if host.startswith("ws") else f"ws://{host}:{port}"
        self._stack = contextlib.ExitStack()  # holds the connection's context (websockets >= 17 wants one)
        self._ws = self._stack.enter_context(connect(self.uri, compression=None, max_size=max_size,
                                                     open_timeout=open_timeout))
        self.metadata: dict = wire.unpackb(self._ws.recv())
        self._reset_next = False

    def reset(self) -> None:
        """Start a new episode with the next observation (sent as `reset: true`)."""
        self._reset_next = True

    def infer(self, obs: Mapping[str, Any]) -> dict:
        """Send one observation (see `seer_jax.serve.protocol`), return the response."""
        message = dict(obs)
        if self._reset_next:
            message["reset"] = True
        self._ws.send(wire.packb(message))
        reply = self._ws.recv()
        if isinstance(reply, str):
            raise ServerError(reply)
        self._reset_next = False
        return wire.unpackb(reply)

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> "PolicyClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
