"""The C form of a dual function: its float form translated to C and compiled, evaluated over arrays
of K points in one call, for the batch engine.

``compile(fn, ints=("n",))`` translates ``fn`` (a ``dual`` of ``fmus/common/elementwise.py``, or a plain
function written with its primitives) and every dual function it calls into C, compiles that with
the machinery of ``fmus/common/vector_libm.py`` (the FMUs' C compiler, ``FLAGS``, the cache keyed by
the generated source, the flags and the compiler; written whole by a rename) and gives a callable
``kernel(*args)``: each argument a float/int or a 1-D float64 array, all arrays of one length K
(scalars broadcast), the result one float64 array of length K, or a tuple of them for a function that
returns a tuple.  ``ints`` names the arguments that are Python ints (loop counts); the others are
doubles.  It gives None when there is no compiler, the compile fails, or the compiled kernel does not
reproduce the float form on a few probe points; ``reason()`` then says why, and the caller keeps the
elementwise (numpy) form.  A construct outside the subset below raises ``TranslationError`` naming the
function, its file and line, and the construct.  Not shipped in the FMUs (which step floats only).

Why bit-identical: the C is the float form (``float_form``: the masks read as lazy branches) operation
for operation, in Python's order.  +, -, *, / and sqrt are IEEE operations, compiled with no fast-math,
no contraction into FMA, no builtin folding and no vectorisation (``vector_libm.FLAGS``); exp, log,
expm1, sin, cos, floor and pow are the C library's own functions, the ones Python's ``math`` and float
``**`` call (``x ** y`` on floats is C ``pow`` for finite operands; Python's special cases agree with
C99's).  Constants and module-level floats the function reads are written as hex floats (exact).
Operands are evaluated left to right as in Python (through temporaries where a ``:=`` could be seen).
An int (an ``ints`` argument, a ``range`` loop variable, an int constant) stays a C ``long`` as long as
Python keeps it an int; mixed with a float it converts to double as Python does; ``/`` is true
division.  Ints are exact below 2**53 (Python's are unbounded).  ``floor`` gives a double (Python's
``math.floor`` an int of the same value).  ``tests/test_c_form.py`` checks the bits against the float
form on the pneumatics model's functions and on synthetic ones.

Where the float form raises (x / 0.0, sqrt(-1), log(0), an overflow) or gives a complex number
(a negative float ** a fraction), C gives inf or nan instead: the batch engine checks its results
for non-finite values.  A function that ends without a return
gives nan (Python: None).

The subset (what the models' dual functions use): ``def`` with positional arguments (constant
defaults allowed), a docstring; assignments to names (also ``a, b = x, y`` and ``a, b = f(...)``
from a dual returning a tuple), augmented assignment, ``:=``; ``return`` of a value or a tuple
anywhere; ``if``/``elif``/``else``; ``for i in range(n)`` / ``range(a, b)`` with ``break`` and
``continue``; ``with errors_ignored():`` (its body); ``pass``; + - * / ** unary - + and ``not``,
comparisons (also chained), ``and``/``or`` (on bools), ``x if c else y``, int/float/bool constants,
names, module-level int/float/bool constants; calls of ``select``, ``logical_and``/``or``/``not``,
``any_``, ``all_`` (identity), ``is_scalar`` (true), ``sqrt``, ``exp``, ``log``, ``expm1``, ``sin``,
``cos``, ``floor``, ``power``, ``sign``, ``abs``, ``round9`` (Python's ``round(x, 9)``, exactly:
``_HELPERS``), of other dual functions (static C functions, one per
argument types; recursion allowed) and of functions marked ``array_only`` (nan: a float form never
reaches them).
"""
from __future__ import annotations

import ast
import builtins
import ctypes
import inspect
import math
import operator
import textwrap
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from . import elementwise as ew

__all__ = ["TranslationError", "compile", "reason", "translate"]

_reason = ""
_loaded: Dict[str, ctypes.CDLL] = {}  # cached library path -> the library, for this process

D, L, B = "d", "l", "b"  # double, long (a Python int), bool (C int)
_CTYPE = {D: "double", L: "long", B: "int"}
_INIT = {D: "NAN", L: "0", B: "0"}
_LIBM = {"sqrt": "sqrt", "exp": "exp", "log": "log", "expm1": "expm1", "sin": "sin", "cos": "cos",
         "floor": "floor"}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}


class TranslationError(Exception):
    """A construct outside the C form's subset (the message names the function, file, line)."""


def reason() -> str:
    """Why the last ``compile`` gave None ('' if it did not)."""
    return _reason


def _join(a: str, b: str) -> str:
    """The type of a value that is an ``a`` or a ``b``: bool < long < double (as Python mixes them)."""
    if a == b:
        return a
    return D if D in (a, b) else L


