"""Policy servers and clients: chip_vla's (round trip = in-process inference, schema errors, a server killed
mid-rollout) and Isaac-GR00T's protocol (against a stand-in server written here from its service code)."""

from __future__ import annotations

import io
import os
import socket
import subprocess
import sys
import textwrap
import threading
import time

import msgpack
import numpy as np
import pytest

from chip_vla import layout
from chip_vla.runtime.serving.policy_client import (
    HoldingChunkSource,
    PolicyClient,
    PolicySchemaError,
    PolicyServerError,
    PolicyTimeoutError,
)
from chip_vla.runtime.serving.policy_protocol import Schema
from chip_vla.runtime.serving.policy_server import PolicyServer, StubPolicy

zmq = pytest.importorskip("zmq")
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def observation(seed: int = 0, size: int = 96, instruction: str = "wipe the board") -> dict:
    rng = np.random.default_rng(seed)
    return {"images": rng.integers(0, 256, (2, 3, size, size), dtype=np.uint8),
            "state": rng.normal(size=layout.STATE_DIM).astype(np.float32), "instruction": instruction}


@pytest.fixture
def stub_server():
    server = PolicyServer(StubPolicy(), "tcp://127.0.0.1:*").start()
    client = PolicyClient(server.endpoint, timeout_s=5.0)
    yield server, client
    client.close()
    server.stop()


# ----------------------------------------------------------------------------- chip_vla server
def test_round_trip_equals_in_process_inference(tmp_path):
    import torch
    from test_model_helpers import tiny_config, unit_stats

    from chip_vla.model.checkpoint import load_policy, save_pretrained
    from chip_vla.model.modeling_chip_vla import ChipVLAPolicy
    from chip_vla.runtime.serving.policy_server import serve_checkpoint

    torch.manual_seed(0)
    instr = ["wipe the board", "lift the box"]
    ckpt = save_pretrained(ChipVLAPolicy.create(tiny_config(), unit_stats(), instr), tmp_path / "ckpt")
    server = serve_checkpoint(ckpt, "tcp://127.0.0.1:*").start()
    client = PolicyClient(server.endpoint, timeout_s=30.0)
    try:
        local = load_policy(ckpt)
        schema = client.info()
        assert (schema.image_size, schema.chunk, schema.action_dim, schema.instructions) == (32, 16, 35, tuple(instr))
        obs = observation(1, size=32, instruction="lift the box")
        noise = np.random.default_rng(7).standard_normal((16, 35)).astype(np.float32)
        remote = client.predict(obs, noise=noise)
        here = local.predict_action_chunk(obs, noise=noise[None]).numpy()[0]
        np.testing.assert_allclose(remote, here, atol=1e-6)
        assert np.abs(remote).max() > 0  # a real chunk, not zeros
        # server-side noise from a seed: numpy default_rng(seed).standard_normal((1, H, 35))
        seeded = client.predict(obs, seed=11)
        here = local.predict_action_chunk(obs, noise=np.random.default_rng(11).standard_normal((1, 16, 35))
                                          .astype(np.float32)).numpy()[0]
        np.testing.assert_allclose(seeded, here, atol=1e-6)
        # an instruction the policy cannot encode is a policy error, and the server keeps serving
        with pytest.raises(PolicyServerError, match="PolicyError"):
            client.predict(observation(2, 32, instruction="dance"))
        assert client.ping()
    finally:
        client.close()
        server.stop()


def test_stub_round_trip_is_exact(stub_server):
    _, client = stub_server
    obs = observation(3)
    want = StubPolicy().predict_action_chunk(obs)[0]
    np.testing.assert_array_equal(client.predict(obs), want)
    assert client.predict_action_chunk(obs).shape == (1, 16, 35)


