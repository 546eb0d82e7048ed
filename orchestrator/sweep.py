"""Parameter sweeps: a scenario's ``[sweep]`` table run across worker processes.

::

    [sweep]
    kind = "grid"                  # grid (every combination), list (the i-th values together),
                                   # random or lhs (samples = N, seed = S, parameters as { min, max })
    [sweep.parameters]
    "controller.ff_frequency" = { start = 0.2, stop = 2.0, num = 10 }
    "controller.friction_frequency" = [0.2, 0.4, 0.6]
    "worm_dynamics.m1,worm_dynamics.m2" = [0.1, 0.2]     # one value set on several parameters
    [sweep.outputs]
    final = ["worm_dynamics.x1"]   # value at the end of each run, one column each
    [sweep.plot]
    kind = "heatmap"               # heatmap (x, y, z) or curve (x, z, optional group)
    x = "controller.friction_frequency"
    y = "controller.ff_frequency"
    z = "worm_dynamics.x1"

Each finished point is appended to ``sweep.csv`` at once (a killed sweep keeps
them): its swept parameters as the SI numbers the FMUs got, its outputs, status,
error and seconds, each header with the unit the FMU declares (``controller.phi
[rad]``; :func:`read_table` keys the rows by the bare names); running the same sweep again into the same folder computes only the
missing points.  A point that fails is recorded with its error and the sweep
goes on.
"""
from __future__ import annotations

import csv
import itertools
import math
import os
import re
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from .errors import ScenarioError
from .progress import Progress
from .recorder import write_atomic, write_summary
from .scenario import load_scenario


def _at(scenario, table: str, key=None):
    """(path, line) of ``[table] key`` for an error: in the scenario's file, or in the file it extends
    that holds it (a [sweep] inherited through ``extends``); the table's line when the key is in
    none of them; line None when the table is not either."""
    from .scenario import find_line

    return find_line(scenario.path, table, key)


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _values(key, spec, scenario):
    if isinstance(spec, list):
        if not spec:
            raise ScenarioError(f"[sweep.parameters] {key!r} = []: give at least one value", *_at(scenario, "sweep.parameters", key))
        return spec
    if isinstance(spec, dict) and {"start", "stop", "num"} <= set(spec):
        extra = set(spec) - {"start", "stop", "num"}
        if extra:
            raise ScenarioError(f"[sweep.parameters] {key!r}: unknown key {sorted(extra)[0]!r} (give start, stop, num)",
                                *_at(scenario, "sweep.parameters", key))
        if not (_number(spec["start"]) and _number(spec["stop"])):
            raise ScenarioError(f"[sweep.parameters] {key!r}: start = {spec['start']!r}, stop = {spec['stop']!r} "
                                f"must be finite numbers", *_at(scenario, "sweep.parameters", key))
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= 10 ** 7:
            raise ScenarioError(f"[sweep.parameters] {key!r}: num = {num!r} must be a whole number of points "
                                f">= 1", *_at(scenario, "sweep.parameters", key))
        return [float(v) for v in np.linspace(float(spec["start"]), float(spec["stop"]), num)]
    raise ScenarioError(f"[sweep.parameters] {key!r}: give a list or {{ start, stop, num }}", *_at(scenario, "sweep.parameters", key))


def points_of(scenario) -> Tuple[List[str], List[Dict[str, object]]]:
    """The sweep's parameter keys and its points (each a dict key -> value)."""
    from .scenario import _close

    sw = scenario.sweep
    for key in sw:
        if key not in SWEEP_KEYS:
            raise ScenarioError(f"unknown key sweep.{key}{_close(key, SWEEP_KEYS)}", *_at(scenario, "sweep", key))
    params = sw.get("parameters", {})
    if not isinstance(params, dict) or not params:
        raise ScenarioError("the scenario has no [sweep.parameters]", *_at(scenario, "sweep"))
    keys = list(params)
    kind = sw.get("kind", "grid")
    if kind not in SWEEP_KINDS:
        raise ScenarioError(f"[sweep] kind = {kind!r} is not {', '.join(SWEEP_KINDS[:-1])} or {SWEEP_KINDS[-1]}"
                            f"{_close(str(kind), SWEEP_KINDS)}", *_at(scenario, "sweep", "kind"))
    for key in keys:
        for target in key.split(","):
            _check_target(scenario, target.strip(), f"[sweep.parameters] {key!r}", at=("sweep.parameters", key))
    if kind in ("random", "lhs"):
        return keys, _sample(kind, keys, params, sw, scenario)
    values = [_values(k, params[k], scenario) for k in keys]
    if kind == "grid":
        combos = itertools.product(*values)
    else:
        if len({len(v) for v in values}) != 1:
            raise ScenarioError("[sweep] kind = \"list\" needs lists of equal length", *_at(scenario, "sweep", "kind"))
        combos = zip(*values)
    return keys, [dict(zip(keys, c)) for c in combos]


