"""ssp: the packaged archive, its validity, safe extraction and the SSD reader."""

import subprocess
import zipfile

import pytest
from lxml import etree

from cosim.master import MasterError
from ssp.package import SSP_NAME, SYSTEMS_DIR, UnsafeArchiveError, safe_extract
from ssp.ssd import SSPError, open_system, validate_ssd

VARIANTS = {"SystemStructure", "IdealSensing", "CompliantWall", "ThreeLinkWall", "TwoLinkCircle"}


def test_every_ssd_in_the_archive_validates_against_the_xsd(dist, tmp_path):
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        names = z.namelist()
        ssds = [n for n in names if n.endswith(".ssd")]
        assert {n[:-4] for n in ssds} == VARIANTS and all("/" not in n for n in ssds)
        for n in ssds:
            validate_ssd(etree.fromstring(z.read(n)))
        from fmpy.ssp.ssd import validate_tree
        for n in names:
            if n.endswith(".ssv"):
                validate_tree(etree.fromstring(z.read(n)), "SystemStructureParameterValues.xsd")
        for fmu in ("NNHybridController.fmu", "ConstrainedArm.fmu", "NNHybridController_3.fmu",
                    "ConstrainedArm_3.fmu"):
            assert f"resources/{fmu}" in names
        # variant names are unique (OMSimulator requires it)
        roots = {etree.fromstring(z.read(n)).get("name") for n in ssds}
        assert len(roots) == len(ssds)


def test_reader_sees_bindings_connections_experiment_and_step(dist):
    with open_system(dist / SSP_NAME) as ssd:
        sys_ = ssd.system
        assert set(sys_.elements) == {"ctrl", "plant"}
        assert sys_.stepSize == 0.001
        assert ssd.defaultExperiment.startTime == 0.0 and ssd.defaultExperiment.stopTime == 20.0
        conns = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in sys_.connections}
        assert ("ctrl", "tau[2]", "plant", "tau[2]") in conns
        assert ("plant", "lambda[1]", "ctrl", "lambda[1]") in conns
        values = {(c, v): p.value for c, v, p in ssd.parameter_values()}
        assert values[("ctrl", "Kf")] == "2.0" and values[("plant", "sensor_tau")] == "0.02"
    assert ssd.owned_dir is None and ssd.file.exists()      # read from the extraction cache
    with open_system(f"{dist / SSP_NAME}:IdealSensing") as ideal:
        conns = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ideal.system.connections}
        assert ("plant", "lambda_true[1]", "ctrl", "lambda[1]") in conns
        ordered = [(c, v, p.value) for c, v, p in ideal.parameter_values() if v == "Kf"]
        assert ordered == [("ctrl", "Kf", "2.0"), ("ctrl", "Kf", "10.0")]   # system level applies last


def test_the_sources_are_what_the_archive_holds(dist):
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        for src in SYSTEMS_DIR.glob("*.ssd"):
            assert z.read(src.name) == src.read_bytes()


def test_unknown_variant_is_a_clear_error(dist):
    with pytest.raises(SSPError, match="has no variant 'Nope'; it has CompliantWall, IdealSensing"):
        open_system(dist / SSP_NAME, "Nope")
    with pytest.raises(SSPError, match="no such file"):
        open_system(dist / "missing.ssp")


@pytest.mark.parametrize("member, why", [
    ("../evil.txt", "leaves the folder"),
    ("a/../../evil.txt", "leaves the folder"),
    ("/etc/evil.txt", "absolute path"),
    ("C:/evil.txt", "absolute path"),
])
def test_extraction_refuses_members_outside_the_folder(tmp_path, member, why):
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("SystemStructure.ssd", "<x/>")
        z.writestr(member, "x")
    dest = tmp_path / "out"
    with pytest.raises(UnsafeArchiveError, match=why):
        safe_extract(bad, dest)
    assert not dest.exists()                       # nothing written
    assert not (tmp_path / "evil.txt").exists()


def test_extraction_refuses_symbolic_links(tmp_path):
    bad = tmp_path / "link.ssp"
    with zipfile.ZipFile(bad, "w") as z:
        info = zipfile.ZipInfo("resources/link")
        info.external_attr = (0o120777 << 16)
        z.writestr(info, "/etc/passwd")
    with pytest.raises(UnsafeArchiveError, match="symbolic link"):
        safe_extract(bad, tmp_path / "out")


def _edited(dist, tmp_path, member, old, new):
    """A copy of the project's SSP with ``old`` replaced by ``new`` in ``member`` (once,
    and it must be there)."""
    out = tmp_path / "edited.ssp"
    with zipfile.ZipFile(dist / SSP_NAME) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == member:
                text = data.decode()
                assert old in text, (member, old)
                data = text.replace(old, new, 1).encode()
            dst.writestr(info, data)
    return out


