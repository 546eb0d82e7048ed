"""Cost of `worm-cosim animate`: the 75 s experiment at 20 fps (1501 frames) as a GIF.

    .venv/bin/python bench/bench_animate.py [RESULTS_DIR]

Without RESULTS_DIR it first runs scenarios/paper_experiment.toml in-process into a temporary folder
(about 15 s).  Prints wall and CPU seconds, milliseconds per frame, peak memory and the GIF's size
(one run, this machine's load), and the same for the paper job's clip (paper.CRAWL_CLIP).
"""
import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from orchestrator import run_scenario
from orchestrator.animate import animate
from orchestrator.paper import CRAWL_CLIP, SCENARIOS


def measure(results, out, **clip):
    c0, t0 = os.times(), time.perf_counter()
    a = animate(results, out, **clip)
    c1, wall = os.times(), time.perf_counter() - t0
    cpu = c1.user - c0.user + c1.system - c0.system
    print(f"{clip}: {a.frames} frames, wall {wall:.1f} s, CPU {cpu:.1f} s ({1e3 * cpu / a.frames:.1f} ms/frame), "
          f"GIF {out.stat().st_size / 1e6:.1f} MB")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="?", default=None, metavar="RESULTS_DIR",
                    help="a run's --out folder (results.csv, summary.json); default: run "
                         "scenarios/paper_experiment.toml in-process into a temporary folder first")
    args = ap.parse_args()
    if args.results is not None and not (Path(args.results) / "results.csv").is_file():
        ap.error(f"{args.results}: no results.csv there (give a run's --out folder)")
    tmp = Path(tempfile.mkdtemp(prefix="bench_animate_"))
    if args.results is not None:
        results = Path(args.results)
    else:
        results = tmp / "experiment"
        run_scenario(SCENARIOS / "paper_experiment.toml", results, plots=False,
                     overrides={"simulation.execution": "in-process"})
    measure(results, tmp / "full.gif", fps=20.0, speed=1.0)
    measure(results, tmp / "paper.gif", **CRAWL_CLIP)
    print(f"peak memory (this process, including the run): "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
