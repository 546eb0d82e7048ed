"""Analysis of the paper experiment (Sections V-VI, Table I, Fig. 8, Fig. 9).

Definitions (SI inside; psi and cm copies are labelled ``_psi`` / ``_cm``):

reference step
    an instant where an actuator's reference ``controller.p_ref_<a>`` changes;
    t = 0 counts as a step too (from the initial state to the first reference).
    A row at time t_{n+1} holds the controller output computed at t_n, so the
    step instant is the time of the last row with the old value.
settling time of a step
    the time from the step until the *measured* pressure stays within the
    band ``max(SETTLE_BAND * |step|, SETTLE_FLOOR)`` of the new reference up
    to the next step of the same actuator (band 2 % of the step, at least
    0.005 psi).  ``None`` if it never does.
physical settling time
    per actuator, ``TRANSIT_FACTOR`` (2) times the longest *full-valve transit*
    of its reference steps: the time the plant alone (no controller), with the
    valve held fully ON (rising step) or OFF (falling step) and the supply and
    vacuum sides at their pumps' stall pressures, takes to carry the chamber
    from the old reference to the new one.  It is computed from the scenario's
    plant parameters, before and independent of any PID tuning (no controller
    can be faster than the transit; the factor 2 leaves room for braking onto
    the reference).  ``[analysis] settle_time_<a>`` in the scenario overrides it.
settled window
    per actuator, the union over its steps k of ``[t_k + T_s, t_{k+1})`` with
    the physical settling time ``T_s`` of that actuator.
    The windowed RMSE is taken over these samples; the whole-run RMSE over all.
    RMSE is of ``measured - reference`` (what the paper's sensors saw) and of
    ``true - reference`` (what the chambers did), both reported.
deflation residual
    the true pressure at the end of the gait phase in which a reference fell
    (mean over the strides after the first): how far from its new reference the
    actuator got in the time the gait gives it (the paper: "the central actuator
    was unable to deflate completely").
stride
    the displacement of the centre of mass ``x_cm`` over one stride period,
    between consecutive starts of phase 1 (``controller.stride_count``
    increments, or multiples of protrusion + stance time).  ``stride_length``
    is the mean over the complete strides after the first (the first starts
    from rest); the first is reported separately.
distance, speed
    ``x_cm(end) - x_cm(start)``, and that over the run time (the paper: 52.4 cm
    in 75 s, 0.7 cm/s); the least-squares slope of ``x_cm(t)`` is reported too.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np

from fmus.common.vartable import PSI

from . import metrics, with_changes

ACTUATORS = ("rear", "central", "front")
PAPER = {
    "stride_length_m": 0.0279,
    "average_speed_m_s": 0.007,
    "distance_m": 0.524,
    "duration_s": 75.0,
    "rmse_psi": 0.02,
    "protrusion_time_s": 1.6,
    "stance_time_s": 2.4,
    "stride_period_s": 4.0,
}
SETTLE_BAND = 0.02          # fraction of the step
SETTLE_FLOOR = 0.005 * PSI  # Pa
TRANSIT_FACTOR = 2.0        # physical settling time = this x the full-valve transit (fixed before tuning)
TRANSIT_LIMIT_S = 10.0      # a transit longer than this is reported as this


# ---------------------------------------------------------------- helpers
def reference_steps(t: np.ndarray, ref: np.ndarray) -> List[int]:
    """Row indices i0 = 0, i1, ... where the reference takes a new value (first row with it)."""
    idx = np.flatnonzero(np.abs(np.diff(ref)) > 1e-9 * (1.0 + np.abs(ref[:-1]))) + 1
    return [0] + [int(i) for i in idx]


def step_instants(t: np.ndarray, ref: np.ndarray) -> List[float]:
    steps = reference_steps(t, ref)
    return [float(t[0])] + [float(t[i - 1]) for i in steps[1:]]


def settling_times(t, ref, meas, band: float = SETTLE_BAND, floor: float = SETTLE_FLOOR) -> List[dict]:
    """One record per reference step: time, from/to, settling time (s or None)."""
    steps = reference_steps(t, ref)
    inst = step_instants(t, ref)
    out = []
    for k, i in enumerate(steps):
        j = steps[k + 1] if k + 1 < len(steps) else len(t)
        r_new = float(ref[i])
        r_old = float(meas[0]) if k == 0 else float(ref[i - 1])
        tol = max(band * abs(r_new - r_old), floor)
        err = np.abs(meas[i:j] - r_new)
        outside = np.flatnonzero(err > tol)
        if len(outside) == 0:
            ts = 0.0
        elif outside[-1] == j - i - 1:
            ts = None  # still outside at the end of the segment
        else:
            ts = float(t[i + outside[-1] + 1] - inst[k])
        out.append({"t": inst[k], "from": r_old, "to": r_new, "tolerance": tol, "settling_time": ts,
                    "segment": float((t[j - 1] if j - 1 < len(t) else t[-1]) - inst[k])})
    return out


def settled_mask(t, ref, settle_time: float) -> np.ndarray:
    """Samples in [t_k + settle_time, t_{k+1}) for every reference step k."""
    mask = np.zeros(len(t), dtype=bool)
    inst = step_instants(t, ref)
    steps = reference_steps(t, ref)
    for k, t_k in enumerate(inst):
        i = steps[k]
        j = steps[k + 1] if k + 1 < len(steps) else len(t)
        seg = slice(i, j)
        mask[seg] = t[seg] >= t_k + settle_time - 1e-9
    return mask


def rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _param(scenario, comp: str, name: str, default):
    try:
        return float(scenario.components[comp].parameters.get(name, default))
    except (AttributeError, KeyError, TypeError):
        return default


def _analysis_opt(scenario, key: str, default):
    try:
        return scenario.analysis.get(key, default)
    except AttributeError:
        return default


def centre_of_mass(result, scenario=None) -> np.ndarray:
    try:
        return np.asarray(result["worm_dynamics.x_cm"])
    except KeyError:
        pass
    x1, x2 = np.asarray(result["worm_dynamics.x1"]), np.asarray(result["worm_dynamics.x2"])
    m1 = _param(scenario, "worm_dynamics", "m1", 0.2)
    m2 = _param(scenario, "worm_dynamics", "m2", 0.2)
    return (m1 * x1 + m2 * x2) / (m1 + m2)


def stride_boundaries(result, scenario=None) -> List[int]:
    """Row indices of the starts of phase 1 (t = 0 included)."""
    t = np.asarray(result.time)
    try:
        sc = np.asarray(result["controller.stride_count"])
        return [0] + [int(i) for i in np.flatnonzero(np.diff(sc) > 0) + 1]
    except KeyError:
        period = (_param(scenario, "controller", "protrusion_time", PAPER["protrusion_time_s"])
                  + _param(scenario, "controller", "stance_time", PAPER["stance_time_s"]))
        h = float(t[1] - t[0]) if len(t) > 1 else 1.0
        out, k = [], 0
        while t[0] + k * period <= t[-1] + 1e-9:
            out.append(int(round((k * period) / h)))
            k += 1
        return [i for i in out if i < len(t)]


def _pneumatics_parameters(scenario) -> dict:
    try:
        return dict(scenario.components["pneumatics"].parameters)
    except (AttributeError, KeyError, TypeError):
        return {}


_TRANSIT_CACHE: Dict[tuple, float] = {}


def full_valve_transit(pneumatics_params, act: str, p_from: float, p_to: float, h: float = 1e-3) -> float:
    """Seconds the plant alone takes from gauge p_from to p_to in actuator act with its valve held
    fully ON (p_to > p_from) or OFF, supply and vacuum starting at their pumps' stall pressures."""
    key = (tuple(sorted((k, str(v)) for k, v in pneumatics_params.items())), act, p_from, p_to, h)
    if key in _TRANSIT_CACHE:
        return _TRANSIT_CACHE[key]
    from orchestrator.monolithic import make_model

    params = dict(pneumatics_params)
    params.update({f"p_start_{act}": p_from, "sensor_noise": 0.0})
    m = make_model("pneumatics", params)
    m.p_start_vacuum = m.vacuum_stall_pressure
    m.initialize(0.0)
    up = p_to > p_from
    setattr(m, f"duty_{act}", 1.0 if up else 0.0)
    t = 0.0
    while t < TRANSIT_LIMIT_S:
        m.step(t, h)
        t += h
        p = getattr(m, f"p_{act}")
        if (p >= p_to) if up else (p <= p_to):
            break
    _TRANSIT_CACHE[key] = t
    return t


