"""Vectorised batch engine: many sweep points stepped at once in numpy arrays.

Same equations, same code: it steps the very model classes the FMUs wrap with numpy arrays where the
FMUs hold floats — the models are written with the elementwise primitives of
``fmus.common.elementwise`` (a branch some points take and others do not is a mask) so that this
works.  Each point is first set up by its own scalar model objects, exactly as its FMU
(``orchestrator/batch_stack.py`` stacks them); the few branches the elementwise code does not follow
are redone point by point by the same scalar code (``orchestrator/batch_events.py``).  Every point's
result equals its FMU run bit for bit (``tests/test_batch.py``, ``tests/test_batch_closed_loop.py``).
It covers, Gauss-Seidel in the order shown, the time grid the same for all points:

* Section III: ``controller`` (``feedforward``) -> ``worm_dynamics`` (``friction_model = "paper"``);
* the closed loop of the experiment: ``controller`` (``pid_gait``) -> ``pneumatics`` (averaged or
  resolved PWM) -> ``worm_dynamics`` (``coulomb`` or ``paper``, surface maps included), wired as
  ``orchestrator.monolithic.CONNECTIONS``.  Stick-slip events inside a step are solved for the
  points that have one by the C form of ``orchestrator/pair_events.py`` (the FMU's two-mass event
  loop, checked against it; else, and for the rare steps it leaves, point by point by the scalar
  loop); Newton solves, PWM-averaging branches and the resolved carrier (each point's coils and its
  two latest open intervals per valve, part of the plant's state) run per element.

The closed loop can also record signals (``run_scenarios(..., record=True)``, ``run_batch(...,
record=[...])``): the scenario's ``[record]`` columns at the Master's rows into one preallocated
(points, rows, columns) array, per point a ``Result`` equal bit for bit to ``run_scenario``'s
(``tests/test_batch_record.py``); ``optimize`` analyses those for metrics other than final values.

Points may differ in any controller parameter; points that differ in a body or plant parameter are
run in separate batches (those parameters shape the discretisation and the branches; ``eligible``
refuses a closed-loop sweep over them: one batch per value is slower than the FMUs).  Anything
else — other components or wiring, Jacobi, a sweep over a mode or the time grid — is refused with
the reason by ``eligible``, and sweeps then run the FMUs.
"""
from __future__ import annotations

from collections import defaultdict
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from fmus.common.elementwise import quiet_numpy
from fmus.controller.model import FEEDFORWARD, PID_GAIT, SOURCE, Controller
from fmus.controller.variables import TABLE as CONTROLLER
from fmus.pneumatics.variables import TABLE as PNEUMATICS
from fmus.worm_dynamics.model import COULOMB, PAPER, WormDynamics
from fmus.worm_dynamics.variables import TABLE as BODY

from . import batch_kernels
from .batch_events import PneumaticsPerPoint, body_step_coulomb
from .batch_stack import stack
from .errors import ScenarioError
from .monolithic import CONNECTIONS, make_model
from .recorder import Result
from .scenario import load_scenario

_WIRING = {("controller", "f_a", "worm_dynamics", "f_a"), ("controller", "mu1", "worm_dynamics", "mu1"),
           ("controller", "mu2", "worm_dynamics", "mu2")}
_GROUP = ("m1", "m2", "k", "c", "g", "friction_model")  # shape the ZOH matrices or the law: one value per batch


_CLOSED_WIRING = {tuple(src.split(".", 1)) + tuple(dst.split(".", 1)) for src, dst in CONNECTIONS}
_CLOSED_ORDER = ["controller", "pneumatics", "worm_dynamics"]
_TABLES = {"controller": CONTROLLER, "pneumatics": PNEUMATICS, "worm_dynamics": BODY}
# parameters that choose the equations: a sweep that varies one of them is not batched
_MODES = ("controller.mode", "controller.wave_role", "pneumatics.pwm_mode", "worm_dynamics.friction_model")


