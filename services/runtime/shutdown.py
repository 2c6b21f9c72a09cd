"""The one shutdown mechanism of every leadthrough process: SIGTERM/SIGINT -> :class:`Shutdown`.

A process calls :func:`install` once. With a ``flag`` (an object with a boolean ``running``,
e.g. a :class:`~services.runtime.node.Node`), the first signal only clears ``flag.running``:
every loop waits for input with a timeout of at most 0.1 s, so it ends promptly and its
``with`` block closes the Zenoh session (an exception raised while the main thread is inside a
C extension can be swallowed as "unraisable", a flag cannot). A second signal, or any signal
without a flag, raises :class:`Shutdown` (a SystemExit), so ``with``/``finally`` blocks still run.

Signals come in bursts that mean one request, and a burst must not turn a clean stop into an
abort:

* a parent-death signal (``PR_SET_PDEATHSIG``) is sent again each time the child is handed to
  another thread of the dying launcher, so one SIGKILL of ``leadthrough up`` brings a service
  several SIGTERMs within milliseconds;
* Ctrl-C in a terminal sends SIGINT to the whole process group, and the launcher then sends
  each child a SIGTERM too.

So a signal within :data:`REPEAT_GRACE` of the previous one is taken as the same request and
ignored; only a repeat after it (someone insisting) escalates. Work that must not be cut short
(the recorder writing its summary and footer, the plant turning the motors off) runs inside
:func:`deferred`, where a signal is noted and acted on when the block ends. Once a process is
done (:func:`ignore_from_now`), late signals are ignored: a Python exception raised inside the
interpreter's own shutdown ends in "FATAL: exception not rethrown" and a hung process.
"""

from __future__ import annotations

import contextlib
import signal
import time
import types
from collections.abc import Iterator
from typing import Protocol

#: s: a signal this soon after the previous one belongs to the same request (burst).
REPEAT_GRACE = 1.0


class Shutdown(SystemExit):
    """Raised in the main thread by SIGTERM/SIGINT."""


class Running(Protocol):
    """Anything with a ``running`` flag that its loop checks."""

    running: bool


class _State:
    last: float | None = None  # monotonic time of the last signal acted on [s]
    deferring = 0  # depth of deferred() blocks
    pending = False  # a signal that escalates came while deferring


def _escalate(flag: Running | None) -> bool:
    """Decide on one signal: False to ignore it, True to raise :class:`Shutdown`."""
    now = time.monotonic()
    if _State.last is not None and now - _State.last < REPEAT_GRACE:
        return False  # the same request (a burst): already being acted on
    _State.last = now
    if flag is not None and flag.running:
        flag.running = False
        return False
    return True


def install(flag: Running | None = None) -> None:
    """Turn SIGTERM and SIGINT into a cleared ``flag.running`` first, :class:`Shutdown` after."""

    def _handler(signum: int, frame: types.FrameType | None) -> None:
        if not _escalate(flag):
            return
        if _State.deferring:
            _State.pending = True
            return
        raise Shutdown(0)

    _State.last = None
    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A block that a signal does not interrupt: a :class:`Shutdown` it would have raised is
    raised when the block ends (after it, not inside it)."""
    _State.deferring += 1
    try:
        yield
    finally:
        _State.deferring -= 1
    if not _State.deferring and _State.pending:
        _State.pending = False
        raise Shutdown(0)


def ignore_from_now() -> None:
    """Ignore SIGTERM/SIGINT from here on: the process has finished and only exits."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
