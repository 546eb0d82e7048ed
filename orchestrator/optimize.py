"""Gait optimisation: a scenario's ``[optimize]`` section solved by differential evolution.

::

    [optimize]
    objective = "metrics.steady_speed_m_s"   # a metric (below)
    sense = "maximize"                        # or "minimize"
    budget = 60                               # most runs (evaluations); --budget overrides
    seed = 1
    popsize = 5                               # population = popsize * number of variables
    [optimize.variables]                      # any parameter a sweep could set, with bounds
    "controller.protrusion_time" = { min = 0.4, max = "3 s" }
    [[optimize.constraints]]                  # min and/or max; units allowed
    metric = "max.pneumatics.p_central"
    max = "3.3 psi"
    # penalty = 1e-4                          # optional: a penalty (objective units per unit of
    #                                         # violation) instead of scipy's NonlinearConstraint

A *metric* is ``final.C.V``, ``max.C.V``, ``min.C.V`` or ``mean.C.V`` of a signal ``C.V`` over the
run (recorded automatically), or a dotted path into the scenario's analysis summary
(``average_speed_m_s``, ``metrics.steady_speed_m_s``, ``actuators.central.rmse_window_psi``).

How it runs: ``scipy.optimize.differential_evolution`` with ``vectorized=True`` hands over a whole
generation at once; the generation's new points run across ``workers`` processes through the run
path of sweeps (``orchestrator.run_scenario``, or the batch engine ``orchestrator/batch.py`` in
``sweep``'s chunks when the scenario is eligible: its final values when every metric is a
``final.*`` value, else, in the closed loop, its recorded signals, analysed point by point as
``run_scenario`` does, ``evaluate_recorded``), in the sweep's worker pool
(``orchestrator/workerpool.py``): a worker that dies (killed, or a native crash in an FMU binary)
fails only the run it held, recorded as failed, and a fresh worker takes its place; SIGTERM or Ctrl-C stop the search and terminate the workers.
Constraints are scipy ``NonlinearConstraint`` s (feasibility first, no weights to tune) fed from the
same runs.  Every finished run is appended to ``history.csv`` at once; running again into the same
folder replays the same (seeded) search and takes every point already recorded from the table,
keyed by its exact parameter vector, so a killed optimisation loses nothing and a larger budget
continues it; a smaller budget replays only the search's first runs, and the optimum is the best of
those (``optimum.json``'s ``note`` says the history holds more).  A folder holding a different problem is refused (``--restart`` discards it).
``optimum.json`` holds the best feasible point within the budget, ``convergence.png`` the search.
"""
from __future__ import annotations

import copy
import csv
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from .errors import ScenarioError
from .progress import Progress
from .recorder import write_summary
from .scenario import load_scenario
from .units import to_si

SIGNAL_STATS = ("final", "max", "min", "mean")
SENSES = ("maximize", "minimize")


@dataclass
class Variable:
    name: str
    lo: float
    hi: float


@dataclass
class Constraint:
    metric: str
    lo: float = -math.inf
    hi: float = math.inf
    penalty: Optional[float] = None

    def violation(self, value: float) -> float:
        if value is None or not math.isfinite(value):
            return math.inf
        return max(0.0, self.lo - value) + max(0.0, value - self.hi)


@dataclass
class Problem:
    variables: List[Variable]
    objective: str
    sense: str
    constraints: List[Constraint]
    budget: int
    seed: int
    popsize: int
    options: Dict[str, object] = field(default_factory=dict)

    @property
    def names(self) -> List[str]:
        return [v.name for v in self.variables]

    @property
    def metrics(self) -> List[str]:
        out = [self.objective]
        for c in self.constraints:
            if c.metric not in out:
                out.append(c.metric)
        return out

    @property
    def population(self) -> int:
        return self.popsize * len(self.variables)


# ---------------------------------------------------------------- the [optimize] section
def _number(value, where: str, path) -> float:
    try:
        v, _ = to_si(value)
        return float(v)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"[optimize] {where}: {exc}", path) from None


