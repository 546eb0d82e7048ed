"""Analysis of the Section III runs (Fig. 4a): average speed and the time histories."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import with_changes

PAPER_SPEED_CM_S = 10.52  # Fig. 4(a): 6.31 m/min


def average_speed(t, x) -> float:
    """Least-squares slope of x(t) over the whole run [m/s] (robust to the within-stride wiggle)."""
    return float(np.polyfit(t, x, 1)[0])


def summarize(result, scenario) -> dict:
    t = result.time
    x1, x2 = result["worm_dynamics.x1"], result["worm_dynamics.x2"]
    target = float(scenario.analysis.get("target_speed_cm_s", PAPER_SPEED_CM_S))
    # "both masses travel in an approximately linear motion": the speed is the slope of a
    # straight-line fit to the mean position of the two masses over the whole run
    v = average_speed(t, 0.5 * (x1 + x2))
    dur = float(t[-1] - t[0])
    return {
        "duration_s": dur,
        "final_x1_m": float(x1[-1]),
        "final_x2_m": float(x2[-1]),
        "average_speed_m_s": v,
        "average_speed_cm_s": 100.0 * v,
        "average_speed_m_min": 60.0 * v,
        "endpoint_speed_x1_cm_s": 100.0 * float(x1[-1] - x1[0]) / dur,
        "paper_speed_cm_s": target,
        "relative_error": float(100.0 * v / target - 1.0),
    }


def _setting(scenario):
    """(friction law name, f_a amplitude) of the run, for the plot title."""
    body, ctrl = scenario.components.get("worm_dynamics"), scenario.components.get("controller")
    law, amp = "?", float("nan")
    if body is not None:
        var = body.info.variables["friction_model"]
        code = body.parameters.get("friction_model", var.start)
        law = {v: k for k, v in var.choices}.get(code, str(code))
    if ctrl is not None:
        amp = float(ctrl.parameters.get("ff_amplitude", ctrl.info.variables["ff_amplitude"].start))
    return law, amp


def plot(result, scenario, out_dir: Path, summary=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.time
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.plot(t, result["worm_dynamics.x1"], label="$x_1$ (m1)")
    a1.plot(t, result["worm_dynamics.x2"], label="$x_2$ (m2)", ls="--")
    a1.set_ylabel("displacement [m]")
    a1.legend().set_in_layout(False)  # "best", inside the axes: see orchestrator/analysis/__init__.py
    a1.grid(alpha=0.3)
    s = summary if summary is not None else summarize(result, scenario)
    law, amp = _setting(scenario)
    a1.set_title(with_changes(f"Fig. 4(a) look-alike ({law} friction, A = {amp:g} N): average speed "
                              f"{s['average_speed_cm_s']:.2f} cm/s (paper {s['paper_speed_cm_s']:.2f} cm/s)",
                              scenario), fontsize=10)
    a2.plot(t, result["worm_dynamics.v1"], label="$v_1$", lw=0.8)
    a2.plot(t, result["worm_dynamics.v2"], label="$v_2$", lw=0.8, ls="--")
    a2.set_ylabel("velocity [m/s]")
    a2.set_xlabel("time [s]")
    a2.legend().set_in_layout(False)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    out = [Path(out_dir) / "fig4a.png"]
    fig.savefig(out[0], dpi=120)
    # zoom on the first three strides, where the gait is visible
    for ax in (a1, a2):
        ax.set_xlim(t[0], t[0] + 3.0)
    a1.relim()
    m = t <= t[0] + 3.0
    a1.set_ylim(min(result["worm_dynamics.x1"][m].min(), result["worm_dynamics.x2"][m].min()) - 0.01,
                max(result["worm_dynamics.x1"][m].max(), result["worm_dynamics.x2"][m].max()) + 0.01)
    out.append(Path(out_dir) / "fig4a_zoom.png")
    fig.savefig(out[1], dpi=120)
    plt.close(fig)
    return out
