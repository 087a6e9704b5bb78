"""A ZMQ REQ socket that survives a dead server ("lazy pirate"): send, wait with a timeout, and on a
timeout drop the socket and reconnect, so the next request goes to a fresh connection."""

from __future__ import annotations


class ReqSocket:
    """One REQ connection to ``endpoint`` (e.g. ``tcp://host:5555``)."""

    def __init__(self, endpoint: str) -> None:
        import zmq

        self.endpoint = endpoint
        self.ctx = zmq.Context()
        self.sock = None
        self.reconnects = 0
        self.connect()

    def connect(self) -> None:
        """(Re)open the socket; a REQ socket that missed its reply cannot be reused."""
        import zmq

        if self.sock is not None:
            self.sock.close(0)
            self.reconnects += 1
        self.sock = self.ctx.socket(zmq.REQ)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(self.endpoint)

    def request(self, payload: bytes, timeout_ms: int) -> bytes | None:
        """Send ``payload``; the reply, or None after ``timeout_ms`` (the socket is then reconnected)."""
        self.sock.send(payload)
        if not self.sock.poll(timeout_ms):
            self.connect()
            return None
        return self.sock.recv()

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close(0)
            self.sock = None
        self.ctx.term()
