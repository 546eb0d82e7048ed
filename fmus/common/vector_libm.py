"""The C library's own ``sin``, ``cos``, ``exp``, ``log``, ``expm1`` and ``pow`` over numpy arrays, for
the batch engine on machines where numpy's own SIMD kernels may differ from them in the last bit
(AVX-512; see ``fmus/common/elementwise.py``).

``native/vector_libm.c`` is a loop per function that calls the C library's function element by
element: the same ``libm`` that Python's ``math`` module calls in this process, so the results are
``math``'s bit for bit (``tests/test_vector_libm.py``).  It is compiled on first use with the C
compiler the FMU binaries need (``fmus.common.native.find_compiler``: ``$CC``, else ``cc``/``gcc``),
with IEEE semantics kept (``FLAGS``: no fast-math, no contraction, no builtins, no vectorisation, so
no libmvec variant is swapped in), and cached as ``vector_libm-<key>.so`` in ``cache_dir()``
(``$WORM_COSIM_CACHE``, else ``$XDG_CACHE_HOME/worm-cosim``, else ``~/.cache/worm-cosim``), the key a
hash of the source, the flags and the compiler.  The file is written under a temporary name and
renamed, so sweep workers compiling at once do not see each other's half-written files.
``worm-cosim build`` builds it too.  ``build_source`` compiles and caches any C source so (the
kernels of ``fmus/common/c_form.py``).

``load()`` gives the loops (a dict from the ``math`` function to its array function, and
``"gauss_pairs"``: CPython's ``random.gauss`` arithmetic from the draws, for the batch engine's
sensor noise, ``orchestrator/batch_stack.py``), or None if there is no compiler, the compile fails,
or the loaded loops do not reproduce ``math`` on a few test values; ``reason()`` then says why, and the batch engine maps ``math`` over the elements instead
(exact, slower).  Not shipped in the FMUs (which step floats only); standard library and numpy.
"""
from __future__ import annotations

import ctypes
import hashlib
import math
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Callable, Dict, Optional, Tuple

SOURCE = Path(__file__).resolve().parent / "native" / "vector_libm.c"
#: IEEE semantics: no fast-math, no FMA contraction, no builtin folding of sin/exp/..., no
#: auto-vectorisation (which could call libmvec's vector variants instead of libm's functions)
FLAGS = ("-shared", "-fPIC", "-O2", "-fno-fast-math", "-ffp-contract=off", "-fno-builtin",
         "-fno-tree-vectorize", "-fvisibility=hidden")
LIBS = ("-lm",)
CACHE_ENV = "WORM_COSIM_CACHE"
_VERSION = 2  # vl_version() of the source this loader is written for

_loops = None      # load()'s answer once made: a dict, or False
_reason = ""       # why load() gave None


def cache_dir() -> Path:
    """``$WORM_COSIM_CACHE``, else ``$XDG_CACHE_HOME/worm-cosim``, else ``~/.cache/worm-cosim``."""
    given = os.environ.get(CACHE_ENV)
    if given:
        return Path(given)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "worm-cosim"


def library_path(compiler: str, stem: str = "vector_libm", text: Optional[bytes] = None) -> Path:
    """Where the library compiled by ``compiler`` from the C source ``text`` (default: ``SOURCE``'s) is
    cached: ``<stem>-<key>.so``, keyed by the source, the flags, the machine and the compiler (its
    resolved path, size and modification time)."""
    real = os.path.realpath(compiler)
    st = os.stat(real)
    h = hashlib.sha256()
    for part in (SOURCE.read_bytes() if text is None else text,
                 repr((FLAGS, LIBS, platform.machine(), real, st.st_size, st.st_mtime_ns)).encode()):
        h.update(part)
        h.update(b"\0")
    return cache_dir() / f"{stem}-{h.hexdigest()[:16]}.so"


def build(cc: Optional[str] = None) -> Path:
    """The cached library, compiled first if it is not there yet.  Raises ``RuntimeError`` (no
    compiler, the compile failed: its stderr) or ``OSError`` (the cache folder is not writable)."""
    return build_status(cc)[0]


def build_status(cc: Optional[str] = None) -> Tuple[Path, bool]:
    """``build``, and whether it compiled the library now (False: the cached one was reused)."""
    return build_source_status("vector_libm", SOURCE.read_bytes(), cc)


