"""Small Python components for tests: stand-ins that follow the master's Component protocol."""
from __future__ import annotations

import math
import random

from orchestrator.components import Component


class _Source(Component):
    """Replaces the controller: writes f_a and mu1 = mu2 = 0 (and anything else it was bound to) each step."""

    def __init__(self, name, spec):
        self.name, self.info = name, spec.info

    @classmethod
    def factory(cls, **kw):
        def make(name, spec):
            return cls(name, spec, **kw) if name == "controller" else None
        return make

    def setup(self, parameters, start_time, stop_time):
        self._write(start_time)

    def set_inputs(self):
        pass

    def step(self, t, h):
        self._write(t)

    def get_outputs(self):
        pass

    def safe_stop(self):
        pass

    def _write(self, t):
        for i, n in enumerate(self.real_outputs):
            self.y_real[i] = self.force(t) if n == "f_a" else 0.0


class RandomForce(_Source):
    def __init__(self, name, spec, seed=0, scale=20.0):
        super().__init__(name, spec)
        self.rng = random.Random(seed)
        self.scale = scale

    def force(self, t):
        return self.rng.uniform(-self.scale, self.scale)


class SquareForce(_Source):
    def __init__(self, name, spec, amplitude=10.0, frequency=1.0):
        super().__init__(name, spec)
        self.amplitude, self.frequency = amplitude, frequency

    def force(self, t):
        return self.amplitude if math.fmod(t * self.frequency, 1.0) < 0.5 else -self.amplitude


class FailAt(Component):
    """Wraps another component and raises at a given time (tests that a cut-short run keeps its rows)."""

    def __init__(self, inner, t_fail, exc=RuntimeError):
        self.inner, self.t_fail, self.exc = inner, t_fail, exc
        self.name, self.info = inner.name, inner.info

    def bind(self, *a):
        self.inner.bind(*a)
        for k in ("real_inputs", "int_inputs", "real_outputs", "int_outputs", "u_real", "u_int", "y_real", "y_int"):
            setattr(self, k, getattr(self.inner, k))

    def setup(self, parameters, start_time, stop_time):
        self.inner.setup(parameters, start_time, stop_time)

    def set_inputs(self):
        self.inner.set_inputs()

    def step(self, t, h):
        if t >= self.t_fail:
            raise self.exc(f"injected failure at t = {t}")
        self.inner.step(t, h)

    def get_outputs(self):
        self.inner.get_outputs()

    def safe_stop(self):
        self.inner.safe_stop()


def sweep_rows(path):
    """A sweep table as {point index: row}, each row keyed by column name (the headers' units dropped)."""
    from orchestrator.sweep import read_table

    return {int(r["point"]): r for r in read_table(path)}
