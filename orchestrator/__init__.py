"""worm-cosim's co-simulation master: a small facade over focused modules.

``scenario``    read and check a scenario file (TOML)
``modelinfo``   what a model description says
``components``  the component protocol and the FMU component (fmpy, raw ctypes)
``master``      the fixed-step Gauss-Seidel / Jacobi master
``recorder``    CSV streaming, ``summary.json``
``analysis``    per-scenario summaries and plots
``errors``      ``FMICallError`` (names the FMI call and its status), ``ScenarioError``, ``SignalError``

Typical use::

    from orchestrator import run_scenario
    result = run_scenario("scenarios/fig4a.toml", "results/fig4a")
    result["worm_dynamics.x1"][-1], result.summary["analysis"]
"""
from __future__ import annotations

import platform
import signal
import time
import traceback
from pathlib import Path
from typing import Dict, Mapping, Optional

from .components import Component, FMUComponent
from .errors import CosimError, FMICallError, ScenarioError, SignalError
from .inprocess import InProcessComponent, is_pythonfmu
from .master import Master
from .progress import Progress
from .recorder import Recorder, Result, ResultWriteError, write_summary
from .scenario import Scenario, load_scenario

__all__ = ["run_scenario", "load_scenario", "Scenario", "Master", "Result", "Component", "FMUComponent",
           "CosimError", "FMICallError", "ScenarioError", "SignalError", "make_components"]


def make_components(scenario: Scenario, factory=None) -> Dict[str, Component]:
    """One component per scenario entry; ``factory(name, spec)`` may return a replacement (HIL, fast path)."""
    comps: Dict[str, Component] = {}
    try:
        for name, spec in scenario.components.items():
            comp = factory(name, spec) if factory else None
            if comp is None and scenario.execution == "in-process" and is_pythonfmu(spec.fmu):
                try:
                    comp = InProcessComponent(name, spec.fmu, spec.info)
                except FMICallError as exc:  # a pythonfmu FMU this path cannot host: use its binary
                    if "GUID" in str(exc):
                        raise
                    msg = f"component {name!r}: runs through its binary, not in-process " \
                          f"({exc.log[-1] if exc.log else exc})"
                    if msg not in scenario.warnings:
                        scenario.warnings.append(msg)
            comps[name] = comp if comp is not None else FMUComponent(name, spec.fmu, spec.info)
    except BaseException:
        for c in comps.values():
            c.safe_stop()
        raise
    return comps


def run_scenario(source, out_dir=None, overrides: Optional[Mapping[str, object]] = None, progress=None,
                 fmu_dir=None, keep: bool = True, write_csv: bool = True, plots: bool = True,
                 factory=None, analysis: bool = True) -> Result:
    """Load, check and run a scenario; write ``results.csv``, ``summary.json`` and plots to ``out_dir``.

    A run that fails keeps what it computed: the CSV holds every row up to the
    failure and ``summary.json`` says what failed, where and when.
    """
    scenario = source if isinstance(source, Scenario) else load_scenario(source, overrides, fmu_dir)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    # forked before anything is opened or loaded: it holds nothing of the run's
    worker = _plot_worker(scenario) if (analysis and plots and out is not None) else None
    try:
        return _run(scenario, out, keep, write_csv, progress, factory, analysis, plots, worker)
    finally:
        if worker is not None:
            from .analysis.plotworker import close

            close(worker)  # unused (the run failed or stopped): reaped here


def _plot_worker(scenario):
    """Forked processes that import matplotlib while the run steps, one per figure
    (analysis/plotworker.py), or None."""
    import importlib

    from .analysis import figures, module_of
    from .analysis.plotworker import start

    try:
        name = module_of(scenario)
    except CosimError:
        return None
    return start([name], count=len(figures(importlib.import_module(name))))


