"""The native FMUs' variable tables, generated from the Python slaves.

:func:`model_source` writes the C file of one FMU's :c:type:`Model`
(``fmu_runtime/native/nnhfc_model.h``): every variable of the slave as pythonfmu
registers it (name, value reference, type, causality, start value), what it is in
the native instance (a parameter in the vector ``P`` of
:meth:`~plant_models.parameters.ParameterSet.vector`, an input, an output, a local
viewing the state, a constant), the parameter check of its declaration, the
configure kernel's layout and the native entry points of the core. So the native
and the Python flavours of an FMU have one source for their variables, and the
modelDescription.xml that pythonfmu writes describes both.
"""

from __future__ import annotations

import json
import re

import numpy as np

from plant_models.accel import symbol_name

__all__ = ["model_source", "layout_header", "CHECKS"]

#: the parameter checks of plant_models.parameters, as the core's Check kinds
CHECKS = {"finite": "CK_FINITE", "positive": "CK_POSITIVE", "nonnegative": "CK_NONNEG",
          "positive_int": "CK_POSINT", "seed_check": "CK_SEED", "branch_check": "CK_BRANCH"}

_KERNELS = {
    "NNHybridController": ("fmu_controller.law.controller_configure", "fmu_controller.kernels.native_step",
                           "fmu_controller.kernels.native_outputs"),
    "ConstrainedArm": ("plant_models.plant.plant_configure", "plant_models.contact.native_step",
                       "plant_models.contact.native_outputs"),
}


def _c(s: str) -> str:
    """A C string literal."""
    return json.dumps(s)


def _check(decl) -> str:
    if decl.choices is not None:
        return "CK_CHOICE"
    if decl.kind in ("string", "boolean"):
        return "CK_NONE"
    check = decl.check
    name = check if isinstance(check, str) else getattr(check, "__name__", None)
    kind = CHECKS.get(name) if name else None
    if kind is None and check is not None:
        raise ValueError(f"{decl.name}: no native check for {check!r}")
    if kind is None:
        return "CK_FINITE" if decl.kind == "real" else "CK_NONE"
    return kind


def _cd(x: float) -> str:
    """A double as C reads it back to the bit."""
    if np.isnan(x):
        return "NAN"
    if np.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    return repr(float(x))