def _literal(v) -> Tuple[str, str]:
    """A Python constant as an exact C literal and its type."""
    if type(v) is bool:
        return ("1" if v else "0"), B
    if type(v) is int:
        if not -2 ** 63 < v < 2 ** 63:
            raise ValueError(f"the int {v} does not fit a C long")
        return f"{v}L", L
    if type(v) is float:
        if v != v:
            return "NAN", D
        if v in (math.inf, -math.inf):
            return ("INFINITY" if v > 0 else "(-INFINITY)"), D
        h = v.hex()
        return (f"({h})" if h.startswith("-") else h), D
    raise TypeError(type(v).__name__)


def _has_walrus(node) -> bool:
    return any(isinstance(n, ast.NamedExpr) for n in ast.walk(node))


def _source(fn):
    """(the function's ``def`` node, its first line, its file) of a plain function."""
    code = fn.__code__
    try:
        src = inspect.getsource(fn)
    except (OSError, TypeError) as exc:
        raise TranslationError(f"{fn.__qualname__} ({code.co_filename}): no source ({exc})") from exc
    tree = ast.parse(textwrap.dedent(src))
    node = tree.body[0]
    if not isinstance(node, ast.FunctionDef):
        raise TranslationError(f"{fn.__qualname__} ({code.co_filename}:{code.co_firstlineno}): not a def")
    return node, code.co_firstlineno, code.co_filename


def _plain(fn):
    """The elementwise source function of a dual, or ``fn``."""
    return fn.elementwise if isinstance(fn, ew._Dual) else fn


#: C functions a primitive translates to, emitted when called.  ``cf_round9`` is Python's
#: ``round(x, 9)`` (``float.__round__``: the decimal N 1e-9 nearest to x, ties to even N, read back as
#: the double nearest to it): for |x| < 2**23, N from the exact product x 1e9 (the 53-bit mantissa
#: times 10**9 in 128-bit integers, then shifted with the tie to even), and N / 1e9 (N < 2**53 is exact,
#: and IEEE division rounds N / 10**9 correctly, as ``strtod`` does the decimal); the sign of x kept
#: (-0.0 for a negative x that rounds to zero); x itself for |x| >= 2**23, inf and nan (there the
#: doubles are more than 1e-9 apart: x is the double nearest N 1e-9).  ``tests/test_c_form.py``
#: checks it against ``round`` on ties, their neighbours and random bit patterns.
_HELPERS = {"round9": """#include <stdint.h>
#include <string.h>
static double cf_round9(double x) {
    double ax = fabs(x);
    if (!(ax < 8388608.0)) return x;
    uint64_t bits;
    memcpy(&bits, &ax, sizeof bits);
    int be = (int)(bits >> 52);
    uint64_t m = bits & ((1ULL << 52) - 1), n = 0;
    if (be) m |= 1ULL << 52; else be = 1;
    int s = 1075 - be;  /* ax = m 2**-s, s >= 30 */
    if (s < 128) {
        unsigned __int128 big = (unsigned __int128)m * 1000000000u;
        unsigned __int128 q = big >> s, rem = big - (q << s), half = (unsigned __int128)1 << (s - 1);
        n = (uint64_t)q;
        if (rem > half || (rem == half && (n & 1u))) n++;
    }
    return copysign((double)n / 1e9, x);
}
"""}


class _Program:
    """The C functions translated for one kernel: one per (function, argument types)."""

    def __init__(self):
        self.names: Dict[Tuple[int, Tuple[str, ...]], str] = {}
        self.prototypes: List[str] = []
        self.bodies: List[str] = []
        self.todo: List[Tuple[Callable, Tuple[str, ...], str]] = []
        self.arities: Dict[int, Optional[int]] = {}
        self.taken: set = set()
        self.helpers: set = set()  # names of _HELPERS the functions call
        self._sources: Dict[int, tuple] = {}

    def source(self, fn):
        """``_source(fn)``, parsed once."""
        got = self._sources.get(id(fn))
        if got is None:
            got = self._sources[id(fn)] = _source(fn)
        return got

    def function(self, fn, types: Tuple[str, ...]) -> str:
        """The C name of ``fn`` for these argument types (queued for translation the first time)."""
        key = (id(fn), types)
        name = self.names.get(key)
        if name is None:
            base = "cf_" + "".join(ch if ch.isalnum() else "_" for ch in fn.__name__)
            name, i = base, 1
            while name in self.taken:
                name, i = f"{base}_{i}", i + 1
            self.taken.add(name)
            self.names[key] = name
            self.todo.append((fn, types, name))
        return name

    def arity(self, fn) -> int:
        """How many values ``fn`` returns (1, or the length of its returned tuples)."""
        key = id(fn)
        if key in self.arities:
            return self.arities[key] or 1  # None: being worked out (a recursive call): no answer here
        if getattr(fn, "array_only", False):
            self.arities[key] = 1
            return 1
        self.arities[key] = None
        node, first, file = self.source(fn)
        found = set()
        for r in ast.walk(node):
            if not isinstance(r, ast.Return):
                continue
            if r.value is None:
                raise TranslationError(f"{fn.__qualname__} ({file}:{first + r.lineno - 1}): a bare return "
                                       f"is not supported by the C form")
            if isinstance(r.value, ast.Tuple):
                found.add(len(r.value.elts))
            elif isinstance(r.value, ast.Call) and isinstance(r.value.func, ast.Name):
                callee = _resolve(fn, r.value.func.id)
                if isinstance(callee, ew._Dual) and self.arities.get(id(callee.elementwise), 0) is None:
                    continue  # a recursive call: returns what the other returns do
                found.add(self.arity(callee.elementwise) if isinstance(callee, ew._Dual) else 1)
            else:
                found.add(1)
        if len(found) > 1:
            raise TranslationError(f"{fn.__qualname__} ({file}:{first}): returns {sorted(found)} values at "
                                   f"different returns (the C form needs one count)")
        self.arities[key] = found.pop() if found else 1
        return self.arities[key]

    def run(self):
        while self.todo:
            fn, types, name = self.todo.pop(0)
            _Function(self, fn, types, name).emit()


