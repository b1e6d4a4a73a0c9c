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
import stat
import zipfile
from pathlib import Path, PurePosixPath

__all__ = ["SYSTEMS_DIR", "SSP_NAME", "write_ssp", "safe_extract", "UnsafeArchiveError"]

SYSTEMS_DIR = Path(__file__).resolve().parent / "systems"
SSP_NAME = "HybridForceControl.ssp"


class UnsafeArchiveError(ValueError):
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
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for ssd in sorted(SYSTEMS_DIR.glob("*.ssd")):
            z.write(ssd, ssd.name)
        for ssv in sorted(SYSTEMS_DIR.glob("*.ssv")):
            z.write(ssv, f"resources/{ssv.name}")
        for name in sorted(needed):
            z.write(fmus[name], f"resources/{name}")
    tmp.replace(path)
    return path


def safe_extract(archive, dest) -> Path:
    """Extract ``archive`` into ``dest``, refusing absolute paths, ``..`` and links.

    Returns the resolved ``dest``. Nothing is written if any member is unsafe.
    """
    dest = Path(dest).resolve()
    with zipfile.ZipFile(archive) as z:
        members = z.infolist()
        for m in members:
            name = m.filename
            pp = PurePosixPath(name.replace("\\", "/"))
            if pp.is_absolute() or name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
                raise UnsafeArchiveError(f"{Path(archive).name}: member {name!r} has an absolute path")
            if ".." in pp.parts:
                raise UnsafeArchiveError(f"{Path(archive).name}: member {name!r} leaves the folder")
            if stat.S_ISLNK(m.external_attr >> 16):
                raise UnsafeArchiveError(f"{Path(archive).name}: member {name!r} is a symbolic link")
            target = (dest / pp).resolve()
            if dest != target and dest not in target.parents:
                raise UnsafeArchiveError(f"{Path(archive).name}: member {name!r} leaves the folder")
        dest.mkdir(parents=True, exist_ok=True)
        z.extractall(dest)
    return dest
