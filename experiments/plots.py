"""The figures people look at (matplotlib, PNG). Every axis has units, every plot a legend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["comparison_plots", "sweep_plots", "history_plot", "run_plot", "figure_label",
           "parameter_label", "plain_log_ticks", "FIGURES", "PARAMETERS"]

STYLE = {"nn": ("C0", "-"), "learning_off": ("C3", "--"), "computed_torque": ("C2", ":")}

#: the figures of ``nnhfc run --json`` (and of a study's table): (words, unit)
FIGURES = {
    "max_abs_e": ("peak tracking error max|q1d - q1|", "rad"),
    "rms_e": ("rms tracking error q1d - q1", "rad"),
    "rms_lambda_err": ("rms force error lambda_d - lambda_true", "N"),
    "rms_lambda_err_measured": ("rms force error lambda_d - lambda (sensor)", "N"),
    "max_abs_tau": ("peak joint torque max|tau|", "N m"),
    "rms_tau": ("rms joint torque", "N m"),
    "W_norm_max": ("largest ||W||_F (output weights)", "-"),
    "V_norm_max": ("largest ||V||_F (hidden weights)", "-"),
    "W_norm_final": ("final ||W||_F (output weights)", "-"),
    "V_norm_final": ("final ||V||_F (hidden weights)", "-"),
    "max_abs_phi": ("peak distance from the surface max|phi|", "m"),
    "max_err_q1": ("peak error in q1 against the reference", "rad"),
    "rms_err_q1": ("rms error in q1 against the reference", "rad"),
    "max_err_lambda": ("peak force error against the reference", "N"),
    "rms_err_lambda": ("rms force error against the reference", "N"),
}
#: the FMUs' parameters a study or a map varies (names without ``ctrl.``/``plant.`` and
#: without the index): (words, unit)
PARAMETERS = {
    "m": ("tip mass", "kg"), "a": ("link length", "m"), "g": ("gravity", "m/s²"),
    "Fv": ("viscous friction F_v", "N m s/rad"), "Fc": ("Coulomb friction F_c", "N m"),
    "Fc_eps": ("Coulomb smoothing", "rad/s"),
    "k_env": ("wall stiffness k_e", "N/m"), "d_env": ("wall damping d_e", "N s/m"),
    "sensor_tau": ("force-sensor time constant T_s", "s"),
    "wall_x": ("wall position", "m"), "q1_start": ("initial q1", "rad"),
    "weight_seed": ("seed of V(0)", "integer"),
    "Kf": ("force gain K_f", "-"), "KI": ("integral force gain K_I", "1/s"),
    "Kv": ("velocity gain K_v", "N m s/rad"), "Lambda": ("filter gain Lambda", "1/s"),
    "F_gain": ("tuning gain F", "-"), "G_gain": ("tuning gain G", "-"),
    "kappa": ("e-modification gain kappa", "-"), "Kz": ("robust gain K_z", "-"),
    "ZB": ("weight bound Z_B", "-"), "lambda_d": ("desired force lambda_d", "N"),
}


def figure_label(name: str, unit=True) -> str:
    """``"peak tracking error max|q1d - q1| (rad)"`` for ``max_abs_e``; unknown names as they are."""
    words, u = FIGURES.get(name, (name, ""))
    return f"{words} ({u})" if unit and u else words


def parameter_label(name: str) -> str:
    """``"tip mass, plant.m[1] (kg)"`` for ``plant.m[1]``: words, the name to ``--set``, the unit."""
    base = name.split(".", 1)[-1].split("[", 1)[0]
    if base not in PARAMETERS:
        return name
    words, unit = PARAMETERS[base]
    return f"{words}, {name} ({unit})"


def _plain(v, _pos=None):
    """A tick value as a person writes it: 0.5, 2, 20, 3000, 1e+05 (no "2×10⁰")."""
    if not np.isfinite(v) or v <= 0:
        return ""
    return f"{v:g}"


def _plain_minor(v, pos=None, marks=(2, 5)):
    """The minor ticks ``marks`` of each decade labelled (2, 5, 20, 50, …), the others blank."""
    if not np.isfinite(v) or v <= 0:
        return ""
    mant = v / 10 ** np.floor(np.log10(v) + 1e-9)
    return _plain(v) if any(abs(mant - k) < 1e-6 for k in marks) else ""


def plain_log_ticks(ax, which="xy"):
    """Log axes with ticks labelled 0.5, 1, 2, 5, 10 … instead of matplotlib's 2×10⁰ (and
    3 too on an axis that spans less than a decade). Call it after plotting."""
    from functools import partial

    from matplotlib.ticker import FuncFormatter
    for name in which:
        axis = ax.xaxis if name == "x" else ax.yaxis
        lo, hi = ax.get_xlim() if name == "x" else ax.get_ylim()
        short = lo > 0 and hi / lo < 10
        axis.set_major_formatter(FuncFormatter(_plain))
        axis.set_minor_formatter(FuncFormatter(partial(_plain_minor, marks=(2, 3, 5) if short else (2, 5))))


def _legend_below(ax, ncol=2, **kw):
    """The legend under the axes and their x label, outside the data (``_save`` keeps it in
    the picture): 0.6 inch below the axes, whatever their height."""
    height = ax.get_position().height * ax.figure.get_figheight()
    return ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.6 / height), ncol=ncol, fontsize=8,
                     frameon=False, **kw)


def _legend_right(ax, **kw):
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, **kw)


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")     # the legends outside the axes too
    plt.close(fig)
    return path


def comparison_plots(runs: dict, labels: dict, out: Path, title: str, plant=None) -> dict:
    """Tracking error, force, torques, weight norms and tip path; returns ``{key: path}``."""
    out = Path(out)
    images = {}
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, r in runs.items():
        c, ls = STYLE.get(k, (None, "-"))
        e = np.max(np.abs(r.family("e")), axis=1)
        ax.semilogy(r.time, np.maximum(e, 1e-12), color=c, ls=ls, label=labels[k])
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|e| = |q1d - q1| (rad)")
    ax.set_title(f"Tracking error: {title}")
    ax.grid(True, which="both", alpha=0.3)
    _legend_below(ax, ncol=3)
    images["tracking"] = _save(fig, out / "tracking_error.png")

    # two panels: the whole run (the start-up spike), and from 1 s on at the scale of the
    # force band; lambda_d dashed on top, so the computed-torque line under it shows
    r0 = next(iter(runs.values()))
    fig, (ax_all, ax) = plt.subplots(2, 1, figsize=(8, 6.5), gridspec_kw={"height_ratios": [1, 2]})
    later = r0.time >= min(1.0, r0.time[-1] / 2)
    band = []
    for k, r in runs.items():
        c, ls = STYLE.get(k, (None, "-"))
        lw = 2.5 if k == "computed_torque" else 1.2
        for a in (ax_all, ax):
            a.plot(r.time, r["lambda_true[1]"], color=c, ls=ls, lw=lw, label=f"{labels[k]}: λ")
        band.append(r["lambda_true[1]"][later])
    for a in (ax_all, ax):
        a.plot(r0.time, r0["lambda_d[1]"], color="k", lw=1, ls="--", zorder=5, label="desired force λ_d")
        a.grid(True, alpha=0.3)
    values = np.concatenate(band + [r0["lambda_d[1]"][later]])
    lo, hi = np.percentile(values, [0.5, 99.5])
    pad = 0.1 * max(hi - lo, 1e-3)
    ax.set_xlim(r0.time[later][0], r0.time[-1])
    ax.set_ylim(lo - pad, hi + pad)
    ax_all.set_title(f"Contact force λ against the desired λ_d: {title}")
    ax_all.set_ylabel("force (N)")
    ax.set_ylabel(f"normal contact force (N), from {r0.time[later][0]:g} s")
    ax.set_xlabel("time (s)")
    _legend_below(ax, ncol=2)       # off the data: the lines at λ_d = 10 N fill the top
    images["force"] = _save(fig, out / "contact_force.png")

    n = r0.family("tau").shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n + 1), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        for k, r in runs.items():
            c, ls = STYLE.get(k, (None, "-"))
            ax.plot(r.time, r[f"tau[{i + 1}]"], color=c, ls=ls, label=labels[k])
        ax.set_ylabel(f"tau[{i + 1}] (N m)")
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[0].set_title(f"Joint torques: {title}")
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    _legend_below(np.atleast_1d(axes)[-1], ncol=3)
    images["torque"] = _save(fig, out / "torques.png")

    # ||W|| and ||V|| apart; runs whose curves are the same share one line and one legend
    # entry (learning off and computed torque keep W = 0 and V at its start); the legend
    # beside the axes, where it covers no peak
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, name, what in zip(axes, ("W_norm", "V_norm"), ("||W||_F", "||V||_F")):
        groups = []
        for k, r in runs.items():
            for g in groups:
                if np.array_equal(runs[g[0]][name], r[name]):
                    g.append(k)
                    break
            else:
                groups.append([k])
        for g in groups:
            c, ls = STYLE.get(g[0], (None, "-"))
            r = runs[g[0]]
            ax.plot(r.time, r[name], color=c, ls=ls, label=" = ".join(labels[k] for k in g))
        ax.set_ylabel(f"{what} (-)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[0].set_title(f"Weight norms: {title}")
    axes[-1].set_xlabel("time (s)")
    images["weights"] = _save(fig, out / "weight_norms.png")

    # the arm on its surface (the NN run): the three controllers' tip paths lie on the
    # surface line, where they could not be told apart (the tracking plot compares them)
    fig, ax = plt.subplots(figsize=(6, 6))
    xs, ys = [], []
    r = runs.get("nn", r0)
    c, ls = STYLE.get("nn", (None, "-"))
    ax.plot(r["x_tip"], r["y_tip"], color=c, ls=ls, lw=2, label=f"tip path ({labels.get('nn', 'NN')})")
    xs += [r["x_tip"].min(), r["x_tip"].max()]
    ys += [r["y_tip"].min(), r["y_tip"].max()]
    if plant is not None:
        from plant_models.arm import PlanarKinematics
        kin = PlanarKinematics(plant.a)
        r = runs.get("nn", r0)
        for j, k in enumerate(np.linspace(0, len(r.time) - 1, 6).astype(int)):
            pts = kin.joint_positions(r.family("q")[k])
            ax.plot(pts[:, 0], pts[:, 1], "o-", color="0.35", lw=1.5, ms=3, alpha=0.25 + 0.12 * j,
                    label="arm (NN run), t = 0 .. T" if j == 0 else None)
            xs += list(pts[:, 0])
            ys += list(pts[:, 1])
        _draw_surface(ax, plant, min(xs), max(xs), min(ys), max(ys))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"The arm on its surface: {title}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    images["path"] = _save(fig, out / "tip_path.png")
    return images


def _draw_surface(ax, P, x0, x1, y0, y1):
    pad = 0.1
    if P.surface == "circle":
        th = np.linspace(0, 2 * np.pi, 400)
        ax.plot(P.circle_x + P.circle_R * np.cos(th), P.circle_y + P.circle_R * np.sin(th),
                color="0.5", lw=3, alpha=0.5, label="surface")
    else:
        n = np.array([P.wall_nx, P.wall_ny]) / np.hypot(P.wall_nx, P.wall_ny)
        d = np.array([-n[1], n[0]])
        s = np.linspace(-1, 1, 2) * (max(x1 - x0, y1 - y0) / 2 + pad)
        mid = np.array([P.wall_x, P.wall_y])
        mid = mid + d * (d @ (np.array([(x0 + x1) / 2, (y0 + y1) / 2]) - mid))
        pts = mid[None, :] + s[:, None] * d[None, :]
        ax.plot(pts[:, 0], pts[:, 1], color="0.5", lw=3, alpha=0.5, label="surface")


def sweep_plots(result: dict, out: Path, maps=()) -> dict:
    """Log-log error against h with the observed slope, and the stability maps."""
    out = Path(out)
    images = {}
    rows = [r for r in result["steps"] if not r["diverged"]]
    if rows:
        fig, ax = plt.subplots(figsize=(7, 5))
        h = np.array([r["h"] for r in rows])
        for key, label, c in (("max_err_q1", "max |q1 - q1_ref| (rad)", "C0"),
                              ("rms_err_q1", "rms q1 error (rad)", "C1"),
                              ("max_err_lambda", "max |lambda - lambda_ref| (N)", "C2")):
            e = np.array([r[key] for r in rows])
            ax.loglog(h * 1e3, e, "o-", color=c, label=label)
        if len(h) >= 2:
            e = np.array([r["max_err_q1"] for r in rows])
            p = np.polyfit(np.log(h), np.log(e), 1)[0]
            ref = e[0] * (h / h[0])
            ax.loglog(h * 1e3, ref, "k--", lw=1, label=f"slope 1 (fit of max q1 error: {p:.2f})")
        for r in result["steps"]:
            if r["diverged"]:
                ax.axvline(r["h"] * 1e3, color="C3", alpha=0.4)
        lim = result.get("observed_limit", {})
        if lim.get("stable"):
            ax.axvline(lim["stable"] * 1e3, color="C3", ls=":", label=f"largest stable h (observed) {lim['stable'] * 1e3:.3g} ms")
        pred = result.get("predicted_limit")
        if pred and np.isfinite(pred):
            ax.axvline(pred * 1e3, color="C4", ls="-.", label=f"predicted limit {pred * 1e3:.3g} ms")
        ax.set_xlabel("communication step h (ms)")
        ax.set_ylabel("error against the monolithic reference")
        ax.set_title(f"Co-simulation error against step: {result['system']}")
        ax.grid(True, which="both", alpha=0.3)
        plain_log_ticks(ax, "x")
        _legend_below(ax, ncol=2)
        images["error"] = _save(fig, out / "error_vs_step.png")
    for m in maps:
        fig, ax = plt.subplots(figsize=(7, 5))
        v = np.array([r["value"] for r in m["rows"]], dtype=float)
        obs = np.array([r["observed_stable"] for r in m["rows"]])
        pred = np.array([r["predicted"] for r in m["rows"]])
        ax.loglog(v, obs * 1e3, "o-", label="observed (bisection)")
        ax.loglog(v, np.where(np.isfinite(pred), pred, np.nan) * 1e3, "s--", label="predicted (sampled-data force loop)")
        ax.set_xlabel(parameter_label(m["parameter"]))
        ax.set_ylabel("largest stable step h (ms)")
        ax.set_title(f"Stability map: {result['system']}")
        ax.grid(True, which="both", alpha=0.3)
        plain_log_ticks(ax)
        _legend_below(ax, ncol=2)
        key = m["parameter"].replace(".", "_")
        images[f"map_{key}"] = _save(fig, out / f"stability_map_{key}.png")
    return images


def history_plot(res, out: Path, title: str) -> Path:
    """Time histories of one run: tracking error, force, torques, weight norms."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    t = res.time
    e = res.family("e")
    for k in range(e.shape[1]):
        axes[0].plot(t, e[:, k], label=f"e[{k + 1}]")
    axes[0].set_ylabel("tracking error e (rad)")
    axes[1].plot(t, res["lambda_true[1]"], label="λ_true (contact)")
    axes[1].plot(t, res["lambda[1]"], label="λ (sensor)", alpha=0.7)
    axes[1].plot(t, res["lambda_d[1]"], "k", lw=1, label="λ_d (desired)")
    axes[1].set_ylabel("normal force (N)")
    tau = res.family("tau")
    for i in range(tau.shape[1]):
        axes[2].plot(t, tau[:, i], label=f"tau[{i + 1}]")
    axes[2].set_ylabel("joint torque (N m)")
    axes[3].plot(t, res["W_norm"], label="||W||_F")
    axes[3].plot(t, res["V_norm"], label="||V||_F")
    axes[3].set_ylabel("weight norm (-)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        _legend_right(ax)
    axes[0].set_title(title)
    return _save(fig, Path(out))


def run_plot(res, out: Path, title: str = "") -> Path:
    """One run in one picture (for ``nnhfc run --plot FILE.png``): the tracking error |e|
    on a log scale, the contact force against λ_d, and the weight norms, over time.

    ``res`` is a run's :class:`cosim.results.Results` with the FMUs' output names
    (``e[k]``, ``lambda_true[1]``, ``lambda[1]``, ``lambda_d[1]``, ``W_norm``, ``V_norm``:
    :func:`experiments.summary.robot_view` of :func:`cosim.system.run_system`'s results); the
    sensor's λ and λ_d are drawn when recorded. Writes the PNG ``out``; returns its path."""
    names = set(res.names)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True,
                             gridspec_kw={"height_ratios": [1.2, 1, 1]})
    t = res.time
    e = np.abs(res.family("e"))
    for k in range(e.shape[1]):
        label = "|e| = |q1d - q1|" if e.shape[1] == 1 else f"|e[{k + 1}]|"
        axes[0].semilogy(t, np.maximum(e[:, k], 1e-12), lw=1, label=label)
    axes[0].set_ylabel("tracking error |e| (rad)")
    axes[0].grid(True, which="both", alpha=0.3)
    ax = axes[1]
    # the sensor's λ lags λ_true by its time constant: a broad pale line under a thin one
    ax.plot(t, res["lambda_true[1]"], color="C0", lw=2.6, alpha=0.45, label="λ_true (contact)")
    if "lambda[1]" in names:
        ax.plot(t, res["lambda[1]"], color="C1", lw=1, label="λ (sensor)")
    if "lambda_d[1]" in names:
        ax.plot(t, res["lambda_d[1]"], color="k", ls="--", lw=1, label="λ_d (desired)")
    # the start-up spike would squash the rest: the scale of the second half, padded
    half = t >= t[-1] / 2
    shown = [res["lambda_true[1]"][half]] + ([res["lambda_d[1]"][half]] if "lambda_d[1]" in names else [])
    lo, hi = np.min(np.concatenate(shown)), np.max(np.concatenate(shown))
    pad = 0.25 * max(hi - lo, 0.5)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_ylabel("normal force (N)")
    ax.grid(True, alpha=0.3)
    ax = axes[2]
    ax.plot(t, res["W_norm"], color="C2", label="||W||_F (output layer)")
    ax.plot(t, res["V_norm"], color="C4", label="||V||_F (hidden layer)")
    ax.set_ylabel("weight norm (-)")
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    for a in axes:
        _legend_right(a)
    axes[0].set_title(title or "One run: tracking, force and learning")
    return _save(fig, Path(out))
