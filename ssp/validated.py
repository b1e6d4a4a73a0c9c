"""XML documents validated against their schema once per content, and the user's cache.

Validating an SSD, an SSV or an FMU's ``modelDescription.xml`` with lxml loads the
schema's XSD files first: 1–2 ms for an SSD and 2–4 ms for a model description, the
same work in every process, for documents that do not change between runs. A document
that validated is remembered by a marker file in the user's cache, named by the hash of
its bytes, the schema and the versions of fmpy (whose XSDs are used) and of lxml (its
etree module's build, which links libxml2 and validates); a document with the same name
is validated again.
A marker is written only after a validation passed, so an invalid document is reported
every time, as it would be without the cache. :func:`parsed_once` keeps what fmpy reads
of a model description (2-4 ms of parsing an FMU, 0.5-1.5 ms to load again) the same way.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

__all__ = ["cache_folder", "private", "switched_off", "OFF_WORDS", "keep_newest", "validate_once", "parsed_once", "VALIDATED_ENV"]

#: in the environment, "0": validate every time (no markers read or written)
VALIDATED_ENV = "NNHFC_VALIDATION_CACHE"


#: what an environment variable says to switch a default off (``NNHFC_..._CACHE=0``)
OFF_WORDS = ("0", "false", "no", "off")


def switched_off(variable: str) -> bool:
    """Whether the environment variable ``variable`` switches a default off: one of
    :data:`OFF_WORDS`, in any case, blanks around it ignored; unset is on. The engine's and
    the experiments' switches (``NNHFC_VALIDATION_CACHE``, ``NNHFC_EXTRACTION_CACHE``,
    ``NNHFC_MASTER_NATIVE``, ``NNHFC_KERNEL_LIBRARY``) all read this way."""
    return os.environ.get(variable, "1").strip().lower() in OFF_WORDS


def private(folder: Path) -> bool:
    """Whether ``folder`` is this user's and nobody else may write into it (POSIX: owned by
    the user, not group- or world-writable; elsewhere, writable): a cache whose files are
    loaded as code (native libraries, extracted FMU binaries) must be."""
    try:
        st = folder.stat()
    except OSError:
        return False
    if not hasattr(os, "getuid"):
        return os.access(folder, os.W_OK)
    return st.st_uid == os.getuid() and not st.st_mode & 0o022 and os.access(folder, os.W_OK)


def cache_folder(name: str) -> Path:
    """``$XDG_CACHE_HOME/nnhfc/<name>`` (default ``~/.cache``), or a folder of the
    temporary directory where that cannot be written: what the project keeps between
    runs (compiled native code, validated documents, extracted archives).

    The temporary directory's folder is made private to the user (mode 700); one that
    another user made first, or that others may write into, is not used: a private
    folder of this process is, and nothing is kept between runs."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    cache = Path(base) / "nnhfc" / name
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if not os.access(cache, os.W_OK):
            raise OSError(f"{cache} is not writable")
    except OSError:
        import tempfile
        uid = os.getuid() if hasattr(os, "getuid") else 0
        cache = Path(tempfile.gettempdir()) / f"nnhfc-{name}-{uid}"
        try:
            cache.mkdir(mode=0o700, exist_ok=True)
        except OSError:
            pass
        if not private(cache):
            cache = Path(tempfile.mkdtemp(prefix=f"nnhfc-{name}-"))
    return cache


@functools.cache
def _versions() -> bytes:
    """fmpy's version (its XSDs), lxml's, and the size and time of the lxml.etree extension
    module that validates and parses (libxml2 is linked into it in lxml's wheels): a key part
    read without importing lxml.etree (9 ms, most of what a warm ``nnhfc run`` would otherwise
    import for nothing) or asking importlib.metadata (10 ms to find a distribution). A build
    of lxml against the system's libxml2 that is upgraded beneath it keeps its key: those
    documents are validated again only once lxml is."""
    import importlib.machinery

    import fmpy
    import lxml
    folder = os.path.dirname(lxml.__file__)
    etree = "none"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:       # the import system's own order
        try:
            st = os.stat(os.path.join(folder, "etree" + suffix))
        except OSError:
            continue
        etree = f"{suffix} {st.st_size} {st.st_mtime_ns}"
        break
    return f"fmpy {fmpy.__version__} lxml {lxml.__version__} etree {etree}".encode()


