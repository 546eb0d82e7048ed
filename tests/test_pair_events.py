"""The two-mass coulomb step with its events in the C-form subset (``orchestrator/pair_events.py``)
against the FMU's own event loop (``WormDynamics._step_coulomb``), bit for bit, on the event steps of
the closed loop and of randomly drawn stick-slip bodies; its fallbacks; the check that keeps a
kernel that differs out of the batch engine."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from fmus.worm_dynamics.model import WormDynamics, _coulomb_pair
from orchestrator import batch_kernels, pair_events
from tests.conftest import SCENARIOS, c_form_or_skip

NAMES = ("x1", "v1", "x2", "v2", "f1", "f2", "stuck1", "stuck2", "x_cm", "elongation")


def _outcome(body):
    return tuple(getattr(body, n) for n in NAMES)


def _recording(monkeypatch):
    """Every coulomb step with an event inside it that a WormDynamics takes from now on: the
    arguments of ``pair_events`` and what ``_step_coulomb`` and ``_outputs`` gave."""
    steps = []
    step = WormDynamics._step_coulomb

    def recorded(self, h):
        args = self.coulomb_pair_arguments(h)
        first = _coulomb_pair.float_form(*args)
        step(self, h)
        if first[4]:
            self._outputs()
            steps.append((args[:18] + tuple(first[:4]), _outcome(self)))

    monkeypatch.setattr(WormDynamics, "_step_coulomb", recorded)
    return steps


@pytest.fixture(scope="module")
def closed_loop_steps():
    """The event steps of the paper experiment's closed loop (resolved PWM: its ripple makes the feet
    stick and slip often), three gaits of 2.5 s, each model stepped as in the FMU."""
    from orchestrator.monolithic import params_from_scenario, run_closed_loop

    mp = pytest.MonkeyPatch()
    try:
        steps = _recording(mp)
        base = params_from_scenario(SCENARIOS / "paper_experiment.toml")
        for protrusion, stance in ((1.6, 2.4), (0.7, 1.3), (1.1, 2.9)):
            params = {c: dict(v) for c, v in base.items()}
            params["controller"].update(protrusion_time=protrusion, stance_time=stance)
            run_closed_loop(params, stop_time=2.5, record=["worm_dynamics.x1"])
    finally:
        mp.undo()
    return steps


def _random_body_steps(seed: int, n_bodies: int = 12, n_steps: int = 2500, h: float = 1e-3):
    """The event steps of randomly drawn two-mass bodies (masses, spring, damper, friction, surface
    map, actuator force and the feet's switching) driven to stick and slip."""
    rng = random.Random(seed)
    steps = []
    mp = pytest.MonkeyPatch()
    try:
        rec = _recording(mp)
        for _ in range(n_bodies):
            b = WormDynamics()
            # (within: k (1/m1 + 1/m2) h < 8 and omega h < 0.2, the steps pair_events spells out)
            b.m1, b.m2 = rng.uniform(0.1, 0.5), rng.uniform(0.1, 0.5)
            b.k, b.c = rng.uniform(50.0, 350.0), rng.uniform(0.0, 8.0)
            b.friction_model = 0
            b.surface_boundary, b.surface_scale_0, b.surface_scale_1 = rng.uniform(-0.01, 0.0), 1.0, rng.uniform(0.2, 1)
            b.initialize(0.0)
            amp, freq, lag = rng.uniform(2.0, 20.0), rng.uniform(0.3, 3.0), rng.uniform(0.0, 0.5)
            hi, lo = rng.uniform(0.6, 1.2), rng.uniform(0.02, 0.3)
            for n in range(n_steps):
                t = n * h
                b.f_a = amp * (1.0 + math.sin(2.0 * math.pi * freq * t)) / 2.0 - rng.uniform(0.0, 0.5)
                b.mu1 = hi if math.sin(2.0 * math.pi * freq * t) > 0.0 else lo
                b.mu2 = hi if math.sin(2.0 * math.pi * freq * (t - lag)) < 0.0 else lo
                b.step(t, h)
        steps.extend(rec)
    finally:
        mp.undo()
    return steps


def _differences(got_rows, steps):
    """(fallbacks, [(step, name, got, want)] where a non-fallback step's outcome differs in its bits)."""
    fallbacks, diffs = 0, []
    for j, (got, (_, want)) in enumerate(zip(got_rows, steps)):
        if got[11]:
            fallbacks += 1
            continue
        for name, g, w in zip(NAMES, got[:10], want):
            if float(g).hex() != float(w).hex():
                diffs.append((j, name, float(g), float(w)))
    return fallbacks, diffs


def _kernel():
    return c_form_or_skip(batch_kernels.body_events(), batch_kernels.body_events_reason())


def _c_rows(kernel, steps):
    cols = kernel(*[np.array(col) for col in zip(*[a for a, _ in steps])])
    return list(zip(*cols))


def test_the_float_form_is_the_fmus_event_loop_on_the_closed_loops_event_steps(closed_loop_steps):
    assert len(closed_loop_steps) > 100  # stops and breakaways of both feet
    rows = [pair_events.pair_events(*a) for a, _ in closed_loop_steps]
    fallbacks, diffs = _differences(rows, closed_loop_steps)
    assert diffs == [] and fallbacks == 0
    assert min(r[10] for r in rows) >= 1


def test_the_c_form_is_the_fmus_event_loop_on_the_closed_loops_event_steps(closed_loop_steps):
    rows = _c_rows(_kernel(), closed_loop_steps)
    fallbacks, diffs = _differences(rows, closed_loop_steps)
    assert diffs == [] and fallbacks == 0


@pytest.mark.parametrize("seed", [1, 2])
def test_the_c_form_is_the_fmus_event_loop_on_random_stick_slip_bodies(seed):
    steps = _random_body_steps(seed)
    assert len(steps) > 200
    rows = _c_rows(_kernel(), steps)
    fallbacks, diffs = _differences(rows, steps)
    assert diffs == [] and fallbacks == 0
    assert max(r[10] for r in rows) >= 2  # steps with more than one event (a stop, then a breakaway...)
    # the float form too (it is what the C form is probed against)
    fallbacks, diffs = _differences([pair_events.pair_events(*a) for a, _ in steps[::7]], steps[::7])
    assert diffs == [] and fallbacks == 0


def test_steps_it_does_not_spell_out_are_flagged_for_the_scalar_loop():
    kernel = _kernel()
    b = WormDynamics()
    b.friction_model = 0
    b.initialize(0.0)
    b.f_a, b.v1 = 19.0, 0.01
    # a long step (omega h > 0.2): the FMU also looks inside each segment
    args = b.coulomb_pair_arguments(0.02)
    assert args[16] * args[17] > 0.2
    row = args[:18] + tuple(_coulomb_pair.float_form(*args)[:4])
    assert pair_events.pair_events(*row)[11] and kernel(*row)[11][0]
    # no spring nor damper (omega = 0) and a step of 10 s: norm1(A) h >= 8, the FMU's node-based series
    b.k, b.c = 0.0, 0.0
    b.initialize(0.0)
    b.v1, b.f_a = 0.5, 0.0
    args = b.coulomb_pair_arguments(10.0)
    row = args[:18] + tuple(_coulomb_pair.float_form(*args)[:4])
    assert _coulomb_pair.float_form(*args)[4]  # the foot stops inside the step
    assert pair_events.pair_events(*row)[11] and kernel(*row)[11][0]


def test_a_kernel_that_differs_by_one_ulp_is_refused_and_the_batch_says_so(monkeypatch):
    kernel = _kernel()

    def off_by_one_ulp(*args):
        out = list(kernel(*args))
        out[1] = out[1].copy()
        out[1][5] = np.nextafter(out[1][5], np.inf)
        return tuple(out)

    why = batch_kernels._check_events(off_by_one_ulp)
    assert "v1" in why and "event step 5" in why and "_step_coulomb" in why
    assert batch_kernels._check_events(kernel) == ""
    monkeypatch.setattr(batch_kernels, "_events", None)  # made anew: the check's verdict keeps it out
    monkeypatch.setattr(batch_kernels, "_check_events", lambda k: why)
    assert batch_kernels.body_events() is None and batch_kernels.body_events_reason() == why
    monkeypatch.setattr(batch_kernels, "_events", (None, why))
    assert batch_kernels.body_events() is None
    assert batch_kernels.body_path() == f"C form, its event steps point by point: {why}"
    assert batch_kernels.what_runs().endswith(f", the body's event steps point by point ({why})")


def test_the_check_run_has_stops_and_breakaways_of_both_feet():
    """The check is only as good as its steps: both feet stop and break away in them."""
    kinds = set()
    for args, out in batch_kernels._event_steps():
        x1, v1, x2, v2 = args[:4]
        kinds |= {("stop", 1) if v1 != 0.0 and out[1] == 0.0 else None, ("start", 1) if v1 == 0.0 and out[1] else None,
                  ("stop", 2) if v2 != 0.0 and out[3] == 0.0 else None, ("start", 2) if v2 == 0.0 and out[3] else None}
    assert {("stop", 1), ("start", 1), ("stop", 2), ("start", 2)} <= kinds
