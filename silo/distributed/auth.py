"""Bearer-token authentication and optional TLS for the SILO gRPC services.

Server side, `TokenAuthInterceptor` rejects every call whose metadata lacks
`authorization: Bearer <token>` with UNAUTHENTICATED (before the request is even parsed).
The gRPC health service (`/grpc.health.v1.Health/`) stays open so that load balancers and
Kubernetes gRPC probes work without the secret; it reveals only SERVING / NOT_SERVING.
Everything else, reflection included, needs the token.

The token comes from the `SILO_GRPC_TOKEN` environment variable unless one is passed in:
`resolve_token(None)` reads the variable, `resolve_token("")` means "no authentication".

A bearer token sent over a plaintext channel can be read by anyone on the path: outside
localhost, use TLS (`ServerTLS` on the server, a root certificate on the client).
"""

from __future__ import annotations

import hmac
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc

TOKEN_ENV = "SILO_GRPC_TOKEN"
"""Environment variable read for the shared token when none is passed explicitly."""

AUTH_HEADER = "authorization"
"""gRPC metadata key (lower case, as gRPC requires) of the bearer token."""

OPEN_METHOD_PREFIXES: tuple[str, ...] = ("/grpc.health.v1.Health/",)
"""Method prefixes that never need the token (health checks)."""


def resolve_token(token: str | None) -> str | None:
    """The token to use: `token` itself, or `$SILO_GRPC_TOKEN` when `token` is None.

    An empty string (passed, or in the variable) means no authentication and gives None.
    """
    value = os.environ.get(TOKEN_ENV, "") if token is None else token
    return value or None


def bearer_metadata(token: str | None) -> tuple[tuple[str, str], ...]:
    """Per-call metadata carrying `token` (empty when there is none)."""
    return ((AUTH_HEADER, f"Bearer {token}"),) if token else ()


def _deny_handler(handler: grpc.RpcMethodHandler | None, message: str) -> grpc.RpcMethodHandler:
    """A handler of the same kind as `handler` that aborts with UNAUTHENTICATED without parsing."""

    def deny(_request: Any, context: grpc.ServicerContext) -> Any:
        context.abort(grpc.StatusCode.UNAUTHENTICATED, message)

    def deny_stream(_request: Any, context: grpc.ServicerContext) -> Any:
        context.abort(grpc.StatusCode.UNAUTHENTICATED, message)
        yield  # pragma: no cover - makes this a generator; abort raises first

    if handler is not None and handler.request_streaming and handler.response_streaming:
        return grpc.stream_stream_rpc_method_handler(deny_stream)
    if handler is not None and handler.request_streaming:
        return grpc.stream_unary_rpc_method_handler(deny)
    if handler is not None and handler.response_streaming:
        return grpc.unary_stream_rpc_method_handler(deny_stream)
    return grpc.unary_unary_rpc_method_handler(deny)


class TokenAuthInterceptor(grpc.ServerInterceptor):  # type: ignore[misc]  # grpc ships no types
    """Require `authorization: Bearer <token>` on every method not under `open_prefixes`.

    The comparison is constant-time (`hmac.compare_digest`). Denied calls end with
    UNAUTHENTICATED and a message that says what was wrong (missing vs. wrong), never the token.
    """

    def __init__(self, token: str, open_prefixes: Sequence[str] = OPEN_METHOD_PREFIXES) -> None:
        if not token:
            raise ValueError("TokenAuthInterceptor needs a non-empty token")
        self._expected = f"Bearer {token}".encode()
        self._open = tuple(open_prefixes)

    def check(self, metadata: Sequence[tuple[str, str | bytes]] | None) -> str | None:
        """None if `metadata` carries the right token, else the reason it is refused."""
        values = [v for k, v in (metadata or ()) if k == AUTH_HEADER]
        if not values:
            return "missing 'authorization: Bearer <token>' metadata"
        value = values[0]
        got = value.encode() if isinstance(value, str) else value
        if len(values) > 1 or not hmac.compare_digest(got, self._expected):
            return "invalid bearer token"
        return None

    def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], grpc.RpcMethodHandler | None],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler | None:
        method: str = handler_call_details.method
        if method.startswith(self._open):
            return continuation(handler_call_details)
        problem = self.check(handler_call_details.invocation_metadata)
        if problem is None:
            return continuation(handler_call_details)
        return _deny_handler(continuation(handler_call_details), problem)


@dataclass(frozen=True)
class ServerTLS:
    """PEM files of the server's certificate chain and private key.

    With `client_ca_file` set, clients must present a certificate signed by that CA (mutual TLS).
    """

    cert_file: Path | str
    key_file: Path | str
    client_ca_file: Path | str | None = None

    def credentials(self) -> grpc.ServerCredentials:
        """`grpc.ssl_server_credentials` from the files (read now; OSError if unreadable)."""
        ca = Path(self.client_ca_file).read_bytes() if self.client_ca_file is not None else None
        pair = (Path(self.key_file).read_bytes(), Path(self.cert_file).read_bytes())
        return grpc.ssl_server_credentials([pair], root_certificates=ca, require_client_auth=ca is not None)


def channel_credentials(
    root_cert: Path | str | bytes | None,
    client_cert: tuple[Path | str, Path | str] | None = None,
) -> grpc.ChannelCredentials:
    """Client TLS credentials trusting `root_cert` (PEM path or bytes; None = system roots).

    `client_cert` is (cert_file, key_file) for mutual TLS.
    """
    root = root_cert if isinstance(root_cert, bytes) or root_cert is None else Path(root_cert).read_bytes()
    chain = key = None
    if client_cert is not None:
        chain, key = Path(client_cert[0]).read_bytes(), Path(client_cert[1]).read_bytes()
    return grpc.ssl_channel_credentials(root_certificates=root, private_key=key, certificate_chain=chain)
