"""Building a C++ XLA FFI handler into a shared library, once per source, compiler and CPU.

The library is compiled on first use with the machine's C++ compiler (``$CXX``, else
``g++`` or ``c++``) for the CPU it runs on (``-march=native``) and cached under
``$VQM_NATIVE_CACHE`` (default ``$XDG_CACHE_HOME/vqm/native``, i.e.
``~/.cache/vqm/native``). The cache key covers the source, the compiler's version, the
flags, jaxlib's version and the CPU's model and feature flags, so machines of a
cluster that share a home directory but not a CPU type each build their own copy. A
build writes a temporary file and renames it, so concurrent processes (Ray workers)
never load a half-written library.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path

BASE_FLAGS = ("-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-w")


class NativeBuildError(RuntimeError):
    """The compiler is missing or rejected the source."""


def cache_dir() -> Path:
    """Where built libraries live (created on demand)."""
    if os.environ.get("VQM_NATIVE_CACHE"):
        return Path(os.environ["VQM_NATIVE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vqm" / "native"


def compiler() -> str | None:
    """The C++ compiler to use: ``$CXX``, else ``g++`` or ``c++`` on ``PATH``."""
    if os.environ.get("CXX"):
        return os.environ["CXX"]
    return shutil.which("g++") or shutil.which("c++")


def flags() -> list[str]:
    """Compiler flags: :data:`BASE_FLAGS`, the XLA FFI headers shipped with jaxlib, and
    ``$VQM_NATIVE_CXXFLAGS`` (appended, so it can override ``-march``)."""
    import jax.extend.ffi

    extra = shlex.split(os.environ.get("VQM_NATIVE_CXXFLAGS", ""))
    return [*BASE_FLAGS, "-I" + jax.extend.ffi.include_dir(), *extra]


def _cpu_signature() -> str:
    """The CPU's model name and feature flags (what ``-march=native`` compiles for)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [line for line in f if line.startswith(("model name", "flags", "Features"))]
        return platform.machine() + "".join(sorted(set(lines)))
    except OSError:
        return platform.machine() + platform.processor()


def _compiler_version(cxx: str) -> str:
    try:
        result = subprocess.run([cxx, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise NativeBuildError(f"C++ compiler {cxx!r} cannot be run: {e}") from e
    return result.stdout


def library_path(source: Path) -> Path:
    """The cached library for ``source``, built now if it is not there yet.

    Raises:
      NativeBuildError: no compiler, or the compiler failed (its output is in the message).
    """
    source = Path(source)
    cxx = compiler()
    if cxx is None:
        raise NativeBuildError(f"no C++ compiler ($CXX, g++ or c++) to build {source}")
    import jaxlib

    cmd_flags = flags()
    key = hashlib.sha256()
    for part in (
        source.read_bytes(),
        _compiler_version(cxx).encode(),
        " ".join(cmd_flags).encode(),
        jaxlib.__version__.encode(),
        _cpu_signature().encode(),
    ):
        key.update(hashlib.sha256(part).digest())
    target = cache_dir() / f"{source.stem}-{key.hexdigest()[:16]}.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        cmd = [cxx, *cmd_flags, str(source), "-o", tmp]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise NativeBuildError(
                f"building {source} failed ({shlex.join(cmd)}):\n{result.stderr.strip()}"
            )
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target
