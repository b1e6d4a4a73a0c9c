"""Communication-step sweeps: error against the reference, observed order, stability limits.

``nnhfc sweep`` runs the co-simulation of one SSP variant at every step of a
list (in parallel local processes), compares each with the monolithic
reference of the same system on a common grid (every ``max(steps)``
seconds), and reports:

* max and rms error over time of ``q1`` and of ``lambda_true``;
* the observed order between successive steps, ``log(err2/err1) / log(h2/h1)``;
* a Richardson estimate of each run's error from its neighbour alone
  (first order assumed: ``|q_h - q_2h| / (r - 1)`` for ratio ``r``), to set
  beside the true error;
* which runs were unstable (diverged, or lost contact: :func:`contact_lost`), and the largest stable step, found by bisection
  between the largest stable and the smallest unstable step (the list is
  extended by doubling when every step was stable);
* the stability limit predicted by :mod:`experiments.stability`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .parallel import Shipped, dask_client, interrupted, local_path, pool_map, process_pool, stop_pool, worker_count

__all__ = ["DEFAULT_STEPS", "scenario_from_system", "run_step", "sweep", "stability_map",
           "observed_limit"]

DEFAULT_STEPS = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2)


def scenario_from_system(path, variant=None, settings=None):
    """The :class:`~experiments.scenarios.Scenario` an SSP variant describes, and whether
    its sensing is ideal (``plant.lambda_true`` feeds ``ctrl.lambda``)."""
    from ssp.ssd import open_system

    with open_system(path, variant) as ssd:
        return scenario_of(ssd, settings)


def bound_parameters(ssd):
    """The core's parameter sets of an open system's ``plant`` and ``ctrl`` with the SSD's
    bindings applied, and whether its sensing is ideal (``plant.lambda_true`` feeds
    ``ctrl.lambda``). A :class:`ParameterError` for a system without the arm's joints."""
    from fmu_controller.law import ControllerParameters
    from plant_models.plant import PlantParameters

    conns = ssd.system.connections
    n = sum(1 for c in conns if c.endElement == "plant" and c.endConnector.startswith("tau["))
    ideal = any(c.startElement == "plant" and c.startConnector.startswith("lambda_true")
                and c.endElement == "ctrl" for c in conns)
    sets = {"plant": PlantParameters(n), "ctrl": ControllerParameters(n)}
    _apply(sets, [(c, v, p.value) for c, v, p in ssd.parameter_values()])
    return sets, ideal


def _apply(sets, values):
    """Set ``(component, name, value)``s on ``sets``, skipping the adapters' own variables
    (``max_substep``, which no parameter set declares) and other components."""
    from plant_models.parameters import ParameterError
    for comp, var, value in values:
        if comp in sets:
            try:
                sets[comp].set(var, value)
            except ParameterError:
                pass                       # an FMU-only variable (max_substep, ...)


def check_settings(path, variant=None, settings=None):
    """Refuse, in one line and before anything runs or is written, ``--set`` values that the
    FMUs would refuse at initialization: an unknown name (with the near one), a value out
    of range, a start point off the surface (the rules of their :class:`ParameterSet` and
    of the plant's initial state). A system that is not the project's arm is not checked
    here (its FMUs check it)."""
    from fmu_runtime.slave import ADAPTER_CHECKS
    from plant_models.parameters import ParameterError
    from plant_models.plant import ConstrainedArmPlant
    from ssp.ssd import open_system

    with open_system(path, variant) as ssd:
        try:
            sc, _ = scenario_of(ssd, {})
        except ParameterError:
            return
        for key, value in (settings or {}).items():
            comp, _, var = key.partition(".")
            if comp in ("plant", "ctrl") and var not in ADAPTER_CHECKS:
                sc.set(key, value)
        sc.plant.validate()
        sc.ctrl.validate()
        ConstrainedArmPlant(sc.plant).initial_state()


