"""What a finished study says: ``summary.json``, ``report.md`` and the plots, computed from
``runs.csv`` alone (:mod:`experiments.study` writes it).

Per step:

* the share of runs ``ok``, ``unstable`` and ``failed``;
* the quantiles (50, 90, 99 % and the max) of each figure over the ``ok`` runs (numpy's
  linear interpolation between order statistics);
* for each figure, the varied parameters that move it most: Spearman's rank correlation
  over the ``ok`` runs (the Pearson correlation of the ranks, ties averaged), largest
  magnitude first;
* the stability prediction against the outcome: runs whose step exceeds the predicted
  limit of their parameter set, and how many of those, and of the others, were unstable.

And the worst runs (the three parameter sets of largest tracking error, of largest force
error and, with the reference, of largest error against it; up to five unstable and five
failed sets), each with the ``nnhfc run`` command that replays it exactly.
"""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import numpy as np

__all__ = ["summarize", "write_report", "spearman", "top_parameters", "rewrite", "KEY_FIGURES"]

#: the figures the quantiles, sensitivities and plots cover (those that vary between runs)
KEY_FIGURES = ("max_abs_e", "rms_e", "rms_lambda_err", "rms_lambda_err_measured", "max_abs_tau",
               "rms_tau", "W_norm_max", "V_norm_max", "max_abs_phi",
               "max_err_q1", "rms_err_q1", "max_err_lambda", "rms_err_lambda")
#: the figures whose largest values are "the worst runs"
WORST_BY = ("max_abs_e", "rms_lambda_err", "max_err_q1")
QUANTILES = (50, 90, 99)
#: the figures ``sensitivity.png`` plots, one row each (those present), and the panels a row
#: has: the parameters that move the figure most
SENSITIVITY_FIGURES = ("max_abs_e", "rms_lambda_err", "max_abs_tau", "max_err_q1")
SENSITIVITY_PANELS = 3
#: the unit of each figure, for the distributions' axes
FIGURE_UNITS = {"max_abs_e": "rad", "rms_e": "rad", "rms_lambda_err": "N",
                "rms_lambda_err_measured": "N", "max_abs_tau": "N m", "rms_tau": "N m",
                "W_norm_max": "norm (-)", "V_norm_max": "norm (-)", "max_abs_phi": "m",
                "max_err_q1": "rad", "rms_err_q1": "rad", "max_err_lambda": "N", "rms_err_lambda": "N"}


def top_parameters(summary, figure, n):
    """The ``n`` varied parameters that move ``figure`` most, as ``[(name, [rho per step])]``:
    ranked by the mean |Spearman rho| over the steps (a step where rho is undefined counts
    0), ties by name."""
    steps = summary["per_step"]
    rhos = {}
    for k, e in enumerate(steps):
        for d in e["sensitivity"].get(figure, []):
            rhos.setdefault(d["parameter"], [float("nan")] * len(steps))[k] = d["rho"]
    mean = {p: np.mean([0.0 if math.isnan(v) else abs(v) for v in vs]) for p, vs in rhos.items()}
    ranked = sorted(rhos, key=lambda p: (-mean[p], p))[:n]
    return [(p, rhos[p]) for p in ranked]


def spearman(x, y) -> float:
    """Spearman's rank correlation of ``x`` and ``y`` (NaN when either is constant)."""
    from scipy.stats import rankdata
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    rx, ry = rankdata(x), rankdata(y)
    return float(np.corrcoef(rx, ry)[0, 1])


