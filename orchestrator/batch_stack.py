"""Stack K initialised scalar model objects into one object whose attributes are numpy arrays.

Each point of a batch is first set up exactly as its FMU would be (its own model object, its own
``initialize``: parameter checks, derived constants computed with ``math`` on floats).  ``stack``
then makes one object of the same class holding, for every attribute, the shared value when all K
points agree (a parameter that shapes a branch stays a plain float) and an array of the K values
when they differ; lists, tuples and ``__slots__`` sub-objects (the controller's PIDs) are stacked
element by element, caches (dicts) start empty.  The model code then steps the K points at once
(``fmus/common/elementwise.py``).
"""
from __future__ import annotations

import copy
import math
import operator
import random
from itertools import repeat
from typing import List, Sequence

import numpy as np

from fmus.common import elementwise as ew
from fmus.common import vector_libm

_NUMBER = (float, int, bool)


def _same(values) -> bool:
    first = values[0]
    return all(type(v) is type(first) and v == first for v in values[1:])


def stack_values(values: Sequence):
    first = values[0]
    if first is None or isinstance(first, (str, bytes)):
        return first
    if all(type(v) in _NUMBER for v in values):
        if _same(values):
            return first
        return np.array([float(v) for v in values])
    if isinstance(first, np.ndarray):
        return np.stack(values)
    if isinstance(first, (list, tuple)):
        out = [stack_values([v[i] for v in values]) for i in range(len(first))]
        return out if isinstance(first, list) else tuple(out)
    if isinstance(first, dict):
        if all(type(v) is not dict or not v for v in values):
            return {}
        keys = list(first)
        if all(list(v) == keys for v in values) and all(hasattr(first[k], "__slots__") for k in keys):
            return {k: stack_values([v[k] for v in values]) for k in keys}
        return {}  # a cache: rebuilt for the batch
    if hasattr(first, "__slots__"):
        obj = copy.copy(first)
        for name in first.__slots__:
            setattr(obj, name, stack_values([getattr(v, name) for v in values]))
        return obj
    if isinstance(first, random.Random):
        return StackedRandom(values)
    return first


class StackedRandom:
    """The K points' own generators (the very objects of the scalar models): each draw draws once
    from every point's generator, in order, as each point's FMU would.

    ``gauss(mu, sigma)`` gives, element by element, what each generator's own ``gauss(mu, sigma)``
    gives and leaves each generator as that call would (its Mersenne Twister state, its
    ``gauss_next``), with the arithmetic over the K points in arrays.  CPython's
    ``random.Random.gauss`` (Box-Muller) returns the held ``gauss_next`` if there is one (and clears
    it), else draws ``u1 = random()``, ``u2 = random()`` and computes ``x2pi = u1 * TWOPI``, ``g2rad =
    sqrt(-2.0 * log(1.0 - u2))``, ``z = cos(x2pi) * g2rad`` and keeps ``gauss_next = sin(x2pi) *
    g2rad``; it returns ``mu + z * sigma``.  Here the draws stay each generator's own (C calls, in
    that order); the arithmetic of the generators that draw is one C loop (``vector_libm``'s
    ``gauss_pairs``: the same IEEE operations and libm calls), or without the C loops numpy through
    ``fmus.common.elementwise`` where its kernels are the C library's (``_pairs_elementwise``).
    Each generator's ``gauss_next`` is read on every call, so generators in different phases (one
    drawn alone by a per-point fallback) are handled; the common case, all in step, takes one path.

    The generators' own ``gauss`` in a loop instead (``vectorised`` False, ``reason`` says why): fewer
    than ``MIN_K`` generators (the loop is faster there), a generator that is not exactly a
    ``random.Random``, the same generator twice, neither form available (no C loops and numpy's
    kernels not libm's), or the form not reproducing ``random.Random.gauss`` bit for bit and state
    for state on a probe (``_probe``; e.g. another Python's ``gauss``).  ``generators`` is decided on
    at construction: do not replace it."""

    def __init__(self, generators):
        self.generators = list(generators)
        self._pairs, self.reason = _choose(self.generators)
        if self._pairs is not None and len(self.generators) < MIN_K:
            self.reason = f"fewer than {MIN_K} generators (their own gauss in a loop is faster)"
        self.vectorised = not self.reason

    def gauss(self, mu, sigma):
        gens = self.generators
        if not self.vectorised:
            return np.array([g.gauss(mu, sigma) for g in gens])
        held = list(map(_GAUSS_NEXT, gens))
        if held.count(None) == len(held):  # all in step, every generator draws (every other call)
            z, nxt = self._pairs(gens)
            any(map(setattr, gens, repeat("gauss_next"), nxt.tolist()))  # (setattr gives None)
            return mu + z * sigma
        any(map(setattr, gens, repeat("gauss_next"), repeat(None, len(gens))))
        if None not in held:  # all in step, every generator returns the normal it holds
            z = np.array(held)
        else:  # different phases: those without a held normal draw
            fresh = [g for g, h in zip(gens, held) if h is None]
            zf, nxt = self._pairs(fresh)
            any(map(setattr, fresh, repeat("gauss_next"), nxt.tolist()))
            zf = iter(zf.tolist())
            z = np.array([next(zf) if h is None else h for h in held])
        return mu + z * sigma