def _check_metric(scenario, metric: str, where: str) -> None:
    from .sweep import _check_target

    head, _, rest = metric.partition(".")
    if head in SIGNAL_STATS:
        if not rest:
            raise ScenarioError(f"{where}: {metric!r} needs a signal, e.g. {head}.worm_dynamics.x_cm",
                                scenario.path)
        _check_target(scenario, rest, where, causalities=("output", "input"))
    elif not metric:
        raise ScenarioError(f"{where}: empty metric", scenario.path)


def parse_problem(scenario, budget: Optional[int] = None) -> Problem:
    """The ``[optimize]`` section of a loaded scenario, checked (names, bounds, metrics)."""
    from .sweep import _check_target

    path = scenario.path
    sec = scenario.raw.get("optimize")
    if not isinstance(sec, dict) or not sec:
        raise ScenarioError("the scenario has no [optimize] section: add one with objective, budget and "
                            "[optimize.variables] (docs/optimize.md; e.g. scenarios/optimize_gait.toml)", path)
    known = {"objective", "sense", "budget", "seed", "popsize", "variables", "constraints", "mutation",
             "recombination", "tol", "strategy"}
    for key in sec:
        if key not in known:
            from .scenario import _close

            raise ScenarioError(f"[optimize] unknown key {key!r}{_close(key, known)}", path)
    variables = []
    for name, spec in dict(sec.get("variables", {})).items():
        _check_target(scenario, name, f"[optimize.variables] {name!r}")
        if not (isinstance(spec, dict) and {"min", "max"} <= set(spec)):
            raise ScenarioError(f"[optimize.variables] {name!r}: give {{ min = ..., max = ... }}", path)
        lo, hi = _number(spec["min"], f"{name} min", path), _number(spec["max"], f"{name} max", path)
        if not lo < hi:
            raise ScenarioError(f"[optimize.variables] {name!r}: min {lo:g} must be below max {hi:g}", path)
        variables.append(Variable(name, lo, hi))
    if not variables:
        raise ScenarioError("[optimize] needs at least one entry in [optimize.variables]", path)
    objective = sec.get("objective")
    if not isinstance(objective, str):
        raise ScenarioError("[optimize] objective = \"<metric>\" is missing (e.g. \"average_speed_m_s\")", path)
    _check_metric(scenario, objective, "[optimize] objective")
    sense = str(sec.get("sense", "maximize"))
    if sense not in SENSES:
        raise ScenarioError(f"[optimize] sense = {sense!r}: expected maximize or minimize", path)
    constraints = []
    for k, c in enumerate(sec.get("constraints", [])):
        where = f"[[optimize.constraints]] #{k + 1}"
        if not isinstance(c, dict) or "metric" not in c or not ({"min", "max"} & set(c)):
            raise ScenarioError(f"{where}: give metric = \"...\" and min and/or max", path)
        _check_metric(scenario, str(c["metric"]), where)
        lo = _number(c["min"], f"{where} min", path) if "min" in c else -math.inf
        hi = _number(c["max"], f"{where} max", path) if "max" in c else math.inf
        pen = _number(c["penalty"], f"{where} penalty", path) if "penalty" in c else None
        constraints.append(Constraint(str(c["metric"]), lo, hi, pen))
    b = int(budget if budget is not None else sec.get("budget", 0))
    popsize = int(sec.get("popsize", 5))
    problem = Problem(variables, objective, sense, constraints, b, int(sec.get("seed", 0)), popsize,
                      {k: sec[k] for k in ("mutation", "recombination", "tol", "strategy") if k in sec})
    if popsize < 2:
        raise ScenarioError("[optimize] popsize must be at least 2", path)
    if b < problem.population:
        gen = (f"one generation ({problem.population} runs = popsize {popsize} x {len(variables)} variables in "
               f"[optimize] of {path})")
        if budget is not None:  # the flag gave it: name the flag, not the file
            raise ScenarioError(f"--budget {b} is less than {gen}; raise --budget")
        if "budget" not in sec:
            raise ScenarioError(f"[optimize] has no budget (most runs); add budget = N of at least "
                                f"{problem.population} runs (one generation: popsize {popsize} x {len(variables)} "
                                f"variables), or give --budget", path)
        raise ScenarioError(f"[optimize] budget = {b} is less than one generation ({problem.population} runs = "
                            f"popsize {popsize} x {len(variables)} variables); raise the budget (or --budget)", path)
    return problem