def _key(*parts: bytes) -> str:
    """A marker's or a pickle's name: SHA-256 of the parts (the document among them), so
    that no other document can be made to take a valid one's place (importlib's 64-bit
    source hash, used before, could be made to collide)."""
    import hashlib
    h = hashlib.sha256()
    for part in parts:
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    return h.hexdigest()[:40]


def validate_once(content: bytes, schema: str, validate) -> None:
    """Call ``validate()`` (which raises on an invalid document) unless ``content``
    validated against ``schema`` before, with these versions of fmpy and lxml (:func:`_versions`).

    Parameters
    ----------
    content : bytes
        The document, exactly as it is read.
    schema : str
        Which schema ``validate`` checks against (``"fmi2ModelDescription"``,
        ``"SystemStructureDescription.xsd"``): part of the marker's key.
    validate : callable
        Validates the document, raising on a failure; its exception propagates and no
        marker is written.
    """
    if switched_off(VALIDATED_ENV):
        validate()
        return
    key = _key(content, schema.encode(), _versions())
    try:
        marker = cache_folder("validated") / key
        if marker.exists():
            return
    except OSError:                  # no cache anywhere: validate, as without one
        validate()
        return
    validate()
    try:
        marker.touch()
    except OSError:
        pass


def parsed_once(content: bytes, what: str, parse):
    """``parse()`` (which reads the document ``content``, validating it, and raises on an
    invalid one), or what it gave for the same bytes in an earlier process.

    What ``parse`` returns is pickled into the user's cache (:func:`cache_folder`
    ``("parsed")``, only where that is private to the user: a pickle is code), named by the
    hash of ``content``, ``what`` and the versions of Python, fmpy and lxml (:func:`_versions`); it is
    written only after ``parse`` returned, so an invalid document is refused every time. The
    :data:`PARSED_KEEP` used last are kept.
    With :data:`VALIDATED_ENV` off, ``parse()`` is called every time.
    """
    if switched_off(VALIDATED_ENV):
        return parse()
    import pickle
    import sys
    key = _key(content, what.encode(), _versions(), sys.version.encode())
    try:
        folder = cache_folder("parsed")
        if not private(folder):
            return parse()
        path = folder / f"{key}.pickle"
        try:
            value = pickle.loads(path.read_bytes())
            try:
                os.utime(path)             # used now: the last to be removed
            except OSError:
                pass
            return value
        except FileNotFoundError:
            pass
        except Exception:  # noqa: BLE001 - cut short, another version's: parsed again below
            path.unlink(missing_ok=True)
    except OSError:
        return parse()
    value = parse()
    try:
        tmp = path.with_name(f"{path.name}.{os.getpid()}")
        tmp.write_bytes(pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))
        os.replace(tmp, path)
        keep_newest(folder, PARSED_KEEP)
    except (OSError, pickle.PicklingError, TypeError, AttributeError):
        pass
    return value


#: the parsed documents kept (the ones used last): each a model description's 10-30 kB
PARSED_KEEP = 256


def keep_newest(folder: Path, keep: int, older_than: float = 0.0) -> None:
    """Remove the entries of ``folder`` (files, or folders with what they hold) beyond the
    ``keep`` newest by modification time, but none modified in the last ``older_than``
    seconds; a name that starts with ``.`` is left alone."""
    import time
    entries = []
    with os.scandir(folder) as it:
        for e in it:
            if e.name.startswith("."):
                continue
            try:
                entries.append((e.stat().st_mtime, e.path, e.is_dir(follow_symlinks=False)))
            except OSError:
                continue
    if len(entries) <= keep:
        return
    entries.sort(reverse=True)
    now = time.time()
    for mtime, path, is_dir in entries[keep:]:
        if now - mtime <= older_than:
            continue
        if is_dir:
            import shutil
            shutil.rmtree(path, ignore_errors=True)
        else:
            try:
                os.unlink(path)
            except OSError:
                pass
