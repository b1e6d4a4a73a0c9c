"""Declarative parameter sets with FMI-style names.

One declaration per parameter serves the numerical core (attribute access,
``numpy`` arrays for vectors), the command line (``--set plant.Kf=2``), the
FMU adapters (one scalar variable per element, ``a[1]``, ``a[2]``) and
validation (a one-line error that names the variable and its value).

Sizes are symbolic: ``"n"`` (joints), ``"m"`` (constraints), ``"p"``
(tangential coordinates, ``p = n - m``). A vector parameter ``a`` of size
``n`` is addressed element-wise as ``a[1]`` .. ``a[n]`` (1-based, as in FMI 2),
or all at once as ``a`` (the value is broadcast).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Param", "ParameterSet", "ParameterError", "parse_value", "parse_settings"]


class ParameterError(ValueError):
    """A parameter value is unknown, malformed or out of range."""


@dataclass(frozen=True)
class Param:
    """Declaration of one (scalar or vector) parameter.

    Parameters
    ----------
    name : str
        Base name (``"Kf"``, ``"a"``).
    default : scalar, sequence or callable
        Default value; a callable receives the sizes dict and returns it.
    size : {None, "n", "m", "p"}
        ``None`` for a scalar, else the symbolic length of the vector.
    kind : {"real", "integer", "boolean", "string"}
    check : {None, "positive", "nonnegative", "finite"} or callable
        Validation rule; a callable returns an error text or ``None``.
    choices : sequence of str, optional
        Allowed values of a string parameter.
    unit, description : str
    active : (str, tuple), optional
        ``(name, values)``: the parameter acts only while parameter ``name`` has one
        of ``values`` (``k_env`` only with ``contact = "compliant"``);
        :meth:`ParameterSet.no_effect` says so when it is set otherwise.
    """

    name: str
    default: Any
    size: str | None = None
    kind: str = "real"
    check: Any = "finite"
    choices: Sequence[str] | None = None
    unit: str = ""
    description: str = ""
    structural: bool = False
    active: Any = None


_INDEXED = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\[(\d+)\]$")


def parse_value(text: str, kind: str) -> Any:
    """Convert command-line text to a parameter value of the given kind."""
    t = text.strip()
    if kind == "boolean":
        low = t.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ParameterError(f"expected a Boolean, got {text!r}")
    if kind == "integer":
        try:
            return int(t)
        except ValueError:
            raise ParameterError(f"expected an integer, got {text!r}") from None
    if kind == "string":
        return t
    try:
        return float(t)
    except ValueError:
        raise ParameterError(f"expected a number, got {text!r}") from None


class ParameterSet:
    """Values of a list of :class:`Param` declarations for given sizes.

    Attribute access returns floats/ints/bools/strings for scalars and
    float arrays for vectors: ``params.a`` -> ``array([1., 1.])``.
    """

    declarations: tuple[Param, ...] = ()
    component: str = ""

    def __init__(self, sizes: dict[str, int], **values: Any) -> None:
        object.__setattr__(self, "_sizes", dict(sizes))
        object.__setattr__(self, "_decl", {d.name: d for d in self.declarations})
        object.__setattr__(self, "_values", {})
        for d in self.declarations:
            default = d.default(self._sizes) if callable(d.default) else d.default
            self._values[d.name] = self._coerce(d, default)
        for k, v in values.items():
            self.set(k, v)

    # -- access ---------------------------------------------------------
    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):          # also keeps pickling (which probes dunders) working
            raise AttributeError(name)
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: Any) -> None:
        self.set(name, value)

    @property
    def sizes(self) -> dict[str, int]:
        return dict(self._sizes)

    def declaration(self, name: str) -> Param:
        base = self._split(name)[0]
        return self._decl[base]

    def copy(self) -> ParameterSet:
        new = type(self).__new__(type(self))
        object.__setattr__(new, "_sizes", dict(self._sizes))
        object.__setattr__(new, "_decl", self._decl)
        object.__setattr__(new, "_values", {
            k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self._values.items()})
        return new

    # -- setting --------------------------------------------------------
    def _split(self, name: str) -> tuple[str, int | None]:
        m = _INDEXED.match(name)
        base, index = (m.group(1), int(m.group(2))) if m else (name, None)
        if base not in self._decl:
            comp = f"{self.component}." if self.component else ""
            raise ParameterError(f"unknown parameter {comp}{name}")
        return base, index

    def _length(self, d: Param) -> int:
        return self._sizes[d.size]

    def _coerce(self, d: Param, value: Any) -> Any:
        if d.size is None:
            return self._scalar(d, value)
        arr = np.array([self._scalar(d, v) for v in np.atleast_1d(np.asarray(value, dtype=object))],
                       dtype=float)
        length = self._length(d)
        if arr.size == 1:
            arr = np.full(length, arr[0])
        if arr.size != length:
            raise ParameterError(
                f"{d.name} needs {length} values ({d.size} = {length}), got {arr.size}")
        return arr

    def _scalar(self, d: Param, value: Any) -> Any:
        if isinstance(value, str) and d.kind != "string":
            try:
                value = parse_value(value, d.kind)
            except ParameterError as exc:
                comp = f"{self.component}." if self.component else ""
                raise ParameterError(f"{comp}{d.name} = {value!r}: {exc}") from None
        if d.kind == "real":
            try:
                return float(value)
            except (TypeError, ValueError):
                raise ParameterError(f"{d.name} = {value!r} is not a number") from None
        if d.kind == "integer":
            if isinstance(value, float) and not value.is_integer():
                raise ParameterError(f"{d.name} = {value!r} is not an integer")
            return int(value)
        if d.kind == "boolean":
            return bool(value)
        return str(value)

    def set(self, name: str, value: Any) -> None:
        """Set ``name`` (``"Kf"``, ``"a[2]"`` or ``"a"`` for all elements)."""
        base, index = self._split(name)
        d = self._decl[base]
        if index is None:
            self._values[base] = self._coerce(d, value)
            return
        if d.size is None:
            raise ParameterError(f"{base} is a scalar; {name} has an index")
        length = self._length(d)
        if not 1 <= index <= length:
            raise ParameterError(f"{name}: index out of range 1..{length}")
        self._values[base][index - 1] = self._scalar(d, value)

    def get(self, name: str) -> Any:
        """Value of ``name``: a scalar, one element ``a[2]``, or a whole vector ``a``."""
        base, index = self._split(name)
        value = self._values[base]
        if index is None:
            return value
        return float(value[index - 1])

    def update(self, values: dict[str, Any]) -> ParameterSet:
        for k, v in values.items():
            self.set(k, v)
        return self

    # -- validation -----------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`ParameterError` naming the first bad value."""
        comp = f"{self.component}." if self.component else ""
        for d in self.declarations:
            value = self._values[d.name]
            for fmi_name, v in self._elements(d, value):
                msg = self._check(d, v)
                if msg:
                    raise ParameterError(f"{comp}{fmi_name} = {v!r}: {msg}")

    @staticmethod
    def _check(d: Param, v: Any) -> str | None:
        if d.choices is not None and v not in d.choices:
            return "must be one of " + ", ".join(d.choices)
        if d.kind not in ("real", "integer"):
            return d.check(v) if callable(d.check) else None
        if d.kind == "real" and not math.isfinite(v):
            return "must be finite"
        if d.check == "positive" and not v > 0:
            return "must be > 0"
        if d.check == "nonnegative" and not v >= 0:
            return "must be >= 0"
        if callable(d.check):
            return d.check(v)
        return None

    @staticmethod
    def _elements(d: Param, value: Any) -> Iterator[tuple[str, Any]]:
        if d.size is None:
            yield d.name, value
        else:
            for i, v in enumerate(value, start=1):
                yield f"{d.name}[{i}]", float(v)

    def items(self) -> Iterator[tuple[str, Param, Any]]:
        """Every scalar element as ``(fmi_name, declaration, value)``."""
        for d in self.declarations:
            for fmi_name, v in self._elements(d, self._values[d.name]):
                yield fmi_name, d, v

    def no_effect(self, name: str) -> str | None:
        """Why setting ``name`` changes nothing under the current values (its
        declaration's ``active`` condition does not hold), or None."""
        try:
            d = self._decl.get(self._split(name)[0])
        except ParameterError:                 # not a parameter of this set: another check names it
            return None
        if d is None or d.active is None:
            return None
        control, values = d.active
        current = self._values[control]
        if current in values:
            return None
        comp = f"{self.component}." if self.component else ""
        wanted = " or ".join(repr(v) for v in values)
        return (f"{comp}{name} has no effect: it acts only when {comp}{control} = {wanted} "
                f"(it is {current!r})")

    # -- the flat vector of the native FMUs -------------------------------
    def layout(self) -> np.ndarray:
        """Where each declaration's first element sits in :meth:`vector`, in declaration
        order (-1 for a structural parameter, which the vector leaves out): the
        ``offsets`` the native configuration kernels read the vector with."""
        out, k = [], 0
        for d in self.declarations:
            if d.structural:
                out.append(-1.0)
                continue
            out.append(float(k))
            k += 1 if d.size is None else self._length(d)
        return np.array(out)

    def vector(self) -> np.ndarray:
        """Every non-structural element as a double, in :meth:`items` order: a Boolean as
        0 or 1, a string of ``choices`` as its index in them (-1 if it is none of them),
        any other string as 0 (its text stays with the FMU's strings)."""
        out = []
        for _, d, v in self.items():
            if d.structural:
                continue
            if d.kind == "string":
                out.append(float(list(d.choices).index(v)) if d.choices and v in d.choices else
                           (-1.0 if d.choices else 0.0))
            else:
                out.append(float(v))
        return np.array(out)

    def as_dict(self) -> dict[str, Any]:
        """Flat ``{fmi_name: value}`` of every element."""
        return {k: v for k, _, v in self.items()}

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v!r}" for k, v in self.as_dict().items())
        return f"{type(self).__name__}({body})"


def parse_settings(items) -> dict[str, str]:
    """``["ctrl.Kf=10", ...]`` -> ``{"ctrl.Kf": "10"}``; a one-line error on bad syntax
    (the ``--set`` of the command line; here, where it needs neither the core nor numba)."""
    out: dict[str, str] = {}
    for item in items or ():
        name, eq, value = item.partition("=")
        if not eq or not name.strip():
            raise ParameterError(f"--set {item!r}: expected comp.name=value")
        out[name.strip()] = value.strip()
    return out


def sizes_for(n: int, m: int = 1) -> dict[str, int]:
    """The size dictionary of an ``n``-joint arm with ``m`` constraints."""
    if n < 2:
        raise ParameterError(f"n = {n}: the arm needs at least 2 joints")
    return {"n": n, "m": m, "p": n - m}


def positive_int(v: int) -> str | None:
    return None if v > 0 else "must be > 0"


def seed_check(v: int) -> str | None:
    """A random seed: an FMI Integer (int32) that is not negative."""
    if v < 0:
        return "must be >= 0"
    return None if v <= 2**31 - 1 else "must be at most 2147483647 (an FMI Integer)"


def branch_check(v: float) -> str | None:
    return None if v in (-1.0, 1.0) else "must be +1 or -1"

