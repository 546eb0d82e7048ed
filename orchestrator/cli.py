"""``worm-cosim``: build, check and run the crawler's FMUs."""
from __future__ import annotations

import argparse
import errno
import math
import os
import sys
from pathlib import Path

from .errors import CosimError

EPILOG = """examples:
  worm-cosim build                                  # the three FMUs into build/fmus/
  worm-cosim validate                               # fmpy validation + project rules + load through the binary, exits 1 on problems
  worm-cosim run scenarios/fig4a.toml --out results/fig4a
  worm-cosim run scenarios/fig4a.toml --out results/fig4a --set controller.phi="0.6 pi rad"
  worm-cosim sweep scenarios/fig4c.toml --out results/fig4c --workers 2
  worm-cosim optimize scenarios/optimize_gait.toml --out results/optimize_gait --workers 2
  worm-cosim fit scenarios/hil_gait.toml results/hil_valves/results.csv --out results/fit --param pneumatics.valve_C_supply=0.5e-9:2e-9
  worm-cosim analyze controllability
  worm-cosim animate results/fig4a --out results/fig4a/crawl.gif --start 0 --stop 5   # see the gait
  worm-cosim export-ssp scenarios/smoke.toml build/smoke.ssp
  worm-cosim export-fmu scenarios/smoke.toml build/smoke_robot.fmu   # the whole robot as one FMU
  worm-cosim paper --out results/paper               # the paper, end to end
  worm-cosim scenario nseg --segments 5 --wave retrograde --lag 0.25 --out build/n5.toml   # N-segment worm
"""


def _overrides(items, in_process=False):
    from .scenario import parse_value

    out = {"simulation.execution": "in-process"} if in_process else {}
    for item in items or []:
        if "=" not in item or not item.split("=", 1)[0].strip():
            raise CosimError(f"--set {item!r}: expected COMPONENT.NAME=VALUE")
        k, v = item.split("=", 1)
        out[k.strip()] = parse_value(v)
    return out


def _pool_options(p) -> None:
    """--workers and --scheduler, as sweep and optimize take them."""
    p.add_argument("--workers", type=_positive_int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the points on a Dask cluster (tcp://host:8786), or 'local[:N]' for a LocalCluster")


def _model_options(p, fmu_dir: dict, set_help=None) -> None:
    """--set, --fmu-dir and --in-process, as sweep, optimize and fit take them."""
    p.add_argument("--set", action="append", metavar="COMPONENT.NAME=VALUE", help=set_help)
    p.add_argument("--fmu-dir", **fmu_dir)
    p.add_argument("--in-process", action="store_true",
                   help="call pythonfmu FMUs' Python classes directly (bit-identical, faster; other FMUs use "
                        "their binary)")


def _positive_int(text):
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


def _existing_dir(text):
    """--fmu-dir: a folder that exists (FMU names are looked up only there; a typo is named at once)."""
    if not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text}: no such folder" if not os.path.exists(text) else
                                         f"{text}: not a folder")
    return text


def _segments(text):
    from fmus.worm_dynamics.variables import MAX_SEGMENTS

    n = _positive_int(text)
    if not 2 <= n <= MAX_SEGMENTS:
        raise argparse.ArgumentTypeError(f"{n} segments: the body has 2 .. {MAX_SEGMENTS}")
    return n


def _positive_float(text):
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number > 0")
    return x


def _fmu_dir(args) -> Path:
    from .scenario import default_fmu_dir

    return Path(args.fmu_dir) if args.fmu_dir else default_fmu_dir()


