"""The closed loop as one FMU: both FMUs in an fmpy container (``HybridForceControlSystem.fmu``).

For fmpy's command line and tools that import one FMU at a time. The container
exposes the gains and reference parameters of the controller, the plant's
contact parameters, and the outputs of ``interface.md``.

The container's variables are exactly the mapped ones, in mapping order, and
:func:`_repair` fixes what fmpy 0.3.32's FMI 2 container gets wrong (the
outputs shifted by one value reference, connection types it cannot read).
"""

from __future__ import annotations

import json
import re
import tempfile
import zipfile
from pathlib import Path

from fmpy import read_model_description
from fmpy.container_fmu import Configuration
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.container_fmu.config import Component, Connection
from fmpy.model_description import CoSimulation, DefaultExperiment, ModelDescription, ModelVariable, Unknown

from .native import content_guid, write_members

__all__ = ["CONTAINER_NAME", "build_container"]

CONTAINER_NAME = "HybridForceControlSystem.fmu"

CTRL_PARAMETERS = ("Lambda", "Kv", "Kf", "KI", "F_gain", "G_gain", "kappa", "Kz", "ZB", "learning",
                   "weight_seed", "q1_offset[1]", "q1_amplitude[1]", "q1_omega[1]", "lambda_d[1]")
PLANT_PARAMETERS = ("sensor_tau", "k_env", "d_env", "q1_start[1]")
OUTPUTS = (("plant", "q"), ("plant", "dq"), ("plant", "lambda"), ("plant", "lambda_true"),
           ("ctrl", "tau"), ("ctrl", "e"), ("ctrl", "lambda_err"), ("ctrl", "W_norm"), ("ctrl", "V_norm"))


def _copy(v: ModelVariable, **changes) -> ModelVariable:
    fields = dict(name=v.name, type=v.type, causality=v.causality, variability=v.variability,
                  initial=v.initial, start=v.start, description=v.description)
    fields.update(changes)
    return ModelVariable(**fields)


#: the instantiation token fmpy writes, replaced by the content's (:func:`_repair`)
_TOKEN_PLACEHOLDER = "{00000000-0000-0000-0000-00000000c0de}"


def build_container(ctrl_fmu, plant_fmu, out_path, step=1e-3, fmi_version="2.0") -> Path:
    """Write the container FMU of the default connection (plant sensor -> controller), in
    FMI ``fmi_version`` ("2.0", or "3.0" over FMI 3.0 FMUs with scalar ports: the
    container's configuration connects scalars)."""
    ctrl_md = read_model_description(str(ctrl_fmu))
    plant_md = read_model_description(str(plant_fmu))
    ctrl = Component(name="ctrl", filename=Path(ctrl_fmu), modelDescription=ctrl_md)
    plant = Component(name="plant", filename=Path(plant_fmu), modelDescription=plant_md)
    cv = {v.name: v for v in ctrl_md.modelVariables}
    pv = {v.name: v for v in plant_md.modelVariables}
    comps = {"ctrl": (ctrl, cv), "plant": (plant, pv)}

    variables, mappings, outputs = [], {}, []
    for comp, names in (("ctrl", CTRL_PARAMETERS), ("plant", PLANT_PARAMETERS)):
        component, vars_ = comps[comp]
        for name in names:
            src = vars_[name]
            var = _copy(src, name=name if comp == "ctrl" else f"plant_{name}", causality="parameter",
                        variability="tunable" if src.variability == "tunable" else "fixed")
            variables.append(var)
            mappings[var] = [(component, src)]
    for comp, family in OUTPUTS:
        component, vars_ = comps[comp]
        for name, src in vars_.items():
            if src.causality == "output" and (name == family or name.startswith(family + "[")):
                var = _copy(src, causality="output", variability="continuous", initial=None, start=None)
                variables.append(var)
                mappings[var] = [(component, src)]
                outputs.append(var)
    md = ModelDescription(fmiVersion=fmi_version, modelName="HybridForceControlSystem",
                          instantiationToken=_TOKEN_PLACEHOLDER, description=(
                              "NN hybrid force/position controller and constrained arm, "
                              "closed loop (nnhfc)"))
    md.coSimulation = CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=step)
    md.defaultExperiment = DefaultExperiment(startTime="0", stopTime="20", stepSize=str(step))
    md.modelVariables = variables
    md.outputs = [Unknown(index=variables.index(o) + 1, variable=o, dependencies=[]) for o in outputs]
    md.initialUnknowns = list(md.outputs)

    def conn(src, dst, src_names, dst_names):
        return Connection(startElement=comps[src][0], startConnectors=[comps[src][1][n] for n in src_names],
                          endElement=comps[dst][0], endConnectors=[comps[dst][1][n] for n in dst_names])

    n = sum(1 for k in pv if k.startswith("tau["))
    taus = [f"tau[{i}]" for i in range(1, n + 1)]
    qs = [f"q[{i}]" for i in range(1, n + 1)] + [f"dq[{i}]" for i in range(1, n + 1)] + ["lambda[1]"]
    connections = [conn("plant", "ctrl", qs, qs), conn("ctrl", "plant", taus, taus)]
    config = Configuration(parallelDoStep=False, modelDescription=md, components=[ctrl, plant],
                           connections=connections, variableMappings=mappings)
    out_path = Path(out_path)
    with tempfile.TemporaryDirectory(prefix="nnhfc_container_") as tmp:
        create_container_fmu(config, Path(tmp), out_path.resolve())
    _repair(out_path, fmi3=fmi_version.startswith("3"))
    return out_path