def scenario_of(ssd, settings):
    """The :class:`~experiments.scenarios.Scenario` of an open system with ``settings`` applied,
    and whether it senses ideally."""
    from .scenarios import Scenario

    sets, ideal = bound_parameters(ssd)
    _apply(sets, [tuple(k.split(".", 1)) + (v,) for k, v in (settings or {}).items()])
    if ideal:
        sets["plant"].set("sensor_tau", 0.0)
    sc = Scenario(ssd.system.name, sets["plant"], sets["ctrl"],
                  stop_time=ssd.defaultExperiment.stopTime or 20.0, step=ssd.system.stepSize or 1e-3)
    return sc, ideal


def run_step(args):
    """One co-simulation (a process-pool task). Returns a plain dict; a run that fails
    after it started is ``diverged``, one that cannot start raises its :class:`SetupError`."""
    path, variant, settings, h, stop, every, options = args
    path = local_path(path)
    from cosim.master import MasterError, SetupError
    from experiments.runs import stream_system
    t0 = time.perf_counter()
    N = int(round(stop / h))
    out = {"h": h, "stop": N * h, "diverged": False, "message": "", "wall_s": 0.0}
    # streamed: the points on the grid and the contact watch, in memory that does not grow
    # with the run (the same values as run_system's whole table gave: on_grid, contact_lost)
    contact = ContactWatch()
    grid = GridRows(h, every) if every else None
    try:
        stream_system(path, variant, settings, step=h, stop=N * h,
                      sinks=[contact] + ([grid] if grid is not None else []), **options)
    except SetupError:
        raise                    # the system cannot start at any step: not an instability
    except MasterError as exc:
        out.update(diverged=True, message=str(exc))
        out["wall_s"] = time.perf_counter() - t0
        return out
    out["wall_s"] = time.perf_counter() - t0
    if contact.loss:
        out.update(diverged=True, message=contact.loss["message"])
        return out
    if grid is not None:
        out.update(grid.result())
    return out


def contact_lost(res, factor=4.0):
    """Why a finished run counts as unstable, or ``""`` (the text of :func:`contact_loss`)."""
    loss = contact_loss(res, factor)
    return loss["message"] if loss else ""


def contact_loss(res, factor=4.0):
    """Where a finished run counts as unstable (``time``, ``signal``, ``value``, ``message``),
    or None.

    Beyond the linear loop's limit the force oscillation grows until the tip
    leaves the surface; a compliant wall then bounces in a bounded limit
    cycle that no divergence detector sees. A run is unstable when, in its
    last half, the contact force leaves ``(0, factor * lambda_d)``.
    """
    names = [n for n in res.names if n.startswith("plant.lambda_true[")]
    if not names or "ctrl.lambda_d[1]" not in res:
        return None
    half = res.time >= 0.5 * res.time[-1]
    lam, lam_d = res[names[0]][half], res["ctrl.lambda_d[1]"][half]
    k = int(np.argmax((lam <= 0) | (lam >= factor * lam_d)))
    if lam[k] <= 0 or lam[k] >= factor * lam_d[k]:
        t = float(res.time[half][k])
        return {"time": t, "signal": names[0], "value": float(lam[k]),
                "message": (f"unstable: contact force {lam[k]:.4g} N at t = {t:.6g} s "
                            f"outside (0, {factor:g} lambda_d) in the last half")}
    return None


class ContactWatch:
    """:func:`contact_loss` of a run whose rows arrive in blocks (a
    :class:`~cosim.observers.Recorder`'s sink): the first point of the last half where the
    contact force leaves ``(0, factor * lambda_d)``, the same as :func:`contact_loss` of the
    whole table; :attr:`loss` is that dict, or None."""

    def __init__(self, factor=4.0):
        self.factor = factor
        self.loss = None
        self.cols = None

    def begin(self, names, master):
        lam = [i for i, n in enumerate(names) if n.startswith("plant.lambda_true[")]
        if lam and "ctrl.lambda_d[1]" in names:
            self.cols = (lam[0], names.index("ctrl.lambda_d[1]"), names[lam[0]])
        self.half = 0.5 * (master.t0 + master.n_steps * master.h)

    def write(self, rows, first):
        if self.cols is None or self.loss is not None:
            return
        j_lam, j_d, name = self.cols
        block = rows[rows[:, 0] >= self.half]
        lam, lam_d = block[:, j_lam], block[:, j_d]
        bad = (lam <= 0) | (lam >= self.factor * lam_d)
        if bad.any():
            k = int(np.argmax(bad))
            t = float(block[k, 0])
            self.loss = {"time": t, "signal": name, "value": float(lam[k]),
                         "message": (f"unstable: contact force {lam[k]:.4g} N at t = {t:.6g} s "
                                     f"outside (0, {self.factor:g} lambda_d) in the last half")}