# ---------------------------------------------------------------- one point
#: the unit of an analysis-summary metric, from its name's suffix (``steady_speed_m_s``: m/s)
SUFFIX_UNITS = (("_m_s", "m/s"), ("_cm_s", "cm/s"), ("_psi", "psi"), ("_pa", "Pa"), ("_cm", "cm"), ("_m", "m"),
                ("_hz", "Hz"), ("_s", "s"))


def unit_of(scenario, name: str) -> str:
    """The unit of a metric (``max.pneumatics.p_central``: the variable table's, SI) or of a parameter
    (``controller.protrusion_time``), for people; "" when it has none (or is dimensionless)."""
    head, _, rest = name.partition(".")
    comp, _, var = (rest if head in SIGNAL_STATS else name).partition(".")
    spec = scenario.components.get(comp) if var else None
    if spec is not None and var in spec.info.variables:
        unit = spec.info.variables[var].unit or ""
        return "" if unit == "1" else unit
    last = name.rsplit(".", 1)[-1].lower()
    return next((u for suffix, u in SUFFIX_UNITS if last.endswith(suffix)), "")


def with_unit(value: float, unit: str) -> str:
    """``20891.2 Pa``: the value to 6 significant digits and its unit."""
    return f"{value:.6g}" + (f" {unit}" if unit else "")


def metric_value(metric: str, result, analysis: Optional[dict]) -> float:
    """The value of a metric from a run's recorded signals or its analysis summary."""
    head, _, rest = metric.partition(".")
    if head in SIGNAL_STATS and rest in result:
        x = np.asarray(result[rest], dtype=float)
        return float({"final": x[-1], "max": np.max(x), "min": np.min(x), "mean": np.mean(x)}[head])
    node = analysis or {}
    for part in metric.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(f"metric {metric!r} is not in the analysis summary"
                           f"{' (keys: ' + ', '.join(list(node)[:12]) + ')' if isinstance(node, dict) else ''}")
        node = node[part]
    if node is None:
        return float("nan")
    return float(node)


def evaluate_point(args):
    """Worker: one run; returns (index, {metric: value} or None, error text or None, seconds).

    The same run path as ``orchestrator.sweep._run_point`` (one scenario loaded with the point's
    overrides, ``run_scenario`` without files), with the analysis kept for the metrics.
    """
    source, index, point, metrics, fmu_dir, base_overrides = args
    from . import run_scenario
    from .sweep import point_scenario

    t0 = time.perf_counter()
    try:
        sc = _with_metric_signals(point_scenario(source, point, base_overrides, fmu_dir), metrics)
        res = run_scenario(sc, None, keep=True, write_csv=False, plots=False, analysis=_needs_analysis(metrics))
        if res.summary["status"] != "completed":  # Ctrl-C / SIGTERM inside the point: not a result
            return index, None, res.summary["status"], time.perf_counter() - t0
        analysis = res.summary.get("analysis")
        return index, {m: metric_value(m, res, analysis) for m in metrics}, None, time.perf_counter() - t0
    except Exception as exc:  # recorded, the search goes on (the point counts as infeasible)
        return index, None, f"{type(exc).__name__}: {exc}".replace("\n", " | "), time.perf_counter() - t0


def _with_metric_signals(sc, metrics: Sequence[str]):
    """The point's scenario recording also the signals its ``max.``/``min.``/... metrics need."""
    have = set(sc.record)
    for m in metrics:
        head, _, rest = m.partition(".")
        if head in SIGNAL_STATS and "." in rest and tuple(rest.split(".", 1)) not in have:
            sc.record.append(tuple(rest.split(".", 1)))
            have.add(tuple(rest.split(".", 1)))
    return sc


def _needs_analysis(metrics: Sequence[str]) -> bool:
    return any(m.partition(".")[0] not in SIGNAL_STATS for m in metrics)


