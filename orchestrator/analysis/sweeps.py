"""Sweep tables: a heatmap (Fig. 4b) or curves (Fig. 4c), and the numbers the paper's claims need."""
from __future__ import annotations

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


def what_is_swept(spec, scenario) -> str:
    """The sweep a plot shows, named: ``"NAME: sweep of Z over X"`` (``over X, Y`` for a heatmap,
    ``, GROUP`` for the curves' groups)."""
    over = [spec["x"]] + [spec[k] for k in ("y", "group") if spec.get(k) and
                          (k == "group" or spec.get("kind") == "heatmap")]
    return f"{scenario.name}: sweep of {spec['z']} over {', '.join(over)}"


def title_of(spec, rows, scenario) -> str:
    """The plot's title: ``[sweep.plot] title`` (``{stop_time:g}`` filled in), else what is swept
    (:func:`what_is_swept`; the scenario's description is the base run's, not the sweep's), followed
    by the runs' length unless the title says it (``{stop_time}``)."""
    fmt = {"stop_time": scenario.stop_time - scenario.start_time}
    raw = str(spec.get("title", what_is_swept(spec, scenario)))
    title = raw.format(**fmt) if "title" in spec else raw
    if "{stop_time" in raw and "title" in spec:
        return title
    return f"{title} ({run_length_text(rows, scenario)})"


DIGITS = 4  # significant digits of a value in a legend


def unit_of(scenario, key: str):
    """The unit the FMU declares for a swept key or an output (a linked key: its first parameter's;
    ``s`` for the swept simulation times); None for names, Booleans and undeclared units."""
    target = key.split(",")[0].strip()
    comp, _, var = target.partition(".")
    if comp == "simulation":
        return "s" if var in ("stop_time", "step_size", "start_time") else None
    comps = getattr(scenario, "components", None) or {}
    v = comps[comp].info.variables.get(var) if comp in comps else None
    return v.unit if v is not None and v.unit and not getattr(v, "choices", None) else None


def shown_as(scenario, key: str, scale=None):
    """(factor, unit) a column is drawn in: its SI unit, pressures in psi as the experiment's plots
    show them (``analysis/experiment.py``); with a ``[sweep.plot] x_scale``/``z_scale`` that scale
    and the unit ``"<unit> x <scale>"``."""
    unit = unit_of(scenario, key)
    if scale is not None and float(scale) != 1.0:
        return float(scale), f"{unit or '1'} x {float(scale):.{DIGITS}g}"
    if unit == "Pa":
        from fmus.common.vartable import PSI

        return 1.0 / PSI, "psi"
    return 1.0, unit


def axis_label(scenario, key: str, scale=None) -> str:
    """``"controller.p_ref_central_2 [psi]"``: the key and the unit it is drawn in (no unit: the key)."""
    unit = shown_as(scenario, key, scale)[1]
    return f"{key} [{unit}]" if unit else key


def value_text(scenario, key: str, cell) -> str:
    """A sweep.csv cell (an SI number, or a name) as a legend shows it: ``"3 psi"``, ``"0.18 kg"``."""
    try:
        v = float(cell)
    except (TypeError, ValueError):
        return str(cell)
    factor, unit = shown_as(scenario, key)
    return f"{v * factor:.{DIGITS}g}" + (f" {unit}" if unit else "")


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
    zf = shown_as(scenario, spec["z"], spec.get("z_scale"))[0]
    z = _num(rows, spec["z"]) * zf
    if spec.get("kind") == "heatmap":
        x = _num(rows, spec["x"]) * shown_as(scenario, spec["x"])[0]
        y = _num(rows, spec["y"]) * shown_as(scenario, spec["y"])[0]
        xs, ys = np.unique(x), np.unique(y)
        full = len({(float(a), float(b)) for a, b in zip(x, y)}) == len(xs) * len(ys)
        if full:  # a full grid: one cell per point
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
        fig.colorbar(im, ax=ax, label=labels.get("z", axis_label(scenario, spec["z"], spec.get("z_scale"))))
        if full:
            for xi, yi, zi in zip(x, y, z):
                ax.text(xi, yi, f"{zi:.2g}", ha="center", va="center", fontsize=6, color="w")
        ax.set_xlabel(labels.get("x", axis_label(scenario, spec["x"])))
        ax.set_ylabel(labels.get("y", axis_label(scenario, spec["y"])))
    else:
        x = _num(rows, spec["x"]) * shown_as(scenario, spec["x"], spec.get("x_scale"))[0]
        gkey = spec.get("group")
        groups = {}
        for r, xi, zi in zip(rows, x, z):
            groups.setdefault(r[gkey] if gkey else "", []).append((xi, zi))
        glabels = spec.get("group_labels", {})
        for g, pts in groups.items():
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3,
                    label=_group_label(glabels, g) or (f"{gkey} = {value_text(scenario, gkey, g)}" if gkey else None))
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel(labels.get("x", axis_label(scenario, spec["x"], spec.get("x_scale"))))
        ax.set_ylabel(labels.get("z", axis_label(scenario, spec["z"], spec.get("z_scale"))))
        if gkey:
            ax.legend()
        ax.grid(alpha=0.3)
    from . import with_changes

    title = "\n".join(textwrap.wrap(title_of(spec, rows, scenario), 64))  # wrapped, not clipped
    ax.set_title(with_changes(title, scenario), fontsize=10)  # and the sweep's --set changes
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
