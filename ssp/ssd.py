"""Reading SSP 1.0 system descriptions: classes named after the schema's elements.

fmpy's ``read_ssd`` reads only ``SystemStructure.ssd`` of an archive and drops
parameter bindings and the default experiment; this reader handles any
variant, component- and system-level ``ParameterBinding`` (referenced ``.ssv``
or inline), ``DefaultExperiment`` and the OMSimulator step-size annotation. It
reuses fmpy's bundled XSD validation and its ``.ssv`` parser.
"""

from __future__ import annotations

import os
import posixpath
from dataclasses import dataclass, field
from pathlib import Path

from .package import safe_extract
from .validated import parsed_once, validate_once

__all__ = ["SSPError", "Connector", "Connection", "Parameter", "ParameterBinding", "Component",
           "System", "DefaultExperiment", "SystemStructureDescription", "read_ssd", "open_system",
           "validate_ssd"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}


class SSPError(ValueError):
    """A system description that cannot be read or used."""


@dataclass
class Connector:
    name: str
    kind: str


@dataclass
class Connection:
    startElement: str
    startConnector: str
    endElement: str
    endConnector: str


@dataclass
class Parameter:
    name: str
    type: str
    value: str


@dataclass
class ParameterBinding:
    """One ``ssd:ParameterBinding``: its parameters, read from the source or inline."""

    source: str | None
    prefix: str
    parameters: list[Parameter]


@dataclass
class Component:
    name: str
    source: str
    path: Path                      # the FMU on disk
    connectors: list[Connector] = field(default_factory=list)
    parameterBindings: list[ParameterBinding] = field(default_factory=list)

    @property
    def kinds(self) -> dict[str, str]:
        """``{connector name: kind}`` of the declared connectors."""
        return {k.name: k.kind for k in self.connectors}


@dataclass
class System:
    name: str
    elements: dict[str, Component]
    connections: list[Connection]
    parameterBindings: list[ParameterBinding]
    stepSize: float | None = None


@dataclass
class DefaultExperiment:
    startTime: float = 0.0
    stopTime: float | None = None


@dataclass
class SystemStructureDescription:
    name: str
    file: Path
    system: System
    defaultExperiment: DefaultExperiment
    owned_dir: Path | None = None      # an extraction folder to remove on close()

    def close(self) -> None:
        """Remove the folder :func:`open_system` extracted the archive into (if any)."""
        if self.owned_dir is not None:
            import shutil
            shutil.rmtree(self.owned_dir, ignore_errors=True)
            self.owned_dir = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def parameter_values(self) -> list[tuple[str, str, Parameter]]:
        """Every bound parameter as ``(component, variable, parameter)``, in the
        order they apply: component-level bindings, then system-level ones."""
        out = []
        for comp in self.system.elements.values():
            for b in comp.parameterBindings:
                for p in b.parameters:
                    out.append((comp.name, _strip(p.name, b.prefix), p))
        for b in self.system.parameterBindings:
            for p in b.parameters:
                name = _strip(p.name, b.prefix)
                comp, dot, var = name.partition(".")
                if not dot or comp not in self.system.elements:
                    raise SSPError(f"system-level parameter {p.name!r} names no component")
                out.append((comp, var, p))
        return out


def _strip(name, prefix):
    if prefix and name.startswith(prefix):
        return name[len(prefix):]
    return name


def _validate(root, xsd, label) -> None:
    """Validate ``root`` against one of the SSP 1.0 XSDs that fmpy ships, unless the same
    element validated before; an SSPError of one line, ``label: ...``, with the schema's
    first complaint."""
    from fmpy.ssp.ssd import validate_tree
    from lxml import etree

    def check():
        try:
            validate_tree(root, xsd)
        except Exception as exc:  # fmpy raises a bare Exception, "Failed to validate X:\nERROR (line ...)"
            lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
            detail = " ".join(lines[1:] if len(lines) > 1 and lines[0].startswith("Failed to validate") else lines)
            raise SSPError(f"{label}: not valid against {xsd}: {detail}") from None
    # once per content (ssp.validated): loading the XSDs is most of the cost
    validate_once(etree.tostring(root), xsd, check)


