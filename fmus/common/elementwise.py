"""Elementwise primitives that take a float or a numpy array, and the float form of a function.

The models' equations are written once (they ship inside the FMUs, where there may be no numpy).
The few operations that a branch would otherwise hide (sign, select, sin, floor, rounding, a branch
taken by some elements only) go through these functions, so that the same model code also steps a
whole batch of sweep points held in numpy arrays (``orchestrator/batch.py``).  For floats the result
is exactly what the plain expression gives; numpy is imported only when an array comes in.

``float_form(fn)`` is the FMU's fast path of such a function: the same source, compiled with the
masks read as Python's own lazy branches (``select(c, a, b)`` as ``a if c else b``,
``logical_and(a, b)`` as ``a and b``, ``any_(c)`` as ``c``, ``with errors_ignored():`` as its body),
``power(x, y)`` as ``x ** y``, ``sqrt``/``exp``/``log``/... as the ``math`` functions, a call of a
``dual`` function as a call of its float form), so one point pays no function call per branch and
evaluates only the branch it takes.  There is no
second copy of the equations to keep in step: the float form is made from the elementwise source
when the module is imported, and a traceback in it points at that source's own lines.

Bit-identity for arrays: +, -, *, /, sqrt, floor and comparisons are IEEE operations, the same in
numpy and in Python.  Transcendental functions are not: numpy's own SIMD code (AVX512F/AVX512_SKX)
may differ from the C library's in the last bit.  ``sin``, ``cos``, ``exp``, ``log``, ``expm1``,
``power`` therefore use numpy only where numpy calls the C library too (no AVX512 on the machine),
and otherwise the C library's own functions in a loop over the array (``fmus/common/vector_libm.py``,
compiled on first use; not shipped in the FMUs), or, without a C compiler, Python's ``math`` mapped
over the elements (exact, slower).  ``round9`` checks the rare case where numpy's
``rint(x * 1e9) / 1e9`` can differ from Python's correctly rounded ``round(x, 9)`` and falls back.
"""
from __future__ import annotations

import ast
import inspect
import math
import textwrap
from itertools import repeat

_float = float
_SCALAR = (float, int, bool)
_exact_libm = None  # numpy's exp/log/pow are the C library's (decided on the first array)
_numpy = None
_ndarray = None  # numpy.ndarray, once numpy is imported
_vector = None  # the C library's loops over arrays (vector_libm), False: not available; see _loops
_C_MIN = 16  # below this many elements _mapped is faster than a call of the C loop
_quiet = False  # numpy's floating-point warnings already off (set by the batch engine for its run)


def _np():
    global _numpy, _ndarray
    if _numpy is None:
        import numpy

        _numpy, _ndarray = numpy, numpy.ndarray
    return _numpy


def is_scalar(x) -> bool:
    return type(x) in _SCALAR


def _libm_ok() -> bool:
    global _exact_libm
    if _exact_libm is None:
        try:
            from numpy._core._multiarray_umath import __cpu_features__ as feats
        except ImportError:  # numpy < 2
            from numpy.core._multiarray_umath import __cpu_features__ as feats
        _exact_libm = not any(feats.get(k) for k in ("AVX512F", "AVX512_SKX", "AVX512_SPR"))
    return _exact_libm


def _loops():
    """The C library's loops over arrays (``vector_libm.load()``), or False (no compiler; inside an
    FMU, which does not ship them and steps floats only)."""
    global _vector
    if _vector is None:
        try:
            from . import vector_libm
        except ImportError:
            _vector = False
        else:
            _vector = vector_libm.load() or False
    return _vector


def _exact(fn, *args):
    """``fn`` (a ``math`` function) over the elements, the C library's bits: its loop over the array
    (from ``vector_libm``), or for a short array or without the loops ``_mapped``."""
    loops = _vector if _vector is not None else _loops()
    if loops:
        a = args[0]
        n = a.size if type(a) is _ndarray else (_numpy or _np()).size(a)
        if len(args) > 1 and type(args[1]) is _ndarray:
            n = max(n, args[1].size)
        if n >= _C_MIN:
            return loops[fn](*args)
    return _mapped(fn, *args)


def transcendental_path() -> str:
    """How ``sin``, ``cos``, ``exp``, ``log``, ``expm1`` and ``power`` compute arrays here: ``numpy``
    (its kernels are the C library's), ``C loops`` (``vector_libm``) or ``math mapped: <why>``."""
    if _libm_ok():
        return "numpy"
    if _loops():
        return "C loops"
    from . import vector_libm

    return f"math mapped: {vector_libm.reason() or 'the C loops are not available'}"


