"""Post-processing of a run, chosen by the scenario's ``[analysis] kind``.

Each kind is a module here with ``summarize(result, scenario) -> dict`` (added
to ``summary.json`` under ``analysis``) and ``plot(result, scenario, out_dir,
summary=None) -> list of paths`` (PNG files; ``summary`` is what ``summarize``
returned, so that the plots do not compute it again).  A module whose figures are
independent may name one such function per figure in ``FIGURES`` (a run with more
than two CPUs draws them in two forked workers at once, ``plotworker.py``); ``plot``
still draws them all.  Every figure's title ends with the run's changes to the scenario file
(``with_changes``: ``--set`` and the ``overrides`` of ``run_scenario``), shortened when there are many.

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


TITLE_CHANGES = 3        # a plot's title names at most this many of a run's changes, then "(+N more)"
TITLE_CHARS = 80         # ... and only as many as fit this many characters (a 7.5 inch figure at 10 pt)
TITLE_VALUE_CHARS = 24   # a longer value is cut, with "..."
SAME_BITS = ("simulation.execution",)   # changes that give the same results (--in-process): not named


def changes_text(scenario, limit: int = TITLE_CHANGES) -> str:
    """A run's changes to its scenario file (``--set``, ``overrides=``) for a plot's title, in the
    order given: ``"--set pneumatics.p_supply=2.5 psi, controller.kp=3 (+2 more)"``, the first
    ``limit`` that fit in ``TITLE_CHARS`` (at least one); '' when none."""
    items = [(k, v) for k, v in (getattr(scenario, "overrides", None) or {}).items() if k not in SAME_BITS]

    def text(v):
        t = str(v).lower() if isinstance(v, bool) else (repr(v) if isinstance(v, float) else str(v))
        return t if len(t) <= TITLE_VALUE_CHARS else t[:TITLE_VALUE_CHARS - 3] + "..."
    if not items:
        return ""
    shown = []
    for k, v in items[:limit]:
        rest = len(items) - len(shown) - 1
        line = "--set " + ", ".join(shown + [f"{k}={text(v)}"]) + (f" (+{rest} more)" if rest else "")
        if shown and len(line) > TITLE_CHARS:
            break
        shown.append(f"{k}={text(v)}")
    more = len(items) - len(shown)
    return "--set " + ", ".join(shown) + (f" (+{more} more)" if more > 0 else "")


def with_changes(title: str, scenario) -> str:
    """``title``, and on a second line the run's changes (:func:`changes_text`), if any: two plots of
    one scenario run with different ``--set`` are told apart."""
    changes = changes_text(scenario)
    return f"{title}\n{changes}" if changes else title


def figures(mod) -> tuple:
    """The module's plot functions, one per figure (``FIGURES``), or its ``plot``."""
    return tuple(getattr(mod, "FIGURES", ("plot",)))
