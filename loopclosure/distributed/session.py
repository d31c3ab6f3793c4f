"""Connecting to a Ray cluster: the one place that imports ``ray`` and turns its errors into ours."""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from ..errors import LoopClosureError

INSTALL_HINT = "pip install 'loopclosure[ray]'"


class RayUnavailableError(LoopClosureError):
    """Ray is not installed, or the cluster at the given address cannot be reached."""


def require_ray() -> Any:
    """The ``ray`` module, or a one-line error telling the user how to install it."""
    try:
        import ray
    except ImportError:
        raise RayUnavailableError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


@contextmanager
def ray_session(address: str, **init_options: Any) -> Iterator[Any]:
    """Connect to ``address`` for the duration of the block and yield the ``ray`` module.

    ``address``: ``HOST:PORT`` of a running head (``ray start --head``), ``ray://HOST:10001`` for
    Ray Client, ``auto`` for the cluster started on this machine, or ``local`` for a private Ray on
    this machine that lives as long as the block. A session the caller already opened (``ray.init``
    in a notebook or a test) is used as it is and left open.
    """
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    if address != "local":
        _check_reachable(address)
    # "local" is Ray's own word for a new private instance, even where `ray start` runs a cluster
    options: dict[str, Any] = {"address": address, "logging_level": logging.WARNING, **init_options}
    refused = getattr(ray.exceptions, "AuthenticationError", ())  # older Ray releases have no token authentication
    try:
        ray.init(**options)
    except refused:
        raise RayUnavailableError(_token_problem(address)) from None
    except (ConnectionError, ValueError, RuntimeError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise RayUnavailableError(f"--ray {address}: cannot connect to a Ray cluster ({reason})") from None
    try:
        yield ray
    finally:
        ray.shutdown()  # disconnects this driver; a cluster started by `ray start` keeps running


def token_source() -> str | None:
    """Where Ray takes this machine's authentication token from, or None when it has none.

    Recent Ray releases (2.61 among them) start clusters with token authentication: every node and
    every driver needs the head's token, in ``RAY_AUTH_TOKEN``, the file ``RAY_AUTH_TOKEN_PATH``
    names, or ``~/.ray/auth_token``.
    """
    if os.environ.get("RAY_AUTH_TOKEN"):
        return "RAY_AUTH_TOKEN"
    path = Path(os.environ.get("RAY_AUTH_TOKEN_PATH") or Path.home() / ".ray" / "auth_token")
    return str(path) if path.is_file() else None


def _token_problem(address: str) -> str:
    """One line for a refused connection: no token here, or not the cluster's."""
    fix = ("copy the head's token (`ray get-auth-token` on the head) to ~/.ray/auth_token on this machine, "
           "or set RAY_AUTH_TOKEN")
    found = token_source()
    if found is None:
        return f"--ray {address}: the cluster uses token authentication and this machine has no token; {fix}"
    return (f"--ray {address}: the cluster refused this machine's token ({found}); {fix} "
            "(or, if the cluster runs with RAY_AUTH_MODE=disabled, set RAY_AUTH_MODE=disabled here too)")


def _check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """Fail fast on a HOST:PORT nobody listens on (``ray.init`` would retry for minutes)."""
    import socket

    if address == "auto" or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise RayUnavailableError(f"--ray {address}: expected HOST:PORT (e.g. 10.0.0.1:6379), 'auto' or 'local'")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise RayUnavailableError(f"--ray {address}: no Ray head answers there ({exc.strerror or exc}); "
                                  f"start one with `ray get-auth-token --generate` and `ray start --head "
                                  f"--port={port}`") from None


def describe_error(exc: BaseException) -> str:
    """One line for a failed Ray task: the task's own exception when there is one."""
    from ray.exceptions import RayTaskError

    cause = exc.cause if isinstance(exc, RayTaskError) and exc.cause is not None else exc
    text = (str(cause).strip().splitlines() or [""])[0]
    return f"{type(cause).__name__}: {text}" if text else type(cause).__name__