def evaluate_recorded(args):
    """Worker: a list of points in one recorded run of the closed-loop batch engine
    (``orchestrator.batch.run_scenarios``), then per point what ``evaluate_point`` does after its run:
    the analysis ``run_scenario`` makes (``analysis.analyze`` on the point's own scenario) and the
    metrics.  One (index, values or None, error or None, seconds) per point: a point whose analysis
    fails, or whose recorded signals are not finite (the FMU run stops there), fails alone."""
    source, items, metrics, fmu_dir, base_overrides = args
    from .analysis import analyze
    from .batch import run_scenarios
    from .errors import SignalError
    from .sweep import point_scenario

    t0 = time.perf_counter()
    try:
        scenarios = [_with_metric_signals(point_scenario(source, p, base_overrides, fmu_dir), metrics)
                     for _, p in items]
        runs = run_scenarios(scenarios, [], record=True)
    except Exception as exc:  # the whole chunk is recorded as failed, with the reason
        msg = f"{type(exc).__name__}: {exc}".replace("\n", " | ")
        return [(i, None, msg, 0.0) for i, _ in items]
    shared = (time.perf_counter() - t0) / max(1, len(items))
    out = []
    for (i, _), sc, (_, res) in zip(items, scenarios, runs):
        t1 = time.perf_counter()
        try:
            bad = ~np.isfinite(res.data[:, 1:])
            if bad.any():
                r, c = np.argwhere(bad)[0]
                comp, var = res.columns[1 + c].split(".", 1)
                raise SignalError(comp, var, float(res.data[r, 1 + c]), float(res.time[r]))
            analysis = analyze(res, sc, None, False)[0] if _needs_analysis(metrics) and len(res.time) else None
            values = {m: metric_value(m, res, analysis) for m in metrics}
            out.append((i, values, None, shared + time.perf_counter() - t1))
        except Exception as exc:  # recorded, the search goes on (the point counts as infeasible)
            out.append((i, None, f"{type(exc).__name__}: {exc}".replace("\n", " | "),
                        shared + time.perf_counter() - t1))
    return out


def batch_usable(scenario, problem: Problem) -> str:
    """'' when a generation can run in the batch engine, else why not."""
    from .batch import eligible

    reason = eligible(scenario, [v.name for v in problem.variables])
    if reason:
        return reason
    others = [m for m in problem.metrics if not m.startswith("final.")]
    if others and "pneumatics" not in scenario.components:
        return (f"the batch engine records signals in the closed loop only (Section III: final values only), "
                f"not {', '.join(others)}")
    if any(v.name.startswith(("worm_dynamics.", "pneumatics.")) for v in problem.variables):
        return "the batch engine batches points with one body and plant (the variables change them)"
    return ""


# ---------------------------------------------------------------- history
class History:
    """``history.csv``: one row per finished run, written at once; the cache of the search."""

    def __init__(self, path: Path, problem: Problem):
        self.path = path
        self.problem = problem
        self.header = ["eval"] + problem.names + problem.metrics + ["status", "error", "seconds"]
        self.rows: List[dict] = []
        self.cache: Dict[Tuple[float, ...], Optional[Dict[str, float]]] = {}
        if path.exists():
            with open(path, newline="") as fh:
                for r in csv.DictReader(fh):
                    if r.get("status") not in ("ok", "failed"):
                        continue  # a torn last line of a killed run
                    try:
                        key = tuple(float(r[n]) for n in problem.names)
                        vals = {m: float(r[m]) for m in problem.metrics} if r["status"] == "ok" else None
                    except (KeyError, ValueError):
                        continue
                    self.rows.append(r)
                    self.cache[key] = vals
            self._rewrite()
        else:
            with open(path, "w", newline="") as fh:
                csv.writer(fh).writerow(self.header)
        self.recorded = len(self.rows)

    def _rewrite(self):
        from .recorder import write_atomic

        def fill(fh):
            w = csv.DictWriter(fh, self.header, extrasaction="ignore")
            w.writeheader()
            w.writerows(self.rows)

        write_atomic(self.path, fill)

    def append(self, key, values, error, secs):
        row = {"eval": len(self.rows)}
        row.update({n: repr(float(v)) for n, v in zip(self.problem.names, key)})
        if values is None:
            row.update({m: "" for m in self.problem.metrics})
            row.update(status="failed", error=error or "", seconds=f"{secs:.3f}")
        else:
            row.update({m: repr(float(values[m])) for m in self.problem.metrics})
            row.update(status="ok", error="", seconds=f"{secs:.3f}")
        with open(self.path, "a", newline="") as fh:
            csv.DictWriter(fh, self.header, extrasaction="ignore").writerow(row)
            fh.flush()
            os.fsync(fh.fileno())
        self.rows.append(row)
        self.cache[tuple(key)] = values


