"""Serve a chip_vla checkpoint over ZMQ + msgpack (REQ/REP) for a runner on another machine.

The library part is :func:`chip_vla.runtime.serving.policy_server.serve_checkpoint`; the protocol is in
:mod:`chip_vla.runtime.serving.policy_protocol` (docs/robot.md). ``--stub`` serves a stand-in policy (a
known function of the observation, no checkpoint) to test the transport.
"""

from __future__ import annotations

import argparse
import signal

HELP = "serve a chip_vla policy checkpoint over ZMQ/msgpack (request: images, state, instruction -> action chunk)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", help="checkpoint or run directory (runs/NAME), or a policy.onnx export")
    p.add_argument("--port", type=int, default=5555)
    p.add_argument("--host", default="*", help="interface to bind ('*': all, '127.0.0.1': this machine only)")
    p.add_argument("--device", default="cpu", help="torch device of the policy")
    p.add_argument("--stub", action="store_true", help="serve a stand-in policy instead of a checkpoint")


def run(args: argparse.Namespace) -> int:
    from chip_vla.runtime.serving.policy_server import PolicyServer, StubPolicy, serve_checkpoint

    bind = f"tcp://{args.host}:{args.port}"
    if args.stub:
        server = PolicyServer(StubPolicy(), bind, name="StubPolicy")
    elif args.checkpoint:
        server = serve_checkpoint(args.checkpoint, bind, device=args.device)
    else:
        print("chip-vla serve: give --checkpoint runs/NAME (or --stub)")
        return 2
    signal.signal(signal.SIGTERM, lambda *_: server._stop.set())
    signal.signal(signal.SIGINT, lambda *_: server._stop.set())
    s = server.schema
    print(f"serving {server.name} on {server.endpoint}: images ({len(s.cameras)}, 3, {s.image_size}, {s.image_size}) "
          f"uint8, state ({s.state_dim},) -> actions ({s.chunk}, {s.action_dim})", flush=True)
    server.serve_forever()
    print(f"served {server.requests} requests ({server.errors} errors)", flush=True)
    return 0
