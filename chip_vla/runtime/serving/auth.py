"""ZMQ CURVE authentication for every chip_vla network endpoint (policy server, teleop stream, camera stream).

Rule: an endpoint on a loopback interface (``127.0.0.1``, ``localhost``, ``::1``, ``ipc://``,
``inproc://``) may run without keys. On any other interface (``*``, ``0.0.0.0``, a LAN address)
the socket **requires CURVE** (:class:`AuthConfig` with key files made by ``chip-vla keys``) or
an explicit ``insecure=True`` (``--insecure``: to talk to peers without CURVE, such as an
existing VR app or Isaac-GR00T's server), which logs a warning on every connection.

Roles (CURVE's, independent of bind/connect): the side that must not be driven by strangers is
the **CURVE server** and checks each peer's public key against ``authorized_keys`` through a
ZAP handler (:class:`zmq.auth.thread.ThreadAuthenticator`) on its own ZMQ context. A denied
peer completes no handshake, so it gets nothing, and the denial is logged with its key:

* policy server (REP) — CURVE server; :class:`~chip_vla.runtime.serving.policy_client.PolicyClient` — client;
* teleop stream receiver on the robot (SUB/PULL) — CURVE server; the VR sender — client;
* camera publisher on the robot (PUB) — CURVE server; the runner's frame source — client.

A client holds its own key pair (``secret_key``) and the server's public key (``server_key``).
Key files are pyzmq's certificate format (``NAME.key`` public, ``NAME.key_secret`` both).
"""

from __future__ import annotations

import ipaddress
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chip_vla.runtime.errors import ChipRuntimeError

log = logging.getLogger(__name__)

_LOCAL_HOSTS = {"localhost", "ip6-localhost"}


class AuthError(ChipRuntimeError, ValueError):
    """An endpoint's authentication settings are missing or wrong (names the endpoint, the field and the fix)."""


@dataclass(frozen=True)
class AuthConfig:
    """CURVE settings of one socket (paths from ``chip-vla keys --out DIR``).

    secret_key: this side's key pair file (``NAME.key_secret``).
    server_key: client side: the server's public key file (``server.key``).
    authorized_keys: server side: a folder of client public keys (``*.key``) or one such file.
    insecure: allow a non-loopback endpoint without CURVE (every connection is logged as a warning).
    """

    secret_key: Path | None = None
    server_key: Path | None = None
    authorized_keys: Path | None = None
    insecure: bool = False

    @property
    def curve(self) -> bool:
        return self.secret_key is not None

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, where: str = "auth") -> AuthConfig:
        """From a config section ``{secret_key, server_key, authorized_keys, insecure}`` (paths as strings)."""
        if not d:
            return cls()
        unknown = set(d) - {"secret_key", "server_key", "authorized_keys", "insecure"}
        if unknown:
            raise AuthError(f"{where}: unknown keys {sorted(unknown)}; expected secret_key, server_key, "
                            "authorized_keys, insecure")
        paths = {k: Path(d[k]).expanduser() for k in ("secret_key", "server_key", "authorized_keys") if d.get(k)}
        return cls(**paths, insecure=bool(d.get("insecure", False)))


