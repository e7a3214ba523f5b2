"""The paper's figures (labels of the seed) as PNGs, from the recorded series of either engine."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["make_figures", "FIGURES", "FIGURE_FILES"]

FIGURES = ("DLC_observer_error", "DLC_tracking_error", "2D_DLC", "DLC_estimation_error", "DLC_weight_norm",
           "EXPC_observer_error", "EXPC_tracking_error", "2D_EXP", "Connection")
#: every file make_figures can write
FIGURE_FILES = tuple(f"{name}.png" for name in FIGURES + ("ablation_experience",))
SNAPSHOTS_DLC = (0, 1, 4, 9, 16, 25)
SNAPSHOTS_EXP = (0, 4, 16)
TRAIL = 2.0  # seconds of vehicle path drawn behind each snapshot


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 150, "font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
                         "legend.fontsize": 8})
    return plt


def _of(ids, n) -> str:
    """How many of the fleet's vehicles a figure shows."""
    return f"{n} vehicles" if len(ids) == n else f"{len(ids)} of {n} vehicles"


def _pair(plt, path, s, ids, n, names, ylabels, title):
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 4.8), sharex=True, layout="constrained")
    t = s["time"]
    for ax, name, yl in zip(axes, names, ylabels):
        for i in ids:
            ax.plot(t, s[name.format(i)], lw=0.8, label=f"vehicle {i}")
        ax.set_ylabel(yl)
    axes[0].set_title(title if n <= 8 else f"{title} ({_of(ids, n)})")
    axes[-1].set_xlabel("time [s]")
    if len(ids) <= 8:
        axes[0].legend(ncol=min(len(ids), 4), loc="upper right")
    fig.savefig(path)
    plt.close(fig)


def _snapshots(plt, path, s, ids, n, times, title):
    cols = 3
    rows = math.ceil(len(times) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(9, 3.2 * rows), squeeze=False, layout="constrained")
    t = s["time"]
    allx = np.concatenate([s[f"reference_{i}.x_r"] for i in ids] + [s[f"plant_{i}.x"] for i in ids])
    ally = np.concatenate([s[f"reference_{i}.y_r"] for i in ids] + [s[f"plant_{i}.y"] for i in ids])
    lim = max(np.nanmax(np.abs(allx)), np.nanmax(np.abs(ally))) * 1.1
    for ax, ts in zip(axes.flat, times):
        k = int(np.argmin(np.abs(t - ts)))
        k0 = int(np.searchsorted(t, t[k] - TRAIL))
        for i in ids:
            ax.plot(s[f"reference_{i}.x_r"], s[f"reference_{i}.y_r"], color="0.75", lw=0.6)
            ax.plot(s[f"plant_{i}.x"][k0: k + 1], s[f"plant_{i}.y"][k0: k + 1], color="tab:blue", lw=0.8,
                    alpha=0.7)
            ax.plot(s[f"reference_{i}.x_r"][k], s[f"reference_{i}.y_r"][k], "o", color="tab:red", ms=5)
            th = s[f"plant_{i}.theta"][k]
            ax.plot(s[f"plant_{i}.x"][k], s[f"plant_{i}.y"][k], marker=(3, 0, math.degrees(th) - 90),
                    color="tab:blue", ms=8, ls="none")
            if len(ids) <= 16:
                ax.annotate(str(i), (s[f"plant_{i}.x"][k], s[f"plant_{i}.y"][k]), fontsize=7,
                            xytext=(4, 4), textcoords="offset points")
        ax.set_title(f"time at {t[k]:g} s")
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    for ax in list(axes.flat)[len(times):]:
        ax.axis("off")
    fig.suptitle(title + ("" if len(ids) == n else f", {_of(ids, n)}") + "  (red: reference, blue triangle: vehicle)")
    fig.savefig(path)
    plt.close(fig)


def _weight_norms(plt, path, s, ids, n):
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 4.8), sharex=True, layout="constrained")
    for ax, col, lab in zip(axes, ("W_hat_norm1_v", "W_hat_norm1_omega"), ("$\\|W_v\\|_1$", "$\\|W_\\omega\\|_1$")):
        for i in ids:
            ax.plot(s["time"], s[f"controller_{i}.{col}"], lw=0.8, label=f"vehicle {i}")
        ax.set_ylabel(lab)
    axes[0].set_title("Weight vector 1-norms (consensus)" + (f", {_of(ids, n)}" if n > 8 else ""))
    axes[-1].set_xlabel("time [s]")
    if len(ids) <= 8:
        axes[0].legend(ncol=min(len(ids), 4), loc="lower right")
    fig.savefig(path)
    plt.close(fig)


