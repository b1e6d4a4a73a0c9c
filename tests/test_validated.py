"""ssp.validated: documents validated once per content, and never an invalid one skipped."""

import zipfile

import pytest
from lxml import etree

from cosim.master import read_description
from ssp import validated
from ssp.ssd import SSPError, validate_ssd


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv(validated.VALIDATED_ENV, raising=False)
    return tmp_path / "cache" / "nnhfc" / "validated"


def test_a_document_is_validated_once_and_another_again(cache):
    calls = []
    for content in (b"<a/>", b"<a/>", b"<b/>", b"<a/>"):
        validated.validate_once(content, "schema", lambda c=content: calls.append(c))
    assert calls == [b"<a/>", b"<b/>"]
    assert len(list(cache.iterdir())) == 2
    # the same bytes against another schema are another document
    validated.validate_once(b"<a/>", "other", lambda: calls.append("other"))
    assert calls[-1] == "other"


def test_an_invalid_document_is_refused_every_time(cache):
    def fail():
        raise ValueError("invalid")
    for _ in range(3):
        with pytest.raises(ValueError, match="invalid"):
            validated.validate_once(b"<bad/>", "schema", fail)
    assert not cache.exists() or not list(cache.iterdir())


def test_the_environment_turns_the_markers_off(cache, monkeypatch):
    monkeypatch.setenv(validated.VALIDATED_ENV, "0")
    calls = []
    for _ in range(2):
        validated.validate_once(b"<a/>", "schema", lambda: calls.append(1))
    assert calls == [1, 1]


def test_an_unwritable_cache_validates_every_time(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "file"))
    (tmp_path / "file").write_text("not a folder")
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    calls = []
    validated.validate_once(b"<a/>", "schema", lambda: calls.append(1))
    validated.validate_once(b"<a/>", "schema", lambda: calls.append(1))
    # the fallback folder in the temporary directory keeps the marker
    assert calls == [1]


def test_the_fallback_folder_is_private_and_a_shared_one_is_not_used(tmp_path, monkeypatch):
    """In the temporary directory (the home's cache unwritable) the folder is made mode 700;
    one that others may write into (made by another user first) is not used: native code
    and FMU binaries are loaded from these folders."""
    import os
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "file"))
    (tmp_path / "file").write_text("not a folder")
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    uid = os.getuid()
    folder = validated.cache_folder("native")
    assert folder == tmp_path / "tmp" / f"nnhfc-native-{uid}" and folder.stat().st_mode & 0o777 == 0o700
    assert validated.private(folder)
    shared = tmp_path / "tmp" / f"nnhfc-extracted-{uid}"
    shared.mkdir()
    shared.chmod(0o777)                     # as another user would leave it for us
    other = validated.cache_folder("extracted")
    assert other != shared and other.parent == tmp_path / "tmp" and validated.private(other)
    assert not validated.private(shared)


SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    version="1.0" name="x"><ssd:System name="s">{extra}</ssd:System></ssd:SystemStructureDescription>"""


def test_an_invalid_ssd_is_refused_on_every_read(cache):
    good = etree.fromstring(SSD.format(extra="").encode())
    bad = etree.fromstring(SSD.format(extra="<ssd:Nonsense/>").encode())
    for _ in range(2):
        validate_ssd(good)
        with pytest.raises(SSPError, match="not valid against SystemStructureDescription.xsd"):
            validate_ssd(bad)
    assert len(list(cache.iterdir())) == 1


def test_a_model_description_that_breaks_the_schema_is_refused_each_time(cache, dist, tmp_path):
    """The project's controller FMU with one attribute the FMI 2.0 schema forbids: fmpy's
    validation refuses it on the second read as on the first; the FMU itself reads."""
    src = dist / "NNHybridController.fmu"
    md = read_description(src)
    assert md.coSimulation.modelIdentifier == "NNHybridController"
    markers = set(cache.iterdir())
    assert len(markers) == 1
    assert read_description(src).guid == md.guid and set(cache.iterdir()) == markers
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'fmiVersion="2.0"', b'fmiVersion="2.0" colour="blue"', 1)
                assert b"colour" in data
            zout.writestr(item, data)
    for _ in range(2):
        with pytest.raises(Exception, match="colour"):
            read_description(bad)
    assert set(cache.iterdir()) == markers


def test_a_document_is_parsed_once_and_an_invalid_one_every_time(cache, monkeypatch):
    parsed = cache.parent / "parsed"
    calls = []

    def parse(value):
        calls.append(value)
        return {"value": value, "list": [1.5, value]}

    assert validated.parsed_once(b"<a/>", "test", lambda: parse("a")) == {"value": "a", "list": [1.5, "a"]}
    assert validated.parsed_once(b"<a/>", "test", lambda: parse("x")) == {"value": "a", "list": [1.5, "a"]}
    assert validated.parsed_once(b"<b/>", "test", lambda: parse("b"))["value"] == "b"
    assert validated.parsed_once(b"<a/>", "other", lambda: parse("o"))["value"] == "o"
    assert calls == ["a", "b", "o"] and len(list(parsed.iterdir())) == 3

    def fail():
        calls.append("fail")
        raise ValueError("invalid")
    for _ in range(2):
        with pytest.raises(ValueError, match="invalid"):
            validated.parsed_once(b"<bad/>", "test", fail)
    assert calls[-2:] == ["fail", "fail"] and len(list(parsed.iterdir())) == 3
    for f in parsed.iterdir():                     # cut short: parsed again, and kept again
        f.write_bytes(f.read_bytes()[:5])
    assert validated.parsed_once(b"<a/>", "test", lambda: parse("again"))["value"] == "again"
    assert validated.parsed_once(b"<a/>", "test", lambda: parse("x"))["value"] == "again"
    monkeypatch.setenv(validated.VALIDATED_ENV, "0")
    assert validated.parsed_once(b"<a/>", "test", lambda: parse("off"))["value"] == "off"


def test_a_model_description_read_again_is_fmpys_own(cache, dist):
    """The controller's and the plant's model descriptions, read from the cache, have every
    attribute fmpy's reading gives them, variable by variable."""
    from fmpy import read_model_description

    def attributes(md):
        def plain(v):
            return {k: getattr(v, k) for k in ("name", "valueReference", "causality", "variability", "initial",
                                                "type", "start", "description", "min", "max", "unit")}
        return ([plain(v) for v in md.modelVariables], md.guid, md.coSimulation.modelIdentifier,
                [(u.variable.name, [d.name for d in u.dependencies or []]) for u in md.outputs],
                [(u.variable.name) for u in md.initialUnknowns], md.defaultExperiment.stepSize)

    for fmu in ("NNHybridController.fmu", "ConstrainedArm.fmu"):
        first = read_description(dist / fmu)
        again = read_description(dist / fmu)
        assert again is not first
        assert attributes(again) == attributes(first) == attributes(read_model_description(dist / fmu))
    assert len(list((cache.parent / "parsed").iterdir())) == 2


@pytest.mark.parametrize("value, off", [(None, False), ("1", False), ("yes", False), ("", False), ("on", False),
                                        ("0", True), ("false", True), (" No", True), ("OFF ", True)])
def test_a_switch_is_off_for_the_off_words_only(monkeypatch, value, off):
    if value is None:
        monkeypatch.delenv("NNHFC_TEST_SWITCH", raising=False)
    else:
        monkeypatch.setenv("NNHFC_TEST_SWITCH", value)
    assert validated.switched_off("NNHFC_TEST_SWITCH") is off


def test_the_parsed_documents_kept_are_the_ones_used_last(cache, monkeypatch):
    import os
    import time
    monkeypatch.setattr(validated, "PARSED_KEEP", 3)
    parsed = cache.parent / "parsed"
    for i in range(3):
        validated.parsed_once(f"<d{i}/>".encode(), "test", lambda i=i: i)
    old = time.time() - 100
    for k, f in enumerate(sorted(parsed.iterdir(), key=lambda f: f.stat().st_mtime)):
        os.utime(f, (old + k, old + k))
    assert validated.parsed_once(b"<d0/>", "test", lambda: "again") == 0      # used now
    validated.parsed_once(b"<d3/>", "test", lambda: 3)                          # a fourth: one goes
    assert len(list(parsed.iterdir())) == 3
    assert validated.parsed_once(b"<d0/>", "test", lambda: "again") == 0       # kept: used last
    assert validated.parsed_once(b"<d3/>", "test", lambda: "again") == 3
    assert validated.parsed_once(b"<d2/>", "test", lambda: "gone") == 2         # kept
    assert validated.parsed_once(b"<d1/>", "test", lambda: "gone") == "gone"    # the oldest went