_MISSING = object()


def _resolve(fn, name):
    """What the global ``name`` of ``fn``'s module is bound to (``_MISSING`` if nothing)."""
    g = fn.__globals__
    if name in g:
        return g[name]
    return getattr(builtins, name, _MISSING)


class _Function:
    """The translation of one function for one tuple of argument types."""

    def __init__(self, program: _Program, fn, types: Tuple[str, ...], name: str):
        self.program, self.fn, self.types, self.name = program, fn, types, name
        self.node, self.first, self.file = program.source(fn)
        self.arity = program.arity(fn)
        args = self.node.args
        if args.vararg or args.kwarg or args.kwonlyargs or args.posonlyargs:
            self._fail(self.node, "*args, **kwargs, keyword-only or positional-only arguments")
        self.params = [a.arg for a in args.args]
        if len(types) != len(self.params):
            raise AssertionError("argument types do not match the parameters")
        self.locals = set(self.params)
        for n in ast.walk(self.node):
            if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
                self.locals.add(n.id)
        self.vartypes: Dict[str, str] = dict(zip(self.params, types))
        self.temps: List[Tuple[str, str]] = []

    # ------------------------------------------------------------------ helpers
    def _where(self, node) -> str:
        line = self.first + getattr(node, "lineno", 1) - 1
        return f"{self.fn.__qualname__} ({self.file}:{line})"

    def _fail(self, node, what: str):
        raise TranslationError(f"{self._where(node)}: {what} is not supported by the C form")

    def _temp(self, t: str) -> str:
        name = f"t{len(self.temps)}"
        self.temps.append((name, t))
        return name

    def _assign_type(self, name: str, t: str):
        old = self.vartypes.get(name)
        self.vartypes[name] = t if old is None else _join(old, t)

    # ------------------------------------------------------------------ the function
    def emit(self):
        # the types of the locals: a fixed point (a variable read before the line that assigns it,
        # e.g. in a loop, takes the type of its assignments)
        for _ in range(6):
            before = dict(self.vartypes)
            self.temps = []
            body = self._block(self._body(self.node.body), 1)
            if self.vartypes == before:
                break
        else:
            self._fail(self.node, "a variable whose type does not settle")
        params = [f"{_CTYPE[t]} a_{p}" for p, t in zip(self.params, self.types)]
        if self.arity > 1:
            params += [f"double *o{i}" for i in range(self.arity)]
        ret = "double" if self.arity == 1 else "void"
        proto = f"static {ret} {self.name}({', '.join(params) or 'void'})"
        decls = []
        for v in sorted(self.vartypes):
            if v in self.params:
                decls.append(f"    {_CTYPE[self.vartypes[v]]} v_{v} = a_{v};")
            else:
                decls.append(f"    {_CTYPE[self.vartypes[v]]} v_{v} = {_INIT[self.vartypes[v]]};")
        decls += [f"    {_CTYPE[t]} {n};" for n, t in self.temps]
        if self.arity == 1:
            tail = "    return NAN;  /* no return reached (Python: None) */"
        else:
            tail = "".join(f"    *o{i} = NAN;\n" for i in range(self.arity)) + "    return;"
        if getattr(self.fn, "array_only", False):
            decls, body = [], f"    /* {self.fn.__qualname__}: array only (never reached for floats) */"
            tail = "    return NAN;"
        self.program.prototypes.append(proto + ";")
        self.program.bodies.append(f"/* {self.fn.__qualname__} ({self.file}:{self.first}) */\n{proto} {{\n"
                                   + "\n".join(decls + [body, tail]) + "\n}\n")

    def _body(self, stmts):
        if stmts and isinstance(stmts[0], ast.Expr) and isinstance(stmts[0].value, ast.Constant) \
                and isinstance(stmts[0].value.value, str):
            stmts = stmts[1:]
        if getattr(self.fn, "array_only", False):
            return []
        return self._stmts(stmts)

    @staticmethod
    def _block(lines, depth):
        return "\n".join("    " * depth + ln for ln in lines)

    def _stmts(self, stmts) -> List[str]:
        out = []
        for s in stmts:
            out += self._stmt(s)
        return out

    def _indent(self, lines):
        return ["    " + ln for ln in lines]

    # ------------------------------------------------------------------ statements
    def _stmt(self, s) -> List[str]:
        if isinstance(s, ast.Assign):
            if len(s.targets) != 1:
                self._fail(s, "a chained assignment (a = b = ...)")
            return self._assign(s.targets[0], s.value, s)
        if isinstance(s, ast.AugAssign):
            if not isinstance(s.target, ast.Name):
                self._fail(s, f"an augmented assignment to {type(s.target).__name__}")
            value = ast.copy_location(ast.BinOp(left=ast.Name(id=s.target.id, ctx=ast.Load()), op=s.op,
                                                right=s.value), s)
            return self._assign(s.target, value, s)
        if isinstance(s, ast.Return):
            return self._return(s)
        if isinstance(s, ast.If):
            test, _ = self._expr(s.test)
            out = [f"if ({test}) {{"] + self._indent(self._stmts(s.body)) + ["}"]
            if s.orelse:
                out[-1] = "} else {"
                out += self._indent(self._stmts(s.orelse)) + ["}"]
            return out
        if isinstance(s, ast.For):
            return self._for(s)
        if isinstance(s, ast.Break):
            return ["break;"]
        if isinstance(s, ast.Continue):
            return ["continue;"]
        if isinstance(s, ast.Pass):
            return [";"]
        if isinstance(s, ast.With):
            if len(s.items) == 1 and s.items[0].optional_vars is None \
                    and isinstance(s.items[0].context_expr, ast.Call) \
                    and isinstance(s.items[0].context_expr.func, ast.Name) \
                    and not s.items[0].context_expr.args \
                    and _resolve(self.fn, s.items[0].context_expr.func.id) is ew.errors_ignored:
                return self._stmts(s.body)
            self._fail(s, "a with statement other than 'with errors_ignored():'")
        if isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant) and isinstance(s.value.value, str):
            return []  # a string as a comment
        self._fail(s, f"the statement {type(s).__name__}")

    def _store(self, target, code: str, t: str) -> str:
        name = target.id
        self._assign_type(name, t)
        return f"v_{name} = {code};"

    def _assign(self, target, value, s) -> List[str]:
        if isinstance(target, ast.Name):
            code, t = self._expr(value)
            return [self._store(target, code, t)]
        if isinstance(target, ast.Tuple) and all(isinstance(e, ast.Name) for e in target.elts):
            n = len(target.elts)
            if isinstance(value, ast.Tuple):
                if len(value.elts) != n:
                    self._fail(s, f"unpacking {len(value.elts)} values into {n} names")
                out, temps = [], []
                for e in value.elts:  # all values first, then the names (Python's order)
                    code, t = self._expr(e)
                    tmp = self._temp(t)
                    out.append(f"{tmp} = {code};")
                    temps.append((tmp, t))
                return out + [self._store(tg, tmp, t) for tg, (tmp, t) in zip(target.elts, temps)]
            if isinstance(value, ast.Call):
                call, k = self._call_multi(value)
                if k != n:
                    self._fail(s, f"unpacking {k} returned values into {n} names")
                temps = [self._temp(D) for _ in range(n)]
                return [call(["&" + tmp for tmp in temps]) + ";"] + \
                    [self._store(tg, tmp, D) for tg, tmp in zip(target.elts, temps)]
            self._fail(s, f"unpacking a {type(value).__name__}")
        self._fail(s, f"an assignment to {type(target).__name__}")

    def _return(self, s) -> List[str]:
        v = s.value
        if self.arity == 1:
            code, t = self._expr(v)
            return [f"return {code};" if t == D else f"return (double)({code});"]
        if isinstance(v, ast.Tuple) and len(v.elts) == self.arity:
            out = []
            for i, e in enumerate(v.elts):
                code, _ = self._expr(e)
                out.append(f"*o{i} = {code};")
            return out + ["return;"]
        if isinstance(v, ast.Call):
            call, k = self._call_multi(v)
            if k == self.arity:
                return [call([f"o{i}" for i in range(k)]) + ";", "return;"]
        self._fail(s, f"a return of other than {self.arity} values")

    def _for(self, s) -> List[str]:
        if s.orelse:
            self._fail(s, "for ... else")
        if not isinstance(s.target, ast.Name):
            self._fail(s, "a for loop over other than one name")
        it = s.iter
        if not (isinstance(it, ast.Call) and isinstance(it.func, ast.Name) and not it.keywords
                and _resolve(self.fn, it.func.id) is builtins.range and 1 <= len(it.args) <= 2):
            self._fail(s, "a for loop over other than range(n) or range(a, b)")
        bounds = []
        for a in it.args:
            code, t = self._expr(a)
            if t == D:
                self._fail(s, "range() of a float")
            tmp = self._temp(L)
            bounds.append((tmp, code))
        lo, hi = ("0L", bounds[0][0]) if len(bounds) == 1 else (bounds[0][0], bounds[1][0])
        i = self._temp(L)
        out = [f"{tmp} = {code};" for tmp, code in bounds]  # range's arguments once, before the loop
        self._assign_type(s.target.id, L)
        body = [f"v_{s.target.id} = {i};"] + self._stmts(s.body)
        return out + [f"for ({i} = {lo}; {i} < {hi}; {i}++) {{"] + self._indent(body) + ["}"]

    # ------------------------------------------------------------------ expressions
    def _seq(self, nodes) -> Tuple[List[str], List[Tuple[str, str]]]:
        """The operands ``nodes`` evaluated left to right: (assignments to temporaries for all but the
        last when one of them has a ``:=``, else none; the operands' (code, type))."""
        done = [self._expr(n) for n in nodes]
        if len(nodes) < 2 or not any(_has_walrus(n) for n in nodes):
            return [], done
        pre, out = [], []
        for k, (code, t) in enumerate(done):
            if k == len(done) - 1:
                out.append((code, t))
            else:
                tmp = self._temp(t)
                pre.append(f"{tmp} = {code}")
                out.append((tmp, t))
        return pre, out

    @staticmethod
    def _wrap(pre: List[str], code: str) -> str:
        return f"({', '.join(pre + [code])})" if pre else code

    def _expr(self, e) -> Tuple[str, str]:
        if isinstance(e, ast.Constant):
            try:
                return _literal(e.value)
            except (TypeError, ValueError):
                self._fail(e, f"the constant {e.value!r}")
        if isinstance(e, ast.Name):
            return self._name(e)
        if isinstance(e, ast.NamedExpr):
            code, t = self._expr(e.value)
            self._assign_type(e.target.id, t)
            return f"(v_{e.target.id} = {code})", t
        if isinstance(e, ast.BinOp):
            op = _BINOPS.get(type(e.op))
            if op is None:
                self._fail(e, f"the operator {type(e.op).__name__}")
            pre, ((a, ta), (b, tb)) = self._seq([e.left, e.right])
            if op == "**":
                if ta != D and tb != D:
                    self._fail(e, "int ** int")
                return self._wrap(pre, f"pow({a}, {b})"), D
            if op == "/":
                if ta != D and tb != D:
                    return self._wrap(pre, f"((double)({a}) / (double)({b}))"), D
                return self._wrap(pre, f"({a} / {b})"), D
            t = _join(ta, tb)
            return self._wrap(pre, f"({a} {op} {b})"), (L if t == B else t)
        if isinstance(e, ast.UnaryOp):
            code, t = self._expr(e.operand)
            if isinstance(e.op, ast.Not):
                return f"(!{code})", B
            if isinstance(e.op, ast.USub):
                return f"(-{code})", (L if t == B else t)
            if isinstance(e.op, ast.UAdd):
                return f"(+{code})", (L if t == B else t)
            self._fail(e, f"the operator {type(e.op).__name__}")
        if isinstance(e, ast.Compare):
            return self._compare(e)
        if isinstance(e, ast.BoolOp):
            return self._boolop(e, "&&" if isinstance(e.op, ast.And) else "||", e.values)
        if isinstance(e, ast.IfExp):
            return self._ifexp(e.test, e.body, e.orelse)
        if isinstance(e, ast.Call):
            return self._call(e)
        self._fail(e, f"the expression {type(e).__name__}")

    def _name(self, e) -> Tuple[str, str]:
        if e.id in self.locals:
            t = self.vartypes.get(e.id)
            if t is None:  # assigned further down (a loop): the fixed point of emit() settles it
                t = D
            return f"v_{e.id}", t
        v = _resolve(self.fn, e.id)
        if type(v) in (float, int, bool):
            try:
                return _literal(v)
            except ValueError:
                pass
        self._fail(e, f"the name {e.id!r} (a {type(v).__name__ if v is not _MISSING else 'missing name'}"
                      f"; only module-level int/float/bool constants are read)")

    def _compare(self, e) -> Tuple[str, str]:
        ops = [_CMPOPS.get(type(o)) for o in e.ops]
        if None in ops:
            bad = e.ops[ops.index(None)]
            self._fail(e, f"the comparison {type(bad).__name__}")
        operands = [e.left] + list(e.comparators)
        if len(ops) == 1:
            pre, ((a, _), (b, _)) = self._seq(operands)
            return self._wrap(pre, f"({a} {ops[0]} {b})"), B
        # chained: each operand once, left to right, the later ones only if the earlier hold
        vals = []
        for n in operands:
            code, t = self._expr(n)
            tmp = self._temp(t)
            vals.append((tmp, code))
        parts = [f"({vals[0][0]} = {vals[0][1]}, {vals[1][0]} = {vals[1][1]}, "
                 f"{vals[0][0]} {ops[0]} {vals[1][0]})"]
        for k in range(1, len(ops)):
            parts.append(f"({vals[k + 1][0]} = {vals[k + 1][1]}, {vals[k][0]} {ops[k]} {vals[k + 1][0]})")
        return "(" + " && ".join(parts) + ")", B

    def _boolop(self, e, op, values) -> Tuple[str, str]:
        codes = []
        for v in values:
            code, t = self._expr(v)
            if t != B:
                self._fail(e, f"'{'and' if op == '&&' else 'or'}' of a non-bool value (Python gives the "
                              f"operand, C a bool)")
            codes.append(code)
        return "(" + f" {op} ".join(codes) + ")", B

    def _ifexp(self, test, body, orelse) -> Tuple[str, str]:
        c, _ = self._expr(test)
        a, ta = self._expr(body)
        b, tb = self._expr(orelse)
        return f"({c} ? {a} : {b})", _join(ta, tb)

    def _callee(self, e):
        if not isinstance(e.func, ast.Name):
            self._fail(e, f"a call of a {type(e.func).__name__} (only names of functions)")
        if e.keywords:
            self._fail(e, "keyword arguments in a call")
        if e.func.id in self.locals:
            self._fail(e, f"a call of the local {e.func.id!r}")
        v = _resolve(self.fn, e.func.id)
        if v is _MISSING:
            self._fail(e, f"a call of the unknown name {e.func.id!r}")
        return v

    def _dual_call(self, e, v):
        """(a function of the extra C arguments giving the call, the callee's arity) for a call of
        the dual or array-only ``v``."""
        fn = _plain(v)
        params = self.program.source(fn)[0].args.args
        defaults = fn.__defaults__ or ()
        args = list(e.args)
        if not len(params) - len(defaults) <= len(args) <= len(params):
            self._fail(e, f"a call of {fn.__name__} with {len(args)} arguments")
        pre, vals = self._seq(args)
        for d in defaults[len(args) - (len(params) - len(defaults)):]:
            try:
                vals.append(_literal(d))
            except (TypeError, ValueError):
                self._fail(e, f"the default {d!r} of {fn.__name__}")
        name = self.program.function(fn, tuple(t for _, t in vals))
        arity = self.program.arity(fn)
        codes = [c for c, _ in vals]
        return (lambda extra: self._wrap(pre, f"{name}({', '.join(codes + list(extra))})")), arity

    def _call_multi(self, e):
        v = self._callee(e)
        if not (isinstance(v, ew._Dual) or getattr(v, "array_only", False)):
            self._fail(e, f"unpacking the result of {e.func.id!r} (only a dual function's tuple)")
        call, k = self._dual_call(e, v)
        if k == 1:
            self._fail(e, f"unpacking the single value of {e.func.id!r}")
        return call, k

    def _call(self, e) -> Tuple[str, str]:
        v = self._callee(e)
        args = e.args
        n = len(args)

        def need(k):
            if n != k:
                self._fail(e, f"{e.func.id}() with {n} arguments")

        if v is ew.select:
            need(3)
            return self._ifexp(*args)
        if v is ew.logical_and or v is ew.logical_or:
            need(2)
            return self._boolop(e, "&&" if v is ew.logical_and else "||", args)
        if v is ew.logical_not:
            need(1)
            code, _ = self._expr(args[0])
            return f"(!{code})", B
        if v is ew.any_ or v is ew.all_:
            need(1)
            return self._expr(args[0])
        if v is ew.is_scalar:
            need(1)
            code, _ = self._expr(args[0])
            return (f"((void)({code}), 1)" if _has_walrus(args[0]) else "1"), B
        for prim, cname in _LIBM.items():
            if v is getattr(ew, prim) or v is getattr(math, prim):
                need(1)
                code, _ = self._expr(args[0])
                return f"{cname}({code})", D
        if v is ew.round9:
            need(1)
            code, _ = self._expr(args[0])
            self.program.helpers.add("round9")
            return f"cf_round9({code})", D
        if v is ew.power or v is math.pow:
            need(2)
            pre, ((a, _), (b, _)) = self._seq(args)
            return self._wrap(pre, f"pow({a}, {b})"), D
        if v is builtins.abs:
            need(1)
            code, t = self._expr(args[0])
            return {D: f"fabs({code})", L: f"labs({code})", B: f"((long)({code}))"}[t], (L if t == B else t)
        if v is ew.sign:
            need(1)
            code, _ = self._expr(args[0])
            tmp = self._temp(D)
            return f"({tmp} = {code}, {tmp} > 0.0 ? 1.0 : ({tmp} < 0.0 ? -1.0 : 0.0))", D
        if isinstance(v, ew._Dual) or getattr(v, "array_only", False):
            call, k = self._dual_call(e, v)
            if k != 1:
                self._fail(e, f"a call of {e.func.id!r} (it returns {k} values) inside an expression")
            return call([]), D
        what = getattr(v, "__qualname__", type(v).__name__)
        self._fail(e, f"a call of {e.func.id!r} ({what}: not a primitive, a dual or an array_only function)")