def _read(path, label) -> bytes:
    """The bytes of the file ``path``; an SSPError naming ``label`` if it cannot be read."""
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise SSPError(f"{label}: cannot read ({exc})") from None


def _parse(content: bytes, path, label):
    """The root element of the XML document ``content`` (the file ``path``, which parse
    errors name); an SSPError naming ``label`` if it is not well-formed XML."""
    from lxml import etree
    try:
        return etree.fromstring(content, base_url=str(path))
    except etree.XMLSyntaxError as exc:
        raise SSPError(f"{label}: cannot read ({exc})") from None


def validate_ssd(root, label="the SSD") -> None:
    """Validate against the SSP 1.0 XSD that fmpy ships (raises SSPError)."""
    _validate(root, "SystemStructureDescription.xsd", label)


#: in the environment, "1": sources outside the archive (or the .ssd's folder) are allowed
#: (``nnhfc ... --allow-external-sources``; the environment reaches sweep workers too)
ALLOW_EXTERNAL_ENV = "NNHFC_ALLOW_EXTERNAL_SOURCES"
#: the most components a system may have: every component is an FMU instance in memory
MAX_COMPONENTS = 256


def _external_allowed(allow_external):
    if allow_external is None:
        return os.environ.get(ALLOW_EXTERNAL_ENV, "").strip().lower() in ("1", "true", "yes", "on")
    return bool(allow_external)


def _source_path(base: Path, source: str, what: str, allow_external) -> Path:
    """``source`` resolved against ``base`` (the root of an extracted SSP, or an .ssd's
    folder). SSP 1.0 resolves sources relative to the archive: a source that leaves it
    (an absolute path, a URI, ``..``) is refused unless ``allow_external``."""
    path = (base / source).resolve()
    root = base.resolve()
    inside = "://" not in source and not os.path.isabs(source) and (path == root or root in path.parents)
    if not inside and not _external_allowed(allow_external):
        raise SSPError(f"{what} source {source!r} is outside the archive (SSP 1.0 resolves sources "
                       f"inside it; --allow-external-sources or {ALLOW_EXTERNAL_ENV}=1 to use it)")
    return path


def _parameter_set(root) -> list[tuple[str, str, str]]:
    """``(name, type, value)`` of each parameter of the ``ssv:ParameterSet`` ``root`` (fmpy's
    reader of it)."""
    from fmpy.ssp.ssd import _get_parameter_set
    return [(p.name, p.type, p.value) for p in _get_parameter_set(root).parameters]


def _binding_content(elem):
    """What one ``ssd:ParameterBinding`` element says: ``(source, prefix, parameters)``, the
    parameters of an inline ``ParameterValues`` (:func:`_parameter_set`), else None."""
    root = elem.find("ssd:ParameterValues/ssv:ParameterSet", NS)
    return elem.get("source"), elem.get("prefix") or "", None if root is None else _parameter_set(root)


def _ssv_content(content: bytes, path, label):
    """:func:`_parameter_set` of an ``.ssv`` document, validated (:func:`parsed_once`)."""
    def parse():
        root = _parse(content, path, label)
        _validate(root, "SystemStructureParameterValues.xsd", label)
        return _parameter_set(root)
    return parsed_once(content, "ssv parameters", parse)


def _read_binding(content, base: Path, allow_external=None) -> ParameterBinding:
    """The :class:`ParameterBinding` of :func:`_binding_content`'s ``content``: its source's
    parameters, read (inside ``base`` unless ``allow_external``), or the inline ones."""
    source, prefix, inline = content
    if source is not None:
        path = _source_path(base, source, "ParameterBinding", allow_external)
        if not path.is_file():
            raise SSPError(f"ParameterBinding source {source!r} not found")
        params = _ssv_content(_read(path, source), path, source)
    elif inline is None:
        raise SSPError("ParameterBinding without source or inline ParameterValues")
    else:
        params = inline
    return ParameterBinding(source, prefix, [Parameter(*p) for p in params])