class GridRows:
    """:func:`on_grid` of a run whose rows arrive in blocks: the points ``k`` with
    ``k % round(every / h) == 0`` (a few per second of the run, whatever its step)."""

    def __init__(self, h, every):
        self.stride = int(round(every / h))
        self.parts = {"time": [], "q1": [], "lambda": []}

    def begin(self, names, master):
        self.q = [i for i, n in enumerate(names) if n.startswith("plant.q[")]
        self.lam = [i for i, n in enumerate(names) if n.startswith("plant.lambda_true[")]

    def write(self, rows, first):
        k = np.arange(first, first + len(rows))
        kept = rows[k % self.stride == 0]
        self.parts["time"].append(kept[:, 0])
        self.parts["q1"].append(kept[:, self.q])
        self.parts["lambda"].append(kept[:, self.lam])

    def result(self):
        return {k: np.concatenate(v) for k, v in self.parts.items()}


def on_grid(res, h, every):
    """A run's ``time``, free coordinates' ``q1`` (all of ``plant.q``; cut to ``p`` by
    :func:`grid_errors`) and ``lambda`` (``plant.lambda_true``) every ``every`` seconds."""
    stride = int(round(every / h))
    sel = slice(0, None, stride)
    return {"time": res.time[sel],
            "q1": np.column_stack([res[n] for n in res.names if n.startswith("plant.q[")])[sel],
            "lambda": np.column_stack([res[n] for n in res.names
                                       if n.startswith("plant.lambda_true[")])[sel]}


def grid_errors(run, ref):
    """Max and rms over the common grid of ``q1 - q1_ref`` (the reference's ``p`` free
    coordinates) and of ``lambda_true - lambda_ref``; ``run`` and ``ref`` as :func:`on_grid`."""
    p = ref["q1"].shape[1]
    k = min(len(run["time"]), len(ref["time"]))
    dq = run["q1"][:k, :p] - ref["q1"][:k]
    dl = run["lambda"][:k] - ref["lambda"][:k]
    return {"max_err_q1": float(np.max(np.abs(dq))), "rms_err_q1": float(np.sqrt(np.mean(dq ** 2))),
            "max_err_lambda": float(np.max(np.abs(dl))),
            "rms_err_lambda": float(np.sqrt(np.mean(dl ** 2)))}


def common_grid(steps, T, what="--steps"):
    """The grid errors against the reference are measured on: every least common multiple
    of ``steps`` (whole nanoseconds), which must each divide ``T`` and not exceed it."""
    ns = [int(round(h * 1e9)) for h in steps]
    if any(abs(n - h * 1e9) > 1e-3 * h * 1e9 for n, h in zip(ns, steps)):
        raise ValueError(f"{what} {list(steps)}: steps must be whole nanoseconds")
    for h in steps:
        if abs(T / h - round(T / h)) > 1e-6:
            raise ValueError(f"{what}: step {h:g} s does not divide the stop time {T:g} s")
    every = math.lcm(*ns) * 1e-9
    if every > T:
        raise ValueError(f"{what}: the steps' common multiple {every:g} s exceeds the stop time {T:g} s")
    return every


