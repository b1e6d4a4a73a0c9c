"""Archives extracted once per content, into the user's cache.

Every ``nnhfc run`` opened its SSP and both FMUs by extracting them into temporary
folders and removed those at the end: for the default system some 30 files written,
1.9 MB inflated and removed again, 20 ms of a 0.15 s run, the same work in every
process for archives that do not change between runs. An archive extracted here is
kept in ``$XDG_CACHE_HOME/nnhfc/extracted/<key>`` (:func:`ssp.validated.cache_folder`),
where ``key`` is a hash of the archive's bytes and of what was extracted of it; a
later process with the same bytes uses that folder as it is.

- A folder is complete or absent: the extraction writes into a ``.partial-*`` folder
  of its own, then a list of what it wrote (``.complete``: every file and its size),
  and renames it into place. An interrupted or failed extraction leaves nothing that a
  later one would take (its error is raised again each time); two processes extracting
  the same archive at once both end with the one folder.
- A folder is checked before it is used: every file of its list, with its size, or it is
  extracted again (a file removed or cut short behind the cache's back).
- The folders are read, never written: an FMU's instances, in this process or another,
  load the same binary file (each process maps its own copy of its data).
- The cache is used only where it is private to the user (:func:`ssp.validated.private`):
  its binaries are loaded, so nobody else may have written them.
- The cache keeps the :data:`KEEP` folders used last, and any used in the last
  :data:`FRESH_S` seconds (another process may be about to load it). An archive over
  :data:`MAX_CACHED_BYTES` is not kept.

``NNHFC_EXTRACTION_CACHE=0`` in the environment switches it off: :func:`extracted_once`
returns None, and the callers extract into temporary folders and remove them, as before.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path

from .validated import cache_folder, keep_newest, private
from .validated import switched_off as env_switched_off

__all__ = ["extracted_once", "switched_off", "EXTRACTION_CACHE_ENV", "KEEP", "FRESH_S", "MAX_CACHED_BYTES", "archive_key"]

#: in the environment, "0": extract into temporary folders (no cache read or written)
EXTRACTION_CACHE_ENV = "NNHFC_EXTRACTION_CACHE"
#: the folders kept (the ones used last): a build's SSP and its FMUs are three
KEEP = 24
#: a folder used this recently is never removed, whatever :data:`KEEP` says (a process
#: that loaded an FMU from it may still be running, and may read its resources)
FRESH_S = 3600.0
#: a bigger archive is extracted into a temporary folder each time, not kept (the cache
#: would double the disk it takes); the default SSP is 1.8 MB
MAX_CACHED_BYTES = 64 * 1024 ** 2
#: the paths whose keys the index remembers (the newest; a path it forgot is hashed again)
INDEX_KEEP = 1024
_COMPLETE = ".complete"


def archive_key(archive, what: str) -> str:
    """The cache's name for ``archive`` extracted as ``what``: SHA-256 of ``what`` and of
    the archive's bytes (1.5 ms for the default SSP's 1.8 MB)."""
    h = hashlib.sha256(what.encode() + b"\0")
    with open(archive, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()[:40]


def _stamp(st) -> str:
    return f"{st.st_size} {st.st_mtime_ns} {st.st_ctime_ns} {st.st_ino} {st.st_dev}"


def _known_key(base: Path, archive, what: str) -> str:
    """:func:`archive_key` of ``archive``, hashed again only when the file changed: the key
    is remembered in ``base/.index`` with the file's size, times, inode and device, as
    git's index does (any write changes its ``st_ctime``, which no program can set back)."""
    path = Path(archive).resolve()
    stamp = _stamp(path.stat())
    index = base / ".index" / hashlib.sha256(f"{what}\0{path}".encode()).hexdigest()[:40]
    try:
        known_stamp, key = index.read_text().split("\n")[:2]
        if known_stamp == stamp and len(key) == 40:
            return key
    except (OSError, ValueError):
        pass
    key = archive_key(path, what)
    if _stamp(path.stat()) == stamp:     # not written to while it was read
        try:
            index.parent.mkdir(exist_ok=True)
            tmp = index.with_name(f"{index.name}.{os.getpid()}")
            tmp.write_text(f"{stamp}\n{key}\n")
            os.replace(tmp, index)
            keep_newest(index.parent, INDEX_KEEP)
        except OSError:
            pass
    return key


