"""The processes of the command lines and their workers: is a process alive, end a worker with its parent, the
exit status of an interrupt.

One liveness check for the project: temp directories of dead processes (``experiments``) and trials of dead tuning
workers on a journal storage (``tuning.workers``) are recognised by :func:`pid_alive`.
"""

from __future__ import annotations

import os
from pathlib import Path


def exit_status(exc: KeyboardInterrupt) -> int:
    """The shell's exit status of an interrupt: 130 for Ctrl-C (SIGINT), 143 for SIGTERM (an exception carrying
    ``signum``, as the command lines raise for SIGTERM)."""
    import signal

    return 128 + int(getattr(exc, "signum", signal.SIGINT))


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine exists and is not a zombie (signal 0 sends nothing).

    The one liveness check of the project: temp directories of dead processes (``experiments``) and trials of dead
    tuning workers on a journal storage (``tuning.workers``) are recognised by it.
    """
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    try:  # a zombie has exited: only its exit status is left for the parent to collect
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
        return stat.rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):  # no /proc (macOS): signal 0 is all there is
        return True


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