def _mode_reason(scenario) -> str:
    """Why the parameter values of the scenario are outside the batch engine ('' if they are not)."""
    ctrl, body = _params(scenario, "controller"), _params(scenario, "worm_dynamics")
    if int(ctrl.get("wave_role", SOURCE)) != SOURCE:
        return "the controller is a wave follower (N-segment worm): its stride follows a neighbour's phase"
    if "pneumatics" not in scenario.components:
        if int(ctrl["mode"]) != FEEDFORWARD or int(body["friction_model"]) != PAPER:
            return ("Section III: needs controller mode feedforward and friction_model paper "
                    "(the closed loop with coulomb friction needs the pneumatics)")
        return ""
    if int(ctrl["mode"]) != PID_GAIT:
        return "closed loop: needs controller mode pid_gait"
    if int(body["friction_model"]) not in (COULOMB, PAPER):
        return "unknown friction_model"
    return ""


def eligible(scenario, varied: Sequence[str] = ()) -> str:
    """'' when the batch engine applies to this scenario (with the parameters ``varied`` between the
    points), else the reason it does not."""
    names = set(scenario.components)
    if names == {"controller", "worm_dynamics"}:
        wiring, order = _WIRING, ["controller", "worm_dynamics"]
    elif names == set(_CLOSED_ORDER):
        wiring, order = _CLOSED_WIRING, _CLOSED_ORDER
    else:
        return ("the batch engine covers controller -> worm_dynamics (Section III) and controller -> "
                "pneumatics -> worm_dynamics (the closed loop) only")
    for name in names:
        if scenario.components[name].info.model_name != _TABLES[name].model:
            return f"{name} is not this project's {_TABLES[name].model} FMU"
    if {(c.src, c.src_var, c.dst, c.dst_var) for c in scenario.connections} != wiring:
        return ("the connections are not " + ("controller.{f_a, mu1, mu2} -> worm_dynamics" if len(names) == 2
                                              else "those of the paper experiment (orchestrator.monolithic)"))
    if scenario.algorithm != "gauss-seidel" or list(scenario.order) != order:
        return f"the batch engine runs Gauss-Seidel in the order {' -> '.join(order)}"
    for key in varied:
        for part in key.split(","):
            if part.strip() in _MODES or part.strip().startswith("simulation."):
                return f"the points vary {part.strip()} (the batch needs one set of equations and one time grid)"
            if len(names) == 3 and part.strip().startswith(("pneumatics.", "worm_dynamics.")):
                return (f"the points vary {part.strip()}: closed-loop points batch together only with one plant "
                        f"and body (the controller's parameters may vary)")
    return _mode_reason(scenario)


def _params(scenario, name) -> Dict[str, object]:
    values = {v.name: v.start for v in _TABLES[name] if v.causality in ("parameter", "input")}
    values.update(scenario.components[name].parameters)
    return values


_CHUNK = 1024  # time steps of the feedforward evaluated at once


class _Body(WormDynamics):
    """The body model with its ZOH map ``x+ = Ad x + Bd u`` evaluated on the four rows at once, the
    friction limits computed for a block of steps at once where every point has one surface
    (``surface_scale_0 == surface_scale_1``: they then depend on the feedforward's mu only), and the
    outputs that feed nothing (``x_cm``, ``elongation``) computed after the last step only.

    For every element these are the products and sums of ``WormDynamics._advance``, in its order
    (``ad[i][0] x0 + ad[i][1] x1 + ... + bd[i][2] u2``, left to right): the 28 products as one
    (7, 4, K) array operation, then the six sums of (4, K) rows.  Returns a (4, K) array; its rows
    become the state.  The limits are ``WormDynamics.friction_limits`` itself on (steps, K) arrays of
    mu: the same operations for every element.
    """

    _cols_of = None
    _outputs_deferred = False
    _limits = None  # friction_limits() of the current step, from block_limits

    def _outputs(self):
        # x_cm and elongation feed nothing inside a step: while stepping they are computed once, at the
        # end (the same operations on the final state, so the same values)
        if not self._outputs_deferred:
            super()._outputs()

    def _one_surface(self) -> bool:
        s0, s1 = self.surface_scale_0, self.surface_scale_1
        return type(s0) is float and type(s1) is float and repr(s0) == repr(s1)

    def friction_limits(self):
        return super().friction_limits() if self._limits is None else self._limits

    def block_limits(self, mu1, mu2):
        """``friction_limits()`` for a block of steps (mu1, mu2: (steps, K) arrays): a list of the
        masses' (steps, K) limits, or None where the limits depend on the state (two surfaces)."""
        if self.n != 2 or not self._one_surface():
            return None
        saved = self.mu1, self.mu2
        self.mu1, self.mu2 = mu1, mu2
        try:
            return WormDynamics.friction_limits(self)
        finally:
            self.mu1, self.mu2 = saved

    def _advance(self, d, x, u):
        if d is not self._cols_of:
            ad, bd = d
            self._coef = np.array([[[row[j]] for row in ad] for j in range(4)] +
                                  [[[row[j]] for row in bd] for j in range(3)])  # (7, 4, 1)
            self._cols_of = d
        z = np.array((*x, *u), dtype=float)[:, None, :]  # (7, 1, K): the batch's rows are K-arrays
        p = self._coef * z  # p[j][i] = coefficient j of row i times the j-th of x0..x3, u0..u2
        acc = p[0] + p[1]
        for j in range(2, 7):
            acc += p[j]
        return acc


