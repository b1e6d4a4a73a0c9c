"""The whole ``nnhfc`` command line (``interface.md``, "Command line").

Every command exits 0 on success and non-zero with a one-line reason
(``nnhfc: error: ...``) on bad input or a failed run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import signal
import sys
import time
from pathlib import Path

__all__ = ["main"]

COMMANDS = {
    "build": "build both FMUs and the SSP into DIR (default dist/)",
    "run": "co-simulate an SSP with the project's fmpy master and print the summary figures",
    "reference": "the monolithic high-accuracy reference of the same system (scipy)",
    "sweep": "communication-step sweep: errors against the reference, order, stability limit",
    "compare": "NN against learning-off and against computed torque with the exact model",
    "study": "robustness study: Monte Carlo and grids over parameters x steps, local or on Dask, resumable",
}

NOT_BUILT = set()


class CommandError(Exception):
    """A failure to report as one line and a non-zero exit."""


def _add_set(p):
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="COMP.NAME=VALUE",
                   help="override a parameter, e.g. ctrl.Kf=10 or plant.sensor_tau=0 (repeatable)")


def _add_system(p):
    p.add_argument("ssp", nargs="?", default=DEFAULT_SSP, metavar="SSP",
                   help="SSP file, SSP:Variant or SSD (default: %(default)s)")
    p.add_argument("--variant", help="root-level .ssd of the SSP, e.g. IdealSensing")
    p.add_argument("--allow-external-sources", action="store_true",
                   help="let components and parameter bindings name files outside the SSP "
                        "(SSP 1.0 resolves them inside it; refused by default)")


def _check_positive(args, *names):
    """A one-line error for ``--name`` values that are given but not > 0."""
    for name in names:
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise CommandError(f"--{name.replace('_', '-')} {v!r}: must be > 0")


def warn_no_effect(sc, settings) -> list[str]:
    """Print (to stderr) and return a warning for each ``--set`` that changes nothing under
    the scenario's other values: ``plant.k_env`` while ``plant.contact`` is rigid, a wall
    coordinate on a circle, a tuning gain in computed-torque mode."""
    out = []
    for key in settings:
        comp, _, var = key.partition(".")
        params = {"plant": sc.plant, "ctrl": sc.ctrl}.get(comp)
        why = params.no_effect(var) if params is not None else None
        if why:
            out.append(f"nnhfc: warning: {why}")
            print(out[-1], file=sys.stderr)
    return out


def _warn_no_effect_in_system(args, settings):
    """:func:`warn_no_effect` for an SSP variant (its bindings, then ``settings``); a system
    that is not the project's controller and plant is not checked."""
    if not settings:
        return
    from experiments.sweep import scenario_from_system
    try:
        sc, _ = scenario_from_system(args.ssp, args.variant, settings)
    except Exception:  # noqa: BLE001 - the run itself reports a system it cannot use
        return
    warn_no_effect(sc, settings)


def _check_writable(args, *names):
    """A one-line error, before any work, for ``--name`` files that cannot be written: a
    missing or read-only folder, a folder given as the file, or a file (or device) that
    refuses a write (``/dev/full``: an empty write is tried, which changes nothing)."""
    for name in names:
        v = getattr(args, name)
        if v:
            check_output(f"--{name.replace('_', '-')}", v)


def check_output(option, path):
    """Raise :class:`CommandError` naming ``option path`` if ``path`` cannot be written,
    before anything is (an existing file is not truncated)."""
    p = Path(path)
    folder = p.parent
    if p.is_dir():
        raise CommandError(f"{option} {path}: is a folder, not a file")
    if not folder.is_dir():
        raise CommandError(f"{option} {path}: no folder {str(folder)!r}")
    if p.exists():
        try:
            fd = os.open(p, os.O_WRONLY | os.O_APPEND | os.O_NONBLOCK)
            try:
                os.write(fd, b"")
            finally:
                os.close(fd)
        except OSError as exc:
            raise CommandError(f"{option} {path}: cannot write ({exc.strerror})") from None
    elif not os.access(folder, os.W_OK):
        raise CommandError(f"{option} {path}: folder {str(folder)!r} is not writable")