def physical_settle_time(scenario, act: str, t, ref) -> float:
    """``TRANSIT_FACTOR`` x the longest full-valve transit of the actuator's reference steps."""
    override = _analysis_opt(scenario, f"settle_time_{act}", None)
    if override is not None:
        return float(override)
    params = _pneumatics_parameters(scenario)
    steps = reference_steps(t, ref)[1:]
    pairs = sorted({(float(ref[i - 1]), float(ref[i])) for i in steps})
    if not pairs:
        return 0.0
    return TRANSIT_FACTOR * max(full_valve_transit(params, act, a, b) for a, b in pairs)


def deflation_residual(result, act: str, t0: float = 4.0):
    """Mean true gauge pressure (Pa) at the end of the gait phase in which act's reference fell (t > t0)."""
    try:
        ph = np.asarray(result["controller.gait_phase"])
        p = np.asarray(result[f"pneumatics.p_{act}"])
        ref = np.asarray(result[f"controller.p_ref_{act}"])
    except KeyError:
        return None
    t = np.asarray(result.time)
    ends = np.flatnonzero(np.diff(ph) != 0)  # last rows of each phase
    vals = []
    for i in reference_steps(t, ref)[1:]:
        if ref[i] >= ref[i - 1] or t[i] < t0:
            continue
        later = ends[ends >= i]
        if len(later):
            vals.append(float(p[later[0]]) - float(ref[i]))
    return float(np.mean(vals)) if vals else None


