"""Per-element fallbacks of the batch engine: the steps in which some points take a rare branch.

The batch engine steps K points at once with the models' own code on arrays.  Where the points part
ways inside a step in a way the elementwise code does not follow (a stick-slip event inside a
Coulomb step: its root finding and mode changes), the step of just those points is redone by the
same model's scalar code, on a scalar model object of that point (set up exactly as its FMU), from
the point's state at the start of the step; the result is written back into the arrays.  So every
element equals its scalar run bit for bit.  The two-mass body's event steps have a C form of their
own (``orchestrator/pair_events.py``, checked against the scalar loop before it is used): then only
the steps it does not spell out (long steps, the node-based series, more than 256 events) go point
by point.
"""
from __future__ import annotations

from typing import List

import numpy as np

from fmus.worm_dynamics.model import _coulomb_pair

_BODY_STATE = ("x1", "v1", "x2", "v2")
_BODY_INPUTS = ("f_a", "mu1", "mu2")
_BODY_CONTACT = ("f1", "f2", "stuck1", "stuck2")


def _full(value, k: int, dtype=float) -> np.ndarray:
    """A writable array of k elements (a shared scalar broadcast)."""
    return np.array(np.broadcast_to(np.asarray(value, dtype=dtype), (k,)))


def body_step_coulomb(body, scalars: List, t: float, h: float, kernel=None, events_kernel=None) -> int:
    """One coulomb step of a stacked two-mass ``WormDynamics``: ``_coulomb_pair`` on the points' arrays,
    through ``kernel`` (its C form, ``orchestrator/batch_kernels.py: body()``) or, without one, its
    numpy form; then the points where an event falls inside the step: all of them in one call of
    ``events_kernel`` (the C form of ``orchestrator/pair_events.py: pair_events``, ``batch_kernels.
    body_events()``) if given, and those it leaves (``fallback``) or all of them without it by the
    scalar event loop, each on its own scalar body.  Returns the number of points the scalar loop stepped."""
    k = len(scalars)
    args = body.coulomb_pair_arguments(h)
    x0 = args[:4]
    out = (kernel or _coulomb_pair)(*args)
    y = [_column(v, k) for v in out[:4]]
    contact = [_column(v, k) for v in out[5:9]]
    x_cm, elongation = _column(out[9], k), _column(out[10], k)
    idx = np.flatnonzero(_column(out[4], k))
    if len(idx) and events_kernel is not None:
        sub = [v[idx] if type(v) is np.ndarray else v for v in args[:18]] + [v[idx] for v in y]
        ev = events_kernel(*sub)
        for arr, got in zip(y + contact + [x_cm, elongation], ev[:10]):
            arr[idx] = got
        idx = idx[ev[11] != 0.0]  # the steps it does not spell out: the scalar loop's
    body.x1, body.v1, body.x2, body.v2 = y
    body.f1, body.f2, body.stuck1, body.stuck2 = contact
    body.x_cm, body.elongation = x_cm, elongation
    for j in idx.tolist():
        s = scalars[j]
        for n, v in zip(_BODY_STATE, x0):
            setattr(s, n, _elem(v, j))
        for n in _BODY_INPUTS:
            setattr(s, n, _elem(getattr(body, n), j))
        s._step_coulomb(h)
        s._outputs()
        for n, arr in zip(_BODY_STATE, y):
            arr[j] = getattr(s, n)
        for n, arr in zip(_BODY_CONTACT, contact):
            arr[j] = getattr(s, n)
        x_cm[j], elongation[j] = s.x_cm, s.elongation
    return len(idx)


def _column(value, k: int) -> np.ndarray:
    """``value`` as a writable array of k elements (a kernel's result row as it is)."""
    if type(value) is np.ndarray and value.shape == (k,) and value.flags.writeable:
        return value
    return _full(value, k, bool if type(value) is bool or getattr(value, "dtype", None) == bool else float)


def _elem(value, j: int) -> float:
    return float(value[j]) if isinstance(value, np.ndarray) else float(value)


# the pneumatic plant's state between steps (everything ``Pneumatics.step`` reads and writes but its
# parameters and caches) and its inputs
PNEUMATIC_STATE = ("_y", "_p", "_vbase", "_e", "_z", "_pumped", "_sample_count", "_carrier")
PNEUMATIC_INPUTS = ("duty_rear", "duty_central", "duty_front", "elongation")


class PneumaticsPerPoint:
    """The plant's steps point by point, on the scalar models the batch was stacked from, from the
    first step whose points need different substep counts on (their substep caches then differ too,
    so the scalar objects stay the reference for the rest of the run)."""

    def __init__(self, stacked, scalars, h: float, steps_done: int):
        self.stacked, self.scalars = stacked, scalars
        lam_static = stacked._stiff[0]
        for j, s in enumerate(scalars):
            if steps_done:  # each had its substep count cached from the static bound, like the batch
                s._n_for(h, lam_static)
            for name in PNEUMATIC_STATE:
                setattr(s, name, element(getattr(stacked, name), j))
            s._carrier[0] = int(s._carrier[0])  # next_k: a float in the arrays, an int in the FMU (same products)

    def step(self, t: float, h: float) -> None:
        from fmus.pneumatics.variables import TABLE

        p = self.stacked
        for j, s in enumerate(self.scalars):
            for name in PNEUMATIC_INPUTS:
                setattr(s, name, _elem(getattr(p, name), j))
            s.step(t, h)
        for v in TABLE:
            if v.causality == "output":
                setattr(p, v.name, np.array([getattr(s, v.name) for s in self.scalars]))


def element(value, j: int):
    """Element j of a stacked value (lists and tuples element by element; a shared scalar is every element's)."""
    if isinstance(value, np.ndarray):
        return float(value[j])
    if isinstance(value, list):
        return [element(v, j) for v in value]
    if isinstance(value, tuple):
        return tuple(element(v, j) for v in value)
    return value
