"""One write per log line, so the lines of processes sharing a stderr pipe never interleave.

The launcher's children all write to its stderr. Python's ``print`` writes the text and the
newline separately, and with ``PYTHONUNBUFFERED`` (or ``-u``) each becomes a write of its own,
so two services logging at once gave lines like ``recording to run.mcap[operator] ...``. After
:func:`line_atomic_stderr`, stderr is line-buffered over a buffered binary layer: a line
reaches the pipe in one ``write`` (atomic for lines under ``PIPE_BUF``, 4096 bytes on Linux).
"""

from __future__ import annotations

import contextlib
import io
import sys


def line_atomic_stderr() -> None:
    """Replace ``sys.stderr`` with a line-buffered stream on file descriptor 2 (idempotent)."""
    if getattr(sys.stderr, "_leadthrough_atomic", False):
        return
    with contextlib.suppress(OSError, ValueError, AttributeError):  # a closed or odd stderr
        sys.stderr.flush()
    raw = io.FileIO(2, "w", closefd=False)
    stream = io.TextIOWrapper(
        io.BufferedWriter(raw, buffer_size=65536), encoding="utf-8", errors="backslashreplace", line_buffering=True
    )
    stream._leadthrough_atomic = True  # type: ignore[attr-defined]
    sys.stderr = stream