def _ssd_content(content: bytes, path, label, validate):
    """What an ``.ssd`` document says, as plain values, for :func:`read_ssd` to check and
    resolve (:func:`parsed_once`: a later process with the same bytes reads it back without
    lxml): its name, the system's name, its components ``(name, source, connectors,
    bindings)``, connections, system-level bindings (:func:`_binding_content`), the
    OMSimulator step size and ``DefaultExperiment``'s times, as the document writes them."""
    def parse():
        root = _parse(content, path, label)
        if validate:
            validate_ssd(root, label)
        sys_el = root.find("ssd:System", NS)
        components = [(c.get("name"), c.get("source"),
                       [(k.get("name"), k.get("kind")) for k in c.findall("ssd:Connectors/ssd:Connector", NS)],
                       [_binding_content(b) for b in c.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS)])
                      for c in sys_el.findall("ssd:Elements/ssd:Component", NS)]
        connections = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
                       for c in sys_el.findall("ssd:Connections/ssd:Connection", NS)]
        bindings = [_binding_content(b) for b in sys_el.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS)]
        fsm = sys_el.find(".//oms:FixedStepMaster", NS)
        de = root.find("ssd:DefaultExperiment", NS)
        return {"name": root.get("name"), "system": sys_el.get("name"), "components": components,
                "connections": connections, "bindings": bindings,
                "step": fsm.get("stepSize") if fsm is not None else None,
                "experiment": None if de is None else (de.get("startTime"), de.get("stopTime"))}
    return parsed_once(content, "ssd validated" if validate else "ssd", parse)


def read_ssd(ssd_file, base_dir=None, validate=True, label=None, allow_external=None) -> SystemStructureDescription:
    """Read one ``.ssd`` file; ``source`` paths resolve against ``base_dir``
    (default: the file's folder, the root of an extracted SSP). Errors name the
    file as ``label`` (default: its path; ``X.ssp:Variant.ssd`` from :func:`open_system`).

    Besides the XSD, it checks that every component's FMU exists, that a
    connection joins declared connectors of existing elements (an output or
    parameter to an input or parameter) and that DefaultExperiment's times are
    numbers. Component and ParameterBinding sources must lie inside ``base_dir`` unless
    ``allow_external`` (default: the ``NNHFC_ALLOW_EXTERNAL_SOURCES`` environment
    variable), and a system has at most :data:`MAX_COMPONENTS` components.
    """
    ssd_file = Path(ssd_file)
    label = label or str(ssd_file)
    base = Path(base_dir) if base_dir is not None else ssd_file.parent
    doc = _ssd_content(_read(ssd_file, label), ssd_file, label, validate)
    elements = {}
    if len(doc["components"]) > MAX_COMPONENTS:
        raise SSPError(f"{label}: {len(doc['components'])} components, more than {MAX_COMPONENTS} "
                       "(each is an FMU instance in memory)")
    for name, source, connectors, bindings in doc["components"]:
        path = _source_path(base, source, f"{label}: component {name}:", allow_external)
        comp = Component(
            name=name, source=source, path=path,
            connectors=[Connector(*k) for k in connectors],
            parameterBindings=[_read_binding(b, base, allow_external) for b in bindings])
        if not path.is_file():
            raise SSPError(f"{label}: component {comp.name}: FMU {source!r} not found")
        elements[comp.name] = comp
    connections = [Connection(*c) for c in doc["connections"]]
    kinds_of = {name: comp.kinds for name, comp in elements.items()}
    for c in connections:
        where = f"{label}: connection {c.startElement}.{c.startConnector} -> {c.endElement}.{c.endConnector}"
        for el, connector, wrong in ((c.startElement, c.startConnector, "input"),
                                     (c.endElement, c.endConnector, "output")):
            if el not in elements:
                raise SSPError(f"{where}: no element {el!r}")
            kinds = kinds_of[el]
            if kinds and connector not in kinds:
                raise SSPError(f"{where}: {el} declares no connector {connector!r}")
            if kinds.get(connector) == wrong:
                raise SSPError(f"{where}: {el}.{connector} is an {wrong} connector")
    bindings = [_read_binding(b, base, allow_external) for b in doc["bindings"]]
    step = float(doc["step"]) if doc["step"] else None
    experiment = DefaultExperiment()
    if doc["experiment"] is not None:
        start, stop = doc["experiment"]
        try:
            experiment = DefaultExperiment(float(start if start is not None else 0.0), float(stop) if stop else None)
        except ValueError:
            raise SSPError(f"{label}: DefaultExperiment startTime = {start!r}, "
                           f"stopTime = {stop!r}: not numbers") from None
    system = System(doc["system"], elements, connections, bindings, step)
    return SystemStructureDescription(doc["name"], ssd_file, system, experiment)


