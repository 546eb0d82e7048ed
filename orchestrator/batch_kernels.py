"""The C forms of the model functions the closed-loop batch engine steps most (``fmus.common.c_form``).

The pneumatic plant's RK4 substeps (``fmus.pneumatics.model._rk4``: the network's right-hand side
with its three Newton pressure solves and six valve flows, four times per substep) are most of a
closed-loop batch step when numpy runs them: thousands of numpy calls of about a microsecond each,
whatever the number of points.  Their C form (the same source, translated by ``c_form`` and
compiled on first use, bit for bit the float form the FMU runs) steps all the points in one call.
The controller's pid_gait step (``fmus.controller.model._pid_gait``: the gait's rounding to 1e-9, the
references of the phase and the three PIDs' ``pid_law``, a few dozen numpy calls) is one call too.

``plant()`` gives the hooks the plant's ``_step`` calls on arrays (its RK4 substeps, its pressure
solves and the end of its step), or ``{}``, and then ``reason()`` says why (no C compiler, the compile failed, or
``WORM_BATCH_C=0`` in the environment, or off/false/no in any case, which turns them off: the numpy
path, for comparisons; 1/on/true/yes or unset keep them on, any other value warns once on stderr).

``body()`` gives the C form of the body's coulomb step without events
(``fmus.worm_dynamics.model._coulomb_pair``: the segment in the modes at the step's start, its event
flags, the contact outputs, x_cm and elongation, about 80 numpy calls a step on arrays) or None
(``body_reason()`` says why; the same switch).  ``orchestrator/batch_events.py: body_step_coulomb``
calls it once a step, and ``body_events()`` (the C form of ``orchestrator/pair_events.py: pair_events``,
the step of the points with a stick-slip event inside it, checked against the FMU's
``_step_coulomb`` on a stick-slip run before it is used) once a step with events.  ``controller()``
gives the C form of ``_pid_gait`` that ``Controller._compute`` calls on arrays, or None (``controller_reason()``; the same switch).
Compiled once per process; the libraries are cached on disk like ``vector_libm``'s.
"""
from __future__ import annotations

import os
from typing import Dict

ENV = "WORM_BATCH_C"
OFF = ("0", "off", "false", "no")
ON = ("", "1", "on", "true", "yes")
_warned = set()  # the unrecognised values already warned about


def off() -> bool:
    """Does ``WORM_BATCH_C`` turn the C forms off?  0/off/false/no (any case); an unrecognised value
    keeps them on, with a one-line warning on stderr naming it (once per value)."""
    value = os.environ.get(ENV, "")
    word = value.strip().lower()
    if word in OFF:
        return True
    if word not in ON and value not in _warned:
        import sys

        _warned.add(value)
        print(f"worm-cosim: warning: {ENV}={value!r} is not one of {'/'.join(OFF)} (C forms off) or "
              f"{'/'.join(ON[1:])} (on); the batch engine keeps its C forms", file=sys.stderr)
    return False


def _off_reason() -> str:
    return f"{ENV}={os.environ.get(ENV, '').strip()}"

_plant = None       # the plant's hooks once made
_body = None        # (the C form of _coulomb_pair or None, why not) once made
_controller = None  # (the C form of _pid_gait or None, why not) once made
_events = None      # (the C form of pair_events or None, why not) once made and checked
_reason = ""


def plant() -> Dict[str, object]:
    """The plant's hooks for arrays (``_rk4_arrays``, ``_three_arrays``, ``_end_arrays``, ``_duty_arrays``,
    ``_reading_arrays``, ``_resolved_arrays``: the C forms of ``_rk4``, ``_three_pressures``, ``_step_end``,
    ``_three_duties``, ``_three_readings`` and ``_resolved_substeps``, the resolved carrier's substeps),
    or {} (see ``reason()``)."""
    global _plant, _reason
    if off():
        _reason = _off_reason()
        return {}
    if _plant is None:
        from fmus.pneumatics import model

        hooks = {}
        for hook, fn, ints in (("_rk4_arrays", model._rk4, ("n",)), ("_three_arrays", model._three_pressures, ()),
                               ("_end_arrays", model._step_end, ()), ("_duty_arrays", model._three_duties, ()),
                               ("_reading_arrays", model._three_readings, ("bits",)),
                               ("_resolved_arrays", model._resolved_substeps, ("n",))):
            kernel, why = _compile(fn, ints, _resolved_probes() if fn is model._resolved_substeps else None)
            if kernel is None:
                _plant, _reason = {}, why
                return _plant
            hooks[hook] = kernel
        _plant, _reason = hooks, ""
    return _plant