SSD = "SystemStructure.ssd"


@pytest.mark.parametrize("member, old, new, error, message", [
    # a connection must join declared connectors, output (or parameter) to input
    (SSD, '<ssd:Connector name="q[1]" kind="input">', '<ssd:Connector name="qq[1]" kind="input">',
     SSPError, "edited.ssp:SystemStructure.ssd: connection plant.q[1] -> ctrl.q[1]: ctrl declares no connector 'q[1]'"),
    (SSD, '<ssd:Connector name="tau[1]" kind="output">', '<ssd:Connector name="tau[1]" kind="input">',
     SSPError, "connection ctrl.tau[1] -> plant.tau[1]: ctrl.tau[1] is an input connector"),
    # the declared connectors must be the FMU's variables, with the same causality
    (SSD, '<ssd:Connector name="e[1]" kind="output">', '<ssd:Connector name="ee[1]" kind="output">',
     MasterError, "ctrl: the SSD's connector 'ee[1]' (output) is no variable of NNHybridController.fmu"),
    (SSD, '<ssd:Connector name="W_norm" kind="output">', '<ssd:Connector name="W_norm" kind="parameter">',
     MasterError, "ctrl: the SSD declares 'W_norm' parameter, but NNHybridController.fmu has it output"),
    # the second component: the first one's extracted FMU must be removed too
    (SSD, '<ssd:Connector name="phi" kind="output">', '<ssd:Connector name="psi" kind="output">',
     MasterError, "plant: the SSD's connector 'psi' (output) is no variable of ConstrainedArm.fmu"),
    (SSD, 'startTime="0.0"', 'startTime="abc"',
     SSPError, "edited.ssp:SystemStructure.ssd: not valid against SystemStructureDescription.xsd: ERROR (line"),
    ("resources/ctrl.ssv", "", b"<broken", SSPError, "resources/ctrl.ssv: cannot read (Couldn't find end of Start Tag"),
    ("resources/NNHybridController.fmu", "", b"not a zip", MasterError,
     "ctrl: NNHybridController.fmu is not a readable FMU (BadZipFile: File is not a zip file)"),
])
def test_a_broken_system_is_refused_in_one_line_and_leaves_no_files(dist, tmp_path, monkeypatch,
                                                                     member, old, new, error, message):
    """Before, the first four ran (the master took the FMUs' variables and ignored the
    SSD's declarations), the XSD's complaint took two lines, and a corrupt FMU or
    .ssv escaped as a traceback (BadZipFile, XMLSyntaxError)."""
    import tempfile

    from experiments.runs import run_system
    path = _edited(dist, tmp_path, member, old, new) if old else None
    if path is None:                              # a member replaced whole
        path = tmp_path / "edited.ssp"
        with zipfile.ZipFile(dist / SSP_NAME) as src, zipfile.ZipFile(path, "w") as dst:
            for info in src.infolist():
                dst.writestr(info, new if info.filename == member else src.read(info))
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))   # where the SSP and the FMUs are extracted
    with pytest.raises(error) as err:
        run_system(path, stop=0.01)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert list(scratch.iterdir()) == []          # nothing extracted is left behind


# -- archives that are not what they claim, or cost too much --------------------------------------

def _nnhfc(*args, env=None, timeout=300, **kw):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "nnhfc.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def _env_with_tmpdir(tmpdir):
    import os
    return {**os.environ, "TMPDIR": str(tmpdir)}


def test_a_file_that_is_not_a_zip_is_one_line(tmp_path):
    """It was a 24-line traceback (BadZipFile)."""
    bad = tmp_path / "not.ssp"
    bad.write_text("hello")
    r = _nnhfc("run", bad, "--stop", "0.01")
    assert r.returncode == 1
    assert r.stderr.strip() == "nnhfc: error: not.ssp: not a zip archive (File is not a zip file)"


