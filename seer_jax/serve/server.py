"""The websocket policy server (openpi's protocol; messages in `seer_jax.serve.protocol`).

On connect the server sends the metadata (msgpack); then every binary msgpack observation is answered with
a msgpack response. A bad message (not msgpack, a text frame, missing or unknown keys, a wrong shape or
dtype, a non-finite state, more than `max_message_bytes`) is answered with a text frame naming the problem,
and that connection is closed (code 1011); the server and other connections go on. Each connection has its
own episode (a fresh policy); `reset: true` in an observation starts a new one. `GET /healthz` answers 200.
Inference runs on the event loop, one request at a time, so connections share the device in turn.
"""

from __future__ import annotations

import asyncio
import http
import logging
import math
import threading
import time
import traceback
from typing import Any, Callable, Mapping

from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.frames import CloseCode

from seer_jax.policy import ObservationError, Policy
from seer_jax.serve import protocol, wire

log = logging.getLogger(__name__)
FALLBACK_MAX_MESSAGE_BYTES = 64 << 20  # when the policy accepts cameras of any size


def default_max_message_bytes(policy: Policy) -> int:
    """Twice the two camera images plus 1 MiB, for a policy with fixed camera shapes."""
    if not policy.image_shapes:
        return FALLBACK_MAX_MESSAGE_BYTES
    return 2 * sum(math.prod(hw) * 3 for hw in policy.image_shapes.values()) + (1 << 20)


class PolicyServer:
    """Serve `make_policy()` (called once per connection, N = 1) on ws://host:port.

    `serve_forever()` blocks; `start()` runs the server on a background thread and returns once it listens
    (`port` then holds the bound port, useful with port 0); `stop()` ends it.
    """

    def __init__(self, make_policy: Callable[[], Policy], host: str = "127.0.0.1", port: int = 8000, *,
                 max_message_bytes: int | None = None, extra_metadata: Mapping[str, Any] | None = None):
        self._make_policy = make_policy
        probe = make_policy()
        if probe.num_worlds != 1:
            raise ValueError(f"a served policy has one world per connection, got num_worlds={probe.num_worlds}")
        self.host, self.port = host, port
        self.max_message_bytes = int(max_message_bytes or default_max_message_bytes(probe))
        self.metadata = protocol.metadata(probe, self.max_message_bytes, extra_metadata)
        self._packed_metadata = wire.packb(self.metadata)
        self._server = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    # ---- one connection -------------------------------------------------------------------------------------
    def _answer(self, policy: Policy, message) -> bytes:
        if isinstance(message, str):
            raise protocol.ProtocolError("observations are binary msgpack frames, not text")
        if len(message) > self.max_message_bytes:
            raise protocol.ProtocolError(f"the message has {len(message)} bytes, more than the server's limit "
                                         f"of {self.max_message_bytes} (metadata max_message_bytes)")
        obs, reset = protocol.decode_observation(wire.unpackb(message), policy)
        if reset:
            policy.reset()
        start = time.perf_counter()
        outputs = policy.infer(obs)
        infer_ms = (time.perf_counter() - start) * 1e3
        return wire.packb(protocol.response(outputs, policy.episode_steps[0], infer_ms))

    async def _handle(self, connection: ServerConnection) -> None:
        peer = connection.remote_address
        log.info("connection from %s", peer)
        policy = self._make_policy()
        try:
            await connection.send(self._packed_metadata)
            async for message in connection:
                try:
                    reply = self._answer(policy, message)
                except (protocol.ProtocolError, wire.WireError, ObservationError) as e:
                    await self._fail(connection, f"{type(e).__name__}: {e}")
                    return
                except Exception:  # noqa: BLE001 - any failure goes back to the client, the server stays up
                    log.exception("policy step failed for %s", peer)
                    await self._fail(connection, traceback.format_exc())
                    return
                await connection.send(reply)
        except ConnectionClosed:
            pass
        log.info("connection from %s closed", peer)

    @staticmethod
    async def _fail(connection: ServerConnection, text: str) -> None:
        log.warning("bad request from %s: %s", connection.remote_address, text.strip().splitlines()[-1])
        await connection.send(text)
        await connection.close(CloseCode.INTERNAL_ERROR, "bad request; the preceding text frame says why")

    @staticmethod
    def _health(connection: ServerConnection, request):
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        return None

    # ---- running --------------------------------------------------------------------------------------------
    async def _serve(self, ready: threading.Event | None = None) -> None:
        # frames up to 4x the limit are read whole so that an oversized one gets a text answer; beyond
        # that the websocket layer closes the connection itself (code 1009)
        async with serve(self._handle, self.host, self.port, process_request=self._health, compression=None,
                         max_size=4 * self.max_message_bytes) as server:
            self._server = server
            self.port = server.sockets[0].getsockname()[1]
            log.info("serving on ws://%s:%d", self.host, self.port)
            if ready is not None:
                ready.set()
            await server.wait_closed()

    def serve_forever(self) -> None:
        asyncio.run(self._serve())

    def start(self) -> "PolicyServer":
        ready, failure = threading.Event(), []
        self._loop = loop = asyncio.new_event_loop()

        def run():
            try:
                loop.run_until_complete(self._serve(ready))
            except BaseException as e:  # noqa: BLE001 - handed to the starting thread
                failure.append(e)
                ready.set()

        self._thread = threading.Thread(target=run, name="seer-jax-policy-server", daemon=True)
        self._thread.start()
        if not ready.wait(timeout=60) or failure:
            raise RuntimeError(f"the policy server could not listen on {self.host}:{self.port}: "
                               f"{failure[0] if failure else 'timed out'}")
        return self

    def stop(self) -> None:
        if self._loop is None or self._server is None:
            return
        self._loop.call_soon_threadsafe(self._server.close)
        self._thread.join(timeout=30)
        self._loop.close()
        self._loop = self._server = self._thread = None