class Stopped(Exception):
    """A run was stopped by Ctrl-C / SIGTERM: the search ends, the history keeps what finished."""


class Evaluator:
    """Turns a DE generation (N x S array) into metrics: history first, then runs for the rest."""

    def __init__(self, problem: Problem, history: History, run_many: Callable, bar: Optional[Progress] = None):
        self.problem = problem
        self.history = history
        self.run_many = run_many  # run_many([(index, point)]) -> iterable of (index, values, error, secs)
        self.computed = 0
        self.reused = 0
        self.failed = 0
        self.bar = bar
        self._seen = set()   # every point this search asked for: the runs within its budget

    def metrics_for(self, X: np.ndarray) -> List[Optional[Dict[str, float]]]:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[0] != len(self.problem.variables):
            X = X.T
        keys = [tuple(float(v) for v in X[:, j]) for j in range(X.shape[1])]
        todo = []
        for k in dict.fromkeys(keys):
            if k in self.history.cache:
                if k not in self._seen:
                    self.reused += 1
            else:
                todo.append(k)
            self._seen.add(k)
        if todo:
            points = [(i, dict(zip(self.problem.names, k))) for i, k in enumerate(todo)]
            for index, values, error, secs in self.run_many(points):
                if values is None and error and error.startswith("stopped"):
                    raise Stopped(error)
                self.history.append(todo[index], values, error, secs)
                self.computed += 1
                self.failed += values is None
                if self.bar is not None:
                    self.bar.update(self.computed + self.reused)
        return [self.history.cache[k] for k in keys]

    def energy(self, X) -> np.ndarray:
        sign = -1.0 if self.problem.sense == "maximize" else 1.0
        out = []
        for vals in self.metrics_for(X):
            if vals is None or not math.isfinite(vals[self.problem.objective]):
                out.append(math.inf)
                continue
            e = sign * vals[self.problem.objective]
            for c in self.problem.constraints:
                if c.penalty is not None:
                    e += c.penalty * c.violation(vals[c.metric])
            out.append(e)
        return np.array(out)

    def constraint_values(self, X) -> np.ndarray:
        hard = [c for c in self.problem.constraints if c.penalty is None]
        vals = self.metrics_for(X)
        return np.array([[math.inf if v is None or not math.isfinite(v[c.metric]) else v[c.metric] for v in vals]
                         for c in hard])


def feasible(problem: Problem, values: Optional[Dict[str, float]]) -> bool:
    return values is not None and math.isfinite(values[problem.objective]) and all(
        c.violation(values[c.metric]) == 0.0 for c in problem.constraints)


def best_of(problem: Problem, history: History, within: Optional[set] = None):
    """(parameter vector, metrics) of the best feasible recorded run (of the points in ``within``
    when given), or None."""
    sign = 1.0 if problem.sense == "maximize" else -1.0
    best = None
    for key, vals in history.cache.items():
        if within is not None and key not in within:
            continue
        if feasible(problem, vals) and (best is None or sign * vals[problem.objective] > sign * best[1][problem.objective]):
            best = (key, vals)
    return best


