"""``nnhfc compare``: the NN controller against learning-off and computed torque.

Three co-simulations of the same SSP variant with the project's master and
FMUs, run in parallel processes:

``nn``
    the NN hybrid controller as configured;
``learning_off``
    the same controller with ``learning = false`` (W frozen at 0: PD plus force feedback);
``computed_torque``
    ``mode = computed_torque``: the exact f(x) from the plant's own arm
    parameters (copied into the controller) plus the same force feedback.

Writes ``compare.json``, ``compare.csv``, PNG plots and ``report.md``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from cosim.results import Results

from .summary import summary

__all__ = ["CASES", "compare", "table", "write_report"]

CASES = {
    "nn": ("NN hybrid (learning on)", {}),
    "learning_off": ("learning off (PD + force feedback)", {"ctrl.learning": "false"}),
    "computed_torque": ("computed torque, exact model", {"ctrl.mode": "computed_torque"}),
}

#: the plant's arm parameters that computed torque must know exactly
ARM_NAMES = ("m", "g", "Fv", "Fc", "Fc_eps")

COLUMNS = [
    ("max_abs_e", "max abs e (rad)"), ("rms_e", "rms e (rad)"),
    ("rms_lambda_err", "rms force error (N)"), ("rms_tau", "rms torque (N m)"),
    ("max_abs_tau", "peak torque (N m)"), ("W_norm_final", "final norm W"),
    ("V_norm_final", "final norm V"),
]


def plant_parameters(ssd_path, variant, settings):
    """The plant's :class:`PlantParameters` as the SSP and ``settings`` give them."""
    from plant_models.parameters import ParameterError
    from plant_models.plant import PlantParameters
    from ssp.ssd import open_system
    with open_system(ssd_path, variant) as ssd:
        values = [(var, p.value) for comp, var, p in ssd.parameter_values() if comp == "plant"]
        n = sum(1 for c in ssd.system.connections
                if c.endElement == "plant" and c.endConnector.startswith("tau["))
    values += [(k.split(".", 1)[1], v) for k, v in settings.items() if k.startswith("plant.")]
    P = PlantParameters(n)
    for name, value in values:
        try:
            P.set(name, value)
        except ParameterError:
            pass
    return P


def _exact_model_settings(ssd_path, variant, settings):
    """``ctrl.X`` = the plant's value for every arm parameter the plant is given."""
    from ssp.ssd import open_system
    with open_system(ssd_path, variant) as ssd:
        bound = ssd.parameter_values()
    out = {}
    for comp, var, p in bound:
        if comp == "plant" and var.split("[")[0] in ARM_NAMES:
            out[f"ctrl.{var}"] = p.value
    for k, v in settings.items():
        comp, _, var = k.partition(".")
        if comp == "plant" and var.split("[")[0] in ARM_NAMES:
            out[f"ctrl.{var}"] = v
    return out



def _run_case(args):
    """One case, streamed (:func:`cosim.system.stream_system`): its figures on the fly
    (:class:`~experiments.summary.OnlineSummary`, the bits of :func:`~experiments.summary.summary` of the
    whole table) and its rows for the plots thinned, so that a case's memory does not grow
    with ``stop``; the run returns to Python every few thousand steps, so a signal stops it
    within milliseconds. Returns the rows' names and data, the run's meta data with its
    ``figures``."""
    from experiments.runs import stream_system

    from .summary import OnlineSummary
    from .thinned import PLOT_ROWS, ThinnedRows

    path, variant, settings, stop, step = args
    figures, rows = OnlineSummary(), ThinnedRows(PLOT_ROWS, every_column=True)
    meta, _ = stream_system(path, variant, settings, step=step, stop=stop, sinks=[figures, rows])
    res = rows.results()
    return res.names, res.data, dict(meta, figures=figures.figures())


def compare(path, variant=None, settings=None, stop=None, step=None, workers=3, progress=False):
    """Run the three cases; returns ``{case: Results}`` (``progress``: :class:`~experiments.progress.Tracker`)."""
    settings = dict(settings or {})
    jobs = {}
    for key, (_, extra) in CASES.items():
        s = {**settings, **extra}
        if key == "computed_torque":
            s = {**_exact_model_settings(path, variant, settings), **s}
        jobs[key] = (str(path), variant, s, stop, step)
    out = {}
    from concurrent.futures import as_completed

    from .parallel import interrupted, process_pool, stop_pool
    from .progress import Tracker
    pool = process_pool(min(workers, len(jobs)))
    try:
        with Tracker(len(jobs), "compare", enabled=progress) as tracker:
            futures = {pool.submit(_run_case, a): k for k, a in jobs.items()}
            tracker.start(", ".join(CASES[k][0] for k in jobs))
            for f in as_completed(futures):
                names, data, meta = f.result()
                out[futures[f]] = Results(names, data, meta)
                tracker.advance(CASES[futures[f]][0])
    except BaseException as exc:
        stop_pool(pool)
        if interrupted(exc):          # Ctrl-C, SIGTERM: the cases finished, in the table's order
            exc.compare_runs = {k: out[k] for k in jobs if k in out}
        raise
    pool.shutdown()
    return {k: out[k] for k in jobs}


