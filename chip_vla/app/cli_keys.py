"""Make a CURVE key pair for chip_vla's network endpoints (policy server, teleop stream, camera stream).

``chip-vla keys --out keys/ --name server`` writes ``keys/server.key`` (public: give it to the
clients) and ``keys/server.key_secret`` (mode 0600: stays on the server). Make one pair per side::

    chip-vla keys --out keys --name server      # on the robot / the GPU box
    chip-vla keys --out keys --name runner      # on each client; copy runner.key into the server's
                                                # authorized folder (e.g. keys/authorized/)
    chip-vla serve --checkpoint runs/box --host '*' --secret-key keys/server.key_secret \\
        --authorized-keys keys/authorized/

Library: :func:`chip_vla.runtime.serving.auth.make_keys`. Existing key files are never replaced.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "make a CURVE key pair (NAME.key public, NAME.key_secret private) for authenticated endpoints"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="folder for the key files (created if missing)")
    p.add_argument("--name", default="server", help="key name: NAME.key and NAME.key_secret (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    from chip_vla.runtime.serving.auth import AuthError, make_keys

    try:
        public, secret = make_keys(args.out, args.name)
    except AuthError as e:
        print(f"chip-vla keys: {e}", file=sys.stderr)
        return 2
    print(f"public key {public} (give it to the peers), secret key {secret} (keep it here, mode 0600)")
    return 0