def _resolved_probes():
    """Argument rows of ``_resolved_substeps`` to probe its C form on (on the generic probe points its
    carrier would latch up to 1e9 periods): the default plant in resolved mode at duties 0.37, 0.004
    and 0.999 over one 1 ms step from t = 0, from the state after 7 steps, and from t = 0.5 s with a
    fresh carrier (50 periods latched at once)."""
    from fmus.pneumatics.model import RESOLVED, Pneumatics, carrier_start

    m = Pneumatics()
    m.pwm_mode = RESOLVED
    m.duty_rear, m.duty_central, m.duty_front = 0.37, 0.004, 0.999
    m.initialize(0.0)
    h = 1e-3
    n = m._n_substeps(h)

    def row(t, carrier):
        return (n, t, h / n, *m._y, *m._p, 0.0, 0.0, *carrier, m.duty_rear, m.duty_central, m.duty_front,
                m._period, m._tau, m._ith, *m._network_constants())

    rows = [row(0.0, m._carrier)]
    for i in range(7):
        m.step(i * h, h)
    return rows + [row(7 * h, m._carrier), row(0.5, carrier_start())]


def _compile(fn, ints, probes=None):
    """(the C form of fn, '') or (None, why not): no compiler, a failed compile or probe, or a function
    written outside the subset c_form translates (a model edited by hand: the batch then runs numpy)."""
    from fmus.common import c_form

    try:
        kernel = c_form.compile(fn, ints=ints, probes=probes)
    except c_form.TranslationError as exc:
        return None, f"no C form of {fn.__name__}: {exc}"
    return kernel, "" if kernel is not None else c_form.reason() or f"the C form of {fn.__name__} could not be made"


def _single(cache: str, module: str, name: str, check=None):
    """The C form of ``module.name``, made once (cached in the module global ``cache`` with its
    reason), or None; ``check(kernel)``, if given, must then say '' (else its text is the reason)."""
    if off():
        return None
    made = globals()[cache]
    if made is None:
        import importlib

        kernel, why = _compile(getattr(importlib.import_module(module), name), ())
        if kernel is not None and check is not None:
            why = check(kernel)
            kernel = None if why else kernel
        made = globals()[cache] = (kernel, why)
    return made[0]


def _single_reason(cache: str) -> str:
    if off():
        return _off_reason()
    made = globals()[cache]
    return made[1] if made is not None else ""


def controller():
    """The C form of the controller's ``_pid_gait`` (``fmus.controller.model``: the gait, the
    references and the three PIDs' ``pid_law`` of a step over arrays, one call), or None (see
    ``controller_reason()``)."""
    return _single("_controller", "fmus.controller.model", "_pid_gait")


def controller_reason() -> str:
    """Why ``controller()`` gives no C form ('' if it gives one)."""
    return _single_reason("_controller")


def body():
    """The C form of ``fmus.worm_dynamics.model._coulomb_pair`` over arrays, or None (see ``body_reason()``)."""
    return _single("_body", "fmus.worm_dynamics.model", "_coulomb_pair")


def body_reason() -> str:
    """Why ``body()`` gives no C form ('' if it does)."""
    return _single_reason("_body")


def body_events():
    """The C form of ``orchestrator.pair_events.pair_events`` (the two-mass body's coulomb step with its
    stick-slip events) once it gave ``WormDynamics._step_coulomb``'s bits on every event step of a
    stick-slip run (``_check_events``), or None (see ``body_events_reason()``; the same switch)."""
    return _single("_events", "orchestrator.pair_events", "pair_events", check=_check_events)


def body_events_reason() -> str:
    """Why ``body_events()`` gives no C form ('' if it does)."""
    return _single_reason("_events")


#: the body of the check's stick-slip run: unequal masses, the surface map's boundary crossed
_CHECK_BODY = dict(m1=0.18, m2=0.25, k=452.0, c=5.0, friction_model=0, surface_boundary=-0.004,
                   surface_scale_0=1.0, surface_scale_1=0.4)


