"""Post-processing of a run, chosen by the scenario's ``[analysis] kind``.

Each kind is a module here with ``summarize(result, scenario) -> dict`` (added
to ``summary.json`` under ``analysis``) and ``plot(result, scenario, out_dir,
summary=None) -> list of paths`` (PNG files; ``summary`` is what ``summarize``
returned, so that the plots do not compute it again).  A module whose figures are
independent may name one such function per figure in ``FIGURES`` (a run with more
than two CPUs draws them in two forked workers at once, ``plotworker.py``); ``plot``
still draws them all.

A legend placed with ``loc="best"`` inside an axes is taken out of the layout
(``legend.set_in_layout(False)``): it lies inside the axes, so ``tight_layout``
gives the same layout without it, and matplotlib searches its best place once,
when the figure is saved, instead of also in ``tight_layout``'s pass (that
search tests every candidate place against every point of every line).
"""
from __future__ import annotations

import importlib
from pathlib import Path

KINDS = {
    "timeseries": "orchestrator.analysis.timeseries",
    "fig4a": "orchestrator.analysis.section3",
    "experiment": "orchestrator.analysis.experiment",
}


def module_of(scenario) -> str:
    """The analysis module of the scenario's ``[analysis] kind``."""
    kind = scenario.analysis.get("kind", "timeseries")
    if kind not in KINDS:
        from ..errors import ScenarioError

        raise ScenarioError(f"[analysis] kind = {kind!r} is not one of {', '.join(KINDS)}", scenario.path)
    return KINDS[kind]


def analyze(result, scenario, out_dir, plots: bool = True, worker=None):
    """(summary, plot files); ``worker`` (``plotworker.start()``) draws the plots if given."""
    name = module_of(scenario)
    mod = importlib.import_module(name)
    summary = mod.summarize(result, scenario)
    files = []
    if plots and out_dir is not None:
        from .plotworker import draw

        drawn = draw(worker, name, figures(mod), result, scenario, Path(out_dir), summary=summary)
        files = [str(p) for paths in drawn for p in paths]
    return summary, files


def figures(mod) -> tuple:
    """The module's plot functions, one per figure (``FIGURES``), or its ``plot``."""
    return tuple(getattr(mod, "FIGURES", ("plot",)))
