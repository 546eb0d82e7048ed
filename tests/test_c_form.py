"""``fmus/common/c_form.py``: the C form of a dual function, bit for bit its float form element by element.

The pneumatics model's dual functions and synthetic ones (tuple returns, int loops with break,
``:=``, chained comparisons, and/or) are evaluated over random inputs that reach each of their
branches (the lines the float form runs are recorded and checked), and compared with the float
form's bits on every element where the float form gives a number.  The kernels are compiled into
the session's ``$WORM_COSIM_CACHE`` (tests/conftest.py) or a ``tmp_path``.
"""
import ast
import inspect
import math
import sys
import textwrap

import numpy as np
import pytest

from fmus.common import c_form, native, vector_libm
from fmus.common import elementwise as ew
from fmus.common.elementwise import (all_, any_, array_only, cos, dual, errors_ignored, is_scalar, log,
                                     logical_and, power, round9, select, sin, sqrt)
from fmus.pneumatics import model as M

pytestmark = pytest.mark.skipif(native.find_compiler() is None, reason="no C compiler")

K = 4000


def _kernel(fn, ints=()):
    k = c_form.compile(fn, ints=ints)
    assert k is not None, c_form.reason()
    return k


def _lines(fn, rows):
    """(the float form's results on ``rows``, or None where it raises; the lines of ``fn``'s source
    that it ran)."""
    code = fn.float_form.__code__
    hit = set()

    def local(frame, event, arg):
        if event == "line":
            hit.add(frame.f_lineno)
        return local

    def tracer(frame, event, arg):
        if frame.f_code is code:
            return local
        return None

    out, old = [], sys.gettrace()
    sys.settrace(tracer)
    try:
        for r in rows:
            try:
                out.append(fn.float_form(*r))
            except (ArithmeticError, ValueError):
                out.append(None)
    finally:
        sys.settrace(old)
    return out, hit


def _lines_of(fn, kinds, skip=()):
    """The lines of ``fn``'s source holding a statement of these kinds (less those holding ``skip``)."""
    plain = fn.elementwise
    src, first = inspect.getsourcelines(plain)
    tree = ast.parse(textwrap.dedent("".join(src)))
    return {first + n.lineno - 1 for n in ast.walk(tree) if isinstance(n, kinds)
            and not any(s in src[n.lineno - 1] for s in skip)}


def _same(fn, kernel, args, ints=(), branches=None):
    """The kernel's results equal the float form's bits wherever the float form gives a number; each
    statement line of ``branches`` (a set) was run by some element.  Returns how many elements were
    compared."""
    n = max(a.size for a in args if isinstance(a, np.ndarray))
    cols = [a.tolist() if isinstance(a, np.ndarray) else [a] * n for a in args]
    cols = [[int(v) for v in c] if name in ints else c
            for c, name in zip(cols, inspect.signature(fn.elementwise).parameters)]
    rows = list(zip(*cols))
    want, hit = _lines(fn, rows)
    got = kernel(*args)
    got = got if isinstance(got, tuple) else (got,)
    assert all(g.dtype == np.float64 and g.shape == (n,) for g in got)
    compared = 0
    for i, w in enumerate(want):
        if w is None:
            continue
        w = w if isinstance(w, tuple) else (w,)
        assert len(w) == len(got)
        for wj, gj in zip(w, got):
            wf, gf = float(wj), float(gj[i])
            assert wf.hex() == gf.hex() or (wf != wf and gf != gf), (fn.__name__, rows[i], wf, gf)
        compared += 1
    if branches is not None:
        assert branches <= hit, f"{fn.__name__}: lines {sorted(branches - hit)} not reached"
    return compared


