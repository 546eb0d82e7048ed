"""The C forms of the model functions the closed-loop batch engine steps most (``fmus.common.c_form``).

The pneumatic plant's RK4 substeps (``fmus.pneumatics.model._rk4``: the network's right-hand side
with its three Newton pressure solves and six valve flows, four times per substep) are most of a
closed-loop batch step when numpy runs them: thousands of numpy calls of about a microsecond each,
whatever the number of points.  Their C form (the same source, translated by ``c_form`` and
compiled on first use, bit for bit the float form the FMU runs) steps all the points in one call.
The controller's pid_gait step (``fmus.controller.model._pid_gait``: the gait's rounding to 1e-9, the
references of the phase and the three PIDs' ``pid_law``, some 75 numpy calls) is one call too.

``plant()`` gives the pair ``(rk4, three_pressures)`` the plant's ``_step`` calls on arrays, or
``(None, None)``; ``controller()`` the C form of ``_pid_gait`` that ``Controller._compute`` calls on
arrays, or None; then ``reason()`` says why (no C compiler, the compile failed, or ``WORM_BATCH_C=0``
in the environment, which turns them all off: the numpy path, for comparisons).  Compiled once per
process; the libraries are cached on disk like ``vector_libm``'s.
"""
from __future__ import annotations

import os
from typing import Optional, Tuple

ENV = "WORM_BATCH_C"

_plant = None       # (rk4, three_pressures, why not) once made
_controller = None  # (the C form of _pid_gait or None, why not) once made
_reason = ""


def plant() -> Tuple[Optional[object], Optional[object]]:
    """The C forms of ``_rk4`` and ``_three_pressures`` over arrays, or (None, None) (see ``reason()``)."""
    global _plant, _reason
    if os.environ.get(ENV, "").strip() == "0":
        _reason = f"{ENV}=0"
        return None, None
    if _plant is None:
        from fmus.common import c_form
        from fmus.pneumatics import model

        rk4 = c_form.compile(model._rk4, ints=("n",))
        three = c_form.compile(model._three_pressures) if rk4 is not None else None
        if rk4 is None or three is None:
            _plant = (None, None, c_form.reason() or "the C forms could not be made")
        else:
            _plant = (rk4, three, "")
    _reason = _plant[2]
    return _plant[0], _plant[1]


def controller():
    """The C form of the controller's ``_pid_gait`` (``fmus.controller.model``: the gait, the
    references and the three PIDs' ``pid_law`` of a step over arrays, one call), or None (see
    ``reason()``)."""
    global _controller, _reason
    if os.environ.get(ENV, "").strip() == "0":
        _reason = f"{ENV}=0"
        return None
    if _controller is None:
        from fmus.common import c_form
        from fmus.controller import model

        kernel = c_form.compile(model._pid_gait)
        _controller = (kernel, "" if kernel is not None else c_form.reason() or "the C form could not be made")
    _reason = _controller[1]
    return _controller[0]


def reason() -> str:
    """Why the last ``plant()`` or ``controller()`` gave no C forms ('' if it did or was not asked yet)."""
    return _reason


def path() -> str:
    """How the batch engine steps the plant and the controller here: 'C forms' or 'numpy: <why>' each."""
    rk4, _ = plant()
    out = "plant: " + ("C forms" if rk4 is not None else f"numpy: {reason()}")
    kernel = controller()
    return out + "; controller: " + ("C form" if kernel is not None else f"numpy: {reason()}")