def endpoint_host(endpoint: str) -> str | None:
    """The host of a ``tcp://host:port`` endpoint (None for ipc/inproc, which never leave the machine)."""
    m = re.fullmatch(r"(tcp|udp|pgm|epgm|ws|wss)://(\[[^\]]*\]|[^:/]*)(:.*)?", endpoint)
    if m is None:
        return None
    return m.group(2).strip("[]")


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` stays on this machine (loopback address, ipc://, inproc://)."""
    if endpoint.startswith(("ipc://", "inproc://")):
        return True
    host = endpoint_host(endpoint)
    if host is None:
        return False
    host = host.split(";")[-1]  # "iface;host" source syntax: the remote part decides
    if host.lower() in _LOCAL_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _read_key(path: Path, field: str, what: str, secret: bool) -> tuple[bytes, bytes | None]:
    import zmq.auth

    if not path.is_file():
        raise AuthError(f"{what}: {field} {path} not found; make keys with `chip-vla keys --out DIR` and pass "
                        f"the {'NAME.key_secret' if secret else 'NAME.key'} file")
    try:
        public, sec = zmq.auth.load_certificate(str(path))
    except (OSError, ValueError, KeyError) as e:
        raise AuthError(f"{what}: {field} {path} is not a ZMQ certificate ({e}); use a file from `chip-vla keys`") \
            from None
    if secret and not sec:
        raise AuthError(f"{what}: {field} {path} holds no secret key; pass NAME.key_secret, not NAME.key")
    return public, sec


def authorized_public_keys(path: Path, what: str) -> set[bytes]:
    """The z85 public keys in a folder of ``*.key`` files (or one file)."""
    files = sorted(path.glob("*.key")) if path.is_dir() else [path]
    if path.is_dir() and not files:
        raise AuthError(f"{what}: authorized_keys {path} holds no *.key file; copy each client's public key there")
    return {_read_key(f, "authorized_keys", what, secret=False)[0] for f in files}


class _KeyCheck:
    """ZAP credentials callback: allow the listed client keys, log every denial."""

    def __init__(self, keys: set[bytes], what: str) -> None:
        self.keys, self.what, self.denied = keys, what, 0

    def callback(self, domain: str, key: bytes) -> bool:
        if key in self.keys:
            return True
        self.denied += 1
        log.warning("%s: refused a client with an unknown CURVE key %s", self.what, key.decode(errors="replace"))
        return False


class SocketGuard:
    """Applies :class:`AuthConfig` to one ZMQ socket before it binds/connects, and watches its connections.

    Call :meth:`check` from the socket's loop: it drains the connection monitor, warning on
    every new connection of an ``insecure`` endpoint and on every failed CURVE handshake.
    """

    def __init__(self, sock: Any, endpoint: str, auth: AuthConfig | None, *, curve_server: bool, what: str) -> None:
        import zmq

        self.auth = auth = auth or AuthConfig()
        self.endpoint, self.what = endpoint, what
        self.authenticator = None
        self.key_check: _KeyCheck | None = None
        self.failures = 0
        self.connections = 0
        self.check_endpoint(endpoint, auth, what)
        if auth.curve:
            public, secret = _read_key(auth.secret_key, "secret_key", what, secret=True)  # type: ignore[arg-type]
            sock.curve_publickey, sock.curve_secretkey = public, secret
            if curve_server:
                if auth.authorized_keys is None:
                    raise AuthError(f"{what} on {endpoint}: CURVE server needs authorized_keys (a folder of the "
                                    "clients' NAME.key files)")
                self.key_check = _KeyCheck(authorized_public_keys(auth.authorized_keys, what), what)
                from zmq.auth.thread import ThreadAuthenticator

                self.authenticator = ThreadAuthenticator(sock.context, log=logging.getLogger(f"{__name__}.zap"))
                self.authenticator.start()
                self.authenticator.configure_curve_callback("*", credentials_provider=self.key_check)
                sock.curve_server = True
            else:
                if auth.server_key is None:
                    raise AuthError(f"{what} on {endpoint}: a CURVE client needs server_key (the server's NAME.key)")
                sock.curve_serverkey = _read_key(auth.server_key, "server_key", what, secret=False)[0]
        self._monitor = None
        if auth.curve or auth.insecure:  # loopback without keys needs no watching
            events = zmq.EVENT_ACCEPTED | zmq.EVENT_CONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH \
                | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
            self._monitor = sock.get_monitor_socket(events)
        if auth.insecure and not auth.curve and not is_loopback(endpoint):
            log.warning("%s on %s: INSECURE (--insecure): anyone who can reach it can use it", what, endpoint)

    @staticmethod
    def check_endpoint(endpoint: str, auth: AuthConfig | None, what: str) -> None:
        """Refuse a non-loopback ``endpoint`` without CURVE keys or an explicit ``insecure``."""
        auth = auth or AuthConfig()
        if not auth.curve and not auth.insecure and not is_loopback(endpoint):
            raise AuthError(f"{what} on {endpoint}: a non-loopback endpoint needs CURVE keys (make them with "
                            "`chip-vla keys --out DIR`, then pass --secret-key/--server-key/--authorized-keys) or an "
                            "explicit --insecure; use 127.0.0.1 to stay on this machine")

    def check(self) -> None:
        """Drain the monitor (non-blocking): log insecure connections and failed handshakes."""
        import zmq
        from zmq.utils.monitor import recv_monitor_message

        while self._monitor is not None and self._monitor.poll(0):
            try:
                ev = recv_monitor_message(self._monitor, zmq.NOBLOCK)
            except zmq.ZMQError:
                return
            kind = ev.get("event")
            if kind in (zmq.EVENT_ACCEPTED, zmq.EVENT_CONNECTED):
                self.connections += 1
                if self.auth.insecure and not self.auth.curve:
                    log.warning("%s on %s: unauthenticated connection (%s, --insecure)", self.what, self.endpoint,
                                ev.get("endpoint", b"").decode(errors="replace") if isinstance(ev.get("endpoint"),
                                                                                                bytes) else "")
            elif kind is not None:
                self.failures += 1
                log.warning("%s on %s: a peer failed the CURVE handshake (%s)", self.what, self.endpoint,
                            zmq.Event(kind).name)

    def close(self) -> None:
        if self._monitor is not None:
            self._monitor.close(0)
            self._monitor = None
        if self.authenticator is not None:
            self.authenticator.stop()
            self.authenticator = None


def make_keys(out: Path | str, name: str) -> tuple[Path, Path]:
    """A CURVE key pair ``out/NAME.key`` (public) + ``out/NAME.key_secret`` (0600); refuses to replace one."""
    import os

    import zmq.auth

    out = Path(out)
    public, secret = out / f"{name}.key", out / f"{name}.key_secret"
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise AuthError(f"key name {name!r}: use letters, digits, '_', '-', '.'")
    for p in (public, secret):
        if p.exists():
            raise AuthError(f"{p} exists; keys are never replaced (remove it, or pick another --name)")
    out.mkdir(parents=True, exist_ok=True)
    pub_s, sec_s = zmq.auth.create_certificates(str(out), name)
    os.chmod(sec_s, 0o600)
    return Path(pub_s), Path(sec_s)


__all__ = ["AuthConfig", "AuthError", "SocketGuard", "authorized_public_keys", "endpoint_host", "is_loopback",
           "make_keys"]