SWEEP_KEYS = ("kind", "parameters", "outputs", "plot", "samples", "seed")
SWEEP_KINDS = ("grid", "list", "random", "lhs")
SWEEP_PLOT_KEYS = ("kind", "x", "y", "z", "group", "title", "labels", "group_labels", "file", "x_scale", "z_scale")
SWEEP_PLOT_KINDS = ("heatmap", "curve")
_SIM_KEYS = ("stop_time", "step_size", "start_time", "algorithm")


def _check_target(scenario, target: str, where: str, causalities=("parameter", "input"), at=None) -> None:
    """A swept parameter or a recorded output must exist: say which, and the closest names.
    ``at``: (table, key) of the name in the scenario file, for the line."""
    from .scenario import _close

    path = _at(scenario, *at) if at is not None else (scenario.path, None)
    if "." not in target:
        raise ScenarioError(f"{where}: {target!r} must be \"component.variable\"", *path)
    comp, var = target.split(".", 1)
    if comp == "simulation" and "parameter" in causalities:
        if var not in _SIM_KEYS:
            raise ScenarioError(f"{where}: simulation.{var} cannot be swept{_close(var, _SIM_KEYS)}", *path)
        return
    if comp not in scenario.components:
        raise ScenarioError(f"{where}: no component {comp!r}{_close(comp, scenario.components)}", *path)
    info = scenario.components[comp].info
    v = info.variables.get(var)
    if v is None:
        raise ScenarioError(f"{where}: component {comp!r} has no variable {var!r}{_close(var, info.variables)}",
                            *path)
    if v.causality not in causalities:
        raise ScenarioError(f"{where}: {target} is {'an' if v.causality[0] in 'aeiou' else 'a'} {v.causality}; "
                            f"expected {' or '.join(causalities)}", *path)


def _finals(scenario) -> List[str]:
    outputs = scenario.sweep.get("outputs", {})
    if not isinstance(outputs, dict) or set(outputs) - {"final"}:
        raise ScenarioError("[sweep.outputs] takes final = [\"component.variable\", ...] only",
                            *_at(scenario, "sweep.outputs"))
    finals = outputs.get("final", ["{}.{}".format(*scenario.record[0])])
    if not isinstance(finals, list) or not finals or not all(isinstance(f, str) for f in finals):
        raise ScenarioError(f"[sweep.outputs] final = {finals!r} must be a non-empty list of \"component.variable\"",
                            *_at(scenario, "sweep.outputs", "final"))
    return list(finals)