def model_source(ident: str, slave, guid: str) -> str:
    """The C source of the :c:type:`Model` of FMU ``ident`` from its slave instance
    ``slave`` (an :class:`~fmu_runtime.slave.ArraySlave` made with the build's
    resources) and the GUID of its modelDescription.xml."""
    from pythonfmu import Boolean, Integer, Real, String
    from pythonfmu.enums import Fmi2Causality, Fmi2Variability

    params = slave.params
    vector = params.vector()
    nP = vector.size + 1                        # + max_substep
    elem = {}                                   # FMI name -> (P index, declaration, value)
    k = 0
    for name, decl, value in params.items():
        if decl.structural:
            continue
        elem[name] = (k, decl, value)
        k += 1
    string_slots = {}
    for name, (_, decl, _) in elem.items():
        if decl.kind == "string":
            string_slots[name] = len(string_slots)
    families = list(slave._family_bit)
    fam_start, at = {}, 0
    for f in families:
        fam_start[f] = at
        at += slave.ports[f].size
    nu = at
    out_families = list(slave._output_sizes)
    out_start, at = {}, 0
    for f in out_families:
        out_start[f] = at
        at += slave._output_sizes[f]
    ny = at
    sizes = params.sizes
    n, p, m = sizes["n"], sizes["p"], sizes["m"]
    controller = ident == "NNHybridController"
    N_h = int(params.N_h) if controller else 0
    if controller:
        from fmu_controller.kernels import config_size, controller_work, state_size
        from fmu_controller.law import controller_layout as layout_of
        nx = int(state_size(n, p, m, N_h))
        ncfg = int(config_size(n))
        nwork = int(controller_work(nx, n, p, N_h))
    else:
        from plant_models.contact import config_size, plant_work
        from plant_models.plant import plant_layout as layout_of
        nx = 2 * n + 1
        ncfg = int(config_size(n))
        nwork = int(plant_work(n))
    layout = layout_of(params)

    rows = []
    for vr in sorted(slave.vars):
        var = slave.vars[vr]
        name = var.name
        vtype = {Real: "T_REAL", Integer: "T_INTEGER", Boolean: "T_BOOLEAN", String: "T_STRING"}[
            next(t for t in (Real, Integer, Boolean, String) if isinstance(var, t))]
        role, index, sindex, check, choices, start, sstart, structural = "R_CONST", 0, -1, "CK_NONE", None, 0.0, "", 0
        family = name.split("[", 1)[0]
        if name in elem:
            index, decl, value = elem[name]
            role, check = "R_PARAM", _check(decl)
            start = float(vector[index])
            if decl.kind == "string":
                sindex, sstart = string_slots[name], str(value)
                choices = "|".join(decl.choices) if decl.choices else None
        elif name == "max_substep":
            role, index, check, start = "R_PARAM", nP - 1, "CK_MAXSUBSTEP", float(slave.max_substep)
        elif var.causality == Fmi2Causality.input:
            i = int(re.match(r".*\[(\d+)\]$", name).group(1)) - 1
            role, index, start = "R_INPUT", fam_start[family] + i, float(slave.ports[family][i])
        elif var.causality == Fmi2Causality.output:
            i = int(re.match(r".*\[(\d+)\]$", name).group(1)) - 1 if "[" in name else 0
            role, index = "R_OUTPUT", out_start[family] + i
        elif var.variability == Fmi2Variability.constant:
            role, start, structural = "R_CONST", float(var.getter()), 1
        elif family in ("W", "V"):
            i, j = (int(v) - 1 for v in re.match(r".*\[(\d+),(\d+)\]$", name).groups())
            sW = (N_h + 1) * n
            role, index = "R_LOCAL", (i * n + j) if family == "W" else sW + i * N_h + j
        else:
            raise ValueError(f"{ident}: variable {name} has no native role")
        rows.append(f"    {{{vr}u, {_c(name)}, {vtype}, {role}, {index}, {sindex}, {check}, "
                    f"{_c(choices) if choices else 'NULL'}, {_cd(start)}, {_c(sstart)}, {structural}}},")

    def p_index(name):
        return elem[name][0] if name in elem else -1

    def s_slot(name):
        return string_slots.get(name, -1)

    configure, step, outputs = (symbol_name(k) for k in _KERNELS[ident])
    diagnose = symbol_name("plant_models.contact.plant_diagnose") if not controller else None
    lines = [
        "/* generated by nnhfc/native_model.py: the variables of one FMU (do not edit) */",
        "#include <math.h>",
        '#include "nnhfc_model.h"', "",
        f"extern long long {configure}(double, double, double **);",
        f"extern long long {step}(double, double, double **);",
        f"extern long long {outputs}(double, double, double **);",
        *([f"extern long long {diagnose}(double, double, double **);"] if diagnose else []), "",
        "static const Var VARS[] = {", *rows, "};", "",
        f"static const double LAYOUT[] = {{{', '.join(_cd(v) for v in layout)}}};",
        f"static const char *const FAMILIES[] = {{{', '.join(_c(f) for f in families)}}};",
        f"static const int FAMILY_START[] = {{{', '.join(str(fam_start[f]) for f in families)}}};",
        f"static const int FAMILY_SIZE[] = {{{', '.join(str(slave.ports[f].size) for f in families)}}};",
        f"static const char *const OUT_FAMILIES[] = {{{', '.join(_c(f) for f in out_families)}}};",
        f"static const int OUT_START[] = {{{', '.join(str(out_start[f]) for f in out_families)}}};",
        f"static const int OUT_SIZE[] = {{{', '.join(str(slave._output_sizes[f]) for f in out_families)}}};",
        f"static const int OUT_SCALAR[] = {{{', '.join('1' if f in slave._scalars else '0' for f in out_families)}}};",
        "",
        "const Model nnhfc_model = {",
        f"    .identifier = {_c(ident)}, .guid = {_c(guid)}, .component = {_c(params.component)},",
        f"    .kind = {'MODEL_CONTROLLER' if controller else 'MODEL_PLANT'},",
        f"    .n = {n}, .p = {p}, .m = {m}, .N_h = {N_h},",
        f"    .nvars = {len(rows)}, .vars = VARS,",
        f"    .nP = {nP}, .nS = {max(1, len(string_slots))}, .nu = {nu}, .ny = {ny}, .nx = {nx}, .ncfg = {ncfg},",
        f"    .nwork = {nwork},",
        f"    .layout = LAYOUT, .nlayout = {layout.size},",
        f"    .nfamilies = {len(families)}, .family_names = FAMILIES, .family_start = FAMILY_START,",
        "    .family_size = FAMILY_SIZE,",
        f"    .noutfamilies = {len(out_families)}, .out_family_names = OUT_FAMILIES, .out_family_start = OUT_START,",
        "    .out_family_size = OUT_SIZE, .out_family_scalar = OUT_SCALAR,",
        f"    .weights_file_slot = {s_slot('weights_file')}, .weights_out_slot = {s_slot('weights_out')},",
        f"    .mode_index = {p_index('mode')}, .learning_index = {p_index('learning')},",
        f"    .sensor_tau_index = {p_index('sensor_tau')}, .external_index = {p_index('use_external_reference')},",
        f"    .lambda_ref_start = {fam_start.get('lambda_ref', -1)}, .q1_ref_start = {fam_start.get('q1_ref', -1)},",
        f"    .dq1_ref_start = {fam_start.get('dq1_ref', -1)}, .ddq1_ref_start = {fam_start.get('ddq1_ref', -1)},",
        f"    .configure = {configure}, .step = {step}, .outputs = {outputs}, .diagnose = {diagnose or 'NULL'},",
        "};", ""]
    return "\n".join(lines)


