"""Robustness studies: Monte Carlo samples and grids of parameters, each at every step.

``nnhfc study SPEC.toml`` answers whether the controller and its co-simulation stay
good when the plant is not what was assumed. A study is

* a **spec** (:class:`StudySpec`, a TOML file): the system, ``stop``, the communication
  ``steps``, ``samples`` and ``seed``, fixed settings ``[set]`` and varied ones
  ``[vary]`` (random axes ``uniform``, ``loguniform``, ``normal``, ``integers``; grid
  axes ``values``);
* its **parameter sets** (:meth:`StudySpec.parameter_sets`): for Monte Carlo sample
  ``i`` the random axes are drawn, in the spec's order, from a stream of its own
  (``numpy.random.SeedSequence(seed, spawn_key=(i,))``), so a value never depends on
  how many workers there are or in which order runs finish; every sample is crossed
  with every point of the grid axes (common random numbers: the grid points of one
  sample share its draws);
* its **runs**: every parameter set at every step, numbered ``run = set * len(steps) +
  step index``. Each run gives one row (:data:`FIGURES`, the names ``nnhfc run --json``
  writes, over the same window), its outcome (``ok``, ``unstable`` with the time and the
  signal, ``failed`` with the FMU's message), the predicted stability limit of that
  parameter set (:mod:`experiments.stability`) and, with ``reference = true``, the error
  against the monolithic reference of that set on the steps' common grid.

Only figures travel back from a worker, never time series. Rows are written to
``DIR/runs.csv`` as they arrive; ``--resume`` runs only what is missing, and the table
is sorted by run at the end, so an interrupted and resumed study ends with the table
an uninterrupted one gives (the :data:`MEASURED` columns aside: wall time and real-time factor).

Workers are local processes (:func:`experiments.sweep.process_pool`) or a dask.distributed
cluster. Either way a worker opens the system once and keeps its FMU instances between
runs (:class:`cosim.master.InstancePool`, ``fmi2Reset``): the same figures, to the
last bit, as fresh instances (``tests/test_study.py``).
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SpecError", "Axis", "StudySpec", "load_spec", "check_spec", "run_study",
           "StudyInterrupted", "FIGURES", "OUTCOMES", "read_table", "replay_command"]

#: the figures of a run, as ``nnhfc run --json`` names them (:func:`experiments.summary.summary`)
FIGURES = ("t_from", "t_to", "max_abs_e", "rms_e", "rms_lambda_err", "rms_lambda_err_measured",
           "rms_tau", "max_abs_tau", "W_norm_final", "W_norm_max", "V_norm_final", "V_norm_max",
           "max_abs_phi", "steps")
#: errors against the monolithic reference (``reference = true``), as ``nnhfc sweep`` names them
REFERENCE_FIGURES = ("max_err_q1", "rms_err_q1", "max_err_lambda", "rms_err_lambda")
OUTCOMES = ("ok", "unstable", "failed")
#: the columns that are measurements (they differ between repeats; every other cell does not)
MEASURED = ("wall_time_s", "real_time_factor")
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "integers", "values")
SPEC_KEYS = ("system", "variant", "stop", "steps", "samples", "seed", "reference", "set", "vary")
DEFAULT_SYSTEM = "dist/HybridForceControl.ssp"
#: the most steps one run may take (``stop / h``): about 150 s at 15 us a step; a spec
#: beyond it is refused before anything runs
MAX_RUN_STEPS = 10 ** 7
#: the parameter sets whose values are checked before anything runs (about 1 ms each);
#: those of a larger study after them are checked by the FMUs when they run (a row
#: ``failed`` with the FMU's message)
CHECK_AHEAD = 256
#: tasks in flight per local worker (the plan is drawn lazily: memory does not grow with
#: ``samples``)
IN_FLIGHT = 2
#: the work one task (a batch of parameter sets' runs) carries, in seconds of the runs'
#: measured cost: a task costs about 1-3 ms of a local pool's submitting and pickling and
#: about 5 ms of Dask's scheduling, so batches of these sizes keep that to about 1 %
BATCH_S = {"local": 0.25, "dask": 0.5}
#: the most parameter sets in one task
MAX_BATCH = 512


class SpecError(ValueError):
    """A study spec that cannot run: the message names the entry."""


class StudyInterrupted(Exception):
    """Ctrl-C (or SIGTERM) during a study: what finished is on disk."""

    def __init__(self, done, total, out, kind="interrupted"):
        super().__init__(f"{kind}: {done} of {total} runs done, kept in {out}")
        self.done, self.total, self.out, self.kind = done, total, out, kind


# -- the spec ------------------------------------------------------------------------
@dataclass(frozen=True)
class Axis:
    """One varied parameter: ``kind`` of :data:`DISTRIBUTIONS` with its ``args``."""

    name: str
    kind: str
    args: tuple

    @property
    def random(self) -> bool:
        return self.kind != "values"

    def draw(self, rng):
        """One value from ``rng`` (a random axis)."""
        a, b = self.args[0], self.args[1] if len(self.args) > 1 else None
        if self.kind == "uniform":
            return float(rng.uniform(a, b))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a), math.log(b))))
        if self.kind == "normal":
            return float(rng.normal(a, b))
        if self.kind == "integers":
            return int(rng.integers(a, b, endpoint=True))
        raise ValueError(f"{self.name}: a grid axis is not drawn")

    def describe(self) -> str:
        if self.kind == "values":
            return f"values {list(self.args)}"
        return f"{self.kind} {list(self.args)}"


@dataclass
class StudySpec:
    """A study, as read from its TOML file (see the module docstring)."""

    system: str = DEFAULT_SYSTEM
    variant: str | None = None
    stop: float = 5.0
    steps: tuple = (1e-3,)
    samples: int = 1
    seed: int = 0
    reference: bool = False
    fixed: dict = field(default_factory=dict)
    axes: tuple = ()
    file: str = ""
    every: float = 0.0         # the steps' common grid (errors against the reference)

    @property
    def random_axes(self):
        return [a for a in self.axes if a.random]

    @property
    def grid_axes(self):
        return [a for a in self.axes if not a.random]

    @property
    def varied(self):
        return [a.name for a in self.axes]

    def grid_points(self):
        """Every combination of the grid axes' values (the last axis fastest)."""
        return list(itertools.product(*[a.args for a in self.grid_axes]))

    def n_sets(self) -> int:
        return self.samples * len(self.grid_points())

    def n_runs(self) -> int:
        return self.n_sets() * len(self.steps)

    def draws(self, sample: int) -> dict:
        """The random axes' values of Monte Carlo sample ``sample`` (its own stream)."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(sample,)))
        return {a.name: a.draw(rng) for a in self.random_axes}

    def parameter_set(self, s: int, points=None) -> dict:
        """Parameter set ``s`` (sample ``s // len(points)``, grid point ``s % len(points)``):
        the varied names (in the spec's order) to values. Drawn on demand, from the
        sample's own stream: the same values whatever else is drawn."""
        points = self.grid_points() if points is None else points
        sample, point = divmod(s, len(points))
        values = self.draws(sample)
        values.update(zip((a.name for a in self.grid_axes), points[point]))
        return {a.name: values[a.name] for a in self.axes}

    def iter_sets(self):
        """``(s, values)`` of every parameter set, in order, drawn as they are asked for
        (each sample's draws once, for all its grid points)."""
        points = self.grid_points()
        grid = self.grid_axes
        s = 0
        for i in range(self.samples):
            drawn = self.draws(i)
            for point in points:
                values = dict(drawn)
                values.update(zip((a.name for a in grid), point))
                yield s, {a.name: values[a.name] for a in self.axes}
                s += 1

    def parameter_sets(self) -> list[dict]:
        """Every parameter set, in order: sample-major, grid points within a sample;
        each maps the varied names (in the spec's order) to values."""
        return [values for _, values in self.iter_sets()]

    def iter_runs(self):
        """``(run, set, step index, h)`` of every run, in order, as they are asked for."""
        n = len(self.steps)
        for s in range(self.n_sets()):
            for j, h in enumerate(self.steps):
                yield s * n + j, s, j, h

    def runs(self):
        """``(run, set, step index, h)`` of every run, in order."""
        return list(self.iter_runs())

    def system_arg(self) -> str:
        """The system as ``nnhfc run`` takes it (``X.ssp:Variant``)."""
        return self.system + (f":{self.variant}" if self.variant else "")

    def settings(self, values: dict) -> dict:
        """The ``--set`` dict of one parameter set: ``[set]``, then the varied values."""
        out = dict(self.fixed)
        out.update(values)
        return out

    def as_dict(self) -> dict:
        """What identifies the study (``study.json``; ``--resume`` compares it)."""
        return {"system": self.system, "variant": self.variant, "stop": self.stop,
                "steps": list(self.steps), "samples": self.samples, "seed": self.seed,
                "reference": self.reference, "set": dict(self.fixed),
                "vary": {a.name: {a.kind: list(a.args)} for a in self.axes}}

    def columns(self) -> list[str]:
        """The table's columns."""
        return (["run", "sample", "point", "h"] + self.varied
                + ["outcome", "unstable_t", "unstable_signal", "message"] + list(FIGURES)
                + ["predicted_limit_s"] + (list(REFERENCE_FIGURES) if self.reference else [])
                + list(MEASURED))


#: the largest spec file read
MAX_SPEC_BYTES = 1 << 20


def _utf16_without_bom(head: bytes) -> bool:
    """ASCII text as UTF-16 (every other byte NUL)."""
    return len(head) >= 4 and any(not any(head[i::2]) for i in (0, 1))


def _toml_load(path):
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_SPEC_BYTES + 1)
    except FileNotFoundError:
        raise SpecError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise SpecError(f"{path}: is a folder, not a TOML file") from None
    except OSError as exc:
        raise SpecError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if len(data) > MAX_SPEC_BYTES:
        raise SpecError(f"{path}: not TOML (over {MAX_SPEC_BYTES // 2 ** 20} MiB; a spec is a few lines)")
    if data[:2] in (b"\xff\xfe", b"\xfe\xff") or _utf16_without_bom(data[:64]):
        raise SpecError(f"{path}: not TOML (UTF-16 text; TOML is UTF-8)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(f"{path}: not TOML (byte 0x{data[exc.start]:02x} at offset {exc.start} "
                        "is not UTF-8 text)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not TOML ({exc})") from None


def _number(where, v, integer=False):
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or (not integer and not math.isfinite(v)):
        raise SpecError(f"{where} = {v!r}: must be {'an integer' if integer else 'a finite number'}")
    return v if integer else float(v)


def _axis(name, entry, where):
    if not isinstance(entry, dict) or len(entry) != 1:
        raise SpecError(f"{where} = {entry!r}: must be one of "
                        + ", ".join(f"{{{k} = [...]}}" for k in DISTRIBUTIONS))
    (kind, args), = entry.items()
    if kind not in DISTRIBUTIONS:
        raise SpecError(f"{where}: unknown distribution {kind!r} (known: {', '.join(DISTRIBUTIONS)})")
    w = f"{where}.{kind}"
    if not isinstance(args, list):
        raise SpecError(f"{w} = {args!r}: must be a list")
    if kind == "values":
        if not args:
            raise SpecError(f"{w} = []: an empty grid axis")
        if len(set(map(repr, args))) != len(args):
            raise SpecError(f"{w} = {args!r}: a value appears twice")
        return Axis(name, kind, tuple(args))
    if len(args) != 2:
        raise SpecError(f"{w} = {args!r}: must be [{'mean, sd' if kind == 'normal' else 'lo, hi'}]")
    a, b = (_number(w, v, integer=kind == "integers") for v in args)
    if kind == "normal":
        if not b > 0:
            raise SpecError(f"{w} = {args!r}: the standard deviation must be > 0")
    elif kind == "integers":
        if a > b:
            raise SpecError(f"{w} = {args!r}: an empty range (lo > hi)")
    elif not a < b:
        raise SpecError(f"{w} = {args!r}: an empty range (lo must be < hi)")
    if kind == "loguniform" and not a > 0:
        raise SpecError(f"{w} = {args!r}: lo must be > 0")
    return Axis(name, kind, (a, b))


def load_spec(path, system=None) -> StudySpec:
    """Read and check a study spec's form (names and values against the system:
    :func:`check_spec`). ``system`` overrides the spec's.

    Raises
    ------
    SpecError
        One line naming the entry: an unknown entry, a wrong type, an empty range, a step
        that does not divide ``stop``, samples that would all be the same.
    """
    raw = _toml_load(path)
    for key in raw:
        if key not in SPEC_KEYS:
            raise SpecError(f"{path}: unknown entry {key!r} (known: {', '.join(SPEC_KEYS)})")
    spec = StudySpec(file=str(path))
    sys_ = system or raw.get("system", DEFAULT_SYSTEM)
    if not isinstance(sys_, str) or not sys_:
        raise SpecError(f"system = {sys_!r}: must be the path of an SSP or SSD")
    spec.system, sep, variant = sys_.partition(".ssp:")
    if sep:
        spec.system += ".ssp"
    spec.variant = raw.get("variant", variant or None)
    if spec.variant is not None and not isinstance(spec.variant, str):
        raise SpecError(f"variant = {spec.variant!r}: must be a string")
    spec.stop = _number("stop", raw.get("stop", spec.stop))
    if not spec.stop > 0:
        raise SpecError(f"stop = {spec.stop!r}: must be > 0")
    steps = raw.get("steps", list(spec.steps))
    if not isinstance(steps, list) or not steps:
        raise SpecError(f"steps = {steps!r}: must be a non-empty list of steps in s")
    spec.steps = tuple(_number("steps", h) for h in steps)
    for h in spec.steps:
        if not h > 0:
            raise SpecError(f"steps: {h!r} must be > 0")
    if len(set(spec.steps)) != len(spec.steps):
        raise SpecError(f"steps = {steps!r}: a step appears twice")
    from .sweep import common_grid
    try:
        spec.every = common_grid(sorted(spec.steps), spec.stop, "steps")
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    longest = spec.stop / min(spec.steps)
    if longest > MAX_RUN_STEPS:
        raise SpecError(f"stop = {spec.stop:g}: a run at h = {min(spec.steps):g} s would take "
                        f"{longest:.3g} steps (at most {MAX_RUN_STEPS:.0e} a run; split the study "
                        "or make stop shorter)")
    spec.samples = _number("samples", raw.get("samples", 1), integer=True)
    if spec.samples < 1:
        raise SpecError(f"samples = {spec.samples!r}: must be >= 1")
    spec.seed = _number("seed", raw.get("seed", 0), integer=True)
    if spec.seed < 0:
        raise SpecError(f"seed = {spec.seed!r}: must be >= 0")
    spec.reference = raw.get("reference", False)
    if not isinstance(spec.reference, bool):
        raise SpecError(f"reference = {spec.reference!r}: must be true or false")
    fixed = raw.get("set", {})
    vary = raw.get("vary", {})
    for name, table in (("set", fixed), ("vary", vary)):
        if not isinstance(table, dict):
            raise SpecError(f"[{name}] must be a table")
    for k, v in fixed.items():
        if isinstance(v, dict) or isinstance(v, list):
            raise SpecError(f"[set] {k} = {v!r}: must be one value (vary it under [vary])")
    spec.fixed = dict(fixed)
    spec.axes = tuple(_axis(k, v, f"[vary] {k}") for k, v in vary.items())
    both = set(spec.fixed) & set(spec.varied)
    if both:
        raise SpecError(f"[set] and [vary] both name {sorted(both)[0]}")
    if spec.samples > 1 and not spec.random_axes:
        raise SpecError(f"samples = {spec.samples}: [vary] has no random entry, so every sample "
                        "would be the same (use samples = 1 for a grid)")
    return spec


def check_spec(spec: StudySpec, ssd) -> None:
    """Check every name and the values of ``spec`` against the open system ``ssd``,
    before anything runs: each name a parameter of a component, the ``[set]`` values
    alone, then the values of the first :data:`CHECK_AHEAD` parameter sets: each one the
    component accepts (the rules its FMU applies at ``fmi2ExitInitializationMode``, from
    the same :class:`ParameterSet`), and for the plant an initial state on the surface
    (the arm reaches it from ``q1_start``), as the plant FMU's initialization computes it
    (about 0.3 ms a set). The sets after those (a study of more) are checked by the FMUs
    as they run: a refused one is a ``failed`` row with the FMU's message.

    Raises
    ------
    SpecError
        One line naming the entry (and the sample, for a drawn value).
    """
    from fmpy import read_model_description

    from plant_models.parameters import ParameterError

    from cosim.master import named_variables, no_variable
    from .sweep import bound_parameters

    mds = {}
    for name in list(spec.fixed) + spec.varied:
        where = "[set]" if name in spec.fixed else "[vary]"
        comp, dot, var = name.partition(".")
        if not dot or comp not in ssd.system.elements:
            raise SpecError(f"{where} {name}: names are COMPONENT.NAME with a component of "
                            f"{', '.join(ssd.system.elements)}")
        if comp not in mds:
            mds[comp] = named_variables(read_model_description(ssd.system.elements[comp].path))
        variables = mds[comp]
        found = [variables[var]] if var in variables else [
            v for n, v in variables.items() if n.startswith(var + "[")]
        if not found:
            raise SpecError(f"{where} {name}: " + no_variable(comp, var, [
                n for n, v in variables.items() if v.causality == "parameter"]))
        if any(v.causality != "parameter" or v.variability not in ("fixed", "tunable") for v in found):
            v = found[0]
            raise SpecError(f"{where} {name}: not a parameter ({v.causality}, {v.variability})")
    try:
        base, _ = bound_parameters(ssd)
    except ParameterError:          # not the project's arm (no joints): its names are checked above
        return
    if spec.fixed:                   # [set] alone: an error there is the [set] value's
        _check_values(spec, base, {}, "[set]")
    for s, values in spec.iter_sets():
        if s >= CHECK_AHEAD:
            break
        _check_values(spec, base, values, f"parameter set {s}")


def _short(v):
    """A value as the messages name it: as written where that is short (``-2.0``), a
    drawn float to 6 digits (``1.04719``, not ``1.0471975511965976``)."""
    text = repr(v)
    return f"{v:.6g}" if isinstance(v, float) and len(text) > 8 else text


def _check_values(spec, base, values, what):
    """The settings of one parameter set (``values``: the varied ones) against the
    parameter sets ``base``, as the FMUs' initialization checks them; a refusal names the
    value that is refused (or, where the check is of them together, the varied ones)."""
    from fmu_runtime.slave import ADAPTER_CHECKS
    from plant_models.parameters import ParameterError
    from plant_models.plant import ConstrainedArmPlant
    from plant_models.surfaces import ConstraintError

    sets = {k: v.copy() for k, v in base.items()}
    for name, value in spec.settings(values).items():
        comp, _, var = name.partition(".")
        if comp not in sets:
            continue
        where = (f"[set] {name}" if name in spec.fixed
                 else f"[vary] {name} ({what}: {_short(value)})")
        check = ADAPTER_CHECKS.get(var)
        if check is not None:                 # the adapter's own parameter (max_substep)
            error = check(value) if isinstance(value, (int, float)) else f"{var} = {value!r}: not a number"
            if error:
                raise SpecError(f"{where}: {error}")
            continue
        try:
            sets[comp].set(var, value)
        except ParameterError as exc:
            raise SpecError(f"{where}: {exc}") from None
    for comp, params in sets.items():
        try:
            params.validate()
            if comp == "plant":       # what the plant FMU's initialization computes first
                ConstrainedArmPlant(params).initial_state()
        except (ParameterError, ConstraintError, ValueError, ArithmeticError) as exc:
            text = str(exc)
            if not values:
                raise SpecError(f"[set] {text}") from None
            varied = [n for n in values if n.startswith(comp + ".")]
            named = [n for n in varied if text.startswith(f"{n} = ")]
            if named:                           # the message names the value itself
                raise SpecError(f"{what}: {text}") from None
            raise SpecError(f"{what} ({', '.join(f'{n} = {_short(values[n])}' for n in varied)}): "
                            f"{text}") from None


# -- a worker's runs ---------------------------------------------------------------------
_WORKER = {}        # this process's open systems and its InstancePool


def _worker_system(path, variant):
    """The system, opened once per process (kept until the process ends)."""
    from ssp.ssd import open_system
    key = (str(path), variant)
    systems = _WORKER.setdefault("systems", {})
    if key not in systems:
        ssd = open_system(path, variant)
        import atexit
        atexit.register(ssd.close)
        systems[key] = ssd
    return systems[key]


def _worker_pool():
    from cosim.master import InstancePool
    if "pool" not in _WORKER:              # the first task of this process (a Dask worker's too)
        from .sweep import one_blas_thread
        one_blas_thread()
        _WORKER["pool"] = InstancePool()
    return _WORKER["pool"]


def _row(outcome="ok", message=""):
    """A row's outcome cells (the figures come with a run that finished)."""
    return {"outcome": outcome, "unstable_t": "", "unstable_signal": "", "message": message}


class _StepTimer:
    """An observer that times the stepping (``started`` to ``finished``)."""

    stride = None

    def started(self, master):
        self.t0 = time.perf_counter()

    def stepped(self, master):
        pass

    def finished(self, master):
        self.seconds = time.perf_counter() - self.t0


def run_one(ssd, settings, h, stop, every=None, ref=None, options=None, instances=None):
    """One run of an open system: ``(row, stats)``. ``row`` has the outcome, the
    figures and the predicted limit; ``stats`` how the run went (not part of the table:
    ``step_s``, the stepping's seconds). Never raises for a run that fails."""
    from cosim.master import DivergenceError, MasterError
    from .summary import OnlineSummary
    from .stability import force_loop_for, stability_limit
    from .sweep import ContactWatch, GridRows, _scenario, grid_errors
    from .runs import stream_ssd

    row = _row()
    try:
        sc, ideal = _scenario(ssd, settings)
        row["predicted_limit_s"] = float(stability_limit(force_loop_for(sc, ideal)))
    except Exception:  # noqa: BLE001 - not the project's controller and plant
        row["predicted_limit_s"] = ""
    timer = _StepTimer()
    figures, contact = OnlineSummary(), ContactWatch()
    grid = GridRows(h, every) if ref is not None else None
    sinks = [figures, contact] + ([grid] if grid is not None else [])
    t0 = time.perf_counter()
    master = None
    try:
        _, master = stream_ssd(ssd, settings, h, stop, sinks=sinks, observers=[timer],
                               instances=instances, **(options or {}))
    except DivergenceError as exc:
        row.update(outcome="unstable", unstable_t=exc.time if exc.time is not None else "",
                   unstable_signal=exc.signal or "", message=str(exc))
    except MasterError as exc:
        row.update(outcome="failed", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - a bug must not stop the study: the row says it
        row.update(outcome="failed", message=f"{type(exc).__name__}: {exc}")
    wall = time.perf_counter() - t0
    if master is not None:
        if contact.loss:
            row.update(outcome="unstable", unstable_t=contact.loss["time"],
                       unstable_signal=contact.loss["signal"], message=contact.loss["message"])
        row.update(figures.figures())
        row["steps"] = master.n_steps
        if ref is not None:
            row.update(grid_errors(grid.result(), ref))
    row["wall_time_s"] = wall
    if master is not None:
        row["real_time_factor"] = stop / wall          # as nnhfc run --json: simulated s per wall s
    return row, {"step_s": getattr(timer, "seconds", 0.0), "wall_s": wall}


def run_task(system, task):
    """A worker's task: the runs of one parameter set (all its steps when the reference
    is wanted, else one), as ``[(run, row, stats)]``. ``system`` is a path or a
    :class:`~experiments.sweep.Shipped` SSP (a Dask worker gets it once, not per task)."""
    from .sweep import _local, _scenario, _reference_task
    path = _local(system)
    ssd = _worker_system(path, task["variant"])
    pool = _worker_pool()
    ref = None
    if task["reference"]:
        sc, _ = _scenario(ssd, task["settings"])
        sc.stop_time = task["stop"]
        try:
            ref = _reference_task((sc, task["every"]))
        except Exception as exc:  # noqa: BLE001
            ref = exc
    out = []
    before = (pool.loaded, pool.reused)
    for run, h in task["runs"]:
        if isinstance(ref, Exception):
            row, stats = dict(_row("failed", f"the reference failed: {ref}"), wall_time_s=0.0), {}
        else:
            row, stats = run_one(ssd, task["settings"], h, task["stop"], task["every"], ref,
                                 instances=pool)
        out.append((run, row, stats))
    if out:
        out[-1][2].update(loaded=pool.loaded - before[0], reused=pool.reused - before[1],
                          worker=f"{os.uname().nodename}:{os.getpid()}")
    return out


def run_batch(system, batch):
    """A worker's task of a batch of :func:`run_task`'s tasks: their outs, in order."""
    return [run_task(system, task) for task in batch]


class Batcher:
    """Batches of tasks sized from their measured cost: each batch as many tasks as take
    about ``target_s`` at the mean wall time per task so far (one task until the first
    results), at most :data:`MAX_BATCH`, and no more than the tasks left spread over
    ``slots`` (so that the last batches keep every worker busy)."""

    def __init__(self, tasks, target_s, slots, total):
        self.tasks, self.target_s, self.slots = iter(tasks), target_s, max(1, slots)
        self.left = total                # runs not yet drawn (an upper bound of the tasks left)
        self.cost, self.measured = 0.0, 0       # the runs' wall seconds, and tasks measured
        self.exhausted = False

    def observe(self, outs):
        """The results of a batch (lists of ``(run, row, stats)``, one per task)."""
        for out in outs:
            self.cost += sum(stats.get("wall_s", 0.0) for _, _, stats in out)
            self.measured += 1

    def size(self) -> int:
        if not self.measured or self.cost <= 0:
            return 1
        per_task = self.cost / self.measured
        n = int(self.target_s / per_task) or 1
        return max(1, min(n, MAX_BATCH, -(-self.left // self.slots)))

    def next(self):
        """The next batch (a list of tasks), or None when there is none."""
        batch = []
        for _ in range(self.size()):
            task = next(self.tasks, None)
            if task is None:
                self.exhausted = True
                break
            batch.append(task)
            self.left -= len(task["runs"])
        return batch or None


# -- the table on disk -------------------------------------------------------------------
def _cell(v):
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return repr(v)
    return "" if v is None else str(v)


class _Outcomes:
    """Each run's outcome, one byte a run (0: not done; 1 + its index in :data:`OUTCOMES`):
    what the driver keeps of the finished runs (the rows are on disk)."""

    def __init__(self, n):
        self.codes = bytearray(n)
        self.n = 0

    def __setitem__(self, run, outcome):
        if not self.codes[run]:
            self.n += 1
        self.codes[run] = 1 + OUTCOMES.index(outcome)

    def __contains__(self, run):
        return bool(self.codes[run])

    def __len__(self):
        return self.n

    def counts(self) -> dict:
        return {o: self.codes.count(1 + i) for i, o in enumerate(OUTCOMES)}


class RunTable:
    """``DIR/runs.csv``: one row per finished run, appended and flushed as it arrives,
    sorted by run at :meth:`finish`. ``DIR/study.json`` identifies the study."""

    def __init__(self, out, spec: StudySpec, resume=False, system_digest=""):
        self.out = Path(out)
        self.path = self.out / "runs.csv"
        self.columns = spec.columns()
        self.meta = {"spec": spec.as_dict(), "system_sha256": system_digest, "columns": self.columns}
        meta_path = self.out / "study.json"
        self.done = _Outcomes(spec.n_runs())
        if self.path.exists() or meta_path.exists():
            if not resume:
                raise SpecError(f"{self.out} holds a study already: --resume finishes it, "
                                "or choose another --out")
            try:
                old = json.loads(meta_path.read_text())
            except (OSError, ValueError):
                raise SpecError(f"--resume: {meta_path} is missing or unreadable") from None
            for key in ("spec", "system_sha256", "columns"):
                if old.get(key) != self.meta[key]:
                    what = key if key != "spec" else next(
                        (k for k in self.meta["spec"] if old["spec"].get(k) != self.meta["spec"][k]), "spec")
                    raise SpecError(f"--resume: {self.out} is another study (its {what} differs); "
                                    "choose another --out")
            self._load()
        self.out.mkdir(parents=True, exist_ok=True)
        meta_path.write_text(json.dumps(self.meta, indent=2))
        new = not self.path.exists()
        self._fh = open(self.path, "a", newline="")
        self._w = csv.writer(self._fh)
        if new:
            self._w.writerow(self.columns)
            self._flush()

    def _load(self):
        """The finished rows; a last line cut short (a kill mid-write) is dropped."""
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            data = data[:data.rfind(b"\n") + 1]
            self.path.write_bytes(data)
        rows = list(csv.reader(data.decode().splitlines()))
        if not rows or rows[0] != self.columns:
            raise SpecError(f"--resume: {self.path} has other columns; choose another --out")
        outcome = self.columns.index("outcome")
        for r in rows[1:]:
            if len(r) == len(self.columns) and r[outcome] in OUTCOMES and r[0].isdigit() \
                    and int(r[0]) < len(self.done.codes):
                self.done[int(r[0])] = r[outcome]

    def _flush(self):
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, run, values: dict):
        """Write one run's row (a signal meanwhile takes effect once it is written and
        counted: :func:`cosim.interrupts.atomic`)."""
        from cosim.interrupts import atomic

        cells = [_cell(values.get(c, "")) for c in self.columns]
        cells[0] = str(run)
        with atomic():
            self._w.writerow(cells)
            self._flush()
            self.done[run] = cells[self.columns.index("outcome")]

    def finish(self, chunk=50_000):
        """Rewrite ``runs.csv`` sorted by run, one row per run (the last written of a run
        written twice), atomically. The rows are read back from the file and sorted in
        chunks of ``chunk`` rows merged from temporary files: memory does not grow with
        the study."""
        import heapq
        import tempfile

        self.close()
        n = len(self.columns)
        with tempfile.TemporaryDirectory(dir=self.out, prefix=".sort") as tmpdir:
            parts = []
            with open(self.path, newline="") as fh:
                rows = csv.reader(fh)
                next(rows, None)
                order = 0
                while True:
                    block = [(int(r[0]), order + i, r) for i, r in
                             enumerate(itertools.islice(rows, chunk)) if len(r) == n]
                    order += chunk
                    if not block:
                        break
                    block.sort(key=lambda x: x[:2])
                    part = Path(tmpdir) / f"{len(parts)}.csv"
                    with open(part, "w", newline="") as out:
                        csv.writer(out).writerows([str(o)] + r for _, o, r in block)
                    parts.append(part)
            files = [open(p, newline="") for p in parts]
            try:
                merged = heapq.merge(*[((int(r[1]), int(r[0]), r[1:]) for r in csv.reader(f))
                                       for f in files])
                tmp = self.path.with_suffix(".csv.tmp")
                with open(tmp, "w", newline="") as fh:
                    w = csv.writer(fh)
                    w.writerow(self.columns)
                    last = None
                    for run, _, r in merged:
                        if last is not None and run != last[0]:
                            w.writerow(last[1])
                        last = (run, r)
                    if last is not None:
                        w.writerow(last[1])
            finally:
                for f in files:
                    f.close()
        os.replace(tmp, self.path)

    def close(self):
        if not self._fh.closed:
            self._fh.close()


def read_table(path) -> list[dict]:
    """``runs.csv`` as dicts with numbers for numeric cells."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        d = {}
        for k, v in r.items():
            if k in ("outcome", "unstable_signal", "message"):
                d[k] = v
            elif v == "":
                d[k] = None
            else:
                try:
                    d[k] = int(v) if k in ("run", "sample", "point", "steps") else float(v)
                except ValueError:
                    d[k] = v
        out.append(d)
    return out


def replay_command(spec: StudySpec, row: dict, values: dict, json_out=None) -> str:
    """The ``nnhfc run`` command that repeats one run exactly (the same settings, step and
    stop; values printed so that they read back to the same bits)."""
    import shlex
    args = ["nnhfc", "run", spec.system_arg(), "--step", repr(float(row["h"])), "--stop", repr(spec.stop)]
    for k, v in spec.settings(values).items():
        args += ["--set", f"{k}={_cell(v)}"]
    args += ["--quiet", "--out", f"run_{row['run']}.csv", "--json", json_out or f"run_{row['run']}.json"]
    return shlex.join(args)


# -- the driver ------------------------------------------------------------------------------
def _tasks(spec, pending, sets=None):
    """The tasks for the runs for which ``pending(run)`` is true (or that are in it, a
    set), in order and drawn lazily: one per run, or one per parameter set (all its
    pending steps) when the reference is wanted."""
    base = {"variant": spec.variant, "stop": spec.stop, "every": spec.every,
            "reference": spec.reference}
    wanted = pending.__contains__ if not callable(pending) else pending
    n = len(spec.steps)
    points = spec.grid_points()
    for s in range(spec.n_sets()):
        runs = [(s * n + j, h) for j, h in enumerate(spec.steps) if wanted(s * n + j)]
        if not runs:
            continue                  # done (a resumed study): not even drawn
        values = sets[s] if sets is not None else spec.parameter_set(s, points)
        groups = [runs] if spec.reference else [[r] for r in runs]
        for g in groups:
            yield dict(base, runs=g, settings=spec.settings(values), set=s, values=values)


def _study_worker_init():
    """A local worker as the sweep's (SIGTERM exits through every ``finally``, BLAS on one
    thread), and Ctrl-C is the driver's: it stops the workers itself."""
    import signal
    from .sweep import _exit_cleanly_on_sigterm
    _exit_cleanly_on_sigterm()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_local(system, tasks, workers, on_result, max_attempts=3, total=None):
    """Run ``tasks`` (an iterable, drawn as there is room) on ``workers`` local processes,
    in batches (:class:`Batcher`, :data:`BATCH_S`), at most :data:`IN_FLIGHT` batches per
    worker in flight; ``on_result(task, out)`` for each task. A worker that dies costs only
    its batches in flight: the pool is rebuilt and their tasks run again, one a batch (a
    task that kills its worker ``max_attempts`` times is given up as failed)."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    from .sweep import process_pool, stop_pool

    batches = Batcher(tasks, BATCH_S["local"], IN_FLIGHT * workers, total if total is not None else 1 << 62)
    retry = []                               # (task, attempts) whose worker died
    while retry or not batches.exhausted:
        pool = process_pool(max(1, workers), initializer=_study_worker_init)
        broken = False
        try:
            futs = {}
            while True:
                while len(futs) < IN_FLIGHT * workers and not broken:
                    if retry:
                        task, attempts = retry.pop(0)
                        batch = [task]
                    elif not batches.exhausted:
                        batch, attempts = batches.next(), 0
                        if batch is None:
                            break
                    else:
                        break
                    futs[pool.submit(run_batch, system, batch)] = (batch, attempts)
                if not futs:
                    break
                done, _ = wait(list(futs), timeout=0.5, return_when=FIRST_COMPLETED)
                for f in done:
                    batch, attempts = futs.pop(f)
                    try:
                        outs = f.result()
                    except BrokenProcessPool:
                        broken = True
                        if len(batch) > 1:                 # which task killed it: one by one
                            retry += [(task, attempts) for task in batch]
                            continue
                        if attempts + 1 >= max_attempts:
                            outs = [[(run, _row("failed", f"its worker process died {attempts + 1} times"), {})
                                     for run, _ in batch[0]["runs"]]]
                        else:
                            retry.append((batch[0], attempts + 1))
                            continue
                    else:
                        batches.observe(outs)
                    for task, out in zip(batch, outs):
                        on_result(task, out)
                if broken and not futs:
                    break
        except BaseException:
            stop_pool(pool)
            raise
        else:
            pool.shutdown()


def _run_dask(client, system, tasks, on_result, total=None):
    """Run ``tasks`` (an iterable, drawn as there is room: :data:`IN_FLIGHT` batches per
    worker thread, :class:`Batcher`, :data:`BATCH_S`) on a Dask cluster: the SSP is
    scattered once to every worker; a worker that dies costs its batches in flight, which
    the scheduler runs again elsewhere."""
    from distributed import as_completed as dask_completed

    from .sweep import Shipped
    shipped = client.scatter(Shipped(system), broadcast=True, hash=False)
    slots = IN_FLIGHT * max(1, sum(client.nthreads().values()))
    batches = Batcher(tasks, BATCH_S["dask"], slots, total if total is not None else 1 << 62)
    futs = {}

    def submit():
        batch = batches.next()
        if batch is None:
            return None
        key = f"nnhfc-study-{shipped.key[-8:]}-{batch[0]['runs'][0][0]}"
        f = client.submit(run_batch, shipped, batch, key=key, pure=False)
        futs[f] = batch
        return f

    first = [f for f in (submit() for _ in range(slots)) if f is not None]
    try:
        queue = dask_completed(first)
        for f in queue:
            batch, outs = futs.pop(f), f.result()
            batches.observe(outs)
            for task, out in zip(batch, outs):
                on_result(task, out)
            more = submit()
            if more is not None:
                queue.add(more)
    except BaseException:
        client.cancel(list(futs))
        raise


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_study(spec: StudySpec) -> str:
    """Open the spec's system and :func:`check_spec` it: the system's name, or a
    :class:`SpecError` before anything is written or run."""
    from ssp.ssd import SSPError, open_system

    if spec.system == DEFAULT_SYSTEM and not Path(spec.system).exists():
        raise SpecError(f"system: {spec.system}: no such file: run `nnhfc build` first (it writes dist/)")
    try:
        with open_system(spec.system, spec.variant) as ssd:
            check_spec(spec, ssd)
            return ssd.system.name
    except SSPError as exc:
        raise SpecError(f"system: {exc}") from None


def run_study(spec: StudySpec, out, workers=None, dask=None, resume=False, progress=True,
              stream=None, command="", system_name=None):
    """Run (or finish, with ``resume``) a study into ``out``; returns the summary
    (:func:`experiments.study_report.summarize`) after writing ``runs.csv``, ``summary.json``,
    ``report.md`` and the plots.

    The runs are drawn and scheduled as there is room for them (:func:`_tasks`,
    :data:`IN_FLIGHT` per worker): the driver's memory does not grow with ``samples``
    beyond one byte a run (:class:`_Outcomes`). Progress shows from the start (a line
    at once, then every 10 s with the ETA from the runs so far).

    Raises
    ------
    SpecError
        Before anything runs (``system_name`` given: :func:`check_study` was called).
    StudyInterrupted
        On Ctrl-C: the finished runs are in ``runs.csv``.
    """
    from .progress import Tracker
    from .sweep import _dask_client, worker_count

    if system_name is None:
        system_name = check_study(spec)
    workers = worker_count(workers)
    client = _dask_client(dask) if dask is not None else None
    table = RunTable(out, spec, resume, _sha256(spec.system))
    total = spec.n_runs()
    done_before = len(table.done)
    tasks = _tasks(spec, lambda run: run not in table.done)
    point_count = len(spec.grid_points())
    n_steps = len(spec.steps)
    execution = {"loaded": 0, "reused": 0, "step_s": 0.0, "run_wall_s": 0.0, "workers": set()}
    t0 = time.perf_counter()
    tracker = Tracker(total, "runs", stream=stream, enabled=progress, every=10.0,
                      outcomes=OUTCOMES, initial=done_before)
    for outcome, count in table.done.counts().items():
        tracker.counts[outcome] += count
    tracker.show()                          # a line at once: the plan is under way

    def on_result(task, results):
        for run, row, stats in results:
            s = run // n_steps
            values = dict(row, run=run, sample=s // point_count, point=s % point_count,
                          h=spec.steps[run % n_steps], **task["values"])
            table.append(run, values)
            tracker.advance(outcome=row["outcome"])
            execution["step_s"] += stats.get("step_s", 0.0)
            execution["run_wall_s"] += stats.get("wall_s", 0.0)
            execution["loaded"] += stats.get("loaded", 0)
            execution["reused"] += stats.get("reused", 0)
            if "worker" in stats:
                execution["workers"].add(stats["worker"])

    try:
        with tracker:
            if client is not None:
                _run_dask(client, spec.system, tasks, on_result, total - done_before)
            else:
                _run_local(spec.system, tasks, workers, on_result, total=total - done_before)
    except KeyboardInterrupt:
        raise StudyInterrupted(len(table.done), total, table.path) from None
    finally:
        table.close()
        ran_on = (f"dask {client.scheduler.address}" if client is not None
                  else f"{workers} local processes")
        if client is not None and client is not dask:      # ours: closed, not left reconnecting
            client.close()
    table.finish()
    wall = time.perf_counter() - t0
    execution.update(wall_s=wall, runs_this_session=total - done_before,
                     workers=sorted(execution["workers"]), ran_on=ran_on)
    from .study_report import write_report
    return write_report(spec, table.path, Path(out), system_name, execution, command)