def translate(fn, ints: Sequence[str] = ()) -> Tuple[str, int, List[str]]:
    """(the C source of the kernel of ``fn``, how many values it returns, its parameters).  The
    kernel is ``void cf_kernel(long K, const double *A, const double *S, const long *col, double
    *out)``: argument j is row ``col[j]`` of the K-column array ``A`` (``col[j] >= 0``) or the scalar
    ``S[-col[j] - 1]``; value i of point k goes to ``out[i K + k]``."""
    plain = _plain(fn)
    if not inspect.isfunction(plain):
        raise TranslationError(f"{fn!r}: not a function")
    node, first, file = _source(plain)
    params = [a.arg for a in node.args.args]
    unknown = [n for n in ints if n not in params]
    if unknown:
        raise TranslationError(f"{plain.__qualname__} ({file}:{first}): no argument {', '.join(unknown)} "
                               f"(ints)")
    types = tuple(L if p in ints else D for p in params)
    program = _Program()
    top = program.function(plain, types)
    arity = program.arity(plain)
    program.run()
    nargs = len(params)
    reads = [f"({_CTYPE[t]})in{j}[k * st{j}]" for j, t in enumerate(types)]
    lines = ["/* the C form of a dual function (fmus/common/c_form.py), generated */",
             "#include <math.h>", "#include <stdlib.h>", "",
             "#define CF_EXPORT __attribute__((visibility(\"default\")))", ""]
    lines += [_HELPERS[h] for h in sorted(program.helpers)]
    lines += program.prototypes + [""] + program.bodies
    lines.append("CF_EXPORT void cf_kernel(long K, const double *A, const double *S, const long *col, double *out) {")
    for j in range(nargs):
        lines.append(f"    const double *in{j} = col[{j}] >= 0 ? A + col[{j}] * K : S + (-col[{j}] - 1);")
        lines.append(f"    const long st{j} = col[{j}] >= 0;")
    lines.append("    for (long k = 0; k < K; k++) {")
    if arity == 1:
        lines.append(f"        out[k] = {top}({', '.join(reads)});")
    else:
        outs = [f"out + {i} * K + k" for i in range(arity)]
        lines.append(f"        {top}({', '.join(reads + outs)});")
    lines += ["    }", "}", ""]
    return "\n".join(lines), arity, params


