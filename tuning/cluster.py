"""Connecting to a Ray cluster (the ``[cluster]`` extra), for the sweeps (``experiments.ray_runner``) and the tuning
workers (``tuning.ray_workers``) above: the address check, the connection, and the errors as one line each.

Ray is imported only when a connection is made, so nothing here needs it installed.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import socket
import threading
from collections.abc import Iterable, Iterator
from typing import Any

#: Seconds to wait for the cluster's address to accept a connection before the command gives up.
CONNECT_TIMEOUT_S = 5.0


class ClusterError(RuntimeError):
    """The Ray cluster cannot be used (not installed, not reachable, refused the connection)."""


def parse_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` (what ``ray start --head`` prints) as (host, port).

    Raises:
        ValueError: naming the value and the expected form.
    """
    host, sep, port = str(address).strip().rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"ray address must be HOST:PORT (the address `ray start --head` prints, e.g. "
                         f"10.0.0.1:6379), got {address!r}")
    return host.strip("[]"), int(port)


def check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Fail fast when nothing listens at ``address`` (``ray.init`` would wait for minutes).

    Raises:
        ValueError: a malformed address. ClusterError: nothing reachable there.
    """
    host, port = parse_address(address)
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise ClusterError(f"no Ray cluster reachable at {address} ({exc}); start one with `ray start --head` "
                           "(docs/CLUSTER.md)") from None


def import_ray() -> Any:
    """The ``ray`` module, or a ClusterError with the install hint."""
    try:
        import ray
    except ModuleNotFoundError:
        raise ClusterError("--ray-address needs Ray, which is not installed: pip install 'sb3-hcmix[cluster]'") \
            from None
    return ray


class keep_sigterm_handler:
    """Restore this process's SIGTERM handler after the body (``ray.init`` installs its own, which would exit with
    status 15 and skip the command's cleanup)."""

    def __enter__(self) -> keep_sigterm_handler:
        self._main = threading.current_thread() is threading.main_thread()
        self._previous = signal.getsignal(signal.SIGTERM) if self._main else None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._main and self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)


def connect(address: str) -> Any:
    """``ray.init`` on an existing cluster, quietly; returns the ``ray`` module.

    Raises:
        ClusterError: Ray missing, nothing at ``address``, or the cluster refused the connection (e.g. its token).
    """
    check_reachable(address)
    ray = import_ray()
    with keep_sigterm_handler():
        try:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
        except Exception as exc:  # noqa: BLE001 - ConnectionError, AuthenticationError, version mismatch ...
            first = (str(exc).strip().splitlines() or [""])[0]
            raise ClusterError(f"cannot connect to the Ray cluster at {address}: {type(exc).__name__}: {first}") \
                from None
    return ray


@contextlib.contextmanager
def connected(address: str) -> Iterator[Any]:
    """:func:`connect` for the length of a ``with`` block, then ``ray.shutdown()`` whatever happened inside."""
    ray = connect(address)
    try:
        yield ray
    finally:
        with contextlib.suppress(Exception):
            ray.shutdown()


def cancel_tasks(ray: Any, refs: Iterable[Any]) -> None:
    """Cancel every task of ``refs`` that is still running (not forced: the task sees a KeyboardInterrupt, so its own
    cleanup runs); a task that already ended is skipped."""
    for ref in refs:
        with contextlib.suppress(Exception):
            ray.cancel(ref)


def task_error(ray: Any, exc: BaseException) -> str:
    """One line for a failed task: the task's own exception (a ``RayTaskError``'s cause), or what happened to its
    worker or node."""
    cause = exc.cause if isinstance(exc, ray.exceptions.RayTaskError) and exc.cause is not None else exc
    first = (str(cause).strip().splitlines() or [""])[0]
    return f"{type(cause).__name__}: {first}"