def check_reference_fits(scenario, every):
    """A ValueError, before anything runs, where the reference the steps are compared with
    (on the grid ``every``, of ``scenario.stop_time``) would not fit in memory
    (:func:`experiments.reference.reference_size`): the step runs stream, but they keep
    q1 on that grid too, and the reference, refused in its worker, came only after them."""
    from cosim.results import MAX_TABLE_BYTES, size_text

    from .reference import reference_size

    rows, columns, need = reference_size(scenario, every)
    if need > MAX_TABLE_BYTES:
        raise ValueError(f"--stop {scenario.stop_time:g}: the reference on the {every:g} s grid the "
                         f"steps are compared on would hold {rows} samples of {columns} values, "
                         f"{size_text(need)} (at most {size_text(MAX_TABLE_BYTES)}); a shorter stop")


def reference_task(args):
    """The monolithic reference of ``(scenario, every)`` on the grid ``every``, as plain data."""
    scenario, every = args
    from .reference import simulate_reference
    res = simulate_reference(scenario, output_interval=every)
    q1 = res.family("q")[:, :scenario.plant.sizes["p"]]
    return {"time": res.time, "q1": q1, "lambda": res.family("lambda_true")}


def observed_limit(path, variant, settings, h_stable, h_unstable, stop_stab, client=None,
                   rel=0.03, max_doublings=5, options=None):
    """Bisection (in log h) between a stable and an unstable step, by short runs
    from the operating point (:func:`at_operating_point`).

    Returns ``(h_stable, h_unstable)`` after narrowing to ``rel``; ``h_unstable``
    is ``inf`` when no unstable step was found up to ``h_stable * 2**max_doublings``.
    """
    return _searched(path, variant, settings, stop_stab, options, client,
                     lambda unstable: _bisect(unstable, h_stable, h_unstable, rel, max_doublings))


def _searched(path, variant, settings, stop_stab, options, client, search):
    """``search(unstable)``, where ``unstable(h)`` says whether the system diverges in a run
    of ``stop_stab`` seconds at step ``h`` from the operating point, run in a worker of
    ``client`` (a Dask client or a pool), else of a pool of one made here, ended at once on
    an interrupt (:func:`~experiments.parallel.stop_pool`) and shut down after."""
    options = dict(options or {})
    settings = at_operating_point(local_path(path), variant, settings)
    pool = client if client is not None else process_pool(1)

    def unstable(h):
        job = (path, variant, settings, h, math.ceil(stop_stab / h) * h, None, options)
        return pool.submit(run_step, job).result()["diverged"]

    try:
        found = search(unstable)
    except BaseException:
        if client is None:
            stop_pool(pool)
        raise
    if client is None:
        pool.shutdown()
    return found


def _bisect(unstable, h_stable, h_unstable, rel, max_doublings):
    if h_unstable is None or math.isinf(h_unstable):
        h = h_stable
        for _ in range(max_doublings):
            h *= 2
            if unstable(h):
                h_unstable = h
                break
            h_stable = h
        else:
            return h_stable, math.inf
    while h_unstable / h_stable > 1 + rel:
        mid = math.sqrt(h_stable * h_unstable)
        if unstable(mid):
            h_unstable = mid
        else:
            h_stable = mid
    return h_stable, h_unstable


