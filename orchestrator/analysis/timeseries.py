"""Default analysis: final values, and one plot of every recorded signal grouped by unit."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Optional, Tuple

MAX_PER_AXES = 10  # more signals of one unit than this: another axes of the same unit


def summarize(result, scenario) -> dict:
    return {"final": {c: float(result[c][-1]) for c in result.columns[1:]}} if len(result.time) else {}


def unit_of(scenario, column: str) -> Optional[str]:
    """The unit the FMU declares for ``column`` (``COMPONENT.VARIABLE``; SI), None if it declares none."""
    comp, _, var = column.partition(".")
    comps = getattr(scenario, "components", None) or {}
    v = comps[comp].info.variables.get(var) if comp in comps else None
    return v.unit if v is not None and v.unit else None


def unit_label(unit: Optional[str]) -> str:
    if unit is None:
        return "no unit declared"
    return "1 (dimensionless)" if unit == "1" else unit


def groups(result, scenario) -> List[Tuple[str, List[str]]]:
    """(unit label, columns) per axes: the recorded columns by unit, in first-seen order, at most
    ``MAX_PER_AXES`` an axes (more of one unit: another axes with the same label)."""
    by_unit: Dict[str, List[str]] = {}
    for c in result.columns[1:]:
        by_unit.setdefault(unit_label(unit_of(scenario, c)), []).append(c)
    return [(label, cols[k:k + MAX_PER_AXES]) for label, cols in by_unit.items()
            for k in range(0, len(cols), MAX_PER_AXES)]


def signals_figure(result, scenario):
    """The figure of ``signals.png``: one axes per unit (y label: the unit the FMUs declare), every
    recorded signal in the axes of its unit, the legend beside the axes (not over the data); the
    title is the scenario's name and the run's changes (``--set``)."""
    import matplotlib

    from . import with_changes

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = groups(result, scenario)
    fig, axes = plt.subplots(len(g), 1, figsize=(11, 2.3 * len(g) + 0.6), sharex=True, squeeze=False)
    for ax, (label, cols) in zip(axes[:, 0], g):
        for c in cols:
            ax.plot(result.time, result[c], label=c, lw=1)
        ax.set_ylabel(f"[{label}]", fontsize=9)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(with_changes(str(getattr(scenario, "name", "")), scenario), fontsize=10)
    fig.tight_layout()
    return fig


def plot(result, scenario, out_dir: Path, summary=None):
    if not len(result.time):
        return []
    import matplotlib.pyplot as plt

    fig = signals_figure(result, scenario)
    out = Path(out_dir) / "signals.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return [out]
