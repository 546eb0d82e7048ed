"""``fmus/common/vector_libm.py``: the C library's sin/cos/exp/log/expm1/pow looped over numpy arrays.

The loops must give ``math``'s bits (the FMUs' float path) on every element where ``math`` gives a
number; ``elementwise`` must use them for arrays when numpy's own kernels are not exact (forced here,
so that the dispatch is checked on any machine), and fall back to mapping ``math`` when they cannot
be compiled.  The compiled library goes to the session's ``$WORM_COSIM_CACHE`` (tests/conftest.py)
or to a ``tmp_path``.
"""
import ctypes
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fmus.common import elementwise as ew
from fmus.common import vector_libm
from fmus.common.native import find_compiler

ROOT = Path(__file__).resolve().parents[1]

EDGES = [0.0, -0.0, 5e-324, -5e-324, 1e-310, -1e-310, 2.2250738585072014e-308, 1e-300, 1e-20, 1e-8, 0.5,
         1.0, -1.0, 2.0, math.pi, -math.pi, math.pi / 2, 1e5, 1e15, 1e22, -1e22, 1e300, 1.7976931348623157e308,
         -1.7976931348623157e308, 709.782712893384, 709.79, -745.1332191019412, -745.2, -708.4, 36.7, -36.7,
         math.inf, -math.inf, math.nan, -3.0, -0.5]


