"""Interrupts of the command lines: SIGTERM handled like Ctrl-C (``sb3-hcmix`` and the tuning workers it starts).

Every command (``train``, ``compare``, ``reproduce``, ``tune``) cleans up the same way on Ctrl-C and on ``kill``
(batch schedulers send SIGTERM): no half-written run under its final name, temp directories removed, and the exit
status 130 (SIGINT) or 143 (SIGTERM) (:func:`tuning.processes.exit_status`).
"""

from __future__ import annotations

import signal
import threading
from typing import Any


class Interrupted(KeyboardInterrupt):
    """SIGTERM (or another signal) raised as KeyboardInterrupt; the command exits with ``128 + signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signum}")
        self.signum = signum


#: The last signal :func:`sigterm_as_interrupt`'s handler received (see :func:`as_received`).
_last_signal: int | None = None


def _raise_interrupted(signum: int, frame: Any) -> None:
    global _last_signal
    _last_signal = signum
    raise Interrupted(signum)


def as_received(exc: KeyboardInterrupt) -> KeyboardInterrupt:
    """``exc``, or the :class:`Interrupted` of the signal this process received if a library replaced it by a bare
    KeyboardInterrupt (Ray's ``wait`` turns whatever a signal handler raises into one, which would exit 130 on a
    SIGTERM instead of 143)."""
    if getattr(exc, "signum", None) is None and _last_signal is not None:
        return Interrupted(_last_signal)
    return exc


def sigterm_as_interrupt() -> Any:
    """Make SIGTERM (``kill``, batch schedulers) raise KeyboardInterrupt, so that the same cleanup runs as on Ctrl-C.

    Returns the previous handler (``None`` if nothing was changed: not the main thread).
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        return signal.signal(signal.SIGTERM, _raise_interrupted)
    except (ValueError, OSError):
        return None