@pytest.mark.parametrize("kind", ["ratio", "member", "count"])
def test_an_archive_bomb_is_refused_before_anything_is_extracted(tmp_path, kind):
    """Sizes and compression ratios are checked from the archive's directory first: a
    member of 300 MB of zeros (compressed 1000 times), a member that would extract to
    more than 1 GiB, more than 10,000 members. Refused in one line, nothing written
    (TMPDIR stays empty), in a process whose memory stays that of Python and numpy."""
    import resource

    from ssp import package
    bomb = tmp_path / "bomb.ssp"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", "<x/>")
        if kind == "ratio":
            with z.open("resources/zeros.fmu", "w", force_zip64=True) as fh:
                chunk = bytes(1 << 20)
                for _ in range(300):
                    fh.write(chunk)
            why = "member 'resources/zeros.fmu' extracts 1"
        elif kind == "member":
            info = zipfile.ZipInfo("resources/huge.bin")
            z.writestr(info, b"x")
            why = "member 'resources/huge.bin' extracts to"
        else:
            for i in range(package.MAX_MEMBERS + 1):
                z.writestr(f"resources/m{i}", b"")
            why = f"{package.MAX_MEMBERS + 2} members, more than {package.MAX_MEMBERS}"
    if kind == "member":                      # the central directory declares 2 GiB for the one byte
        import struct
        data = bytearray(bomb.read_bytes())
        pos = data.rfind(b"resources/huge.bin") - 46          # its central directory entry
        assert data[pos:pos + 4] == b"PK\x01\x02"
        struct.pack_into("<I", data, pos + 24, 2 ** 31)      # the uncompressed size
        bomb.write_bytes(bytes(data))
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    r = _nnhfc("run", bomb, "--stop", "0.01", env=_env_with_tmpdir(scratch))
    assert r.returncode == 1, r.stderr
    assert r.stderr.startswith("nnhfc: error: bomb.ssp: ") and why in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert list(scratch.iterdir()) == []
    assert resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss < max(before, 1) + 400 * 1024


def test_sources_outside_the_archive_are_refused_unless_allowed(dist, tmp_path):
    """A component or ParameterBinding source that leaves the archive (``..``, an
    absolute path) was opened and used. SSP 1.0 resolves sources inside the archive:
    refused by name, unless --allow-external-sources."""
    import shutil
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        (outside / "ConstrainedArm.fmu").write_bytes(z.read("resources/ConstrainedArm.fmu"))
        (outside / "plant.ssv").write_bytes(z.read("resources/plant.ssv"))
    cases = [('source="resources/ConstrainedArm.fmu"', f'source="{outside}/ConstrainedArm.fmu"',
              f"component plant: source '{outside}/ConstrainedArm.fmu' is outside the archive"),
             ('source="resources/plant.ssv"', f'source="{outside}/plant.ssv"',
              f"ParameterBinding source '{outside}/plant.ssv' is outside the archive")]
    for old, new, message in cases:
        path = _edited(dist, tmp_path, SSD, old, new)
        r = _nnhfc("run", path, "--stop", "0.01", "--out", tmp_path / "r.csv")
        assert r.returncode == 1 and message in r.stderr, r.stderr
        assert "--allow-external-sources" in r.stderr
        ok = _nnhfc("run", path, "--stop", "0.01", "--out", tmp_path / "r.csv", "--allow-external-sources")
        assert ok.returncode == 0, ok.stderr
    shutil.rmtree(outside)


def test_a_system_of_too_many_components_is_refused_up_front(dist, tmp_path):
    """10,001 components of one FMU ran for minutes, took 4.2 GB and left 10,000
    extracted copies: refused in one line before any FMU is loaded."""
    component = ('<ssd:Component name="c{i}" type="application/x-fmu-sharedlibrary" '
                 'source="resources/ConstrainedArm.fmu"/>')
    many = "\n".join(component.format(i=i) for i in range(10_001))
    path = _edited(dist, tmp_path, SSD, "<ssd:Elements>", "<ssd:Elements>\n" + many)
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    r = _nnhfc("run", path, "--stop", "0.01", env=_env_with_tmpdir(scratch), timeout=120)
    assert r.returncode == 1
    assert "edited.ssp:SystemStructure.ssd: 10003 components, more than 256 (each is an FMU instance in memory)" \
        in r.stderr, r.stderr
    assert list(scratch.iterdir()) == []


def test_each_distinct_fmu_is_extracted_once(dist, tmp_path, monkeypatch):
    """One folder per FMU for all its instances; with the extraction cache, one per content:
    a copy of the same bytes elsewhere gets the same folder, which outlives the instances."""
    from pathlib import Path

    from cosim.master import EXTRACTIONS
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        fmu = tmp_path / "ConstrainedArm.fmu"
        fmu.write_bytes(z.read("resources/ConstrainedArm.fmu"))
    copy = tmp_path / "copy" / "ConstrainedArm.fmu"
    copy.parent.mkdir()
    copy.write_bytes(fmu.read_bytes())
    a, b = EXTRACTIONS.acquire(fmu), EXTRACTIONS.acquire(fmu)
    assert a == b and EXTRACTIONS.folders().count(a) == 1
    assert EXTRACTIONS.acquire(copy) == a and len(EXTRACTIONS.folders()) == 2
    EXTRACTIONS.release(copy)
    EXTRACTIONS.release(fmu)
    assert Path(a).is_dir()                       # one instance still uses it
    EXTRACTIONS.release(fmu)
    assert Path(a).is_dir() and EXTRACTIONS.folders() == []     # kept for the next process
    assert Path(a).parent == (tmp_path / "cache" / "nnhfc" / "extracted").resolve()