def _feedforward_blocks(ctrl, t0: float, h: float, n_steps: int, k: int):
    """``ctrl.feedforward(t0 + n h)`` for n = 0 .. n_steps - 1, in blocks of ``_CHUNK`` steps: (f_a,
    mu1, mu2), each a (steps, K) array, row n for step n.

    In feedforward mode the controller is a function of t and its parameters alone (no inputs, no
    state) written elementwise, so it is evaluated on (steps x points) blocks of ``_CHUNK`` steps:
    every element goes through the operations of the step-by-step call (t as the master forms it,
    ``t0 + n * h``), at a fraction of the per-call overhead.
    """
    for n0 in range(0, n_steps, _CHUNK):
        n = np.arange(n0, min(n0 + _CHUNK, n_steps), dtype=float)
        t = (t0 + n * h)[:, None]
        yield tuple(np.broadcast_to(v, (len(n), k)) for v in ctrl.feedforward(t))


def _stacked(values):
    """The points' values of one attribute: a float when they all agree (a float operation is the same
    IEEE operation as its array form, and far cheaper), else an array."""
    first = float(values[0])
    if all(repr(float(v)) == repr(first) for v in values):  # the same bits (0.0 and -0.0 differ)
        return first
    return np.array([float(v) for v in values])


def run_batch(source, points: Sequence[Mapping[str, object]], finals: Sequence[str], overrides=None,
              fmu_dir=None, record: Optional[Sequence[str]] = None):
    """The final values of ``finals`` for each point (a dict of overrides), in order.

    With ``record`` (a list of ``component.variable``, may be empty; closed loop only) each point also
    records its scenario's ``[record]`` signals plus those of ``record`` not among them, as
    ``run_scenario`` does: the result is then a list of (finals, ``Result``) pairs (see
    :func:`run_scenarios`)."""
    if record is not None:
        scenarios = []
        for p in points:
            sc = load_scenario(source, dict(overrides or {}, **p), fmu_dir)
            for sig in record:
                if tuple(sig.split(".", 1)) not in sc.record:
                    sc.record.append(tuple(sig.split(".", 1)))
            scenarios.append(sc)
        return run_scenarios(scenarios, finals, record=True)
    base = load_scenario(source, overrides, fmu_dir)
    # resolve every point the way the FMU path would (units, mode names, bounds), then group
    scenarios = (load_scenario(source, dict(overrides or {}, **p), fmu_dir) for p in points)
    scenarios, (h, n_steps, t0) = _time_grid(base, scenarios)
    per_point = [(sc, _params(sc, "controller"), _params(sc, "worm_dynamics")) for sc in scenarios]
    if "pneumatics" in base.components:
        return _run_closed_loop([sc for sc, _, _ in per_point], finals, h, n_steps, t0)
    groups: Dict[Tuple, List[int]] = defaultdict(list)
    for i, (_, _, body) in enumerate(per_point):
        groups[tuple(body[k] for k in _GROUP)].append(i)
    out: List[Dict[str, float]] = [dict() for _ in points]
    for idx in groups.values():
        ctrl = Controller()
        body = _Body()
        for name in CONTROLLER.names():
            if name in per_point[idx[0]][1]:
                setattr(ctrl, name, _stacked([per_point[i][1][name] for i in idx]))
        for name, value in per_point[idx[0]][2].items():
            if name in _GROUP:
                setattr(body, name, value)
            else:
                setattr(body, name, float(value))
        body.initialize(t0)  # scalar parameters checked as in the FMU; the states become arrays below
        arr = lambda name: _stacked([per_point[i][2][name] for i in idx])  # noqa: E731
        state = lambda name: np.array([float(per_point[i][2][name]) for i in idx])  # noqa: E731
        body.x1, body.v1 = state("x1_start"), state("v1_start")
        body.x2, body.v2 = state("x2_start"), state("v2_start")
        for name in ("body_length", "surface_boundary", "surface_scale_0", "surface_scale_1"):
            setattr(body, name, arr(name))
        body._outputs_deferred = True
        n = 0
        for f_a, mu1, mu2 in _feedforward_blocks(ctrl, t0, h, n_steps, len(idx)):
            limits = body.block_limits(mu1, mu2)
            for j in range(len(f_a)):
                ctrl.f_a, ctrl.mu1, ctrl.mu2 = body.f_a, body.mu1, body.mu2 = f_a[j], mu1[j], mu2[j]
                if limits is not None:
                    body._limits = [limits[0][j], limits[1][j]]
                body.step(t0 + n * h, h)
                n += 1
        body._limits = None
        body._outputs_deferred = False
        body._outputs()
        for f in finals:
            comp, var = f.split(".", 1)
            src = ctrl if comp == "controller" else body
            values = np.broadcast_to(np.asarray(getattr(src, var), dtype=float), (len(idx),))
            for j, i in enumerate(idx):
                out[i][f] = float(values[j])
    return out


