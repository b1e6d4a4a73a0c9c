"""The Probe FMU (``tests/probe/probe.c``): a C co-simulation FMU of known answers and
failures on command, built in a second for the master's engine tests (loops, orders,
extrapolation, the instance pool, failures), which the Reference FMUs cannot fail.

Its model (FMI 2.0, one instance = one copy of)::

    x' = u2                        forward Euler: x_{k+1} = x_k + h u2 (u2 held over the step)
    y1 = a u1 + p u1^3 + u3 + x + c   depends on u1 and u3 (direct feedthrough); from
                                      fail_after on, a + late_a is the gain of u1
    y2 = x                         depends on nothing
    steps, sets, time, stop        doStep and SetReal calls so far, the FMU's own time,
                                   the stop time it was set up with (-1: none)

and its failures, Integer parameters with -1 for never: ``fail_step``, ``fail_get``,
``fail_set`` (the n-th call from 0 returns ``fail_status``, default 3 = fmi2Error),
``exit_status`` (of fmi2ExitInitializationMode), ``reset_status`` (of fmi2Reset) and
``init_error`` (1: an error logged during initialization, the call returning fmi2OK),
``fail_get_vr`` / ``fail_set_vr`` (any GetReal / SetReal of that value reference from the
FMU's time ``fail_after`` on), ``terminate_status``; ``quiet`` = 1 logs nothing, ``log_steps``
= 1 logs every step (in bytes that are not UTF-8). Instances named ``no_instance...``,
``no_setup...`` or ``no_enter...`` refuse that call. A doStep from another time than the
FMU's own, or with a noSetFMUStatePriorToCurrentPoint other than 0 or 1, is refused
(fmi2Error). Messages are logged only with loggingOn, as the standard has it.
"""

import zipfile
from pathlib import Path

from fmpy import platform, sharedLibraryExtension

from cosim.ccompiler import shared_library

SOURCE = Path(__file__).parent / "probe" / "probe.c"
GUID = "{probe-0001}"

REALS = [  # name, vr, causality, variability, initial, start
    ("u1", 0, "input", "continuous", None, "0"),
    ("u2", 1, "input", "continuous", None, "0"),
    ("y1", 2, "output", "continuous", None, None),
    ("y2", 3, "output", "continuous", None, None),
    ("steps", 4, "output", "discrete", None, None),
    ("sets", 5, "output", "discrete", None, None),
    ("time", 6, "output", "continuous", None, None),
    ("u3", 8, "input", "continuous", None, "0"),
    ("stop", 9, "output", "discrete", None, None),
    ("a", 10, "parameter", "fixed", "exact", "0"),
    ("p", 11, "parameter", "fixed", "exact", "0"),
    ("c", 12, "parameter", "fixed", "exact", "0"),
    ("x0", 13, "parameter", "fixed", "exact", "0"),
    ("late_a", 14, "parameter", "fixed", "exact", "0"),
    ("fail_after", 15, "parameter", "fixed", "exact", "0"),
    ("version", 16, "local", "constant", "exact", "1"),
    ("x", 17, "local", "continuous", "calculated", None),
    ("no_set_prior", 18, "output", "discrete", None, None),
]
INTEGERS = [("fail_step", 20, "-1"), ("fail_status", 21, "3"), ("fail_get", 22, "-1"),
            ("fail_set", 23, "-1"), ("exit_status", 24, "0"), ("reset_status", 25, "0"),
            ("init_error", 26, "0"), ("fail_get_vr", 27, "-1"), ("fail_set_vr", 28, "-1"), ("quiet", 29, "0"),
            ("terminate_status", 30, "0"), ("log_steps", 31, "0")]
#: FMI 3.0 only: the n-th doStep (from 0) returns early at t + h/2, or asks to terminate
INTEGERS3 = INTEGERS + [("early_at", 32, "-1"), ("terminate_at", 33, "-1")]
#: FMI 3.0's name of this platform's binaries folder
FMI3_PLATFORM = {"linux64": "x86_64-linux", "darwin64": "x86_64-darwin", "win64": "x86_64-windows"}.get(
    platform, platform)