#: probe values for the doubles and the ints of the probe check
_PROBE_D = (1.0, 0.5, 2.0, 1.5e5, 0.25, 3.0, 1.2e5, 0.7, 8e4, 0.01, 1e-4, 9.81, 1.4, 0.3, 2.5e5, 0.0)
_PROBE_L = (1, 2, 3, 5, 0, 4)


def compile(fn, ints: Sequence[str] = (), probes: Optional[Sequence[Sequence]] = None):  # noqa: A001 (the API's name)
    """The C form of ``fn`` (see the module's docstring): a callable ``kernel(*args)``, or None if
    there is no compiler, the compile failed or the kernel does not reproduce the float form on the
    probe points (``reason()`` says why).  Raises ``TranslationError`` for code outside the subset.
    ``probes``: rows of arguments to probe on instead of the generic points (for a function whose
    float form would not end on those, e.g. a loop over carrier periods up to a time argument; the
    ``ints`` arguments of the first row are every row's)."""
    global _reason
    from . import vector_libm

    source, arity, params = translate(fn, ints)
    try:
        path = vector_libm.build_source("c_form", source.encode())
        lib = _loaded.get(str(path))
        if lib is None:
            lib = _loaded[str(path)] = ctypes.CDLL(str(path))
        kernel = _Kernel(lib.cf_kernel, arity, params, _plain(fn).__defaults__ or (), _plain(fn).__qualname__)
    except (RuntimeError, OSError, AttributeError) as exc:
        _reason = " ".join(str(exc).split())[:400] or type(exc).__name__
        return None
    _reason = _probe(fn, kernel, params, ints, probes)
    return None if _reason else kernel