def _graph(plt, path, graph):
    n = graph.n
    ang = np.pi / 2 - 2 * np.pi * np.arange(n) / n
    xy = np.column_stack([np.cos(ang), np.sin(ang)])
    fig, ax = plt.subplots(figsize=(3.2, 3.2))
    from matplotlib.collections import LineCollection

    i, j, w = graph.edges()
    ax.add_collection(LineCollection(np.stack([xy[i], xy[j]], axis=1), colors="0.4", linewidths=0.8 + w * 0.4,
                                     zorder=1))
    ax.scatter(*xy.T, s=360 if n <= 16 else 60, color="tab:blue", zorder=2)
    if n <= 32:
        for i in range(n):
            ax.text(*xy[i], str(i + 1), color="white", ha="center", va="center", fontsize=8, zorder=3)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(f"Communication graph ({n} vehicles)")
    fig.savefig(path)
    plt.close(fig)


def _ablation(plt, path, results, assignment):
    others = [i for i, a in enumerate(assignment) if a != i]
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    keys = [("experience", "cooperative W_bar"), ("experience_noncooperative", "non-cooperative W_bar"),
            ("experience_no_nn", "no NN")]
    width = 0.25
    x = np.arange(len(others))
    for k, (key, lab) in enumerate(keys):
        if key in results:
            vals = np.array(results[key].metrics["tracking_rms"])[others]
            ax.bar(x + (k - 1) * width, vals, width, label=lab)
    ax.set_xticks(x, [f"vehicle {i + 1}\n(ref {assignment[i] + 1})" for i in others])
    ax.set_yscale("log")
    ax.set_ylabel("tracking RMS [m], last 20 s")
    ax.set_title("Experience on another vehicle's reference")
    ax.set_ylim(top=ax.get_ylim()[1] * 4)  # room above the bars for the legend (log scale)
    ax.legend(ncol=3, loc="upper center", fontsize="small")
    fig.tight_layout()  # the two-line vehicle labels inside the figure
    fig.savefig(path)
    plt.close(fig)


def make_figures(rs, results: dict, out: Path) -> list:
    """Write every figure that the phases present allow; returns the paths."""
    plt = _plt()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n = rs.n
    made = []

    def ids_of(series) -> list:  # the vehicles a phase's series holds (1-based): all, or some of a large fleet
        from .series import vehicle_of

        return sorted(vehicle_of(c) for c in series if c.startswith("plant_") and c.endswith(".x"))

    def save(name, fn, *args):
        p = out / f"{name}.png"
        fn(plt, p, *args)
        made.append(p)

    for key, prefix, snaps in (("learning", "DLC", SNAPSHOTS_DLC), ("experience", "EXPC", SNAPSHOTS_EXP)):
        if key not in results:
            continue
        s = results[key].series
        ids = ids_of(s)
        phase = "learning (controller with weight law)" if key == "learning" else "experience (constant W_bar)"
        save(f"{prefix}_observer_error", _pair, s, ids, n,
             ("vehicle_{}.observer_error_v", "vehicle_{}.observer_error_omega"),
             ("$v - \\hat v$ [m/s]", "$\\omega - \\hat\\omega$ [rad/s]"), f"Observer errors, {phase}")
        save(f"{prefix}_tracking_error", _pair, s, ids, n, ("controller_{}.x_e", "controller_{}.y_e"),
             ("$\\tilde x$ [m]", "$\\tilde y$ [m]"), f"Tracking errors, {phase}")
        save("2D_DLC" if key == "learning" else "2D_EXP", _snapshots, s, ids, n,
             [ts for ts in snaps if ts <= s["time"][-1] + 1e-9], f"Snapshots, {phase}")
        if key == "learning":
            save("DLC_estimation_error", _pair, s, ids, n,
                 ("vehicle_{}.estimation_error_v", "vehicle_{}.estimation_error_omega"),
                 ("$H_v - \\hat W_v^T S$ [N]", "$H_\\omega - \\hat W_\\omega^T S$ [N m]"),
                 "Estimation errors along the true velocities")
            save("DLC_weight_norm", _weight_norms, s, ids, n)
    save("Connection", _graph, rs.fleet.graph)
    if "experience_no_nn" in results:
        save("ablation_experience", _ablation, results, rs.fleet.assignment)
    return made