@pytest.mark.parametrize("mutate,match", [
    (lambda o: o.update(images=o["images"][:, :, :64]), r"'obs.images' has shape \(2, 3, 64, 96\), expected \(2, 3, 96, 96\)"),
    (lambda o: o.update(images=o["images"].astype(np.float32)), r"'obs.images' has dtype float32, expected u"),
    (lambda o: o.update(state=o["state"][:57]), r"'obs.state' has shape \(57,\), expected \(58,\)"),
    (lambda o: o.pop("instruction"), r"missing \['instruction'\]"),
    (lambda o: o.update(lidar=np.zeros(3)), r"unknown keys \['lidar'\]"),
    (lambda o: o.update(state=np.full(58, np.nan, np.float32)), "NaN"),
])
def test_server_rejects_bad_requests_by_field(stub_server, mutate, match):
    _, client = stub_server
    obs = observation(4)
    mutate(obs)
    with pytest.raises(PolicyServerError, match=match) as e:
        client.predict(obs)
    assert e.value.kind == "SchemaError"
    assert client.ping()  # still serving


def test_server_answers_garbage_and_wrong_versions(stub_server):
    server, _ = stub_server
    from chip_vla.runtime.serving import msgpack_codec

    for raw, match in ((b"\xc1garbage", "not a msgpack message"),
                       (msgpack_codec.pack({"v": 2, "id": 1, "endpoint": "ping"}), "speaks protocol 1"),
                       (msgpack_codec.pack({"v": 1, "id": 1, "endpoint": "dance"}), "endpoints are: predict")):
        reply = msgpack_codec.unpack(server.handle(raw))
        assert reply["ok"] is False and reply["error"]["type"] == "SchemaError"
        assert match in reply["error"]["message"]


def _fake_rep(reply_fn):
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REP)
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    stop = threading.Event()

    def loop():
        from chip_vla.runtime.serving import msgpack_codec

        while not stop.is_set():
            if sock.poll(50):
                req = msgpack_codec.unpack(sock.recv())
                sock.send(msgpack_codec.pack(reply_fn(req)))
        sock.close(0)
        ctx.term()

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return f"tcp://127.0.0.1:{port}", stop


@pytest.mark.parametrize("reply,match", [
    (lambda r: {"v": 1, "id": r["id"], "ok": True, "actions": np.zeros((16, 34), np.float32)},
     r"'actions' has shape \(16, 34\), expected \(16, 35\)"),
    (lambda r: {"v": 1, "id": r["id"], "ok": True, "chunk": np.zeros((16, 35), np.float32)}, "has no 'actions'"),
    (lambda r: {"v": 2, "id": r["id"], "ok": True}, "protocol version 2"),
    (lambda r: {"v": 1, "id": r["id"] + 5, "ok": True}, "does not match request id"),
])
def test_client_rejects_a_server_with_the_wrong_schema(reply, match):
    endpoint, stop = _fake_rep(reply)
    client = PolicyClient(endpoint, timeout_s=5.0, schema=Schema())
    try:
        with pytest.raises(PolicySchemaError, match=match):
            client.predict(observation(5))
    finally:
        client.close()
        stop.set()


SERVER_SCRIPT = textwrap.dedent("""
    import sys
    from chip_vla.runtime.serving.policy_server import PolicyServer, StubPolicy
    s = PolicyServer(StubPolicy(), f"tcp://127.0.0.1:{sys.argv[1]}")
    print("ready", flush=True)
    s.serve_forever()
""")


def _spawn_server(port: int) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", SERVER_SCRIPT, str(port)], cwd=REPO, stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def test_server_killed_mid_rollout_client_holds_and_reports():
    port = free_port()
    proc = _spawn_server(port)
    client = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_s=0.3, schema=Schema())
    fallback = np.arange(35, dtype=np.float32)
    source = HoldingChunkSource(client, fallback_action=fallback, executed_steps=8)
    results = []
    try:
        for i in range(8):  # a mini rollout: one chunk request per re-plan
            if i == 3:
                proc.kill()  # SIGKILL, mid-rollout
                proc.wait()
            results.append(source.next(observation(i)))
        assert [r.fresh for r in results] == [True] * 3 + [False] * 5
        last_good = results[2].actions
        for r in results[3:]:
            np.testing.assert_array_equal(r.actions, np.repeat(last_good[7][None], 16, 0))  # holds the last executed
            assert "PolicyTimeoutError" in r.error and "no reply" in r.error
        assert source.failures == 5 and len(source.events) == 5
        proc = _spawn_server(port)  # the server comes back: the client reconnects by itself
        deadline = time.monotonic() + 20
        r = source.next(observation(9))
        while not r.fresh and time.monotonic() < deadline:
            r = source.next(observation(9))
        assert r.fresh and client.reconnects >= 5
        np.testing.assert_array_equal(r.actions, StubPolicy().predict_action_chunk(observation(9))[0])
    finally:
        proc.kill()
        proc.wait()
        client.close()


