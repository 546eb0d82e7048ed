"""Closed-loop batch engine against the FMU binaries: sweep throughput, ratio measured in one run.

The sweep: the paper experiment (``scenarios/paper_experiment.toml``; ``--pwm averaged`` or, as
shipped, ``resolved``), ``--points`` points of ``--stop-time`` s (default 32 of 10 s, the issue's
target: >= 10x), a list of gait timings and central pressures.  Rows:

``binary``   ``worm-cosim sweep --no-batch --workers 1`` (the FMU binaries through fmpy, one process)
``batch``    ``worm-cosim sweep --batch --workers 1`` (all points stepped together: numpy, and the plant's
             RK4 substeps and the body's coulomb step through their C forms, ``orchestrator/batch_kernels.py``;
             ``--numpy``: numpy only)

both through ``run_sweep`` in this process (what the CLI calls), the same points, and the results
are checked equal bit for bit.  ``--scale K1,K2,...`` then times the batch engine alone at other
batch sizes on a shorter run (``--scale-stop-time``), per point-step, against the binary path's per
point-step cost measured above: the batch size at which the ratio reaches 10x.  ``--split`` times the
batch step's stages (controller, plant with the resolved carrier inside its substeps' C call, body
and its event steps, in C or point by point) around their calls, per step, over ``--points`` points
of ``--stop-time`` s.  ``--profile`` prints where the batch step's time goes (cProfile, top
functions).  ``--base DIR`` (a checkout of other code,
e.g. ``git worktree add /tmp/base <commit>``) times the batch engine alone of DIR and of this checkout
on the same ``--points`` for ``--scale-stop-time`` s, alternately in fresh processes (``--repeat``
each, best kept): the ratio of the two engines, less exposed to the machine's load than two sweeps.

    .venv/bin/python bench/bench_batch_closed_loop.py [--fmu-dir build/fmus] [--points 32] [--stop-time 10]
    .venv/bin/python bench/bench_batch_closed_loop.py --points 8 --stop-time 2 --scale 32,256,1024 --profile

The machine is shared: read the ratios, not the absolute times.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_experiment.toml"


def _points(n):
    """n distinct gaits: protrusion 0.6-2.0 s, stance 1.2-3.0 s, central reference 2.6-3.2 psi."""
    out = []
    for i in range(n):
        a, b, c = (i * 0.618034) % 1.0, (i * 0.381966 + 0.5) % 1.0, (i * 0.754878) % 1.0
        out.append((round(0.6 + 1.4 * a, 4), round(1.2 + 1.8 * b, 4), round(2.6 + 0.6 * c, 4)))
    return out


def _scenario(tmp: Path, n: int, stop_time: float, pwm: str) -> Path:
    pts = _points(n)
    text = f'''extends = "{SCENARIO}"
[simulation]
stop_time = {stop_time}
[components.pneumatics.parameters]
pwm_mode = "{pwm}"
[sweep]
kind = "list"
[sweep.parameters]
"controller.protrusion_time" = {[p[0] for p in pts]}
"controller.stance_time" = {[p[1] for p in pts]}
"controller.p_ref_central_2,controller.p_ref_central_3" = {[f"{p[2]} psi" for p in pts]}
[sweep.outputs]
final = ["worm_dynamics.x_cm", "worm_dynamics.x1", "pneumatics.p_central", "controller.duty_central"]
'''
    path = tmp / f"bench_{n}.toml"
    path.write_text(text.replace("'", '"'))
    return path


def _rows(table: Path):
    from orchestrator.sweep import read_table

    return {int(r["point"]): r for r in read_table(table)}   # keyed by name, the headers' units dropped


def _timed_sweep(sc, out, fmu_dir, batch):
    from orchestrator.sweep import run_sweep

    t0 = time.perf_counter()
    table = run_sweep(sc, out, workers=1, fmu_dir=fmu_dir, batch=batch)
    wall = time.perf_counter() - t0
    s = json.loads((Path(out) / "summary.json").read_text())
    assert s["failed"] == 0 and s["engine"] == ("batch" if batch else "fmu"), s
    return wall, _rows(table)


def _batch_alone(n, stop_time, pwm, profile=False):
    """Seconds per step of the batch engine on n points (no sweep machinery)."""
    from fmus.common.vartable import PSI
    from orchestrator.batch import _params, run_closed_loop_group
    from orchestrator.scenario import load_scenario

    sc = load_scenario(SCENARIO, {"simulation.stop_time": stop_time, "pneumatics.pwm_mode": pwm})
    base = {c: _params(sc, c) for c in ("controller", "pneumatics", "worm_dynamics")}
    params = []
    for pt, st, pc in _points(n):
        p = {c: dict(v) for c, v in base.items()}
        p["controller"].update(protrusion_time=pt, stance_time=st, p_ref_central_2=pc * PSI,
                               p_ref_central_3=pc * PSI)
        params.append(p)
    steps = sc.n_steps
    if profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
    t0 = time.perf_counter()
    run_closed_loop_group(params, ["worm_dynamics.x1"], sc.step_size, steps, sc.start_time)
    wall = time.perf_counter() - t0
    if profile:
        prof.disable()
        print(f"\nwhere a batch step's time goes ({n} points, cProfile, tottime):")
        pstats.Stats(prof).sort_stats("tottime").print_stats(12)
    return wall / steps


def split(n, stop_time, pwm):
    """Where a batch step's time goes: each stage timed around its call (perf_counter), per step."""
    import orchestrator.batch as ob
    from fmus.controller.model import Controller
    from fmus.pneumatics.model import Pneumatics
    from fmus.worm_dynamics.model import WormDynamics

    acc = {}
    calls = {}   # stage -> calls (the scalar event steps: one per point)
    points = []  # the points of each call of the event steps' C form
    undo = []

    def wrap(obj, name, key):
        f = getattr(obj, name)

        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                acc[key] = acc.get(key, 0.0) + time.perf_counter() - t
                calls[key] = calls.get(key, 0) + 1
        setattr(obj, name, timed)
        undo.append((obj, name, f))

    wrap(Controller, "step", "controller")
    wrap(Pneumatics, "_step", "plant (with the carrier)")
    wrap(ob, "body_step_coulomb", "body (with its events)")
    wrap(WormDynamics, "_step_coulomb", "  events, point by point")
    import orchestrator.batch_kernels as bk

    made = bk.body_events

    def timed_events():  # the event steps' C form, timed around each call
        kernel = made()
        if kernel is None:
            return None

        def timed(*a):
            t = time.perf_counter()
            points.append(len(a[0]))
            try:
                return kernel(*a)
            finally:
                acc["  events in C"] = acc.get("  events in C", 0.0) + time.perf_counter() - t
        return timed
    bk.body_events = timed_events
    undo.append((bk, "body_events", made))
    try:
        per_step = _batch_alone(n, stop_time, pwm)
    finally:
        for obj, name, f in reversed(undo):
            setattr(obj, name, f)
    steps = round(stop_time / 1e-3)
    print(f"\nwhere a batch step's time goes ({n} points of {stop_time:g} s, {pwm} PWM, us per step):")
    print(f"  whole step {per_step * 1e6:8.1f}")
    for key, v in acc.items():
        print(f"  {key:30s} {v / steps * 1e6:8.1f}")
    print(f"  {'the rest (the loop, its feeds)':30s} "
          f"{(per_step - sum(v for k, v in acc.items() if not k.startswith(' ')) / steps) * 1e6:8.1f}")
    print(f"  event steps: {sum(points)} in C (in {len(points)} of the {steps} steps), "
          f"{calls.get('  events, point by point', 0)} point by point")