def _values(seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([
        rng.standard_normal(20000) * 10,
        rng.uniform(-750, 750, 5000),
        np.exp(rng.uniform(-745, 709, 5000)) * rng.choice([-1.0, 1.0], 5000),  # every binade
        rng.integers(-2**62, 2**62, 2000).view(np.float64),  # random bit patterns: subnormals, nan, huge
        EDGES,
    ])


def _math(fn, *cols):
    """``fn`` over the elements, None where ``math`` raises (outside the domain)."""
    out = []
    for args in zip(*cols):
        try:
            out.append(fn(*args))
        except (ValueError, OverflowError):
            out.append(None)
    return out


def _assert_bits(got, want, args, name):
    """``got`` equals ``want`` bit for bit where ``want`` is a number (nan: any nan); where ``math``
    raised, the C library's own answer is nan or +-inf."""
    bad = []
    for k, (g, w) in enumerate(zip(got, want)):
        if w is None:
            if not (math.isnan(g) or math.isinf(g)) and not (name == "log" and g == -math.inf):
                bad.append((k, g, "outside math's domain but finite"))
        elif not (g.hex() == w.hex() or (math.isnan(g) and math.isnan(w))):
            bad.append((k, g, w))
    assert not bad, f"{name}: {len(bad)} elements differ, e.g. {[(tuple(a[k] for a in args), *r[1:]) for r in bad[:3] for k in [r[0]]]}"


@pytest.fixture(scope="module")
def raw():
    """The loops straight from the compiled library (not through ``load()``'s own probe check)."""
    assert find_compiler() is not None, "no C compiler: the batch engine would map math (slow)"
    return vector_libm._functions(ctypes.CDLL(str(vector_libm.build())))


@pytest.mark.parametrize("fn", [math.sin, math.cos, math.exp, math.log, math.expm1], ids=lambda f: f.__name__)
def test_unary_loops_equal_math_bit_for_bit(raw, fn):
    x = _values()
    got = raw[fn](x)
    assert got.shape == x.shape and got.dtype == np.float64
    _assert_bits(got.tolist(), _math(fn, x.tolist()), [x.tolist()], fn.__name__)
    # 2-D, non-contiguous, integer input, a 0-d array and an empty one
    m = x[:1200].reshape(40, 30)[:, ::2]
    _assert_bits(raw[fn](m).ravel().tolist(), _math(fn, m.ravel().tolist()), [m.ravel().tolist()], fn.__name__)
    assert raw[fn](np.arange(1, 40)).tolist() == [fn(float(v)) for v in range(1, 40)]
    assert raw[fn](np.array(0.75)).shape == () and float(raw[fn](np.array(0.75))) == fn(0.75)
    assert raw[fn](np.empty(0)).shape == (0,)


def test_pow_loops_equal_math_bit_for_bit(raw):
    power = raw[math.pow]
    rng = np.random.default_rng(1)
    x = _values(2)
    n = x.size
    ys = [rng.uniform(-5, 5, n), rng.integers(-40, 40, n).astype(float), _values(3)[:n],
          np.full(n, 0.5), rng.uniform(-400, 400, n)]
    # signalling NaNs (random bit patterns) quietened: math.pow(sNaN, 0) is 1 by Python's own rule,
    # glibc's pow(sNaN, 0) a NaN; no arithmetic makes a signalling NaN, so a model never meets one
    for v in [x] + ys:
        v[np.isnan(v)] = math.nan
    for xx in (np.abs(x), x):  # a negative x: nan unless y is an integer (as math)
        for y in ys:
            _assert_bits(power(xx, y).tolist(), _math(math.pow, xx.tolist(), y.tolist()),
                         [xx.tolist(), y.tolist()], "pow")
        for y in (1.4, 2.0, -0.5, 0.0, 3, math.inf, math.nan):  # a scalar exponent
            _assert_bits(power(xx, y).tolist(), _math(math.pow, xx.tolist(), [y] * n),
                         [xx.tolist(), [y] * n], "pow")
    for base in (2.5, 0.0, 1.0, -2.0, 1e-310):  # a scalar base
        y = ys[0]
        _assert_bits(power(base, y).tolist(), _math(math.pow, [base] * n, y.tolist()), [[base] * n, y.tolist()], "pow")
    # broadcasting (2-D against 1-D, 0-d arrays): math's value for each pair
    a, b = np.abs(x[:30]).reshape(30, 1), ys[0][:20]
    got = power(a, b)
    assert got.shape == (30, 20)
    want = [[math.pow(float(p), float(q)) for q in b] for p in a.ravel()]
    assert [[v.hex() for v in row] for row in got.tolist()] == [[v.hex() for v in row] for row in want]
    assert float(power(np.array(2.0), np.array(0.5))) == math.pow(2.0, 0.5)


def test_gauss_pairs_equal_python_gauss_arithmetic_bit_for_bit(raw):
    """``vl_gauss_pairs``: CPython's ``random.gauss`` arithmetic from the two draws, operation for
    operation (the draws: every double ``random()`` can give is a multiple of 2**-53 in [0, 1))."""
    rng = np.random.default_rng(7)
    ulp = 2.0 ** -53
    u1 = np.concatenate([rng.integers(0, 2 ** 53, 20000) * ulp, [0.0, ulp, 0.25, 0.5, 0.75, 1.0 - ulp]])
    u2 = np.concatenate([rng.integers(0, 2 ** 53, 20000) * ulp, [1.0 - ulp, 0.0, ulp, 0.5, 0.999, 1e-300]])
    twopi = 2.0 * math.pi
    z, nxt = raw["gauss_pairs"](u1, u2, twopi)
    want_z, want_next = [], []
    for a, b in zip(u1.tolist(), u2.tolist()):
        x2pi = a * twopi
        g2rad = math.sqrt(-2.0 * math.log(1.0 - b))
        want_z.append(math.cos(x2pi) * g2rad)
        want_next.append(math.sin(x2pi) * g2rad)
    _assert_bits(z.tolist(), want_z, [u1.tolist(), u2.tolist()], "gauss_pairs z")
    _assert_bits(nxt.tolist(), want_next, [u1.tolist(), u2.tolist()], "gauss_pairs gauss_next")
    assert [v.size for v in raw["gauss_pairs"](np.empty(0), np.empty(0), twopi)] == [0, 0]


def test_the_loops_call_the_c_library_not_a_vector_variant():
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm")
    out = subprocess.run([nm, "-D", "--undefined-only", str(vector_libm.build())], capture_output=True,
                         text=True, check=True).stdout
    called = {line.split()[-1].split("@")[0] for line in out.splitlines() if line.strip()}
    assert {"sin", "cos", "exp", "log", "expm1", "pow", "sqrt"} <= called, out
    assert not any(s.startswith("_ZGV") or s.endswith("f") and s[:-1] in ("sin", "cos", "exp", "log", "expm1", "pow")
                   for s in called), out  # libmvec's _ZGV* variants, or float versions


def test_elementwise_uses_the_c_loops_for_arrays(monkeypatch):
    """Fails if the batch engine would silently map ``math`` though a compiler is there."""
    assert vector_libm.load() is not None, f"the C loops are not used: {vector_libm.reason()}"
    monkeypatch.setattr(ew, "_exact_libm", False)  # as on an AVX-512 machine
    assert ew.transcendental_path() == "C loops"
    calls = []
    real = ew._mapped
    monkeypatch.setattr(ew, "_mapped", lambda fn, *a: calls.append(fn) or real(fn, *a))
    x = np.linspace(0.1, 20.0, 500)
    y = np.linspace(-2.0, 2.0, 500)
    results = {"sin": ew.sin(x), "cos": ew.cos(x), "exp": ew.exp(x), "log": ew.log(x), "expm1": ew.expm1(x),
               "pow": ew.power(x, 1.3), "pow2": ew.power(x, y), "pow3": ew.power(1.7, y)}
    assert calls == []
    want = {"sin": [math.sin(v) for v in x.tolist()], "cos": [math.cos(v) for v in x.tolist()], "exp": [math.exp(v) for v in x.tolist()],
            "log": [math.log(v) for v in x.tolist()], "expm1": [math.expm1(v) for v in x.tolist()],
            "pow": [v ** 1.3 for v in x.tolist()], "pow2": [p ** q for p, q in zip(x.tolist(), y.tolist())],
            "pow3": [1.7 ** q for q in y.tolist()]}
    for k, v in results.items():
        assert [f.hex() for f in v.tolist()] == [f.hex() for f in want[k]], k
    # a short array goes to _mapped (a ctypes call costs more there); the same bits
    assert ew.sin(x[:ew._C_MIN - 1]).tolist() == [math.sin(v) for v in x[:ew._C_MIN - 1].tolist()]
    assert calls == [math.sin]


_FALLBACK = textwrap.dedent("""
    import math, numpy as np
    from fmus.common import elementwise as ew, vector_libm
    ew._exact_libm = False  # as on an AVX-512 machine
    x = np.linspace(-30.0, 30.0, 400)
    assert ew.sin(x).tolist() == [math.sin(v) for v in x.tolist()]
    assert ew.power(np.abs(x), 1.3).tolist() == [abs(v) ** 1.3 for v in x.tolist()]
    with ew.quiet_numpy():
        assert np.isnan(ew.log(x)[:200]).all()  # math's domain errors become nan lanes
    print(ew.transcendental_path())
""")


def test_without_a_working_compiler_the_arrays_map_math(tmp_path):
    env = dict(os.environ, CC="/bin/false", WORM_COSIM_CACHE=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", _FALLBACK], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    path = proc.stdout.strip()
    assert path.startswith("math mapped: compiling") and "failed" in path, path
    assert list((tmp_path / "cache").iterdir()) == []  # no half-written file left
    # no compiler at all
    env.update(CC="/nonexistent/cc", PATH=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", _FALLBACK], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().startswith("math mapped: no C compiler found"), proc.stdout


def test_the_fmus_do_not_ship_the_loader_or_c_form_and_elementwise_works_without_them(tmp_path):
    from fmus.build import RUNTIME_COMMON, sources

    for fmu in ("pneumatics", "worm_dynamics", "controller"):  # nor the C form's translator (c_form.py)
        shipped = sources(fmu)
        assert not any("vector_libm" in name or "c_form" in name for name in shipped), sorted(shipped)
        assert not any("c_form" in text or "vector_libm" in text
                       for name, text in shipped.items() if name != "common/elementwise.py"), fmu
    assert "elementwise.py" in RUNTIME_COMMON
    # elementwise alone in a package (as in an FMU): arrays fall back to mapping math
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    shutil.copy(ROOT / "fmus" / "common" / "elementwise.py", pkg / "elementwise.py")
    code = ("import math, numpy as np; from pkg import elementwise as ew; ew._exact_libm = False; "
            "x = np.linspace(0, 9, 100); assert ew.sin(x).tolist() == [math.sin(v) for v in x.tolist()]; "
            "assert ew._vector is False; print('ok')")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_cache_is_keyed_and_written_atomically_by_concurrent_builders(tmp_path):
    env = dict(os.environ, WORM_COSIM_CACHE=str(tmp_path / "c"), PYTHONPATH=str(ROOT))
    code = "from fmus.common import vector_libm; print(vector_libm.build())"
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(3)]
    outs = [p.communicate() for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    paths = {o[0].strip() for o in outs}
    assert len(paths) == 1
    (path,) = paths
    assert Path(path).parent == tmp_path / "c" and Path(path).name.startswith("vector_libm-")
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [Path(path).name]  # no .tmp left
    lib = ctypes.CDLL(path)
    assert lib.vl_version() == vector_libm._VERSION


def test_build_says_whether_it_compiled_or_reused_the_cached_library(tmp_path, monkeypatch, capsys):
    """`worm-cosim build` prints "built" for the C library loops only when it compiled them."""
    import fmus.build
    from orchestrator.cli import main

    monkeypatch.setenv(vector_libm.CACHE_ENV, str(tmp_path / "c"))
    path, compiled = vector_libm.build_status()
    assert compiled and path.is_file()
    assert vector_libm.build_status() == (path, False)
    assert vector_libm.build() == path
    monkeypatch.setattr(fmus.build, "build", lambda *a, **k: {})  # the FMUs are not this test's
    assert main(["build", "--out", str(tmp_path / "fmus")]) == 0
    out = capsys.readouterr().out
    assert f"cached (reused) {path}" in out and "built" not in out
    path.unlink()
    assert main(["build", "--out", str(tmp_path / "fmus")]) == 0
    assert f"built {path}" in capsys.readouterr().out
