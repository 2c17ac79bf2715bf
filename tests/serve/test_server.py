"""The websocket server on loopback: protocol, episodes, served == direct policy, openpi's client, bad messages,
concurrency."""

import threading
import time
import urllib.request

import msgpack
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from seer_jax.config import get_preset
from seer_jax.export.reader import load_export
from seer_jax.export.writer import export_policy
from seer_jax.policy import Policy
from seer_jax.serve import wire
from seer_jax.serve.client import PolicyClient, ServerError
from seer_jax.serve.server import PolicyServer

CFG = get_preset("tiny")
S = CFG.model.image_size
HOST = "127.0.0.1"


@pytest.fixture(scope="module")
def export(tiny_params, tiny_table, tmp_path_factory):
    out = export_policy(tiny_params, CFG, tmp_path_factory.mktemp("serve") / "export",
                        instruction_features=tiny_table, temporal_ensembling=True)
    return load_export(out, tokenizer=None)


@pytest.fixture(scope="module")
def server(export):
    srv = PolicyServer(lambda: export.policy(1), HOST, 0, extra_metadata={"config_name": "tiny"}).start()
    yield srv
    srv.stop()


def _obs(rng, prompt="open the drawer", cams=None):
    """One world's observation as a client sends it; `cams` {"rgb_static": (H, W), ...}, default S x S."""
    cams = cams or {"rgb_static": (S, S), "rgb_gripper": (S, S)}
    return {"rgb_static": rng.integers(0, 256, (*cams["rgb_static"], 3), dtype=np.uint8),
            "rgb_gripper": rng.integers(0, 256, (*cams["rgb_gripper"], 3), dtype=np.uint8),
            "state": rng.normal(size=7).astype(np.float32), "prompt": prompt}


def _batch(obs):
    """A client's observation as the one-world batch a `Policy` steps on."""
    return {"rgb_static": obs["rgb_static"][None], "rgb_gripper": obs["rgb_gripper"][None],
            "state": obs["state"][None], "instruction": [obs["prompt"]]}


def test_metadata_describes_the_request(server):
    with PolicyClient(HOST, server.port) as client:
        meta = client.metadata
    spec = meta["observation_spec"]
    assert spec["rgb_static"] == {"shape": [S, S, 3], "dtype": "uint8", "doc": spec["rgb_static"]["doc"]}
    assert spec["state"]["shape"] == [7] and spec["prompt"]["dtype"] == "str" and spec["reset"]["optional"]
    assert meta["action_spec"]["actions"]["names"][-1] == "gripper"
    assert meta["action_spec"]["action_chunk"]["shape"] == [CFG.model.action_pred_steps, 7]
    assert meta["execution"]["mode"] == "temporal_ensembling"
    assert meta["config_name"] == "tiny" and meta["max_message_bytes"] == server.max_message_bytes
    assert meta["instructions"] == ["open the drawer", "push the block"]


def test_server_steps_equal_the_policy_and_reset_starts_an_episode(server, export):
    rng = np.random.default_rng(0)
    episode = [_obs(rng, prompt=["open the drawer", "push the block"][t % 2]) for t in range(6)]
    local = export.policy(1)
    with PolicyClient(HOST, server.port) as client:
        for t, obs in enumerate(episode):
            if t == 4:
                client.reset()
                local.reset()
            reply = client.infer(obs)
            want = local.infer(_batch(obs))
            np.testing.assert_allclose(reply["actions"], want["actions"][0], atol=1e-6)
            np.testing.assert_allclose(reply["action_chunk"], want["chunk"][0], atol=1e-6)
            assert reply["episode_step"] == (t + 1 if t < 4 else t - 3)
            assert reply["server_timing"]["infer_ms"] > 0
            assert reply["actions"].dtype == np.float32 and reply["actions"][6] in (-1.0, 1.0)