def test_flow_function_bits():
    rng = np.random.default_rng(1)
    b = rng.uniform(0.05, 0.6, K)
    r = np.concatenate([rng.uniform(-0.05, 1.05, K - 20), [0.0, 1.0, math.nan, 0.5] * 5])
    r_lam = rng.choice([0.999, 0.995, 0.9], K)
    a, c = rng.uniform(0, 300, K), rng.uniform(-50, 50, K)
    assert ((r <= b).any() and ((r > b) & (r <= r_lam)).any() and (r > r_lam).any())  # the three branches
    assert _same(M.flow_function, _kernel(M.flow_function), [r, b, r_lam, a, c]) == K
    # scalars broadcast
    assert _same(M.flow_function, _kernel(M.flow_function), [r, 0.3, 0.999, 120.0, 0.0]) == K


def test_valve_flow_2_bits():
    rng = np.random.default_rng(2)
    p1 = np.concatenate([rng.uniform(-1e4, 7e5, K - 8), [0.0, -1.0, 2e5, 2e5, math.nan, 1e5, 0.0, 3e5]])
    p2 = np.concatenate([rng.uniform(-1e4, 7e5, K - 8), [0.0, 0.0, 2e5, 1e5, 1e5, math.nan, 1e5, -2.0]])
    k1, k2 = rng.uniform(1e-9, 1e-8, K), rng.uniform(1e-9, 1e-8, K)
    b, r_lam = rng.uniform(0.1, 0.5, K), rng.choice([0.999, 0.99], K)
    fn = M.valve_flow_2
    returns = _lines_of(fn, ast.Return, skip=("select(fwd, q, -q)",))  # the array split: never for floats
    n = _same(fn, _kernel(fn), [p1, p2, k1, k2, b, r_lam, 250.0, 0.0], branches=returns)
    assert n >= K - 8  # p1 = p2 = 0: 0/0 raises in the float form


def _pom_inputs(rng, k):
    rho, pa = 1.185, 1.0e5
    vb = rng.uniform(5e-6, 2e-5, k)
    m_a = rho * vb
    m = m_a * np.concatenate([rng.uniform(-0.2, 3.0, k - 40), rng.uniform(0.97, 1.03, 20),
                              [0.0, -1.0, math.nan, 1.0, 1e-9] * 4])
    c = rng.choice([0.0, -1e-12, 1e-11, 4e-11], k)
    n = rng.choice([1.0, 1.4, 1.2], k)
    guess = rng.choice([0.0, 1.0e5, 1.5e5, 3e5, 7e4, 9e4, 2e4], k) * rng.uniform(0.9, 1.1, k)
    phi = rng.choice([1.0, 0.2, 0.5, 1.2], k)
    pc = rng.choice([0.0, -1.0, 3e4, 8e4, 1.2e5], k)
    return [m, vb, c, pa, rho, n, 1.0 / n, guess, phi, pc]


def test_pressure_of_mass_bits_on_every_branch():
    fn = M._pressure_of_mass
    branches = _lines_of(fn, (ast.Return, ast.Break), skip=("_pressure_of_mass_split(",))
    args = _pom_inputs(np.random.default_rng(3), K)
    assert _same(fn, _kernel(fn), args, branches=branches) == K
    # the defaults (phi = 1, pc = 0: rigid below atmosphere)
    assert _same(fn, _kernel(fn), args[:8]) == K


def test_pressure_of_mass_on_arrays_is_the_elementwise_form():
    """What the batch engine computes with numpy (the split of mixed branches included), the kernel
    computes in one call."""
    fn = M._pressure_of_mass
    m, vb, c, pa, rho, _, _, guess, _, _ = _pom_inputs(np.random.default_rng(4), 500)
    kernel = _kernel(fn)
    for n, phi, pc in ((1.4, 0.3, 5e4), (1.0, 0.5, 1.2e5), (1.2, 1.0, 0.0)):  # floats in the batch engine
        args = [m, vb, c, pa, rho, n, 1.0 / n, guess, phi, pc]
        with ew.quiet_numpy():
            want = fn.elementwise(*args)
        assert np.array_equal(want.view(np.int64), kernel(*args).view(np.int64))