def _repair(path: Path, fmi3: bool = False) -> None:
    """Work around two defects of fmpy 0.3.32's container writer, in our copy.

    * Connections keep the FMI 2 type name ``Real``, which the container
      binary rejects (``unknown variant `Real```; variables are translated to
      ``Float64``, connections are not).
    * The binary reads value reference ``k`` as the ``k``-th configured
      variable counting from 1 (as if 0 were FMI 3's ``time``), but the writer
      numbers them from 0: every output came out one variable early. The
      value references are shifted by one to match.
    * ``shutil.make_archive`` packs a stray empty ``Container.zip`` into the FMU.
    * FMI 3.0 (``fmi3``): the model description lacks the independent variable ``time``
      that FMI 3.0 requires (fmpy validate: "Exactly one independent variable must be
      defined"); the binary keeps value reference 0 for it (above), so it is added there.
    """
    with zipfile.ZipFile(path) as z:
        members = [(i, z.read(i.filename)) for i in z.infolist() if i.filename != "Container.zip"]
    out = []
    for info, data in members:
        if info.filename == "resources/container.json":
            doc = json.loads(data)
            names = {"Real": "Float64", "Integer": "Int32"}
            for c in doc["connections"]:
                c["variableType"] = names.get(c["variableType"], c["variableType"])
            data = json.dumps(doc, indent=4).encode()
        elif info.filename == "modelDescription.xml":
            data = re.sub(rb'valueReference="(\d+)"', lambda m: b'valueReference="%d"' % (int(m.group(1)) + 1), data)
            if fmi3:        # value reference 0, which the binary keeps for it, is FMI 3.0's time
                data = data.replace(b"<ModelVariables>", b'<ModelVariables>\n    <Float64 name="time" '
                                    b'valueReference="0" causality="independent" variability="continuous"/>', 1)
        out.append((info.filename, data))
    # the instantiation token of the content (nnhfc.native.content_guid of the model
    # description, which names the inner FMUs' own), in the model description and in the
    # configuration the binary checks it against; fixed time stamps: the same bytes each build
    members = dict(out)
    token = ("{" + content_guid(members["modelDescription.xml"].decode()) + "}").encode()
    for name in ("modelDescription.xml", "resources/container.json"):
        if _TOKEN_PLACEHOLDER.encode() not in members[name]:
            raise ValueError(f"the container's {name} lacks its instantiation token")
        members[name] = members[name].replace(_TOKEN_PLACEHOLDER.encode(), token)
    write_members(path, members)