def _members_for(archive, ssd_name):
    """Which members of the SSP ``archive`` the variant ``ssd_name`` needs extracted: all
    but the FMUs that none of its components names (an SSP of several variants carries
    FMUs for each), or None (all of them) where that cannot be told: a variant, an
    archive or an XML that the reading proper will report on."""
    import zipfile

    from lxml import etree
    try:
        with zipfile.ZipFile(archive) as z:
            root = etree.fromstring(z.read(ssd_name))
    except Exception:  # noqa: BLE001 - read_ssd and safe_extract say what is wrong
        return None
    used = {posixpath.normpath(c.get("source", "")) for c in root.iter(f"{{{NS['ssd']}}}Component")}
    return lambda member: not member.endswith(".fmu") or posixpath.normpath(member) in used


def open_system(path, variant: str | None = None, workdir=None, allow_external=None) -> SystemStructureDescription:
    """Open an ``.ssp`` (extracted safely into ``workdir``) or an ``.ssd``.

    Parameters
    ----------
    path : str or Path
        ``X.ssp`` or ``X.ssd``; ``X.ssp:Variant`` selects a variant too.
    variant : str, optional
        Name of a root-level ``.ssd`` of the archive (``"IdealSensing"``);
        default ``SystemStructure.ssd``.

    Without ``workdir``, the archive is read from the user's cache's folder of its content
    (:func:`ssp.extracted.extracted_once`: extracted there by the first process that opened
    it); with ``workdir``, or with that cache switched off, it is extracted into
    ``workdir`` or a folder of its own, which ``close()`` removes (as does leaving
    ``with open_system(...) as ssd:``).
    """
    path = str(path)
    if variant is None and ".ssp:" in path:
        path, variant = path.split(".ssp:", 1)
        path += ".ssp"
    p = Path(path)
    if not p.exists():
        raise SSPError(f"{path}: no such file")
    if p.suffix == ".ssd":
        if variant:
            raise SSPError("a variant can only be chosen inside an .ssp")
        return read_ssd(p, allow_external=allow_external)
    if p.suffix != ".ssp":
        raise SSPError(f"{path}: expected an .ssp or .ssd file")
    name = variant or "SystemStructure"
    if not name.endswith(".ssd"):
        name += ".ssd"
    cached = None
    if workdir is None:                # the user's cache's folder of this content, if it has one
        from .extracted import extracted_once
        cached = extracted_once(p, "ssp", safe_extract)
    owned = workdir is None and cached is None
    if owned:
        import tempfile
        workdir = tempfile.mkdtemp(prefix="nnhfc_ssp_")
    try:
        root = cached if cached is not None else safe_extract(p, workdir, include=_members_for(p, name))
        ssd_file = root / name
        if os.sep in name or not ssd_file.is_file():
            have = sorted(f.stem for f in root.glob("*.ssd"))
            raise SSPError(f"{p.name} has no variant {variant!r}; it has {', '.join(have)}")
        ssd = read_ssd(ssd_file, base_dir=root, label=f"{p.name}:{name}", allow_external=allow_external)
    except BaseException:
        if owned:
            import shutil
            shutil.rmtree(workdir, ignore_errors=True)
        raise
    ssd.owned_dir = Path(workdir) if owned else None
    return ssd