# ---------------------------------------------------------------- the search
def _fingerprint(scenario, problem: Problem, execution: bool = False) -> str:
    """What the runs in history.csv depend on; not the budget (a larger one continues the same search)
    nor the execution mode (the in-process classes, the binaries and the batch engine give the same
    bits), unless ``execution`` (how releases before 2026-12 computed it, still accepted)."""
    from .sweep import fingerprint

    sc = copy.copy(scenario)
    raw = copy.deepcopy(scenario.raw)
    raw.get("optimize", {}).pop("budget", None)
    if not execution and isinstance(raw.get("simulation"), dict):
        raw["simulation"].pop("execution", None)
    sc.raw = raw
    spec = {"variables": [(v.name, v.lo, v.hi) for v in problem.variables], "objective": problem.objective,
            "sense": problem.sense, "constraints": [(c.metric, c.lo, c.hi, c.penalty) for c in problem.constraints],
            "seed": problem.seed, "popsize": problem.popsize, "options": problem.options}
    return fingerprint(sc, problem.names, [spec], problem.metrics)


def _pool(box: dict, fn: Callable, workers: int):
    """One worker pool for the whole search (started on first use, closed at the end)."""
    from .workerpool import WorkerPool

    if "pool" not in box:
        box["pool"] = WorkerPool(fn, workers)
    return box["pool"]


def _worker_error(error: Optional[str]) -> Optional[str]:
    """A run a worker reports as stopped was stopped by a signal to that worker alone (the search's
    own stop is the parent's): a failed run, not the end of the search."""
    if error and error.startswith("stopped"):
        return f"the worker was {error} while running this point"
    return error


def _runner(src, problem: Problem, fmu_dir, overrides, workers: int, use_batch: bool, scheduler, pool_box):
    """run_many(points): the generation's new points, through the batch engine, Dask or processes."""
    metrics = problem.metrics

    def run_many(points):
        if use_batch:
            from .sweep import _run_chunk

            # final values only: the batch's finals; any other metric: a recorded batch run, analysed
            finals_only = all(m.startswith("final.") for m in metrics)
            fn = _run_chunk if finals_only else evaluate_recorded
            what = [m[len("final."):] for m in metrics] if finals_only else metrics
            n_chunks = max(1, min(workers, len(points)))
            chunks = [points[k::n_chunks] for k in range(n_chunks)]
            jobs = [(src, c, what, fmu_dir, dict(overrides)) for c in chunks if c]
            if len(jobs) == 1:
                results = iter([fn(jobs[0])])
            else:
                pool = _pool(pool_box, fn, workers)
                results = (chunk if death is None else [(i, None, death, 0.0) for i, _ in job[1]]
                           for job, chunk, death in pool.run(jobs))
            for chunk in results:
                for i, vals, err, secs in chunk:
                    if finals_only and vals is not None:
                        vals = {f"final.{f}": v for f, v in vals.items()}
                    yield i, vals, err, secs
            return
        jobs = [(src, i, p, metrics, fmu_dir, dict(overrides)) for i, p in points]
        if scheduler:
            from .distributed import map_on_dask

            yield from map_on_dask(scheduler, evaluate_point, jobs)
        elif workers == 1 or len(jobs) == 1:
            for j in jobs:
                yield evaluate_point(j)
        else:
            pool = _pool(pool_box, evaluate_point, workers)
            for job, r, death in pool.run(jobs):
                if death is not None:  # killed, or crashed natively: this run failed, the search goes on
                    yield job[1], None, death, 0.0
                else:
                    yield r[0], r[1], _worker_error(r[2]), r[3]

    return run_many


def _seed_kw(fn, seed: int) -> dict:
    """scipy >= 1.15 takes ``rng``, older ones ``seed``: the same seeded search either way."""
    import inspect

    return {"rng" if "rng" in inspect.signature(fn).parameters else "seed": np.random.default_rng(seed)}