def _numeric(values):
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def summarize(spec, rows, system_name, execution=None) -> dict:
    """The summary of a study's rows (``read_table``) as a JSON-ready dict."""
    from .study_spec import OUTCOMES
    from .study_table import replay_command

    figures = [f for f in KEY_FIGURES if any(r.get(f) is not None for r in rows)]
    params = [name for name in spec.varied if _numeric([r[name] for r in rows if r.get(name) is not None])]
    per_step = []
    for h in sorted({r["h"] for r in rows}):
        sel = [r for r in rows if r["h"] == h]
        ok = [r for r in sel if r["outcome"] == "ok"]
        counts = {o: sum(r["outcome"] == o for r in sel) for o in OUTCOMES}
        entry = {"h": h, "runs": len(sel), "counts": counts,
                 "shares": {o: c / len(sel) for o, c in counts.items()}, "quantiles": {},
                 "sensitivity": {}}
        for f in figures:
            vals = np.array([r[f] for r in ok if r.get(f) is not None], float)
            if vals.size:
                q = {f"p{p}": float(np.percentile(vals, p)) for p in QUANTILES}
                q["max"] = float(vals.max())
                entry["quantiles"][f] = q
                ranked = []
                for name in params:
                    pairs = [(r[name], r[f]) for r in ok if r.get(f) is not None]
                    rho = spearman(*zip(*pairs)) if len(pairs) >= 3 else float("nan")
                    if not math.isnan(rho):
                        ranked.append({"parameter": name, "rho": rho})
                ranked.sort(key=lambda d: -abs(d["rho"]))
                entry["sensitivity"][f] = ranked
        predicted = [r for r in sel if isinstance(r.get("predicted_limit_s"), float)]
        if predicted:
            over = [r for r in predicted if h >= r["predicted_limit_s"]]
            under = [r for r in predicted if h < r["predicted_limit_s"]]
            entry["prediction"] = {
                "predicted_unstable": len(over),
                "unstable_of_predicted_unstable": sum(r["outcome"] == "unstable" for r in over),
                "predicted_stable": len(under),
                "unstable_of_predicted_stable": sum(r["outcome"] == "unstable" for r in under)}
        per_step.append(entry)
    worst = []
    seen = set()

    def add(r, why):
        if r["run"] in seen:
            return
        seen.add(r["run"])
        values = {name: r[name] for name in spec.varied}
        for name, axis in zip(spec.varied, spec.axes):
            if axis.kind == "integers" and values[name] is not None:
                values[name] = int(values[name])
        worst.append({"run": r["run"], "h": r["h"], "outcome": r["outcome"], "why": why,
                      "values": values, "figures": {f: r.get(f) for f in figures},
                      "message": r["message"], "command": replay_command(spec, r, values)})

    def distinct(ranked, n):
        """The first run of each of the first ``n`` parameter sets in ``ranked``."""
        sets, out = set(), []
        for r in ranked:
            if (r["sample"], r["point"]) not in sets and len(out) < n:
                sets.add((r["sample"], r["point"]))
                out.append(r)
        return out

    for f in WORST_BY:
        ranked = sorted((r for r in rows if r["outcome"] == "ok" and r.get(f) is not None),
                        key=lambda r: (-r[f], r["run"]))
        for r in distinct(ranked, 3):
            add(r, f"largest {f} ({r[f]:.4g})")
    for o in ("unstable", "failed"):
        for r in distinct([r for r in rows if r["outcome"] == o], 5):
            add(r, o + (f" at t = {r['unstable_t']:.4g} s ({r['unstable_signal']})"
                        if o == "unstable" and r.get("unstable_t") is not None else ""))
    out = {"system": system_name, "spec": spec.as_dict(), "runs": len(rows),
           "parameter_sets": spec.n_sets(), "figures": figures, "parameters": params,
           "per_step": per_step, "worst": worst}
    if execution:
        ex = dict(execution)
        n = ex.get("runs_this_session") or 0
        if n and ex.get("wall_s"):
            ex["runs_per_s"] = n / ex["wall_s"]
            ex["mean_run_wall_s"] = ex["run_wall_s"] / n
            ex["mean_step_s"] = ex["step_s"] / n
            ex["mean_overhead_s"] = (ex["run_wall_s"] - ex["step_s"]) / n
        out["execution"] = ex
    return out


def _fmt(v):
    return "" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))