def test_served_actions_equal_the_direct_policy(tiny_params, tiny_table, tmp_path):
    """Raw camera frames (not the model's size) through export, wire, protocol and server give the actions of a
    Flax `Policy` built from the same params."""
    cams = {"rgb_static": (48, 64), "rgb_gripper": (40, 40)}
    export = load_export(export_policy(tiny_params, CFG, tmp_path / "export", instruction_features=tiny_table,
                                       temporal_ensembling=True, camera_shapes=cams), tokenizer=None)
    direct = Policy.from_params(tiny_params, CFG, instruction_features=tiny_table, temporal_ensembling=True,
                                tokenizer=None, image_shapes=cams)
    rng = np.random.default_rng(3)
    srv = PolicyServer(lambda: export.policy(1), HOST, 0).start()
    try:
        with PolicyClient(HOST, srv.port) as client:
            for t in range(6):
                obs = _obs(rng, ["open the drawer", "push the block"][t // 4], cams)
                if t == 4:
                    client.reset()
                    direct.reset()
                reply = client.infer(obs)
                want = direct.infer(_batch(obs))
                np.testing.assert_allclose(reply["actions"], want["actions"][0], atol=1e-5, err_msg=f"step {t}")
                np.testing.assert_allclose(reply["action_chunk"], want["chunk"][0], atol=1e-5, err_msg=f"step {t}")
    finally:
        srv.stop()


def test_openpi_client_drives_the_server(server):
    openpi = pytest.importorskip("openpi_client.websocket_client_policy")
    client = openpi.WebsocketClientPolicy(HOST, server.port)
    assert client.get_server_metadata()["observation_spec"]["prompt"]["dtype"] == "str"
    rng = np.random.default_rng(1)
    first = client.infer({**_obs(rng), "reset": True})
    second = client.infer(_obs(rng))
    assert first["actions"].shape == (7,) and second["action_chunk"].shape == (CFG.model.action_pred_steps, 7)
    assert (first["episode_step"], second["episode_step"]) == (1, 2)
    bad = _obs(rng)
    bad["state"] = bad["state"].astype(np.float64) * np.nan
    with pytest.raises(RuntimeError, match="non-finite"):
        client.infer(bad)


def _raw_exchange(port, payload, max_size=None):
    """Send one raw frame on a fresh connection; return the reply and whether the server closed afterwards."""
    with connect(f"ws://{HOST}:{port}", compression=None, max_size=max_size, open_timeout=30) as ws:
        wire.unpackb(ws.recv(timeout=30))
        ws.send(payload)
        reply = ws.recv(timeout=60)
        try:
            ws.recv(timeout=30)
            closed = False
        except ConnectionClosed:
            closed = True
    return reply, closed


def test_bad_messages_get_an_error_frame_and_the_next_connection_works(server):
    rng = np.random.default_rng(2)
    good = _obs(rng)
    nan_state = {**good, "state": np.array([0, 0, np.nan, 0, 0, 0, 1], np.float32)}
    pad = np.zeros(server.max_message_bytes + 1, np.uint8)
    cases = {
        "not valid msgpack": b"\xc1\x00\xff garbage",
        "binary msgpack frames, not text": "hello",
        "missing ['prompt']": wire.packb({k: v for k, v in good.items() if k != "prompt"}),
        "unknown ['camera']": wire.packb({**good, "camera": 1}),
        f"rgb_static must be an array uint8 ({S}, {S}, 3)": wire.packb({**good, "rgb_static": good["rgb_static"][:-1]}),
        "rgb_gripper must be an array uint8": wire.packb({**good, "rgb_gripper": good["rgb_gripper"].astype(np.int32)}),
        "non-finite value nan at (world, dim) (0, 2)": wire.packb(nan_state),
        "state must be an array float32 (7,)": wire.packb({**good, "state": np.zeros(6, np.float32)}),
        "needs": msgpack.packb({"__ndarray__": True, "data": b"\x00" * 5, "dtype": "<f4", "shape": [2]}),
        "is not sent": msgpack.packb({b"__ndarray__": True, b"data": b"\x00" * 8, b"dtype": "|O", b"shape": [1]}),
        "more than the server's limit": wire.packb({**good, "pad": pad}),
    }
    for expected, payload in cases.items():
        reply, closed = _raw_exchange(server.port, payload)
        assert isinstance(reply, str) and expected in reply, (expected, reply)
        assert closed, expected
        with PolicyClient(HOST, server.port) as client:  # the server stays up
            assert client.infer(good)["actions"].shape == (7,)


def test_client_raises_the_server_error(server):
    with PolicyClient(HOST, server.port) as client:
        with pytest.raises(ServerError, match="missing"):
            client.infer({"prompt": "open the drawer"})


def test_healthz(server):
    with urllib.request.urlopen(f"http://{HOST}:{server.port}/healthz", timeout=30) as r:
        assert r.status == 200 and r.read() == b"OK\n"


def test_16_concurrent_clients_200_steps(server):
    errors, replies = [], [0] * 16
    deadline = time.monotonic() + 240

    def worker(i):
        rng = np.random.default_rng(100 + i)
        try:
            with PolicyClient(HOST, server.port) as client:
                for t in range(200):
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"client {i} at step {t}: past the deadline")
                    if t == 100:
                        client.reset()
                    reply = client.infer(_obs(rng, prompt=["open the drawer", "push the block"][i % 2]))
                    if reply["episode_step"] != (t + 1 if t < 100 else t - 99) or not np.all(
                            np.isfinite(reply["actions"])):
                        raise AssertionError(f"client {i} step {t}: {reply}")
                    replies[i] += 1
        except Exception as e:  # noqa: BLE001 - collected and reported below
            errors.append(f"{type(e).__name__}: {e}")

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(16)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=max(1.0, deadline - time.monotonic() + 10))
    assert not errors, errors[:3]
    assert replies == [200] * 16