def test_worm_dynamics_slide_bits():
    """sign, abs and a tuple holding a bool (1.0 / 0.0 in the kernel)."""
    from fmus.worm_dynamics import model as W

    rng = np.random.default_rng(8)
    v, applied = rng.choice([0.0, -0.0, 1e-3, -2.0, math.nan], K), rng.choice([0.0, 1.0, -3.0, 0.5, math.nan], K)
    limit, release = rng.choice([-1.0, 0.0, 1.0, 2.0], K), rng.choice([0.0, 1.0, -1.0], K)
    assert _same(W._slide, _kernel(W._slide), [v, applied, limit, release]) == K


# ------------------------------------------------------------------ synthetic functions
@dual
def _pair(x, y):
    """A tuple, returned from inside an if."""
    if x > y:
        return y, x
    return x, y


@dual
def _loop(x, n, start):
    s = 0.0
    j = 0
    for i in range(n):
        s += x * i  # long * double
        if s > 10.0:
            break
        j = j + 1
    for _ in range(start, n):
        j += 2
        if j > 12:
            return s, j / 3  # true division of ints
    return s - j / 4 + _THIRD, j + 0.5 * n  # a module constant that takes 17 digits


_THIRD = 1.0 / 3.0


@dual
def _mixed(x, y, z):
    lo, hi = _pair(x, y)
    a, b = hi - lo, lo * 2.0
    a, b = b, a  # the values first, then the names
    if 0.0 < (w := x * y) <= z and not (x < y or z < y):
        a += w
    elif x == y != z:
        a -= 1
    elif y < x < z < 2 * hi + 1:
        return -1.0
    with errors_ignored():
        q = select(lo < z < hi, a, b) + x + (x := z / 2.0) * x  # the old x, then the new one
        r1, r2 = _pair(x, (x := y - 1.0))  # arguments left to right
        q += power(abs(x) + 2.0, (x := r1 + 0.5)) - r2 * x
    return q + select(logical_and(any_(a > b), all_(x >= 0.0)), sqrt(abs(x)), -x)


def _grid(rng, k):
    """Floats that are often equal (chained comparisons), with signs and nan."""
    return rng.choice([-2.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 7.5, math.nan], k)


def test_tuple_returns_and_walrus_and_chained_comparisons():
    rng = np.random.default_rng(5)
    x, y, z = _grid(rng, K), _grid(rng, K), _grid(rng, K)
    assert _same(_pair, _kernel(_pair), [x, y]) == K
    branches = _lines_of(_mixed, (ast.Return, ast.AugAssign))
    assert _same(_mixed, _kernel(_mixed), [x, y, z], branches=branches) > K // 2


@dual
def _box_muller(u1, u2):
    x2pi = u1 * 6.283185307179586
    g2rad = sqrt(-2.0 * log(1.0 - u2))
    return cos(x2pi) * g2rad, sin(x2pi) * g2rad


def test_libm_calls_cos_sin_log():
    rng = np.random.default_rng(8)
    u1, u2 = rng.uniform(0.0, 1.0, K), rng.uniform(0.0, 1.0, K)
    assert _same(_box_muller, _kernel(_box_muller), [u1, u2]) == K


def test_int_loops_with_break():
    rng = np.random.default_rng(6)
    x = rng.uniform(-1.0, 3.0, K)
    n = rng.integers(0, 12, K).astype(float)
    start = rng.integers(-2, 6, K).astype(float)
    branches = _lines_of(_loop, (ast.Return, ast.Break))
    kernel = _kernel(_loop, ints=("n", "start"))
    assert _same(_loop, kernel, [x, n, start], ints=("n", "start"), branches=branches) == K
    assert _same(_loop, kernel, [x, 7, 2], ints=("n", "start")) == K  # Python ints, broadcast


@dual
def _affine(x, k=2.0, off=0.5):
    return k * x + off


@dual
def _uses_defaults(x, y=3.0):
    if not is_scalar(x):
        return 0.0  # never for floats
    return _affine(x, y) + _affine(y)


