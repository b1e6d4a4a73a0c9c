"""ssp: the packaged archive, its validity, safe extraction and the SSD reader."""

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
    assert not ssd.file.exists()                  # the extracted archive is removed on leaving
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

    from cosim.system import run_system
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