def test_holding_before_the_first_chunk_uses_the_fallback():
    client = PolicyClient(f"tcp://127.0.0.1:{free_port()}", timeout_s=0.2, schema=Schema())  # nobody there
    try:
        r = HoldingChunkSource(client, fallback_action=np.ones(35)).next(observation(0))
        assert not r.fresh and r.actions.shape == (16, 35) and np.all(r.actions == 1.0)
        with pytest.raises(PolicyTimeoutError):
            client.predict(observation(0))
    finally:
        client.close()


# ----------------------------------------------------------------------------- Isaac-GR00T protocol
def _np_to_msg(obj):  # Isaac-GR00T MsgSerializer.encode_custom_classes
    if isinstance(obj, np.ndarray):
        buf = io.BytesIO()
        np.save(buf, obj, allow_pickle=False)
        return {"__ndarray_class__": True, "as_npy": buf.getvalue()}
    return obj


def _msg_to_np(obj):  # Isaac-GR00T MsgSerializer.decode_custom_classes
    if "__ndarray_class__" in obj:
        return np.load(io.BytesIO(obj["as_npy"]), allow_pickle=False)
    return obj


class Gr00tStandIn:
    """BaseInferenceServer + RobotInferenceServer behaviour: endpoint routing, ping/kill, errors as {"error": str}."""

    def __init__(self, drop: str | None = None) -> None:
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.REP)
        self.port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.running, self.drop, self.seen = True, drop, []
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def get_action(self, obs: dict) -> dict:
        self.seen.append(obs)
        for k in ("video.left", "video.right"):
            if obs[k].shape[0] != 1 or obs[k].shape[-1] != 3 or obs[k].dtype != np.uint8:
                raise ValueError(f"{k} must be (T, H, W, 3) uint8, got {obs[k].shape} {obs[k].dtype}")
        if not isinstance(obs["annotation.human.action.task_description"], list):
            raise ValueError("annotation must be a list of strings")
        t = np.arange(16, dtype=np.float32)[:, None]
        out = {}
        for f in layout.ACTION_FIELDS:
            out[f"action.{f.name.replace('.', '_')}"] = np.zeros((16, f.size), np.float32)
        out["action.head_pos"] = obs["state.head_pos"] + 0.01 * t  # follows the state: a key mix-up shows
        out["action.right_wrist_pos"] = obs["state.right_wrist_pos"] - 0.02 * t
        rot = np.tile(np.array([2.0, 0, 0, 0, 3.0, 0], np.float32), (16, 1))  # unnormalised identity rows
        for p in ("head", "left_wrist", "right_wrist"):
            out[f"action.{p}_rot6d"] = rot
        out["action.right_compliance"] = np.full((16, 1), 0.08, np.float32)  # out of range: the client clamps
        out["action.base_height"] = np.full((16, 1), obs["state.joints"][0, 3], np.float32)
        if self.drop:
            out.pop(self.drop)
        return out

    def run(self) -> None:
        endpoints = {"ping": (lambda: {"status": "ok", "message": "Server is running"}, False),
                     "kill": (self.kill, False), "get_action": (self.get_action, True),
                     "get_modality_config": (lambda: {"video": {"modality_keys": ["video.left", "video.right"]}},
                                             False)}
        while self.running:
            if not self.sock.poll(50):
                continue
            try:
                req = msgpack.unpackb(self.sock.recv(), object_hook=_msg_to_np)
                ep = req.get("endpoint", "get_action")
                if ep not in endpoints:
                    raise ValueError(f"Unknown endpoint: {ep}")
                fn, needs = endpoints[ep]
                result = fn(req.get("data", {})) if needs else fn()
                self.sock.send(msgpack.packb(result, default=_np_to_msg))
            except Exception as e:
                self.sock.send(msgpack.packb({"error": str(e)}, default=_np_to_msg))
        self.sock.close(0)
        self.ctx.term()

    def kill(self):
        self.running = False
        return {}