# the most bytes one batch's recording array may take: larger generations are split into batches
RECORD_LIMIT_BYTES = 1 << 30


def record_rows(n_steps: int, every: int) -> int:
    """Rows the Master records: one at t0, then one every ``every`` steps."""
    return 1 + n_steps // every


def _time_grid(base, scenarios):
    """(the point scenarios as a list, (h, n_steps, t0)) of a batch: ``base`` eligible (checked before
    the points, which may be an iterator that loads them), every point's modes within the engine, one
    time grid for all; else a ``ScenarioError`` with the reason."""
    reason = eligible(base)
    if reason:
        raise ScenarioError(f"batch engine: {reason}", base.path)
    checked = []
    for sc in scenarios:
        reason = _mode_reason(sc)
        if reason:
            raise ScenarioError(f"batch engine: {reason}", sc.path)
        checked.append(sc)
    h, n_steps, t0 = base.step_size, base.n_steps, base.start_time
    if any((sc.step_size, sc.n_steps, sc.start_time) != (h, n_steps, t0) for sc in checked):
        raise ScenarioError("batch engine: all points need the same time grid", base.path)
    return checked, (h, n_steps, t0)


def run_scenarios(scenarios, finals: Sequence[str], record: bool = False):
    """The batch engine on loaded point scenarios (one per point, e.g. ``sweep.point_scenario``).

    Without ``record``: the final values of ``finals`` per point.  With ``record`` (the closed loop
    only): per point a pair (finals, ``orchestrator.recorder.Result``), the result holding the
    scenario's ``record`` columns (time first) at the Master's rows, equal bit for bit to
    ``run_scenario``'s result for that point (``tests/test_batch_record.py``).  All points must
    record the same signals at the same interval."""
    base = scenarios[0]
    scenarios, (h, n_steps, t0) = _time_grid(base, scenarios)
    if not record:
        if "pneumatics" in base.components:
            return _run_closed_loop(scenarios, finals, h, n_steps, t0)
        raise ScenarioError("batch engine: run_scenarios covers the closed loop (Section III: run_batch)", base.path)
    if "pneumatics" not in base.components:
        raise ScenarioError("batch engine: signals are recorded in the closed loop only (Section III gives "
                            "final values only)", base.path)
    if any((list(sc.record), sc.record_interval) != (list(base.record), base.record_interval) for sc in scenarios):
        raise ScenarioError("batch engine: all points need the same [record] signals and interval", base.path)
    columns = ["{}.{}".format(*s) for s in base.record]
    every = int(round(base.record_interval / h))
    values, data = _run_closed_loop(scenarios, finals, h, n_steps, t0, columns, every)
    return [(v, Result(["time"] + columns, d, {"status": "completed", "engine": "batch"}))
            for v, d in zip(values, data)]