def switched_off() -> bool:
    """Whether :data:`EXTRACTION_CACHE_ENV` switches the cache off (``0``, ``false``, ``no``,
    ``off``)."""
    return env_switched_off(EXTRACTION_CACHE_ENV)


def _listing(folder: Path) -> str:
    lines = []
    for root, _, files in os.walk(folder):
        for name in files:
            p = Path(root) / name
            lines.append(f"{p.stat().st_size} {p.relative_to(folder).as_posix()}")
    return "\n".join(sorted(lines)) + "\n"


def _complete(folder: Path) -> bool:
    """Whether ``folder`` holds every file of its list, each of its size."""
    try:
        listing = (folder / _COMPLETE).read_text()
        for line in listing.splitlines():
            size, name = line.split(" ", 1)
            if (folder / name).stat().st_size != int(size):
                return False
    except (OSError, ValueError):
        return False
    return True


def extracted_once(archive, what: str, extract) -> Path | None:
    """The folder of the user's cache that holds ``archive`` extracted as ``what``.

    Parameters
    ----------
    archive : str or Path
        The archive (an ``.ssp``, an ``.fmu``).
    what : str
        What ``extract`` takes of it (``"ssp"``; ``"fmu linux64 x86_64-linux"``): part of
        the key, so that two ways of extracting one archive do not share a folder.
    extract : callable
        ``extract(archive, folder)`` writes the archive's members into ``folder`` and raises
        on an archive it refuses; its exception propagates and nothing is kept.

    Returns
    -------
    Path or None
        The folder (to read, never to write or remove), or None where the cache is switched
        off (:data:`EXTRACTION_CACHE_ENV`) or cannot be written, where a broken folder of the
        same key cannot be replaced, and for an archive over :data:`MAX_CACHED_BYTES` or one
        that cannot be read: the caller extracts into a
        folder of its own (and reports what is wrong with the archive).
    """
    if switched_off():
        return None
    try:
        if os.stat(archive).st_size > MAX_CACHED_BYTES:
            return None
        base = cache_folder("extracted").resolve()
        if not private(base):
            if hasattr(os, "getuid") and base.stat().st_uid == os.getuid():
                os.chmod(base, 0o700)    # ours, made under a umask that lets the group write
            if not private(base):        # binaries that others could have put there: not used
                return None
        key = _known_key(base, archive, what)
    except OSError:                      # an archive that cannot be read: the caller says so
        return None
    entry = base / key
    if _complete(entry):
        try:
            os.utime(entry)              # used now: the last to be removed
        except OSError:
            pass
        return entry
    try:
        partial = Path(tempfile.mkdtemp(prefix=".partial-", dir=base))
    except OSError:
        return None
    try:
        extract(archive, partial)
        (partial / _COMPLETE).write_text(_listing(partial))
        if entry.exists() and not _complete(entry):     # broken behind the cache's back
            shutil.rmtree(entry, ignore_errors=True)      # (a complete one: another process's)
        try:
            os.rename(partial, entry)
        except OSError:                  # another process put its folder there first
            if not _complete(entry):     # or a broken one stays (Windows: a binary of it in use)
                shutil.rmtree(partial, ignore_errors=True)
                return None
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if partial.exists():
        shutil.rmtree(partial, ignore_errors=True)
    _prune(base)
    return entry


def _prune(base: Path) -> None:
    """Remove the folders beyond the :data:`KEEP` used last, unless used in the last
    :data:`FRESH_S` seconds, and partial extractions older than an hour."""
    now = time.time()
    for child in base.glob(".partial-*"):
        try:
            stale = now - child.stat().st_mtime > 3600
        except OSError:
            continue
        if stale:
            shutil.rmtree(child, ignore_errors=True)
    keep_newest(base, KEEP, older_than=FRESH_S)        # .index and .partial-* left alone