def check_sweep(scenario, keys, finals, overrides) -> None:
    """Everything a sweep names exists, before any point runs (``finals`` as :func:`_finals` gives
    them, which checked ``[sweep.outputs]``'s form)."""
    for f in finals:
        _check_target(scenario, f, "[sweep.outputs] final", causalities=("output", "input"),
                      at=("sweep.outputs", "final"))
    targets = {t.strip() for k in keys for t in k.split(",")}
    clash = sorted(targets & set(overrides or {}))
    if clash:
        raise ScenarioError(f"--set {', '.join(clash)}: swept by [sweep.parameters]; a sweep sets it at every "
                            f"point, so the override would be ignored", scenario.path)
    from .scenario import _close

    plot = scenario.sweep.get("plot", {})
    if not isinstance(plot, dict):
        raise ScenarioError("[sweep.plot] must be a table", *_at(scenario, "sweep", "plot"))
    for key in plot:
        if key not in SWEEP_PLOT_KEYS:
            raise ScenarioError(f"unknown key sweep.plot.{key}{_close(key, SWEEP_PLOT_KEYS)}",
                                *_at(scenario, "sweep.plot", key))
    if "kind" in plot and plot["kind"] not in SWEEP_PLOT_KINDS:
        raise ScenarioError(f"[sweep.plot] kind = {plot['kind']!r} is not one of {', '.join(SWEEP_PLOT_KINDS)}"
                            f"{_close(str(plot['kind']), SWEEP_PLOT_KINDS)}", *_at(scenario, "sweep.plot", "kind"))
    if plot and "z" not in plot:
        raise ScenarioError("[sweep.plot] needs z = one of [sweep.outputs] final", *_at(scenario, "sweep.plot"))
    for axis in ("x", "y", "group"):
        if axis in plot and plot[axis] not in keys:
            raise ScenarioError(f"[sweep.plot] {axis} = {plot[axis]!r} is not a swept parameter"
                                f"{_close(plot[axis], keys)}", *_at(scenario, "sweep.plot", axis))
    if "z" in plot and plot["z"] not in finals:
        raise ScenarioError(f"[sweep.plot] z = {plot['z']!r} is not one of [sweep.outputs] final ({', '.join(finals)})",
                            *_at(scenario, "sweep.plot", "z"))


def _value_key(value):
    try:
        hash(value)
        return type(value), value
    except TypeError:  # a list or a table given as a value: refused below, by its text
        return type(value), repr(value)


def check_points(scenario, keys, points, source=None, overrides=None, fmu_dir=None) -> None:
    """Every point's values pass the loader's checks (units, dimension, bounds, choices), before any
    point runs: the first bad one is one line naming the file and the line of its key in
    [sweep.parameters] (``FILE:LINE: [sweep.parameters] "KEY": VALUE: why``), not a failure per point
    that blames a ``--set`` the user never gave.  A swept ``simulation.*`` key is checked with the
    scenario it makes (``source`` and ``overrides`` loaded with its values: stop_time after start_time,
    a whole number of steps, ...), once per distinct combination of those values."""
    from .scenario import _check_parameter

    def refuse(key, value, why):
        raise ScenarioError(f"[sweep.parameters] \"{key}\": {value!r}: {why}", *_at(scenario, "sweep.parameters", key))

    seen = set()
    sim_keys = [k for k in keys if any(t.strip().startswith("simulation.") for t in k.split(","))]
    for point in points:
        for key in keys:
            value = point[key]
            tag = (key, _value_key(value))
            if tag in seen or key in sim_keys:
                continue
            seen.add(tag)
            for target in key.split(","):
                comp, var = target.strip().split(".", 1)
                spec = scenario.components[comp]
                try:
                    _check_parameter(comp, spec.info, var, value, None, None)
                except ScenarioError as exc:
                    refuse(key, value, exc.message)
    if not sim_keys or source is None:
        return
    combos = set()
    for point in points:
        combo = tuple(_value_key(point[k]) for k in sim_keys)
        if combo in combos:
            continue
        combos.add(combo)
        ov = dict(overrides or {})
        ov.update(_overrides({k: point[k] for k in sim_keys}))
        try:
            load_scenario(source, ov, fmu_dir)
        except ScenarioError as exc:
            # the key whose value the loader blames (its --set form), else the first simulation key
            blamed = next((k for k in sim_keys for t in k.split(",")
                           if isinstance(exc.path, str) and exc.path.startswith(f"--set {t.strip()}=")), sim_keys[0])
            refuse(blamed, point[blamed], exc.message)


def _fmu_ids(scenario) -> Dict[str, str]:
    """Each component's FMU code: the hash pythonfmu names, else the file's own."""
    import hashlib
    import zipfile

    fmus = {}
    for name, spec in scenario.components.items():
        try:
            with zipfile.ZipFile(spec.fmu) as z:
                fmus[name] = z.read("resources/slavemodule.txt").decode().strip()  # names the code's hash
        except (KeyError, OSError, zipfile.BadZipFile):
            fmus[name] = hashlib.sha256(Path(spec.fmu).read_bytes()).hexdigest()
    return fmus


