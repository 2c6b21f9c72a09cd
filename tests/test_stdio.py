"""Lines from processes that share one stderr pipe never interleave (services.runtime.stdio)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from leadthrough.sandbox import ROOT

WRITER = """
import sys
from services.runtime.stdio import line_atomic_stderr
line_atomic_stderr()
name = sys.argv[1]
for i in range(3000):
    print(f"[{name}] line {i} of a service that logs", "with a second part", file=sys.stderr, flush=True)
"""


def test_two_processes_logging_at_once_never_mix_their_lines() -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}  # each print part its own write, were it not for the fix
    r, w = os.pipe()
    procs = [
        subprocess.Popen([sys.executable, "-c", WRITER, name], cwd=ROOT, env=env, stderr=w)
        for name in ("recorder", "operator")
    ]
    os.close(w)
    with os.fdopen(r, "rb") as f:
        out = f.read().decode()
    assert all(p.wait(30) == 0 for p in procs)
    lines = out.splitlines()
    pattern = re.compile(r"\[(recorder|operator)\] line \d+ of a service that logs with a second part")
    bad = [ln for ln in lines if not pattern.fullmatch(ln)]
    assert len(lines) == 6000 and not bad, bad[:3]