def run_optimize(source, out_dir, workers: Optional[int] = None, overrides=None, fmu_dir=None, budget=None,
                 batch: Optional[bool] = None, scheduler: Optional[str] = None, restart: bool = False,
                 progress=None) -> dict:
    """Solve the scenario's ``[optimize]`` problem; returns the content of ``optimum.json``.

    ``batch=None`` uses the batch engine when the scenario and the metrics allow it (and says so in
    ``optimum.json``), ``True`` insists on it, ``False`` always runs the FMUs.
    """
    from scipy.optimize import NonlinearConstraint, differential_evolution

    scenario = load_scenario(source, overrides, fmu_dir)
    problem = parse_problem(scenario, budget)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out {out} is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    fp = _fingerprint(scenario, problem)
    meta, table = out / "problem.json", out / "history.csv"
    if table.exists():
        old = json.loads(meta.read_text()).get("fingerprint") if meta.exists() else None
        if old != fp and old != _fingerprint(scenario, problem, execution=True):
            if not restart:
                raise ScenarioError(f"{table} holds the runs of a different optimisation (the scenario, the "
                                    f"[optimize] section, the overrides or the FMUs changed); use another --out, "
                                    f"or --restart to discard them")
            table.unlink()
    units = {n: unit_of(scenario, n) for n in [*problem.names, problem.objective, *problem.metrics]}
    write_summary(meta, {"fingerprint": fp, "scenario": str(scenario.path), "overrides": dict(overrides or {}),
                         "variables": {v.name: [v.lo, v.hi] for v in problem.variables},
                         "objective": problem.objective, "sense": problem.sense,
                         "constraints": [c.__dict__ for c in problem.constraints]})
    reason = batch_usable(scenario, problem)
    if batch and reason:
        raise ScenarioError(f"--batch: {reason}", scenario.path)
    use_batch = not reason if batch is None else bool(batch)
    workers = workers or os.cpu_count() or 1
    history = History(table, problem)
    bar = Progress(problem.budget, f"optimize {scenario.name}", enabled=progress, delay=0.0 if progress else 2.0)
    pool_box: dict = {}
    src = str(scenario.path) if scenario.path else scenario.raw
    ev = Evaluator(problem, history, _runner(src, problem, fmu_dir, dict(overrides or {}), workers, use_batch,
                                             scheduler, pool_box), bar)
    S = problem.population
    maxiter = problem.budget // S - 1
    hard = [c for c in problem.constraints if c.penalty is None]
    cons = ()
    if hard:
        cons = (NonlinearConstraint(ev.constraint_values, [c.lo for c in hard], [c.hi for c in hard]),)
    t0 = time.perf_counter()
    status, message, nit = "completed", "", 0
    from .sweep import _Stopped, _stop_on_signals

    try:
        with _stop_on_signals() as stopped:  # the parent's SIGTERM / Ctrl-C: stop, close the workers
            try:
                res = differential_evolution(
                    ev.energy, [(v.lo, v.hi) for v in problem.variables], maxiter=maxiter, popsize=problem.popsize,
                    **_seed_kw(differential_evolution, problem.seed), init="latinhypercube", polish=False, updating="deferred",
                    vectorized=True, constraints=cons, tol=float(problem.options.get("tol", 0.0)),
                    mutation=problem.options.get("mutation", (0.5, 1.0)),
                    recombination=float(problem.options.get("recombination", 0.7)),
                    strategy=str(problem.options.get("strategy", "best1bin")))
                message, nit = str(res.message), int(res.nit)
            except _Stopped:
                pass
            if stopped:
                status, message = f"stopped ({stopped[0]})", "stopped; rerun into the same --out to continue"
    except Stopped as exc:  # a run in this process was stopped by the signal
        status, message = str(exc), "stopped; rerun into the same --out to continue"
    finally:
        if "pool" in pool_box:
            pool_box["pool"].close()
    wall = time.perf_counter() - t0
    bar.close(f"optimize {scenario.name}: {ev.computed} runs, {ev.reused} reused, {wall:.1f} s")
    # a history from a larger budget holds runs this search never asked for: they are not its result
    # (the search of this budget replays the history's first runs; the optimum is the best of those)
    beyond = len(set(history.cache) - ev._seen)
    within = ev._seen if beyond else None
    best = best_of(problem, history, within)
    summary = {
        "scenario": scenario.name, "status": status, "objective": problem.objective, "sense": problem.sense,
        "engine": "batch" if use_batch else ("fmu, " + scenario.execution),
        "engine_note": "" if use_batch else reason,
        "evaluations": {"budget": problem.budget, "population": S, "generations": maxiter + 1,
                        "computed": ev.computed, "reused": ev.reused, "failed": ev.failed,
                        "recorded": len(history.rows), "in_budget": len(ev._seen)},
        "workers": workers, "wall_time_s": wall, "de_message": message, "de_iterations": nit,
        "seed": problem.seed,
        "bounds": {v.name: [v.lo, v.hi] for v in problem.variables},
        "units": units,
    }
    notes = []
    if beyond:
        notes.append(f"history.csv holds {len(history.rows)} runs, more than the {len(ev._seen)} this search of "
                     f"budget {problem.budget} visits: the optimum is the best of those {len(ev._seen)} "
                     f"(raise --budget to search on; the other {beyond} are not used)")
    if best is None:
        summary["optimum"] = None
        notes.append("no feasible run recorded" + (" within the budget" if beyond else ""))
    summary["note"] = "; ".join(notes)
    if best is not None:
        key, vals = best
        span = {v.name: v.hi - v.lo for v in problem.variables}
        summary["optimum"] = {
            "parameters": dict(zip(problem.names, key)),
            "objective": vals[problem.objective],
            "metrics": vals,
            "constraints": [{"metric": c.metric, "min": c.lo if math.isfinite(c.lo) else None,
                             "max": c.hi if math.isfinite(c.hi) else None, "value": vals[c.metric],
                             "at_limit": bool(min(abs(vals[c.metric] - c.lo), abs(vals[c.metric] - c.hi))
                                            <= 0.02 * max(abs(c.lo) if math.isfinite(c.lo) else 0,
                                                          abs(c.hi) if math.isfinite(c.hi) else 0))}
                            for c in problem.constraints],
            "at_bound": [v.name for v, x in zip(problem.variables, key)
                         if min(x - v.lo, v.hi - x) <= 0.01 * span[v.name]],
        }
    try:
        summary["plots"] = [str(plot_convergence(history, problem, out / "convergence.png", within,
                                                   unit=units[problem.objective]))]
    except Exception as exc:  # keep the results whatever the plot does
        summary["plot_error"] = f"{type(exc).__name__}: {exc}"
    write_summary(out / "optimum.json", summary)
    return summary