_ALONE = """
import json, sys, time
sys.path.insert(0, {root!r})
from fmus.common.vartable import PSI
from orchestrator.batch import _params, run_closed_loop_group
from orchestrator.scenario import load_scenario
sc = load_scenario({scenario!r}, {{"simulation.stop_time": {stop!r}, "pneumatics.pwm_mode": {pwm!r}}})
base = {{c: _params(sc, c) for c in ("controller", "pneumatics", "worm_dynamics")}}
params = []
for pt, st, pc in {points!r}:
    p = {{c: dict(v) for c, v in base.items()}}
    p["controller"].update(protrusion_time=pt, stance_time=st, p_ref_central_2=pc * PSI, p_ref_central_3=pc * PSI)
    params.append(p)
t0 = time.process_time()
out = run_closed_loop_group(params, ["worm_dynamics.x1", "pneumatics.p_central"], sc.step_size, sc.n_steps, sc.start_time)
wall = time.process_time() - t0
print(json.dumps([wall / sc.n_steps, [float(v).hex() for k in sorted(out) for v in out[k]]]))
"""


def _batch_alone_in(root: Path, n, stop_time, pwm):
    """(CPU seconds per step, final values) of the batch engine of the checkout at root, in a fresh process."""
    import subprocess
    import sys

    code = _ALONE.format(root=str(root), scenario=str(SCENARIO), stop=stop_time, pwm=pwm, points=list(_points(n)))
    import os

    env = dict(os.environ, WORM_FMU_DIR=str((ROOT / "build" / "fmus").resolve()))  # model descriptions only
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(root), env=env)
    if r.returncode:
        return None, r.stderr.strip().splitlines()[-1]
    per_step, values = json.loads(r.stdout.strip().splitlines()[-1])
    return per_step, values