def _probe(fn, kernel, params, ints, probes=None) -> str:
    """'' if the kernel gives the float form's bits on the probe points (where it gives a number)."""
    import numpy as np

    ref = fn.float_form if isinstance(fn, ew._Dual) else ew.float_form(fn)
    rows = [list(r) for r in probes] if probes is not None else []
    for k in range(len(_PROBE_D) if probes is None else 0):
        rows.append([_PROBE_L[(k + j) % len(_PROBE_L)] if p in ints else _PROBE_D[(k + 3 * j) % len(_PROBE_D)]
                     for j, p in enumerate(params)])
    cols = [np.array([r[j] for r in rows], dtype=float) if p not in ints else rows[0][j]
            for j, p in enumerate(params)]
    got = kernel(*cols)
    got = got if isinstance(got, tuple) else (got,)
    for k, r in enumerate(rows):
        r = [rows[0][j] if p in ints else v for j, (p, v) in enumerate(zip(params, r))]
        try:
            want = ref(*r)
        except (ArithmeticError, ValueError, TypeError):  # outside the float form's domain
            continue
        want = want if isinstance(want, tuple) else (want,)
        if not all(type(w) in (float, int, bool) for w in want):  # e.g. complex: (-x) ** 0.5
            continue
        for w, g in zip(want, got):
            w, g = float(w), float(g[k])
            if w.hex() != g.hex() and not (w != w and g != g):
                return f"the C form of {ref.__qualname__} gives {g!r} at {r}, the float form {w!r}"
    return ""