def report_markdown(summary, images, command="") -> str:
    """``report.md``: every number in it is read from ``summary``."""
    s = summary
    lines = [f"# Robustness study of {s['system']}", ""]
    if command:
        lines += [f"`{command}`", ""]
    spec = s["spec"]
    lines += [f"{s['runs']} runs: {s['parameter_sets']} parameter sets × {len(spec['steps'])} steps "
              f"({', '.join(f'{h * 1e3:g} ms' for h in spec['steps'])}), {spec['stop']:g} s each, "
              f"seed {spec['seed']}.", ""]
    if spec["vary"]:
        lines += ["| varied | distribution |", "|---|---|"]
        lines += [f"| `{k}` | {next(iter(v))} {next(iter(v.values()))} |" for k, v in spec["vary"].items()]
        lines.append("")
    if spec["set"]:
        lines += ["Fixed: " + ", ".join(f"`{k} = {v}`" for k, v in spec["set"].items()), ""]
    lines += ["## Outcomes", "", "| h (ms) | runs | ok | unstable | failed | predicted unstable "
              "(of them unstable) | predicted stable (of them unstable) |", "|---|---|---|---|---|---|---|"]
    for e in s["per_step"]:
        c, p = e["counts"], e.get("prediction")
        pred = (f"{p['predicted_unstable']} ({p['unstable_of_predicted_unstable']}) | "
                f"{p['predicted_stable']} ({p['unstable_of_predicted_stable']})") if p else " | "
        lines.append(f"| {e['h'] * 1e3:g} | {e['runs']} | {c['ok']} ({e['shares']['ok']:.0%}) | "
                     f"{c['unstable']} ({e['shares']['unstable']:.0%}) | "
                     f"{c['failed']} ({e['shares']['failed']:.0%}) | {pred} |")
    lines += ["", "## Figures of the ok runs", "",
              "Over the last half of each run, as `nnhfc run --json` computes them.", ""]
    for e in s["per_step"]:
        lines += [f"### h = {e['h'] * 1e3:g} ms", "", "| figure | 50 % | 90 % | 99 % | max | moved most by (Spearman ρ) |",
                  "|---|---|---|---|---|---|"]
        for f, q in e["quantiles"].items():
            sens = ", ".join(f"`{d['parameter']}` {d['rho']:+.2f}" for d in e["sensitivity"].get(f, [])[:3])
            lines.append(f"| {f} | {_fmt(q['p50'])} | {_fmt(q['p90'])} | {_fmt(q['p99'])} | "
                         f"{_fmt(q['max'])} | {sens} |")
        lines.append("")
    lines += ["## Worst runs", "", "Each command repeats its run exactly (the same figures, to the last bit).", ""]
    for w in s["worst"]:
        lines += [f"- run {w['run']} (h = {w['h'] * 1e3:g} ms, {w['outcome']}): {w['why']}"
                  + (f": {w['message']}" if w["outcome"] != "ok" and w["message"] else ""),
                  "", f"  `{w['command']}`", ""]
    if images:
        lines += ["## Plots", ""]
        lines += [f"![{name}]({Path(p).name})" for name, p in images.items()]
        lines.append("")
    ex = s.get("execution")
    if ex and ex.get("runs_per_s"):
        lines += ["## Execution", "",
                  f"{ex['runs_this_session']} runs on {ex['ran_on']} in {ex['wall_s']:.1f} s "
                  f"({ex['runs_per_s']:.3g} runs/s); per run {ex['mean_run_wall_s'] * 1e3:.1f} ms, "
                  f"of which stepping {ex['mean_step_s'] * 1e3:.1f} ms; FMU instances loaded "
                  f"{ex['loaded']}, reused {ex['reused']}.", ""]
    return "\n".join(lines)


