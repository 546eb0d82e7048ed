"""Cost of one coulomb-friction step of worm_dynamics' model against the step size (Fig. 4a's gait).

    .venv/bin/python bench/bench_coulomb_steps.py

Prints milliseconds per step for 1 ms, 10 ms and 120 ms steps (one run, this machine's load).
"""
import argparse
import math
import time

from fmus.worm_dynamics.model import COULOMB, WormDynamics


def run(h, T=6.0):
    m = WormDynamics()
    m.friction_model = COULOMB
    m.initialize(0.0)
    n = int(round(T / h)); t0 = time.process_time()
    for i in range(n):
        t = i * h
        m.f_a = 19.0 * (1 + math.sin(2 * math.pi * t))
        hi = (t % 1.0) < 0.5
        m.mu1, m.mu2 = (1.0, 0.1) if hi else (0.1, 1.0)
        m.step(t, h)
    return (time.process_time() - t0) / n * 1e3, m.x1, m.events


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stop-time", type=float, default=6.0, help="simulated seconds per step size (default 6)")
    T = ap.parse_args().stop_time
    for h in (1e-3, 1e-2, 0.12):
        ms, x1, events = run(h, T)
        print(f"step {h * 1e3:g} ms: {ms:.3f} ms per step (CPU), x1 = {x1:.6f} m, {events} events")


if __name__ == "__main__":
    main()
