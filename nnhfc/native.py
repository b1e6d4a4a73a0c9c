"""Writing members into an FMU (a zip) with fixed time stamps, and model descriptions whose
identity is their content, so a build gives the same bytes.

The FMUs' native libraries are linked by :mod:`nnhfc.native_fmu`; the C compiler is
found by :mod:`cosim.ccompiler` (:class:`NativeBuildError` is its error, re-exported).
"""

from __future__ import annotations

import os
import re
import uuid
import zipfile
from datetime import datetime, timezone
from pathlib import Path

from cosim.ccompiler import NativeBuildError

__all__ = ["NativeBuildError", "add_members", "write_members", "content_guid", "with_content_identity"]


def add_members(fmu_path, members: dict) -> None:
    """Write ``{archive name: bytes}`` into the FMU at ``fmu_path``, replacing members of
    the same names (:func:`write_members`)."""
    fmu_path = Path(fmu_path)
    with zipfile.ZipFile(fmu_path) as z:
        out = {i.filename: z.read(i.filename) for i in z.infolist()}
    out.update(members)
    write_members(fmu_path, out)


def write_members(fmu_path, out: dict) -> None:
    """Write the FMU ``fmu_path`` as exactly ``{archive name: bytes}``, in that order, through
    a temporary file beside it. Every member has one fixed time stamp (``.so`` and ``.dll``
    files executable), so that a build gives the same bytes each time."""
    fmu_path = Path(fmu_path)
    tmp = fmu_path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in out.items():
            info = zipfile.ZipInfo(name, date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            if name.endswith((".so", ".dll", ".dylib")):
                info.external_attr = 0o755 << 16
            z.writestr(info, data)
    tmp.replace(fmu_path)


#: the namespace of the project's content-derived GUIDs (uuid5 over a model description)
GUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "https://nnhfc/fmu-guid")


def content_guid(*parts: str) -> str:
    """A GUID that is a function of ``parts`` alone (uuid5): what FMI 2.0 asks of a
    ``guid``, "a fingerprint of the relevant information stored in the XML file"."""
    return str(uuid.uuid5(GUID_NAMESPACE, "\0".join(parts)))


def with_content_identity(md: str) -> str:
    """The model description ``md`` (pythonfmu's, FMI 2.0) with its time-based ``guid``
    (uuid1) replaced by :func:`content_guid` of the rest of it, and its
    ``generationDateAndTime`` (the build's clock) by ``$SOURCE_DATE_EPOCH`` where that is
    set (reproducible-builds.org), else left out (it is optional): two builds of the
    same sources give the same FMU, and any change of a variable, a start value or a
    description gives another GUID."""
    root = re.search(r"<fmiModelDescription\b[^>]*>", md)
    if root is None:
        raise ValueError("not an FMI 2.0 model description: no fmiModelDescription element")
    head = root.group(0)
    rest = re.sub(r'\s(guid|generationDateAndTime)="[^"]*"', "", head)
    guid = content_guid(md[:root.start()] + rest + md[root.end():])
    head = re.sub(r'\sgenerationDateAndTime="[^"]*"', "", head)
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        try:
            stamp = datetime.fromtimestamp(int(epoch), tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        except (ValueError, OverflowError, OSError):
            raise ValueError(f"SOURCE_DATE_EPOCH = {epoch!r}: not a number of seconds since 1970") from None
        head = head.replace(" guid=", f' generationDateAndTime="{stamp}" guid=', 1) if " guid=" in head else head
    if not re.search(r'\sguid="[^"]*"', head):
        raise ValueError("the model description has no guid attribute")
    head = re.sub(r'\sguid="[^"]*"', f' guid="{guid}"', head, count=1)
    return md[:root.start()] + head + md[root.end():]