def _hash(raw, keys, points, finals, fmus) -> str:
    import hashlib
    import json

    blob = json.dumps({"scenario": raw, "keys": keys, "points": points, "finals": finals, "fmus": fmus},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def fingerprint(scenario, keys, points, finals) -> str:
    """What the results of a sweep depend on: the scenario (overrides applied), the points, the FMUs' code."""
    raw = {k: v for k, v in scenario.raw.items() if k != "sweep"}
    return _hash(raw, keys, points, finals, _fmu_ids(scenario))


# Settings that choose how the same model code runs, not what it computes (the in-process classes,
# the binaries and the batch engine give the same bits: tests/test_pure_vs_binary.py, test_batch*.py)
_NOT_IDENTITY = ("simulation.execution",)


def _flat(tree, prefix="") -> Dict[str, object]:
    """Nested tables as {"a.b.c": value} (arrays are values)."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def sweep_identity(scenario, keys, points, finals, overrides) -> Tuple[str, dict]:
    """(fingerprint, parts) of a sweep: what its results depend on, without the execution mode.

    The parts (kept in sweep.json) let a refused rerun say what differs."""
    import copy

    raw = copy.deepcopy({k: v for k, v in scenario.raw.items() if k != "sweep"})
    sim = raw.get("simulation")
    if isinstance(sim, dict):
        sim.pop("execution", None)
    fmus = _fmu_ids(scenario)
    given = {k: v for k, v in (overrides or {}).items() if k not in _NOT_IDENTITY}
    parts = {"scenario": _flat(raw),  # overrides applied
             "overrides": given, "keys": list(keys), "points": _hash({}, [], points, [], {}),
             "n_points": len(points), "finals": list(finals), "fmus": fmus}
    import json

    parts = json.loads(json.dumps(parts, default=str))
    return _hash(raw, keys, points, finals, fmus), parts


def _show(v) -> str:
    return "(not set)" if v is _MISSING else repr(v)


_MISSING = object()


def _changes(old: dict, new: dict, limit: int = 3) -> str:
    names = sorted(set(old) | set(new), key=str)
    diff = [f"{n} {_show(old.get(n, _MISSING))} then, {_show(new.get(n, _MISSING))} now" for n in names
            if old.get(n, _MISSING) != new.get(n, _MISSING)]
    return "; ".join(diff[:limit]) + (f"; and {len(diff) - limit} more" if len(diff) > limit else "")


def identity_difference(old: Optional[dict], new: dict) -> str:
    """What differs between the parts of two sweeps, for people ('' if that cannot be told)."""
    if not isinstance(old, dict):
        return ""
    out = []
    if old.get("overrides") != new["overrides"]:
        out.append("the overrides differ: " + _changes(old.get("overrides") or {}, new["overrides"]))
    # the scenario file's own part: what no --set of either run covers
    cli = {k if k.startswith("simulation.") else "components.{}.parameters.{}".format(*k.split(".", 1))
           for k in set(old.get("overrides") or {}) | set(new["overrides"]) if "." in k}
    of, nf = ({k: v for k, v in (d or {}).items() if k not in cli} for d in (old.get("scenario"), new["scenario"]))
    if of != nf:
        out.append("the scenario differs: " + _changes(of, nf))
    if old.get("keys") != new["keys"]:
        out.append(f"the swept parameters differ: {', '.join(old.get('keys') or [])} then, "
                   f"{', '.join(new['keys'])} now")
    elif old.get("points") != new["points"]:
        out.append(f"the points differ ({old.get('n_points')} then, {new['n_points']} now)")
    if old.get("finals") != new["finals"]:
        out.append(f"the outputs differ: {', '.join(old.get('finals') or [])} then, {', '.join(new['finals'])} now")
    if old.get("fmus") != new["fmus"]:
        of, nf = old.get("fmus") or {}, new["fmus"]
        which = sorted(n for n in set(of) | set(nf) if of.get(n) != nf.get(n))
        out.append(f"the FMUs differ: {', '.join(which)} (other model code)")
    return "; ".join(out)


def _sample(kind, keys, params, sw, scenario):
    """``random``: uniform samples; ``lhs``: Latin hypercube (one sample per stratum and axis)."""
    n = sw.get("samples", 0)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 10 ** 7:
        raise ScenarioError(f"[sweep] kind = {kind!r} needs samples = N (a whole number >= 1), got {n!r}",
                            *_at(scenario, "sweep", "samples" if "samples" in sw else "kind"))
    seed = sw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"[sweep] seed = {seed!r} must be a whole number >= 0", *_at(scenario, "sweep", "seed"))
    bounds = []
    for k in keys:
        spec = params[k]
        if not (isinstance(spec, dict) and {"min", "max"} <= set(spec)):
            raise ScenarioError(f"[sweep.parameters] {k!r}: kind = {kind!r} needs {{ min, max }}",
                                *_at(scenario, "sweep.parameters", k))
        if not (_number(spec["min"]) and _number(spec["max"]) and spec["min"] <= spec["max"]):
            raise ScenarioError(f"[sweep.parameters] {k!r}: min = {spec['min']!r}, max = {spec['max']!r} must be "
                                f"finite numbers with min <= max", *_at(scenario, "sweep.parameters", k))
        bounds.append((float(spec["min"]), float(spec["max"])))
    rng = np.random.default_rng(seed)
    if kind == "random":
        u = rng.random((n, len(keys)))
    else:
        u = (np.argsort(rng.random((len(keys), n)), axis=1).T + rng.random((n, len(keys)))) / n
    return [{k: lo + (hi - lo) * float(u[i, j]) for j, (k, (lo, hi)) in enumerate(zip(keys, bounds))}
            for i in range(n)]


def _overrides(point: Mapping[str, object]) -> Dict[str, object]:
    out = {}
    for key, value in point.items():
        for target in key.split(","):
            out[target.strip()] = value
    return out


def point_scenario(source, point: Mapping[str, object], base_overrides, fmu_dir):
    """The scenario of one point: the base overrides, then the point's values (sweep and optimize)."""
    ov = dict(base_overrides)
    ov.update(_overrides(point))
    return load_scenario(source, ov, fmu_dir)


def _run_point(args):
    """Worker: one run; returns (index, {output: value} or None, error text or None, seconds)."""
    source, index, point, finals, fmu_dir, base_overrides = args
    from . import run_scenario

    t0 = time.perf_counter()
    try:
        sc = point_scenario(source, point, base_overrides, fmu_dir)
        sc.record = [tuple(f.split(".", 1)) for f in finals]
        sc.record_interval = sc.stop_time - sc.start_time
        res = run_scenario(sc, None, keep=True, write_csv=False, plots=False, analysis=False)
        if res.summary["status"] != "completed":  # Ctrl-C / SIGTERM inside the point: not a result
            return index, None, res.summary["status"], time.perf_counter() - t0
        return index, {f: float(res[f][-1]) for f in finals}, None, time.perf_counter() - t0
    except Exception as exc:  # recorded, the sweep goes on
        return index, None, f"{type(exc).__name__}: {exc}".replace("\n", " | "), time.perf_counter() - t0


def _run_chunk(args):
    """Worker for the batch engine: a list of points in one vectorised run; one result per point."""
    source, items, finals, fmu_dir, base_overrides = args
    from .batch import run_batch

    t0 = time.perf_counter()
    try:
        values = run_batch(source, [_overrides(p) for _, p in items], finals, base_overrides, fmu_dir)
        secs = (time.perf_counter() - t0) / max(1, len(items))
        return [(i, v, None, secs) for (i, _), v in zip(items, values)]
    except Exception as exc:  # the whole chunk is recorded as failed, with the reason
        msg = f"{type(exc).__name__}: {exc}".replace("\n", " | ")
        return [(i, None, msg, 0.0) for i, _ in items]


def batch_reason(scenario, keys: Sequence[str] = (), scheduler: Optional[str] = None) -> str:
    """'' when the sweep's points can run in the batch engine, else why not."""
    from .batch import eligible

    reason = eligible(scenario, keys)
    return reason or ("a Dask --scheduler was given (the batch engine runs here)" if scheduler else "")


def engine_of(source, overrides=None, fmu_dir=None, batch: Optional[bool] = None,
              scheduler: Optional[str] = None) -> Tuple[bool, str]:
    """(batch engine?, reason it is not) for a sweep, as ``run_sweep`` decides it."""
    scenario = load_scenario(source, overrides, fmu_dir)
    keys, points = points_of(scenario)
    check_sweep(scenario, keys, _finals(scenario), overrides)  # a mistake is one line, before any engine's
    check_points(scenario, keys, points, source, overrides, fmu_dir)
    reason = batch_reason(scenario, keys, None if batch else scheduler)
    return (not reason if batch is None else bool(batch) and not reason), reason


# ---------------------------------------------------------------- the table's columns
_UNIT_SUFFIX = re.compile(r" \[[^\]]*\]$")


def column_name(header: str) -> str:
    """The name of a sweep.csv column: its header without the unit (``"controller.phi [rad]"`` ->
    ``"controller.phi"``); a header without a unit (a table written before units were) is its name."""
    return _UNIT_SUFFIX.sub("", header)


def column_header(scenario, key: str) -> str:
    """``key`` and the unit the FMU declares for it: ``"controller.phi [rad]"``; a linked key's
    parameters' units (one if they agree); no unit for names (enumerations, the algorithm), for
    Booleans and for variables that declare none."""
    from .analysis.sweeps import unit_of

    units = list(dict.fromkeys(u for u in (unit_of(scenario, t.strip()) for t in key.split(",")) if u))
    return f"{key} [{', '.join(units)}]" if units else key


def si_value(scenario, key: str, value):
    """What the FMU got for the swept ``key`` at a point whose value is ``value`` (as the sweep gives
    it, e.g. ``"2.5 psi"``): the SI number the scenario loader makes of it (the first parameter of a
    linked key); an enumeration's name and a Boolean stay as they are; a value the loader refuses
    (the point fails) is written as given."""
    from .scenario import _check_parameter, _finite_time

    comp, var = key.split(",")[0].strip().split(".", 1)
    try:
        if comp == "simulation":
            return _finite_time(value, key) if var in ("stop_time", "step_size", "start_time") else value
        spec = scenario.components[comp]
        v = spec.info.variables[var]
        if isinstance(value, bool) or (isinstance(value, str) and value in dict(v.choices or ())):
            return value
        return _check_parameter(comp, spec.info, var, value, None, None)
    except (ScenarioError, ValueError, KeyError):
        return value


def _cell(value) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def _done(table: Path) -> Dict[int, dict]:
    """The table's finished rows by point, each keyed by column name (units dropped from the headers)."""
    if not table.exists():
        return {}
    return {int(r["point"]): r for r in read_table(table) if r.get("status") == "ok"}


def run_sweep(source, out_dir, workers: Optional[int] = None, overrides=None, fmu_dir=None, progress=None,
              scheduler: Optional[str] = None, executor=None, restart: bool = False,
              batch: Optional[bool] = False) -> Path:
    """Run every point not yet in ``out_dir/sweep.csv``; returns the table's path.

    Finished points are reused only when the folder holds the same sweep (same scenario and
    overrides, same points and outputs, same FMU code; the execution mode, binary or in-process,
    gives the same bits and does not count); otherwise this raises saying what differs, or with
    ``restart=True`` discards the old table.  ``batch=True`` steps the points together in numpy
    arrays (``orchestrator/batch.py``: Section III with the paper friction law, and the closed loop;
    the same model code, bit-identical results), split across ``workers``
    processes; ``batch=None`` does so when ``batch_reason`` finds the sweep eligible (the CLI's
    default), ``False`` runs the FMUs.  ``summary.json`` says which engine ran and why.
    """
    scenario = load_scenario(source, overrides, fmu_dir)
    keys, points = points_of(scenario)
    finals = _finals(scenario)
    check_sweep(scenario, keys, finals, overrides)
    check_points(scenario, keys, points, source, overrides, fmu_dir)
    if batch:  # refused before the folder is made or written: a refusal leaves --out as it was
        reason = batch_reason(scenario, keys)
        if reason:
            raise ScenarioError(f"--batch: {reason}", scenario.path)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out {out} is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    table = out / "sweep.csv"
    meta = out / "sweep.json"
    fp, parts = sweep_identity(scenario, keys, points, finals, overrides)
    if table.exists():
        import json

        try:
            old_meta = json.loads(meta.read_text()) if meta.exists() else {}
        except ValueError:
            old_meta = {}
        old = old_meta.get("fingerprint") if isinstance(old_meta, dict) else None
        # a table written before the execution mode left the identity: its fingerprint has it
        if old != fp and old != fingerprint(scenario, keys, points, finals):
            if not restart and not _done(table):  # no finished point to lose (a header, failed rows)
                import sys

                print(f"sweep: {table} holds no finished point of another sweep; overwritten", file=sys.stderr)
            elif not restart:
                why = identity_difference(old_meta.get("identity") if isinstance(old_meta, dict) else None, parts)
                raise ScenarioError(
                    f"{table} holds the points of a different sweep ("
                    + (why or "the scenario, the overrides, the points or the FMUs changed")
                    + "); use another --out, or --restart to discard them")
            table.unlink()
    write_summary(meta, {"fingerprint": fp, "scenario": str(scenario.path), "overrides": dict(overrides or {}),
                         "identity": parts})
    done = _done(table)
    todo = [(i, p) for i, p in enumerate(points) if i not in done]
    names = ["point"] + keys + finals + ["status", "error", "seconds"]
    header = ["point"] + [column_header(scenario, k) for k in keys + finals] + ["status", "error", "seconds"]
    # keep only the good rows (failed points are retried), atomically: a kill here loses nothing; their
    # parameters written as SI numbers from the points (a table of an older version holds them as typed)
    rows = [[r.get(n, "") for n in names] for r in done.values()]
    for row, i in zip(rows, done):
        row[1:1 + len(keys)] = [_cell(si_value(scenario, k, points[i][k])) for k in keys]

    def fill(fh):
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)

    write_atomic(table, fill)
    workers = workers or os.cpu_count() or 1
    # the plot's matplotlib start-up, forked off before the points run (analysis/plotworker.py)
    from .analysis import plotworker

    plotter = plotworker.start(["orchestrator.analysis.sweeps"]) if scenario.sweep.get("plot") else None
    try:
        return _run_points(scenario, out, table, keys, points, finals, done, todo, workers, overrides, fmu_dir,
                           progress, scheduler, executor, batch, plotter)
    finally:
        plotworker.close(plotter)


