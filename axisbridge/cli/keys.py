"""``axisbridge keys NAME [--dir DIR] [--overwrite]``: make a ZeroMQ CURVE key pair.

Writes ``DIR/NAME.key`` (the public key: give it to the other side) and
``DIR/NAME.key_secret`` (the secret key, mode 0600: it stays on this
machine), the certificate files of ``zmq.auth``. Existing files are left
alone unless ``--overwrite``. Prints where they are and the options that use
them (docs/security.md).
"""

from __future__ import annotations

import argparse

from axisbridge.cli import description
from axisbridge.errors import ConfigError, UsageError

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = subparsers.add_parser("keys", help="make a CURVE key pair for the ZeroMQ sink and source", description=description(__doc__))
    p.add_argument("name", metavar="NAME", help="the key pair's name, e.g. the machine's: NAME.key and NAME.key_secret")
    p.add_argument("--dir", default="keys", metavar="DIR", help="folder to write them to (made, mode 0700, if missing; default: keys)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing key pair of that name")
    p.set_defaults(func=_keys)
    return p


def _keys(args: argparse.Namespace) -> int:
    from axisbridge.net.curve import write_key_pair

    try:
        public, secret = write_key_pair(args.dir, args.name, overwrite=args.overwrite)
    except ConfigError as err:
        raise UsageError(err.reason, key=err.key) from None
    except FileExistsError as err:
        raise UsageError(str(err)) from None
    print(f"""wrote {public}  (public: give it to the other side)
  and {secret}  (secret, mode 0600: keep it on this machine)

on the server, a zmq+tcp sink:
    curve_secret = "{secret}"
    curve_clients = ["clients/"]          # the subscribers' public .key files, or a folder of them
on a client, a zmq+tcp source:
    curve_secret = "{secret}"
    curve_server = "SERVER.key"           # the server's public key file
see docs/security.md""")
    return 0
