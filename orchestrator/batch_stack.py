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
    ``gauss_next``), with the arithmetic over the K points in numpy: CPython's ``random.Random.gauss``
    (Box-Muller, two ``random()`` every other call, the second normal kept in ``gauss_next``)
    ``x2pi = random() * TWOPI``, ``g2rad = sqrt(-2.0 * log(1.0 - random()))``, ``z = cos(x2pi) *
    g2rad``, ``gauss_next = sin(x2pi) * g2rad``, ``mu + z * sigma``.  The draws stay each generator's
    own; ``*``, ``-``, ``sqrt`` are IEEE operations; ``log``, ``cos``, ``sin`` are the C library's
    (``fmus.common.elementwise``: numpy where its kernels are libm's, else ``vector_libm``'s C
    loops).  Each generator's ``gauss_next`` is read on every call, so generators in different
    phases (one drawn alone by a per-point fallback) are handled.  The generators' own ``gauss`` in
    a loop instead (``vectorised`` False, ``reason`` says why): a generator that is not exactly a
    ``random.Random``, the same generator twice, the C library's functions available only through
    ``math`` mapped over the elements, or the numpy form not reproducing ``random.Random.gauss`` on a
    probe (``_probe``; e.g. another Python's ``gauss``)."""

    def __init__(self, generators):
        self.generators = list(generators)
        self.reason = _vectorise_reason(self.generators)
        self.vectorised = not self.reason

    def gauss(self, mu, sigma):
        gens = self.generators
        if not self.vectorised:
            return np.array([g.gauss(mu, sigma) for g in gens])
        held = list(map(_GAUSS_NEXT, gens))
        if held.count(None) == len(held):  # every generator draws (every other call, in step)
            z, nxt = _box_muller(gens)
            any(map(setattr, gens, repeat("gauss_next"), nxt.tolist()))  # setattr gives None
        else:
            any(map(setattr, gens, repeat("gauss_next"), repeat(None, len(gens))))
            fresh = [g for g, h in zip(gens, held) if h is None]
            if fresh:  # generators in different phases: those without a held normal draw
                zf, nxt = _box_muller(fresh)
                any(map(setattr, fresh, repeat("gauss_next"), nxt.tolist()))
                zf = iter(zf.tolist())
                held = [next(zf) if h is None else h for h in held]
            z = np.array(held)
        return mu + z * sigma


_GAUSS_NEXT = operator.attrgetter("gauss_next")
_RANDOM = random.Random.random  # the C method: map(_RANDOM, gens) draws once from each
_TWOPI = 2.0 * math.pi  # random.TWOPI


def _box_muller(gens):
    """(z, gauss_next) of CPython's ``gauss`` for generators that hold no normal: draws two
    ``random()`` from each, in its order."""
    x2pi = np.fromiter(map(_RANDOM, gens), float, len(gens)) * _TWOPI
    g2rad = np.sqrt(-2.0 * ew.log(1.0 - np.fromiter(map(_RANDOM, gens), float, len(gens))))
    return ew.cos(x2pi) * g2rad, ew.sin(x2pi) * g2rad


_probed = None  # '' once the numpy form reproduced random.Random.gauss, else why not


def _probe() -> str:
    """'' if ``StackedRandom``'s numpy form gives ``random.Random.gauss``'s bits and states on a few
    generators (more than ``elementwise._C_MIN``, so through the C loops), else what differs."""
    global _probed
    if _probed is None:
        seeds = range(3, 3 + 2 * ew._C_MIN)
        ref = [random.Random(s) for s in seeds]
        ref[0].gauss()  # one in the other phase
        mine = [random.Random(s) for s in seeds]
        mine[0].gauss()
        stacked = StackedRandom.__new__(StackedRandom)
        stacked.generators, stacked.vectorised, stacked.reason = mine, True, ""
        _probed = ""
        for mu, sigma in ((0.0, 1.0), (101325.0, 35.0), (-2.5, 1e-3)):
            want = [g.gauss(mu, sigma) for g in ref]
            got = stacked.gauss(mu, sigma).tolist()
            if [v.hex() for v in got] != [v.hex() for v in want]:
                _probed = f"the numpy form gives {got[:2]}..., random.Random.gauss {want[:2]}..."
                break
        if not _probed and [g.getstate() for g in mine] != [g.getstate() for g in ref]:
            _probed = "the numpy form leaves the generators in other states than random.Random.gauss"
    return _probed


def _vectorise_reason(gens) -> str:
    """'' if ``StackedRandom.gauss`` may use the numpy form for these generators, else why not."""
    if not all(type(g) is random.Random for g in gens):
        return "a generator is not a random.Random"
    if len({id(g) for g in gens}) != len(gens):
        return "the same generator twice"
    path = ew.transcendental_path()
    if path.startswith("math mapped"):
        return f"log/sin/cos would be {path}"
    return _probe()


def stack(models: List):
    """One model object of the same class whose attributes hold the K models' values."""
    obj = copy.copy(models[0])
    obj.__dict__ = {name: stack_values([m.__dict__[name] for m in models]) for name in models[0].__dict__}
    return obj
