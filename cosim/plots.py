"""The figures people look at (matplotlib, PNG). Every axis has units, every plot a legend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["comparison_plots"]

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

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, r in runs.items():
        c, ls = STYLE.get(k, (None, "-"))
        ax.plot(r.time, r["lambda_true[1]"], color=c, ls=ls, label=f"{labels[k]}: lambda")
    r0 = next(iter(runs.values()))
    ax.plot(r0.time, r0["lambda_d[1]"], color="k", lw=1, label="lambda_d")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normal contact force (N)")
    ax.set_title(f"Contact force against lambda_d: {title}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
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

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, r in runs.items():
        c, ls = STYLE.get(k, (None, "-"))
        ax.plot(r.time, r["W_norm"], color=c, ls=ls, label=f"{labels[k]}: ||W||_F")
        ax.plot(r.time, r["V_norm"], color=c, ls=ls, alpha=0.5, label=f"{labels[k]}: ||V||_F")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("Frobenius norm (-)")
    ax.set_title(f"Weight norms: {title}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    images["weights"] = _save(fig, out / "weight_norms.png")

    fig, ax = plt.subplots(figsize=(6, 6))
    xs, ys = [], []
    for k, r in runs.items():
        c, ls = STYLE.get(k, (None, "-"))
        ax.plot(r["x_tip"], r["y_tip"], color=c, ls=ls, label=labels[k])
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
    ax.set_xlabel("x_tip (m)")
    ax.set_ylabel("y_tip (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"Tip path along the surface: {title}")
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
