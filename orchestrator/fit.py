"""Parameter identification: fit a scenario's parameters to recorded data by least squares.

::

    worm-cosim fit SCENARIO DATA.csv --out DIR --param worm_dynamics.k=300:700

``DATA.csv`` has a ``time`` column and ``component.variable`` columns, as ``results.csv`` of a run
or a HIL log (its ``hil.*`` bookkeeping columns are ignored; fitted with its HIL scenario, a HIL log's
default columns are the sensors' ``reads``, the rig's measurements).  Parameters and bounds come from
``--param COMPONENT.NAME=LO:HI`` (repeatable) or the scenario's ``[fit]`` section::

    [fit]
    columns = ["pneumatics.p_central", "worm_dynamics.x_cm"]  # default: every column in both
    [fit.parameters]
    "worm_dynamics.k" = { min = 300, max = 700 }             # optional start = ...
    [fit.scale]                                               # optional residual scale per column
    "pneumatics.p_central" = "0.01 psi"                       # default: the data's noise (below)

The model runs from the scenario's start time to the data's last time; its recorded columns are
linearly interpolated onto the data's times (samples before the start are dropped).  Residuals are
``(model - data) / scale`` per column, so columns in different units weigh alike: ``scale`` starts as
the column's noise estimated from its first differences (median absolute deviation) and, after each
fit, becomes the rms of the column's residuals, and the fit is repeated from its estimate until the
scales move by less than 10 % (at most four passes): the weights are then the ones the intervals
assume.  A scale given in ``[fit.scale]`` is kept fixed.
``scipy.optimize.least_squares`` (trust region reflective, bounds) works on the parameters mapped to
``[0, 1]`` between their bounds, with a forward-difference Jacobian.

95 % intervals, from the Jacobian ``J`` of the residuals at the estimate: each column ``c``'s
residual variance ``s_c^2 = SSR_c / (m_c - n m_c / m)`` (``m`` samples in all, ``n`` parameters),
``cov = (J^T W J)^-1`` with ``W = diag(1 / s_c^2)`` on the scaled residuals' rows, and the
interval ``estimate +- t_{0.975, m - n} sqrt(cov_ii)``.  With one column this is the textbook
``s^2 (J^T J)^-1``.  The intervals assume independent residuals: correlated model error (a
structural mismatch, a 1 kHz log of a slow signal) makes them too narrow; ``fit.json`` reports the
residuals' lag-1 autocorrelation per column so that can be judged.
"""
from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .errors import CosimError, ScenarioError
from .recorder import write_summary
from .scenario import load_scenario
from .units import to_si


@dataclass
class FitParam:
    name: str
    lo: float
    hi: float
    start: Optional[float] = None


def parse_param(text: str) -> FitParam:
    """``COMPONENT.NAME=LO:HI`` (units allowed: ``pneumatics.p_contact=0.5 psi:1 psi``)."""
    if "=" not in text or ":" not in text.split("=", 1)[1]:
        raise CosimError(f"--param {text!r}: expected COMPONENT.NAME=LO:HI, e.g. worm_dynamics.k=300:700")
    name, rng = text.split("=", 1)
    lo_s, hi_s = rng.split(":", 1)
    try:
        lo, hi = float(to_si(lo_s.strip())[0]), float(to_si(hi_s.strip())[0])
    except ValueError as exc:
        raise CosimError(f"--param {text!r}: {exc}") from None
    if not lo < hi:
        raise CosimError(f"--param {text!r}: LO must be below HI")
    return FitParam(name.strip(), lo, hi)


# ---------------------------------------------------------------- the statistics (pure numpy)
def noise_scale(y: np.ndarray) -> float:
    """The noise of a sampled signal from its first differences (MAD, Gaussian-consistent)."""
    y = np.asarray(y, dtype=float)
    span = float(np.ptp(y)) if len(y) else 0.0
    floor = 1e-6 * span if span > 0 else 1.0
    if len(y) < 3:
        return max(floor, float(np.std(y)))
    d = np.diff(y)
    sigma = float(np.median(np.abs(d - np.median(d)))) / 0.6744897501960817 / math.sqrt(2.0)
    return max(sigma, floor)


