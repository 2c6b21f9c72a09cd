"""``check-stability``: linear models of the servo and hand-guiding loops, graded against deploy/requirements.yaml.

The check solves thousands of small (~30-state) problems. Multi-threaded OpenBLAS spins its
worker threads on matrices that size: on this 2-core machine under load a check took 5x the
CPU (9 s instead of 1.7 s). So BLAS runs single-threaded here: set through the environment when
this package is imported before numpy (the CLI), else through OpenBLAS's own setter.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys


def _single_threaded_blas() -> None:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if "numpy" not in sys.modules:
        return
    try:
        with open("/proc/self/maps", encoding="utf-8") as f:
            libs = set(re.findall(r"(/\S*openblas\S*\.so\S*)", f.read()))
    except OSError:
        return
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads64_", "openblas_set_num_threads"):
            setter = getattr(lib, name, None)
            if setter is not None:
                setter(1)
                break


_single_threaded_blas()
