"""The fixed-step co-simulation master.

At every macro step ``t_n = t_0 + n h`` (computed, not accumulated):

``gauss-seidel``
    components in ``order``; each gets its inputs from the latest outputs
    (those of components already stepped to ``t_n + h``, the others' from
    ``t_n``), steps, and publishes its outputs.
``jacobi``
    every component gets its inputs from the outputs at ``t_n``, then all step.

The plan (which array element feeds which) is built once; a step copies
floats between preallocated ctypes arrays and makes one set/step/get per
component.  Outputs are checked for NaN/inf after every step: the run stops
there with an error that names component, variable and time, and the rows
recorded so far are kept.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .components import Component
from .errors import SignalError
from .scenario import Scenario


def gauss_seidel_step(plan, t: float, h: float) -> None:
    """One Gauss-Seidel macro step: each (component, links) in order reads its inputs, steps, publishes."""
    for comp, lks in plan:
        for u, ui, y, yi in lks:
            u[ui] = y[yi]
        comp.exchange_step(t, h)  # set_inputs, step, get_outputs


@dataclass
class RunStats:
    steps_done: int
    end_time: float
    wall_time: float

    @property
    def us_per_step(self) -> float:
        return 1e6 * self.wall_time / max(1, self.steps_done)


class Master:
    def __init__(self, scenario: Scenario, components: Dict[str, Component]):
        self.scenario = scenario
        self.components = components
        self.order = [components[n] for n in scenario.order]
        self._bind()

    # ------------------------------------------------------------- planning
    def _bind(self) -> None:
        sc = self.scenario
        recorded = sc.record
        for name, comp in self.components.items():
            info = sc.components[name].info
            ins = [c.dst_var for c in sc.connections if c.dst == name]
            outs = [c.src_var for c in sc.connections if c.src == name]
            # recorded outputs, and recorded inputs that nothing drives: read back from the FMU
            # (binding those as inputs would overwrite their values every step)
            outs += [v for cn, v in recorded if cn == name
                     and (info.variables[v].causality == "output" or v not in ins)]
            outs = list(dict.fromkeys(outs))
            kind = lambda v: info.variables[v].type  # noqa: E731

            comp.bind([v for v in ins if kind(v) == "Real"], [v for v in ins if kind(v) != "Real"],
                      [v for v in outs if kind(v) == "Real"], [v for v in outs if kind(v) != "Real"])

        def slot(comp: Component, var: str, side: str):
            if side == "u":
                if var in comp.real_inputs:
                    return comp.u_real, comp.real_inputs.index(var)
                return comp.u_int, comp.int_inputs.index(var)
            if var in comp.real_outputs:
                return comp.y_real, comp.real_outputs.index(var)
            return comp.y_int, comp.int_outputs.index(var)

        # links per destination: (u_array, u_index, y_array, y_index)
        self.links: Dict[str, List[Tuple]] = {n: [] for n in self.components}
        for c in sc.connections:
            u, ui = slot(self.components[c.dst], c.dst_var, "u")
            y, yi = slot(self.components[c.src], c.src_var, "y")
            self.links[c.dst].append((u, ui, y, yi))
        # recording: per source array, the (array, indices, columns) to copy
        self.columns = [f"{c}.{v}" for c, v in recorded]
        groups: Dict[int, Tuple] = {}
        for col, (cn, v) in enumerate(recorded, start=1):
            comp = self.components[cn]
            side = "u" if v in comp.real_inputs or v in comp.int_inputs else "y"
            arr, idx = slot(comp, v, side)
            key = id(arr)
            if key not in groups:
                groups[key] = (arr, [], [])
            groups[key][1].append(idx)
            groups[key][2].append(col)
        self._rec = [(np.ctypeslib.as_array(arr), np.array(idx), np.array(cols)) for arr, idx, cols in groups.values()]

    def _record(self, row: np.ndarray, t: float) -> None:
        row[0] = t
        for view, idx, cols in self._rec:
            row[cols] = view[idx]

    def _check_finite(self, comp: Component, t: float) -> None:
        y = comp.y_real
        for i, name in enumerate(comp.real_outputs):
            v = y[i]
            if v != v or v in (float("inf"), float("-inf")):
                raise SignalError(comp.name, name, v, t)

    # ------------------------------------------------------------------ run
    def initialize(self) -> None:
        sc = self.scenario
        for name in sc.order:
            comp = self.components[name]
            comp.setup(sc.components[name].parameters, sc.start_time, sc.stop_time)
            self._check_finite(comp, sc.start_time)

    def run(self, recorder=None, progress=None, should_stop: Optional[Callable[[], bool]] = None) -> RunStats:
        sc = self.scenario
        t0, h, n_steps = sc.start_time, sc.step_size, sc.n_steps
        every = int(round(sc.record_interval / h))
        order = self.order
        links = [self.links[c.name] for c in order]
        plan = list(zip(order, links))
        jacobi = sc.algorithm == "jacobi"
        all_links = [lk for lks in links for lk in lks]
        real_outs = [(c, c.y_real, len(c.real_outputs)) for c in order if c.real_outputs]
        # inputs as the first step will see them, so that the t0 row shows them too
        for u, ui, y, yi in all_links:
            u[ui] = y[yi]
        stage = None
        if recorder is not None:
            self._record(recorder.row(), t0)
            if hasattr(recorder, "extend"):
                stage = _Stage(self._rec, len(self.columns) + 1, recorder)
                stage_row, stage_flush = stage.row, stage.flush
        wall0 = time.perf_counter()
        n = 0
        try:
            for n in range(n_steps):
                t = t0 + n * h
                if jacobi:
                    for u, ui, y, yi in all_links:
                        u[ui] = y[yi]
                    for comp in order:
                        comp.exchange_step(t, h)
                else:
                    gauss_seidel_step(plan, t, h)
                for comp, y, m in real_outs:
                    s = sum(y[:m])
                    if s - s != 0.0:
                        self._check_finite(comp, t + h)
                if recorder is not None and (n + 1) % every == 0:
                    if stage is not None:
                        stage_row(t0 + (n + 1) * h)
                    else:
                        self._record(recorder.row(), t0 + (n + 1) * h)
                    if (n & 1023) == 0:
                        if stage is not None:
                            stage_flush()
                        recorder.maybe_flush()
                if progress is not None and (n & 1023) == 0:
                    progress.update(n)
                    if should_stop is not None and should_stop():
                        n += 1
                        break
            else:
                n = n_steps
        finally:
            if stage is not None:
                stage.flush()
            self.stats = RunStats(n, t0 + n * h, time.perf_counter() - wall0)
        return self.stats

    def close(self) -> None:
        for comp in self.components.values():
            comp.safe_stop()


class _Stage:
    """Recorded rows of a run, staged: per recorded step each source array (a numpy view of the ctypes
    array the recorded variables live in, as ``Master._rec`` holds them) is copied whole into a row of
    its own preallocated block, and the
    columns are put in their places for a whole block at once when it goes to the recorder
    (``recorder.extend``).  The values are the same bytes (Integers become the same floats) as a row
    filled in place by :meth:`Master._record`."""

    def __init__(self, sources, width: int, recorder, capacity: int = 1024):
        self.recorder, self.capacity, self.width = recorder, capacity, width
        self.n = 0
        self.time = np.empty(capacity)
        self._copies = []   # (staged block, numpy view of the source array)
        self._places = []   # (staged block, indices in it, columns of the row)
        for view, idx, cols in sources:
            block = np.empty((capacity, len(view)), dtype=view.dtype)
            self._copies.append((block, view))
            self._places.append((block, idx, cols))

    def row(self, t: float) -> None:
        n = self.n
        if n == self.capacity:
            self.flush()
            n = 0
        self.time[n] = t
        for block, view in self._copies:
            block[n] = view
        self.n = n + 1

    def flush(self) -> None:
        n = self.n
        if not n:
            return
        rows = np.empty((n, self.width))
        rows[:, 0] = self.time[:n]
        for block, idx, cols in self._places:
            rows[:, cols] = block[:n][:, idx]
        self.n = 0
        self.recorder.extend(rows)