def intervals(jac: np.ndarray, residuals: np.ndarray, groups: Optional[np.ndarray] = None,
              level: float = 0.95) -> Tuple[np.ndarray, np.ndarray, int]:
    """(standard errors, half-widths of the ``level`` intervals, degrees of freedom).

    ``jac`` (m x n) and ``residuals`` (m) at the estimate; ``groups`` labels each row's column
    (one residual variance per group, see the module docstring).
    """
    from scipy import stats

    J = np.asarray(jac, dtype=float)
    r = np.asarray(residuals, dtype=float)
    m, n = J.shape
    dof = m - n
    if dof <= 0:
        return np.full(n, np.inf), np.full(n, np.inf), dof
    g = np.zeros(m, dtype=int) if groups is None else np.asarray(groups)
    w = np.empty(m)
    for label in np.unique(g):
        sel = g == label
        mc = int(sel.sum())
        s2 = float(np.sum(r[sel] ** 2)) / (mc - n * mc / m)
        w[sel] = 1.0 / s2 if s2 > 0 else 0.0
    A = J.T @ (J * w[:, None])
    scale = np.sqrt(np.maximum(np.diag(A), 0.0))
    if np.any(scale == 0.0) or not np.isfinite(A).all() or np.linalg.cond(A / np.outer(scale, scale)) > 1e12:
        # a parameter the residuals do not depend on (or a combination): not identifiable, no interval
        return np.full(n, np.inf), np.full(n, np.inf), dof
    cov = np.linalg.inv(A)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return se, stats.t.ppf(0.5 + level / 2.0, dof) * se, dof


def solve(residual: Callable[[np.ndarray], np.ndarray], lo: Sequence[float], hi: Sequence[float],
          x0: Optional[Sequence[float]] = None, groups=None, max_nfev: Optional[int] = None,
          diff_step: float = 1e-3) -> dict:
    """Bounded least squares on ``[0, 1]``-mapped parameters, then the intervals; plain arrays in and out."""
    from scipy.optimize import least_squares

    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    span = hi - lo
    u0 = np.full(len(lo), 0.5) if x0 is None else (np.asarray(x0, dtype=float) - lo) / span
    res = least_squares(lambda u: residual(lo + span * u), np.clip(u0, 0.0, 1.0), bounds=(0.0, 1.0),
                        method="trf", diff_step=diff_step, max_nfev=max_nfev, x_scale=1.0)
    x = lo + span * res.x
    J = res.jac / span[None, :]  # d r / d theta
    se, half, dof = intervals(J, res.fun, groups)
    return {"x": x, "se": se, "half": half, "dof": dof, "residuals": res.fun, "jac": J, "nfev": res.nfev,
            "njev": res.njev, "status": int(res.status), "message": str(res.message),
            "active": [bool(a != 0) for a in res.active_mask]}


# ---------------------------------------------------------------- data and scenario
def read_data(path) -> Tuple[List[str], np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise CosimError(f"{path}: no such data file")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh), None)
        if not header or header[0].strip() != "time":
            raise CosimError(f"{path}: the first column must be 'time' (as in results.csv), found "
                             f"{header[0] if header else 'an empty file'!r}")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise CosimError(f"{path}: not a UTF-8 text CSV (byte {exc.start}: {exc.reason})") from None
    except ValueError as exc:
        raise CosimError(f"{path}: not a numeric CSV ({exc})") from None
    if data.shape[0] < 2:
        raise CosimError(f"{path}: fewer than two rows of data")
    if not np.all(np.isfinite(data[:, 0])):
        raise CosimError(f"{path}: the time column has a non-finite value at data row "
                         f"{int(np.argmin(np.isfinite(data[:, 0]))) + 2}")
    return [h.strip() for h in header], data


def _fit_section(scenario) -> dict:
    sec = scenario.raw.get("fit", {})
    if not isinstance(sec, dict):
        raise ScenarioError("[fit] must be a table", scenario.path)
    for key in sec:
        if key not in ("columns", "parameters", "scale"):
            raise ScenarioError(f"[fit] unknown key {key!r} (columns, parameters, scale)", scenario.path)
    return sec


