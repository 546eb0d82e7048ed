"""The FMU's float path of the pneumatic plant, before and after a change: its step cost, one run.

    python bench/bench_plant_float_form.py --base /tmp/base_plant            # a checkout of the old code
    python bench/bench_plant_float_form.py --base /tmp/base_plant --stop-time 4 --repeat 7

The plant's inputs (the three duties and the elongation) are recorded once from the closed loop of
``scenarios/paper_experiment.toml`` (``orchestrator.monolithic``, this checkout), for averaged and
resolved PWM.  Then ``Pneumatics`` of this checkout and of ``--base`` (imported side by side in this
process: the base's ``fmus`` package under its own module objects) replay them on floats, with the
scenario's parameters, interleaved, best of ``--repeat``: microseconds per macro step of the plant
alone (what its FMU's ``doStep`` runs; CPU time of this process), the ratio of the bests new/base,
the median and range of the ratios of adjacent runs (each pair runs in alternating order), and
whether the two end on the same bits.
"""
from __future__ import annotations

import argparse
import importlib
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUTPUTS = ("p_rear", "p_central", "p_front", "p_supply", "p_vacuum", "m_air_central", "f_a", "mu1", "mu2",
           "p_rear_meas", "duty_eff_rear", "m_pumped_in")


def _import_from(root: Path):
    """``fmus.pneumatics.model`` of the checkout at root (the ``fmus`` modules loaded so far are set
    aside and put back, so both versions live in this process)."""
    saved = {k: v for k, v in sys.modules.items() if k == "fmus" or k.startswith("fmus.")}
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, str(root))
    try:
        mod = importlib.import_module("fmus.pneumatics.model")
        if not Path(mod.__file__).resolve().is_relative_to(root.resolve()):
            raise SystemExit(f"--base {root}: imported {mod.__file__} instead")
        return mod
    finally:
        sys.path.remove(str(root))
        for k in [k for k in sys.modules if k == "fmus" or k.startswith("fmus.")]:
            del sys.modules[k]
        sys.modules.update(saved)


def _inputs(params, pwm: str, stop_time: float, h: float):
    from orchestrator.monolithic import run_closed_loop

    p = {c: dict(v) for c, v in params.items()}
    p["pneumatics"]["pwm_mode"] = pwm
    names = ["pneumatics.duty_rear", "pneumatics.duty_central", "pneumatics.duty_front", "pneumatics.elongation"]
    out = run_closed_loop(p, stop_time=stop_time, step_size=h, record=names)
    return list(zip(*(out[n].tolist() for n in names)))


def _plant(mod, values):
    m = mod.Pneumatics()
    for k, v in values.items():
        setattr(m, k, v)
    m.initialize(0.0)
    return m


def _replay(m, rows, h):
    t0 = time.process_time()  # CPU time of this process: less of the shared machine's noise
    for i, (d0, d1, d2, e) in enumerate(rows):
        m.duty_rear, m.duty_central, m.duty_front, m.elongation = d0, d1, d2, e
        m.step(i * h, h)
    return 1e6 * (time.process_time() - t0) / len(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="a checkout of the code to compare with (git worktree add ...)")
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_experiment.toml"))
    ap.add_argument("--stop-time", type=float, default=2.0, help="simulated seconds replayed (default 2)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per row, best kept (default 5)")
    args = ap.parse_args(argv)

    from orchestrator import load_scenario
    from orchestrator.monolithic import make_model
    from fmus.pneumatics.variables import TABLE

    sc = load_scenario(args.scenario, {"simulation.stop_time": args.stop_time})
    h = sc.step_size
    params = {n: dict(spec.parameters) for n, spec in sc.components.items()}
    base = _import_from(Path(args.base))
    new = importlib.import_module("fmus.pneumatics.model")
    print(f"plant step on floats, {args.scenario} ({args.stop_time:g} s of h = {h:g} s), best of {args.repeat}")
    print(f"base: {base.__file__}\nnew:  {new.__file__}")
    print(f"{'pwm':<9} {'base us/step':>13} {'new us/step':>12} {'new/base':>9} {'median':>8} {'pairs':>12}  same bits")
    for pwm in ("averaged", "resolved"):
        rows = _inputs(params, pwm, args.stop_time, h)
        p = dict(params["pneumatics"], pwm_mode=pwm)
        resolved = make_model("pneumatics", p)  # the parameters as the FMU gets them (units, mode names)
        values = {v.name: getattr(resolved, v.name) for v in TABLE if v.causality == "parameter"}
        best = {"base": math.inf, "new": math.inf}
        ends, ratios = {}, []
        for r in range(args.repeat):
            pair = {}
            for name, mod in ((("base", base), ("new", new)) if r % 2 == 0 else (("new", new), ("base", base))):
                m = _plant(mod, values)
                pair[name] = _replay(m, rows, h)
                best[name] = min(best[name], pair[name])
                ends[name] = [float(getattr(m, o)).hex() for o in OUTPUTS]
            ratios.append(pair["new"] / pair["base"])
        same = ends["base"] == ends["new"]
        med = statistics.median(ratios)
        print(f"{pwm:<9} {best['base']:13.1f} {best['new']:12.1f} {best['new'] / best['base']:9.3f} "
              f"{med:8.3f} {min(ratios):6.3f}-{max(ratios):.3f}  {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
