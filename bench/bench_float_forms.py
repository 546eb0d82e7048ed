"""Cost of the FMU's float path of the three models, against another checkout, in one run.

    python bench/bench_float_forms.py                    # this checkout alone (us per step)
    python bench/bench_float_forms.py --base /tmp/base   # and another checkout's models, with ratios

The float paths of ``PID.update`` (the float form of ``pid_law``), of the body's ``_slide`` (a ``@dual``
function) and ``_event_flags`` (``_event_flags_float``) and of the plant's ``_step`` and the
functions it calls (``_step_float``, the ``@dual`` functions) are made by
``fmus.common.elementwise.float_form`` from the elementwise source; up to a0207b9 they were
hand-written plain-branch twins.  Rows, one pure-Python step each (no FMI), floats only:

``PID.update alone``      one PID around its set point (both saturations and the linear part)
``controller pid_gait``   ``Controller`` in PID-plus-gait mode, measured pressures varying (3 PIDs a step)
``body coulomb``          ``WormDynamics`` (two masses), stick-slip law, inputs as bench_body_step.py
``body paper``            the same with the paper's loop, which runs none of the changed code: its
                          ratio shows the noise of the measurement
``plant averaged``        ``Pneumatics`` with the parameters of ``--scenario`` (the paper experiment),
``plant resolved``        averaged or resolved PWM, replaying the duties and elongation its closed loop
                          records (``orchestrator.monolithic``, this checkout, ``--stop-time`` s)

``--base`` imports that checkout's whole ``fmus`` package into this process beside this one's (the
modules loaded so far are set aside and put back), and steps both versions side by side: the
workload is cut into chunks, each chunk is timed for one version and then the other (alternating
which goes first), with CPU time (``time.process_time``), and each chunk's fastest of ``--repeat``
rounds counts, so machine noise hits both alike.  The final states of both versions must be equal
(checked).  Not a test: timing only; the ratio is ``this / base``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PLANT_OUTPUTS = ("p_rear", "p_central", "p_front", "p_supply", "p_vacuum", "m_air_central", "f_a", "mu1", "mu2",
                 "p_rear_meas", "duty_eff_rear", "m_pumped_in")


def _import_from(root: Path):
    """The controller, body and plant model modules of the checkout at root, its own ``fmus`` package
    (the ``fmus`` modules loaded so far are set aside and put back, so both versions live here)."""
    names = ("fmus.controller.model", "fmus.worm_dynamics.model", "fmus.pneumatics.model")
    saved = {k: v for k, v in sys.modules.items() if k == "fmus" or k.startswith("fmus.")}
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, str(root))
    try:
        mods = [importlib.import_module(n) for n in names]
        for mod in mods:
            if not Path(mod.__file__).resolve().is_relative_to(root.resolve()):
                raise SystemExit(f"--base {root}: imported {mod.__file__} instead")
        return mods
    finally:
        sys.path.remove(str(root))
        for k in [k for k in sys.modules if k == "fmus" or k.startswith("fmus.")]:
            del sys.modules[k]
        sys.modules.update(saved)


def _plant_inputs(scenario: str, stop_time: float):
    """For averaged and resolved PWM: (the plant's parameters as its FMU gets them, the recorded rows of
    its inputs (duty_rear, duty_central, duty_front, elongation), the step size)."""
    from orchestrator import load_scenario
    from orchestrator.monolithic import make_model, run_closed_loop
    from fmus.pneumatics.variables import TABLE

    sc = load_scenario(scenario, {"simulation.stop_time": stop_time})
    params = {n: dict(spec.parameters) for n, spec in sc.components.items()}
    names = ["pneumatics.duty_rear", "pneumatics.duty_central", "pneumatics.duty_front", "pneumatics.elongation"]
    out = {}
    for pwm in ("averaged", "resolved"):
        p = {c: dict(v) for c, v in params.items()}
        p["pneumatics"]["pwm_mode"] = pwm
        rec = run_closed_loop(p, stop_time=stop_time, step_size=sc.step_size, record=names)
        resolved = make_model("pneumatics", p["pneumatics"])  # units and mode names resolved
        values = {v.name: getattr(resolved, v.name) for v in TABLE if v.causality == "parameter"}
        out[pwm] = (values, list(zip(*(rec[n].tolist() for n in names))), sc.step_size)
    return out


def _workloads(ctl, wd, pn, plant_inputs):
    """name -> (make, steps): make() gives a fresh ``one(i)`` (one step) and ``final()`` (its state)."""
    def pid():
        p = ctl.PID()

        def one(i):
            p.update(20000.0, 19000.0 + 2.0 * (i % 1000), 6e-4, 8e-3, 1e-6, 0.01, 0.05, 0.0, 1.0, 1e-3)
        return one, lambda: (p.i, p.d, p.u)

    def controller():
        m = ctl.Controller()
        m.mode = ctl.PID_GAIT
        m.initialize(0.0)

        def one(i):
            m.p_rear_meas = 9000.0 + 30.0 * (i % 700)
            m.p_central_meas = 15000.0 + 20.0 * (i % 500)
            m.p_front_meas = 8000.0 + 40.0 * (i % 300)
            m.step(i * 1e-3, 1e-3)
        return one, lambda: (m.duty_rear, m.duty_central, m.duty_front, m.gait_phase)

    def body(model):
        def make():
            w = wd.WormDynamics()
            w.friction_model = model
            w.initialize(0.0)

            def one(i):
                w.f_a = 19 * (1 + (i % 1000) / 1000)
                w.mu1 = 1.0 if (i // 500) % 2 else 0.1
                w.mu2 = 0.1 if (i // 500) % 2 else 1.0
                w.step(i * 1e-3, 1e-3)
            return one, lambda: (w.x1, w.v1, w.x2, w.v2, w.f1, w.f2, w.stuck1, w.stuck2, w.events)
        return make

    def plant(pwm):
        values, rows, h = plant_inputs[pwm]

        def make():
            m = pn.Pneumatics()
            for k, v in values.items():
                setattr(m, k, v)
            m.initialize(0.0)

            def one(i):
                m.duty_rear, m.duty_central, m.duty_front, m.elongation = rows[i]
                m.step(i * h, h)
            return one, lambda: [float(getattr(m, o)).hex() for o in PLANT_OUTPUTS]
        return make

    return {"PID.update alone": (pid, 20000), "controller pid_gait": (controller, 10000),
            "body coulomb": (body(wd.COULOMB), 20000), "body paper": (body(wd.PAPER), 20000),
            "plant averaged": (plant("averaged"), len(plant_inputs["averaged"][1])),
            "plant resolved": (plant("resolved"), len(plant_inputs["resolved"][1]))}


def _measure(versions, make_of, steps: int, chunk: int, repeat: int):
    """us per step of each version: the mean over chunks of each chunk's fastest round."""
    n_chunks = steps // chunk
    best = {v: [float("inf")] * n_chunks for v in versions}
    finals = {}
    for rnd in range(repeat):
        runs = {v: make_of[v]() for v in versions}
        for c in range(n_chunks):
            order = list(versions) if (rnd + c) % 2 == 0 else list(reversed(versions))
            for v in order:
                one = runs[v][0]
                t0 = time.process_time()
                for i in range(c * chunk, (c + 1) * chunk):
                    one(i)
                best[v][c] = min(best[v][c], time.process_time() - t0)
        for v in versions:
            finals[v] = runs[v][1]()
    if len({repr(f) for f in finals.values()}) != 1:
        raise SystemExit(f"the versions end in different states: {finals}")
    return {v: sum(b) / (n_chunks * chunk) * 1e6 for v, b in best.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", type=Path, help="another checkout (e.g. a git worktree of main) to compare with")
    ap.add_argument("--repeat", type=int, default=10, help="rounds; each chunk's fastest counts (default 10)")
    ap.add_argument("--chunk", type=int, default=500, help="steps per timed chunk (default 500)")
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_experiment.toml"),
                    help="the plant's parameters and its recorded inputs (default: the paper experiment)")
    ap.add_argument("--stop-time", type=float, default=2.0, help="plant inputs recorded, seconds (default 2)")
    a = ap.parse_args()
    from fmus.controller import model as ctl
    from fmus.pneumatics import model as pn
    from fmus.worm_dynamics import model as wd

    plant_inputs = _plant_inputs(a.scenario, a.stop_time)
    loads = {"this": _workloads(ctl, wd, pn, plant_inputs)}
    if a.base is not None:
        loads["base"] = _workloads(*_import_from(a.base.resolve()), plant_inputs)
    versions = tuple(v for v in ("base", "this") if v in loads)
    print(f"us/step, CPU time, best of {a.repeat} per {a.chunk}-step chunk" +
          ("" if a.base is None else f"; base = {a.base}"))
    print(f"{'':22s}" + "".join(f"{v:>9s}" for v in versions) + ("  this/base" if a.base else ""))
    for name in loads["this"]:
        steps = loads["this"][name][1]
        us = _measure(versions, {v: loads[v][name][0] for v in versions}, steps, a.chunk, a.repeat)
        row = "".join(f"{us[v]:9.3f}" for v in versions)
        if a.base:
            row += f"  {us['this'] / us['base']:9.3f}"
        print(f"{name:22s}{row}", flush=True)


if __name__ == "__main__":
    main()
