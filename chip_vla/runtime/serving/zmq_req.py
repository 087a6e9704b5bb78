"""A ZMQ REQ socket that survives a dead server ("lazy pirate"): send, wait with a timeout, and on a
timeout drop the socket and reconnect, so the next request goes to a fresh connection.

``auth`` (:class:`~chip_vla.runtime.serving.auth.AuthConfig`): CURVE client keys; a non-loopback
endpoint needs them or ``insecure=True`` (:mod:`chip_vla.runtime.serving.auth`). A server that
does not accept the key never completes the handshake, so :meth:`ReqSocket.request` times out.
"""

from __future__ import annotations

from chip_vla.runtime.serving.auth import AuthConfig, SocketGuard


class ReqSocket:
    """One REQ connection to ``endpoint`` (e.g. ``tcp://host:5555``)."""

    def __init__(self, endpoint: str, auth: AuthConfig | None = None, what: str = "policy client") -> None:
        import zmq

        self.endpoint = endpoint
        self.auth, self.what = auth, what
        self.ctx = zmq.Context()
        self.sock = None
        self.guard: SocketGuard | None = None
        self.reconnects = 0
        self.connect()

    def connect(self) -> None:
        """(Re)open the socket; a REQ socket that missed its reply cannot be reused."""
        import zmq

        if self.sock is not None:
            if self.guard is not None:
                self.guard.close()
            self.sock.close(0)
            self.reconnects += 1
        self.sock = self.ctx.socket(zmq.REQ)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.guard = SocketGuard(self.sock, self.endpoint, self.auth, curve_server=False, what=self.what)
        self.sock.connect(self.endpoint)

    def request(self, payload: bytes, timeout_ms: int) -> bytes | None:
        """Send ``payload``; the reply, or None after ``timeout_ms`` (the socket is then reconnected)."""
        self.sock.send(payload)
        ready = self.sock.poll(timeout_ms)
        self.guard.check()
        if not ready:
            self.connect()
            return None
        return self.sock.recv()

    def close(self) -> None:
        if self.guard is not None:
            self.guard.close()
            self.guard = None
        if self.sock is not None:
            self.sock.close(0)
            self.sock = None
        self.ctx.term()
