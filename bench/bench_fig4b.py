"""Fig. 4b (100 points x 60 s) through `worm-cosim sweep` against a plain numpy loop.

The sweep runs its default path for this scenario (the batch engine, ``orchestrator/batch.py``;
``--batch`` is passed if this checkout's default is still the FMU path), end to end in its own
process with one worker.  The reference is the same loop written here in plain numpy, independent of
the project's models: the ZOH matrices of the paper's A and B1 (scipy's expm of the augmented
matrix), the literal Fig. 3 friction law ``f_i = sign(v_i) mu_i m_i g``, the feedforward inputs, all
vectorised over the 100 points.  Its final x1 must agree with the sweep's to 1e-9 m (the check that
the two compute the same thing); then the ratio of wall times is printed (target: at most 2).

    .venv/bin/python bench/bench_fig4b.py [--stop-time 60] [--fmu-dir build/fmus] [--baseline /tmp/base]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.linalg import expm

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "fig4b.toml"


def numpy_fig4b(p, ff_freq, fr_freq, h, n_steps):
    """Final x1 of each point (arrays ff_freq, fr_freq): the Fig. 3 loop in numpy, x' = A x + B1 u."""
    m1, m2, k, c, g = p["m1"], p["m2"], p["k"], p["c"], p["g"]
    a = np.array([[0, 1, 0, 0], [-k / m1, -c / m1, k / m1, c / m1], [0, 0, 0, 1], [k / m2, c / m2, -k / m2, -c / m2]])
    b = np.array([[0, 0, 0], [-1 / m1, -1 / m1, 0], [0, 0, 0], [1 / m2, 0, -1 / m2]])
    aug = np.zeros((7, 7))
    aug[:4, :4], aug[:4, 4:] = a * h, b * h
    e = expm(aug)
    ad, bd = e[:4, :4], e[:4, 4:]
    x = np.zeros((4, len(ff_freq)))
    u = np.empty((3, len(ff_freq)))
    w = 2 * math.pi * ff_freq
    l1, l2 = m1 * g, m2 * g
    shift = p["phi"] / (2 * math.pi)
    for n in range(n_steps):
        t = n * h
        u[0] = p["ff_bias"] + p["ff_amplitude"] * np.sin(w * t + p["ff_phase"])
        # square waves: high during the first `duty` of each period; phase rounded to 1e-9 periods
        # (the controller's documented convention, so that edges on the grid switch in the same step)
        c1 = np.round(fr_freq * t + p["friction_phase"] / (2 * math.pi), 9)
        c2 = np.round(c1 - shift, 9)
        mu1 = np.where(c1 - np.floor(c1) < p["friction_duty"], p["mu_high"], p["mu_low"])
        mu2 = np.where(c2 - np.floor(c2) < p["friction_duty"], p["mu_high"], p["mu_low"])
        u[1] = np.sign(x[1]) * mu1 * l1
        u[2] = np.sign(x[3]) * mu2 * l2
        x = ad @ x + bd @ u
    return x[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stop-time", type=float, default=60.0)
    ap.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus"))
    ap.add_argument("--repeat", type=int, default=2, help="runs of each, interleaved; the best is reported")
    ap.add_argument("--baseline", metavar="DIR", help="also time the sweep from another checkout of this project "
                    "(in this venv): before/after in one run")
    args = ap.parse_args()
    fmu_dir = Path(args.fmu_dir)
    if not (fmu_dir / "worm_dynamics.fmu").exists():
        from fmus.build import build

        build(fmu_dir, log=lambda *a: None)
    from orchestrator.scenario import load_scenario
    from orchestrator.sweep import read_table

    sc = load_scenario(SCENARIO, {"simulation.stop_time": args.stop_time}, fmu_dir)
    par = {}
    from fmus.controller.variables import TABLE as CTRL
    from fmus.worm_dynamics.variables import TABLE as BODY

    for name, table in (("controller", CTRL), ("worm_dynamics", BODY)):
        par.update({v.name: v.start for v in table if v.start is not None})
        par.update({k: float(v) for k, v in sc.components[name].parameters.items() if not isinstance(v, str)})
    assert par["surface_scale_0"] == par["surface_scale_1"] == 1.0, "the numpy loop has no surface map"
    assert (par["x1_start"], par["x2_start"], par["v1_start"], par["v2_start"]) == (0, 0, 0, 0)

    cmd = [str(Path(sys.executable).with_name("worm-cosim")), "sweep", str(SCENARIO), "--workers", "1",
           "--fmu-dir", str(fmu_dir)]
    with tempfile.TemporaryDirectory(prefix="bench_fig4b_") as tmp:  # which engine does the default use?
        subprocess.run(cmd + ["--out", tmp, "--set", "simulation.stop_time=0.002"], check=True,
                       stdout=subprocess.DEVNULL)
        default_engine = json.loads((Path(tmp) / "summary.json").read_text())["engine"]
    if default_engine != "batch":
        print(f"(this checkout's default sweep engine is {default_engine!r}: passing --batch)")
        cmd.append("--batch")
    cmd += ["--set", f"simulation.stop_time={args.stop_time}"]
    t_sweep, t_engine, t_np, t_base = [], [], [], []
    base_cmd = [sys.executable, "-m", "orchestrator.cli"] + cmd[1:]
    base_env = dict(os.environ, PYTHONPATH=str(Path(args.baseline).resolve())) if args.baseline else None
    for _ in range(args.repeat):  # interleaved, best of each: the machine is shared
        if args.baseline:
            with tempfile.TemporaryDirectory(prefix="bench_fig4b_base_") as tmp:
                t0 = time.perf_counter()
                subprocess.run(base_cmd + ["--out", tmp], check=True, stdout=subprocess.DEVNULL, env=base_env,
                               cwd=args.baseline)
                t_base.append(time.perf_counter() - t0)
        with tempfile.TemporaryDirectory(prefix="bench_fig4b_") as tmp:
            t0 = time.perf_counter()
            subprocess.run(cmd + ["--out", tmp], check=True, stdout=subprocess.DEVNULL)
            t_sweep.append(time.perf_counter() - t0)
            summary = json.loads((Path(tmp) / "summary.json").read_text())
            rows = sorted(read_table(Path(tmp) / "sweep.csv"), key=lambda r: int(r["point"]))  # names, no units
        assert summary["engine"] == "batch" and summary["failed"] == 0, summary
        t_engine.append(summary["wall_time_s"])
        ff = np.array([float(r["controller.ff_frequency"]) for r in rows])
        fr = np.array([float(r["controller.friction_frequency"]) for r in rows])
        t0 = time.perf_counter()
        x1_np = numpy_fig4b(par, ff, fr, sc.step_size, sc.n_steps)
        t_np.append(time.perf_counter() - t0)
    x1_sweep = np.array([float(r["worm_dynamics.x1"]) for r in rows])
    t_sweep, t_engine, t_np = min(t_sweep), min(t_engine), min(t_np)
    diff = float(np.max(np.abs(x1_np - x1_sweep)))
    print(f"Fig. 4b, {len(rows)} points x {args.stop_time:g} s at {1 / sc.step_size:g} Hz")
    print(f"  max |x1 sweep - x1 numpy| = {diff:.2e} m  (must be < 1e-9 m)")
    print(f"  best of {args.repeat}, interleaved:")
    print(f"  worm-cosim sweep --workers 1, whole process (start-up, {len(rows)} scenario loads, table, "
          f"plot):  {t_sweep:6.2f} s")
    print(f"  the same sweep's points alone (summary.json wall_time_s, engine {summary['engine']}):"
          f"{t_engine:13.2f} s")
    print(f"  plain numpy loop (in this process):{t_np:49.2f} s")
    print(f"  ratio whole sweep / numpy: {t_sweep / t_np:.2f}, points alone / numpy: {t_engine / t_np:.2f}"
          f"  (target <= 2)")
    if t_base:
        print(f"  baseline sweep, whole process: {min(t_base):.2f} s, ratio to numpy {min(t_base) / t_np:.2f}")
    if not diff < 1e-9:
        sys.exit("the numpy loop and the sweep disagree: the comparison is not like with like")


if __name__ == "__main__":
    main()
