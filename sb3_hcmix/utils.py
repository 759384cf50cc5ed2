"""Small runtime helpers shared by the training entry points."""

from __future__ import annotations

import os

import torch as th

#: Environment variable that overrides the default of one torch thread.
TORCH_THREADS_ENV_VAR = "SB3_HCMIX_TORCH_THREADS"


def resolve_torch_threads(n: int | None = None) -> int:
    """The number of torch threads a training entry point should use.

    :param n: An explicit request; ``None`` reads ``SB3_HCMIX_TORCH_THREADS`` and falls back to 1.
        A value ``<= 0`` means "leave torch's own setting alone".
    :return: The resolved count (``<= 0``: leave unchanged).
    :raises ValueError: If the environment variable is not an integer.
    """
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, int):
            raise TypeError(f"torch_threads must be an int or None, got {n!r}")
        return n
    raw = os.environ.get(TORCH_THREADS_ENV_VAR, "").strip()
    if not raw:
        return 1
    try:
        return int(raw)
    except ValueError as exc:
        raise ValueError(f"{TORCH_THREADS_ENV_VAR} must be an integer, got {raw!r}") from exc


def set_torch_threads(n: int | None = 1) -> int:
    """Set torch's intra-op thread count.

    Small RL networks are dominated by per-op overhead; on few-core machines torch's default
    thread pool makes every op several times slower (measured ~10x on 2 cores), so the training
    entry points of this package default to one thread.

    :param n: Threads to use. ``None``: read ``SB3_HCMIX_TORCH_THREADS`` (default 1).
        ``<= 0``: leave torch's current setting unchanged.
    :return: The thread count in effect afterwards.
    """
    n = resolve_torch_threads(n)
    if n > 0 and th.get_num_threads() != n:
        th.set_num_threads(n)
    return th.get_num_threads()


def exit_with_parent(parent_pid: int, *, grace_s: float = 0.0, poll_s: float = 1.0) -> None:
    """Make this (worker) process end once ``parent_pid`` is gone, from a daemon thread.

    A parent killed with ``kill -9`` runs no cleanup; its workers would be re-parented, finish their queue and wait
    forever, and a rerun would then do every run twice. With ``grace_s > 0`` the worker is first sent SIGINT, so
    that its own interrupt handling removes its temp files, and exits at the latest ``grace_s`` seconds later.
    """
    import signal
    import threading
    import time

    def parent_gone() -> bool:
        if os.getppid() != parent_pid:  # re-parented: the parent died
            return True
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False

    def run() -> None:
        while not parent_gone():
            time.sleep(poll_s)
        if grace_s > 0:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(grace_s)
        os._exit(3)

    threading.Thread(target=run, daemon=True, name="exit-with-parent").start()
