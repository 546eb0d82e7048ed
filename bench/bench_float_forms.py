"""Cost of the FMU's float path of the controller and body models, against another checkout, in one run.

    python bench/bench_float_forms.py                    # this checkout alone (us per step)
    python bench/bench_float_forms.py --base /tmp/base   # and another checkout's models, with ratios

The float paths of ``PID.update`` (``_update_float``) and of the body's ``_slide`` and
``_event_flags`` (``_slide_float``, ``_event_flags_float``) are made by
``fmus.common.elementwise.float_form`` from the elementwise source; up to a0207b9 they were
hand-written plain-branch twins.  Rows, one pure-Python step each (no FMI), floats only:

``PID.update alone``      one PID around its set point (both saturations and the linear part)
``controller pid_gait``   ``Controller`` in PID-plus-gait mode, measured pressures varying (3 PIDs a step)
``body coulomb``          ``WormDynamics`` (two masses), stick-slip law, inputs as bench_body_step.py
``body paper``            the same with the paper's loop, which runs none of the changed code: its
                          ratio shows the noise of the measurement

``--base`` loads that checkout's ``fmus/controller/model.py`` and ``fmus/worm_dynamics/model.py``
into this process under other module names (they import this checkout's ``fmus.common`` and
``variables``, so those files must be the same in both: checked, else the script stops), and steps
both versions side by side: the workload is cut into chunks, each chunk is timed for one version and
then the other (alternating which goes first), with CPU time (``time.process_time``), and each chunk's
fastest of ``--repeat`` rounds counts, so machine noise hits both alike.  The final states of both
versions must be equal (checked).  Not a test: timing only; the ratio is ``this / base``.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MODELS = {"controller": "fmus/controller/model.py", "worm_dynamics": "fmus/worm_dynamics/model.py"}


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _same_dependencies(base: Path) -> None:
    """The files the two model modules import must be this checkout's (they are imported from here)."""
    deps = sorted((ROOT / "fmus" / "common").glob("*.py")) + [ROOT / "fmus/controller/variables.py",
                                                             ROOT / "fmus/worm_dynamics/variables.py"]
    for f in deps:
        other = base / f.relative_to(ROOT)
        if not other.exists() or other.read_bytes() != f.read_bytes():
            raise SystemExit(f"{other} differs from {f}: the base's models would run with this checkout's "
                             f"{f.relative_to(ROOT)}; compare checkouts that share it")


def _workloads(ctl, wd):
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

    return {"PID.update alone": (pid, 20000), "controller pid_gait": (controller, 10000),
            "body coulomb": (body(wd.COULOMB), 20000), "body paper": (body(wd.PAPER), 20000)}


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
    a = ap.parse_args()
    from fmus.controller import model as ctl
    from fmus.worm_dynamics import model as wd

    loads = {"this": _workloads(ctl, wd)}
    if a.base is not None:
        base = a.base.resolve()
        _same_dependencies(base)
        loads["base"] = _workloads(_load(base / MODELS["controller"], "base_controller_model"),
                                   _load(base / MODELS["worm_dynamics"], "base_worm_dynamics_model"))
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
