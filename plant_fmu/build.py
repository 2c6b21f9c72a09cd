"""Build ``build/ScaraPlant.fmu`` from the source FMU in ``plant_fmu/ScaraPlant``.

The binary is compiled with :func:`fmpy.build.build_platform_binary` (cmake). When the
machine has no ``cmake`` on its PATH, the one from the PyPI ``cmake`` package (a project
dependency) is used. The FMU is rebuilt only when a source file (or this script) changes:
a hash of them is stored beside the FMU.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import sys
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
SOURCE_DIR = PACKAGE_DIR / "ScaraPlant"
REPO_ROOT = PACKAGE_DIR.parent
BUILD_DIR = REPO_ROOT / "build"
FMU_PATH = BUILD_DIR / "ScaraPlant.fmu"
MODEL_IDENTIFIER = "ScaraPlant"


def _source_files() -> list[Path]:
    return sorted(p for p in SOURCE_DIR.rglob("*") if p.is_file() and "__pycache__" not in p.parts)


def source_hash() -> str:
    """SHA-256 over the source FMU's files, this script and the target platform."""
    import fmpy

    h = hashlib.sha256(fmpy.platform_tuple.encode() + b"\0" + Path(__file__).read_bytes())
    for path in _source_files():
        h.update(b"\0" + path.relative_to(SOURCE_DIR).as_posix().encode() + b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()


def _hash_path(fmu: Path) -> Path:
    return fmu.with_name(fmu.name + ".sha256")


@contextlib.contextmanager
def _cmake_on_path() -> Iterator[None]:
    """Make ``cmake`` callable: the system one if present, else the PyPI package's binary."""
    if shutil.which("cmake"):
        yield
        return
    try:
        import cmake  # PyPI package: ships the cmake binary
    except ImportError as e:
        raise RuntimeError("cmake not found: install it (apt-get install cmake) or `pip install cmake`") from e
    old = os.environ.get("PATH", "")
    os.environ["PATH"] = str(cmake.CMAKE_BIN_DIR) + os.pathsep + old
    try:
        yield
    finally:
        os.environ["PATH"] = old


@contextlib.contextmanager
def _build_lock() -> Iterator[None]:
    """Serialise concurrent builds (POSIX advisory lock; no-op elsewhere)."""
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # Windows
        yield
        return
    with open(BUILD_DIR / ".ScaraPlant.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def is_up_to_date(fmu: Path = FMU_PATH) -> bool:
    """True if ``fmu`` exists and was built from the current sources."""
    hp = _hash_path(fmu)
    return fmu.is_file() and hp.is_file() and hp.read_text().strip() == source_hash()


def build_fmu(force: bool = False) -> Path:
    """Build ``build/ScaraPlant.fmu`` if the sources changed (or ``force``); return its path."""
    from fmpy.build import build_platform_binary

    if not force and is_up_to_date(FMU_PATH):  # no lock needed to read: a service user may not write build/
        return FMU_PATH
    with _build_lock():
        digest = source_hash()
        if not force and is_up_to_date(FMU_PATH):
            return FMU_PATH
        with tempfile.TemporaryDirectory(prefix="scaraplant-build-") as tmp:
            unzipdir = Path(tmp) / MODEL_IDENTIFIER
            shutil.copytree(SOURCE_DIR, unzipdir, ignore=shutil.ignore_patterns("__pycache__"))
            options = {} if sys.platform == "win32" else {"CMAKE_C_STANDARD_LIBRARIES:STRING": "-lm"}
            with _cmake_on_path():
                build_platform_binary(unzipdir, build_dir=_mkdir(Path(tmp) / "cmake"), cmake_options=options)
            part = FMU_PATH.with_suffix(".fmu.part")
            with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
                for path in sorted(p for p in unzipdir.rglob("*") if p.is_file()):
                    zf.write(path, path.relative_to(unzipdir).as_posix())
            os.replace(part, FMU_PATH)
        _hash_path(FMU_PATH).write_text(digest + "\n")
    return FMU_PATH


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


if __name__ == "__main__":
    print(build_fmu(force="--force" in sys.argv[1:]))