def test_gr00t_client_against_stand_in():
    from chip_vla.runtime.serving.gr00t_client import Gr00tChipPolicy, Gr00tClient

    server = Gr00tStandIn()
    client = Gr00tClient(port=server.port, timeout_ms=5000)
    try:
        assert client.ping()
        assert client.get_modality_config()["video"]["modality_keys"] == ["video.left", "video.right"]
        obs = observation(6, size=32)
        chunk = Gr00tChipPolicy(client).predict(obs)
        sent = server.seen[-1]
        assert set(sent) == {"video.left", "video.right", "annotation.human.action.task_description"} | {
            f"state.{f.name.replace('.', '_')}" for f in layout.STATE_FIELDS}
        np.testing.assert_array_equal(sent["video.right"][0], obs["images"][1].transpose(1, 2, 0))
        np.testing.assert_allclose(sent["state.left_wrist_rot6d"][0], obs["state"][layout.STATE["left_wrist.rot6d"]])
        assert sent["annotation.human.action.task_description"] == ["wipe the board"]
        t = np.arange(16)[:, None]
        A = layout.ACTION
        np.testing.assert_allclose(chunk[:, A["head.pos"]], obs["state"][layout.STATE["head.pos"]] + 0.01 * t, atol=1e-6)
        np.testing.assert_allclose(chunk[:, A["right_wrist.pos"]],
                                   obs["state"][layout.STATE["right_wrist.pos"]] - 0.02 * t, atol=1e-6)
        np.testing.assert_allclose(chunk[:, A["left_wrist.rot6d"]], np.tile([1, 0, 0, 0, 1, 0], (16, 1)), atol=1e-6)
        np.testing.assert_allclose(chunk[:, A["right.compliance"]], layout.COMPLIANCE_MAX)
        np.testing.assert_allclose(chunk[:, A["base.height"]], obs["state"][3], atol=1e-6)
    finally:
        client.kill_server()
        client.close()


def test_gr00t_schema_mismatch_and_server_error():
    from chip_vla.runtime.serving.gr00t_client import (
        Gr00tChipPolicy,
        Gr00tClient,
        Gr00tSchemaError,
        Gr00tServerError,
    )

    server = Gr00tStandIn(drop="action.base_height")
    client = Gr00tClient(port=server.port, timeout_ms=5000)
    try:
        with pytest.raises(Gr00tSchemaError, match=r"lacks \['action.base_height'\]"):
            Gr00tChipPolicy(client).predict(observation(7, size=32))
        with pytest.raises(Gr00tServerError, match="Unknown endpoint: dance"):
            client.call_endpoint("dance")
        with pytest.raises(Gr00tSchemaError, match=r"images have shape \(3, 3, 32, 32\)"):
            Gr00tChipPolicy(client).predict({**observation(7, 32), "images": np.zeros((3, 3, 32, 32), np.uint8)})
    finally:
        client.kill_server()
        client.close()


def test_gr00t_timeout_then_reconnect():
    from chip_vla.runtime.serving.gr00t_client import Gr00tClient, Gr00tTimeoutError

    ctx = zmq.Context()
    silent = ctx.socket(zmq.REP)  # receives, never answers
    port = silent.bind_to_random_port("tcp://127.0.0.1")
    client = Gr00tClient(port=port, timeout_ms=200)
    try:
        with pytest.raises(Gr00tTimeoutError, match="within 200 ms"):
            client.get_action({"state.joints": np.zeros((1, 29))})
        assert client.reconnects == 1
        assert not client.ping()  # still silent: a timeout, reported as False
    finally:
        client.close()
        silent.close(0)
        ctx.term()