def write_whole(option, path, text):
    """Write ``text`` to ``path`` whole or not at all: a regular file through a temporary
    one renamed over it, a device or pipe in one write; a failure is one line naming it."""
    p = Path(path)
    tmp = None
    try:
        if p.exists() and not p.is_file():
            fd = os.open(p, os.O_WRONLY | os.O_NONBLOCK)
            try:
                os.write(fd, text.encode())
            finally:
                os.close(fd)
        else:
            tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
            tmp.write_text(text)
            os.replace(tmp, p)
            tmp = None
    except OSError as exc:
        raise CommandError(f"{option} {path}: cannot write ({exc.strerror or exc})") from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def check_folder(option, path) -> Path:
    """``path`` as an output folder: refused in one line if it is a file or could not be
    made (its nearest existing parent is not a writable folder). Nothing is made here: the
    command makes it once its input is good."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CommandError(f"{option} {path}: is a file, not a folder")
    parent = p
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise CommandError(f"{option} {path}: cannot make it in {str(parent)!r} (not a writable folder)")
    return p


#: the system the commands open when none is given, as ``nnhfc build`` writes it
DEFAULT_SSP = "dist/HybridForceControl.ssp"


def check_system(path):
    """The default system missing (``nnhfc build`` not run yet) is one line that says so."""
    name = str(path).split(".ssp:", 1)[0] + (".ssp" if ".ssp:" in str(path) else "")
    if name == DEFAULT_SSP and not Path(name).exists():
        raise CommandError(f"{name}: no such file: run `nnhfc build` first (it writes dist/)")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="nnhfc",
        description="NN hybrid force/position control of a constrained arm: FMUs, SSP, co-simulation.")
    parser.add_argument("--version", action="version", version=f"nnhfc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def helptext(name):
        return COMMANDS[name] + (" (not built yet)" if name in NOT_BUILT else "")

    p = sub.add_parser("build", help=helptext("build"))
    p.add_argument("--out", metavar="DIR", help="where to write (default: dist, with --fmi 3 dist/fmi3)")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs and the SSP (default: %(default)s)")
    p.add_argument("--scalars", action="store_true",
                   help="with --fmi 3: every element a scalar variable of its FMI 2.0 name (q[1]), "
                        "no arrays, for importers without FMI 3.0 arrays such as OMSimulator 3.0 "
                        "(default folder dist/fmi3-scalars)")
    p.add_argument("--joints", type=int, default=2, metavar="N",
                   help="joints of the arm of the top-level FMUs, at least 2 (default: %(default)s); "
                        "the SSP holds the two- and three-joint FMUs whatever N")

    p = sub.add_parser("run", help=helptext("run"),
                       description="Co-simulate an SSP (or one of its variants, X.ssp:Variant, or an .ssd) "
                                   "with the project's fmpy master; write results and print the figures.")
    _add_system(p)
    p.add_argument("--step", type=float, help="communication step in s (default: the system's)")
    p.add_argument("--stop", type=float, help="stop time in s (default: DefaultExperiment)")
    _add_set(p)
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="gauss-seidel: each FMU steps with the inputs its predecessors just computed; "
                        "jacobi: every FMU with the inputs of the step before (default: %(default)s)")
    p.add_argument("--loops", choices=("solve", "delay"), default="solve",
                   help="solve algebraic loops by Newton (default) or break them by a one-step delay")
    p.add_argument("--extrapolation", choices=("zoh", "linear"), default="zoh",
                   help="inputs over a step: held at their last value (zoh) or extrapolated from "
                        "the last two (linear) (default: %(default)s)")
    p.add_argument("--tol", type=float, default=1e-10,
                   help="Newton tolerance for loops (default: %(default)g)")
    p.add_argument("--out", default="run.csv", metavar="FILE",
                   help="results CSV, written as the run goes (default: %(default)s)")
    p.add_argument("--output-interval", type=float, metavar="H",
                   help="write a row every H s, a whole number of steps (default: every step; "
                        "the figures are of every step either way)")
    p.add_argument("--json", metavar="FILE", help="also write the summary figures as JSON")
    p.add_argument("--plot", metavar="FILE.png",
                   help="also draw the run's tracking error, contact force and weight norms in one PNG")
    p.add_argument("--quiet", action="store_true", help="no progress lines")

    p = sub.add_parser("reference", help=helptext("reference"),
                       description="Integrate plant, controller and weights as one ODE "
                                   "(scipy, rtol 1e-9; the tau<->lambda loop solved exactly).")
    p.add_argument("--scenario", default="default",
                   help="default, three_link_wall or two_link_circle (default: %(default)s)")
    _add_set(p)
    p.add_argument("--stop", type=float, help="stop time in s (default 20)")
    p.add_argument("--output-interval", type=float, default=1e-3, metavar="H",
                   help="sampling interval of the results in s (default: %(default)s)")
    p.add_argument("--rtol", type=float, default=1e-9,
                   help="relative tolerance of the integrator (default: %(default)g)")
    p.add_argument("--method", default="auto",
                   help="scipy solve_ivp method; auto: LSODA in rigid contact, DOP853 compliant")
    p.add_argument("--out", default="reference.csv", metavar="FILE",
                   help="results CSV (default: %(default)s)")
    p.add_argument("--json", metavar="FILE", help="also write the summary figures as JSON")

    p = sub.add_parser("sweep", help=helptext("sweep"),
                       description="Co-simulate at every step, compare with the monolithic reference, "
                                   "estimate the order, find and predict the stability limit.")
    _add_system(p)
    p.add_argument("--steps", nargs="+", type=float, metavar="H",
                   help="communication steps in s (default: 1e-4 2e-4 5e-4 1e-3 2e-3 5e-3 1e-2)")
    _add_set(p)
    p.add_argument("--stop", type=float, help="stop time of the error runs (default: the system's)")
    p.add_argument("--stability-stop", type=float, default=5.0,
                   help="length of each bisection run (default: %(default)s s)")
    p.add_argument("--no-bisect", action="store_true", help="skip the observed stability limit")
    p.add_argument("--map-kf", nargs="+", type=float, metavar="KF", help="stability map over ctrl.Kf")
    p.add_argument("--map-ke", nargs="+", type=float, metavar="KE", help="stability map over plant.k_env")
    p.add_argument("--loops", choices=("solve", "delay"), default="solve",
                   help="solve algebraic loops by Newton or break them by a one-step delay "
                        "(default: %(default)s)")
    p.add_argument("--history-step", type=float, default=1e-3,
                   help="step of the time-history plot in s (default: %(default)g)")
    p.add_argument("--workers", type=int, help="parallel processes (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="run the runs on a dask.distributed scheduler at ADDRESS (the SSP travels with the tasks)")
    p.add_argument("--out", default="sweep", metavar="DIR",
                   help="results folder: sweep.json, sweep.csv, plots (default: %(default)s)")

    p = sub.add_parser("compare", help=helptext("compare"),
                       description="Co-simulate the NN controller, learning off and computed torque "
                                   "with the exact model; print the table, write JSON, CSV, plots and report.md.")
    _add_system(p)
    _add_set(p)
    p.add_argument("--stop", type=float, help="stop time in s (default: the system's)")
    p.add_argument("--step", type=float, help="communication step in s (default: the system's)")
    p.add_argument("--out", default="compare", metavar="DIR",
                   help="results folder: compare.json, compare.csv, plots, report.md (default: %(default)s)")
    p = sub.add_parser("study", help=helptext("study"),
                       description="Run every parameter set of a study spec (TOML) at every step; "
                                   "write runs.csv as runs finish, then summary.json, report.md and plots.")
    p.add_argument("spec", metavar="SPEC.toml", help="the study (see examples/study.toml)")
    p.add_argument("--system", metavar="SSP", help="the SSP (X.ssp:Variant) instead of the spec's")
    p.add_argument("--out", default="study", metavar="DIR", help="results folder (default: %(default)s)")
    p.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="run on the dask.distributed scheduler at ADDRESS (tcp://host:port); the SSP "
                        "travels once per worker")
    p.add_argument("--resume", action="store_true", help="finish the study in DIR: run only what is missing")
    p.add_argument("--quiet", action="store_true", help="no progress")
    # "--step -1e-3" is a value, not an option: argparse before 3.13 reads only "-1", "-.5" as
    # negative numbers, and refused the rest with "expected one argument" instead of the check's line
    for parser_ in [parser, *sub.choices.values()]:
        parser_._negative_number_matcher = re.compile(r"^-\.?\d")
    return parser


def cmd_build(args) -> int:
    from .build import build_all
    from .native import NativeBuildError

    if args.joints < 2:
        raise CommandError(f"--joints {args.joints}: the arm needs at least 2 joints")
    from experiments.progress import Tracker

    from .build import build_parts
    if args.scalars and args.fmi != 3:
        raise CommandError("--scalars: only with --fmi 3 (the FMI 2.0 FMUs are all scalars)")
    out = args.out or ("dist/fmi3-scalars" if args.scalars else "dist/fmi3" if args.fmi == 3 else "dist")
    check_folder("--out", out)
    try:
        Path(out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CommandError(f"--out {out}: cannot make the folder ({exc.strerror})") from None
    t0 = time.perf_counter()
    try:
        with Tracker(build_parts(args.joints, args.fmi, not args.scalars),
                     "build" + (" (FMI 3.0)" if args.fmi == 3 else "")) as tracker:
            built = build_all(out, args.joints, tracker=tracker, fmi=args.fmi, arrays=not args.scalars)
    except NativeBuildError as exc:
        raise CommandError(f"{exc}") from None
    from .build import SCENARIO_OF_JOINTS
    from .native_fmu import platforms
    from .toolchains import HOW
    have, lack = platforms()
    if lack:
        print(f"native binaries for {', '.join(have)}; left out {', '.join(lack)}: no C toolchain for them ({HOW})")
    else:
        print(f"native binaries for {', '.join(have)}")
    for path in built:
        note = ""
        if path.name.endswith("System.fmu") and args.joints != 2:
            note = " (two joints, whatever --joints: fmpy's container of the default SSP's FMUs)"
        print(f"wrote {path}{note}")
    from .build import compile_master_libraries, link_reference_library
    library, why = link_reference_library()
    print(f"the reference's kernels: {library}" if library else
          f"the reference's kernels: none ({why}); nnhfc reference compiles them with numba")
    from ssp.package import SSP_NAME

    from .build import warm_system
    ssp = Path(out) / SSP_NAME
    warmed = warm_system(ssp) if ssp.is_file() else None
    if warmed:
        print(f"{ssp}: its {warmed[0]} variants and {warmed[1]} FMUs extracted and read into the user's "
              "cache (nnhfc run reads them there)")
    folder, why = compile_master_libraries()
    print(f"the master's C step loop and CSV formatter: in {folder}" if folder else
          f"the master's C step loop and CSV formatter: none ({why}); nnhfc run does their work in Python")
    scenario = SCENARIO_OF_JOINTS.get(args.joints)
    print(f"start values: the {scenario} scenario's" if scenario else
          f"start values: the parameters' defaults (no scenario has {args.joints} joints: set the "
          "arm, the surface and q1_start before initializing)")
    print(f"built in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_run(args) -> int:
    from cosim.master import MasterError
    from cosim.results import format_summary
    from experiments.runs import stream_system
    from experiments.summary import OnlineSummary
    from plant_models.parameters import parse_settings

    _check_positive(args, "step", "stop", "output_interval")
    check_system(args.ssp)
    _check_writable(args, "out", "json", "plot")
    if args.plot and not args.plot.lower().endswith(".png"):
        raise CommandError(f"--plot {args.plot}: must name a .png file")
    settings = parse_settings(args.settings)
    _warn_no_effect_in_system(args, settings)
    figures = OnlineSummary()
    writer = _IntervalWriter(args.out, args.output_interval)
    sinks = [writer, figures]
    if args.plot:
        from experiments.thinned import ThinnedRows
        sinks.append(ThinnedRows())        # a few thousand rows of the columns drawn, whatever --stop
    t0 = time.perf_counter()
    try:
        meta, master = stream_system(args.ssp, args.variant, settings, args.step, args.stop,
                                     sinks=sinks, progress=not args.quiet, background=True,
                                     algorithm=args.algorithm, loops=args.loops,
                                     extrapolation=args.extrapolation, tol=args.tol)
    except (KeyboardInterrupt, Terminated) as exc:
        writer.close()
        if not writer.rows:                # before the first row: main's line (extraction removed)
            raise
        figs = figures.figures()
        if figs:
            print(format_summary(figs))
        kind, code = ("terminated", 143) if isinstance(exc, Terminated) else ("interrupted", 130)
        print(f"nnhfc: {kind}: {args.out} has its {writer.rows} rows to t = {figures.t_last:g} s"
              + (f"; the figures above are of t = {figs['t_from']:g} .. {figs['t_to']:g} s" if figs else ""),
              file=sys.stderr)
        return code
    except MasterError as exc:
        writer.close()
        raise CommandError(f"{exc}" + (f" ({args.out} has the {writer.rows} rows before it)"
                                       if writer.rows else "")) from None
    finally:
        writer.close()
    wall = time.perf_counter() - t0
    figs = figures.figures()
    figs.update({"wall_time_s": wall, "real_time_factor": (master.stop - master.t0) / wall,
                 "steps": master.n_steps})
    loops = meta["algebraic_loops"]
    print(f"run: system {meta['system']}, h = {master.h:g} s, T = {master.stop:g} s, "
          f"{master.algorithm}, loops: {', '.join(f'[{x}]' for x in loops) or 'none'}"
          + (f" ({args.loops}, {meta['newton_iterations']} Newton iterations)" if loops else "")
          + f", steps in {meta['stepping']}")
    print(format_summary(figs))
    print(f"wrote {args.out}" + (f" (a row every {args.output_interval:g} s)" if args.output_interval else ""))
    if args.json:
        write_whole("--json", args.json, json.dumps(figs, indent=2))
    if args.plot:
        _run_plot(args.plot, sinks[-1], meta, master)
    return 0


def _run_plot(path, rows, meta, master):
    """``nnhfc run --plot``: :func:`experiments.plots.run_plot` of the rows ``rows`` kept (a
    :class:`experiments.thinned.ThinnedRows`); a system without the controller's ``e`` or the
    plant's ``lambda_true[1]`` and weight norms is one line."""
    res = rows.results()
    missing = [n for n in ("lambda_true[1]", "W_norm", "V_norm") if n not in res]
    if not res.family("e").shape[1] or missing:
        raise CommandError(f"--plot {path}: the system {meta['system']} has no "
                           f"{', '.join((['e[1]'] if not res.family('e').shape[1] else []) + missing)} "
                           "to draw")
    from experiments.plots import run_plot
    try:
        run_plot(res, path, f"{meta['system']}: h = {master.h * 1e3:g} ms, T = {master.stop:g} s"
                 + (f" (every {rows.stride} steps drawn)" if rows.stride > 1 else ""))
    except OSError as exc:
        raise CommandError(f"--plot {path}: cannot write ({exc.strerror or exc})") from None
    print(f"wrote {path}")


