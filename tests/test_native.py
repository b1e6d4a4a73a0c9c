"""nnhfc.native and the build's reproducibility: content-derived GUIDs, link times removed."""

import re
import zipfile

import pytest

from nnhfc.native import content_guid, with_content_identity
from nnhfc.native_fmu import without_link_time

MD = ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" modelName="M" '
      'guid="{guid}" generationTool="PythonFMU 0.7.0" generationDateAndTime="{date}">\n'
      '<ModelVariables><ScalarVariable name="x" valueReference="0"><Real start="{start}"/>'
      '</ScalarVariable></ModelVariables></fmiModelDescription>\n')


def _guid(md):
    return re.search(r' guid="([^"]+)"', md).group(1)


def test_the_guid_is_the_contents_and_the_date_is_left_out(monkeypatch):
    """Two builds (pythonfmu's uuid1 and clock differ) give one GUID; another start value
    gives another; without SOURCE_DATE_EPOCH the date is left out, with it it is that time."""
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    a = with_content_identity(MD.format(guid="b5d0589c-fd2f-11f1", date="2026-12-21T11:14:38+00:00", start=1))
    b = with_content_identity(MD.format(guid="c5c50248-fd2f-11f1", date="2026-12-21T11:15:05+00:00", start=1))
    c = with_content_identity(MD.format(guid="b5d0589c-fd2f-11f1", date="2026-12-21T11:14:38+00:00", start=2))
    assert a == b and _guid(a) != _guid(c)
    assert "generationDateAndTime" not in a and _guid(a) == content_guid(
        re.sub(r'\s(guid|generationDateAndTime)="[^"]*"', "", MD.format(guid="", date="", start=1)))
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1766275200")
    d = with_content_identity(MD.format(guid="x", date="y", start=1))
    assert 'generationDateAndTime="2025-12-21T00:00:00Z"' in d and _guid(d) == _guid(a)
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(ValueError, match="SOURCE_DATE_EPOCH = 'yesterday'"):
        with_content_identity(MD.format(guid="x", date="y", start=1))
    with pytest.raises(ValueError, match="no fmiModelDescription"):
        with_content_identity("<fmiModelDescriptio/>")


def test_the_windows_libraries_carry_no_link_time(dist):
    """The COFF header's and the export directory's time stamps of each FMU's Windows
    library are 0 (lld writes the clock there), and zeroing them again changes nothing."""
    import struct
    found = 0
    for fmu in ("NNHybridController.fmu", "ConstrainedArm.fmu"):
        with zipfile.ZipFile(dist / fmu) as z:
            names = [n for n in z.namelist() if n.endswith(".dll")]
            for name in names:
                dll = z.read(name)
                pe = struct.unpack_from("<I", dll, 0x3C)[0]
                assert struct.unpack_from("<I", dll, pe + 8)[0] == 0, name
                assert without_link_time(dll) == dll
                found += 1
    if not found:
        pytest.skip("no Windows toolchain here: the FMUs have no .dll")
    with pytest.raises(ValueError, match="not a PE image"):
        without_link_time(b"\x7fELF" + bytes(100))