def build_source(stem: str, text: bytes, cc: Optional[str] = None) -> Path:
    """The shared library compiled from the C source ``text`` (``FLAGS``, ``LIBS``), cached as
    ``library_path(compiler, stem, text)``; compiled first (as ``<stem>.c`` in a temporary folder of
    the cache) if it is not there yet, and renamed into place whole.  Raises ``RuntimeError`` (no
    compiler, the compile failed: its stderr) or ``OSError`` (the cache folder is not writable)."""
    return build_source_status(stem, text, cc)[0]


def build_source_status(stem: str, text: bytes, cc: Optional[str] = None) -> Tuple[Path, bool]:
    """``build_source``, and whether it compiled now (False: the cached library was reused)."""
    from .native import find_compiler

    compiler = find_compiler(cc)
    if compiler is None:
        raise RuntimeError(f"no C compiler found ({cc or os.environ.get('CC') or 'cc/gcc'})")
    path = library_path(compiler, stem, text)
    if path.exists():
        return path, False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        (Path(tmp) / f"{stem}.c").write_bytes(text)
        cmd = [compiler, *FLAGS, "-o", f"{stem}.so", f"{stem}.c", *LIBS]
        try:
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True)
        except OSError as exc:
            raise RuntimeError(f"could not run {compiler}: {exc}") from exc
        if proc.returncode != 0:
            err = proc.stderr.strip()
            raise RuntimeError(f"compiling {stem}.c with {compiler} failed (exit {proc.returncode})"
                               + (f": {err}" if err else f"; the command was {' '.join(cmd)}"))
        os.replace(Path(tmp) / f"{stem}.so", path)  # atomic: a reader sees no file or a whole one
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path, True


def _functions(lib) -> Dict[Callable, Callable]:
    import numpy as np

    from_buffer, byref, c_double, c_size_t = ctypes.c_char.from_buffer, ctypes.byref, ctypes.c_double, ctypes.c_size_t
    asarray, empty, ascontiguousarray = np.asarray, np.empty, np.ascontiguousarray
    broadcast_shapes, broadcast_to = np.broadcast_shapes, np.broadcast_to

    def _in(a):
        """A pointer to ``a`` (float64, C-contiguous, not empty) for the call."""
        try:
            return byref(from_buffer(a))
        except TypeError:  # a read-only array (e.g. a broadcast view): a writable copy
            return byref(from_buffer(a.copy()))

    def over(call, v):
        """``call(x, out, n)`` on ``v`` as a float64 C-contiguous array: the new array ``out``."""
        a = asarray(v, dtype=float, order="C")
        out = empty(a.shape)
        if a.size:
            call(_in(a), byref(from_buffer(out)), c_size_t(a.size))
        return out

    def unary(name):
        cfn = getattr(lib, name)
        cfn.restype = None

        def fn(x):
            return over(cfn, x)

        fn.__name__ = name
        return fn

    pow_aa, pow_as, pow_sa = lib.vl_pow, lib.vl_pow_scalar, lib.vl_scalar_pow
    pow_aa.restype = pow_as.restype = pow_sa.restype = None

    def power(x, y):
        """``pow`` elementwise: ``x`` and ``y`` floats or arrays (broadcast)."""
        if type(y) in (float, int, bool):
            return over(lambda a, out, n: pow_as(a, c_double(y), out, n), x)
        if type(x) in (float, int, bool):
            return over(lambda b, out, n: pow_sa(c_double(x), b, out, n), y)
        a, b = asarray(x, dtype=float, order="C"), asarray(y, dtype=float, order="C")
        if a.shape != b.shape:  # read-only broadcast views, copied contiguous
            shape = broadcast_shapes(a.shape, b.shape)
            a, b = (ascontiguousarray(broadcast_to(v, shape)) for v in (a, b))
        out = empty(a.shape)
        if a.size:
            pow_aa(_in(a), _in(b), byref(from_buffer(out)), c_size_t(a.size))
        return out

    pairs = lib.vl_gauss_pairs
    pairs.restype = None

    def gauss_pairs(u1, u2, twopi):
        """CPython's ``gauss`` from each generator's two draws ``u1``, ``u2`` (float64 arrays of one
        length): the arrays (z, gauss_next), see ``vl_gauss_pairs``."""
        a, b = asarray(u1, dtype=float, order="C"), asarray(u2, dtype=float, order="C")
        z, nxt = empty(a.shape), empty(a.shape)
        if a.size:
            pairs(_in(a), _in(b), c_double(twopi), byref(from_buffer(z)), byref(from_buffer(nxt)),
                  c_size_t(a.size))
        return z, nxt

    return {math.sin: unary("vl_sin"), math.cos: unary("vl_cos"), math.exp: unary("vl_exp"),
            math.log: unary("vl_log"), math.expm1: unary("vl_expm1"), math.pow: power,
            "gauss_pairs": gauss_pairs}


