"""Authenticated endpoints: loopback by default, CURVE on other interfaces, strangers get nothing and are logged."""

from __future__ import annotations

import logging
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from chip_vla import cli
from chip_vla.runtime.robot.cameras import StereoFrame, ZmqFramePublisher, ZmqFrameSource
from chip_vla.runtime.serving.auth import AuthConfig, AuthError, is_loopback, make_keys
from chip_vla.runtime.serving.policy_client import PolicyClient, PolicyTimeoutError
from chip_vla.runtime.serving.policy_server import DEFAULT_BIND, PolicyServer, StubPolicy
from chip_vla.teleop.sonic_message import PlannerMessage, encode_packed
from chip_vla.teleop.stream import StreamConfig, StreamInput


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("keys")
    out = {}
    for name in ("server", "client", "stranger"):
        out[name], out[f"{name}_secret"] = make_keys(d, name)
    (d / "authorized").mkdir()
    (d / "authorized/client.key").write_bytes(out["client"].read_bytes())
    out["authorized"] = d / "authorized"
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _server_auth(keys: dict[str, Path]) -> AuthConfig:
    return AuthConfig(secret_key=keys["server_secret"], authorized_keys=keys["authorized"])


def _client_auth(keys: dict[str, Path], who: str = "client", server: str = "server") -> AuthConfig:
    return AuthConfig(secret_key=keys[f"{who}_secret"], server_key=keys[server])


def test_default_bind_is_loopback_and_the_help_says_so(capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    assert DEFAULT_BIND.startswith("tcp://127.0.0.1:")
    server = PolicyServer(StubPolicy(), DEFAULT_BIND.replace("5555", "0"))
    try:
        assert server.endpoint.startswith("tcp://127.0.0.1:")
    finally:
        server.sock.close(0)
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit):
        cli.main(["serve", "--help"])
    lines = [line for line in capsys.readouterr().out.splitlines() if "--host" in line and "default" in line]
    assert len(lines) == 1 and "(default: 127.0.0.1)" in lines[0]


def test_loopback_detection() -> None:
    for ep in ("tcp://127.0.0.1:5555", "tcp://localhost:1", "tcp://[::1]:5", "ipc:///tmp/x", "inproc://a"):
        assert is_loopback(ep), ep
    for ep in ("tcp://*:5555", "tcp://0.0.0.0:5555", "tcp://192.168.1.5:5555", "tcp://robot.lan:5556"):
        assert not is_loopback(ep), ep


def test_non_loopback_without_keys_is_refused_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(AuthError, match=r"tcp://\*:.*chip-vla keys.*--insecure"):
        PolicyServer(StubPolicy(), "tcp://*:0")
    with pytest.raises(AuthError, match="teleop stream"):
        StreamInput(StreamConfig(endpoint="tcp://0.0.0.0:0", socket="pull"))
    with pytest.raises(AuthError, match="camera stream"):
        ZmqFramePublisher("tcp://*:0")
    with pytest.raises(AuthError, match="policy client"):
        PolicyClient("tcp://10.1.2.3:5555")
    assert cli.main(["serve", "--stub", "--host", "*", "--port", str(_free_port())]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--insecure" in err and "chip-vla keys" in err


def test_policy_server_answers_only_the_authorized_key(keys: dict[str, Path], caplog: pytest.LogCaptureFixture) -> None:
    stub = StubPolicy()
    port = _free_port()
    server = PolicyServer(stub, f"tcp://*:{port}", auth=_server_auth(keys)).start()
    ep = f"tcp://127.0.0.1:{port}"
    try:
        good = PolicyClient(ep, timeout_s=2.0, auth=_client_auth(keys))
        assert good.call("ping")["message"] == "ok"
        obs = {"images": np.zeros((2, 3, 96, 96), np.uint8), "state": np.zeros(58, np.float32), "instruction": "x"}
        assert good.predict(obs).shape == (16, 35)
        good.close()
        calls = stub.calls
        with caplog.at_level(logging.WARNING, logger="chip_vla.runtime.serving.auth"):
            for auth in (None,  # no CURVE at all
                         _client_auth(keys, who="stranger"),  # a key the server does not know
                         _client_auth(keys, server="stranger")):  # the wrong server key
                bad = PolicyClient(ep, timeout_s=0.5, auth=auth)
                t0 = time.monotonic()
                with pytest.raises(PolicyTimeoutError):
                    bad.predict(obs)
                assert time.monotonic() - t0 < 2.0
                bad.close()
            time.sleep(0.3)  # let the server's loop drain its monitor
        assert stub.calls == calls  # the strangers' requests never reached the policy
        text = caplog.text
        assert "refused a client with an unknown CURVE key" in text
        assert "failed the CURVE handshake" in text
    finally:
        server.stop()


def test_insecure_opt_out_warns_on_every_connection(caplog: pytest.LogCaptureFixture) -> None:
    port = _free_port()
    with caplog.at_level(logging.WARNING, logger="chip_vla.runtime.serving.auth"):
        server = PolicyServer(StubPolicy(), f"tcp://*:{port}", auth=AuthConfig(insecure=True)).start()
        try:
            for _ in range(2):
                c = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_s=2.0)
                assert c.call("ping")["message"] == "ok"
                c.close()
                time.sleep(0.2)
            time.sleep(0.3)
        finally:
            server.stop()
    assert "INSECURE" in caplog.text
    assert caplog.text.count("unauthenticated connection") >= 2