def _run_points(scenario, out, table, keys, points, finals, done, todo, workers, overrides, fmu_dir, progress,
                scheduler, executor, batch, plotter) -> Path:
    bar = Progress(len(todo), f"sweep {scenario.name}", enabled=progress, delay=0.0 if progress else 2.0)
    t0 = time.perf_counter()
    src = str(scenario.path) if scenario.path else scenario.raw
    jobs = [(src, i, p, finals, fmu_dir, dict(overrides or {})) for i, p in todo]
    failed = 0
    status = "completed"
    with open(table, "a", newline="") as fh:
        writer = csv.writer(fh)

        def record(r):
            nonlocal failed
            index, values, error, secs = r
            p = points[index]
            row = [index] + [_cell(si_value(scenario, k, p[k])) for k in keys]
            if values is None:
                failed += 1
                row += [""] * len(finals) + ["failed", error, f"{secs:.3f}"]
            else:
                row += [repr(values[f]) for f in finals] + ["ok", "", f"{secs:.3f}"]
            writer.writerow(row)
            fh.flush()

        reason = batch_reason(scenario, keys, None if batch else scheduler)  # --batch: refused by run_sweep
        batch = not reason if batch is None else bool(batch)
        if batch:
            n_chunks = max(1, min(workers, len(todo)))
            chunks = [todo[k::n_chunks] for k in range(n_chunks)]
            cjobs = [(src, c, finals, fmu_dir, dict(overrides or {})) for c in chunks if c]
            n = 0
            pool = None
            try:
                if len(cjobs) <= 1:  # one chunk here, or none (a rerun of a finished sweep)
                    results = iter([_run_chunk(j) for j in cjobs])
                else:
                    pool = executor or ProcessPoolExecutor(max_workers=len(cjobs))
                    results = (f.result() for f in as_completed([pool.submit(_run_chunk, j) for j in cjobs]))
                for chunk in results:
                    for r in chunk:
                        record(r)
                        n += 1
                    bar.update(n)
            finally:
                if pool is not None and executor is None:
                    pool.shutdown(cancel_futures=True)
        elif scheduler:
            from .distributed import map_on_dask

            for n, r in enumerate(map_on_dask(scheduler, _run_point, jobs), start=1):
                record(r)
                bar.update(n)
        elif workers == 1 or len(jobs) <= 1:
            for n, job in enumerate(jobs, start=1):
                r = _run_point(job)
                record(r)
                bar.update(n)
                if r[2] and r[2].startswith("stopped"):  # asked to stop: the rest waits for a rerun
                    break
        elif executor is not None:
            futures = [executor.submit(_run_point, j) for j in jobs]
            for n, f in enumerate(as_completed(futures), start=1):
                record(f.result())
                bar.update(n)
        else:
            from .workerpool import WorkerPool

            pool = WorkerPool(_run_point, min(workers, len(jobs)))
            try:
                with _stop_on_signals() as stopped:
                    try:
                        for n, (job, r, death) in enumerate(pool.run(jobs), start=1):
                            if death is not None:  # killed, or crashed natively: this point failed, go on
                                r = (job[1], None, death, 0.0)
                            record(r)
                            bar.update(n)
                    except _Stopped:
                        pass
                    if stopped:
                        status = f"stopped ({stopped[0]})"
            finally:
                pool.close()
    wall = time.perf_counter() - t0
    bar.close(f"sweep {scenario.name}: {len(jobs)} points in {wall:.1f} s")
    summary = {"scenario": scenario.name, "status": status, "points": len(points), "computed": len(jobs),
               "reused": len(done),
               "failed": failed, "workers": workers, "engine": "batch" if batch else "fmu",
               "engine_note": "" if batch else (reason or "the FMUs were asked for"), "wall_time_s": wall,
               "points_per_s": len(jobs) / wall if wall > 0 and jobs else None}
    plots = []
    try:
        plots = plot_sweep(table, scenario, out, plotter)
    except Exception as exc:  # keep the table whatever the plot does
        summary["plot_error"] = f"{type(exc).__name__}: {exc}"
    summary["plots"] = [str(p) for p in plots]
    try:
        summary.update(sweep_analysis(table, scenario))
    except Exception as exc:
        summary["analysis_error"] = f"{type(exc).__name__}: {exc}"
    write_summary(out / "summary.json", summary)
    return table


