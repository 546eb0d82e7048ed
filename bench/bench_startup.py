"""`worm-cosim run` of a 30 s closed-loop scenario against the `ecos` program on its SSP export.

Both whole processes, wall time, interleaved, best of ``--repeat`` (the machine is shared; the
ratio is what to read).  `worm-cosim run` writes what it always writes (``results.csv``,
``summary.json``, the analysis and its plots); ecos's program (ecospy's bundled ``ecos simulate``,
step size and parameter set passed explicitly, as ``orchestrator/engines.py`` runs it) writes its
CSV of every variable.  Also timed: the run with ``--in-process`` (the FMUs' Python classes called
directly, bit-identical) and the import of the CLI alone (``python -c 'import orchestrator.cli'``).
Target: run / ecos at most 0.7.

Breakdown printed below the table: for ``worm-cosim run`` (its best run; and the baseline's) the stepping loop as its
``summary.json`` reports it (``wall_time_s``, per step) and the rest of the process (start-up,
imports, loading the FMUs, the CSV, the analysis and its two figures); for ecos, the same program
run for 10 steps (about its fixed cost: start-up, loading, instantiation) and the rest per step.

    .venv/bin/python bench/bench_startup.py [--scenario scenarios/paper_experiment.toml] [--stop-time 30]
                                            [--baseline /tmp/base]   # before/after in the same run
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def wall(cmd, **kw) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} exited {r.returncode}: {r.stderr[-500:]}")
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_experiment.toml"))
    ap.add_argument("--stop-time", type=float, default=30.0)
    ap.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline", metavar="DIR", help="also time `run` from another checkout of this project "
                    "(e.g. `git worktree add /tmp/base <commit>`), in this venv: before/after in one run")
    args = ap.parse_args()
    from orchestrator import engines
    from orchestrator.scenario import load_scenario
    from orchestrator.ssp import parameter_set_name

    fmu_dir = Path(args.fmu_dir)
    if not (fmu_dir / "worm_dynamics.fmu").exists():
        from fmus.build import build

        build(fmu_dir, log=lambda *a: None)
    worm = str(Path(sys.executable).with_name("worm-cosim"))
    over = ["--set", f"simulation.stop_time={args.stop_time}", "--fmu-dir", str(fmu_dir)]
    sc = load_scenario(args.scenario, {"simulation.stop_time": args.stop_time}, fmu_dir)
    exe = engines.ecos_cli()
    with tempfile.TemporaryDirectory(prefix="bench_startup_") as td:
        td = Path(td)
        ssp = td / f"{sc.name}.ssp"
        # the archive carries the parameters; ecos takes step and stop time on its command line
        subprocess.run([worm, "export-ssp", args.scenario, str(ssp), "--fmu-dir", str(fmu_dir)], check=True,
                       stdout=subprocess.DEVNULL)
        (td / "tmp").mkdir()
        h = sc.step_size
        ecos = [str(exe), "simulate", "--path", str(ssp), "--stepSize", repr(h),
                "--stopTime", repr(sc.stop_time + h), "--parameterSet", parameter_set_name(sc), "--noParallel"]
        env = engines._tbb_env(dict(os.environ, TMPDIR=str(td / "tmp")))
        runs = {
            "worm-cosim run": lambda i: wall([worm, "run", args.scenario, "--out", str(td / f"run{i}")] + over),
            "worm-cosim run --in-process": lambda i: wall([worm, "run", args.scenario, "--out", str(td / f"rip{i}"),
                                                            "--in-process"] + over),
            "ecos simulate (SSP)": lambda i: wall(ecos, cwd=td, env=env),
        }
        if args.baseline:
            base_env = dict(os.environ, PYTHONPATH=str(Path(args.baseline).resolve()))
            base = [sys.executable, "-m", "orchestrator.cli", "run", args.scenario] + over
            runs["baseline: run"] = lambda i: wall(base + ["--out", str(td / f"b{i}")], cwd=args.baseline,
                                                   env=base_env)
            runs["baseline: run --in-process"] = lambda i: wall(base + ["--out", str(td / f"bi{i}"), "--in-process"],
                                                                cwd=args.baseline, env=base_env)
        runs.update({
            "start-up: import orchestrator.cli": lambda i: wall([sys.executable, "-c", "import orchestrator.cli"]),
        })
        runs["ecos simulate, 10 steps"] = lambda i: wall(ecos[:7] + [repr(sc.start_time + 11 * h)] + ecos[8:],
                                                         cwd=td, env=env)
        best = {k: float("inf") for k in runs}
        walls = {k: [] for k in runs}
        for i in range(args.repeat):
            for k, f in runs.items():
                walls[k].append(f(i))
                best[k] = min(best[k], walls[k][-1])
        import json

        i_best = walls["worm-cosim run"].index(best["worm-cosim run"])
        loop = json.loads((td / f"run{i_best}" / "summary.json").read_text())["wall_time_s"]
        if args.baseline:
            b_best = walls["baseline: run"].index(best["baseline: run"])
            b_loop = json.loads((td / f"b{b_best}" / "summary.json").read_text())["wall_time_s"]
    n = sc.n_steps
    print(f"{sc.name}, {args.stop_time:g} s at {1 / sc.step_size:g} Hz ({n} steps), whole processes, "
          f"best of {args.repeat}, interleaved:")
    e = best["ecos simulate (SSP)"]
    for k, v in best.items():
        print(f"  {k:<36} {v:7.2f} s   {v / e:5.2f} x ecos")
    run, e1 = best["worm-cosim run"], best["ecos simulate, 10 steps"]
    print(f"  worm-cosim run: stepping loop {loop:.2f} s ({1e6 * loop / n:.0f} us/step), the rest of the process "
          f"{run - loop:.2f} s")
    print(f"  ecos simulate: 10-step process {e1:.2f} s, the rest {e - e1:.2f} s ({1e6 * (e - e1) / (n - 10):.0f} us/step)")
    if args.baseline:
        b_run = best["baseline: run"]
        print(f"  baseline: run: stepping loop {b_loop:.2f} s ({1e6 * b_loop / n:.0f} us/step), the rest of the process "
              f"{b_run - b_loop:.2f} s")
        print(f"  run, this checkout / baseline: {best['worm-cosim run'] / best['baseline: run']:.2f}; --in-process: "
              f"{best['worm-cosim run --in-process'] / best['baseline: run --in-process']:.2f}")
    print(f"  target: worm-cosim run at most 0.70 x ecos")


if __name__ == "__main__":
    main()
