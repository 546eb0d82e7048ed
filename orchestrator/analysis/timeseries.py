"""Default analysis: final values, and one plot of every recorded signal grouped by component."""
from __future__ import annotations

from pathlib import Path


def summarize(result, scenario) -> dict:
    return {"final": {c: float(result[c][-1]) for c in result.columns[1:]}} if len(result.time) else {}


def plot(result, scenario, out_dir: Path, summary=None):
    if not len(result.time):
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    comps = {}
    for c in result.columns[1:]:
        comps.setdefault(c.split(".", 1)[0], []).append(c)
    fig, axes = plt.subplots(len(comps), 1, figsize=(9, 2.6 * len(comps)), sharex=True, squeeze=False)
    for ax, (comp, cols) in zip(axes[:, 0], comps.items()):
        for c in cols[:8]:
            ax.plot(result.time, result[c], label=c.split(".", 1)[1], lw=1)
        ax.set_title(comp, fontsize=10)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    out = Path(out_dir) / "signals.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return [out]
