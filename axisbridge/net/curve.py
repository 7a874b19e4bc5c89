"""ZeroMQ CURVE: key files, the server's allow-list of client keys, and making a key pair.

Key files are the ZeroMQ certificate files that ``zmq.auth.create_certificates``
writes and ``zmq.auth.load_certificate`` reads: ``NAME.key`` holds the public
key, ``NAME.key_secret`` the public and the secret key (Z85 text, 40
characters each). The server (the ``zmq+tcp`` sink) admits the clients whose
public keys are listed (files, or folders of ``*.key`` files as ``zmq.auth``
keeps them); :class:`ClientKeys` is the ZAP callback that checks them and
counts refusals, run by pyzmq's :class:`zmq.auth.asyncio.AsyncioAuthenticator`
on the hub's event loop.

Every fault in a key file is a :class:`ConfigError` naming the option and the file.
"""

from __future__ import annotations

import contextlib
import logging
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import zmq
import zmq.auth
from zmq.auth.asyncio import AsyncioAuthenticator
from zmq.utils import z85

from axisbridge.errors import ConfigError

__all__ = [
    "PUBLIC_SUFFIX",
    "SECRET_SUFFIX",
    "ClientKeys",
    "read_public_key",
    "read_key_pair",
    "read_client_keys",
    "start_authenticator",
    "write_key_pair",
]

log = logging.getLogger(__name__)

PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"

_Z85_KEY_CHARS = 40  # a 32-byte Curve25519 key in Z85


def _z85_key(text: bytes) -> bool:
    if len(text) != _Z85_KEY_CHARS:
        return False
    try:
        return len(z85.decode(text)) == 32
    except (ValueError, KeyError, IndexError, TypeError):
        return False