def _params_from_section(scenario, sec) -> List[FitParam]:
    out = []
    for name, spec in dict(sec.get("parameters", {})).items():
        if not (isinstance(spec, dict) and {"min", "max"} <= set(spec)):
            raise ScenarioError(f"[fit.parameters] {name!r}: give {{ min = ..., max = ... }}", scenario.path)
        try:
            lo, hi = float(to_si(spec["min"])[0]), float(to_si(spec["max"])[0])
            start = float(to_si(spec["start"])[0]) if "start" in spec else None
        except ValueError as exc:
            raise ScenarioError(f"[fit.parameters] {name!r}: {exc}", scenario.path) from None
        out.append(FitParam(name, lo, hi, start))
    return out


def overlap(scenario, header: Sequence[str], wanted: Optional[Sequence[str]] = None) -> List[str]:
    """The data columns the scenario can produce (outputs or inputs of its components)."""
    cols = []
    for c in header[1:]:
        comp, _, var = c.partition(".")
        spec = scenario.components.get(comp)
        if spec is None or var not in spec.info.variables:
            continue
        if spec.info.variables[var].causality in ("output", "input"):
            cols.append(c)
    if wanted:
        missing = [w for w in wanted if w not in cols]
        if missing:
            raise ScenarioError(f"fit columns {', '.join(missing)}: not in both the data and the scenario "
                                f"(in both: {', '.join(cols) or 'none'})", scenario.path)
        cols = list(wanted)
    return cols


def measured_columns(scenario, header: Sequence[str]) -> Optional[List[str]]:
    """For a HIL log (``hil.*`` columns) of a scenario with ``[hil.sensors]``: the columns the rig
    measured (each sensor's ``reads``), the default columns to fit.  The log's other columns are the
    master's own controller and digital twin, computed by the model being fitted, not measured.
    None for other data (every column in both is fitted)."""
    if not any(h.startswith("hil.") for h in header):
        return None
    sensors = scenario.raw.get("hil", {}).get("sensors", {})
    reads = [s.get("reads") for s in sensors.values() if isinstance(s, dict)] if isinstance(sensors, dict) else []
    reads = [r for r in reads if r in header]
    return reads or None


