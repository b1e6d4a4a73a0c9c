"""The figures people look at (matplotlib, PNG). Every axis has units, every plot a legend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["comparison_plots", "sweep_plots", "history_plot"]

STYLE = {"nn": ("C0", "-"), "learning_off": ("C3", "--"), "computed_torque": ("C2", ":")}


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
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
    ax.legend()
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
            a.plot(r.time, r["lambda_true[1]"], color=c, ls=ls, lw=lw, label=f"{labels[k]}: lambda")
        band.append(r["lambda_true[1]"][later])
    for a in (ax_all, ax):
        a.plot(r0.time, r0["lambda_d[1]"], color="k", lw=1, ls="--", zorder=5, label="lambda_d")
        a.grid(True, alpha=0.3)
    values = np.concatenate(band + [r0["lambda_d[1]"][later]])
    lo, hi = np.percentile(values, [0.5, 99.5])
    pad = 0.1 * max(hi - lo, 1e-3)
    ax.set_xlim(r0.time[later][0], r0.time[-1])
    ax.set_ylim(lo - pad, hi + pad)
    ax_all.set_title(f"Contact force against lambda_d: {title}")
    ax_all.set_ylabel("force (N)")
    ax.set_ylabel(f"normal contact force (N), from {r0.time[later][0]:g} s")
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=8, loc="upper right")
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
    np.atleast_1d(axes)[0].legend(fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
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
        ax.legend(fontsize=8)
        images["error"] = _save(fig, out / "error_vs_step.png")
    for m in maps:
        fig, ax = plt.subplots(figsize=(7, 5))
        v = np.array([r["value"] for r in m["rows"]], dtype=float)
        obs = np.array([r["observed_stable"] for r in m["rows"]])
        pred = np.array([r["predicted"] for r in m["rows"]])
        ax.loglog(v, obs * 1e3, "o-", label="observed (bisection)")
        ax.loglog(v, np.where(np.isfinite(pred), pred, np.nan) * 1e3, "s--", label="predicted (sampled-data force loop)")
        ax.set_xlabel(m["parameter"])
        ax.set_ylabel("largest stable step (ms)")
        ax.set_title(f"Stability map: {result['system']}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        key = m["parameter"].replace(".", "_")
        images[f"map_{key}"] = _save(fig, out / f"stability_map_{key}.png")
    return images


def history_plot(res, out: Path, title: str) -> Path:
    """Time histories of one run: tracking error, force, torques, weight norms."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    t = res.time
    axes[0].plot(t, res.family("e"))
    axes[0].set_ylabel("e (rad)")
    axes[1].plot(t, res["lambda_true[1]"], label="lambda_true")
    axes[1].plot(t, res["lambda[1]"], label="lambda (sensor)", alpha=0.7)
    axes[1].plot(t, res["lambda_d[1]"], "k", lw=1, label="lambda_d")
    axes[1].set_ylabel("force (N)")
    axes[1].legend(fontsize=8)
    tau = res.family("tau")
    for i in range(tau.shape[1]):
        axes[2].plot(t, tau[:, i], label=f"tau[{i + 1}]")
    axes[2].set_ylabel("torque (N m)")
    axes[2].legend(fontsize=8)
    axes[3].plot(t, res["W_norm"], label="||W||_F")
    axes[3].plot(t, res["V_norm"], label="||V||_F")
    axes[3].set_ylabel("norm (-)")
    axes[3].legend(fontsize=8)
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    return _save(fig, Path(out))