def sweep(path, variant=None, settings=None, steps=DEFAULT_STEPS, stop=None, workers=None,
          stop_stability=5.0, bisect=True, progress=True, dask=None, **options):
    """The whole sweep; returns a JSON-ready dict (see the module docstring).

    ``dask``: the address of a dask.distributed scheduler (or a ``Client``);
    the SSP then travels with every task, so workers need no shared files.
    """
    from .stability import force_loop_for, stability_limit

    steps = sorted(float(h) for h in steps)
    if not steps or steps[0] <= 0:
        raise ValueError(f"--steps {steps}: every step must be > 0")
    settings = dict(settings or {})
    scenario, ideal = scenario_from_system(path, variant, settings)
    T = float(stop if stop is not None else scenario.stop_time)
    every = common_grid(steps, T, "--steps")
    scenario.stop_time = T
    check_reference_fits(scenario, every)
    workers = worker_count(workers)
    t0 = time.perf_counter()
    client = dask_client(dask) if dask is not None else None
    where = Shipped(path) if client is not None else str(path)
    jobs = [(where, variant, settings, h, T, every, options) for h in steps]
    finished = [None] * len(jobs)
    ref_future = None
    try:
        if client is not None:
            ref_future = client.submit(reference_task, (scenario, every), pure=False)
            runs = pool_map(run_step, jobs, workers, progress, client=client, results=finished)
            ref = ref_future.result()
        else:
            refpool = process_pool(1)
            try:
                ref_future = refpool.submit(reference_task, (scenario, every))
                runs = pool_map(run_step, jobs, max(1, workers - 1) if workers > 1 else 1, progress,
                                 results=finished)
                ref = ref_future.result()
            except BaseException:
                stop_pool(refpool)
                raise
            refpool.shutdown()
    except BaseException as exc:
        if interrupted(exc):        # the steps run so far, against the reference if it is done
            done = ref_future is not None and ref_future.done() and not ref_future.cancelled()
            ref = ref_future.result() if done and ref_future.exception() is None else None
            exc.sweep_rows = step_rows([r for r in finished if r is not None], ref)
            exc.sweep_steps = len(steps)
        raise
    rows = step_rows(runs, ref)
    stable = [r["h"] for r in rows if not r["diverged"]]
    unstable = [r["h"] for r in rows if r["diverged"]]
    loop = force_loop_for(scenario, ideal, delay=options.get("loops") == "delay")
    predicted = stability_limit(loop)
    result = {
        "system": scenario.name, "variant": variant, "settings": settings, "stop": T,
        "compare_every": every, "ideal_sensing": ideal, "loops": options.get("loops", "solve"),
        "steps": rows,
        "predicted_limit": predicted,
        "force_loop": {"Kf": loop.Kf, "contact": loop.contact, "sensor_tau": loop.sensor_tau,
                       "k_env": loop.k_env, "d_env": loop.d_env, "m_n": loop.m_n, "delay": loop.delay},
    }
    orders = [r.get("order_q1") for r in rows if r.get("order_q1") is not None]
    result["observed_order_q1"] = orders
    if bisect and stable:
        first_bad = min((h for h in unstable if h > max(stable)), default=math.inf)
        try:
            lo, hi = observed_limit(where, variant, settings, max(stable), first_bad, stop_stability,
                                    client=client, options=options)
        except BaseException as exc:
            if interrupted(exc):          # every step is run: the whole table is kept
                exc.sweep_rows, exc.sweep_steps = rows, len(steps)
            raise
        result["observed_limit"] = {"stable": lo, "unstable": hi}
    elif not stable:
        result["observed_limit"] = {"stable": 0.0, "unstable": steps[0]}
    result["wall_s"] = time.perf_counter() - t0
    result["ran_on"] = f"dask {client.scheduler.address}" if client is not None else f"{workers} local processes"
    result["_runs"] = runs
    return result


def step_rows(runs, ref):
    """The sweep's table: a row per run of ``runs`` (in the order of their steps) with its
    errors against the reference ``ref`` (:func:`reference_task`; None: no errors), the
    observed order between a step and the one before it, the Richardson estimate."""
    rows = []
    p = ref["q1"].shape[1] if ref is not None else None
    for r in runs:
        row = {"h": r["h"], "diverged": r["diverged"], "message": r["message"], "wall_s": r["wall_s"]}
        if not r["diverged"] and p is not None:
            r["q1"] = r["q1"][:, :p]          # the free coordinates
            row.update(grid_errors(r, ref))
        rows.append(row)
    if p is None:
        return rows
    for a, b, ra, rb in zip(rows, rows[1:], runs, runs[1:]):
        if a["diverged"] or b["diverged"]:
            continue
        ratio = b["h"] / a["h"]
        for key in ("max_err_q1", "max_err_lambda"):
            if a[key] > 0 and b[key] > 0:
                b[f"order_{key[8:]}"] = math.log(b[key] / a[key]) / math.log(ratio)
        k = min(len(ra["q1"]), len(rb["q1"]))
        a["richardson_err_q1"] = float(np.max(np.abs(ra["q1"][:k] - rb["q1"][:k])) / (ratio - 1))
    return rows