def compare_base(base: Path, n, stop_time, pwm, repeat):
    best = {"base": None, "this": None}
    ends = {}
    for r in range(repeat):
        for name, root in (("base", base), ("this", ROOT)) if r % 2 == 0 else (("this", ROOT), ("base", base)):
            per_step, values = _batch_alone_in(root, n, stop_time, pwm)
            if per_step is None:
                print(f"  {name} ({root}): failed: {values}")
                return
            best[name] = per_step if best[name] is None else min(best[name], per_step)
            ends[name] = values
    print(f"batch engine alone, {n} points of {stop_time:g} s, {pwm} PWM, CPU time, best of {repeat}:")
    print(f"  base {base}: {best['base'] * 1e3:8.2f} ms per step   this {ROOT}: {best['this'] * 1e3:8.2f} ms per step")
    print(f"  this/base: {best['this'] / best['base']:.3f} (speed-up {best['base'] / best['this']:.2f}x); "
          f"same final values: {ends['base'] == ends['this']}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fmu-dir", default="build/fmus")
    ap.add_argument("--points", type=int, default=32)
    ap.add_argument("--stop-time", type=float, default=10.0)
    ap.add_argument("--scale", default="", help="comma-separated batch sizes to time the batch engine alone at")
    ap.add_argument("--scale-stop-time", type=float, default=0.5)
    ap.add_argument("--pwm", choices=("averaged", "resolved"), default="resolved")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--split", action="store_true",
                    help="time the batch step's stages (controller, plant, body, events) alone")
    ap.add_argument("--base", default=None, help="compare the batch engine alone with the checkout at this path")
    ap.add_argument("--repeat", type=int, default=3, help="runs per engine with --base (default 3)")
    ap.add_argument("--numpy", action="store_true",
                    help="the plant's substeps and the body's step in numpy, not their C forms (WORM_BATCH_C=0)")
    args = ap.parse_args()
    if args.numpy:
        os.environ["WORM_BATCH_C"] = "0"
    if args.base:
        compare_base(Path(args.base), args.points, args.scale_stop_time, args.pwm, args.repeat)
        return
    fmu_dir = Path(args.fmu_dir).resolve()
    if not (fmu_dir / "pneumatics.fmu").exists():
        from fmus.build import build

        build(fmu_dir, log=lambda *a: None)
    os.environ.setdefault("WORM_FMU_DIR", str(fmu_dir))  # for the runs of the batch engine alone
    from orchestrator import batch_kernels

    print(f"the batch engine's plant substeps: {batch_kernels.path()}; its coulomb body step: "
          f"{batch_kernels.body_path()}; its controller step: {batch_kernels.controller_path()}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_cl_"))
    try:
        sc = _scenario(tmp, args.points, args.stop_time, args.pwm)
        t_bin, rows_bin = _timed_sweep(sc, tmp / "binary", fmu_dir, False)
        t_bat, rows_bat = _timed_sweep(sc, tmp / "batch", fmu_dir, True)
        cols = [c for c in rows_bin[0] if "." in c]
        same = all(rows_bin[i][c] == rows_bat[i][c] for i in rows_bin for c in cols)
        steps = round(args.stop_time / 1e-3)
        per_bin = t_bin / (args.points * steps)
        print(f"closed loop (paper experiment, {args.pwm} PWM), {args.points} points of {args.stop_time:g} s, 1 kHz, "
              f"--workers 1:")
        print(f"  binary path  {t_bin:8.1f} s   {args.points / t_bin:7.3f} points/s   "
              f"{per_bin * 1e6:7.1f} us per point-step")
        print(f"  batch engine {t_bat:8.1f} s   {args.points / t_bat:7.3f} points/s   "
              f"{t_bat / (args.points * steps) * 1e6:7.1f} us per point-step")
        print(f"  ratio (batch throughput / binary throughput): {t_bin / t_bat:.2f}x; results bit-identical: {same}")
        sizes = [int(k) for k in args.scale.split(",") if k.strip()]
        if sizes:
            print(f"\nbatch engine alone, {args.scale_stop_time:g} s runs, against the binary path's "
                  f"{per_bin * 1e6:.1f} us per point-step above:")
            for k in sizes:
                per_step = _batch_alone(k, args.scale_stop_time, args.pwm)
                print(f"  {k:6d} points  {per_step * 1e3:8.2f} ms per step  {per_step / k * 1e6:8.2f} us per point-step"
                      f"  ratio {per_bin / (per_step / k):6.2f}x", flush=True)
        if args.profile:
            _batch_alone(args.points, args.scale_stop_time, args.pwm, profile=True)
        if args.split:
            split(args.points, args.stop_time, args.pwm)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
