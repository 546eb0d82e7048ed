"""Cost of one pure-Python step of the two-mass body (paper loop and coulomb), us per step.

Run it in this checkout and in a checkout of commit 6d0e348 (the unrolled two-mass code, before the
body became N-mass) to compare: ``cd OLD && PYTHONPATH=OLD python bench/bench_body_step.py``
(docs/nseg.md quotes one such pair, measured on the shared machine).  Not a test: timing only.
"""
import argparse
import time

from fmus.worm_dynamics.model import COULOMB, PAPER, WormDynamics


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000, help="steps per friction model (default 20000)")
    n = ap.parse_args().steps
    for name, fm in (("paper", PAPER), ("coulomb", COULOMB)):
        w = WormDynamics()
        w.friction_model = fm
        w.initialize(0)
        t = time.perf_counter()
        for i in range(n):
            w.f_a = 19 * (1 + (i % 1000) / 1000)
            w.mu1 = 1.0 if (i // 500) % 2 else 0.1
            w.mu2 = 0.1 if (i // 500) % 2 else 1.0
            w.step(i * 1e-3, 1e-3)
        print(f"{name}: {(time.perf_counter() - t) / n * 1e6:.1f} us/step")


if __name__ == "__main__":
    main()