def _run(scenario, out, keep, write_csv, progress, factory, analysis, plots, worker) -> Result:
    rec = Recorder(["{}.{}".format(*s) for s in scenario.record],
                   out / "results.csv" if (out is not None and write_csv) else None, keep=keep)
    summary = {
        "scenario": scenario.name,
        "scenario_file": str(scenario.path) if scenario.path else None,
        "description": scenario.description,
        "algorithm": scenario.algorithm,
        "execution": scenario.execution,
        "order": scenario.order,
        "step_size_s": scenario.step_size,
        "start_time_s": scenario.start_time,
        "stop_time_s": scenario.stop_time,
        "components": {n: {"fmu": str(s.fmu), "model": s.info.model_name, "guid": s.info.guid,
                           "parameters": s.parameters} for n, s in scenario.components.items()},
        "connections": [str(c) for c in scenario.connections],
        "warnings": scenario.warnings,  # the same list: make_components may add to it
        "host": {"python": platform.python_version(), "machine": platform.machine()},
    }
    bar = Progress(scenario.n_steps, scenario.name, enabled=progress, unit_scale=scenario.step_size)
    stop_requested = []
    old_handlers = {}

    def request_stop(signum, frame):
        if stop_requested and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now
        stop_requested.append(signal.Signals(signum).name)

    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            if signal.getsignal(sig) is signal.SIG_IGN:  # e.g. a sweep worker, or started with nohup/&
                continue
            old_handlers[sig] = signal.signal(sig, request_stop)
        except ValueError:  # not in the main thread
            pass
    master = None
    error: Optional[BaseException] = None
    try:
        comps = make_components(scenario, factory)
        try:
            master = Master(scenario, comps)
        except BaseException:
            for c in comps.values():
                c.safe_stop()
            raise
        master.initialize()
        master.run(rec, bar, should_stop=lambda: bool(stop_requested))
    except (KeyboardInterrupt, Exception) as exc:  # keep what was computed, then re-raise
        error = exc
    finally:
        if master is not None:
            master.close()
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        bar.close()
    data = rec.close()
    try:
        rec.raise_close_error()
    except ResultWriteError as exc:
        error = error or exc
    result = Result(rec.columns, data, summary, out)
    stats = getattr(master, "stats", None)
    summary["status"] = "completed"
    if stop_requested:
        summary["status"] = f"stopped ({stop_requested[0]})"
    if error is not None:
        summary["status"] = "failed"
        summary["error"] = f"{type(error).__name__}: {error}"
        if not isinstance(error, CosimError):
            summary["traceback"] = traceback.format_exception(error)[-3:]
    if stats is not None:
        summary["steps_done"] = stats.steps_done
        summary["end_time_s"] = stats.end_time
        summary["wall_time_s"] = stats.wall_time
        summary["us_per_step"] = stats.us_per_step
    summary["rows_recorded"] = int(rec.rows_written)
    if rec.path is not None:
        summary["rows_in_csv"] = int(rec.rows_on_disk)
    if error is None and not stop_requested and analysis and len(result.time):
        try:
            summary["analysis"], summary["plots"] = __import__(
                "orchestrator.analysis", fromlist=["analyze"]).analyze(result, scenario, out, plots and out is not None,
                                                                  worker=worker)
            if scenario.analysis.get("animate") and plots and out is not None and rec.path is not None:
                summary["animation"] = _animation(out)
        except Exception as exc:  # the run itself succeeded: say so, keep the data
            summary["analysis_error"] = f"{type(exc).__name__}: {exc}"
            if out is not None:
                _write_summary_or_say(out / "summary.json", summary, None)
            raise
    if out is not None:
        error = _write_summary_or_say(out / "summary.json", summary, error)
    if error is not None:
        raise error
    return result


def _animation(out: Path) -> dict:
    """``[analysis] animate = true``: ``out/crawl.gif`` from the run's results.csv (``worm-cosim animate``,
    20 frames per second of real time); a failure is reported in the summary, the run's data are kept."""
    from .animate import crawl_gif

    a, why = crawl_gif(out)
    return {"error": why} if a is None else {"file": a.path.name, "frames": a.frames}


def _write_summary_or_say(path: Path, summary: dict, error: Optional[BaseException]):
    """Write summary.json; if even that fails (full disk), the error says so and what is kept."""
    try:
        write_summary(path, summary)
    except OSError as exc:
        kept = f"{path.parent / 'results.csv'} holds {summary.get('rows_in_csv', 0)} complete rows"
        why = f"{error}; " if error is not None else ""
        return ResultWriteError(f"{why}cannot write {path}: {exc.strerror or exc}; {kept}")
    return error