def test_defaults_and_is_scalar():
    x = np.random.default_rng(7).uniform(-5.0, 5.0, 100)
    assert _same(_affine, _kernel(_affine), [x, 4.0]) == 100  # off from its default
    assert _same(_uses_defaults, _kernel(_uses_defaults), [x]) == 100
    assert _kernel(_uses_defaults)(x).tolist() == [3.0 * v + 0.5 + 6.5 for v in x.tolist()]


def test_kernel_shapes_and_errors():
    kernel = _kernel(_pair)
    lo, hi = kernel(np.array([2.0, 1.0]), 1.5)
    assert lo.tolist() == [1.5, 1.0] and hi.tolist() == [2.0, 1.5]
    assert [v.tolist() for v in kernel(3.0, 1.0)] == [[1.0], [3.0]]  # scalars only: one point
    assert [v.size for v in kernel(np.empty(0), 1.0)] == [0, 0]
    with pytest.raises(ValueError):
        kernel(np.zeros(3), np.zeros(4))
    with pytest.raises(TypeError):
        kernel(1.0)


# ------------------------------------------------------------------ outside the subset
def _helper(x):
    return x


def _with_list(x):
    y = [x, x]  # marker: List
    return y


def _with_while(x):
    while x > 1.0:  # marker: While
        x = x / 2.0
    return x


def _with_attribute(x):
    return math.pi * x  # marker: Attribute


def _with_unknown_call(x):
    return 2.0 * _helper(x)  # marker: _helper


def _with_and_of_floats(x, y):
    return x + (x and y)  # marker: and


def _calls_bad(x):
    return _dual_with_while(x)


_dual_with_while = dual(_with_while)


@pytest.mark.parametrize("fn", [_with_list, _with_while, _with_attribute, _with_unknown_call, _with_and_of_floats,
                                _calls_bad])
def test_an_unsupported_construct_names_function_file_and_line(fn):
    target = _with_while if fn is _calls_bad else fn
    src, first = inspect.getsourcelines(target)
    (line, what), = [(first + i, ln.split("# marker: ")[1].strip()) for i, ln in enumerate(src) if "# marker:" in ln]
    with pytest.raises(c_form.TranslationError) as err:
        c_form.compile(fn)
    msg = str(err.value)
    assert f"{__file__}:{line}" in msg and target.__qualname__ in msg and what in msg, msg


def test_ints_must_name_arguments():
    with pytest.raises(c_form.TranslationError, match="no argument k"):
        c_form.compile(_pair, ints=("k",))


# ------------------------------------------------------------------ compiler, cache, probe
def test_without_a_compiler_compile_gives_none_and_says_why(monkeypatch, tmp_path):
    monkeypatch.setenv("WORM_COSIM_CACHE", str(tmp_path / "c"))
    monkeypatch.setattr(native, "find_compiler", lambda cc=None: None)
    assert c_form.compile(_pair) is None
    assert c_form.reason().startswith("no C compiler found"), c_form.reason()


def test_a_failing_compile_gives_none_and_says_why(monkeypatch, tmp_path):
    monkeypatch.setenv("WORM_COSIM_CACHE", str(tmp_path / "c"))
    monkeypatch.setenv("CC", "/bin/false")
    assert c_form.compile(_pair) is None
    assert c_form.reason().startswith("compiling c_form.c with /bin/false failed"), c_form.reason()
    assert not (tmp_path / "c").exists() or list((tmp_path / "c").iterdir()) == []  # nothing half-written


def test_a_kernel_that_differs_from_the_float_form_is_refused():
    wrong = dual(_pair.elementwise)
    wrong.float_form = lambda x, y: (x, y)  # the probe compares against this
    assert c_form.compile(wrong) is None
    assert "gives" in c_form.reason() and "the float form" in c_form.reason(), c_form.reason()
    assert c_form.compile(_pair) is not None and c_form.reason() == ""


