"""Cost of the batch engine's sensor noise: ``StackedRandom.gauss`` over K generators.

Prints (does not assert), for each K, microseconds per call of ``StackedRandom.gauss(0.0, sigma)``
(one noisy sensor reading of all K points; the pneumatic plant makes three per sample) for the old
form (each generator's own ``random.Random.gauss`` in a Python loop, what ``vectorised = False``
still does, and below ``MIN_K`` generators) and the new one (the Box-Muller arithmetic over the K
points in one C loop, forced here also below ``MIN_K``), interleaved in one run, each figure the
best of ``--repeat`` rounds, and their ratio.  Both forms start from the same seeds and must give the
same bits (checked once per K).

    python bench/bench_stacked_random.py [--k 8 16 32 256] [--calls N] [--repeat R]
"""
from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fmus.common import elementwise as ew  # noqa: E402
from orchestrator.batch_stack import MIN_K, StackedRandom  # noqa: E402


def _stacked(k: int, vectorised: bool) -> StackedRandom:
    s = StackedRandom([random.Random(1000 + j) for j in range(k)])
    if vectorised and s._pairs is None:
        raise SystemExit(f"the vectorised form is not available: {s.reason}")
    s.vectorised = vectorised  # the new form also below MIN_K (where the engine takes the loop)
    return s


def _time(s: StackedRandom, calls: int) -> float:
    gauss = s.gauss
    t0 = time.perf_counter()
    for _ in range(calls):
        gauss(0.0, 35.0)
    return (time.perf_counter() - t0) / calls * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, nargs="+", default=[8, 16, 32, 256])
    ap.add_argument("--calls", type=int, default=2000, help="calls per round (even: both phases)")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    probe = StackedRandom([random.Random(j) for j in range(MIN_K)])
    print(f"transcendental path: {ew.transcendental_path()}; the new form: "
          f"{probe._pairs.__name__ if probe._pairs else probe.reason}; the engine takes it from MIN_K = {MIN_K}")
    print(f"{'K':>5} {'old us/call':>12} {'new us/call':>12} {'old/new':>8} {'new us/point':>13}")
    for k in args.k:
        old, new = _stacked(k, False), _stacked(k, True)
        for _ in range(4):  # the same bits, both phases
            assert old.gauss(0.0, 35.0).tolist() == new.gauss(0.0, 35.0).tolist()
        best_old = best_new = float("inf")
        for _ in range(args.repeat):
            best_old = min(best_old, _time(old, args.calls))
            best_new = min(best_new, _time(new, args.calls))
        print(f"{k:>5} {best_old:>12.2f} {best_new:>12.2f} {best_old / best_new:>8.2f} {best_new / k:>13.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