def cmd_build(args):
    from fmus import MODELS
    from fmus.build import build

    unknown = [n for n in args.fmu if n not in MODELS]
    if unknown:
        import difflib

        close = difflib.get_close_matches(unknown[0], MODELS, n=1, cutoff=0.4)
        raise CosimError(f"no FMU named {unknown[0]!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                         + f"; the FMUs are {', '.join(MODELS)}")
    if args.fmi == 3 and args.binary == "stock":
        raise CosimError("--binary stock is for FMI 2.0 only (pythonfmu's binary has no FMI 3.0 ABI)")
    try:
        build(Path(args.out), names=args.fmu or MODELS, binary=args.binary, fmi=args.fmi,
              segments=args.segments)
    except ValueError as exc:
        raise CosimError(str(exc)) from None
    from fmus.common import vector_libm

    try:  # the batch engine's exact sin/exp/log/pow loops, so that the first sweep does not compile them
        path, compiled = vector_libm.build_status()
        print(f"{'built' if compiled else 'cached (reused)'} {path} (the batch engine's C library loops)")
    except (RuntimeError, OSError) as exc:
        print(f"note: the batch engine's C library loops were not built ({' '.join(str(exc).split())[:300]}); "
              f"on AVX-512 machines it maps Python's math instead (exact, slower)", file=sys.stderr)
    return 0


def cmd_scenario(args):
    from .nseg import write_scenario

    try:
        path = write_scenario(Path(args.out), segments=args.segments, wave=args.wave, lag=args.lag,
                              template=Path(args.template), stop_time=args.stop_time)
    except (ValueError, OSError) as exc:
        raise CosimError(str(exc)) from None
    fmu = "worm_dynamics" if args.segments == 2 else f"worm_dynamics_n{args.segments}"
    print(f"wrote {path} ({args.segments} masses, {args.wave} wave, lag {args.lag:g}); it needs {fmu}.fmu "
          f"(worm-cosim build --segments {args.segments})")
    return 0


def cmd_validate(args):
    from fmus.build import fmu_paths

    from .scenario import _fmu_dir_origin
    from .validate import find_fmu, validate

    folder = _fmu_dir(args)
    if args.fmu:  # files, or names looked up in --fmu-dir / $WORM_FMU_DIR / build/fmus
        paths = [str(find_fmu(a, folder, _fmu_dir_origin(args.fmu_dir))) for a in args.fmu]
    else:
        paths = [str(p) for p in fmu_paths(folder)]
    bad = 0
    for path, problems in validate(paths).items():
        if problems:
            bad += 1
            print(f"{path}: {len(problems)} problem(s)")
            for p in problems:
                print(f"  - {p}")
        else:
            print(f"{path}: no problems")
    return 1 if bad else 0


def cmd_run(args):
    from . import run_scenario

    res = run_scenario(args.scenario, args.out, overrides=_overrides(args.set, args.in_process),
                       progress=args.progress,
                       fmu_dir=args.fmu_dir)
    s = res.summary
    from .scenario import STALE_PRINTED

    for w in s.get("warnings", []):
        if w not in STALE_PRINTED:  # (those were said when the scenario was loaded)
            print(f"worm-cosim run: warning: {w}", file=sys.stderr)
    if s["status"] != "completed":
        print(f"{s['scenario']}: {s['status']} at t = {s['end_time_s']:.3f} s after {s['steps_done']} steps; "
              f"the results up to there are in {args.out}", file=sys.stderr)
        return 130 if "SIGINT" in s["status"] else 143
    print(f"{s['scenario']}: {s['steps_done']} steps of {s['step_size_s'] * 1e3:g} ms in {s['wall_time_s']:.2f} s "
          f"({s['us_per_step']:.1f} us/step); results in {args.out}")
    for line in _analysis_lines(s.get("analysis", {})):
        print("  " + line)
    return 0


def _analysis_lines(analysis, prefix=""):
    for k, v in analysis.items():
        if isinstance(v, dict):
            if len(v) > 12:
                continue
            yield from _analysis_lines(v, f"{prefix}{k}.")
        elif isinstance(v, (int, float, str)) and not isinstance(v, bool):
            yield f"{prefix}{k} = {v:.6g}" if isinstance(v, float) else f"{prefix}{k} = {v}"


def _count(n: int, word: str) -> str:
    """``"1 point"``, ``"2 points"``."""
    return f"{n} {word}" + ("" if n == 1 else "s")


def cmd_sweep(args):
    from .sweep import engine_of, run_sweep

    overrides = _overrides(args.set, args.in_process)
    batch = True if args.batch else (False if args.no_batch else None)
    use_batch, reason = engine_of(args.scenario, overrides, args.fmu_dir, batch, args.scheduler)
    # say which engine runs, and why (the default: why not the batch engine)
    if use_batch:
        from .scenario import load_scenario

        scenario = load_scenario(args.scenario, overrides, args.fmu_dir)
        closed = "pneumatics" in scenario.components  # the closed loop of the experiment
        what = "numpy arrays"  # Section III: no C forms of model functions
        if closed:
            from fmus.worm_dynamics.model import COULOMB

            from . import batch_kernels
            from .batch import _params

            body = _params(scenario, "worm_dynamics")
            what = batch_kernels.what_runs(coulomb=int(body["friction_model"]) == COULOMB)
        print(f"sweep: batch engine{', as --batch asks' if batch else ''} (points stepped together: {what}, "
              f"bit-identical to the FMUs; --no-batch runs the FMUs"
              f"{'; --in-process does not apply to the batch engine' if args.in_process else ''})", file=sys.stderr)
    elif batch is False:
        print(f"sweep: FMUs (--no-batch{'; --in-process: their Python classes' if args.in_process else ''})",
              file=sys.stderr)
    elif batch is None:
        print(f"sweep: FMUs (not the batch engine: {reason})", file=sys.stderr)
    if use_batch:
        from fmus.common.elementwise import transcendental_path

        path = transcendental_path()
        if path.startswith("math mapped"):  # numpy's sin/exp/... not exact here and no C loops
            print(f"sweep: sin/exp/log/pow map Python's math over the points (exact, slower): the C loops "
                  f"(fmus/common/vector_libm.py) are not available: {path.split(': ', 1)[1]}", file=sys.stderr)
        if closed:
            if not batch_kernels.plant():
                print(f"sweep: the closed loop's plant steps in numpy, not its C forms ({batch_kernels.reason()}): "
                      f"slower than the FMUs below a few dozen points (--no-batch runs the FMUs)", file=sys.stderr)
    table = run_sweep(args.scenario, args.out, workers=args.workers,
                      overrides=overrides, fmu_dir=args.fmu_dir,
                      progress=args.progress, scheduler=args.scheduler, restart=args.restart, batch=batch)
    import json

    s = json.loads((table.parent / "summary.json").read_text())
    if s.get("status", "completed") != "completed":
        print(f"{s['scenario']}: {s['status']}; the finished points are in {table}; rerunning into the same "
              f"--out computes only the rest", file=sys.stderr)
        return 130 if "SIGINT" in s["status"] else 143
    print(f"{s['scenario']}: {_count(s['computed'], 'point')} computed, {s['reused']} reused, {s['failed']} failed, "
          f"{s['wall_time_s']:.1f} s on the {'batch engine' if s.get('engine') == 'batch' else 'FMUs'}; table {table}")
    if s.get("plot_error"):
        print(f"  plot: {s['plot_error']}")
    if s["failed"]:
        print(f"  {_count(s['failed'], 'point')} failed: see the error column of {table}; rerunning into the same "
              f"--out retries only those", file=sys.stderr)
        return 1
    return 0


def cmd_optimize(args):
    from .optimize import run_optimize

    s = run_optimize(args.scenario, args.out, workers=args.workers, overrides=_overrides(args.set, args.in_process),
                     fmu_dir=args.fmu_dir, budget=args.budget, batch=False if args.no_batch else None,
                     scheduler=args.scheduler, restart=args.restart, progress=args.progress)
    e = s["evaluations"]
    print(f"{s['scenario']}: {s['status']}; {e['computed']} runs computed, {e['reused']} reused from history.csv, "
          f"{e['failed']} failed, {s['wall_time_s']:.1f} s on {s['engine']}; results in {args.out}")
    if s["engine_note"]:
        print(f"  not the batch engine: {s['engine_note']}")
    if s["note"]:
        print(f"  note: {s['note']}")
    opt = s["optimum"]
    stopped = s["status"] != "completed"
    if stopped:
        print(f"{s['scenario']}: {s['status']}; the finished runs are in {args.out}/history.csv; rerunning into "
              f"the same --out computes only the rest", file=sys.stderr)
    if opt is None:
        print("  no feasible run: see history.csv", file=sys.stderr)
        return (130 if "SIGINT" in s["status"] else 143) if stopped else 1
    from .optimize import with_unit

    unit = s.get("units", {}).get
    for k, v in opt["parameters"].items():
        print(f"  {k} = {with_unit(v, unit(k, ''))}" + ("  (at a bound)" if k in opt["at_bound"] else ""))
    print(f"  {s['sense']} {s['objective']}: {with_unit(opt['objective'], unit(s['objective'], ''))}")
    for c in opt["constraints"]:
        print(f"  {c['metric']} = {with_unit(c['value'], unit(c['metric'], ''))}"
              + ("  (at its limit)" if c["at_limit"] else ""))
    return (130 if "SIGINT" in s["status"] else 143) if stopped else 0


def cmd_fit(args):
    from .fit import parse_param, run_fit

    params = [parse_param(p) for p in args.param or []]
    s = run_fit(args.scenario, args.data, args.out, params=params, overrides=_overrides(args.set, args.in_process),
                fmu_dir=args.fmu_dir, columns=args.column, max_runs=args.max_runs)
    print(f"{s['scenario']}: {s['status']}; {s['runs']} runs, {s['samples']} samples of {len(s['columns'])} "
          f"column(s), RMS of the scaled residuals {s['rms_scaled_residual']:.4g}; results in {args.out}")
    for name, e in s["estimates"].items():
        print(f"  {name} = {e['value']:.6g}  (95 % interval {e['ci95'][0]:.6g} .. {e['ci95'][1]:.6g})"
              + ("  (at a bound)" if e["at_bound"] else ""))
    if s["status"] != "completed":
        print(f"fit: {s['status']}: {s['note']}; raise --max-runs", file=sys.stderr)
        return 1
    return 0


def cmd_analyze(args):
    from .controllability import report, report_chain

    if args.what != "controllability":
        raise CosimError(f"unknown analysis {args.what!r}")
    if args.segments:
        text, ok = report_chain(range(2, args.segments + 1), m=args.m1, k=args.k, c=args.c)
    else:
        text, ok = report(m1=args.m1, m2=args.m2, k=args.k, c=args.c)
    print(text)
    return 0 if ok else 1


def cmd_animate(args):
    from .animate import animate

    a = animate(args.results, args.out, fps=args.fps, speed=args.speed, start=args.start, stop=args.stop)
    print(f"wrote {a.path}: {a.frames} frames of the {a.n}-mass body {a.body!r} in {a.wall_time_s:.1f} s")
    return 0


def cmd_export_ssp(args):
    from .ssp import export_ssp

    path = export_ssp(args.scenario, args.output, fmu_dir=args.fmu_dir)
    print(f"wrote {path}")
    return 0


def cmd_export_fmu(args):
    from .export_fmu import export_fmu

    res = export_fmu(args.scenario, args.output, fmu_dir=args.fmu_dir, overrides=_overrides(args.set))
    print(f"wrote {res.path}: {len(res.parameters)} parameters, {len(res.outputs)} outputs, "
          f"step {res.step_size:g} s, {'sequential (Gauss-Seidel)' if res.sequential else 'parallel (Jacobi)'}")
    return 0


def cmd_docs(args):
    from .docs import update_readmes

    changed = update_readmes(check=args.check)
    if args.check and changed:
        print("out of date: " + ", ".join(changed))
        return 1
    print("up to date" if not changed else "updated: " + ", ".join(changed))
    return 0


def cmd_paper(args):
    from .paper import run_paper

    return run_paper(Path(args.out), fmu_dir=_fmu_dir(args), quick=args.quick, workers=args.workers)


def cmd_hil(args):
    import json

    from .hil import run_hil
    from .hil.pacing import timing_headline

    try:
        faults = json.loads(args.faults) if args.faults else None
    except json.JSONDecodeError as exc:
        raise CosimError(f"--faults is not valid JSON ({exc.msg} at character {exc.pos}): expected e.g. "
                         f"'[{{\"kind\": \"stale\", \"sensor\": \"rear\", \"at\": 1.0}}]'") from None
    res = run_hil(args.scenario, daq=args.daq, duration=args.duration, out_dir=args.out, fmu_dir=args.fmu_dir,
                  overrides=_overrides(args.set), grpc_address=args.grpc, faults=faults,
                  realtime=not args.no_realtime, reset_latch=args.reset_latch)
    s = res.summary
    timing = timing_headline(s["hil"]["timing"])
    print(f"{s['scenario']} on {s['daq']}: {s['status']}; {s['steps_done']} ticks of {s['step_size_s'] * 1e3:g} ms, "
          f"{timing}; results in {args.out}")
    for k, v in s["hil"]["realtime"].items():
        print(f"  {k}: {v}")
    trip = s["hil"]["safety"]["trip"]
    if trip:
        print(f"  safe state ({trip['kind']} at t = {trip['time_s']:.3f} s): {trip['message']}")
    return 0 if s["status"] == "completed" else 3


def make_parser():
    p = argparse.ArgumentParser(
        prog="worm-cosim",
        description="FMI 2.0 co-simulation of the earthworm-inspired soft crawling robot "
                    "(Ge, Calderon, Perez-Arancibia, ROBIO 2017): build the FMUs, validate them, "
                    "run scenarios and sweeps, export SSP, run hardware in the loop.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    fmu_dir = dict(default=None, type=_existing_dir, help="where FMU names are looked up after the scenario's folder, "
                                      "only there (default: $WORM_FMU_DIR, else build/fmus)")

    b = sub.add_parser("build", help="build the three FMUs (FMI 2.0 co-simulation; --fmi 3: FMI 3.0)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  worm-cosim build --out build/fmus            # FMI 2.0 -> build/fmus/*.fmu\n"
                              "  worm-cosim build --fmi 3 --out build/fmus    # FMI 3.0 -> build/fmus/fmi3/*.fmu\n"
                              "  worm-cosim build --segments 5 worm_dynamics   # -> build/fmus/worm_dynamics_n5.fmu")
    b.add_argument("--out", default="build/fmus", help="output folder (default: build/fmus; FMI 3.0: its fmi3/ subfolder)")
    b.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs: 2 (default) or 3 (FMI 3.0 co-simulation, same models and tables)")
    b.add_argument("--binary", choices=("native", "stock"), default="native",
                   help="native: this project's C wrapper, loads in any FMI host (default); "
                        "stock: pythonfmu's own binary, Python hosts only")
    b.add_argument("--segments", type=_segments, default=2, metavar="N",
                   help="masses of the body: N != 2 builds worm_dynamics_nN.fmu (an N-mass body, N-1 "
                        "actuators; docs/nseg.md) instead of the paper's two-mass worm_dynamics.fmu (default: 2)")
    b.add_argument("fmu", nargs="*", help="only these (worm_dynamics, pneumatics, controller)")
    b.set_defaults(func=cmd_build)

    sc = sub.add_parser("scenario", help="generate a scenario file (nseg: the N-segment worm, docs/nseg.md)",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="example:\n  worm-cosim build --segments 5 && "
                               "worm-cosim scenario nseg --segments 5 --wave retrograde --lag 0.25 --out build/n5.toml"
                               "\n  worm-cosim run build/n5.toml --out results/n5 --in-process")
    sc.add_argument("kind", choices=("nseg",), help="nseg: N masses, one pneumatics and one controller per module")
    sc.add_argument("--segments", type=_segments, required=True, metavar="N", help="masses of the body (2 .. 16)")
    sc.add_argument("--wave", choices=("retrograde", "direct"), default="retrograde",
                    help="retrograde: the wave starts at the head and runs to the tail; direct: tail to head")
    sc.add_argument("--lag", type=float, default=0.25, help="phase lag per segment, fraction of a stride (0..1)")
    sc.add_argument("--stop-time", type=_positive_float, default=None, help="s (default: the template's)")
    sc.add_argument("--template", default=str(Path(__file__).resolve().parents[1] / "scenarios" / "paper_experiment.toml"),
                    help="two-mass scenario whose controller, pneumatics and body parameters every module gets "
                         "(default: scenarios/paper_experiment.toml)")
    sc.add_argument("--out", required=True, help="the scenario file to write")
    sc.set_defaults(func=cmd_scenario)

    v = sub.add_parser("validate", help="check FMI 2.0 FMUs with fmpy, the project's rules and a load through "
                                        "their binary",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  worm-cosim validate build/fmus/controller.fmu\n"
                              "  worm-cosim validate controller pneumatics --fmu-dir build/fmus\n"
                              "exit status: 0 no problems, 1 problems found, 2 error (an FMU not found, an FMI 3.0 "
                              "FMU: docs/fmi3.md)")
    v.add_argument("fmu", nargs="*", help="FMU files, or names (controller, controller.fmu) looked up in --fmu-dir "
                                          "(default: the three FMUs there)")
    v.add_argument("--fmu-dir", **dict(fmu_dir, help="where FMU names and the default three are looked up, only "
                                                      "there (default: $WORM_FMU_DIR, else build/fmus)"))
    v.set_defaults(func=cmd_validate)

    r = sub.add_parser("run", help="run one scenario", formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="example: worm-cosim run scenarios/fig4a.toml --out results/fig4a "
                              "--set worm_dynamics.friction_model=coulomb\n\n"
                              "The plots are drawn by a forked process that imports matplotlib while the run "
                              "steps (Linux, 2+ CPUs;\nthe same files byte for byte; WORM_PLOT_WORKER=0 draws "
                              "them in this process).")
    r.add_argument("scenario")
    r.add_argument("--out", required=True, help="folder for results.csv, summary.json and plots")
    r.add_argument("--set", action="append", metavar="COMPONENT.NAME=VALUE",
                   help="override a parameter (units allowed: --set controller.p_ref_central_2='2.5 psi'); "
                        "the plots' titles name the changes")
    r.add_argument("--fmu-dir", **fmu_dir)
    r.add_argument("--progress", action="store_true", default=None, help="always show the progress bar")
    r.add_argument("--in-process", action="store_true",
                   help="call pythonfmu FMUs' Python classes directly (bit-identical, faster; other FMUs use their binary)")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("sweep", help="run a scenario's [sweep] grid across worker processes",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  worm-cosim sweep scenarios/fig4b.toml --out results/fig4b --workers 2 --in-process\n"
                              "  worm-cosim sweep scenarios/fig4b.toml --out results/fig4b --scheduler tcp://scheduler-host:8786\n"
                              "  worm-cosim sweep scenarios/fig4c.toml --out results/fig4c --no-batch   # the FMU binaries\n"
                              "the batch engine runs by default where the sweep is eligible (stderr says which engine runs "
                              "and why); rerunning into the same --out computes only the points not yet in sweep.csv\n"
                              "sweep.csv: the swept parameters as the SI numbers the FMUs got, each header with its "
                              "unit (controller.phi [rad])")
    s.add_argument("scenario")
    s.add_argument("--out", required=True,
                   help="folder for sweep.csv, sweep.json, summary.json and the plot; a folder of the same sweep "
                        "is resumed, one of another sweep refused (see --restart)")
    _pool_options(s)
    _model_options(s, fmu_dir, set_help="override a parameter (or simulation.KEY) at every point (units allowed: "
                                        "--set controller.p_ref_rear_2='1.3 psi'); not one the sweep varies; "
                                        "the plot's title names the changes")
    s.add_argument("--progress", action="store_true", default=None,
                   help="always show the progress bar (default: on a terminal, after 2 s)")
    eng = s.add_mutually_exclusive_group()
    eng.add_argument("--batch", action="store_true",
                     help="require the batch engine (all points stepped together in numpy arrays and C forms of "
                          "the models' functions, bit-identical to "
                          "the FMUs; Section III with paper friction, and the pid_gait closed loop): an error "
                          "if the sweep is not eligible.  Default: the batch engine when eligible, else the FMUs")
    eng.add_argument("--no-batch", action="store_true",
                     help="run the FMU binaries (or --in-process classes) even where the batch engine applies")
    s.add_argument("--restart", action="store_true",
                   help="discard the points already in --out when they belong to a different sweep")
    s.set_defaults(func=cmd_sweep)

    o = sub.add_parser("optimize", help="optimise a gait: the scenario's [optimize] section by differential evolution",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  worm-cosim optimize scenarios/optimize_gait.toml --out results/optimize_gait --workers 2\n"
                              "  worm-cosim optimize scenarios/optimize_feedforward.toml --out results/optimize_ff --budget 200\n"
                              "every run is appended to history.csv at once; rerunning into the same --out reuses them "
                              "(a larger --budget continues the search, a smaller one reports the best of the runs within it "
                              "and says the history holds more); optimum.json, convergence.png; docs/optimize.md")
    o.add_argument("scenario", help="a scenario with an [optimize] section")
    o.add_argument("--out", required=True, help="folder for history.csv, optimum.json and convergence.png")
    _pool_options(o)
    o.add_argument("--budget", type=_positive_int, default=None, help="most runs (default: [optimize] budget); below what history.csv "
                   "holds, the optimum is the best of the runs within the budget, with a note")
    _model_options(o, fmu_dir, set_help="override a parameter in every run (units allowed, as for run: "
                                         "--set controller.p_ref_central_2='2.5 psi'; repeatable)")
    o.add_argument("--progress", action="store_true", default=None,
                   help="always show the progress bar (default: only on a terminal)")
    o.add_argument("--no-batch", action="store_true",
                   help="run the FMUs even where the batch engine applies (it is used by default when it does)")
    o.add_argument("--restart", action="store_true",
                   help="discard the runs already in --out when they belong to a different problem")
    o.set_defaults(func=cmd_optimize)

    ft = sub.add_parser("fit", help="identify parameters from recorded data (least squares, 95 %% intervals)",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="examples:\n  worm-cosim fit scenarios/hil_gait.toml results/hil_valves/results.csv --out results/fit "
                               "--param pneumatics.valve_C_supply=0.5e-9:2e-9 --param pneumatics.valve_C_exhaust=0.5e-9:2e-9 "
                               "--column pneumatics.p_rear_meas   # a log of worm-cosim hil (README)\n"
                               "  worm-cosim fit scenarios/paper_experiment.toml data.csv --out results/fit --param worm_dynamics.c=1:10 "
                               "--column worm_dynamics.x_cm --set pneumatics.sensor_noise=0\n"
                               "DATA.csv: a time column and component.variable columns, as results.csv; the columns in "
                               "both are fitted on the data's times; exit 2 when they do not overlap, 1 when least squares ran out of "
                               "--max-runs before converging; docs/optimize.md")
    ft.add_argument("scenario")
    ft.add_argument("data", help="CSV with 'time' and 'component.variable' columns (results.csv, a HIL log)")
    ft.add_argument("--out", required=True, help="folder for fit.json and the residual plots")
    ft.add_argument("--param", action="append", metavar="COMPONENT.NAME=LO:HI",
                    help="a parameter to fit and its bounds (repeatable; default: the scenario's [fit] section)")
    ft.add_argument("--column", action="append", metavar="COMPONENT.VARIABLE",
                    help="fit only these columns (repeatable; default: every column in both, for a HIL log "
                         "fitted with its HIL scenario the sensors' columns)")
    ft.add_argument("--max-runs", type=_positive_int, default=None, help="most model runs (default 200)")
    _model_options(ft, fmu_dir, set_help="override a parameter in every model run (units allowed, as for run; "
                                          "repeatable)")
    ft.set_defaults(func=cmd_fit)

    a = sub.add_parser("analyze", help="analyses of the model (controllability, Section III-A)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  worm-cosim analyze controllability --m1 0.1 --m2 0.2\n"
                              "  worm-cosim analyze controllability --segments 8   # N = 2 .. 8 masses of m1 each")
    a.add_argument("what", choices=("controllability",))
    a.add_argument("--segments", type=_segments, default=None, metavar="N",
                   help="the N-mass body: a table for 2 .. N masses, every mass --m1, every link --k, --c")
    a.add_argument("--m1", type=_positive_float, default=0.2, help="kg (default 0.2)")
    a.add_argument("--m2", type=_positive_float, default=0.2, help="kg (default 0.2)")
    a.add_argument("--k", type=_positive_float, default=200.0, help="N/m (default 200)")
    a.add_argument("--c", type=float, default=0.0, help="N.s/m (default 0)")
    a.set_defaults(func=cmd_analyze)

    an = sub.add_parser("animate", help="draw the crawl of a run (results.csv) as a GIF or MP4",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="examples:\n  worm-cosim animate results/paper/experiment                  # -> results/paper/experiment/crawl.gif\n"
                               "  worm-cosim animate results/fig4a --out fig4a.gif --start 0 --stop 5 --fps 25\n"
                               "  worm-cosim animate results/paper/experiment --out crawl.mp4 --speed 4   # needs ffmpeg\n"
                               "casings at x_i (colour: stuck_i, else mu_i), actuators with their length and inflation "
                               "(chamber pressure, else f_a), a clock and the distance; one frame every SPEED/FPS "
                               "simulated seconds; N masses from the body's x1..xN columns")
    an.add_argument("results", metavar="RESULTS_DIR", help="a run's --out folder (results.csv, summary.json)")
    an.add_argument("--out", default=None, metavar="FILE", help="FILE.gif or FILE.mp4 (default: RESULTS_DIR/crawl.gif)")
    an.add_argument("--fps", type=_positive_float, default=20.0, help="frames per second of the clip (default 20)")
    an.add_argument("--speed", type=_positive_float, default=1.0,
                    help="simulated seconds per second of the clip (default 1: real time)")
    an.add_argument("--start", type=float, default=None, metavar="SECONDS", help="first simulated time (default: the first row)")
    an.add_argument("--stop", type=float, default=None, metavar="SECONDS", help="last simulated time (default: the last row)")
    an.set_defaults(func=cmd_animate)

    e = sub.add_parser("export-ssp", help="write a scenario as an SSP 1.0 archive (for libcosim, ecos, ...)",
                       epilog="example: worm-cosim export-ssp scenarios/smoke.toml build/smoke.ssp")
    e.add_argument("scenario")
    e.add_argument("output")
    e.add_argument("--fmu-dir", **fmu_dir)
    e.set_defaults(func=cmd_export_ssp)

    x = sub.add_parser("export-fmu", help="write a scenario's connected system as one FMI 2.0 co-simulation FMU",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="example: worm-cosim export-fmu scenarios/smoke.toml build/smoke_robot.fmu "
                              "--set controller.kp_rear=2e-5\n"
                              "parameters are exposed as COMPONENT.NAME (SI), the [record] signals as outputs; "
                              "needs pip install 'worm-cosim[fmu]'; details: docs/export.md")
    x.add_argument("scenario")
    x.add_argument("output", help="the .fmu to write")
    x.add_argument("--set", action="append", metavar="COMPONENT.NAME=VALUE",
                   help="change a parameter's start value in the FMU (units allowed, as for run)")
    x.add_argument("--fmu-dir", **fmu_dir)
    x.set_defaults(func=cmd_export_fmu)

    d = sub.add_parser("docs", help="regenerate the variable tables in the FMU READMEs and README's paper table "
                                    "(from results/paper/report.md or $WORM_PAPER_REPORT, of a full `worm-cosim paper`)",
                       description="Regenerate the variable tables in fmus/*/README.md from the code, and README.md's "
                                   "paper table from the report.md of a full `worm-cosim paper` run "
                                   "($WORM_PAPER_REPORT, else results/paper/report.md if present; a --quick "
                                   "report is refused).",
                       epilog="example: worm-cosim docs --check")
    d.add_argument("--check", action="store_true", help="only report, exit 1 if out of date")
    d.set_defaults(func=cmd_docs)

    pp = sub.add_parser("paper", help="the paper end to end: build, validate, every scenario, report",
                        epilog="example: worm-cosim paper --out results/paper --quick")
    pp.add_argument("--out", default="results/paper",
                    help="folder for report.md and every scenario's results (default: results/paper)")
    pp.add_argument("--fmu-dir", **dict(fmu_dir, help="an existing folder the three FMUs are built into and run "
                                                       "from (default: $WORM_FMU_DIR, else build/fmus)"))
    pp.add_argument("--quick", action="store_true", help="sweep runs of 20 s instead of 60 s (labelled in report.md)")
    pp.add_argument("--workers", type=_positive_int, default=None,
                    help="worker processes of the sweeps (default: all cores)")
    pp.set_defaults(func=cmd_paper)

    hl = sub.add_parser("hil", help="hardware in the loop: the controller FMU at the scenario's rate against a DAQ",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="example: worm-cosim hil scenarios/hil_gait.toml --daq emulated --duration 5 "
                               "--out results/hil --set hil.timing.clock=lockstep\n"
                               "         worm-cosim hil scenarios/hil_gait.toml --daq nidaqmx --grpc 127.0.0.1:31763 "
                               "--duration 5 --out results/hil_grpc\n"
                               "exit status: 0 completed, 3 safe state (trip, Ctrl-C, SIGTERM), 2 error; "
                               "wiring and safety: docs/hil.md")
    hl.add_argument("scenario", help="a scenario with a [hil] section (e.g. scenarios/hil_gait.toml)")
    hl.add_argument("--daq", choices=("emulated", "nidaqmx"), default="emulated",
                    help="emulated: the plant FMU in real time in another process; nidaqmx: NI-DAQmx (local "
                         "driver, or an NI gRPC Device Server with --grpc)")
    hl.add_argument("--duration", type=_positive_float, default=None, help="seconds (default: the scenario's stop time)")
    hl.add_argument("--out", required=True, help="folder for results.csv, summary.json and hil_timing.png")
    hl.add_argument("--grpc", default=None, metavar="HOST:PORT", help="NI gRPC Device Server (nidaqmx only)")
    hl.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a parameter or a [hil] key: --set hil.safety.max_gap='50 ms'")
    hl.add_argument("--fmu-dir", **fmu_dir)
    hl.add_argument("--faults", default=None, metavar="JSON",
                    help='fault injection (testing), e.g. \'[{"kind": "stale", "sensor": "rear", "at": 1.0}]\'; '
                         'kinds: see run_hil in orchestrator/hil/__init__.py (an unknown kind is an error)')
    hl.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO and mlockall")
    hl.add_argument("--reset-latch", action="store_true", help="clear an over-pressure latch left by an earlier run")
    hl.set_defaults(func=cmd_hil)
    return p


def _os_error_text(exc: OSError) -> str:
    """An OSError as a person needs it: what, which file, and what to do."""
    what = exc.strerror or str(exc)
    where = f": {exc.filename}" if exc.filename else ""
    hint = {errno.ENOSPC: "; free some space or choose another --out (the rows written so far are kept)",
            errno.EROFS: "; the file system is read-only: choose another --out",
            errno.EACCES: "; choose a folder you can write to",
            errno.EDQUOT: "; over the disk quota: free some space or choose another --out"}.get(exc.errno, "")
    return f"{what}{where}{hint}"


def main(argv=None) -> int:
    """Every user mistake ends as one line on stderr and exit status 2; --debug shows the traceback."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or bool(os.environ.get("WORM_DEBUG"))  # anywhere on the line
    args = make_parser().parse_args([a for a in argv if a != "--debug"])
    try:
        return args.func(args)
    except BrokenPipeError:  # `worm-cosim ... | head`: the reader left; the results are written
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 141
    except KeyboardInterrupt:
        print(f"worm-cosim {args.command}: interrupted", file=sys.stderr)
        return 130
    except CosimError as exc:
        if debug:
            raise
        print(f"worm-cosim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        if debug:
            raise
        print(f"worm-cosim {args.command}: error: {_os_error_text(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug: one line, and how to see more
        if debug:
            raise
        text = str(exc).splitlines()[0] if str(exc) else ""
        print(f"worm-cosim {args.command}: internal error: {type(exc).__name__}: {text} (this is a bug; rerun with "
              f"--debug for the traceback and report it)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
