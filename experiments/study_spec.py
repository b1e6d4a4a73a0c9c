"""A study's spec (:class:`StudySpec`, a TOML file): reading it, checking it against the
system, and its parameter sets (:mod:`experiments.study` has the whole story)."""

from __future__ import annotations

import itertools
import math
import sys
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SpecError", "Axis", "StudySpec", "load_spec", "check_spec", "FIGURES", "OUTCOMES"]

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
    from cosim.master import named_variables, no_variable, read_description
    from plant_models.parameters import ParameterError

    from .sweep import bound_parameters

    mds = {}
    for name in list(spec.fixed) + spec.varied:
        where = "[set]" if name in spec.fixed else "[vary]"
        comp, dot, var = name.partition(".")
        if not dot or comp not in ssd.system.elements:
            raise SpecError(f"{where} {name}: names are COMPONENT.NAME with a component of "
                            f"{', '.join(ssd.system.elements)}")
        if comp not in mds:
            mds[comp] = named_variables(read_description(ssd.system.elements[comp].path))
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