def _mapped(fn, *args):
    """``fn`` (a ``math`` function) over the elements: the C library's result, bit for bit.  An
    element outside its domain (a masked-out lane of a select: ``log(0)``, ``exp(1000)``) gets nan
    (a domain error) or inf (an overflow) instead of the exception."""
    np = _numpy or _np()
    a = np.asarray(args[0], dtype=float)
    if all(type(v) in _SCALAR for v in args[1:]):
        cols = [a.ravel().tolist()] + [repeat(v) for v in args[1:]]
    else:  # e.g. power(x, y) with y an array too
        arrays = np.broadcast_arrays(a, *(np.asarray(v, dtype=float) for v in args[1:]))
        a, cols = arrays[0], [v.ravel().tolist() for v in arrays]
    try:
        out = np.fromiter(map(fn, *cols), float, a.size)
    except (ValueError, OverflowError):  # some lane outside the domain: that lane's nan or inf
        out = np.array([_or_nan(fn, *v) for v in zip(*cols)], dtype=float)
    return out.reshape(a.shape)


def _or_nan(fn, *args):
    try:
        return fn(*args)
    except ValueError:
        return math.nan
    except OverflowError:
        return math.inf


def sign(x):
    """sign(x), with sign(0) = 0."""
    if type(x) is _float or type(x) is int:
        return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
    return _np().sign(x)


def select(cond, a, b):
    """``a if cond else b``, elementwise."""
    if type(cond) is bool:
        return a if cond else b
    return (_numpy or _np()).where(cond, a, b)


def choose(index, options):
    """``options[index]``, elementwise (index an int or an integer-valued array)."""
    if is_scalar(index):
        return options[int(index)]
    np = _np()
    return np.choose(np.asarray(index, dtype=np.intp), [np.asarray(o, dtype=float) for o in options])


def logical_and(a, b):
    if type(a) is bool and type(b) is bool:
        return a and b
    return (_numpy or _np()).logical_and(a, b)


def logical_or(a, b):
    if type(a) is bool and type(b) is bool:
        return a or b
    return (_numpy or _np()).logical_or(a, b)


def logical_not(a):
    if type(a) is bool:
        return not a
    return (_numpy or _np()).logical_not(a)


def as_int(cond):
    """int(cond), elementwise."""
    if type(cond) is bool:
        return int(cond)
    return _np().asarray(cond).astype(int)


def take(index, rows):
    """``rows[index]`` (a tuple of floats) for an int index; for an array of indices, the columns of
    the chosen rows: a list whose entry j holds ``rows[index[k]][j]`` over k."""
    if is_scalar(index):
        return rows[int(index)]
    np = _np()
    return list(np.asarray(rows)[np.asarray(index, dtype=np.intp)].T)


def any_(cond) -> bool:
    """True if cond holds (for an array: for any element)."""
    if type(cond) is bool:
        return cond
    return bool(cond.any())


def all_(cond) -> bool:
    if type(cond) is bool:
        return cond
    return bool(cond.all())


def key_of(x):
    """A hashable key for a float or an array parameter (caches keyed on parameter values)."""
    return x if is_scalar(x) else x.tobytes()


def sin(x):
    if type(x) is _float or type(x) is int:
        return math.sin(x)
    return _np().sin(x) if _libm_ok() else _exact(math.sin, x)


def cos(x):
    if type(x) is _float or type(x) is int:
        return math.cos(x)
    return _np().cos(x) if _libm_ok() else _exact(math.cos, x)


def floor(x):
    return math.floor(x) if type(x) is _float or type(x) is int else _np().floor(x)


def exp(x):
    if is_scalar(x):
        return math.exp(x)
    return _np().exp(x) if _libm_ok() else _exact(math.exp, x)


def log(x):
    if is_scalar(x):
        return math.log(x)
    return _np().log(x) if _libm_ok() else _exact(math.log, x)


def expm1(x):
    if is_scalar(x):
        return math.expm1(x)
    return _np().expm1(x) if _libm_ok() else _exact(math.expm1, x)


def power(x, y):
    """``x ** y`` (x > 0 where it matters)."""
    if type(x) in _SCALAR and type(y) in _SCALAR:
        return x ** y
    np = _numpy or _np()
    if _exact_libm or (_exact_libm is None and _libm_ok()):
        return np.power(x, y)
    return _exact(math.pow, x, y)  # math.pow and ** both call the C library's pow for floats