def convergence(history: History, problem: Problem, within: Optional[set] = None):
    """Per recorded run (of the points in ``within`` when given): (objective or nan, feasible, best
    feasible so far or nan)."""
    sign = 1.0 if problem.sense == "maximize" else -1.0
    obj, ok, best = [], [], []
    cur = math.nan
    for r in history.rows:
        key = tuple(float(r[n]) for n in problem.names)
        if within is not None and key not in within:
            continue
        vals = history.cache.get(key)
        f = feasible(problem, vals)
        y = vals[problem.objective] if vals is not None else math.nan
        obj.append(y)
        ok.append(f)
        if f and (math.isnan(cur) or sign * y > sign * cur):
            cur = y
        best.append(cur)
    return np.array(obj, dtype=float), np.array(ok, dtype=bool), np.array(best, dtype=float)


def plot_convergence(history: History, problem: Problem, path: Path, within: Optional[set] = None,
                     unit: str = "") -> Path:
    """``convergence_figure`` saved to ``path``."""
    import matplotlib.pyplot as plt

    fig = convergence_figure(history, problem, within, unit)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def convergence_figure(history: History, problem: Problem, within: Optional[set] = None, unit: str = ""):
    """The figure of ``convergence.png``: each run's objective and the best so far; ``unit``: the
    objective's (``unit_of``), on the y axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    obj, ok, best = convergence(history, problem, within)
    n = np.arange(1, len(obj) + 1)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(n[ok], obj[ok], "o", ms=3, color="tab:blue", alpha=0.6, label="feasible run")
    if (~ok).any():
        ax.plot(n[~ok], obj[~ok], "x", ms=4, color="tab:red", alpha=0.6, label="infeasible / failed")
    ax.step(n, best, where="post", color="k", lw=1.5, label="best feasible so far")
    ax.set_xlabel("evaluation")
    ax.set_ylabel(f"{problem.objective} [{unit}]" if unit else f"{problem.objective} (no unit)")
    import textwrap

    title = f"{problem.sense} {problem.objective} over {', '.join(problem.names)}"
    ax.set_title("\n".join(textwrap.wrap(title, 90)), fontsize=9)  # many variables: wrapped, not clipped
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