def stability_map(path, variant, settings, name, values, h_start, stop_stability=3.0, workers=None,
                  **options):
    """Largest stable step against parameter ``name`` (``ctrl.Kf``, ``plant.k_env``), observed and predicted.

    One bisection per value, the values in parallel (each bisection drives a
    process of its own).
    """
    from concurrent.futures import ThreadPoolExecutor

    from .stability import force_loop_for, stability_limit
    workers = worker_count(workers)

    def point(v):
        extra = {name: str(v)}
        if name == "plant.k_env" and "plant.d_env" not in settings:
            # keep the wall's damping ratio: d_e = 100 N s/m at k_e = 1e4 N/m (benchmark.md)
            extra["plant.d_env"] = repr(100.0 * math.sqrt(float(v) / 1e4))
        return {**settings, **extra}

    def limit(v):
        return find_limit(path, variant, point(v), h_start, stop_stability, options)

    with ThreadPoolExecutor(max_workers=workers) as threads:
        limits = list(threads.map(limit, values))
    rows = []
    for v, (lo, hi) in zip(values, limits):
        sc, ideal = scenario_from_system(path, variant, point(v))
        pred = stability_limit(force_loop_for(sc, ideal, delay=options.get("loops") == "delay"))
        rows.append({"value": v, "observed_stable": lo, "observed_unstable": hi, "predicted": pred})
    return {"parameter": name, "rows": rows}


def at_operating_point(path, variant, settings):
    """``settings`` with the force sensor starting at ``lambda_d`` (unless set).

    Stability is a property of the loop about its operating point. Started from
    ``lambda_m = 0`` the controller first pushes with ``(1 + K_f) lambda_d``;
    on the compliant wall that slam makes the tip bounce off at steps well
    inside the linear limit (measured: unstable from 11 ms with the slam,
    stable to 28.9 ms without, predicted 27.3 ms).
    """
    if any(k.startswith("plant.lambda_start") for k in settings):
        return dict(settings)
    sc, _ = scenario_from_system(path, variant, settings)
    return {**settings, "plant.lambda_start": repr(float(sc.ctrl.lambda_d[0]))}


def find_limit(path, variant, settings, h_start, stop_stability, options, h_min=1e-5):
    """``(h_stable, h_unstable)`` around the stability limit, starting the search at ``h_start``:
    halving down to a stable step where ``h_start`` is unstable (``(0, 2 h)`` below
    ``h_min``), else doubling up to an unstable one, then :func:`_bisect` to 3 %.

    Runs start at the operating point (:func:`at_operating_point`).
    """
    def search(unstable):
        h = h_start
        if unstable(h):
            while True:
                h /= 2
                if h < h_min:
                    return 0.0, 2 * h
                if not unstable(h):
                    return _bisect(unstable, h, 2 * h, 0.03, 0)
        return _bisect(unstable, h, None, 0.03, 5)

    return _searched(path, variant, settings, stop_stability, options, None, search)


def history_run(path, variant, settings, h, stop, options):
    """One run for the time-history plot, as plain data for a pool: streamed, its rows
    thinned (:class:`~experiments.thinned.ThinnedRows`, at most 2 x
    :data:`~experiments.thinned.PLOT_ROWS` of them), so that its memory does not grow with
    ``stop``. A run of at most that many points is kept whole (the default, 20 s at 1 ms)."""
    from experiments.runs import stream_system

    from .thinned import PLOT_ROWS, ThinnedRows
    rows = ThinnedRows(PLOT_ROWS, every_column=True)
    meta, _ = stream_system(path, variant, settings, step=h, stop=stop, sinks=[rows], **options)
    res = rows.results(meta)
    return res.names, res.data, dict(res.meta, stride=rows.stride)