def round9(x):
    """Round to 9 decimals: Python's correctly rounded ``round`` for floats; for arrays numpy's
    ``rint(x 1e9) / 1e9``, which is the same number unless ``x 1e9`` lies within rounding error of a
    half (then those elements are rounded by Python)."""
    if type(x) is _float or type(x) is int:
        return round(x, 9)
    np = _np()
    y = np.asarray(x) * 1e9
    out = np.round(x, 9)
    near = np.abs(y - np.floor(y) - 0.5) < 1e-6 + 1e-15 * np.abs(y)  # x 1e9 rounds off by <= 1 ulp
    if near.any():
        out = np.array(out, dtype=float)
        for i in np.flatnonzero(near.ravel()):
            out.flat[i] = round(float(np.asarray(x).flat[i]), 9)
    return out


def sqrt(x):
    return math.sqrt(x) if type(x) is _float or type(x) is int else (_numpy or _np()).sqrt(x)


class _Quiet:
    """numpy's floating-point warnings off (masked-out lanes of a select may divide by zero)."""

    def __enter__(self):
        self._old = _np().seterr(all="ignore")

    def __exit__(self, *exc):
        _np().seterr(**self._old)
        return False


class _Nothing:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


_NOTHING = _Nothing()


def errors_ignored():
    return _NOTHING if _quiet else _Quiet()


class quiet_numpy:
    """For a whole batch run: numpy's floating-point warnings off once, instead of around every
    masked expression."""

    def __enter__(self):
        global _quiet
        self._old, self._was = _np().seterr(all="ignore"), _quiet
        _quiet = True

    def __exit__(self, *exc):
        global _quiet
        _np().seterr(**self._old)
        _quiet = self._was
        return False


# ---------------------------------------------------------------- the float form of a function
_LAZY_CALLS = ("select", "logical_and", "logical_or", "logical_not", "any_", "all_")
# primitives whose float path is a ``math`` function: the float form calls that function directly
_MATH_CALLS = {"sqrt": math.sqrt, "exp": math.exp, "log": math.log, "expm1": math.expm1, "sin": math.sin,
               "cos": math.cos, "floor": math.floor}


class _Lazy(ast.NodeTransformer):
    """Rewrites the calls of the mask primitives (the names bound to them in the function's module)
    as Python's lazy branches, drops ``with errors_ignored():`` (floats raise no numpy warnings),
    calls ``math`` for ``sqrt``, ``exp``, ... and ``x ** y`` for ``power(x, y)``, and calls the float
    form of a ``dual`` function directly (``bound``: the names the float form gets these from)."""

    def __init__(self, names, duals):
        self.names = names  # local name -> primitive name
        self.duals = duals  # local name -> dual function
        self.bound = {}     # name in the float form -> the object it is bound to

    def _primitive(self, node):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords:
            return self.names.get(node.func.id)
        return None

    def _bind(self, name, value, node):
        self.bound[name] = value
        return ast.copy_location(ast.Name(id=name, ctx=ast.Load()), node)

    def visit_Call(self, node):
        self.generic_visit(node)
        kind = self._primitive(node)
        args = node.args
        if kind == "select" and len(args) == 3:
            new = ast.IfExp(test=args[0], body=args[1], orelse=args[2])
        elif kind in ("logical_and", "logical_or") and len(args) == 2:
            new = ast.BoolOp(op=ast.And() if kind == "logical_and" else ast.Or(), values=list(args))
        elif kind == "logical_not" and len(args) == 1:
            new = ast.UnaryOp(op=ast.Not(), operand=args[0])
        elif kind in ("any_", "all_") and len(args) == 1:
            new = args[0]
        elif kind == "power" and len(args) == 2:
            new = ast.BinOp(left=args[0], op=ast.Pow(), right=args[1])
        elif kind in _MATH_CALLS and len(args) == 1:
            node.func = self._bind(f"_ff_math_{kind}", _MATH_CALLS[kind], node.func)
            return node
        elif isinstance(node.func, ast.Name) and node.func.id in self.duals and not node.keywords:
            dual_fn = self.duals[node.func.id]
            node.func = self._bind(f"_ff_dual_{node.func.id}", dual_fn.float_form, node.func)
            return node
        else:
            return node
        return ast.copy_location(new, node)

    def visit_With(self, node):
        self.generic_visit(node)
        if len(node.items) == 1 and self._primitive(node.items[0].context_expr) == "errors_ignored" \
                and node.items[0].optional_vars is None:
            return node.body
        return node