def _load(path: str | os.PathLike[str], option: str) -> tuple[bytes, bytes | None]:
    """(public, secret or None) from a certificate file; ConfigError naming ``option`` and the file otherwise."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"no such key file {str(p)!r}", key=option)
    if p.is_dir():
        raise ConfigError(f"{str(p)!r} is a folder, expected a key file", key=option)
    try:
        public, secret = zmq.auth.load_certificate(p)
    except ValueError:
        raise ConfigError(
            f"{str(p)!r} is not a ZeroMQ key file (no public-key line; make one with 'axisbridge keys NAME')", key=option
        ) from None
    except OSError as err:
        raise ConfigError(f"cannot read {str(p)!r}: {err.strerror or err}", key=option) from None
    if not _z85_key(public):
        raise ConfigError(f"{str(p)!r}: the public key is not 40 characters of Z85", key=option)
    if secret is not None and not _z85_key(secret):
        raise ConfigError(f"{str(p)!r}: the secret key is not 40 characters of Z85", key=option)
    return public, secret


def read_public_key(path: str | os.PathLike[str], option: str) -> bytes:
    """The Z85 public key of a ``NAME.key`` file (a ``NAME.key_secret`` holds it too)."""
    return _load(path, option)[0]


def read_key_pair(path: str | os.PathLike[str], option: str) -> tuple[bytes, bytes]:
    """(public, secret), Z85, from a ``NAME.key_secret`` file; a file without the secret key is refused.

    A secret file that others than its owner may read is used but warned about (POSIX).
    """
    public, secret = _load(path, option)
    if secret is None:
        raise ConfigError(
            f"{str(path)!r} holds no secret key: give the NAME{SECRET_SUFFIX} file (NAME{PUBLIC_SUFFIX} is the public half)", key=option
        )
    with contextlib.suppress(OSError):
        mode = os.stat(path).st_mode
        if os.name == "posix" and mode & (stat.S_IRWXG | stat.S_IRWXO):
            log.warning("%s: the secret key file %s can be read by other users (mode %o): chmod 600 it", option, path, stat.S_IMODE(mode))
    return public, secret


def read_client_keys(entries: Iterable[str], option: str) -> frozenset[bytes]:
    """The Z85 public keys of the clients a server admits.

    Each entry is a public key file or a folder whose ``*.key`` files are read
    (``zmq.auth``'s layout; the ``*.key_secret`` files in it are not). A secret
    key file in the list is refused: a server needs its clients' public keys only.
    """
    keys: set[bytes] = set()
    for entry in entries:
        p = Path(entry)
        if p.is_dir():
            files = sorted(p.glob("*" + PUBLIC_SUFFIX))
            if not files:
                raise ConfigError(f"the folder {str(p)!r} holds no *{PUBLIC_SUFFIX} public key files", key=option)
        else:
            files = [p]
        for f in files:
            public, secret = _load(f, option)
            if secret is not None:
                raise ConfigError(
                    f"{str(f)!r} is a secret key file: list the client's public NAME{PUBLIC_SUFFIX} instead "
                    "(and keep the secret on the client)",
                    key=option,
                )
            keys.add(public)
    return frozenset(keys)


class ClientKeys:
    """The ZAP credentials provider of a CURVE server: admits the listed client keys, counts the rest."""

    def __init__(self, keys: frozenset[bytes]) -> None:
        self.keys = keys
        #: handshakes refused because the client's key is not listed
        self.refused = 0

    def callback(self, domain: str, key: bytes) -> bool:
        """pyzmq's provider hook: ``key`` is the client's public key in Z85."""
        if key in self.keys:
            return True
        self.refused += 1
        level = logging.WARNING if self.refused == 1 else logging.DEBUG
        log.log(level, "refused a subscriber whose CURVE key %s is not in curve_clients", key.decode("ascii", "replace"))
        return False


def start_authenticator(context: zmq.Context[Any], clients: ClientKeys) -> AsyncioAuthenticator:
    """Start pyzmq's ZAP handler on ``context`` (in the running event loop), admitting ``clients``' keys only."""
    auth = AsyncioAuthenticator(context)
    auth.start()
    auth.zap_socket.setsockopt(zmq.LINGER, 0)
    auth.configure_curve_callback("*", clients)
    return auth


def _write_private(path: Path, text: str, mode: int, overwrite: bool) -> None:
    """Write ``text`` to ``path`` created with ``mode``: exclusively, or through a temporary file and a rename."""
    if not overwrite:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        return
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, mode)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _certificate(kind: str, public: bytes, secret: bytes | None = None) -> str:
    lines = [
        f"#   ZeroMQ CURVE {kind} Certificate, written by axisbridge keys",
        "#   "
        + (
            "DO NOT GIVE THIS FILE TO ANYONE: it proves who you are."
            if secret
            else "Give this file to the other side (a server lists its clients' public keys)."
        ),
        "",
        "metadata",
        "curve",
        f'    public-key = "{public.decode("ascii")}"',
    ]
    if secret is not None:
        lines.append(f'    secret-key = "{secret.decode("ascii")}"')
    return "\n".join(lines) + "\n"


def write_key_pair(directory: str | os.PathLike[str], name: str, overwrite: bool = False) -> tuple[Path, Path]:
    """Make a CURVE key pair: ``DIRECTORY/NAME.key`` (public, mode 0644) and ``NAME.key_secret`` (mode 0600).

    The folder is made (mode 0700) if missing. Existing files are refused with
    :class:`FileExistsError` unless ``overwrite``; neither file is written then.
    Returns (public path, secret path).
    """
    if not name or name.startswith(".") or any(c in name for c in "/\\\0"):
        raise ConfigError(f"{name!r} is not a plain file name (no folders, no leading dot)", key="NAME")
    folder = Path(directory)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    public_path, secret_path = folder / f"{name}{PUBLIC_SUFFIX}", folder / f"{name}{SECRET_SUFFIX}"
    if not overwrite:
        for p in (public_path, secret_path):
            if p.exists():
                raise FileExistsError(
                    f"{p} exists (give --overwrite to replace the key pair; clients or servers holding the old public key will be refused)"
                )
    public, secret = zmq.curve_keypair()
    _write_private(secret_path, _certificate("Secret", public, secret), 0o600, overwrite)
    _write_private(public_path, _certificate("Public", public), 0o644, overwrite)
    return public_path, secret_path
