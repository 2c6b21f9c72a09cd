"""The router's access-control audit: Zenoh's trace log of the ACL, filtered to the refusals.

Zenoh logs an ACL decision only at trace level, one line per routed message (checked with
zenoh 1.10: "<zid> on ...CertCommonName(recorder)... is unauthorized to Put (ingress) on <key>").
When it first meets a key expression it also evaluates every message kind for it ("caching
permissions for `KEY`"), which logs a decision per kind without any message having been sent.
:func:`audit_stderr` moves this process's stdout and stderr onto a pipe and a thread that passes on
Zenoh's warnings and errors and, of the ACL lines, only the refusals of real messages, as
``<prefix>: ACL refused <subject> <kind> (<flow>) on <key>``.
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import IO

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_CACHING = re.compile(r"ThreadId\((\d+)\).*caching permissions for `([^`]*)`")
_DECISION = re.compile(
    r"ThreadId\((\d+)\).*?: (\w+) on \S*?CertCommonName\(([^)]*)\)\S* is (un)?authorized to (.+?) "
    r"\((ingress|egress)\) on (\S+)"
)
#: a decision taken from the cache: names the remote by its Zenoh id only
_CACHED = re.compile(r"Using cached result: (\w+) is (un)?authorized to (.+?) \((ingress|egress)\) on (\S+)")
#: The kinds whose refusal is an attack on the robot (data in, tokens in).
_REPORTED = ("Put", "Delete", "Declare/Undeclare Liveliness Token", "Liveliness Token", "Declare Subscriber")


REPORT_INTERVAL = 1.0  # s: of one kind of refusal, the first is logged at once, then a total at most this often


class AuditFilter:
    """Turns Zenoh log lines into audit lines (pure but for the clock; one instance per process)."""

    def __init__(self, prefix: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.prefix = prefix
        self.clock = clock
        self._block: dict[str, tuple[str, set[tuple[str, str]]]] = {}  # thread -> (key, decisions seen)
        self.refused: Counter[tuple[str, str, str]] = Counter()  # (subject, kind, key) -> refusals
        self._reported: dict[tuple[str, str, str], float] = {}
        self._subject: dict[str, str] = {}  # Zenoh id -> certificate common name

    def feed(self, raw: str) -> str | None:
        """The line to print for Zenoh log line ``raw``, or None."""
        line = _ANSI.sub("", raw).rstrip()
        m = _CACHING.search(line)
        if m:
            self._block[m.group(1)] = (m.group(2), set())
            return None
        c = _CACHED.search(line)
        if c is not None:  # a message, decided from the cache
            zid, refused, kind, flow, key = c.groups()
            subject = self._subject.get(zid, zid)
        else:
            d = _DECISION.search(line)
            if d is None:
                return line if (" WARN " in line or " ERROR " in line or "TRACE" not in line) else None
            thread, zid, subject, refused, kind, flow, key = d.groups()
            self._subject[zid] = subject
            block = self._block.get(thread)
            if block is not None and block[0] == key and (kind, flow) not in block[1]:
                block[1].add((kind, flow))  # the evaluation of a new key expression, not a message
                return None
            self._block.pop(thread, None)
        if not (refused and flow == "ingress" and kind in _REPORTED):
            return None
        what = (subject, kind, key)
        self.refused[what] += 1
        now, last = self.clock(), self._reported.get(what)
        if last is not None and now - last < REPORT_INTERVAL:
            return None
        self._reported[what] = now
        return f"{self.prefix}: ACL refused {subject} {kind} ({flow}) on {key} (total {self.refused[what]})"


def _pump(src: IO[str], out: IO[str], filt: AuditFilter) -> None:
    for raw in src:
        text = filt.feed(raw)
        if text is not None:
            out.write(text + "\n")
            out.flush()


def audit_stderr(prefix: str) -> None:
    """Filter this process's fd 1 and 2 (Zenoh logs to stdout) through :class:`AuditFilter`
    onto its stderr from now on (call before Zenoh logs)."""
    read_fd, write_fd = os.pipe()
    keep = os.dup(2)
    os.dup2(write_fd, 1)
    os.dup2(write_fd, 2)
    os.close(write_fd)
    out = os.fdopen(keep, "w", buffering=1)
    sys.stderr = out  # Python's own lines bypass the filter
    src = os.fdopen(read_fd, "r", errors="replace")
    threading.Thread(target=_pump, args=(src, out, AuditFilter(prefix)), daemon=True, name="acl-audit").start()