def model_description(cosimulation=True, structure=True):
    """The Probe's modelDescription.xml; ``cosimulation=False`` declares Model Exchange
    instead, ``structure=False`` leaves the outputs out of ModelStructure (so a master must
    take each output to depend on every input)."""
    rows = []
    for name, vr, causality, variability, initial, start in REALS:
        attrs = f'name="{name}" valueReference="{vr}" causality="{causality}" variability="{variability}"'
        if initial:
            attrs += f' initial="{initial}"'
        real = f'<Real start="{start}"/>' if start else "<Real/>"
        rows.append(f"    <ScalarVariable {attrs}>{real}</ScalarVariable>")
    for name, vr, start in INTEGERS:
        rows.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="parameter" '
                    f'variability="fixed" initial="exact"><Integer start="{start}"/></ScalarVariable>')
    rows.append('    <ScalarVariable name="label" valueReference="40" causality="parameter" variability="fixed" '
                'initial="exact"><String start=""/></ScalarVariable>')        # fmi2SetString refuses
    index = {name: i + 1 for i, name in enumerate(r[0] for r in REALS + INTEGERS)}
    deps = {"y1": f'{index["u1"]} {index["u3"]}'}
    outputs = "\n".join(f'      <Unknown index="{index[name]}" dependencies="{deps.get(name, "")}"/>'
                         for name, _, causality, *_ in REALS if causality == "output")
    kind = ('<CoSimulation modelIdentifier="probe" canHandleVariableCommunicationStepSize="true"/>'
            if cosimulation else '<ModelExchange modelIdentifier="probe"/>')
    structure_xml = f"""    <Outputs>
{outputs}
    </Outputs>
    <InitialUnknowns>
{outputs}
    </InitialUnknowns>
""" if structure else ""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Probe" guid="{GUID}" generationTool="nnhfc tests"
    variableNamingConvention="flat" numberOfEventIndicators="0">
  {kind}
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
{structure_xml}  </ModelStructure>
</fmiModelDescription>
"""


def model_description3(arrays=True):
    """The Probe's FMI 3.0 modelDescription.xml: its variables as Float64 and Int32 (the
    output ``time`` is the independent variable here), with ``arrays`` the parameter
    ``w[3]`` (start 1 2 3), the output ``v[2] = [x, y1]`` and the Int32 array ``iw[2]``
    besides."""
    rows = ['    <Float64 name="time" valueReference="1000" causality="independent" variability="continuous"/>']
    for name, vr, causality, variability, initial, start in REALS:
        if name == "time":
            continue
        attrs = f'name="{name}" valueReference="{vr}" causality="{causality}" variability="{variability}"'
        attrs += f' initial="{initial}"' if initial else ""
        attrs += f' start="{start}"' if start else ""
        rows.append(f"    <Float64 {attrs}/>")
    for name, vr, start in INTEGERS3:
        rows.append(f'    <Int32 name="{name}" valueReference="{vr}" causality="parameter" variability="fixed" '
                    f'start="{start}"/>')
    if arrays:
        rows.append('    <Float64 name="w" valueReference="50" causality="parameter" variability="fixed" '
                    'start="1 2 3"><Dimension start="3"/></Float64>')
        rows.append('    <Float64 name="v" valueReference="51" causality="output" variability="continuous">'
                    '<Dimension start="2"/></Float64>')
        rows.append('    <Int32 name="iw" valueReference="52" causality="parameter" variability="fixed" '
                    'start="0 0"><Dimension start="2"/></Int32>')     # an array the master does not set
    deps = {"y1": "0 8", "v": "0 8"}
    outputs = [(name, vr) for name, vr, causality, *_ in REALS if causality == "output" and name != "time"]
    outputs += [("v", 51)] if arrays else []
    structure = "\n".join(f'    <{tag} valueReference="{vr}" dependencies="{deps.get(name, "")}"/>'
                           for tag in ("Output", "InitialUnknown") for name, vr in outputs)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Probe" instantiationToken="{GUID}" generationTool="nnhfc tests"
    variableNamingConvention="structured">
  <CoSimulation modelIdentifier="probe" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
{structure}
  </ModelStructure>
</fmiModelDescription>
"""


def package(folder, name, xml, fmi3=False):
    """``name.fmu`` in ``folder``: the modelDescription ``xml`` and the Probe's binary,
    compiled for this platform (cached by source), in FMI 2.0's or FMI 3.0's folder."""
    folder = Path(folder)
    so = shared_library(SOURCE, [], folder / "cache", prune=False, libs=("-lm",))
    fmu = folder / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", xml)
        z.write(so, f"binaries/{FMI3_PLATFORM if fmi3 else platform}/probe{sharedLibraryExtension}")
    return fmu


def build3(folder, name="probe3", arrays=True):
    """``name.fmu``: the Probe as an FMI 3.0 co-simulation FMU (the same binary)."""
    return package(folder, name, model_description3(arrays), fmi3=True)


def build(folder, name="probe", **variant):
    """``name.fmu`` in ``folder`` (``variant``: see :func:`model_description`)."""
    return package(folder, name, model_description(**variant))


__all__ = ["build", "build3", "package", "GUID", "model_description", "model_description3"]