#: below this many generators their own ``gauss`` in a loop is faster (bench/bench_stacked_random.py)
MIN_K = 16
_GAUSS_NEXT = operator.attrgetter("gauss_next")
_RANDOM = random.Random.random  # the C method: map(_RANDOM, gens) draws once from each
_TWOPI = 2.0 * math.pi  # random.TWOPI


def _draws(gens):
    """(u1, u2): two ``random()`` from each generator, in its order."""
    n = len(gens)
    return np.fromiter(map(_RANDOM, gens), float, n), np.fromiter(map(_RANDOM, gens), float, n)


def _pairs_c(gens):
    """(z, gauss_next) of CPython's ``gauss`` for generators that hold no normal: their draws, the
    arithmetic in one C loop (``vector_libm.gauss_pairs``)."""
    u1, u2 = _draws(gens)
    return vector_libm.gauss_pairs(u1, u2, _TWOPI)


def _pairs_elementwise(gens):
    """(z, gauss_next) as ``_pairs_c``, the arithmetic in numpy (``log``, ``cos``, ``sin`` through
    ``elementwise``: the C library's)."""
    u1, u2 = _draws(gens)
    x2pi = u1 * _TWOPI
    g2rad = np.sqrt(-2.0 * ew.log(1.0 - u2))
    return ew.cos(x2pi) * g2rad, ew.sin(x2pi) * g2rad


_probed = {}  # form -> '' once it reproduced random.Random.gauss, else why not


def _probe(pairs) -> str:
    """'' if ``StackedRandom`` with the form ``pairs`` gives ``random.Random.gauss``'s bits and leaves
    the generators in its states, on a few generators (more than ``elementwise._C_MIN``, so through
    its C loops too) in two phases, else what differs."""
    if pairs not in _probed:
        seeds = range(3, 3 + 2 * ew._C_MIN)
        ref, mine = [random.Random(s) for s in seeds], [random.Random(s) for s in seeds]
        stacked = StackedRandom.__new__(StackedRandom)
        stacked.generators, stacked._pairs, stacked.vectorised, stacked.reason = mine, pairs, True, ""
        why = ""
        for k, (mu, sigma) in enumerate(((0.0, 1.0), (101325.0, 35.0), (-2.5, 1e-3), (0.0, 1.0), (1.0, 2.0))):
            if k == 2:  # one generator drawn alone: the phases differ
                ref[1].gauss()
                mine[1].gauss()
            want = [g.gauss(mu, sigma) for g in ref]
            got = stacked.gauss(mu, sigma).tolist()
            if [v.hex() for v in got] != [v.hex() for v in want]:
                why = f"{pairs.__name__} gives {got[:2]}..., random.Random.gauss {want[:2]}..."
                break
        if not why and [g.getstate() for g in mine] != [g.getstate() for g in ref]:
            why = f"{pairs.__name__} leaves the generators in other states than random.Random.gauss"
        _probed[pairs] = why
    return _probed[pairs]


def _choose(gens):
    """(the form of the arithmetic, '') for ``StackedRandom.gauss``, or (None, why not)."""
    if not all(type(g) is random.Random for g in gens):
        return None, "a generator is not a random.Random"
    if len({id(g) for g in gens}) != len(gens):
        return None, "the same generator twice"
    if vector_libm.load():
        pairs = _pairs_c
    elif ew.transcendental_path() == "numpy":
        pairs = _pairs_elementwise
    else:
        return None, f"no C loops ({vector_libm.reason()}) and numpy's kernels are not the C library's"
    why = _probe(pairs)
    return (None, why) if why else (pairs, "")


def stack(models: List):
    """One model object of the same class whose attributes hold the K models' values."""
    obj = copy.copy(models[0])
    obj.__dict__ = {name: stack_values([m.__dict__[name] for m in models]) for name in models[0].__dict__}
    return obj