def test_given_probe_rows_replace_the_generic_probe_points():
    @dual
    def plus_one(x):
        return x + 1.0

    plus_one.float_form = lambda x: 0.0 if x == 7.25 else x + 1.0  # wrong at 7.25 only
    assert c_form.compile(plus_one) is not None  # the generic points miss 7.25
    assert c_form.compile(plus_one, probes=[(1.0,), (7.25,)]) is None
    assert "7.25" in c_form.reason(), c_form.reason()
    assert c_form.compile(plus_one, probes=[(1.0,), (2.5,)]) is not None and c_form.reason() == ""


def test_the_cache_is_reused_and_keyed_by_the_generated_source(monkeypatch, tmp_path):
    monkeypatch.setenv("WORM_COSIM_CACHE", str(tmp_path / "c"))
    runs = []
    real = vector_libm.subprocess.run
    monkeypatch.setattr(vector_libm.subprocess, "run", lambda *a, **k: runs.append(a) or real(*a, **k))
    _kernel(_pair)
    assert len(runs) == 1
    source = c_form.translate(_pair)[0]
    path = vector_libm.library_path(native.find_compiler(), "c_form", source.encode())
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [path.name]
    monkeypatch.setattr(c_form, "_loaded", {})
    kernel = _kernel(_pair)  # a new process would load the cached file: no compile
    assert len(runs) == 1 and kernel(1.0, 2.0)[1].tolist() == [2.0]
    # another function: another file; a module constant the function reads is in the source, so in the key
    _kernel(_reads_a_constant)
    assert len(runs) == 2
    monkeypatch.setattr(sys.modules[__name__], "_GAIN", 3.0)
    assert (3.0).hex() in c_form.translate(_reads_a_constant)[0]
    assert _kernel(_reads_a_constant)(2.0).tolist() == [6.0]
    assert len(runs) == 3 and len(list((tmp_path / "c").iterdir())) == 3


_GAIN = 0.1


@dual
def _reads_a_constant(x):
    return _GAIN * x


@array_only
def _only_arrays(x):
    raise AssertionError("never for floats")


@dual
def _with_array_only(x):
    if is_array := x != x:  # nan here stands for "an array"
        return _only_arrays(x)
    return x + is_array


def test_an_array_only_call_is_nan_in_c():
    source = c_form.translate(_with_array_only)[0]
    assert "array only" in source
    kernel = _kernel(_with_array_only)
    assert np.isnan(kernel(np.array([1.0, math.nan]))).tolist() == [False, True]


@dual
def _round9(x):
    return round9(x)


def _round9_inputs():
    """Exact ties of x 1e9 (the odd multiples of 2**-10: x 1e9 = j 976562.5) and their neighbours,
    the neighbours of the decimal half points (k + 1/2) 1e-9 at every magnitude, random bit patterns,
    times of a 1 ms grid over a stride, the edges (2**22, 2**23, subnormals, inf, nan, -0.0)."""
    rng = np.random.default_rng(9)
    ties = np.arange(1, 60001, 2) * 2.0 ** -10
    halves = (np.round(10.0 ** rng.uniform(-9, 6.9, 60000) * 1e9) + 0.5) / 1e9
    near = np.concatenate([ties, halves])
    near = np.concatenate([near, np.nextafter(near, 0.0), np.nextafter(near, np.inf),
                           np.nextafter(np.nextafter(near, np.inf), np.inf)])
    bits = rng.integers(0, 2 ** 63, 60000, dtype=np.int64).view(np.float64)
    grid = rng.integers(0, 10 ** 7, 60000) * 1e-3 / rng.choice([0.7345, 4.0, 3.1, 1.66, 4.0 / 3.0], 60000)
    edges = [0.0, 2.0 ** 22, 2.0 ** 23, math.nextafter(2.0 ** 23, 0.0), math.nextafter(2.0 ** 22, 0.0), 5e-324,
             2.2250738585072014e-308, 1.7976931348623157e308, math.inf, math.nan, 0.5e-9, 1.5e-9, 2.5e-9, 1e-10]
    x = np.concatenate([near, bits, grid, rng.uniform(-10.0, 10.0, 60000), np.array(edges)])
    return np.concatenate([x, -x])