class _IntervalWriter:
    """``nnhfc run``'s CSV (:class:`cosim.results.CsvWriter`) with ``--output-interval``
    made a whole number of steps once the step is known (at the first row)."""

    def __init__(self, path, interval):
        from cosim.results import CsvWriter

        self.interval = interval
        self.csv = CsvWriter(path, label=f"--out {path}")

    @property
    def rows(self):
        return self.csv.rows

    def begin(self, names, master):
        if self.interval is not None:
            every = round(self.interval / master.h)
            if every < 1 or abs(every * master.h - self.interval) > 1e-9 * self.interval:
                raise CommandError(f"--output-interval {self.interval:g}: must be a whole number of "
                                   f"steps h = {master.h:g} s")
            self.csv.every = every
        self.csv.begin(names, master)

    def write(self, rows, first):
        self.csv.write(rows, first)

    def close(self):
        self.csv.close()


def cmd_compare(args) -> int:
    from experiments.compare import CASES, compare, format_table, plant_parameters, table, write_report, write_tables
    from experiments.plots import comparison_plots
    from experiments.scenarios import parse_settings
    from experiments.sweep import check_settings
    from ssp.ssd import open_system

    _check_positive(args, "step", "stop")
    check_system(args.ssp)
    out = check_folder("--out", args.out)
    settings = parse_settings(args.settings)
    with open_system(args.ssp, args.variant) as ssd:      # fails early, with the reason
        system_name, description = ssd.system.name, _describe(ssd)
    check_settings(args.ssp, args.variant, settings)      # before any progress line
    _warn_no_effect_in_system(args, settings)
    t0 = time.perf_counter()

    def meta_of(runs):
        first = next(iter(runs.values()))
        title = system_name + (f" ({', '.join(f'{k}={v}' for k, v in settings.items())})" if settings else "")
        return {"title": title, "description": description, "stop": float(first.time[-1]),
                "step": float(first.time[1] - first.time[0]), "command": args.command_line,
                "system": system_name, "settings": settings}

    try:
        runs = compare(args.ssp, args.variant, settings, args.stop, args.step, progress=True)
    except (KeyboardInterrupt, Terminated) as exc:
        done = getattr(exc, "compare_runs", {})
        if done:                          # the table's rows of the cases finished
            out.mkdir(parents=True, exist_ok=True)
            write_tables(table(done), out, meta_of(done))
        return _stopped(exc, f"{len(done)} of {len(CASES)} cases done, "
                                 + (f"kept in {out / 'compare.csv'} ({', '.join(done)})" if done
                                    else "nothing written"))
    out.mkdir(parents=True, exist_ok=True)                # once there is something to write
    figs = table(runs)
    meta = meta_of(runs)
    labels = {k: v[0] for k, v in CASES.items()}
    write_tables(figs, out, meta)                         # first: what an interrupt keeps
    try:
        images = comparison_plots(runs, labels, out, meta["title"],
                                  plant_parameters(args.ssp, args.variant, settings))
        report = write_report(figs, images, out, meta)
    except (KeyboardInterrupt, Terminated) as exc:
        return _stopped(exc, f"{len(runs)} of {len(CASES)} cases done, kept in {out / 'compare.csv'} "
                             "(plots and report.md not written)")
    print(format_table(figs))
    print(f"wrote {out / 'compare.json'}, {out / 'compare.csv'}, {len(images)} plots and {report} "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0


def _describe(ssd):
    import re
    text = ssd.file.read_text()
    m = re.search(r'<ssd:System name="[^"]*" description="([^"]*)"', text)
    return m.group(1) if m else ssd.system.name


def cmd_sweep(args) -> int:
    import csv

    from cosim.results import Results
    from experiments.parallel import process_pool, stop_pool
    from experiments.plots import history_plot, sweep_plots
    from experiments.scenarios import parse_settings
    from experiments.sweep import DEFAULT_STEPS, check_settings, history_run, stability_map, sweep

    _check_positive(args, "stop", "stability_stop", "history_step", "workers")
    check_system(args.ssp)
    out = check_folder("--out", args.out)
    settings = parse_settings(args.settings)
    steps = args.steps or list(DEFAULT_STEPS)
    for h in steps:
        if not h > 0:
            raise CommandError(f"--steps {h!r}: every step must be > 0")
    check_settings(args.ssp, args.variant, settings)
    _warn_no_effect_in_system(args, settings)
    t0 = time.perf_counter()
    opts = {"loops": args.loops}
    result = None
    try:
        result = sweep(args.ssp, args.variant, settings, steps, args.stop, args.workers,
                       args.stability_stop, not args.no_bisect, dask=args.dask, **opts)
        out.mkdir(parents=True, exist_ok=True)                # once the sweep's input was good
        result.pop("_runs")
        maps = []
        for name, values in (("ctrl.Kf", args.map_kf), ("plant.k_env", args.map_ke)):
            if values:
                maps.append(stability_map(args.ssp, args.variant, settings, name, values, max(steps),
                                          args.stability_stop, args.workers, **opts))
        result["maps"] = maps
        images = sweep_plots(result, out, maps)
        pool = process_pool(1)
        try:
            names, data, meta = pool.submit(history_run, args.ssp, args.variant, settings,
                                            args.history_step, args.stop, opts).result()
        except BaseException:
            stop_pool(pool)
            raise
        pool.shutdown()
    except (KeyboardInterrupt, Terminated) as exc:
        rows = result["steps"] if result is not None else getattr(exc, "sweep_rows", [])
        if rows:                          # the table's rows of the steps run so far
            out.mkdir(parents=True, exist_ok=True)
            _write_sweep_csv(out / "sweep.csv", rows)
        blank = rows and all("max_err_q1" not in r for r in rows if not r["diverged"])
        return _stopped(exc, f"{len(rows)} of {len(steps)} steps run, "
                                 + (f"kept in {out / 'sweep.csv'}" if rows else "nothing written")
                                 + (" (no errors: the reference had not finished)" if blank else ""))
    stride = meta.get("stride", 1)
    images["history"] = history_plot(Results(names, data, meta), out / "time_history.png",
                                     f"{result['system']} at h = {args.history_step * 1e3:g} ms"
                                     + (f" (every {stride} steps drawn)" if stride > 1 else ""))
    (out / "sweep.json").write_text(json.dumps(result, indent=2, default=float))
    _write_sweep_csv(out / "sweep.csv", result["steps"])
    for m in maps:
        with open(out / f"stability_map_{m['parameter'].replace('.', '_')}.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([m["parameter"], "observed_stable_s", "observed_unstable_s", "predicted_s"])
            for r in m["rows"]:
                w.writerow([r["value"], r["observed_stable"], r["observed_unstable"], r["predicted"]])
    print(f"sweep: system {result['system']}, T = {result['stop']:g} s, errors on a {result['compare_every']:g} s grid")
    print(f"{'h (ms)':>8} {'max|q1-ref| rad':>15} {'order':>6} {'richardson':>11} {'max|dlam| N':>12}  status")
    for r in result["steps"]:
        if r["diverged"]:
            print(f"{r['h'] * 1e3:8.3g} {'':>15} {'':>6} {'':>11} {'':>12}  diverged: {r['message'][:60]}")
        else:
            o = r.get("order_q1")
            rich = r.get("richardson_err_q1")
            print(f"{r['h'] * 1e3:8.3g} {r['max_err_q1']:15.4g} {'' if o is None else format(o, '6.3f'):>6} "
                  f"{'' if rich is None else format(rich, '11.4g'):>11} {r['max_err_lambda']:12.4g}  ok")
    lim = result.get("observed_limit")
    pred = result["predicted_limit"]
    if lim:
        print(f"largest stable step: observed between {lim['stable'] * 1e3:.4g} and "
              f"{lim['unstable'] * 1e3:.4g} ms; predicted {pred * 1e3:.4g} ms")
    else:
        print(f"predicted stability limit {pred * 1e3:.4g} ms")
    for m in maps:
        for r in m["rows"]:
            print(f"  {m['parameter']} = {r['value']:g}: stable up to {r['observed_stable'] * 1e3:.4g} ms "
                  f"(observed), {r['predicted'] * 1e3:.4g} ms (predicted)")
    print(f"wrote {out / 'sweep.json'}, {out / 'sweep.csv'} and {len(images)} plots in "
          f"{time.perf_counter() - t0:.1f} s")      # the whole command: maps and history included
    return 0


#: the sweep's table, sweep.csv
SWEEP_COLUMNS = ["h", "diverged", "max_err_q1", "rms_err_q1", "max_err_lambda", "rms_err_lambda",
                 "order_q1", "order_lambda", "richardson_err_q1", "wall_s"]


def _write_sweep_csv(path, rows):
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(SWEEP_COLUMNS)
        for r in rows:
            w.writerow([r.get(k, "") for k in SWEEP_COLUMNS])


def _stopped(exc, what) -> int:
    """A command stopped by Ctrl-C (exit 130) or SIGTERM (143) after keeping what was done:
    one line that says which, and ``what``."""
    kind, code = ("terminated", 143) if isinstance(exc, Terminated) else ("interrupted", 130)
    print(f"nnhfc: {kind}: {what}", file=sys.stderr)
    return code


def cmd_study(args) -> int:
    from experiments.study import check_study, run_study
    from experiments.study_spec import StudyInterrupted, load_spec

    _check_positive(args, "workers")
    spec = load_spec(args.spec, args.system)
    out = check_folder("--out", args.out)
    system_name = check_study(spec)            # every refusal before the plan is printed
    n = spec.n_runs()
    print(f"study: {spec.system_arg()}, {spec.n_sets()} parameter sets x {len(spec.steps)} steps = "
          f"{n} runs of {spec.stop:g} s" + (f", on dask {args.dask}" if args.dask else ""), flush=True)
    terminated = []

    def stop(signum, frame):               # SIGTERM stops a study as Ctrl-C does: resumable
        from cosim.interrupts import deliver
        terminated.append(signum)
        deliver(KeyboardInterrupt())       # once the row being written is written

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        s = run_study(spec, out, args.workers, args.dask, args.resume, not args.quiet,
                      command=args.command_line, system_name=system_name)
    except StudyInterrupted as exc:
        resume = shlex.join(["nnhfc", "study", args.spec, "--out", args.out, "--resume"]
                            + (["--system", args.system] if args.system else [])
                            + (["--dask", args.dask] if args.dask else []))
        kind = "terminated" if terminated else "interrupted"
        print(f"nnhfc: {kind}: {exc.done} of {exc.total} runs done, kept in {exc.out}; "
              f"resume with: {resume}", file=sys.stderr)
        return 143 if terminated else 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(f"{'h (ms)':>8} {'runs':>6} {'ok':>6} {'unstable':>9} {'failed':>7} {'max|e| p50':>11} "
          f"{'p99':>10} {'rms dlam p50':>13} {'p99':>10}")
    for e in s["per_step"]:
        q = e["quantiles"]
        e_q, l_q = q.get("max_abs_e", {}), q.get("rms_lambda_err", {})
        c = e["counts"]
        print(f"{e['h'] * 1e3:8g} {e['runs']:6d} {c['ok']:6d} {c['unstable']:9d} {c['failed']:7d} "
              f"{e_q.get('p50', float('nan')):11.4g} {e_q.get('p99', float('nan')):10.4g} "
              f"{l_q.get('p50', float('nan')):13.4g} {l_q.get('p99', float('nan')):10.4g}")
    ex = s.get("execution", {})
    if ex.get("runs_per_s"):
        print(f"{ex['runs_this_session']} runs in {ex['wall_s']:.1f} s on {ex['ran_on']} "
              f"({ex['runs_per_s']:.3g} runs/s)")
    out = Path(args.out)
    print(f"wrote {out / 'runs.csv'}, {out / 'summary.json'}, {out / 'report.md'} and "
          f"{len(s['plots'])} plots")
    return 0


def _reference_on_the_library(args) -> bool:
    """Whether ``nnhfc reference`` runs on ``nnhfc build``'s kernel library alone
    (:mod:`experiments.native_reference`): then this process compiles nothing, so the core
    is imported with ``NNHFC_JIT=0`` (plain Python for the few scalar formulas of the
    start, no numba, no scipy: 1.3 s of imports and 0.4 s of loading numba's kernels
    saved). Only as a command of its own process (the environment stays set) that has not
    imported the core yet, for the compiled method, and where the user did not set
    ``NNHFC_JIT``."""
    if not (getattr(args, "own_process", False) and args.method in ("auto", "compiled")
            and "NNHFC_JIT" not in os.environ and "plant_models.accel" not in sys.modules):
        return False
    from experiments.native_reference import available
    if not available():
        return False
    os.environ["NNHFC_JIT"] = "0"
    return True


def cmd_reference(args) -> int:
    library = _reference_on_the_library(args)
    from cosim.results import format_summary
    from experiments.reference import MonolithicSystem, simulate_reference
    from experiments.scenarios import make_scenario, parse_settings
    from experiments.summary import summary

    settings = parse_settings(args.settings)
    sc = make_scenario(args.scenario, settings)
    _check_positive(args, "stop", "output_interval", "rtol")
    _check_writable(args, "out", "json")
    if library and MonolithicSystem(sc).kernel_args() is None:
        # three joints, a compliant surface, computed torque: scipy's integrators over numba's
        # kernels, which this process did not import; the same command where it can (which
        # says what this one would have: its warnings, its figures, its errors)
        import subprocess
        env = dict(os.environ, NNHFC_JIT="1")
        return subprocess.call([sys.executable, "-m", "nnhfc.cli", *args.argv], env=env)
    warn_no_effect(sc, settings)
    if args.stop is not None:
        sc.stop_time = args.stop
    t0 = time.perf_counter()
    res = simulate_reference(sc, output_interval=args.output_interval, rtol=args.rtol,
                             method=args.method)
    wall = time.perf_counter() - t0
    figs = summary(res)
    figs["wall_time_s"] = wall
    try:
        res.to_csv(args.out)
    except OSError as exc:
        raise CommandError(f"--out {args.out}: cannot write ({exc.strerror or exc})") from None
    print(f"reference: scenario {sc.name}, T = {sc.stop_time:g} s, {res.meta['solver']} "
          f"rtol {args.rtol:g}, {res.meta['nfev']} evaluations, {wall:.2f} s")
    print(format_summary(figs))
    print(f"wrote {args.out}")
    if args.json:
        write_whole("--json", args.json, json.dumps(figs, indent=2))
    return 0


def main(argv=None, own_process=None) -> int:
    """The command line: ``argv`` (default ``sys.argv[1:]``); ``own_process`` (default: no
    ``argv`` given) says the process runs this one command."""
    if own_process is None:
        own_process = argv is None
    # numpy's OpenBLAS on one thread unless the user says otherwise, set before numpy is
    # imported (and inherited by the sweep's and study's workers): every matrix here is far
    # below OpenBLAS's threading threshold, so no result changes, but its idle threads spun
    # on the second core and took 8.9 % of a run's samples (the whole command -8 %)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.command_line = "nnhfc " + shlex.join(argv)     # what reports print: the exact command
    args.argv = argv
    # the command has this process to itself (the console script, python -m nnhfc.cli): it
    # may set what holds for the whole process (nnhfc reference's NNHFC_JIT)
    args.own_process = own_process
    if args.command is None:
        parser.print_help()
        return 2
    if args.command in NOT_BUILT:
        print(f"nnhfc: error: '{args.command}' is not built yet", file=sys.stderr)
        return 2
    if getattr(args, "allow_external_sources", False):
        from ssp.ssd import ALLOW_EXTERNAL_ENV
        os.environ[ALLOW_EXTERNAL_ENV] = "1"           # the environment reaches the sweep's workers too
    previous = signal.signal(signal.SIGTERM, _terminated)
    # Ctrl-C as KeyboardInterrupt still, but not while a block of rows is being written
    # (cosim.interrupts); left alone where it is ignored (a background job) or taken over
    previous_int = signal.getsignal(signal.SIGINT)
    if previous_int is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupted)
    try:
        return {"reference": cmd_reference, "build": cmd_build, "run": cmd_run,
                "compare": cmd_compare, "sweep": cmd_sweep, "study": cmd_study}[args.command](args)
    # (ParameterError and ConstraintError are ValueErrors: importing them would import the core)
    except (CommandError, RuntimeError, OSError, ValueError) as exc:
        print(f"nnhfc: error: {one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("nnhfc: interrupted (what was extracted is removed)", file=sys.stderr)
        return 130
    except Terminated:
        print("nnhfc: terminated (what was extracted is removed)", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)
        if previous_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, previous_int)
        if own_process and args.command == "run":
            _exit_without_collecting()


def _exit_without_collecting():
    """Before the process of ``nnhfc run`` ends: every object it has is moved out of the
    cyclic garbage collector's reach (``gc.freeze``). The interpreter's shutdown collects
    all generations while it tears the modules down, and with numpy, fmpy and lxml loaded
    that took 24 ms of the command's 0.31 s (9 ms left with this). Nothing is skipped but
    those collections: the atexit handlers, the finalizers, the flush of stdout and stderr
    still run, and the run's files are closed before (its CSV writer in ``cmd_run``'s
    ``finally``, ``--json`` and ``--plot`` by the functions that write them)."""
    import gc
    gc.freeze()


def one_line(exc) -> str:
    """The reason of ``exc`` as one line: an operating-system error as ``PATH: reason``
    (not ``[Errno 2] ...``), any other on its first line."""
    if isinstance(exc, OSError) and exc.strerror and type(exc).__str__ is OSError.__str__:
        text = f"{exc.filename}: {exc.strerror}" if exc.filename is not None else exc.strerror
    else:
        text = str(exc)
    return " ".join(text.split("\n")[0].split()) if "\n" in text else text


class Terminated(BaseException):
    """SIGTERM, raised where the program is so that every ``with`` and ``finally`` runs:
    extracted archives and FMUs are removed as on a normal exit."""


def _terminated(signum, frame):
    from cosim.interrupts import deliver
    deliver(Terminated())          # at once, or once the rows being written are written


def _interrupted(signum, frame):
    from cosim.interrupts import deliver
    deliver(KeyboardInterrupt())


if __name__ == "__main__":
    sys.exit(main())