def study_plots(summary, rows, out) -> dict:
    """The distributions per step, each figure against each varied parameter, and the
    outcome map of the grid axes (if any); ``{name: path}``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    from .plots import figure_label, parameter_label

    images = {}
    steps = [e["h"] for e in summary["per_step"]]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    figs = [f for f in summary["figures"] if any(r["outcome"] == "ok" and r.get(f) is not None for r in rows)]
    if figs:
        ncol = min(3, len(figs))
        nrow = math.ceil(len(figs) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 3.3 * nrow), squeeze=False)
        for ax, f in zip(axes.flat, figs):
            data = [[r[f] for r in rows if r["h"] == h and r["outcome"] == "ok" and r.get(f) is not None]
                    for h in steps]
            ax.boxplot([d if d else [np.nan] for d in data], whis=(0, 100))
            ax.set_xticks(range(1, len(steps) + 1), [f"{h * 1e3:g}" for h in steps])
            ax.set_xlabel("communication step h (ms)", fontsize=9)
            ax.set_title(textwrap.fill(figure_label(f, unit=False), 40), fontsize=9)
            ax.set_ylabel(FIGURE_UNITS.get(f, ""), fontsize=9)
            ax.tick_params(labelsize=8)
            ax.grid(True, axis="y", alpha=0.3)
        for ax in list(axes.flat)[len(figs):]:
            ax.axis("off")
        fig.suptitle(f"{summary['system']}: the figures of the ok runs at each step, over each run's "
                     "last half (box: 25-75 %, line: median, whiskers: min and max)", fontsize=10)
        fig.tight_layout()
        images["distributions"] = out / "distributions.png"
        fig.savefig(images["distributions"], dpi=90)
        plt.close(fig)
    params = summary["parameters"]
    shown = [f for f in SENSITIVITY_FIGURES if f in figs]
    if params and shown:
        # each figure against the parameters that move it most (largest mean |rho| over the
        # steps); the others are in report.md's table
        ncol = min(SENSITIVITY_PANELS, len(params))
        fig, axes = plt.subplots(len(shown), ncol, figsize=(4.2 * ncol, 3.3 * len(shown)),
                                 squeeze=False)
        import matplotlib.transforms as mtransforms
        for i, f in enumerate(shown):
            for j, (p, rhos) in enumerate(top_parameters(summary, f, ncol)):
                ax = axes[i][j]
                top = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
                for k, h in enumerate(steps):
                    pts = [(r[p], r[f]) for r in rows if r["h"] == h and r["outcome"] == "ok"
                           and r.get(f) is not None]
                    if pts:
                        x, y = zip(*pts)
                        ax.plot(x, y, "o", ms=3.5, alpha=0.8, color=colors[k % len(colors)],
                                label=f"ok, h = {h * 1e3:g} ms")
                lo, hi = ax.get_ylim()            # headroom: the × band above the data
                ax.set_ylim(lo, hi + 0.22 * (hi - lo))
                for k, h in enumerate(steps):
                    bad = [r[p] for r in rows if r["h"] == h and r["outcome"] != "ok"]
                    if bad:
                        ax.plot(bad, [0.96 - 0.05 * k] * len(bad), "x", ms=5, transform=top,
                                color=colors[k % len(colors)], label=f"not ok, h = {h * 1e3:g} ms")
                ax.set_xlabel(parameter_label(p), fontsize=8)
                ax.set_ylabel(figure_label(f), fontsize=8)
                rho = " ".join(f"{v:+.2f}" for v in rhos)
                ax.set_title(f"Spearman ρ {rho}", fontsize=8)
                ax.tick_params(labelsize=7)
                ax.grid(True, alpha=0.3)
            for ax in axes[i][len(top_parameters(summary, f, ncol)):]:
                ax.axis("off")
        legend = {}                                  # every panel's entries, once each
        for ax in axes.flat:
            for handle, label in zip(*ax.get_legend_handles_labels()):
                legend.setdefault(label, handle)
        labels = sorted(legend, key=lambda s: (s.startswith("not"), float(s.split("= ")[1].split()[0])))
        if labels:
            fig.legend([legend[k] for k in labels], labels, loc="lower center", ncol=len(labels),
                       fontsize=8, frameon=False)
        fig.suptitle(f"{summary['system']}: each figure against the {ncol} varied parameters that move "
                     f"it most (ρ at h = {', '.join(f'{h * 1e3:g}' for h in steps)} ms; × at the top: "
                     "runs not ok; all parameters: report.md)", fontsize=10)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
        images["sensitivity"] = out / "sensitivity.png"
        fig.savefig(images["sensitivity"], dpi=90)
        plt.close(fig)
    grid = [a for a in summary["spec"]["vary"].items() if "values" in a[1]]
    if grid:
        names = [g[0] for g in grid[:2]]
        vals = [g[1]["values"] for g in grid[:2]]
        fig, axes = plt.subplots(1, len(steps), figsize=(3.6 * len(steps), 3.2), squeeze=False)
        for ax, h in zip(axes[0], steps):
            sel = [r for r in rows if r["h"] == h]
            if len(names) == 1:
                share = [np.mean([r["outcome"] == "ok" for r in sel if r[names[0]] == v] or [np.nan])
                         for v in vals[0]]
                ax.bar(range(len(vals[0])), share, color="tab:green")
                ax.set_xticks(range(len(vals[0])), [str(v) for v in vals[0]], fontsize=7)
                ax.set_xlabel(names[0], fontsize=8)
                ax.set_ylim(0, 1)
            else:
                m = np.full((len(vals[1]), len(vals[0])), np.nan)
                for a, va in enumerate(vals[0]):
                    for b, vb in enumerate(vals[1]):
                        cell = [r["outcome"] == "ok" for r in sel if r[names[0]] == va and r[names[1]] == vb]
                        if cell:
                            m[b, a] = np.mean(cell)
                im = ax.imshow(m, origin="lower", vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
                ax.set_xticks(range(len(vals[0])), [str(v) for v in vals[0]], fontsize=7)
                ax.set_yticks(range(len(vals[1])), [str(v) for v in vals[1]], fontsize=7)
                ax.set_xlabel(names[0], fontsize=8)
                ax.set_ylabel(names[1], fontsize=8)
                fig.colorbar(im, ax=ax, shrink=0.8)
            ax.set_title(f"share ok, h = {h * 1e3:g} ms", fontsize=9)
        fig.tight_layout()
        images["outcome_map"] = out / "outcome_map.png"
        fig.savefig(images["outcome_map"], dpi=90)
        plt.close(fig)
    return images


def write_report(spec, table_path, out, system_name, execution=None, command="") -> dict:
    """Read ``runs.csv``, write ``summary.json``, ``report.md`` and the plots into ``out``;
    returns the summary."""
    from .study_table import read_table
    rows = read_table(table_path)
    summary = summarize(spec, rows, system_name, execution)
    images = study_plots(summary, rows, out)
    summary["plots"] = {k: str(Path(v).name) for k, v in images.items()}
    (Path(out) / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    (Path(out) / "report.md").write_text(report_markdown(summary, images, command))
    return summary


def rewrite(spec_path, out) -> dict:
    """Write ``summary.json``, ``report.md`` and the plots of the finished study in ``out``
    again, from its ``runs.csv`` (not touched), with the execution figures and the command
    its ``summary.json`` and ``report.md`` recorded: after a change to the report or the
    plots. ``spec_path`` is the study's spec file; it must describe the study in ``out``
    (:class:`ValueError` otherwise). Returns the new summary."""
    from .study_spec import load_spec
    out = Path(out)
    old = json.loads((out / "summary.json").read_text())
    spec = load_spec(spec_path, old["spec"]["system"])
    if json.loads(json.dumps(spec.as_dict())) != old["spec"]:
        raise ValueError(f"{spec_path} is not the spec of the study in {out}")
    ex = old.get("execution")
    keep = ("loaded", "reused", "step_s", "run_wall_s", "workers", "wall_s", "runs_this_session", "ran_on")
    execution = {k: ex[k] for k in keep if k in ex} if ex else None
    lines = (out / "report.md").read_text().splitlines()
    command = lines[2].strip("`") if len(lines) > 2 and lines[2].startswith("`nnhfc") else ""
    return write_report(spec, out / "runs.csv", out, old["system"], execution, command)


if __name__ == "__main__":    # python -m experiments.study_report SPEC.toml DIR: report and plots again
    import sys
    if len(sys.argv) != 3:
        sys.exit("usage: python -m experiments.study_report SPEC.toml DIR (a finished study's folder)")
    rewrite(sys.argv[1], sys.argv[2])
    print(f"wrote {Path(sys.argv[2]) / 'summary.json'}, {Path(sys.argv[2]) / 'report.md'} and the plots")