def gauss_pairs(u1, u2, twopi):
    """CPython's ``random.Random.gauss`` for generators that hold no normal, from their two draws
    (``random()``, in order) ``u1``, ``u2``: ``x2pi = u1 * twopi``, ``g2rad = sqrt(-2.0 * log(1.0 -
    u2))``, the arrays (``cos(x2pi) * g2rad``, ``sin(x2pi) * g2rad``) (the normals returned, the
    generators' ``gauss_next``), in one C loop.  ``load()`` must have given the loops."""
    return (_loops or load())["gauss_pairs"](u1, u2, twopi)


#: values the loaded loops must reproduce (``math``'s bits) before they are used
_PROBE = (0.0, -0.0, 5e-324, 1e-310, 2.2250738585072014e-308, 1e-300, 1e-8, 0.1, 0.5, 0.7853981633974483,
          1.0, 1.5, 2.0, 3.141592653589793, 10.0, 100.5, 709.5, 1e6, 1e22, 1e300, -1e-8, -0.5, -3.0, -700.0)


def _check(loops) -> str:
    """'' if the loops give ``math``'s bits on ``_PROBE`` (where ``math`` gives a number), else what
    differs."""
    import numpy as np

    xs = np.array(_PROBE)
    cases = [(fn, (xs,), fn) for fn in (math.sin, math.cos, math.exp, math.log, math.expm1)]
    cases += [(math.pow, (np.abs(xs), 1.37), lambda v: math.pow(abs(v), 1.37)),
              (math.pow, (1.37, xs), lambda v: math.pow(1.37, v)),
              (math.pow, (np.abs(xs), xs), lambda v: math.pow(abs(v), v))]
    u = xs[(xs >= 0.0) & (xs < 1.0)]
    u = np.concatenate([u, [1.0 - 2.0 ** -53, 0.25, 0.75, 0.999]])
    z, nxt = loops["gauss_pairs"](u, u[::-1].copy(), 2.0 * math.pi)
    for u1, u2, g, h in zip(u.tolist(), u[::-1].tolist(), z.tolist(), nxt.tolist()):
        x2pi = u1 * (2.0 * math.pi)
        g2rad = math.sqrt(-2.0 * math.log(1.0 - u2))
        if (g.hex(), h.hex()) != ((math.cos(x2pi) * g2rad).hex(), (math.sin(x2pi) * g2rad).hex()):
            return f"vl_gauss_pairs gives {g!r}, {h!r} for {u1!r}, {u2!r}, math gives other bits"
    for fn, args, ref in cases:
        got = loops[fn](*args)
        for v, g in zip(_PROBE, got.tolist()):
            try:
                want = ref(v)
            except (ValueError, OverflowError):
                continue
            if want.hex() != g.hex() and not (want != want and g != g):
                return f"the C loop gives {g!r} for math.{fn.__name__} at {v!r}, math gives {want!r}"
    return ""


def load() -> Optional[Dict[Callable, Callable]]:
    """The loops, keyed by the ``math`` function they reproduce (``math.pow`` -> ``power(x, y)``),
    compiled and cached on first use; None if they are not available (``reason()`` says why).  The
    answer is kept for the process."""
    global _loops, _reason
    if _loops is None:
        try:
            lib = ctypes.CDLL(str(build()))
            if lib.vl_version() != _VERSION:
                raise RuntimeError(f"the cached library is version {lib.vl_version()}, not {_VERSION}")
            loops = _functions(lib)
            _reason = _check(loops)
            _loops = False if _reason else loops
        except (RuntimeError, OSError, AttributeError) as exc:
            _reason, _loops = " ".join(str(exc).split())[:400] or type(exc).__name__, False
    return _loops or None


def reason() -> str:
    """Why ``load()`` gave None ('' if it did not, or was not called)."""
    return _reason
