"""Writing ``HybridForceControl.ssp`` and extracting SSP archives safely.

Layout of the archive (SSP 1.0)::

    SystemStructure.ssd        the default scenario of benchmark.md
    IdealSensing.ssd           plant.lambda_true -> ctrl.lambda: the tau<->lambda loop
    CompliantWall.ssd          compliant wall k_e = 1e4, d_e = 100
    ThreeLinkWall.ssd          the three-link arm on the wall x = 1.6
    resources/*.ssv            parameter sets (component- and system-level bindings)
    resources/NNHybridController.fmu, resources/ConstrainedArm.fmu          (2 joints)
    resources/NNHybridController_3.fmu, resources/ConstrainedArm_3.fmu      (3 joints)

The ``.ssd`` and ``.ssv`` sources live in ``ssp/systems/``.
"""

from __future__ import annotations

import re
import shutil
import stat
import zipfile
from pathlib import Path, PurePosixPath

__all__ = ["SYSTEMS_DIR", "SSP_NAME", "write_ssp", "safe_extract", "ArchiveError", "UnsafeArchiveError",
           "MAX_MEMBERS", "MAX_MEMBER_BYTES", "MAX_TOTAL_BYTES", "MAX_RATIO"]

SYSTEMS_DIR = Path(__file__).resolve().parent / "systems"
SSP_NAME = "HybridForceControl.ssp"

#: what an archive may hold, checked from its directory before anything is written: the
#: number of members, the bytes of one member and of all of them once extracted, and the
#: ratio of a member's extracted to compressed size (beyond 1 MiB; FMUs and XML compress
#: 3-20 times, a zip bomb a thousand times). The SSP nnhfc builds holds 11 members, 1.9 MB.
MAX_MEMBERS = 10_000
MAX_MEMBER_BYTES = 1024 ** 3
MAX_TOTAL_BYTES = 2 * 1024 ** 3
MAX_RATIO = 200


class ArchiveError(ValueError):
    """An archive that is not a zip file, or would cost more than its limits to extract."""


class UnsafeArchiveError(ArchiveError):
    """An archive member would land outside the extraction folder."""


def write_ssp(path, fmus: dict[str, Path]) -> Path:
    """Write the SSP to ``path``; ``fmus`` maps a resource file name to an FMU on disk."""
    path = Path(path)
    needed = {m for ssd in SYSTEMS_DIR.glob("*.ssd")
              for m in re.findall(r'source="resources/([^"]+\.fmu)"', ssd.read_text())}
    missing = needed - set(fmus)
    if missing:
        raise ValueError(f"the systems need FMUs that were not built: {', '.join(sorted(missing))}")
    tmp = path.with_suffix(".tmp")
    members = [(ssd, ssd.name, zipfile.ZIP_DEFLATED) for ssd in sorted(SYSTEMS_DIR.glob("*.ssd"))]
    members += [(ssv, f"resources/{ssv.name}", zipfile.ZIP_DEFLATED) for ssv in sorted(SYSTEMS_DIR.glob("*.ssv"))]
    # an FMU is a zip already: stored, read as a copy
    members += [(Path(fmus[name]), f"resources/{name}", zipfile.ZIP_STORED) for name in sorted(needed)]
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for source, name, method in members:
            # one fixed time stamp, not the files' (a build gives the same bytes each time)
            info = zipfile.ZipInfo(name, date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = method
            info.external_attr = 0o644 << 16
            z.writestr(info, source.read_bytes())
    tmp.replace(path)
    return path


def safe_extract(archive, dest, include=None) -> Path:
    """Extract ``archive`` into ``dest``, refusing absolute paths, ``..`` and links, and
    archives over the limits above (:data:`MAX_MEMBERS` ...). With ``include`` (a
    function of a member's name) only the members it accepts are written; every member
    is checked all the same.

    Returns the resolved ``dest``. Every check is made from the archive's directory
    before anything is written; while extracting, a member that inflates past the size
    its header declares is refused too (and what was written is removed). Errors are
    one line naming the archive (:class:`ArchiveError`).
    """
    dest = Path(dest).resolve()
    label = Path(archive).name
    try:
        z = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
        raise ArchiveError(f"{label}: not a zip archive ({exc})") from None
    except OSError as exc:
        raise ArchiveError(f"{label}: cannot be read ({exc.strerror or exc})") from None
    with z:
        members = z.infolist()
        if len(members) > MAX_MEMBERS:
            raise ArchiveError(f"{label}: {len(members)} members, more than {MAX_MEMBERS}")
        total = 0
        for m in members:
            name = m.filename
            pp = PurePosixPath(name.replace("\\", "/"))
            if pp.is_absolute() or name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
                raise UnsafeArchiveError(f"{label}: member {name!r} has an absolute path")
            if ".." in pp.parts:
                raise UnsafeArchiveError(f"{label}: member {name!r} leaves the folder")
            if stat.S_ISLNK(m.external_attr >> 16):
                raise UnsafeArchiveError(f"{label}: member {name!r} is a symbolic link")
            target = (dest / pp).resolve()
            if dest != target and dest not in target.parents:
                raise UnsafeArchiveError(f"{label}: member {name!r} leaves the folder")
            if m.file_size > MAX_MEMBER_BYTES:
                raise ArchiveError(f"{label}: member {name!r} extracts to {m.file_size} bytes, "
                                   f"more than {MAX_MEMBER_BYTES}")
            if m.file_size > 1024 ** 2 and m.file_size > MAX_RATIO * max(m.compress_size, 1):
                raise ArchiveError(f"{label}: member {name!r} extracts {m.file_size / max(m.compress_size, 1):.0f}"
                                   f" times its compressed size, more than {MAX_RATIO} (a zip bomb?)")
            total += m.file_size
        if total > MAX_TOTAL_BYTES:
            raise ArchiveError(f"{label}: extracts to {total} bytes, more than {MAX_TOTAL_BYTES}")
        dest.mkdir(parents=True, exist_ok=True)
        try:
            for m in members:
                if include is None or include(m.filename):
                    _extract_member(z, m, dest, label)
        except BaseException:
            for child in dest.iterdir():          # nothing half extracted stays
                shutil.rmtree(child, ignore_errors=True) if child.is_dir() else child.unlink(missing_ok=True)
            raise
    return dest


def _extract_member(z, m, dest, label):
    """One member, written in chunks and stopped where it inflates past its declared size."""
    target = dest / PurePosixPath(m.filename.replace("\\", "/"))
    if m.is_dir():
        target.mkdir(parents=True, exist_ok=True)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    written = 0
    try:
        with z.open(m) as src, open(target, "wb") as out:
            while True:
                chunk = src.read(1 << 20)
                if not chunk:
                    break
                written += len(chunk)
                if written > m.file_size:
                    raise ArchiveError(f"{label}: member {m.filename!r} inflates past the "
                                       f"{m.file_size} bytes its header declares")
                out.write(chunk)
    except (zipfile.BadZipFile, EOFError, zipfile.LargeZipFile) as exc:
        raise ArchiveError(f"{label}: member {m.filename!r} is corrupt ({exc})") from None
