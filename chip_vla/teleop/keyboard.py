"""Raw key reading from a terminal: no Enter needed, no echo, arrow keys decoded.

:class:`TerminalKeys` puts a terminal file descriptor (stdin by default, or the slave side of a
pseudo-terminal) into cbreak mode (no line buffering, no echo; Ctrl-C still raises
``KeyboardInterrupt``) and restores it on exit. :meth:`TerminalKeys.read` returns the keys pressed
since the last call, never blocking longer than its timeout. :func:`parse_keys` turns raw bytes into
key names (see :mod:`chip_vla.teleop.keymap`); an escape sequence split across two reads is kept
until its end arrives.
"""

from __future__ import annotations

import os
import select
import sys

from chip_vla.teleop.errors import TerminalError

# escape sequences (xterm / VT100, normal and application cursor mode) -> key name
_ESCAPES: dict[bytes, str] = {
    b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
    b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left",
    b"\x1b[5~": "pageup", b"\x1b[6~": "pagedown",
}
_SINGLE: dict[int, str] = {0x0D: "enter", 0x0A: "enter", 0x7F: "backspace", 0x08: "backspace", 0x09: "tab",
                           0x20: "space"}


def parse_keys(data: bytes) -> tuple[list[str], bytes]:
    """Key names in ``data`` and the bytes of an unfinished escape sequence at its end.

    A lone ESC (not followed by ``[`` or ``O``) is the ``esc`` key; unknown escape sequences are
    returned as ``esc-<rest>`` (so the key map can report them as unknown keys).
    """
    keys: list[str] = []
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b == 0x1B:
            if i + 1 >= n:
                return keys + ["esc"], b""
            if data[i + 1] not in (ord("["), ord("O")):
                keys.append("esc")
                i += 1
                continue
            j = i + 2  # CSI / SS3: parameters then one final byte in 0x40..0x7E
            while j < n and not 0x40 <= data[j] <= 0x7E:
                j += 1
            if j >= n:
                return keys, data[i:]  # unfinished: wait for the rest
            seq = data[i:j + 1]
            keys.append(_ESCAPES.get(seq, "esc-" + seq[1:].decode("ascii", "replace")))
            i = j + 1
        elif b in _SINGLE:
            keys.append(_SINGLE[b])
            i += 1
        elif b < 0x20:
            keys.append(f"ctrl-{chr(b + 0x60)}")
            i += 1
        else:  # printable (decode one UTF-8 character)
            j = i + 1
            while j < n and 0x80 <= data[j] < 0xC0:
                j += 1
            keys.append(data[i:j].decode("utf-8", "replace"))
            i = j
    return keys, b""


class TerminalKeys:
    """Keys from a terminal in cbreak mode (use as a context manager)."""

    def __init__(self, fd: int | None = None) -> None:
        self.fd = sys.stdin.fileno() if fd is None else int(fd)
        if not os.isatty(self.fd):
            raise TerminalError(f"keyboard teleop needs a terminal, but file descriptor {self.fd} is not one "
                                "(run chip-vla teleop in a terminal, or drive it by --stream with --no-keyboard)")
        self._saved = None
        self._pending = b""

    def __enter__(self) -> TerminalKeys:
        import termios
        import tty

        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd, termios.TCSANOW)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Restore the terminal's settings."""
        if self._saved is not None:
            import termios

            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except termios.error:
                pass  # the terminal went away
            self._saved = None

    def read(self, timeout_s: float = 0.0) -> list[str]:
        """Keys pressed since the last call; waits at most ``timeout_s`` [s] for the first byte."""
        data = b""
        wait = max(0.0, float(timeout_s))
        while True:
            ready, _, _ = select.select([self.fd], [], [], wait)
            if not ready:
                break
            try:
                chunk = os.read(self.fd, 1024)
            except OSError:  # EIO: the terminal (or the pty's other side) went away
                chunk = b""
            if not chunk:  # EOF
                break
            data += chunk
            wait = 0.0
        keys, self._pending = parse_keys(self._pending + data)
        return keys