def _event_steps(count: int = 32, h: float = 1e-3):
    """The first ``count`` coulomb steps with an event inside them of two runs of a two-mass body: one
    driven as a crawler (the actuator's force a lifted sine, the feet's friction switching out of
    phase: the rear foot stops and breaks away inside steps, the front one stops), one with the rear
    foot sliding back and forth on a slippery ground while the front one holds (it breaks away and
    stops inside steps); per step the arguments of ``pair_events`` and what ``_step_coulomb`` and
    ``_outputs`` give (~0.1 s)."""
    import math

    from fmus.worm_dynamics.model import WormDynamics, _coulomb_pair

    def crawl(t):
        s, later = math.sin(4.0 * math.pi * t), math.sin(4.0 * math.pi * (t - 0.1))
        return 7.0 * (1.0 + s) - 2.0, 1.0 if s > 0.0 else 0.1, 1.0 if later < 0.0 else 0.1

    def shuffle(t):
        return 10.0 * math.sin(6.0 * math.pi * t), 0.1, 0.5

    steps = []
    for drive in (crawl, shuffle):
        body = WormDynamics()
        body.__dict__.update(_CHECK_BODY)
        body.initialize(0.0)
        found = 0
        for n in range(50000):
            t = n * h
            body.f_a, body.mu1, body.mu2 = drive(t)
            args, events = body.coulomb_pair_arguments(h), body.events
            body._step_coulomb(h)
            if body.events > events:  # an event inside the step (so _coulomb_pair flags it)
                body._outputs()
                first = _coulomb_pair.float_form(*args)
                steps.append((args[:18] + tuple(first[:4]), (body.x1, body.v1, body.x2, body.v2, body.f1, body.f2,
                                                             body.stuck1, body.stuck2, body.x_cm, body.elongation)))
                found += 1
                if found == count:
                    break
    return steps


def _check_events(kernel) -> str:
    """'' if ``kernel`` gives ``_step_coulomb``'s bits (or says ``fallback``) on every step of
    ``_event_steps()``, all in one call, else where it differs."""
    import numpy as np

    steps = _event_steps()
    got = kernel(*[np.array(col) for col in zip(*[a for a, _ in steps])])
    names = ("x1", "v1", "x2", "v2", "f1", "f2", "stuck1", "stuck2", "x_cm", "elongation")
    for j, (_, want) in enumerate(steps):
        if got[11][j]:
            continue
        for name, col, w in zip(names, got, want):
            if float(col[j]).hex() != float(w).hex():
                return (f"the C form of pair_events gives {name} = {float(col[j])!r} on event step {j} of the check's "
                        f"stick-slip run, WormDynamics._step_coulomb {float(w)!r}")
    if all(got[11]):
        return "the C form of pair_events leaves every event step of the check's stick-slip run to the scalar loop"
    return ""


def reason() -> str:
    """Why ``plant()`` gave no C forms ('' if it did or was not asked yet)."""
    return _reason


def what_runs(coulomb: bool = True) -> str:
    """What a closed-loop batch step runs here, for people: which functions run as C forms and which
    in numpy (and why), e.g. 'numpy arrays and the C forms of the plant's, the body's and the
    controller's functions'.  ``coulomb``: the body's C form applies (coulomb friction) or not."""
    parts = [("the plant's", path())] + ([("the body's", body_path())] if coulomb else []) + \
        [("the controller's", controller_path())]
    c = [n for n, p in parts if not p.startswith("numpy")]
    slow = [(n, p.split(": ", 1)[1]) for n, p in parts if p.startswith("numpy")]
    names = lambda ns: ns[0] if len(ns) == 1 else ", ".join(ns[:-1]) + " and " + ns[-1]  # noqa: E731
    text = "numpy arrays" + (f" and the C forms of {names(c)} functions" if c else "")
    if slow and len({why for _, why in slow}) == 1 and not c:
        return text + f", not the C forms ({slow[0][1]})"
    for n, why in slow:
        text += f", {n} functions in numpy ({why})"
    if coulomb and body() is not None and body_events() is None:
        text += f", the body's event steps point by point ({body_events_reason()})"
    return text


def path() -> str:
    """How the batch engine steps the plant here: 'C forms' or 'numpy: <why>'."""
    return "C forms" if plant() else f"numpy: {reason()}"


def body_path() -> str:
    """How the batch engine steps the coulomb body here: 'C form' (its event steps too), 'C form, its
    event steps point by point: <why>' or 'numpy: <why>'."""
    if body() is None:
        return f"numpy: {body_reason()}"
    return "C form" if body_events() is not None else f"C form, its event steps point by point: {body_events_reason()}"


def controller_path() -> str:
    """How the batch engine steps the controller here: 'C form' or 'numpy: <why>'."""
    return "C form" if controller() is not None else f"numpy: {controller_reason()}"
