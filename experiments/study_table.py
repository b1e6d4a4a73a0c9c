"""A study's table on disk (``DIR/runs.csv``): the rows as they arrive, read back, and the
command that repeats one run (:mod:`experiments.study` has the whole story)."""

from __future__ import annotations

import csv
import itertools
import json
import os
from pathlib import Path

from .study_spec import OUTCOMES, SpecError, StudySpec

__all__ = ["RunTable", "read_table", "replay_command"]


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
