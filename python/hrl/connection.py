"""How every class of the package reaches hrl-server: the address (``HOST:PORT``, or
``unix:/path`` for a Unix domain socket), TLS, and the bearer token.

- ``lease``: the name the client's environments are held under (``default_lease()``:
  ``$HRL_LEASE``, else one per process). A call on any of them keeps all of them alive, and
  ``Client.release_lease`` deletes them all at once.
- ``token``: sent as ``authorization: Bearer <token>``; when None, ``$HRL_TOKEN`` is used.
- ``root_certificates``: PEM bytes (or a path to a PEM file) of the CA that signed the server's
  certificate: the channel is TLS. ``credentials``: any ``grpc.ChannelCredentials`` instead.
  Without either the channel is plaintext, as on loopback.
"""

from __future__ import annotations

import os
import pathlib
import re
import socket
import uuid

import grpc

_PROCESS_LEASE = None


def default_lease() -> str:
    """``$HRL_LEASE``, else this process's own lease: host, pid and a random part."""
    global _PROCESS_LEASE
    if os.environ.get("HRL_LEASE"):
        return os.environ["HRL_LEASE"]
    if _PROCESS_LEASE is None:
        host = re.sub(r"[^A-Za-z0-9._:@-]", "-", socket.gethostname())[:64]
        _PROCESS_LEASE = f"{host}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    return _PROCESS_LEASE


# A frozen or vanished server is noticed by HTTP/2 pings even on an idle channel: a ping every
# 20 s, answered within 10 s. hrl-server accepts pings this often.
_KEEPALIVE = [
    ("grpc.keepalive_time_ms", 20_000),
    ("grpc.keepalive_timeout_ms", 10_000),
    ("grpc.keepalive_permit_without_calls", 1),
]


def open_channel(
    address: str,
    token: str | None = None,
    root_certificates: bytes | str | os.PathLike | None = None,
    credentials: grpc.ChannelCredentials | None = None,
) -> tuple[grpc.Channel, tuple[tuple[str, str], ...]]:
    """The channel to ``address`` and the call metadata (the token) to send on it."""
    if token is None:
        token = os.environ.get("HRL_TOKEN") or None
    metadata = (("authorization", f"Bearer {token}"),) if token else ()
    if root_certificates is not None and credentials is not None:
        raise ValueError("give root_certificates or credentials, not both")
    if isinstance(root_certificates, (str, os.PathLike)):
        root_certificates = pathlib.Path(root_certificates).read_bytes()
    if root_certificates is not None:
        credentials = grpc.ssl_channel_credentials(root_certificates=root_certificates)
    if credentials is not None:
        return grpc.secure_channel(address, credentials, options=_KEEPALIVE), metadata
    return grpc.insecure_channel(address, options=_KEEPALIVE), metadata
