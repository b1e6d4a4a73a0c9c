"""The C compiler as the project uses it: found once, a source compiled into a
shared library cached by the hash of the source and the command.

Used by the master's C step loop (:func:`step_library`, ``cosim_step.c`` in this
folder, compiled on first use) and by ``nnhfc build`` (:mod:`nnhfc.native`: the
FMUs' FMI binary and kernel library).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["NativeBuildError", "compiler", "shared_library", "step_library", "user_cache", "STEP_SOURCE"]

STEP_SOURCE = Path(__file__).parent / "cosim_step.c"


class NativeBuildError(RuntimeError):
    """The C compiler is missing or failed; the message says which and why."""


def compiler() -> list[str]:
    """The C compiler command: ``$CC``, Python's configured compiler, or cc, gcc, clang."""
    import shutil
    import sysconfig
    if os.environ.get("CC"):
        cmd = os.environ["CC"].split()
        if not shutil.which(cmd[0]):
            raise NativeBuildError(f"CC = {os.environ['CC']!r}: no such compiler")
        return cmd
    cmd = (sysconfig.get_config_var("CC") or "cc").split()
    if not shutil.which(cmd[0]):
        for alt in ("cc", "gcc", "clang"):
            if shutil.which(alt):
                return [alt]
        raise NativeBuildError(
            f"no C compiler found (tried {cmd[0]!r}, cc, gcc, clang): nnhfc build needs one "
            "to compile its FMI binary (Debian: apt install gcc)")
    return cmd


#: the flags of every :func:`shared_library`, before its own
BASE_FLAGS = ("-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-Wno-unused-parameter",
              "-fvisibility=default")


def shared_library(source: Path, flags, cache: Path, key_extra=b"", prune=True, libs=()) -> Path:
    """``source`` compiled into a shared library in ``cache``, named after a hash of the
    source, the flags, ``$CC`` and ``key_extra``; compiled only if not there yet.
    With ``prune``, earlier builds of the same source are removed (not in a cache
    that other checkouts share: one may be loading its build).

    The name is 64 bits of SipHash (``importlib.util.source_hash``, what hash-based ``.pyc``
    files are checked by), so that finding a library already built costs one read of the
    source: neither ``hashlib`` (OpenSSL, 7-11 ms to import here) nor the compiler's search
    (``sysconfig`` and ``PATH``, 15 ms) is paid by every ``nnhfc run``. A library built by
    another compiler of the same source and flags is the same C, and is used.
    """
    from importlib.util import source_hash
    command = " ".join((*BASE_FLAGS, *flags, *libs, "CC=" + os.environ.get("CC", "")))
    key = source_hash(b"\0".join([source.read_bytes(), command.encode(), key_extra])).hex()
    cached = cache / f"{source.stem}-{key}.so"
    if cached.exists():
        return cached
    import subprocess
    import tempfile
    cmd = compiler() + [*BASE_FLAGS, *flags]
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        out = Path(tmp) / f"{source.stem}.so"
        proc = subprocess.run(cmd + ["-o", str(out), str(source), *libs], capture_output=True, text=True)
        if proc.returncode != 0:
            raise NativeBuildError(f"compiling {source.name} failed ({' '.join(cmd)}):\n"
                                   + proc.stderr.strip())
        out.replace(cached)             # atomic: a parallel build sees all of it or none
    for old in cache.glob(f"{source.stem}-*.so") if prune else ():   # of earlier sources
        if old != cached:
            old.unlink(missing_ok=True)
    return cached


def step_library() -> Path:
    """The master's C hot loop (``cosim_step.c``), compiled once per source and
    compiler into ``$XDG_CACHE_HOME/nnhfc/native`` (default ``~/.cache``), or into
    a temporary folder where that cannot be written.

    Raises
    ------
    NativeBuildError
        No C compiler, or it failed (the message says which).
    """
    # no fused multiply-add: the loop's Newton solve must round as Python's does
    return shared_library(STEP_SOURCE, ["-ffp-contract=off"], user_cache(), prune=False)


def user_cache() -> Path:
    """``$XDG_CACHE_HOME/nnhfc/native`` (default ``~/.cache``), or a temporary folder
    where that cannot be written: where compiled native code is kept between runs."""
    from ssp.validated import cache_folder
    return cache_folder("native")
