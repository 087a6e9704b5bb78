"""Serve a chip_vla checkpoint over ZMQ + msgpack (REQ/REP) for a runner on another machine.

The library part is :func:`chip_vla.runtime.serving.policy_server.serve_checkpoint`; the protocol is in
:mod:`chip_vla.runtime.serving.policy_protocol` (docs/robot.md). ``--stub`` serves a stand-in policy (a
known function of the observation, no checkpoint) to test the transport.

It binds 127.0.0.1 (this machine only) unless ``--host`` says otherwise; on another interface it
needs CURVE keys (``chip-vla keys``: ``--secret-key`` the server's ``.key_secret``,
``--authorized-keys`` a folder of the clients' ``.key`` files) or an explicit ``--insecure``.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

HELP = ("serve a chip_vla policy checkpoint over ZMQ/msgpack (images, state, instruction -> action chunk); binds "
        "127.0.0.1 unless --host; another interface needs CURVE keys (chip-vla keys) or --insecure")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", help="checkpoint or run directory (runs/NAME), or a policy.onnx export")
    p.add_argument("--port", type=int, default=5555, help="TCP port (default: %(default)s)")
    p.add_argument("--host", default="127.0.0.1",
                   help="interface to bind (default: %(default)s)")  # '*' etc. need keys: module doc
    add_auth_arguments(p, server=True)
    p.add_argument("--device", default="cpu", help="torch device of the policy")
    p.add_argument("--stub", action="store_true", help="serve a stand-in policy instead of a checkpoint")


def add_auth_arguments(p: argparse.ArgumentParser, server: bool) -> None:
    """--secret-key, --authorized-keys (server) or --server-key (client), --insecure."""
    p.add_argument("--secret-key", type=Path, default=None,
                   help="CURVE: this side's key pair file NAME.key_secret (from `chip-vla keys`)")
    if server:
        p.add_argument("--authorized-keys", type=Path, default=None,
                       help="CURVE: folder of the clients' public NAME.key files (or one file) allowed to connect")
    else:
        p.add_argument("--server-key", type=Path, default=None, help="CURVE: the server's public NAME.key file")
    p.add_argument("--insecure", action="store_true",
                   help="allow a non-loopback endpoint without CURVE (warns on every connection)")


def auth_from_args(args: argparse.Namespace):
    from chip_vla.runtime.serving.auth import AuthConfig

    return AuthConfig(secret_key=args.secret_key, server_key=getattr(args, "server_key", None),
                      authorized_keys=getattr(args, "authorized_keys", None), insecure=args.insecure)


def run(args: argparse.Namespace) -> int:
    from chip_vla.runtime.errors import ChipRuntimeError
    from chip_vla.runtime.serving.policy_server import PolicyServer, StubPolicy, serve_checkpoint

    host = f"[{args.host}]" if ":" in args.host else args.host
    bind = f"tcp://{host}:{args.port}"
    try:
        if args.stub:
            server = PolicyServer(StubPolicy(), bind, name="StubPolicy", auth=auth_from_args(args))
        elif args.checkpoint:
            server = serve_checkpoint(args.checkpoint, bind, device=args.device, auth=auth_from_args(args))
        else:
            print("chip-vla serve: give --checkpoint runs/NAME (or --stub)", file=sys.stderr)
            return 2
    except ChipRuntimeError as e:
        print(f"chip-vla serve: {e}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: server._stop.set())
    signal.signal(signal.SIGINT, lambda *_: server._stop.set())
    s = server.schema
    secured = "CURVE" if server.guard.auth.curve else "INSECURE" if server.guard.auth.insecure else "loopback only"
    print(f"serving {server.name} on {server.endpoint} ({secured}): images ({len(s.cameras)}, 3, {s.image_size}, {s.image_size}) "
          f"uint8, state ({s.state_dim},) -> actions ({s.chunk}, {s.action_dim})", flush=True)
    server.serve_forever()
    print(f"served {server.requests} requests ({server.errors} errors)", flush=True)
    return 0