def run_fit(source, data_path, out_dir, params: Sequence[FitParam] = (), overrides=None, fmu_dir=None,
            columns: Optional[Sequence[str]] = None, max_runs: Optional[int] = None) -> dict:
    """Fit, write ``fit.json`` and the residual plots; returns the content of ``fit.json``."""
    from . import run_scenario
    from .sweep import _check_target

    header, data = read_data(data_path)
    base = load_scenario(source, overrides, fmu_dir)
    sec = _fit_section(base)
    params = list(params) or _params_from_section(base, sec)
    if not params:
        raise ScenarioError("nothing to fit: give --param COMPONENT.NAME=LO:HI or a [fit.parameters] section",
                            base.path)
    for p in params:
        _check_target(base, p.name, f"fit parameter {p.name!r}", causalities=("parameter",))
        v = base.components[p.name.split(".", 1)[0]].info.variables[p.name.split(".", 1)[1]]
        if (v.min is not None and p.lo < v.min) or (v.max is not None and p.hi > v.max):
            raise ScenarioError(f"fit parameter {p.name}: the range [{p.lo:g}, {p.hi:g}] leaves the variable's "
                                f"declared bounds {v.bound_text()}; "
                                f"narrow it", base.path)
        if p.name in (overrides or {}):
            raise ScenarioError(f"--set {p.name}: also a fit parameter; drop one", base.path)
    wanted = columns or sec.get("columns") or measured_columns(base, header)
    cols = overlap(base, header, wanted)
    if not cols:
        raise ScenarioError(f"{data_path}: none of its columns ({', '.join(header[1:8])}"
                            f"{', ...' if len(header) > 8 else ''}) is a variable of the scenario's components "
                            f"({', '.join(base.components)}); the data and the scenario do not overlap", base.path)
    t = data[:, 0]
    keep = t >= base.start_time - 1e-12
    t_data = t[keep]
    if len(t_data) < len(params) + 2:
        raise ScenarioError(f"{data_path}: {len(t_data)} samples at or after the scenario's start time "
                            f"{base.start_time:g} s (the data spans {t[0]:g} .. {t[-1]:g} s): the data and the "
                            f"scenario do not overlap in time", base.path)
    Y = np.column_stack([data[keep, header.index(c)] for c in cols])
    bad = ~np.isfinite(Y)
    if bad.any():
        row, j = (int(i) for i in np.argwhere(bad)[0])
        raise ScenarioError(f"{data_path}: column {cols[j]} has a non-finite value ({Y[row, j]!r}) at "
                            f"t = {t_data[row]:g} s; clean the data or leave the column out", base.path)
    scale_cfg = dict(sec.get("scale", {}))
    scales = []
    for j, c in enumerate(cols):
        if c in scale_cfg:
            scales.append(float(to_si(scale_cfg[c])[0]))
        else:
            scales.append(noise_scale(Y[:, j]))
    scales = np.array(scales)
    h = base.step_size
    stop = base.start_time + math.ceil((float(t_data[-1]) - base.start_time) / h - 1e-9) * h
    ov_base = dict(overrides or {})
    ov_base["simulation.stop_time"] = stop
    budget = 200 if max_runs is None else int(max_runs)
    runs = {"n": 0}
    t0 = time.perf_counter()

    def simulate(theta, search: bool = True) -> np.ndarray:
        """The model's columns at the data's times; ``search``: a run of the search (counted
        against the budget), else the one run that draws the residual plots."""
        if search:
            if runs["n"] >= budget:
                raise _Budget()
            runs["n"] += 1
        ov = dict(ov_base)
        ov.update({p.name: float(v) for p, v in zip(params, theta)})
        sc = load_scenario(source, ov, fmu_dir)
        sc.record = [tuple(c.split(".", 1)) for c in cols]
        res = run_scenario(sc, None, write_csv=False, plots=False, analysis=False)
        return np.column_stack([np.interp(t_data, res.time, res[c]) for c in cols])

    def residual(theta):
        return ((simulate(theta) - Y) / scales).ravel(order="F")

    groups = np.repeat(np.arange(len(cols)), len(t_data))
    n = len(params)
    status = "completed"
    x0 = [p.start if p.start is not None else 0.5 * (p.lo + p.hi) for p in params]
    fixed = set(scale_cfg)
    passes = []
    sol, sol_scales, out_of_runs = None, scales, False
    try:
        for _ in range(REWEIGHT_PASSES):
            sol = solve(residual, [p.lo for p in params], [p.hi for p in params], x0, groups,
                        max_nfev=max(2, (budget - runs["n"]) // (n + 1)))
            sol_scales = scales
            # reweight: each column's scale becomes the rms of its residuals (unless given), so the fit's
            # weights are the ones the intervals assume; stop when they no longer move
            r_now = sol["residuals"].reshape(len(cols), len(t_data)) * scales[:, None]
            new = np.array([scales[j] if cols[j] in fixed else
                            max(float(np.sqrt(np.mean(r_now[j] ** 2))), 1e-12 * (1.0 + scales[j]))
                            for j in range(len(cols))])
            passes.append({"scales": [float(v) for v in scales], "estimate": [float(v) for v in sol["x"]]})
            moved = float(np.max(np.abs(np.log(new / scales))))
            x0 = sol["x"]
            if moved < 0.1 or sol["status"] == 0:  # settled, or out of evaluations
                break
            scales = new
    except _Budget:  # within a later pass: the last whole pass is what there is
        if sol is None:
            raise CosimError(f"fit: the budget of {budget} runs ran out before least squares made one pass; "
                             f"raise --max-runs") from None
        out_of_runs = True
    scales = sol_scales  # the weights of the pass whose residuals these are
    wall = time.perf_counter() - t0
    note = ""
    if out_of_runs or sol["status"] == 0:  # least squares stopped at max_nfev (the run budget), not converged
        status = "not converged"
        note = (f"least squares stopped at its evaluation limit: the budget of {budget} runs (--max-runs) ran "
                f"out before it converged; the estimates and intervals are its last iterate's, not an optimum")
    best = simulate(sol["x"], search=False)  # for the plots, whatever the budget
    r = sol["residuals"].reshape(len(cols), len(t_data))
    estimates = {}
    for i, p in enumerate(params):
        x, half = float(sol["x"][i]), float(sol["half"][i])
        estimates[p.name] = {"value": x, "std_error": float(sol["se"][i]), "ci95": [x - half, x + half],
                             "bounds": [p.lo, p.hi],
                             "at_bound": bool(min(x - p.lo, p.hi - x) <= 1e-3 * (p.hi - p.lo))}
    per_col = {}
    for j, c in enumerate(cols):
        rc = r[j] * scales[j]
        lag1 = float(np.corrcoef(rc[:-1], rc[1:])[0, 1]) if len(rc) > 2 and np.std(rc) > 0 else float("nan")
        per_col[c] = {"scale": float(scales[j]), "rmse": float(np.sqrt(np.mean(rc ** 2))),
                      "residual_lag1_autocorrelation": lag1}
    summary = {
        "scenario": base.name, "data": str(data_path), "status": status, "note": note, "columns": cols,
        "samples": int(len(t_data)), "time_span_s": [float(t_data[0]), float(t_data[-1])],
        "estimates": estimates, "per_column": per_col, "dof": int(sol["dof"]),
        "rms_scaled_residual": float(np.sqrt(np.mean(sol["residuals"] ** 2))),
        "runs": runs["n"], "wall_time_s": wall, "least_squares": {"message": sol["message"], "status": sol["status"],
                                                                  "nfev": sol["nfev"], "njev": sol["njev"]},
        "passes": passes,
        "ignored_columns": [c for c in header[1:] if c not in cols],
        "interval_note": "t-based 95 % intervals from the Jacobian, per-column residual variance; assume "
                         "independent residuals (see residual_lag1_autocorrelation)",
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        summary["plots"] = [str(p) for p in plot_residuals(out, t_data, Y, best, cols, scales,
                                                           column_units(base, cols))]
    except Exception as exc:  # keep the estimates whatever the plot does
        summary["plot_error"] = f"{type(exc).__name__}: {exc}"
    write_summary(out / "fit.json", summary)
    return summary


REWEIGHT_PASSES = 4


class _Budget(Exception):
    pass


def column_units(scenario, cols) -> List[Optional[str]]:
    """Each column's unit as its FMU declares it (SI: pressures in Pa, lengths in m), None if undeclared."""
    out = []
    for c in cols:
        comp, _, var = c.partition(".")
        v = scenario.components[comp].info.variables.get(var) if comp in scenario.components else None
        out.append(v.unit if v is not None and v.unit else None)
    return out


def _in(unit: Optional[str]) -> str:
    return f"[{unit}]" if unit else "[no unit declared]"


def residual_figure(t, Y, model, cols, scales, units: Optional[Sequence[Optional[str]]] = None):
    """The figure of ``residuals.png``: per column the data, the fitted model and the residual
    (model - data) against time, each axis with its unit, and the histogram of the scaled residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    units = list(units) if units is not None else [None] * len(cols)
    fig, axes = plt.subplots(len(cols), 2, figsize=(10, 2.4 * len(cols)), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]})
    for j, c in enumerate(cols):
        res = model[:, j] - Y[:, j]
        ax = axes[j, 0]
        ax.plot(t, Y[:, j], ".", ms=1.5, color="0.5", label="data")
        ax.plot(t, model[:, j], "-", lw=1, color="tab:blue", label="fitted model")
        ax.set_ylabel(f"{c.split('.', 1)[-1]} {_in(units[j])}", fontsize=8)
        ax2 = ax.twinx()
        ax2.plot(t, res, "-", lw=0.6, color="tab:red", alpha=0.7, label="residual (model - data), right axis")
        ax2.set_ylabel(f"residual {_in(units[j])}", color="tab:red", fontsize=8)
        ax.set_title(c, fontsize=9, loc="left")
        # above the axes, not over the data (an upper-left legend hid the first 0.05 s)
        handles = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
        ax.legend(handles=handles, fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=3,
                  frameon=False, borderaxespad=0.2, markerscale=4)
        axes[j, 1].hist(res / scales[j], bins=40, color="tab:red", alpha=0.7)
        axes[j, 1].set_title(f"scaled residuals (scale {scales[j]:.3g} {units[j] or ''})".replace(" )", ")"),
                             fontsize=8)
        axes[j, 1].set_xlabel("residual / scale [1]", fontsize=8)
        axes[j, 1].set_ylabel("samples", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def plot_residuals(out: Path, t, Y, model, cols, scales, units=None) -> List[Path]:
    import matplotlib.pyplot as plt

    fig = residual_figure(t, Y, model, cols, scales, units)
    p = out / "residuals.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return [p]
