"""The C form of a dual function (``fmus/common/c_form.py``) against its elementwise numpy form.

Rows:

``overhead``  one call of a 40-argument kernel (``a0 + a39``, nearly no work) on K = 1 and K = 32
              points, all arguments arrays or half of them floats: the per-call cost of the ctypes
              call and its argument handling (and, for scale, the one copy of the arrays it makes)
``speed-up``  ``fmus.pneumatics.model._pressure_of_mass`` and ``valve_flow_2`` at K = 32 and 1024:
              the elementwise form (numpy, ``quiet_numpy`` as in the batch engine) over the kernel,
              on points above atmosphere (the Newton loop), on mixed points (every branch; for
              ``_pressure_of_mass`` the split), and both flow directions for the valve

The results are checked equal bit for bit before timing.  Best of ``--repeat`` runs of ``--number``
calls each; the machine is shared: read the ratios, not the absolute times.

    .venv/bin/python bench/bench_c_form.py [--repeat 7] [--number 200]
"""
from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmus.common import c_form  # noqa: E402
from fmus.common import elementwise as ew  # noqa: E402
from fmus.pneumatics import model as M  # noqa: E402


def _forty(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18, a19, a20, a21,
           a22, a23, a24, a25, a26, a27, a28, a29, a30, a31, a32, a33, a34, a35, a36, a37, a38, a39):
    return a0 + a39


def _best(fn, repeat, number):
    return min(timeit.repeat(fn, repeat=repeat, number=number)) / number


def _pom_points(k, mixed, rng):
    rho, pa = 1.185, 1.0e5
    vb = rng.uniform(5e-6, 2e-5, k)
    lo, hi = (-0.2, 3.0) if mixed else (1.05, 3.0)
    m = rho * vb * rng.uniform(lo, hi, k)
    guess = pa * rng.uniform(1.0, 3.0, k)
    return [m, vb, 2e-11, pa, rho, 1.4, 1.0 / 1.4, guess, 0.3, 5e4]


def _valve_points(k, mixed, rng):
    p1 = rng.uniform(1e5, 6e5, k)
    p2 = rng.uniform(1e5, 6e5, k) if mixed else p1 * rng.uniform(0.1, 0.99, k)
    return [p1, p2, rng.uniform(1e-9, 1e-8, k), rng.uniform(1e-9, 1e-8, k), 0.3, 0.999, 250.0, 0.0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--number", type=int, default=200)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)

    forty = c_form.compile(_forty)
    if forty is None:
        sys.exit(f"no C form: {c_form.reason()}")
    print("overhead: one call of a 40-argument kernel (a0 + a39)")
    for k in (1, 32):
        arrays = [rng.uniform(size=k) for _ in range(40)]
        half = [v if i % 2 else float(v[0]) for i, v in enumerate(arrays)]
        t_all = _best(lambda: forty(*arrays), a.repeat, a.number * 10)
        t_half = _best(lambda: forty(*half), a.repeat, a.number * 10)
        t_copy = _best(lambda: np.array(arrays, dtype=float), a.repeat, a.number * 10)
        print(f"  K={k:5d}  40 arrays: {t_all * 1e6:6.2f} us   20 arrays + 20 floats: {t_half * 1e6:6.2f} us"
              f"   (of which copying the 40 arrays into one, np.array: {t_copy * 1e6:5.2f} us)")

    print("speed-up: the elementwise (numpy) form's time / the kernel's, per call")
    cases = [("_pressure_of_mass", M._pressure_of_mass, _pom_points),
             ("valve_flow_2", M.valve_flow_2, _valve_points)]
    with ew.quiet_numpy():
        for name, fn, points in cases:
            kernel = c_form.compile(fn)
            if kernel is None:
                sys.exit(f"no C form of {name}: {c_form.reason()}")
            for mixed in (False, True):
                for k in (32, 1024):
                    args = points(k, mixed, rng)
                    want, got = fn.elementwise(*args), kernel(*args)
                    assert np.array_equal(want.view(np.int64), got.view(np.int64)), name
                    n = max(1, a.number * 32 // k)
                    t_np = _best(lambda: fn.elementwise(*args), a.repeat, n)
                    t_c = _best(lambda: kernel(*args), a.repeat, n)
                    label = "mixed" if mixed else ("above pa" if fn is M._pressure_of_mass else "one way")
                    print(f"  {name:18s} {label:9s} K={k:5d}  numpy {t_np * 1e6:8.1f} us  C {t_c * 1e6:7.1f} us"
                          f"  x{t_np / t_c:6.1f}")


if __name__ == "__main__":
    main()