# ---------------------------------------------------------------- summary
def summarize(result, scenario=None) -> Dict[str, object]:
    t = np.asarray(result.time)
    duration = float(t[-1] - t[0])
    xcm = centre_of_mass(result, scenario)
    bounds = stride_boundaries(result, scenario)
    strides = np.diff(xcm[bounds]) if len(bounds) > 1 else np.array([])
    later = strides[1:] if len(strides) > 1 else strides
    stride = float(np.mean(later)) if len(later) else float("nan")
    distance = float(xcm[-1] - xcm[0])
    speed = distance / duration if duration > 0 else float("nan")
    slope = float(np.polyfit(t, xcm, 1)[0]) if len(t) > 2 else float("nan")
    paper_duration = PAPER["duration_s"]
    out: Dict[str, object] = {
        "duration_s": duration,
        "strides_complete": int(len(strides)),
        "stride_length_m": stride,
        "stride_length_cm": 100.0 * stride,
        "stride_length_std_cm": 100.0 * float(np.std(later)) if len(later) else float("nan"),
        "first_stride_cm": 100.0 * float(strides[0]) if len(strides) else float("nan"),
        "distance_m": distance,
        "distance_cm": 100.0 * distance,
        "average_speed_m_s": speed,
        "average_speed_cm_s": 100.0 * speed,
        "fit_speed_cm_s": 100.0 * slope,
        "final_x1_cm": 100.0 * float(result["worm_dynamics.x1"][-1]),
        "final_x2_cm": 100.0 * float(result["worm_dynamics.x2"][-1]),
        "paper": {
            "stride_length_cm": 100.0 * PAPER["stride_length_m"],
            "average_speed_cm_s": 100.0 * PAPER["average_speed_m_s"],
            "distance_cm": 100.0 * PAPER["distance_m"],
            "duration_s": paper_duration,
            "rmse_psi": PAPER["rmse_psi"],
        },
        "relative_error": {
            "stride_length": stride / PAPER["stride_length_m"] - 1.0,
            "average_speed": speed / PAPER["average_speed_m_s"] - 1.0,
        },
        "settle_band": f"max({SETTLE_BAND:g} * |step|, {SETTLE_FLOOR / PSI:g} psi)",
        "actuators": {},
    }
    out["metrics"] = metrics.locomotion_metrics(result, scenario, bounds)
    if abs(duration - paper_duration) < 1e-6:
        out["relative_error"]["distance"] = distance / PAPER["distance_m"] - 1.0
    for act in ACTUATORS:
        ref_name, meas_name = f"controller.p_ref_{act}", f"pneumatics.p_{act}_meas"
        if ref_name not in result or meas_name not in result:
            continue
        ref, meas = np.asarray(result[ref_name]), np.asarray(result[meas_name])
        ts_doc = physical_settle_time(scenario, act, t, ref)
        mask = settled_mask(t, ref, ts_doc)
        err = meas - ref
        st = settling_times(t, ref, meas)
        real = [s["settling_time"] for s in st[1:]]  # t = 0 is not a reference step of the gait
        finite = [s for s in real if s is not None]
        rec = {
            "settle_time_physical_s": ts_doc,
            "settle_time_max_s": max(finite) if finite else None,
            "settle_time_mean_s": float(np.mean(finite)) if finite else None,
            "steps": len(real),
            "steps_not_settled": int(sum(1 for s in real if s is None)),
            "steps_slower_than_window": int(sum(1 for s in real if s is None or s > ts_doc)),
            "window_fraction": float(np.mean(mask)),
            "rmse_window_Pa": rmse(err[mask]),
            "rmse_window_psi": rmse(err[mask]) / PSI,
            "rmse_whole_run_Pa": rmse(err),
            "rmse_whole_run_psi": rmse(err) / PSI,
            "max_abs_error_window_psi": float(np.max(np.abs(err[mask]))) / PSI if mask.any() else None,
        }
        true_name = f"pneumatics.p_{act}"
        if true_name in result:
            et = np.asarray(result[true_name]) - ref
            rec["rmse_true_window_psi"] = rmse(et[mask]) / PSI
            rec["rmse_true_whole_run_psi"] = rmse(et) / PSI
            rec["min_true_psi"] = float(np.min(result[true_name])) / PSI
            res = deflation_residual(result, act)
            rec["deflation_residual_psi"] = None if res is None else res / PSI
        # the paper's claim, on the settled window of the measured pressure (and the true one, if recorded)
        rec["meets_paper_rmse"] = bool(max(rec["rmse_window_psi"], rec.get("rmse_true_window_psi", 0.0))
                                       < PAPER["rmse_psi"])
        out["actuators"][act] = rec
    return out


