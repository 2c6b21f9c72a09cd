"""The one shutdown mechanism of every leadthrough process: SIGTERM/SIGINT -> :class:`Shutdown`.

A process calls :func:`install` once. With a ``flag`` (an object with a boolean ``running``,
e.g. a :class:`~services.runtime.node.Node`), the first signal only clears ``flag.running``:
every loop waits for input with a timeout of at most 0.1 s, so it ends promptly and its
``with`` block closes the Zenoh session (an exception raised while the main thread is inside a
C extension can be swallowed as "unraisable", a flag cannot). A second signal, or any signal
without a flag, raises :class:`Shutdown` (a SystemExit), so ``with``/``finally`` blocks still run.
"""

from __future__ import annotations

import signal
import types
from typing import Protocol


class Shutdown(SystemExit):
    """Raised in the main thread by SIGTERM/SIGINT."""


class Running(Protocol):
    """Anything with a ``running`` flag that its loop checks."""

    running: bool


def install(flag: Running | None = None) -> None:
    """Turn SIGTERM and SIGINT into a cleared ``flag.running`` first, :class:`Shutdown` after."""

    def _handler(signum: int, frame: types.FrameType | None) -> None:
        if flag is not None and flag.running:
            flag.running = False
            return
        raise Shutdown(0)

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