def test_round9_is_pythons_round_to_9_decimals_bit_for_bit():
    x = _round9_inputs()
    got = _kernel(_round9)(x)
    want = np.array([round(v, 9) for v in x.tolist()])
    same = (got.view(np.int64) == want.view(np.int64)) | (np.isnan(got) & np.isnan(want))
    assert same.all(), [(v, g, w) for v, g, w in zip(x[~same][:5], got[~same][:5], want[~same][:5])]
    # the ties are there and go to the even neighbour (half up would differ), and they are the cases
    # numpy's rint(x 1e9) / 1e9 cannot be trusted with (elementwise.round9 redoes them in Python)
    ties = np.arange(1, 60001, 2) * 2.0 ** -10
    assert (_kernel(_round9)(ties) != np.floor(ties * 1e9 + 0.5) / 1e9).sum() > 10000
    assert np.signbit(_kernel(_round9)(np.array([-1e-12, -0.0]))).all()  # -0.0, as round gives


def _pid_gait_inputs(rng, k):
    """Every branch of the controller's step: all four phases (also exactly on a phase's end or a
    stride's start), both saturations and the linear part, ki = 0, a change of kp."""
    from fmus.controller.model import Controller

    period, e1, e2, e3 = (np.empty(k) for _ in range(4))
    for j in range(k):
        c = Controller()
        c.protrusion_time, c.stance_time = rng.uniform(0.2, 2.0), rng.uniform(0.3, 3.0)
        c.phase3_fraction, c.phase4_fraction = rng.choice([0.0, 0.2, 1.0 / 3.0]), rng.choice([0.0, 0.25, 1.0 / 3.0])
        period[j], (e1[j], e2[j], e3[j]) = c.gait_schedule()
    n = rng.integers(0, 40, k)
    ends = np.choose(rng.integers(0, 4, k), [np.zeros(k), e1, e2, e3])
    elapsed = np.where(rng.random(k) < 0.3, n * period + ends, rng.integers(0, 30000, k) * 1e-3)
    refs = [rng.choice([0.0, 8000.0, 20684.0, -15000.0], k) for _ in range(12)]
    pid = []
    for _ in range(3):
        y = rng.uniform(-20000.0, 30000.0, k)
        kp = rng.choice([4e-4, 6e-4, 5e-5], k)
        pid += [y, rng.uniform(-0.5, 1.5, k), rng.uniform(-0.1, 0.1, k), y + rng.normal(0.0, 300.0, k),
                np.where(rng.random(k) < 0.1, kp * 1.5, kp), kp, rng.choice([0.0, 8e-3, 2e-2], k),
                rng.choice([0.0, 1e-6, 3e-6], k), rng.choice([-math.expm1(-1e-3 / 0.05), 0.3], k)]
    ys, states = [pid[9 * j] for j in range(3)], [v for j in range(3) for v in pid[9 * j + 1: 9 * j + 9]]
    return [elapsed, period, e1, e2, e3, *refs, *ys, *states, 0.01, 0.0, 1.0, 1e-3]


def test_controller_pid_gait_bits_on_every_branch():
    from fmus.controller import model as C

    args = _pid_gait_inputs(np.random.default_rng(5), K)
    fn = C._pid_gait
    assert _same(fn, _kernel(fn), args) == K
    out = _kernel(fn)(*args)
    phase, u = out[0], np.concatenate([out[9], out[13], out[17]])
    assert set(phase.tolist()) == {1.0, 2.0, 3.0, 4.0}
    assert (u == 0.0).sum() > K // 10 and (u == 1.0).sum() > K // 10 and ((u > 0.0) & (u < 1.0)).sum() > K // 10
    # and what numpy computes (the batch engine without a compiler), in one call
    numpy_out = fn.elementwise(*args)
    assert all(np.array_equal(a, b) for a, b in zip(out, numpy_out))