class _Stopped(Exception):
    pass


class _stop_on_signals:
    """SIGTERM (and SIGINT, unless this process ignores it, e.g. started in the background) stop the
    sweep: the parent stops handing out points and closes its workers; what finished is kept."""

    def __enter__(self):
        import signal

        self.stopped, self.old = [], {}

        def handler(signum, frame):
            if not self.stopped:
                self.stopped.append(signal.Signals(signum).name)
                raise _Stopped()

        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                if signal.getsignal(sig) is signal.SIG_IGN:
                    continue
                self.old[sig] = signal.signal(sig, handler)
            except ValueError:  # not the main thread
                pass
        return self.stopped

    def __exit__(self, *exc):
        import signal

        for sig, h in self.old.items():
            signal.signal(sig, h)
        return False


def read_table(table: Path):
    """sweep.csv's rows, each keyed by column name (the headers' units dropped: ``"controller.phi"``)."""
    with open(table, newline="") as fh:  # (a row longer than the header: its extra cells, key None, dropped)
        return [{column_name(k): v for k, v in r.items() if k is not None} for r in csv.DictReader(fh)]


def sweep_analysis(table: Path, scenario) -> dict:
    from .analysis import sweeps

    return sweeps.summarize(read_table(table), scenario)


def plot_sweep(table: Path, scenario, out: Path, worker=None):
    """The sweep's plot from its table; drawn by ``worker`` (``plotworker.start()``) if given."""
    from .analysis.plotworker import draw

    return draw(worker, "orchestrator.analysis.sweeps", ["plot"], read_table(table), scenario, out)[0]