def _planner(mode: int = 1) -> bytes:
    return encode_packed(PlannerMessage(mode=mode, movement=np.array([1.0, 0, 0]), facing=np.array([1.0, 0, 0]),
                                        speed=-1.0, height=-1.0))


def _pub(auth: AuthConfig | None, port: int):
    import zmq

    from chip_vla.runtime.serving.auth import SocketGuard

    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    guard = SocketGuard(pub, f"tcp://127.0.0.1:{port}", auth, curve_server=False, what="test sender")
    pub.bind(f"tcp://127.0.0.1:{port}")
    return ctx, pub, guard


def _received(stream: StreamInput, pub, seconds: float = 1.5) -> int:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        pub.send(_planner())
        stream.poll(0.05)
    return stream.valid


def test_teleop_stream_executes_only_an_authenticated_sender(keys: dict[str, Path],
                                                             caplog: pytest.LogCaptureFixture) -> None:
    port = _free_port()
    # the robot receives on every interface's view of the sender: CURVE server, the sender's key authorized
    receiver_auth = _server_auth(keys)
    cfg = StreamConfig(endpoint=f"tcp://127.0.0.1:{port}", socket="sub", auth=receiver_auth)
    for sender_auth, expect in ((_client_auth(keys), True), (_client_auth(keys, who="stranger"), False), (None, False)):
        ctx, pub, guard = _pub(sender_auth, port)
        with caplog.at_level(logging.WARNING, logger="chip_vla.runtime.serving.auth"), StreamInput(cfg) as s:
            got = _received(s, pub)
        guard.close()
        pub.close(0)
        ctx.term()
        assert (got > 0) == expect, (sender_auth, got)
    assert "refused a client with an unknown CURVE key" in caplog.text


def test_camera_stream_reaches_only_an_authorized_subscriber(keys: dict[str, Path]) -> None:
    port = _free_port()
    pub = ZmqFramePublisher(f"tcp://*:{port}", auth=_server_auth(keys))
    frame = StereoFrame(np.full((8, 8, 3), 7, np.uint8), np.full((8, 8, 3), 9, np.uint8), 0.0, 1)
    try:
        results = {}
        for name, auth in (("client", _client_auth(keys)), ("stranger", _client_auth(keys, who="stranger")),
                           ("plain", None)):
            src = ZmqFrameSource(f"tcp://127.0.0.1:{port}", auth=auth)
            got = None
            t_end = time.monotonic() + 1.5
            while got is None and time.monotonic() < t_end:
                pub.publish(frame)
                got = src.read(0.05)
            src.close()
            results[name] = got
        assert results["client"] is not None and int(results["client"].left[0, 0, 0]) == 7
        assert results["stranger"] is None and results["plain"] is None
    finally:
        pub.close()


def test_keys_command_writes_a_pair_and_never_replaces_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["keys", "--out", str(tmp_path), "--name", "robot"]) == 0
    secret = tmp_path / "robot.key_secret"
    assert (tmp_path / "robot.key").is_file() and (secret.stat().st_mode & 0o777) == 0o600
    before = secret.read_bytes()
    assert cli.main(["keys", "--out", str(tmp_path), "--name", "robot"]) == 2
    assert "never replaced" in capsys.readouterr().err and secret.read_bytes() == before