def test_without_the_extraction_cache_the_archive_is_removed_on_leaving(dist, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("NNHFC_EXTRACTION_CACHE", "0")
    with open_system(dist / SSP_NAME) as ssd:
        assert ssd.owned_dir is not None and ssd.file.is_file()
    assert not ssd.file.exists() and not (tmp_path / "cache" / "nnhfc" / "extracted").exists()


def test_sigterm_during_extraction_leaves_nothing_in_tmpdir(dist, tmp_path):
    """Killed by SIGTERM, it left every extracted copy behind. Now SIGTERM (and Ctrl-C)
    unwind as an error does: exit 143 with one line, TMPDIR empty."""
    import os
    import signal
    import subprocess
    import sys
    import time
    big = tmp_path / "big.ssp"
    with zipfile.ZipFile(dist / SSP_NAME) as src, zipfile.ZipFile(big, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            dst.writestr(info, src.read(info))
        block = os.urandom(1 << 20)
        for i in range(400):                       # 400 MB that do not compress: extraction takes a while
            dst.writestr(f"resources/data/{i}.bin", block[i:] + block[:i])
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "nnhfc.cli", "run", str(big), "--stop", "0.01"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env_with_tmpdir(scratch))
    deadline = time.time() + 60
    while time.time() < deadline and not any((d / "resources" / "data").is_dir() for d in scratch.glob("nnhfc_ssp_*")):
        time.sleep(0.01)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip() == "nnhfc: terminated (what was extracted is removed)"
    assert list(scratch.iterdir()) == []


def test_every_ssd_and_ssv_validates_against_omsimulators_schema(dist, tools):
    """The SSP 1.0 schema installed beside OMSimulator (its bin/schema/ssp) accepts every
    variant and parameter file, the OMSimulator annotations included."""
    folder = tools / "omsimulator" / "bin" / "schema" / "ssp"
    ssd = etree.XMLSchema(etree.parse(str(folder / "SystemStructureDescription.xsd")))
    ssv = etree.XMLSchema(etree.parse(str(folder / "SystemStructureParameterValues.xsd")))
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        for n in z.namelist():
            schema = ssd if n.endswith(".ssd") else ssv if n.endswith(".ssv") else None
            if schema is not None:
                assert schema.validate(etree.fromstring(z.read(n))), (n, str(schema.error_log))


@pytest.mark.slow
def test_omsimulator_loads_every_variant_without_a_warning(dist, tools, tmp_path):
    """OMSimulator 3.0 warned "Wrong/deprecated content detected but successfully loaded"
    on every load: it looks for its result-file settings under ``ssd:DefaultExperiment``
    and warns where there is no ``ssc:Annotation`` (Model::importFromSnapshot). Each
    variant's DefaultExperiment now carries one; each variant, as the archive's
    SystemStructure.ssd (its command line runs that one), loads and runs clean."""
    from tests.conftest import bare_env
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        members = {n: z.read(n) for n in z.namelist()}
    for variant in sorted(VARIANTS):
        ssp = tmp_path / f"{variant}.ssp"
        with zipfile.ZipFile(ssp, "w") as z:
            z.writestr("SystemStructure.ssd", members[f"{variant}.ssd"])
            for n, data in members.items():
                if not n.endswith(".ssd"):
                    z.writestr(n, data)
        r = subprocess.run([str(tools / "omsimulator" / "bin" / "OMSimulator"), "--stopTime=0.01", str(ssp)],
                           capture_output=True, text=True, env=bare_env(), cwd=tmp_path, timeout=600)
        out = r.stdout + r.stderr
        assert r.returncode == 0, (variant, out[-2000:])
        assert "warning:" not in out, (variant, out[-2000:])
        errors = [line for line in out.splitlines() if line.startswith("error:")]
        # OMSimulator imports no ssv:String (its importStartValuesHelper): the variants that bind
        # one (contact = "compliant", surface = "circle") lose it there, with this one line each
        strings = [n for n, data in members.items() if n.endswith(".ssv") and b"<ssv:String" in data
                   and n.split("/")[-1].encode() in members[f"{variant}.ssd"]]
        if strings:                 # and then run another system (TwoLinkCircle's arm on the wall)
            assert errors[0] == ("error:   [importStartValuesHelper] Failed to import ssv:Parameter:"
                                 "Unknown ParameterBinding-type"), (variant, errors)
        else:
            assert errors == [], (variant, errors)
    assert {v for v in VARIANTS if b"<ssv:String" not in b"".join(
        data for n, data in members.items() if n.endswith(".ssv")
        and n.split("/")[-1].encode() in members[f"{v}.ssd"])} == {"SystemStructure", "IdealSensing",
                                                                    "ThreeLinkWall"}
