"""Write a benchmark's figures into docs/benchmarks.md between ``<!-- bench:NAME -->`` markers.

The block's first line names the command that wrote it, its last the machine and the date: the
one place in the docs that carries a date (tests/test_docs.py passes over these blocks).
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import sys
import time
from collections.abc import Callable
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"


def machine_line() -> str:
    """Date, CPU count and Python version of this run."""
    cpu = platform.processor() or platform.machine()
    return (
        f"_Measured {datetime.date.today().isoformat()} on {os.cpu_count()} cores ({cpu}), "
        f"Python {platform.python_version()}._"
    )


def command_line() -> str:
    """The comment naming the command that writes a block (``python -m bench.loop ...``)."""
    spec = getattr(sys.modules["__main__"], "__spec__", None)
    cmd = f"python -m {spec.name}" if spec is not None else f"python {Path(sys.argv[0]).name}"
    args = " ".join(sys.argv[1:])
    return f"<!-- written by `{cmd}{' ' + args if args else ''}`: run it again to refresh this block -->"


def update_readme(name: str, body: str, readme: Path = README) -> None:
    """Replace the text between ``<!-- bench:name -->`` and ``<!-- /bench:name -->`` with ``body``."""
    text = readme.read_text(encoding="utf-8")
    start, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    block = f"{start}\n{command_line()}\n{body.rstrip()}\n\n{machine_line()}\n{end}"
    pat = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if pat.search(text):
        text = pat.sub(lambda _: block, text)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    readme.write_text(text, encoding="utf-8")


def percentiles_us(samples_s: list[float]) -> tuple[float, float]:
    """(median, p99) of durations given in seconds, returned in microseconds."""
    s = sorted(samples_s)
    if not s:
        return float("nan"), float("nan")
    med = s[len(s) // 2]
    p99 = s[min(len(s) - 1, int(0.99 * len(s)))]
    return med * 1e6, p99 * 1e6


def time_calls(fn: Callable[[int], object], n: int) -> list[float]:
    """Duration [s] of each of ``n`` calls ``fn(k)``, k = 0..n-1."""
    out = []
    clock = time.perf_counter
    for k in range(n):
        t0 = clock()
        fn(k)
        out.append(clock() - t0)
    return out