def table(runs: dict) -> dict:
    """``{case: figures}`` over the last half of the run (those computed as it ran, where
    its rows are thinned)."""
    return {k: r.meta["figures"] if "figures" in r.meta else summary(r) for k, r in runs.items()}


def write_tables(figs: dict, out: Path, meta: dict) -> None:
    (out / "compare.json").write_text(json.dumps({"scenario": meta, "cases": figs}, indent=2))
    with open(out / "compare.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["case"] + [k for k, _ in COLUMNS])
        for case, f in figs.items():
            w.writerow([case] + [repr(f[k]) for k, _ in COLUMNS])


def format_table(figs: dict) -> str:
    """The table as Markdown."""
    head = "| case | " + " | ".join(label for _, label in COLUMNS) + " |"
    rule = "|---|" + "---|" * len(COLUMNS)
    rows = [f"| {CASES[c][0]} | " + " | ".join(f"{f[k]:.4g}" for k, _ in COLUMNS) + " |"
            for c, f in figs.items()]
    return "\n".join([head, rule] + rows)


#: two figures within this ratio of each other are "about the same" in the report
SAME = 1.2


def findings(figs: dict) -> list[str]:
    """The report's sentences about its figures, each chosen by the figures themselves:
    a comparison is stated as what the numbers show (down, up or about the same), and
    the explanation of the equal force errors only where they are equal."""
    nn, off, ct = figs["nn"], figs["learning_off"], figs["computed_torque"]
    out = []
    a, b = nn["max_abs_e"], off["max_abs_e"]
    if b > SAME * a:
        out.append(f"Learning brings the peak tracking error down by a factor of {b / a:.3g} against the "
                   f"same controller with learning off ({a:.3g} against {b:.3g} rad).")
    elif a > SAME * b:
        out.append(f"Learning raises the peak tracking error by a factor of {a / b:.3g} against the same "
                   f"controller with learning off ({a:.3g} against {b:.3g} rad).")
    else:
        out.append(f"Learning leaves the peak tracking error about the same as with learning off "
                   f"({a:.3g} against {b:.3g} rad).")
    c = ct["max_abs_e"]
    relation = ("below" if c * SAME < a else "above" if c > SAME * a else "about at")
    out.append(f"Computed torque with the exact model reaches {c:.3g} rad, {relation} the NN's.")
    fa, fb, fc = nn["rms_lambda_err"], off["rms_lambda_err"], ct["rms_lambda_err"]
    if max(fa, fb) <= SAME * min(fa, fb):
        out.append(f"The force error is about the same with and without learning ({fa:.3g} N against "
                   f"{fb:.3g} N): the weights are tuned by L r alone, so the network's output stays in "
                   "the range of L and never cancels the normal part of f, which only force feedback "
                   "acts on, as (I + K_f)^-1.")
    else:
        out.append(f"The force error differs with learning: {fa:.3g} N against {fb:.3g} N with learning "
                   f"off ({'lower' if fa < fb else 'higher'} by a factor of {max(fa, fb) / min(fa, fb):.3g}).")
    if fc * SAME < min(fa, fb):
        out.append(f"Computed torque cancels all of f and leaves {fc:.3g} N.")
    else:
        out.append(f"Computed torque leaves a force error of {fc:.3g} N.")
    return out


def write_report(figs: dict, images: dict, out: Path, meta: dict) -> Path:
    """``report.md``: the table, :func:`findings`, the plots, and the exact command."""
    lines = [
        f"# NN hybrid force/position control: {meta['title']}",
        "",
        f"{meta['description']}. Co-simulated with the project's master at h = {meta['step']:g} s "
        f"for {meta['stop']:g} s; figures over the last half of the run "
        f"({meta['stop'] / 2:g}–{meta['stop']:g} s). Made by `{meta['command']}`.",
        "",
        format_table(figs),
        "",
    ]
    for sentence in findings(figs):
        lines += [sentence, ""]
    for key, title in (("tracking", "Tracking error"), ("force", "Contact force"),
                       ("torque", "Joint torques"), ("weights", "Weight norms"),
                       ("path", "The arm on its surface")):
        if key in images:
            lines += [f"## {title}", "", f"![{title}]({images[key].name})", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