# ---------------------------------------------------------------- plots
FIGURES = ("plot_pressures", "plot_displacement")  # independent: plotworker.draw may draw them in two processes


def plot(result, scenario, out_dir, summary=None) -> List[Path]:
    """Both figures: ``fig8_pressures.png`` and ``displacement.png``."""
    s = summary if summary is not None else summarize(result, scenario)
    return plot_pressures(result, scenario, out_dir, s) + plot_displacement(result, scenario, out_dir, s)


def _pyplot(out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Path(out_dir).mkdir(parents=True, exist_ok=True)
    return plt


def plot_pressures(result, scenario, out_dir, summary=None) -> List[Path]:
    """Fig. 8 look-alike: the three actuators' pressures over three strides (``[analysis] plot_window``)."""
    plt = _pyplot(out_dir)
    out_dir = Path(out_dir)
    t = np.asarray(result.time)
    period = (_param(scenario, "controller", "protrusion_time", PAPER["protrusion_time_s"])
              + _param(scenario, "controller", "stance_time", PAPER["stance_time_s"]))
    window = _analysis_opt(scenario, "plot_window", None)
    if window is None:
        lo = min(2 * period, max(0.0, t[-1] - 3 * period))
        window = (lo, min(t[-1], lo + 3 * period))
    sel = (t >= window[0]) & (t <= window[1])
    s = summary if summary is not None else summarize(result, scenario)

    # Fig. 8 look-alike: central (top), front (middle), rear (bottom)
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    for ax, act in zip(axes, ("central", "front", "rear")):
        ref_name, meas_name = f"controller.p_ref_{act}", f"pneumatics.p_{act}_meas"
        if meas_name in result:
            ax.plot(t[sel], np.asarray(result[meas_name])[sel] / PSI, "-", lw=0.8, label="measured",
                    zorder=3)  # thin, over the true pressure's wide band: both visible
        true_name = f"pneumatics.p_{act}"
        if true_name in result:
            ax.plot(t[sel], np.asarray(result[true_name])[sel] / PSI, "-", lw=2.4, color="tab:red", alpha=0.35,
                    label="true (chamber)", zorder=2)
        if ref_name in result:
            ax.plot(t[sel], np.asarray(result[ref_name])[sel] / PSI, "--", lw=1.2, color="k", label="reference")
        rec = s["actuators"].get(act)
        title = f"{act} actuator"
        if rec:
            title += (f" (RMSE settled {rec['rmse_window_psi']:.3f}, whole run "
                      f"{rec['rmse_whole_run_psi']:.3f} psi")
            if rec.get("deflation_residual_psi") is not None:
                title += f"; {rec['deflation_residual_psi']:+.2f} psi at the end of its deflation phase"
            title += ")"
        ax.set_title(title, fontsize=8)
        ax.set_ylabel("pressure [psi]")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:  # below the axes: inside, it would cover the central's plateau
        fig.legend(handles, labels, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(with_changes(f"Fig. 8 look-alike: pressure tracking (protrusion "
                              f"{_param(scenario, 'controller', 'protrusion_time', 1.6):g} s, stance "
                              f"{_param(scenario, 'controller', 'stance_time', 2.4):g} s)", scenario), fontsize=10)
    fig.tight_layout(rect=(0, 0.035, 1, 1))  # room for the legend
    p = out_dir / "fig8_pressures.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return [p]


def plot_displacement(result, scenario, out_dir, summary=None) -> List[Path]:
    """Fig. 9: the displacements over the whole run, against the paper's average speed."""
    plt = _pyplot(out_dir)
    out_dir = Path(out_dir)
    t = np.asarray(result.time)
    s = summary if summary is not None else summarize(result, scenario)
    fig, ax = plt.subplots(figsize=(7.5, 4))
    ax.plot(t, 100 * np.asarray(result["worm_dynamics.x1"]), lw=1, label="$x_1$ (rear, m1)")
    ax.plot(t, 100 * np.asarray(result["worm_dynamics.x2"]), lw=1, label="$x_2$ (front, m2)")
    ax.plot(t, 100 * centre_of_mass(result, scenario), lw=1.4, color="k", label="centre of mass")
    ax.plot(t, 100 * PAPER["average_speed_m_s"] * (t - t[0]), "--", color="gray",
            label="paper: 0.7 cm/s (52.4 cm in 75 s)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("displacement [cm]")
    ax.set_title(with_changes(f"distance {s['distance_cm']:.1f} cm in {s['duration_s']:.0f} s, "
                              f"{s['average_speed_cm_s']:.3f} cm/s, stride {s['stride_length_cm']:.2f} cm "
                              f"(paper 2.79 cm)", scenario), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8).set_in_layout(False)  # "best", inside the axes: see orchestrator/analysis/__init__.py
    fig.tight_layout()
    p = out_dir / "displacement.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return [p]