class _Kernel:
    """The compiled kernel: ``kernel(*args)`` over the arrays' K points."""

    def __init__(self, cfn, arity, params, defaults, name):
        import numpy as np

        cfn.restype = None
        cfn.argtypes = (ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)
        self._cfn, self.arity, self.params, self._defaults = cfn, arity, params, tuple(defaults)
        self.__name__ = self.__qualname__ = f"c_form({name})"
        self._np = np
        self._patterns: Dict[tuple, tuple] = {}  # the argument types -> _pattern()
        self._cols: list = []

    def __repr__(self):
        return f"<{self.__name__}>"

    def __call__(self, *args):
        n = len(self.params)
        if len(args) != n:
            missing = n - len(args)
            if not 0 < missing <= len(self._defaults):
                raise TypeError(f"{self.__name__} takes {n} arguments ({len(args)} given)")
            args = args + self._defaults[len(self._defaults) - missing:]
        np = self._np
        kinds = tuple(map(type, args))
        pattern = self._patterns.get(kinds)
        if pattern is None:
            pattern = self._pattern(kinds)
        arrays, scalars, col_ptr = pattern
        from_buffer, addressof = ctypes.c_char.from_buffer, ctypes.addressof
        if arrays is not None:  # one copy of all the arrays, as the rows of one K-column array
            a = np.array(arrays(args) if arrays else args, dtype=float)
            if a.ndim != 2:
                raise ValueError(f"{self.__name__}: the array arguments are not 1-D arrays of one length")
            k = a.shape[1]
            a_ptr = addressof(from_buffer(a)) if k else None
        else:
            a_ptr, k = None, 1
        s = np.array(scalars(args) if scalars else (0.0,), dtype=float)
        out = np.empty((self.arity, k))
        if k:
            self._cfn(k, a_ptr, addressof(from_buffer(s)), col_ptr, addressof(from_buffer(out)))
        return out[0] if self.arity == 1 else tuple(out)

    def _pattern(self, kinds):
        """(a getter of the array arguments: 0 for all of them, None for none; a getter of the scalar
        ones or None; the address of ``col``) for arguments of these types."""
        np = self._np
        arrays = [i for i, t in enumerate(kinds) if t is np.ndarray]
        scalars = [i for i, t in enumerate(kinds) if t is not np.ndarray]
        col = np.empty(len(kinds), dtype=np.int64)
        for r, i in enumerate(arrays):
            col[i] = r
        for r, i in enumerate(scalars):
            col[i] = -r - 1
        self._cols.append(col)  # kept alive: the kernel reads it at its address
        pattern = (None if not arrays else 0 if not scalars else _getter(arrays), _getter(scalars), col.ctypes.data)
        self._patterns[kinds] = pattern
        return pattern


def _getter(indices):
    """A function of a tuple giving the tuple of its items at ``indices`` (None for none)."""
    if not indices:
        return None
    if len(indices) == 1:
        i = indices[0]
        return lambda t: (t[i],)
    return operator.itemgetter(*indices)
