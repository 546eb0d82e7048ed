"""Sweep tables: a heatmap (Fig. 4b) or curves (Fig. 4c), and the numbers the paper's claims need."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np


def _num(rows, key):
    return np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])


def _ok(rows):
    return [r for r in rows if r.get("status") == "ok"]


def summarize(rows, scenario) -> dict:
    spec = scenario.sweep.get("plot", {})
    rows = _ok(rows)
    if not rows or not spec:
        return {}
    z = _num(rows, spec["z"])
    out = {"z_min": float(np.nanmin(z)), "z_max": float(np.nanmax(z))}
    if spec.get("kind") == "heatmap":
        x, y = _num(rows, spec["x"]), _num(rows, spec["y"])
        diag = np.isclose(x, y)
        out["mean_abs_z_equal_frequencies"] = float(np.nanmean(np.abs(z[diag]))) if diag.any() else None
        out["mean_abs_z_unequal_frequencies"] = float(np.nanmean(np.abs(z[~diag]))) if (~diag).any() else None
        i = int(np.nanargmax(np.abs(z)))
        out["largest_abs_z_at"] = {spec["x"]: float(x[i]), spec["y"]: float(y[i]), spec["z"]: float(z[i])}
        # "faster inputs generate faster locomotion": |z| on the diagonal against the frequency
        if diag.sum() > 2:
            out["diagonal_trend_corr"] = float(np.corrcoef(x[diag], np.abs(z[diag]))[0, 1])
    else:
        x = _num(rows, spec["x"])
        groups = {}
        gkey = spec.get("group")
        for r, xi, zi in zip(rows, x, z):
            groups.setdefault(r[gkey] if gkey else "all", []).append((xi, zi))
        per = {}
        for g, pts in groups.items():
            pts.sort()
            zs = np.array([p[1] for p in pts])
            per[g] = {
                "z_min": float(zs.min()), "z_max": float(zs.max()),
                "direction_reversal": bool(zs.min() < 0 < zs.max()),
                "x_at_max": float(pts[int(zs.argmax())][0]), "x_at_min": float(pts[int(zs.argmin())][0]),
                "mean_abs_z": float(np.abs(zs).mean()),
            }
        out["groups"] = per
    return out


MAX_TICKS = 10  # more distinct values on an axis than this: matplotlib's own ticks, not one per value


def run_length_text(rows, scenario) -> str:
    """How long the runs were: ``runs of 3 s`` (or ``runs of 2 to 5 s`` when the sweep sets the stop time)."""
    if rows and "simulation.stop_time" in rows[0]:
        t = _num(rows, "simulation.stop_time") - scenario.start_time
        lo, hi = float(np.nanmin(t)), float(np.nanmax(t))
        return f"runs of {lo:g} s" if lo == hi else f"runs of {lo:g} to {hi:g} s"
    return f"runs of {scenario.stop_time - scenario.start_time:g} s"


def title_of(spec, rows, scenario) -> str:
    """The plot's title: ``[sweep.plot] title`` (``{stop_time:g}`` filled in), else the scenario's
    description; followed by the runs' length unless the title says it (``{stop_time}``), since a
    description may name the parent scenario's length (``..., 75 s``)."""
    fmt = {"stop_time": scenario.stop_time - scenario.start_time}
    raw = str(spec.get("title", scenario.description or scenario.name))
    title = raw.format(**fmt)
    if "{stop_time" in raw:
        return title
    if "title" not in spec:  # a description's own length (", 75 s") is the parent scenario's: replaced
        title = re.sub(r",\s*[0-9.]+\s*s$", "", title)
    return f"{title} ({run_length_text(rows, scenario)})"


def plot(rows, scenario, out_dir: Path):
    spec = scenario.sweep.get("plot", {})
    rows = _ok(rows)
    if not rows or not spec:
        return []
    import matplotlib.pyplot as plt

    fig = sweep_figure(rows, scenario)
    path = Path(out_dir) / spec.get("file", f"{scenario.name}.png")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