def float_form(fn):
    """``fn`` (a function or method written with this module's primitives) compiled for floats: the
    same source with the mask primitives read as lazy branches (see the module's docstring), the
    ``math`` functions called directly for ``sqrt``, ``exp``, ``log``, ``expm1``, ``sin``, ``cos``,
    ``floor``, ``x ** y`` for ``power(x, y)``, and for a call of a ``dual`` function (by its global name) that
    function's float form.

    For float arguments it returns what ``fn`` returns, bit for bit (the same operations on the
    branch each value takes; ``tests/test_elementwise.py``); arrays must go to ``fn`` itself.  ``fn``
    may define nested functions but may not close over variables of an enclosing function, and may
    not use ``super()`` without arguments."""
    code = fn.__code__
    if code.co_freevars:
        raise TypeError(f"float_form: {fn.__qualname__} closes over {', '.join(code.co_freevars)}; "
                        f"pass them as arguments")
    globs = fn.__globals__
    rewritten = {id(globals()[p]): p for p in _LAZY_CALLS + ("errors_ignored", "power") + tuple(_MATH_CALLS)}
    names = {name: rewritten[id(value)] for name, value in globs.items() if id(value) in rewritten}
    duals = {name: value for name, value in globs.items() if isinstance(value, _Dual)}
    try:
        source = inspect.getsource(fn)
    except (OSError, TypeError) as exc:  # e.g. a module shipped as .pyc only
        raise OSError(f"float_form: no source for {fn.__qualname__} in {code.co_filename} ({exc})") from exc
    tree = ast.parse(textwrap.dedent(source))
    func = tree.body[0]
    if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
        raise TypeError(f"float_form: {fn.__qualname__} is not a def")
    func.decorator_list = []
    lazy = _Lazy(names, duals)
    func = lazy.visit(func)
    # the names bound by the rewrite reach the function as closure cells of a factory around it
    bound = sorted(lazy.bound)
    factory = ast.FunctionDef(
        name="_float_form_factory",
        args=ast.arguments(posonlyargs=[], args=[ast.arg(arg=n) for n in bound], vararg=None, kwonlyargs=[],
                           kw_defaults=[], kwarg=None, defaults=[]),
        body=[func, ast.Return(value=ast.Name(id=func.name, ctx=ast.Load()))], decorator_list=[], returns=None)
    if "type_params" in ast.FunctionDef._fields:  # Python >= 3.12
        factory.type_params = []
    ast.copy_location(factory, func)
    tree = ast.Module(body=[factory], type_ignores=[])
    tree = ast.fix_missing_locations(tree)
    ast.increment_lineno(tree, code.co_firstlineno - 1)
    namespace = {}
    exec(compile(tree, code.co_filename, "exec"), globs, namespace)
    out = namespace["_float_form_factory"](*(lazy.bound[n] for n in bound))
    out.__defaults__, out.__kwdefaults__ = fn.__defaults__, fn.__kwdefaults__
    out.__qualname__ = fn.__qualname__ + ".float_form"
    out.__doc__ = fn.__doc__
    return out


class _Dual:
    """A function written once with the primitives, callable with floats (its float form) or arrays
    (itself); see ``dual``."""

    def __init__(self, fn, arrays=None):
        self.elementwise = fn
        self.arrays = arrays or fn  # what arrays go to: fn itself, or an implementation of the same results
        self.float_form = float_form(fn)
        self.__name__, self.__qualname__, self.__doc__ = fn.__name__, fn.__qualname__, fn.__doc__
        self.__module__, self.__wrapped__ = fn.__module__, fn

    def __call__(self, *args, **kwargs):
        for a in args + tuple(kwargs.values()) if kwargs else args:
            if type(a) not in _SCALAR:
                return self.arrays(*args, **kwargs)
        return self.float_form(*args, **kwargs)


def array_only(fn):
    """Decorator: marks ``fn`` as reached for arrays only (e.g. the split of an array whose elements
    take different branches), never by a float form.  ``fn`` is returned unchanged; the C form of a
    dual function (``fmus/common/c_form.py``) translates a call of it as nan."""
    fn.array_only = True
    return fn


def dual(fn=None, *, arrays=None):
    """Decorator: ``fn`` for arrays, its ``float_form`` when every argument is a float.  The float form
    of another function calls a dual's float form directly (no dispatch on the FMU's float path).
    ``@dual(arrays=impl)``: arrays go to ``impl`` instead, which must give what ``fn`` gives element by
    element (e.g. the same solve on stacked arrays); the float form is still ``fn``'s."""
    if fn is None:
        return lambda f: _Dual(f, arrays)
    return _Dual(fn)