def layout_header() -> str:
    """``nnhfc_layout.h``: the layouts the C layer shares with the kernels, written from the
    kernels' own names, so that C and Python declare each once: the slots of ``ptrs`` of
    each FMU's entry points (:data:`fmu_controller.kernels.PTRS`,
    :data:`plant_models.contact.PTRS`) and of the configuration kernels
    (:data:`plant_models.plant.CONFIGURE_PTRS`), the slot of ``max_substep`` in each
    ``cfg``, and the statuses of the configuration and of the plant's diagnosis."""
    from fmu_controller import kernels as K
    from plant_models import contact as C
    from plant_models import plant as PL

    def enum(prefix, names, module, attr):
        items = [f"{prefix}{name} = {getattr(module, attr + name)}" for name in names]
        return [f"enum {{ {', '.join(items)}, {prefix}COUNT = {len(names)} }};"]

    conf = {name: getattr(PL, "C_" + name) for name in PL.CONFIGURE_PTRS}
    lines = ["/* generated by nnhfc/native_model.py from the kernels' names (do not edit) */",
             "#ifndef NNHFC_LAYOUT_H", "#define NNHFC_LAYOUT_H", "",
             "/* the arrays of ptrs of the controller's step and outputs (fmu_controller.kernels.PTRS) */",
             *enum("CTRL_PTR_", K.PTRS, K, "P_"),
             "/* the arrays of ptrs of the plant's step, outputs and diagnosis (plant_models.contact.PTRS) */",
             *enum("PLANT_PTR_", C.PTRS, C, "P_"),
             "/* the arrays of ptrs of the configuration kernels (plant_models.plant.CONFIGURE_PTRS) */",
             "enum { " + ", ".join(f"CONF_PTR_{k} = {v}" for k, v in conf.items()) + " };",
             "/* the slot of max_substep in each FMU's cfg */",
             f"enum {{ CTRL_CFG_MAX_SUBSTEP = {K.CFG_MAX_SUBSTEP}, PLANT_CFG_MAX_SUBSTEP = {C.CFG_MAX_SUBSTEP} }};",
             "/* the statuses of the configuration kernels (plant_models.plant.STARTS) */",
             "enum { " + ", ".join(f"{k} = {v}" for k, v in PL.STARTS.items()) + " };",
             "/* the statuses of the plant's diagnosis of a failed step (plant_models.contact) */",
             f"enum {{ DIAG_OUT_OF_REACH = {C.DIAG_OUT_OF_REACH}, DIAG_SINGULAR = {C.DIAG_SINGULAR}, "
             f"DIAG_OTHER = {C.DIAG_OTHER} }};",
             "", "#endif", ""]
    return "\n".join(lines)


def vars3_source(table: str) -> str:
    """The C source of the FMI 3.0 value-reference table (``nnhfc_vars3``, fmu_core.h) from
    the text table of :func:`nnhfc.fmi3.model_description3` (``token ...``, then one line
    ``<vr> <name> <kind> <count> <item>...`` per FMI 3.0 variable, value references 0, 1, ...)."""
    lines = table.strip().splitlines()
    token = lines[0].split(None, 1)[1]
    rows, items = [], []
    for k, line in enumerate(lines[1:]):
        vr, name, kind, count, *rest = line.split()
        if int(vr) != k:
            raise ValueError(f"FMI 3.0 value references are not 0, 1, ...: {line!r}")
        if kind == "U":
            rows.append(f"    {{{_c(name)}, 'U', 1, NULL, {int(rest[0])}ull}},")
        elif kind == "T":
            rows.append(f"    {{{_c(name)}, 'T', 0, NULL, 0}},")
        else:
            items.append(f"static const unsigned I{k}[] = {{{', '.join(rest)}}};")
            rows.append(f"    {{{_c(name)}, '{kind}', {int(count)}, I{k}, 0}},")
    return "\n".join(["/* generated by nnhfc/native_model.py: FMI 3.0's value references (do not edit) */",
                      "#include <stddef.h>", '#include "fmu_core.h"', "", *items, "",
                      "const Var3 nnhfc_vars3[] = {", *rows, "};",
                      f"const unsigned nnhfc_nvars3 = {len(rows)};",
                      f"const char nnhfc_token3[] = {_c(token)};", ""])