def sweep_figure(rows, scenario):
    """The figure of the sweep's plot (``[sweep.plot]``) over its rows with status ok."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = scenario.sweep.get("plot", {})
    rows = _ok(rows)
    # labels and titles may say {stop_time:g}: a shortened run is labelled as such
    fmt = {"stop_time": scenario.stop_time - scenario.start_time}
    labels = {k: str(v).format(**fmt) for k, v in spec.get("labels", {}).items()}
    fig, ax = plt.subplots(figsize=(7, 5.2))
    z = _num(rows, spec["z"]) * float(spec.get("z_scale", 1.0))
    if spec.get("kind") == "heatmap":
        x, y = _num(rows, spec["x"]), _num(rows, spec["y"])
        xs, ys = np.unique(x), np.unique(y)
        cells = {(float(a), float(b)) for a, b in zip(x, y)}
        if len(cells) == len(xs) * len(ys):  # a full grid: one cell per point
            grid = np.full((len(ys), len(xs)), np.nan)
            for xi, yi, zi in zip(x, y, z):
                grid[np.searchsorted(ys, yi), np.searchsorted(xs, xi)] = zi
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis",
                           extent=[xs[0] - 0.5 * _d(xs), xs[-1] + 0.5 * _d(xs), ys[0] - 0.5 * _d(ys),
                                   ys[-1] + 0.5 * _d(ys)])
            for set_ticks, set_labels, vs in ((ax.set_xticks, ax.set_xticklabels, xs),
                                              (ax.set_yticks, ax.set_yticklabels, ys)):
                if len(vs) <= MAX_TICKS:
                    set_ticks(vs)
                    set_labels([f"{v:.3g}" for v in vs], fontsize=8)
        else:  # scattered points (random, lhs): each where it is, coloured by z
            im = ax.scatter(x, y, c=z, cmap="viridis", s=60, marker="s", edgecolors="none")
            ax.grid(alpha=0.3)
            for xi, yi, zi in zip(x, y, z):
                ax.annotate(f"{zi:.3g}", (xi, yi), xytext=(0, 7), textcoords="offset points", ha="center",
                            fontsize=7)
        ax.tick_params(labelsize=8)
        fig.colorbar(im, ax=ax, label=labels.get("z", spec["z"]))
        if len(cells) == len(xs) * len(ys):
            for xi, yi, zi in zip(x, y, z):
                ax.text(xi, yi, f"{zi:.2g}", ha="center", va="center", fontsize=6, color="w")
        ax.set_xlabel(labels.get("x", spec["x"]))
        ax.set_ylabel(labels.get("y", spec["y"]))
    else:
        x = _num(rows, spec["x"]) * float(spec.get("x_scale", 1.0))
        gkey = spec.get("group")
        groups = {}
        for r, xi, zi in zip(rows, x, z):
            groups.setdefault(r[gkey] if gkey else "", []).append((xi, zi))
        glabels = spec.get("group_labels", {})
        for g, pts in groups.items():
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3,
                    label=_group_label(glabels, g) or (f"{gkey} = {g}" if gkey else None))
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel(labels.get("x", spec["x"]))
        ax.set_ylabel(labels.get("z", spec["z"]))
        if gkey:
            ax.legend()
        ax.grid(alpha=0.3)
    ax.set_title("\n".join(textwrap.wrap(title_of(spec, rows, scenario), 64)), fontsize=10)  # wrapped, not clipped
    fig.tight_layout()
    return fig


def _group_label(glabels, g: str):
    """``[sweep.plot] group_labels`` entry of group ``g`` (a sweep.csv cell): by its text, else by its
    number (the table holds SI numbers, ``1.0``, where the labels may say ``"1"``); None if none."""
    if g in glabels:
        return glabels[g]
    try:
        v = float(g)
    except ValueError:
        return None
    for k, label in glabels.items():
        try:
            if float(k) == v:
                return label
        except ValueError:
            continue
    return None


def _d(v):
    return float(v[1] - v[0]) if len(v) > 1 else 1.0