def _run_closed_loop(scenarios, finals: Sequence[str], h: float, n_steps: int, t0: float,
                     record: Optional[Sequence[str]] = None, every: int = 1):
    """The closed loop, the points grouped by their plant and body parameters.  With ``record``: also
    each point's recorded (rows, 1 + columns) array, the groups split into batches whose recording
    array fits ``RECORD_LIMIT_BYTES``."""
    params = [{c: _params(sc, c) for c in _CLOSED_ORDER} for sc in scenarios]
    groups: Dict[Tuple, List[int]] = defaultdict(list)
    for i, p in enumerate(params):
        groups[tuple(tuple(sorted(p[c].items())) for c in ("pneumatics", "worm_dynamics"))].append(i)
    out: List[Dict[str, float]] = [dict() for _ in scenarios]
    if record is None:
        for idx in groups.values():
            values = run_closed_loop_group([params[i] for i in idx], finals, h, n_steps, t0)
            for j, i in enumerate(idx):
                out[i] = {f: float(values[f][j]) for f in finals}
        return out
    data: List[Optional[np.ndarray]] = [None] * len(scenarios)
    per_point = record_rows(n_steps, every) * (1 + len(record)) * 8
    most = max(1, RECORD_LIMIT_BYTES // per_point)
    for group in groups.values():
        for start in range(0, len(group), most):
            idx = group[start: start + most]
            values, rows = run_closed_loop_group([params[i] for i in idx], finals, h, n_steps, t0, record, every)
            for j, i in enumerate(idx):
                out[i] = {f: float(values[f][j]) for f in finals}
                data[i] = rows[j]
    return out, data


def _scalar_models(component: str, params: Sequence[Mapping[str, object]], t0: float) -> list:
    models = []
    for p in params:
        m = make_model(component, {k: v for k, v in p.items() if v is not None})
        m.initialize(t0)  # each point's checks and derived constants, as in its FMU
        models.append(m)
    return models


def _full(value, k: int) -> np.ndarray:
    return np.array(np.broadcast_to(np.asarray(value, dtype=float), (k,)))


def stacked_plant(plants):
    """The scalar plants (initialised) stacked into one whose state is arrays over the points (its step
    then takes the batch path), with the C forms of its functions if they can be made."""
    k = len(plants)
    P = stack(plants)
    P._y = [_full(v, k) for v in P._y]
    P._p = [_full(v, k) for v in P._p]
    P._vbase[1], P._e, P._z = _full(P._vbase[1], k), _full(P._e, k), [_full(v, k) for v in P._z]
    P._carrier = [_full(v, k) for v in P._carrier]  # the resolved carrier's slots (next_k as a float)
    P.__dict__.update(batch_kernels.plant())  # the substeps and the step's end in C, if they can be
    return P


def run_closed_loop_group(params: Sequence[Mapping[str, Mapping[str, object]]], finals: Sequence[str], h: float,
                          n_steps: int, t0: float, record: Optional[Sequence[str]] = None, every: int = 1):
    """K closed-loop points with the same plant and body, stepped together: final values of ``finals``
    (``component.variable``), one array element per point.  The loop is that of
    ``orchestrator.monolithic.run_closed_loop`` (which equals the FMU binaries bit for bit).

    With ``record`` (``component.variable`` columns) returns (finals, data): ``data`` is one
    preallocated (K, rows, 1 + columns) array, ``data[j]`` point j's rows as ``Master.run`` records
    them (time first; a row at t0, then every ``every`` steps at ``t0 + (n + 1) h``, after the whole
    Gauss-Seidel step; Integers as floats; a recorded input is the value last set).  Points first:
    each point's rows are then one contiguous block, the layout of ``run_scenario``'s result."""
    k = len(params)
    ctrls = _scalar_models("controller", [p["controller"] for p in params], t0)
    for c in ctrls:
        c._schedule = c.gait_schedule()
    plants = _scalar_models("pneumatics", [p["pneumatics"] for p in params], t0)
    bodies = _scalar_models("worm_dynamics", [p["worm_dynamics"] for p in params], t0)
    C, P, B = stack(ctrls), stacked_plant(plants), stack(bodies)
    C._pid_gait_c = batch_kernels.controller()  # the controller's step in C, if it can be
    coulomb = B.friction_model == COULOMB
    body_kernel = batch_kernels.body() if coulomb else None  # the coulomb step in C, if it can be
    events_kernel = batch_kernels.body_events() if coulomb else None  # and its event steps
    models = {"controller": C, "pneumatics": P, "worm_dynamics": B}
    feeds = {c: [] for c in _CLOSED_ORDER}
    for src, dst in CONNECTIONS:
        (sc, sv), (dc, dv) = src.split(".", 1), dst.split(".", 1)
        feeds[dc].append((dv, models[sc], sv))

    def feed(comp):
        model = models[comp]
        for dv, sm, sv in feeds[comp]:
            setattr(model, dv, getattr(sm, sv))

    rec = data = None
    if record is not None:
        feed, rec, data = _recording(models, feeds, feed, record, k, n_steps, every)
    for comp in _CLOSED_ORDER:  # inputs at t_0 follow the initial outputs
        feed(comp)
    if rec is not None:
        rec(0, t0)
    with quiet_numpy():
        _loop(C, P, B, plants, bodies, feed, h, n_steps, t0, coulomb, body_kernel, rec, every, events_kernel)
    out = {}
    for f in finals:
        comp, var = f.split(".", 1)
        out[f] = np.broadcast_to(np.asarray(getattr(models[comp], var), dtype=float), (k,))
    return out if record is None else (out, data)


def _recording(models, feeds, feed, record: Sequence[str], k: int, n_steps: int, every: int):
    """(feed, rec, data) for a recorded run: ``data`` the (K, rows, 1 + columns) array, ``rec(r, t)``
    fills its row r, ``feed`` the loop's feed that also keeps a copy of each recorded input it sets
    (the value last set, as the FMU holds it, even if its source array is later changed in place)."""
    data = np.empty((k, record_rows(n_steps, every), 1 + len(record)))
    driven = {(dc, dv) for dc in feeds for dv, _, _ in feeds[dc]}
    last_set: Dict[Tuple[str, str], np.ndarray] = {}
    sources = []
    for col, name in enumerate(record, start=1):
        comp, var = name.split(".", 1)
        if (comp, var) in driven:
            sources.append((col, None, (comp, var)))
        else:  # an output, or an input nothing drives (its parameter value)
            sources.append((col, models[comp], var))
    kept = {key for _, m, key in sources if m is None}

    def feed_and_keep(comp):
        feed(comp)
        for dv, _, _ in feeds[comp]:
            if (comp, dv) in kept:
                last_set[(comp, dv)] = np.array(getattr(models[comp], dv), dtype=float)

    def rec(r: int, t: float) -> None:
        row = data[:, r]
        row[:, 0] = t
        for col, model, var in sources:
            row[:, col] = last_set[var] if model is None else getattr(model, var)

    return (feed_and_keep if kept else feed), rec, data


def _loop(C, P, B, plants, bodies, feed, h, n_steps, t0, coulomb, body_kernel=None, rec=None, every=1,
          events_kernel=None):
    plant_per_point = None
    for n in range(n_steps):
        t = t0 + n * h
        feed("controller")
        C.step(t, h)
        feed("pneumatics")
        if plant_per_point is not None:
            plant_per_point.step(t, h)
        elif P.step(t, h) is False:  # the points need different substep counts: point by point from now
            plant_per_point = PneumaticsPerPoint(P, plants, h, n)
            plant_per_point.step(t, h)
        feed("worm_dynamics")
        if coulomb:
            body_step_coulomb(B, bodies, t, h, body_kernel, events_kernel)
        else:
            B.step(t, h)
        if rec is not None and (n + 1) % every == 0:  # after the whole Gauss-Seidel step, as the Master
            rec((n + 1) // every, t0 + (n + 1) * h)
